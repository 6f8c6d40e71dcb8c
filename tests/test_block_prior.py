"""The trajectory prior of the block adjustment (mmsba.block.prior): the smoother's error chain as exact,
sparse knot factors."""

import numpy as np
import pytest

from mmsba.block.prior import ChainFactorCost, choose_knots, joint_states, knot_chain
from mmsba.io.trajectory_cov import POSE_INDEX, TrajectoryCovariance


def _spd(rng, n, scale):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def synthetic_chain(seed=0, n=12, epochs=41, dt=0.5):
    """A backward Markov chain e_m = B_m e_{m+1} + w_m (the smoother's structure), P_m = B P_{m+1} Bᵀ + Q_m."""
    rng = np.random.default_rng(seed)
    P = np.empty((epochs, n, n))
    B = np.empty((epochs - 1, n, n))
    P[-1] = _spd(rng, n, 1.0)
    for m in range(epochs - 2, -1, -1):
        B[m] = 0.95 * np.eye(n) + 0.05 * rng.normal(size=(n, n))
        P[m] = B[m] @ P[m + 1] @ B[m].T + _spd(rng, n, 0.01)
    t = 100.0 + dt * np.arange(epochs)
    return TrajectoryCovariance(t, P, B, np.zeros((epochs, 3)))


def _prior_covariance(kc, n, K):
    """Covariance implied by the factors (inverse of Σ AᵀA) over the pose pieces of K exposures."""
    nk = len(kc.knot_epochs)
    off = {("knot", j): j * n for j in range(nk)} | {("pose", k): nk * n + 6 * k for k in range(K)}
    D = nk * n + 6 * K
    L = np.zeros((D, D))
    for f in kc.factors:
        idx = np.concatenate([np.arange(off[p], off[p] + (n if p[0] == "knot" else 6)) for p in f.pieces])
        L[np.ix_(idx, idx)] += f.A.T @ f.A
    return np.linalg.inv(L)[nk * n:, nk * n:]


@pytest.mark.parametrize("spacing", [1.0, 3.0, 100.0])
def test_factors_reproduce_the_chain_joint_covariance(spacing):
    chain = synthetic_chain()
    n = chain.n
    rng = np.random.default_rng(1)
    # exposures near stored epochs, up to 0.04 s off (the chain carries the offset by the velocity error)
    ex = chain.t[[3, 4, 6, 8, 9, 12, 15, 20, 21, 30, 35]] + rng.uniform(-0.04, 0.04, 11)
    jit = np.array([_spd(rng, 6, 1e-4) for _ in ex])
    kc = knot_chain(chain, ex, spacing, jit)
    C = _prior_covariance(kc, n, len(ex))
    expect = chain.pose_covariance(ex)
    for k in range(len(ex)):
        expect[6 * k:6 * k + 6, 6 * k:6 * k + 6] += jit[k]
    d = np.sqrt(np.diag(expect))
    assert np.abs((C - expect) / np.outer(d, d)).max() < 1e-8
    assert not any(e in set(kc.exposure_epochs) for e in kc.knot_epochs)  # knots are not exposures


def test_joint_states_match_the_chain_pose_covariance():
    chain = synthetic_chain(2)
    ep = np.array([0, 5, 6, 20])
    S = np.zeros((6, chain.n))
    S[np.arange(6), POSE_INDEX] = 1.0
    full = joint_states(chain, ep)
    sel = np.concatenate([i * chain.n + np.array(POSE_INDEX) for i in range(len(ep))])
    np.testing.assert_allclose(full[np.ix_(sel, sel)], chain.epoch_pose_covariance(ep, S), rtol=1e-12, atol=1e-14)


def test_knots_and_refusals():
    chain = synthetic_chain()
    ex = chain.t[[3, 4, 6]]
    k = choose_knots(chain, ex, 1.0)
    assert k[0] == 0 and k[-1] == len(chain.t) - 1
    with pytest.raises(ValueError, match="no epoch of the trajectory's error chain"):
        knot_chain(chain, ex + 0.2, 1.0)
    with pytest.raises(ValueError, match="strictly increasing"):
        knot_chain(chain, ex[::-1], 1.0)


def test_cost_jacobian_matches_differences():
    from mmsba.geometry.rotations import ENU_FROM_NED, matrix_to_quat_xyzw, rpy_to_matrix

    chain = synthetic_chain(3)
    ex = chain.t[[3, 5]]
    kc = knot_chain(chain, ex, 100.0)
    f = next(f for f in kc.factors if any(p[0] == "pose" for p in f.pieces))
    rng = np.random.default_rng(4)
    navs, Ms, params = [], [], []
    for kind, _ in f.pieces:
        if kind == "pose":
            rpy = rng.normal(0, 0.3, 3)
            M_ned = np.eye(3) @ ENU_FROM_NED
            pos = rng.normal(0, 5, 3)
            navs.append((pos, rpy, M_ned))
            Ms.append(np.linalg.qr(rng.normal(size=(6, 6)))[0])
            R_wb = M_ned @ rpy_to_matrix(*(rpy + rng.normal(0, 0.01, 3)))
            q = matrix_to_quat_xyzw(R_wb.T)
            params.append(np.concatenate([q, -R_wb.T @ (pos + rng.normal(0, 0.1, 3))]))
        else:
            params.append(rng.normal(0, 0.1, chain.n))
    cost = ChainFactorCost(f, navs, np.array(Ms), chain.n)
    rows = f.A.shape[0]
    r0 = np.zeros(rows)
    jac = [np.zeros(rows * len(p)) for p in params]
    cost.Evaluate(params, r0, jac)
    for b, p in enumerate(params):
        num = np.zeros((rows, len(p)))
        for j in range(len(p)):
            h = 1e-7
            pp = [q.copy() for q in params]
            pm = [q.copy() for q in params]
            pp[b][j] += h
            pm[b][j] -= h
            rp, rm = np.zeros(rows), np.zeros(rows)
            cost.Evaluate(pp, rp, None)
            cost.Evaluate(pm, rm, None)
            num[:, j] = (rp - rm) / (2 * h)
        np.testing.assert_allclose(jac[b].reshape(rows, len(p)), num, rtol=1e-5, atol=1e-5 * np.abs(num).max())
