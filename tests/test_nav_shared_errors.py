"""The two-stage algebra of :mod:`mmsba.nav.shared_errors` on a linear problem drawn many times: the
stated covariance of ``Ns_X (a_X − â_X) + Ns_c a_c`` (estimated control errors, considered calibration
errors) against the empirical one."""

import numpy as np

from mmsba.nav.shared_errors import SharedErrors, SharedTracker


def test_estimated_and_considered_parts_have_the_stated_covariance():
    rng = np.random.default_rng(5)
    mX, mc, r = 3, 2, 8
    m = mX + mc
    A = rng.normal(size=(m, m))
    prior = A @ A.T / m + 0.2 * np.eye(m)
    prior[:mX, mX:] = prior[mX:, :mX] = 0.0  # control and calibration errors are independent a priori
    est = np.r_[np.ones(mX, bool), np.zeros(mc, bool)]
    D = rng.normal(size=(r, m))
    D[:, mX:] *= 3.0  # strong coupling: the considered errors leak into â_X
    Ns = rng.normal(size=(2, m))
    sh = SharedErrors([f"s{k}" for k in range(m)], prior, est)
    L = np.linalg.cholesky(prior)
    errs, stated = [], None
    for _ in range(4000):
        a = L @ rng.normal(size=m)
        nu = D @ a + rng.normal(size=r)
        tr = SharedTracker(sh, 2, 2)
        tr.update(np.zeros((2, r)), np.zeros((r, 2)), -D, np.eye(r), nu)  # D = H N − G with N = 0
        sol = tr.solve()
        errs.append(Ns[:, :mX] @ (a[:mX] - sol.a_hat) + Ns[:, mX:] @ a[mX:])
        if stated is None:
            S = sol.S(Ns)
            stated = S @ sol.theta_cov @ S.T
    emp = np.cov(np.array(errs).T)
    # 4000 draws: sampling error of a variance ~ sqrt(2/4000) = 2 %
    np.testing.assert_allclose(np.diag(emp), np.diag(stated), rtol=0.08)
    assert abs(emp[0, 1] - stated[0, 1]) < 0.08 * np.sqrt(stated[0, 0] * stated[1, 1])
