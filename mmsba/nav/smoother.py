"""Rauch–Tung–Striebel fixed-interval smoother over the stored epochs of :class:`ForwardFilter`, and
the navigation solution (forward or smoothed) as arrays and as a trajectory table.

For the closed-loop error-state filter, with dx_{k+1} the correction applied at epoch k+1 (so that the
error of the *predicted* nominal state is the smoothed error of the filtered one plus dx_{k+1}):

    δx^s_k = A_k (δx^s_{k+1} + dx_{k+1}),   P^s_k = P⁺_k + A_k (P^s_{k+1} − P⁻_{k+1}) A_kᵀ,

and the smoothed nominal state is the filtered one corrected by δx^s_k, as in the filter's reset.

Time correlation of the smoothed errors (the *chain*): with e_k = x̂_{k|N} − x_k the smoothed error,
e_k = A_k e_{k+1} + w_k, where w_k = x̃_{k|k} − A_k x̃_{k+1|k} is orthogonal to e_j for all j > k (it is the
error of E[x_k | x_{k+1}, y_1..k], and y_{k+1..N} depend on x_k only through x_{k+1}). Hence, exactly
for the linearised model,

    Cov(e_i, e_j) = A_i A_{i+1} … A_{j−1} P^s_j        (i < j),

so storing P^s at chosen epochs m and the products B_m of the gains between consecutive chosen
epochs (B_m = A_{k_m} … A_{k_{m+1}−1}) keeps every cross-covariance between them exactly
(:class:`SmootherChain`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation

from mmsba.geometry.frames import ecef_from_enu_rotation
from mmsba.geometry.rotations import ENU_FROM_NED, matrix_to_rpy, rot_y, rot_z
from mmsba.nav.ekf import IA, IP, IV, EpochStore
from mmsba.nav.shared_errors import POSE_ROWS, SharedErrors, SharedTracker


@dataclass
class NavSolution:
    """Navigation solution at epochs ``t`` (N,) GPS s: ECEF position r (N, 3) m and velocity v (N, 3)
    m/s of the body origin, C (N, 3, 3) R_ecef_from_body, and covariances of position (N, 3, 3) m²
    and attitude rotation vector (N, 3, 3) rad², ECEF axes."""

    t: np.ndarray
    r: np.ndarray
    v: np.ndarray
    C: np.ndarray
    cov_r: np.ndarray
    cov_att: np.ndarray
    bg: np.ndarray | None = None
    ba: np.ndarray | None = None
    #: the smoothed errors' covariance chain (:func:`rts_smooth` with ``chain_epochs``)
    chain: SmootherChain | None = None

    def geodetic(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """lat, lon (deg), h (m) of the body origin."""
        lat, lon, h = pymap3d.ecef2geodetic(self.r[:, 0], self.r[:, 1], self.r[:, 2])
        return np.asarray(lat), np.asarray(lon), np.asarray(h)

    def local_level(self):
        """(lat, lon, h, rpy (N, 3) rad vs local NED, sigma_enu (N, 3) m, sigma_rpy (N, 3) rad)."""
        lat, lon, h = self.geodetic()
        R_ee = ecef_from_enu_rotation(lat, lon)  # ecef_from_enu (N, 3, 3)
        R_en = R_ee @ ENU_FROM_NED
        ned_from_body = np.swapaxes(R_en, 1, 2) @ self.C
        rpy = matrix_to_rpy(ned_from_body)
        cov_enu = np.swapaxes(R_ee, 1, 2) @ self.cov_r @ R_ee
        cov_n = np.swapaxes(R_en, 1, 2) @ self.cov_att @ R_en
        # rotation-vector error in NED -> roll, pitch, heading errors: φ = E [δr, δp, δh]
        Rz, Ry = rot_z(rpy[:, 2]), rot_y(rpy[:, 1])
        E = np.empty_like(cov_n)
        E[:, :, 0] = (Rz @ Ry)[:, :, 0]
        E[:, :, 1] = Rz[:, :, 1]
        E[:, :, 2] = [0.0, 0.0, 1.0]
        Ei = np.linalg.inv(E)
        cov_e = Ei @ cov_n @ np.swapaxes(Ei, 1, 2)
        sig_enu = np.sqrt(np.maximum(np.diagonal(cov_enu, axis1=1, axis2=2), 0))
        sig_rpy = np.sqrt(np.maximum(np.diagonal(cov_e, axis1=1, axis2=2), 0))
        return lat, lon, h, rpy, sig_enu, sig_rpy


def _solution_from(t, x, P, d=None) -> NavSolution:
    x = np.asarray(x)
    r, v = x[:, 0:3].copy(), x[:, 3:6].copy()
    C = x[:, 6:15].reshape(-1, 3, 3).copy()
    if d is not None:
        r -= d[:, IP]
        v -= d[:, IV]
        C = Rotation.from_rotvec(-d[:, IA]).as_matrix() @ C
    return NavSolution(np.asarray(t).copy(), r, v, C, np.asarray(P[:, IP, IP]).copy(),
                       np.asarray(P[:, IA, IA]).copy(), x[:, 15:18].copy(), x[:, 18:21].copy())


@dataclass
class SmootherChain:
    """The smoothed full error-state covariance at M chosen epochs and the composed smoother gains
    between consecutive ones: ``t`` (M,) GPS s, ``P`` (M, n, n) and ``B`` (M − 1, n, n) with
    Cov(e_i, e_j) = B_i … B_{j−1} P_j for i < j; ``r_ecef`` (M, 3) m the smoothed body positions.
    Error state and axes as :mod:`mmsba.nav.ekf` (ECEF; δr, δv, ψ, biases, scale factors)."""

    t: np.ndarray
    P: np.ndarray
    B: np.ndarray
    r_ecef: np.ndarray
    #: errors shared by pose updates (:mod:`mmsba.nav.shared_errors`): the pose error at chain epoch k is
    #: the chain's plus ``S[k] θ`` (rows δr, ψ; ECEF), Cov θ = ``theta_cov``; None without them
    shared_sens: np.ndarray | None = None
    theta_cov: np.ndarray | None = None
    shared: SharedErrors | None = None


def forward_solution(store: EpochStore, tracker: SharedTracker | None = None) -> NavSolution:
    """The filtered (forward) solution of each epoch; with the filter's ``tracker`` its pose
    covariances include the shared errors at their prior (``N⁺ Σ N⁺ᵀ``)."""
    sol = _solution_from(store.t, store.x, store.P)
    if tracker is not None:
        sol.cov_r += tracker.forward_add[:, :3, :3]
        sol.cov_att += tracker.forward_add[:, 3:, 3:]
    return sol


def rts_smooth(store: EpochStore, progress: Callable[[float], None] | None = None,
               chain_epochs: np.ndarray | None = None, tracker: SharedTracker | None = None) -> NavSolution:
    """Backward RTS pass over ``store``; returns the smoothed solution (biases left as filtered, plus
    their smoothed correction). With ``chain_epochs`` (epoch indices) the solution's ``chain`` holds
    the :class:`SmootherChain` at those epochs (the first and last epoch are always included). With the
    filter's ``tracker`` (shared pose-update errors) the smoothed state is corrected by the estimated
    control-point errors and its covariances and chain carry the shared part
    (:mod:`mmsba.nav.shared_errors`)."""
    N, n = store.dx.shape
    sol_sh = tracker.solve() if tracker is not None else None
    if sol_sh is not None:
        a_full = sol_sh.full(sol_sh.a_hat)
        nvec = tracker.forward_correction(a_full)  # N⁺_k â
        Dd = np.zeros((n, tracker.sh.m))  # sensitivity of the smoother's correction d_k
        S_at: dict[int, np.ndarray] = {}
        zero_rows = np.zeros((6, tracker.sh.m))
    keep = None
    if chain_epochs is not None:
        ce = np.unique(np.concatenate([np.asarray(chain_epochs, int), [0, N - 1]]))
        if ce[0] < 0 or ce[-1] > N - 1:
            raise ValueError("chain epochs outside the stored epochs")
        keep = np.zeros(N, bool)
        keep[ce] = True
        pos = np.cumsum(keep) - 1  # index of each chosen epoch in the chain
        chain_P = np.empty((len(ce), n, n))
        chain_B = np.empty((len(ce) - 1, n, n))
        chain_P[-1] = 0.5 * (store.P[N - 1] + np.asarray(store.P[N - 1]).T)
        gain = np.eye(n)  # product of the gains from epoch k to the next chosen epoch
    d = np.zeros((N, n))
    cov_r = np.empty((N, 3, 3))
    cov_a = np.empty((N, 3, 3))
    Ps = np.array(store.P[N - 1])
    cov_r[N - 1], cov_a[N - 1] = Ps[IP, IP], Ps[IA, IA]
    ds = np.zeros(n)

    def shared_part(k: int) -> None:  # Ns_k = N⁺_k − Dd_k; the estimate moves by − Ns_k â
        d[k] += nvec[k] - Dd @ a_full
        if tracker.keep[k]:
            S_at[k] = sol_sh.S(tracker.rows_at.get(k, zero_rows) - Dd[POSE_ROWS])

    if sol_sh is not None:
        shared_part(N - 1)
    every = max(1, N // 100)
    chunk = 4096
    for hi in range(N - 1, 0, -chunk):  # read the stores in chunks (memory-mapped for long missions)
        lo = max(0, hi - chunk)
        A_c = np.asarray(store.A[lo:hi])
        P_c = np.asarray(store.P[lo:hi])
        Pm_c = np.asarray(store.Pm[lo + 1:hi + 1])
        dx_c = np.asarray(store.dx[lo + 1:hi + 1])
        for k in range(hi - 1, lo - 1, -1):
            j = k - lo
            A = A_c[j]
            ds = A @ (ds + dx_c[j])
            Ps = P_c[j] + A @ (Ps - Pm_c[j]) @ A.T
            d[k] = ds
            cov_r[k], cov_a[k] = Ps[IP, IP], Ps[IA, IA]
            if sol_sh is not None:  # Dd_k = A_k (Dd_{k+1} + K D_{k+1})
                KD = tracker.KD(k + 1)
                Dd = A @ (Dd if KD is None else Dd + KD)
                shared_part(k)
            if keep is not None:
                gain = A @ gain
                if keep[k]:
                    chain_B[pos[k]] = gain
                    chain_P[pos[k]] = 0.5 * (Ps + Ps.T)
                    gain = np.eye(n)
            if progress is not None and k % every == 0:
                progress(1.0 - k / N)
    if sol_sh is not None:  # the shared part of the pose covariance: exact at the kept epochs, linear between
        ks = np.array(sorted(S_at))
        Sk = np.stack([S_at[k] for k in ks])
        add = Sk @ sol_sh.theta_cov @ np.swapaxes(Sk, 1, 2)
        tt = np.asarray(store.t)
        for a, b in ((0, 3), (3, 6)):
            tgt = cov_r if a == 0 else cov_a
            for i in range(a, b):
                for j in range(a, b):
                    tgt[:, i - a, j - a] += np.interp(tt, tt[ks], add[:, i, j])
    x = np.asarray(store.x)
    sol = _solution_from(store.t, x, store.P, d)
    sol.cov_r, sol.cov_att = cov_r, cov_a
    sol.bg = x[:, 15:18] - d[:, 9:12]
    sol.ba = x[:, 18:21] - d[:, 12:15]
    if keep is not None:
        sol.chain = SmootherChain(np.asarray(store.t)[keep].copy(), chain_P, chain_B, sol.r[keep].copy())
        if sol_sh is not None:
            missing = [int(k) for k in np.flatnonzero(keep) if int(k) not in S_at]
            if missing:
                raise ValueError(f"chain epochs {missing[:3]} have no shared part (tracker.keep must cover them)")
            sol.chain.shared_sens = np.stack([S_at[int(k)] for k in np.flatnonzero(keep)])
            sol.chain.theta_cov = sol_sh.theta_cov
            sol.chain.shared = tracker.sh
    return sol
