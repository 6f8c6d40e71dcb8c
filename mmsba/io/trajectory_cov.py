"""The trajectory's error chain (``trajectory_cov.npz``, beside ``trajectory.csv``): the navigation
smoother's full error-state covariance at chosen epochs and the composed smoother gains between them,
from which the joint covariance of the pose errors at any set of times follows.

Error state (the filter's, :mod:`mmsba.nav.ekf`): e = estimate − truth in ECEF axes, SI units; the pose
part is δr (body origin position, m) and ψ (attitude, rad, left/world-side: C_est = (I + [ψ×]) C_true
with C = R_ecef_from_body). For epochs i < j the smoothed errors correlate as

    Cov(e_i, e_j) = B_i B_{i+1} … B_{j−1} P_j,

exact for the linearised filter (see :mod:`mmsba.nav.smoother`). :meth:`TrajectoryCovariance.pose_covariance`
returns the joint covariance of the 6-DOF pose errors ``[δp (3), ε (3)]`` at any times in the
*mapping frame's* axes: δp = R_world_from_ecef δr (m), ε = R_world_from_ecef ψ (rad, world-side rotation
vector, R_world_from_body_est = exp([ε×]) R_world_from_body_true); between stored epochs the error is
interpolated linearly in time (e(t) = (1 − w) e_m + w e_{m+1}), so cross-covariances stay consistent;
a time within ``SNAP_S`` of a stored epoch t_m takes that epoch's error carried over the offset by its
velocity error, δr(t) = δr_m + (t − t_m) δv_m, ψ(t) = ψ_m (:meth:`TrajectoryCovariance.time_rows`). The
offset matters: an exposure sits up to half an IMU interval from the epoch that stores it, and without the
δv term the pose errors of 406 exposures of a 10-minute outage had a joint NEES of 2.09 against the chain
(0.91 with it; the position error moves by δv · δt ≈ 0.5 mm there, beyond what the chain allows between
neighbouring exposures). ψ's own rate (gyro bias, ~1e-8 rad over 5 ms for a tactical IMU) is left out.

Errors shared by the pose updates of control-point feedback (:mod:`mmsba.nav.shared_errors`), optional:
the pose error at epoch m is the chain's plus ``S_m θ`` (``shared_S`` (M, 6, q), rows δr, ψ in ECEF),
θ (q,) named ``shared_names`` with covariance ``shared_cov``, independent of the chain's part; the
calibration errors among θ (``cal:<camera>:<param>``) are those of the calibration values
``shared_calibration_values`` (the ones DG must use for the cross-covariance to hold).
Format: docs/formats.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_npz
from mmsba.io.errors import InputError, load_npz

FORMAT = "mmsba-trajectory-cov/1"
#: the filter's error-state names (15 or the first 21)
STATE_NAMES = ("dr_x", "dr_y", "dr_z", "dv_x", "dv_y", "dv_z", "psi_x", "psi_y", "psi_z",
               "dbg_x", "dbg_y", "dbg_z", "dba_x", "dba_y", "dba_z",
               "dsg_x", "dsg_y", "dsg_z", "dsa_x", "dsa_y", "dsa_z")
POSE_INDEX = (0, 1, 2, 6, 7, 8)
#: a time this close (s) to a stored epoch takes that epoch's error (the chain is written at the filter
#: epochs nearest the exposures, at most half the 10 Hz epoch spacing away)
SNAP_S = 0.06
ERROR_DEFINITION = ("estimate minus truth, ECEF axes, SI; dr = body-origin position (m), psi = world-side "
                    "rotation vector (rad): C_est = (I + [psi x]) C_true, C = R_ecef_from_body")


def sidecar_path(trajectory_path: str | Path) -> Path:
    """``…/trajectory.csv`` → ``…/trajectory_cov.npz``."""
    p = Path(trajectory_path)
    return p.with_name(p.stem + "_cov.npz")


@dataclass
class SharedPart:
    """The shared part of the pose errors: ``S`` (M, 6, q) ECEF rows [δr, ψ] per chain epoch, ``cov``
    (q, q) of θ, ``names`` (q,), ``calibration`` camera → (6,) values the calibration errors refer to."""

    S: np.ndarray
    cov: np.ndarray
    names: list[str]
    calibration: dict = field(default_factory=dict)


@dataclass
class TrajectoryCovariance:
    """The chain: epochs ``t`` (M,) GPS s increasing, ``P`` (M, n, n) smoothed error-state covariances,
    ``B`` (M − 1, n, n) composed smoother gains, ``r_ecef`` (M, 3) m body positions (reference only)."""

    t: np.ndarray
    P: np.ndarray
    B: np.ndarray
    r_ecef: np.ndarray
    state_names: tuple = field(default_factory=tuple)
    source: str = ""
    shared: SharedPart | None = None

    def __post_init__(self) -> None:
        if not self.state_names:
            self.state_names = STATE_NAMES[:self.n]

    @property
    def n(self) -> int:
        return int(self.P.shape[1])

    def __len__(self) -> int:
        return len(self.t)

    def _weights(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per time the two bracketing epochs (K, 2) and their linear weights (K, 2); a time within
        :data:`SNAP_S` of a stored epoch takes that epoch alone (weight 1 in the first slot)."""
        t = self.t
        if np.any(times < t[0] - 1e-9) or np.any(times > t[-1] + 1e-9):
            bad = times[(times < t[0] - 1e-9) | (times > t[-1] + 1e-9)][0]
            raise ValueError(f"time {bad:.3f} s is outside the trajectory covariance chain "
                             f"({t[0]:.3f} … {t[-1]:.3f} s)")
        m = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
        w = np.clip((times - t[m]) / (t[m + 1] - t[m]), 0.0, 1.0)
        slots, wts = np.stack([m, m + 1], 1), np.stack([1.0 - w, w], 1)
        near = np.where(times - t[m] <= t[m + 1] - times, m, m + 1)
        snap = np.abs(times - t[near]) <= SNAP_S
        slots[snap, 0], wts[snap, 0], wts[snap, 1] = near[snap], 1.0, 0.0
        return slots, wts

    def _rotation(self, world_from_ecef: np.ndarray | None) -> np.ndarray:
        R = np.eye(3) if world_from_ecef is None else np.asarray(world_from_ecef, float)
        S = np.zeros((6, self.n))
        S[0:3, 0:3] = R
        S[3:6, 6:9] = R
        return S

    def time_rows(self, times, world_from_ecef: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per time (K,) GPS s its two stored epochs (K, 2) and the maps G (K, 2, 6, n) of their full error
        states to the pose error ``[δp, ε]`` at the time (axes as in :meth:`pose_covariance`):
        ``e(t) = G[:, 0] e_{slot 0} + G[:, 1] e_{slot 1}``. Between epochs the linear weights; within
        ``SNAP_S`` of an epoch that epoch alone with its position error carried by its velocity error over
        the offset (``δp += (t − t_m) δv``)."""
        times = np.atleast_1d(np.asarray(times, float))
        slots, wts = self._weights(times)
        S = self._rotation(world_from_ecef)
        G = wts[:, :, None, None] * S
        if tuple(self.state_names[3:6]) != STATE_NAMES[3:6]:
            raise ValueError("trajectory covariance chain: states 3-5 are not the velocity error")
        snap = wts[:, 1] == 0.0
        dt = np.where(snap, times - self.t[slots[:, 0]], 0.0)
        G[:, 0, 0:3, 3:6] += dt[:, None, None] * S[None, 0:3, 0:3]
        return slots, G

    def _sweep_rows(self, ep: np.ndarray, G: np.ndarray) -> np.ndarray:
        """Joint covariance (6N, 6N) of ``G[i] e_{ep[i]}`` for epochs ``ep`` sorted (repeats allowed)."""
        N, n = len(ep), self.n
        C = np.empty((6 * N, 6 * N))
        L = np.zeros((6 * N, n))  # row block a: G_a B_{ep_a} … B_{ep_b − 1}, for the current b
        for b in range(N):
            if b > 0 and ep[b] != ep[b - 1]:
                Pi = self.B[ep[b - 1]]
                for k in range(ep[b - 1] + 1, ep[b]):
                    Pi = Pi @ self.B[k]
                L[:6 * b] = L[:6 * b] @ Pi
            L[6 * b:6 * b + 6] = G[b]
            col = L[:6 * (b + 1)] @ (self.P[ep[b]] @ G[b].T)  # Cov(row a, row b), a <= b
            C[:6 * (b + 1), 6 * b:6 * b + 6] = col
            C[6 * b:6 * b + 6, :6 * (b + 1)] = col.T
        return C

    def pose_covariance(self, times, world_from_ecef: np.ndarray | None = None) -> np.ndarray:
        """Joint covariance (6K, 6K) of the pose errors ``[δp, ε]`` at ``times`` (K,) GPS s, in the axes
        ``world_from_ecef`` rotates into (a MappingFrame's ``ecef_from_world.T``; ECEF when None).
        Block (i, j) is Cov(pose error at times[i], pose error at times[j])."""
        import scipy.sparse as sp
        from threadpoolctl import threadpool_limits

        times = np.atleast_1d(np.asarray(times, float))
        K = len(times)
        slots, G = self.time_rows(times, world_from_ecef)
        owner, slot = np.nonzero(np.abs(G).sum(axis=(2, 3)) > 0.0)
        ep = slots[owner, slot]
        order = np.lexsort((owner, ep))
        owner, ep, Gs = owner[order], ep[order], G[owner[order], slot[order]]
        with threadpool_limits(limits=1, user_api="blas"):  # many small products: threads only cost here
            Cg = self._sweep_rows(ep, Gs)
        rows = (6 * owner[:, None] + np.arange(6)[None, :]).ravel()
        A = sp.csr_matrix((np.ones(len(rows)), (rows, np.arange(len(rows)))), shape=(6 * K, len(rows)))
        out = np.asarray((A @ (A @ Cg).T).T)
        if self.shared is not None:
            F = self.shared_factor(times, world_from_ecef)
            out = out + F @ self.shared.cov @ F.T
        return 0.5 * (out + out.T)

    def shared_factor(self, times, world_from_ecef: np.ndarray | None = None) -> np.ndarray | None:
        """(6K, q): the pose errors' sensitivity to the shared errors θ at ``times`` (interpolated like the
        errors), rows [δp, ε] in the axes ``world_from_ecef`` rotates into; None without a shared part."""
        if self.shared is None:
            return None
        times = np.atleast_1d(np.asarray(times, float))
        slots, wts = self._weights(times)
        S = self.shared.S
        F = wts[:, 0, None, None] * S[slots[:, 0]] + wts[:, 1, None, None] * S[np.minimum(slots[:, 1], len(S) - 1)]
        R = np.eye(3) if world_from_ecef is None else np.asarray(world_from_ecef, float)
        F = np.concatenate([R @ F[:, :3], R @ F[:, 3:]], axis=1)
        return F.reshape(6 * len(times), -1)

    def epoch_pose_covariance(self, epochs: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """Joint covariance (6U, 6U) of ``S e`` (default: the ECEF pose errors) at stored epochs
        ``epochs`` (sorted indices), by one forward sweep of the chain."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):  # many small products: threads only cost here
            return self._sweep(np.asarray(epochs, int), self._rotation(None) if S is None else S)

    def _sweep(self, used: np.ndarray, S: np.ndarray) -> np.ndarray:
        return self._sweep_rows(used, np.broadcast_to(S, (len(used),) + S.shape))

    def pose_marginals(self, times, world_from_ecef: np.ndarray | None = None) -> np.ndarray:
        """Per-time 6×6 covariances (K, 6, 6) of ``[δp, ε]`` (the diagonal blocks of :meth:`pose_covariance`)."""
        times = np.atleast_1d(np.asarray(times, float))
        slots, G = self.time_rows(times, world_from_ecef)
        m = slots[:, 0]
        m2 = np.minimum(m + 1, len(self.t) - 1)  # a snapped last epoch has no second slot (G 0)
        G0, G1 = G[:, 0], G[:, 1]
        tr = np.swapaxes
        C = G0 @ self.B[np.minimum(m, len(self.t) - 2)] @ self.P[m2] @ tr(G1, 1, 2)
        out = G0 @ self.P[m] @ tr(G0, 1, 2) + G1 @ self.P[m2] @ tr(G1, 1, 2) + C + tr(C, 1, 2)
        if self.shared is not None:
            F = self.shared_factor(times, world_from_ecef).reshape(len(times), 6, -1)
            out = out + F @ self.shared.cov @ np.swapaxes(F, 1, 2)
        return out


def write_trajectory_cov(path: str | Path, chain: TrajectoryCovariance) -> None:
    """Write the chain as an ``.npz`` (atomic; see docs/formats.md)."""
    extra = {}
    if chain.shared is not None:
        sp = chain.shared
        cams = sorted(sp.calibration)
        extra = {"shared_S": sp.S, "shared_cov": sp.cov, "shared_names": np.array(sp.names, dtype=str),
                 "shared_calibration_cameras": np.array(cams, dtype=str),
                 "shared_calibration_values": np.array([sp.calibration[c] for c in cams]).reshape(-1, 6)}
    write_npz(path, format=np.array(FORMAT), time=chain.t, P=chain.P, B=chain.B, r_ecef=chain.r_ecef,
              state_names=np.array(chain.state_names), pose_index=np.array(POSE_INDEX),
              error_definition=np.array(ERROR_DEFINITION), source=np.array(chain.source), **extra)


def read_trajectory_cov(path: str | Path) -> TrajectoryCovariance:
    """Read and validate ``trajectory_cov.npz``: names the file and the array (and epoch) at fault."""
    path = Path(path)
    z = load_npz(path, ("time", "P", "B", "r_ecef", "state_names", "pose_index"), FORMAT)
    t, P, B, r = (np.asarray(z[k], float) for k in ("time", "P", "B", "r_ecef"))
    names = tuple(str(s) for s in z["state_names"])
    pose_index = tuple(int(i) for i in z["pose_index"])
    source = str(z["source"]) if "source" in z else ""
    shared = _read_shared(path, z, len(t))
    M = len(t)
    if t.ndim != 1 or M < 2:
        raise InputError(path, "time must be a vector of at least two epochs", column="time")
    n = P.shape[1] if P.ndim == 3 else -1
    if P.shape != (M, n, n) or n < 9:
        raise InputError(path, f"P must be (epochs, n, n) with n >= 9, got {P.shape}", column="P")
    if B.shape != (M - 1, n, n):
        raise InputError(path, f"B must be ({M - 1}, {n}, {n}), got {B.shape}", column="B")
    if r.shape != (M, 3):
        raise InputError(path, f"r_ecef must be ({M}, 3), got {r.shape}", column="r_ecef")
    if len(names) != n or pose_index != POSE_INDEX:
        raise InputError(path, f"state_names must list the {n} states and pose_index be {POSE_INDEX}",
                         column="state_names")
    for k, a in (("time", t), ("P", P), ("B", B), ("r_ecef", r)):
        bad = np.flatnonzero(~np.isfinite(a.reshape(len(a), -1)).all(1))
        if bad.size:
            raise InputError(path, f"non-finite values at epoch {bad[0]}", column=k)
    dt = np.flatnonzero(np.diff(t) <= 0)
    if dt.size:
        raise InputError(path, f"time does not increase at epoch {dt[0] + 1}", column="time")
    asym = np.abs(P - np.swapaxes(P, 1, 2)).max(axis=(1, 2)) > 1e-9 * np.abs(P).max(axis=(1, 2))
    if asym.any():
        raise InputError(path, f"P is not symmetric at epoch {np.flatnonzero(asym)[0]}", column="P")
    pose = P[:, list(POSE_INDEX)][:, :, list(POSE_INDEX)]
    ev = np.linalg.eigvalsh(pose)
    neg = np.flatnonzero(ev[:, 0] <= 0)
    if neg.size:
        raise InputError(path, f"pose covariance not positive definite at epoch {neg[0]}", column="P")
    return TrajectoryCovariance(t, P, B, r, names, source, shared)


def _read_shared(path: Path, z, M: int) -> SharedPart | None:
    keys = ("shared_S", "shared_cov", "shared_names", "shared_calibration_cameras", "shared_calibration_values")
    if not any(k in z for k in keys):
        return None
    for k in keys:
        if k not in z:
            raise InputError(path, f"missing array '{k}' (the shared-error part is incomplete)", column=k)
    S, cov, vals = (np.asarray(z[k], float) for k in ("shared_S", "shared_cov", "shared_calibration_values"))
    names = [str(x) for x in z["shared_names"]]
    cams = [str(x) for x in z["shared_calibration_cameras"]]
    q = len(names)
    if S.shape != (M, 6, q):
        raise InputError(path, f"shared_S must be ({M}, 6, {q}), got {S.shape}", column="shared_S")
    if cov.shape != (q, q) or vals.shape != (len(cams), 6):
        raise InputError(path, f"shared_cov must be ({q}, {q}) and shared_calibration_values ({len(cams)}, 6)",
                         column="shared_cov")
    for k, a in (("shared_S", S), ("shared_cov", cov), ("shared_calibration_values", vals)):
        if not np.all(np.isfinite(a)):
            raise InputError(path, "non-finite values", column=k)
    if q and np.linalg.eigvalsh(0.5 * (cov + cov.T))[0] < -1e-12 * max(np.abs(cov).max(), 1e-300):
        raise InputError(path, "not positive semi-definite", column="shared_cov")
    return SharedPart(S, 0.5 * (cov + cov.T), names, {c: vals[i] for i, c in enumerate(cams)})
