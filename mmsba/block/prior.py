"""The trajectory as a sparse prior of the block adjustment: the smoother's error-state chain on knots.

The smoothed error e (full state: position, velocity, attitude, biases, …; ``trajectory_cov.npz``) is a
Markov chain backwards in time, ``e_m = B_m e_{m+1} + w_m`` with w_m orthogonal to every later error.
Pose errors alone are not Markov, so the prior keeps the **full state on knots** t_0 < t_1 < … (stored
chain epochs away from the exposures) and only the pose part at the exposures. With every exposure between
two knots, the joint density factorizes exactly:

    p(x_0 … x_K, poses) = p(x_K) · Π_j p(x_j | x_{j+1}) · Π_j p(poses in (t_j, t_{j+1}) | x_j, x_{j+1})

(the poses inside an interval depend on the rest only through its two bracketing full states). Every
factor is a Gaussian computed from the chain's exact covariances (``Cov(e_i, e_k) = B_i … B_{k−1} P_k``)
and whitened, so the prior is the chain's joint distribution over all exposures, stored as K + 1 + K
dense but small factors (a band in time), never as a covariance over all epochs. The knot spacing changes
the cost (unknowns: 21 per knot; factor size: 6 per exposure of an interval), not the result.

Exposure-time jitter (σ_t, the project's ``exposure_time_sigma_s``) adds ``σ_t² ṗ ṗᵀ`` to each exposure's
pose error, independent between exposures: exact here, as every exposure sits inside one interval factor.

Coordinates: the chain's error is estimate − truth in ECEF (position dr, attitude psi: ``C_est = (I +
[psi×]) C_true``). An exposure's pose unknown is compared with the trajectory through
:func:`mmsba.adjust.tangent.body_pose_error` (block − navigation, in E, N, U, roll, pitch, heading), so
the chain's pose error at that exposure is ``−M_k · body_pose_error`` with M_k the map from trajectory
parameters to ``[dr, psi]`` (ECEF) at the navigation pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyceres

from mmsba.adjust.tangent import ambient_jacobian, body_pose_error, body_pose_error_jacobian
from mmsba.io.trajectory_cov import SNAP_S, TrajectoryCovariance

#: eigenvalues of a factor's (Jacobi-scaled) covariance below this are raised to it: directions the chain
#: determines to ~1e-6 of their marginal sigma (a constant scale factor between neighbouring epochs)
EIG_FLOOR = 1e-12


@dataclass
class ChainFactor:
    """One whitened Gaussian factor r = W (z − mean-map), as r = A z with z the stacked pieces:
    ``pieces`` lists (kind, index): ("knot", j) a full state of knot j (n numbers), ("pose", k) the pose
    error [dr, psi] (ECEF) of exposure k (6 numbers)."""

    pieces: list[tuple[str, int]]
    A: np.ndarray


@dataclass
class KnotChain:
    """Knots (chain epoch indices and times), the factors, the exposures' epochs, intervals and state rows."""

    knot_epochs: np.ndarray
    knot_times: np.ndarray
    exposure_epochs: np.ndarray
    factors: list[ChainFactor]
    n: int
    interval_of_exposure: np.ndarray
    #: (K, 6, n) per exposure: its epoch's full state → its pose error [dr, psi] ECEF (exposure_rows)
    exposure_rows: np.ndarray


def whiten(cov: np.ndarray, what: str) -> np.ndarray:
    """W with W C Wᵀ = I (symmetric, Jacobi-scaled eigen-decomposition; tiny eigenvalues floored)."""
    cov = 0.5 * (cov + cov.T)
    d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    R = cov / np.outer(d, d)
    lam, V = np.linalg.eigh(R)
    if lam.min() < -1e-6 * max(1.0, lam.max()):
        raise ValueError(f"{what}: the chain's covariance is not positive semidefinite (eigenvalue {lam.min():.3g})")
    lam = np.maximum(lam, EIG_FLOOR * lam.max())
    return (V / np.sqrt(lam)).T / d[None, :]


def joint_states(chain: TrajectoryCovariance, epochs: np.ndarray) -> np.ndarray:
    """Joint covariance (U n × U n) of the full error states at sorted stored epochs."""
    used = np.asarray(epochs, int)
    U, n = len(used), chain.n
    C = np.empty((n * U, n * U))
    L = np.zeros((n * U, n))  # row block a: B_{u_a} … B_{u_b − 1} for the current epoch b
    for b in range(U):
        if b > 0:
            Pi = chain.B[used[b - 1]]
            for k in range(used[b - 1] + 1, used[b]):
                Pi = Pi @ chain.B[k]
            L[:n * b] = L[:n * b] @ Pi
        L[n * b:n * b + n] = np.eye(n)
        col = L[:n * (b + 1)] @ chain.P[used[b]]  # Cov(e_a, e_b), a <= b
        C[:n * (b + 1), n * b:n * b + n] = col
        C[n * b:n * b + n, :n * (b + 1)] = col.T
    return C


def exposure_rows(chain: TrajectoryCovariance, times: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """The stored epoch of every time (within SNAP_S) and the map (K, 6, n) of its full error state to the
    pose error [dr, psi] (ECEF) at the time (:meth:`TrajectoryCovariance.time_rows`: the position error
    carried over the offset by the velocity error), or ValueError naming the first time without an epoch."""
    times = np.asarray(times, float)
    slots, G = chain.time_rows(times)
    bad = np.flatnonzero(np.abs(chain.t[slots[:, 0]] - times) > SNAP_S)
    if bad.size:
        raise ValueError(f"{what}: exposure time {times[bad[0]]:.3f} s has no epoch of the trajectory's error chain "
                         f"within {SNAP_S} s ({bad.size} exposure(s) so): the chain must be written at the "
                         "exposures (mmsba nav with the project's images; the simulator does)")
    return slots[:, 0], G[:, 0]


def choose_knots(chain: TrajectoryCovariance, exposure_times: np.ndarray, spacing_s: float) -> np.ndarray:
    """Stored epochs to hold full states: the chain's first and last epoch and, between, epochs at least
    ``spacing_s`` apart that are not exposures (at least 0.2 s from every exposure)."""
    t = chain.t
    ex = np.sort(exposure_times)
    k = np.clip(np.searchsorted(ex, t), 1, len(ex) - 1)
    dist = np.minimum(np.abs(t - ex[k - 1]), np.abs(t - ex[k]))
    cand = np.flatnonzero(dist > 0.2)
    knots = [0] if dist[0] > 0.2 or t[0] < ex[0] - 0.2 else []
    if not knots:
        raise ValueError("block BA: the trajectory's error chain must start before the first exposure")
    for c in cand:
        if t[c] - t[knots[-1]] >= spacing_s and t[c] < ex[-1]:
            knots.append(int(c))
    last = len(t) - 1
    if t[last] <= ex[-1] + 0.2:
        raise ValueError("block BA: the trajectory's error chain must end after the last exposure")
    knots.append(last)
    return np.array(sorted(set(knots)), int)


def knot_chain(chain: TrajectoryCovariance, exposure_times: np.ndarray, knot_spacing_s: float,
               jitter_cov: np.ndarray | None = None, M: np.ndarray | None = None) -> KnotChain:
    """The factors of the exact chain prior over the exposures (sorted times, K,).

    ``jitter_cov`` (K, 6, 6): exposure-time jitter in [dr, psi] ECEF, added per exposure."""
    ex_t = np.asarray(exposure_times, float)
    if np.any(np.diff(ex_t) <= 0):
        raise ValueError("block BA: exposure times must be strictly increasing")
    ex_ep, ex_rows = exposure_rows(chain, ex_t, "block BA")
    knots = choose_knots(chain, ex_t, knot_spacing_s)
    n = chain.n
    interval = np.searchsorted(chain.t[knots], ex_t) - 1
    factors: list[ChainFactor] = []
    # p(x_K)
    PK = chain.P[knots[-1]]
    factors.append(ChainFactor([("knot", len(knots) - 1)], whiten(PK, "last knot")))
    for j in range(len(knots) - 1):
        a, b = knots[j], knots[j + 1]
        inside = np.flatnonzero(interval == j)
        ep = np.concatenate([[a], ex_ep[inside], [b]])
        if np.any(np.diff(ep) <= 0):
            raise ValueError("block BA: two exposures share one epoch of the trajectory's error chain")
        C = joint_states(chain, ep)
        m = len(inside)
        zi = np.r_[np.arange(n), (m + 1) * n + np.arange(n)]  # x_a, x_b
        Gp = np.zeros((6 * m, (m + 2) * n))  # the exposures' pose errors from their epochs' full states
        for i, k in enumerate(inside):
            Gp[6 * i:6 * i + 6, (1 + i) * n:(2 + i) * n] = ex_rows[k]
        Czz = C[np.ix_(zi, zi)]
        # p(x_a | x_b): x_a − G x_b, G = C_ab C_bb⁻¹
        Caa, Cab, Cbb = C[:n, :n], C[:n, zi[n:]], C[np.ix_(zi[n:], zi[n:])]
        G = np.linalg.solve(Cbb, Cab.T).T
        Q = Caa - G @ Cab.T
        W = whiten(Q, f"knot {j}")
        factors.append(ChainFactor([("knot", j), ("knot", j + 1)], np.hstack([W, -W @ G])))
        if m == 0:
            continue
        # p(poses | x_a, x_b): p − H z, H = C_pz C_zz⁻¹
        Cpz = Gp @ C[:, zi]
        H = np.linalg.solve(Czz, Cpz.T).T
        Cc = Gp @ C @ Gp.T - H @ Cpz.T
        if jitter_cov is not None:
            for i, k in enumerate(inside):
                Cc[6 * i:6 * i + 6, 6 * i:6 * i + 6] += jitter_cov[k]
        W = whiten(Cc, f"exposures between knots {j} and {j + 1}")
        factors.append(ChainFactor([("knot", j)] + [("pose", int(k)) for k in inside] + [("knot", j + 1)],
                                   np.hstack([-W @ H[:, :n], W, -W @ H[:, n:]])))
    return KnotChain(knots, chain.t[knots], ex_ep, factors, n, interval, ex_rows)


class ChainFactorCost(pyceres.CostFunction):
    """A :class:`ChainFactor` as a Ceres cost: r = A z over pose blocks (``body_from_world``, 7 numbers) and
    knot blocks (n numbers); a pose piece is z_k = −M_k body_pose_error(block, nav_k) (analytic Jacobian)."""

    def __init__(self, factor: ChainFactor, nav: list, M: np.ndarray, n: int):
        pyceres.CostFunction.__init__(self)
        self.factor = factor
        self.nav = nav  # per pose piece (position, rpy, world_from_ned)
        self.M = M  # per pose piece (6, 6)
        sizes, cols = [], []
        off = 0
        for kind, _ in factor.pieces:
            s = 6 if kind == "pose" else n
            cols.append(slice(off, off + s))
            off += s
            sizes.append(7 if kind == "pose" else s)
        if off != factor.A.shape[1]:
            raise ValueError("ChainFactorCost: columns do not match the pieces")
        self.cols = cols
        self.set_num_residuals(factor.A.shape[0])
        self.set_parameter_block_sizes(sizes)

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802  (pyceres API)
        A = self.factor.A
        r = np.zeros(A.shape[0])
        ip = 0
        for b, ((kind, _), cols) in enumerate(zip(self.factor.pieces, self.cols, strict=True)):
            x = np.asarray(parameters[b], dtype=float)
            if kind == "pose":
                nav = self.nav[ip]
                M = self.M[ip]
                ip += 1
                r += A[:, cols] @ (-M @ body_pose_error(x, *nav))
                if jacobians is not None and jacobians[b] is not None:
                    D = ambient_jacobian(body_pose_error_jacobian(x, nav[2]), x)
                    jacobians[b][:] = (-(A[:, cols] @ M) @ D).ravel()
            else:
                r += A[:, cols] @ x
                if jacobians is not None and jacobians[b] is not None:
                    jacobians[b][:] = A[:, cols].ravel()
        residuals[:] = r
        return True
