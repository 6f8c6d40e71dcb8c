"""The smoother's error chain (trajectory_cov.npz): cross-covariances between epochs against an
independent computation (the batch posterior of a small linear-Gaussian problem), decimation, time
interpolation, the file round trip and its validation."""

import numpy as np
import pytest

from mmsba.io.errors import InputError
from mmsba.io.trajectory_cov import (
    TrajectoryCovariance,
    read_trajectory_cov,
    sidecar_path,
    write_trajectory_cov,
)
from mmsba.nav.ekf import EpochStore
from mmsba.nav.smoother import rts_smooth

N_STATES = 15


def _linear_problem(seed=0, N=40):
    """A random 15-state linear system with position-like measurements of 3 states at some
    epochs; returns the filter's EpochStore (as ForwardFilter fills it) and the batch posterior
    covariance of all states (N·9 × N·9), the independent reference."""
    rng = np.random.default_rng(seed)
    n = N_STATES
    Phi = [np.eye(n) + 0.1 * rng.standard_normal((n, n)) / np.sqrt(n) for _ in range(N - 1)]
    Q = []
    for _ in range(N - 1):
        G = 0.1 * rng.standard_normal((n, n))
        Q.append(G @ G.T + 1e-3 * np.eye(n))
    P0 = np.diag(rng.uniform(0.5, 2.0, n))
    H = np.zeros((3, n))
    H[:, 0:3] = np.eye(3)
    H[:, 6:9] += 0.3 * rng.standard_normal((3, 3))  # measurements see the attitude-like states too
    R = np.eye(3) * 0.2
    measured = np.array([k % 4 == 0 and k > 0 and not (15 < k < 30) for k in range(N)])  # an "outage"
    store = EpochStore(N, n)
    store.x[:, 6:15] = np.eye(3).reshape(9)  # nominal attitude: identity
    P = P0.copy()
    store.P[0] = store.Pm[0] = P
    for e in range(1, N):
        Pm = Phi[e - 1] @ P @ Phi[e - 1].T + Q[e - 1]
        store.A[e - 1] = np.linalg.solve(Pm, Phi[e - 1] @ P).T
        store.Pm[e] = Pm
        P = Pm
        if measured[e]:
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
            IKH = np.eye(n) - K @ H
            P = IKH @ P @ IKH.T + K @ R @ K.T
        store.P[e] = P
        store.t[e] = e * 0.5
    # batch information matrix of the stacked states
    Lam = np.zeros((N * n, N * n))
    Lam[:n, :n] += np.linalg.inv(P0)
    for k in range(N - 1):
        Qi = np.linalg.inv(Q[k])
        J = np.zeros((n, N * n))
        J[:, k * n:(k + 1) * n] = -Phi[k]
        J[:, (k + 1) * n:(k + 2) * n] = np.eye(n)
        Lam += J.T @ Qi @ J
    for k in range(N):
        if measured[k]:
            Lam[k * n:(k + 1) * n, k * n:(k + 1) * n] += H.T @ np.linalg.inv(R) @ H
    return store, np.linalg.inv(Lam)


def _pose_block(joint, epochs):
    idx = np.concatenate([[N_STATES * e + i for i in (0, 1, 2, 6, 7, 8)] for e in epochs])
    return joint[np.ix_(idx, idx)]


def test_chain_matches_batch_posterior_at_stored_and_decimated_epochs():
    store, joint = _linear_problem()
    chain_ep = np.arange(0, 40, 3)  # decimated: gains composed over the skipped epochs
    sol = rts_smooth(store, chain_epochs=chain_ep)
    ch = sol.chain
    np.testing.assert_array_equal(ch.t, store.t[np.unique(np.append(chain_ep, 39))])
    tc = TrajectoryCovariance(ch.t, ch.P, ch.B, ch.r_ecef)
    got = tc.pose_covariance(ch.t)
    ref = _pose_block(joint, np.unique(np.append(chain_ep, 39)))
    scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
    assert np.abs(got - ref).max() / scale.max() < 1e-9
    # correlations far apart in time (across the "outage") are not negligible: the test is not trivial
    off = np.abs(ref[:6, -6:]).max() / scale[:6, -6:].max()
    assert off > 1e-3
    # marginals agree with the full computation and with the smoother's own covariances
    marg = tc.pose_marginals(ch.t)
    for k in range(len(ch.t)):
        np.testing.assert_allclose(marg[k], got[6 * k:6 * k + 6, 6 * k:6 * k + 6], rtol=1e-10, atol=1e-14)


def test_interpolated_times_are_linear_combinations_of_epoch_errors():
    store, joint = _linear_problem(seed=3)
    chain_ep = np.arange(0, 40, 5)
    ch = rts_smooth(store, chain_epochs=chain_ep).chain
    tc = TrajectoryCovariance(ch.t, ch.P, ch.B, ch.r_ecef)
    times = np.array([ch.t[1] + 0.3 * (ch.t[2] - ch.t[1]), ch.t[2], ch.t[6] + 0.8 * (ch.t[7] - ch.t[6])])
    got = tc.pose_covariance(times)
    # reference: e(t) = (1 - w) e_m + w e_{m+1} with the batch posterior of the bracketing epochs
    ep = np.unique(np.append(chain_ep, 39))
    W = np.zeros((18, 6 * len(ep)))
    for i, t in enumerate(times):
        m = min(np.searchsorted(ch.t, t, side="right") - 1, len(ep) - 2)
        w = (t - ch.t[m]) / (ch.t[m + 1] - ch.t[m])
        W[6 * i:6 * i + 6, 6 * m:6 * m + 6] += (1 - w) * np.eye(6)
        W[6 * i:6 * i + 6, 6 * (m + 1):6 * (m + 2)] += w * np.eye(6)
    ref = W @ _pose_block(joint, ep) @ W.T
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())


def test_rotation_into_mapping_axes():
    store, joint = _linear_problem(seed=1)
    ch = rts_smooth(store, chain_epochs=np.arange(0, 40, 4)).chain
    tc = TrajectoryCovariance(ch.t, ch.P, ch.B, ch.r_ecef)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.3, -1.0, 2.0]).as_matrix()
    T = np.kron(np.eye(2 * 3), R)  # blockdiag(R, R) per time, 3 times
    got = tc.pose_covariance(ch.t[:3], R)
    np.testing.assert_allclose(got, T @ tc.pose_covariance(ch.t[:3]) @ T.T, atol=1e-12)


def test_round_trip_and_validation(tmp_path):
    store, _ = _linear_problem(seed=2)
    ch = rts_smooth(store, chain_epochs=np.arange(0, 40, 2)).chain
    tc = TrajectoryCovariance(ch.t, ch.P, ch.B, ch.r_ecef, source="test")
    path = sidecar_path(tmp_path / "trajectory.csv")
    assert path.name == "trajectory_cov.npz"
    write_trajectory_cov(path, tc)
    back = read_trajectory_cov(path)
    for a in ("t", "P", "B", "r_ecef"):
        np.testing.assert_array_equal(getattr(back, a), getattr(tc, a))
    assert back.source == "test" and len(back.state_names) == N_STATES
    # bad files name the file and the array
    bad = TrajectoryCovariance(ch.t[::-1].copy(), ch.P, ch.B, ch.r_ecef)
    write_trajectory_cov(tmp_path / "bad.npz", bad)
    with pytest.raises(InputError, match=r"bad.npz.*'time'"):
        read_trajectory_cov(tmp_path / "bad.npz")
    P = ch.P.copy()
    P[3, 0, 0] = -1.0
    write_trajectory_cov(tmp_path / "neg.npz", TrajectoryCovariance(ch.t, P, ch.B, ch.r_ecef))
    with pytest.raises(InputError, match=r"neg.npz.*positive definite at epoch 3"):
        read_trajectory_cov(tmp_path / "neg.npz")
    write_trajectory_cov(tmp_path / "short.npz", TrajectoryCovariance(ch.t, ch.P, ch.B[:-1], ch.r_ecef))
    with pytest.raises(InputError, match=r"'B'"):
        read_trajectory_cov(tmp_path / "short.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        read_trajectory_cov(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="outside"):
        back.pose_covariance([ch.t[-1] + 1.0])


def test_times_near_an_epoch_carry_its_velocity_error():
    """A time within SNAP_S of a stored epoch: δr(t) = δr_m + (t − t_m) δv_m. Reference: a linear prior
    chain with exact constant-velocity error dynamics (x_{m+1} = Φ x_m + w_m, δr += Δt δv), whose joint
    covariance is built directly; the chain object holds only its P_m and backward gains B_m."""
    from mmsba.io.trajectory_cov import SNAP_S

    rng = np.random.default_rng(7)
    n, N, dt = N_STATES, 12, 1.0

    def phi(h):
        F = np.eye(n)
        F[0:3, 3:6] = h * np.eye(3)
        return F

    A = rng.standard_normal((n, n))
    P0 = A @ A.T / n + 0.5 * np.eye(n)
    G = 0.2 * rng.standard_normal((n, n))
    Q = G @ G.T + 1e-3 * np.eye(n)
    Q[0:3, :] = Q[:, 0:3] = 0.0  # no noise on the position error itself: δr moves only through δv
    Q[0:3, 0:3] = 1e-6 * np.eye(3)
    T = np.zeros((N * n, N * n))  # x = T [x0, w_0 … w_{N−2}] (unit blocks on the noise)
    for m in range(N):
        for j in range(m + 1):
            T[m * n:(m + 1) * n, j * n:(j + 1) * n] = np.linalg.matrix_power(phi(dt), m - j)
    D = np.zeros((N * n, N * n))
    D[:n, :n] = P0
    for j in range(1, N):
        D[j * n:(j + 1) * n, j * n:(j + 1) * n] = Q
    joint = T @ D @ T.T
    P = np.array([joint[m * n:(m + 1) * n, m * n:(m + 1) * n] for m in range(N)])
    B = np.array([P[m] @ phi(dt).T @ np.linalg.inv(P[m + 1]) for m in range(N - 1)])
    t = 500.0 + dt * np.arange(N)
    tc = TrajectoryCovariance(t, P, B, np.zeros((N, 3)))
    offs = [(2, 0.8 * SNAP_S), (5, -0.6 * SNAP_S), (9, 0.0)]
    times = np.array([t[m] + d for m, d in offs])
    W = np.zeros((6 * len(offs), N * n))
    for i, (m, d) in enumerate(offs):
        S = np.zeros((6, n))
        S[0:3, 0:3] = np.eye(3)
        S[3:6, 6:9] = np.eye(3)
        W[6 * i:6 * i + 6, m * n:(m + 1) * n] = S @ phi(d)
    ref = W @ joint @ W.T
    got = tc.pose_covariance(times)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    marg = tc.pose_marginals(times)
    for i in range(len(offs)):
        np.testing.assert_allclose(marg[i], ref[6 * i:6 * i + 6, 6 * i:6 * i + 6], rtol=1e-9, atol=1e-12)
    # the offset matters here: the same epochs without the velocity term differ by far more than the tolerance
    assert np.abs(got - tc.pose_covariance(t[[m for m, _ in offs]])).max() > 1e-3 * np.abs(ref).max()
