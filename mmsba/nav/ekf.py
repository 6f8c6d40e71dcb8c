"""Loosely coupled INS/GNSS error-state EKF (closed loop) in ECEF, storing what the RTS smoother needs.

Error state δx = estimate − truth (15 or 21 states, ECEF axes):

    δr (0:3, m), δv (3:6, m/s), ψ (6:9, rad; C_est = (I + [ψ×]) C_true), δb_g (9:12, rad/s),
    δb_a (12:15, m/s²), [δs_g (15:18), δs_a (18:21), unitless scale factors].

Dynamics (Ω = [ω_ie×], f^e = C f^b, G the gravity gradient):

    δṙ = δv,  δv̇ = G δr − 2Ω δv − [f^e×] ψ − C δb_a − C diag(f^b) δs_a + w_a,
    ψ̇ = −Ω ψ − C δb_g − C diag(ω^b) δs_g + w_g,  δḃ = −δb / τ + w_b,  δṡ = 0.

The strapdown mechanization (:mod:`mmsba.nav.mechanization`) runs at the IMU rate; the covariance is
propagated between *epochs* (a regular grid at ``epoch_rate_hz`` plus the IMU samples nearest to each
measurement). At every epoch the filtered nominal state, its covariance, the predicted covariance, the
smoother gain and the applied correction are stored (:class:`EpochStore`), so the smoother never
re-runs the mechanization. Measurements: GNSS antenna position (lever arm), generic pose updates,
ZUPT + ZARU at stops, non-holonomic constraint while moving.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pymap3d

from mmsba.geometry.frames import ecef_from_enu_rotation
from mmsba.geometry.rotations import ENU_FROM_NED, exp_so3, log_so3, skew
from mmsba.nav.alignment import Alignment
from mmsba.nav.config import NavConfig
from mmsba.nav.earth import E2_WGS84, OMEGA_IE, OMEGA_IE_ECEF, gravity_gradient_ecef
from mmsba.nav.image_updates import ImageUpdates
from mmsba.nav.imu import ImuData
from mmsba.nav.measurements import GnssFixes, PoseUpdate
from mmsba.nav.mechanization import NavState, _exp_so3
from mmsba.nav.shared_errors import SharedErrors, SharedTracker
from mmsba.stats import chi2_quantile

IP, IV, IA, IBG, IBA, ISG, ISA = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15),
                                  slice(15, 18), slice(18, 21))
_OMEGA = skew(OMEGA_IE_ECEF)
_I3 = np.eye(3)
_I3.flags.writeable = False

try:  # the LAPACK gufuncs np.linalg.solve calls, without its per-call checks (same results, ~10 µs less)
    from numpy.linalg import _umath_linalg as _ul

    def _solve(a, b):
        """np.linalg.solve(a, b) for float64 (n, n) a and (n,) or (n, k) b, minus the argument checks and the
        singular-matrix LinAlgError (a singular S or P⁻ gives NaN and a RuntimeWarning instead)."""
        return (_ul.solve1 if b.ndim == 1 else _ul.solve)(a, b, signature="dd->d")
except ImportError:  # pragma: no cover - numpy without the private module
    _solve = np.linalg.solve


def _skew3(v) -> np.ndarray:
    """skew() of one 3-vector (the same values, without the batch machinery)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
#: image updates of one exposure are linearised again once the corrections since the last linearisation
#: exceed these (attitude rad, position m): the second-order error stays below ~0.1 px at 10 m
RELINEARISE_RAD, RELINEARISE_M = 1e-4, 0.005
#: an exposure whose predicted pixel sigma exceeds this (px) is linearised at the iterated EKF's point
ITERATE_ABOVE_PX = 5.0
#: above this predicted pixel sigma (px; ~0.1 rad at a 1000 px focal length, where the second-order term of
#: the projection reaches ~10 px) Gauss–Newton from the prediction is not trusted: only a resection start
REACQUIRE_ABOVE_PX = 100.0


class EpochStore:
    """Per-epoch storage for the smoother: times (N,), nominal states (N, 27), filtered covariances
    P⁺ (N, n, n), predicted covariances P⁻ (N, n, n), smoother gains A (N, n, n) with
    A_k = P⁺_k Φ_kᵀ (P⁻_{k+1})⁻¹, and corrections dx (N, n) applied at each epoch.

    Arrays larger than ``ram_limit_bytes`` in total live in a temporary memory-mapped file, so memory
    stays bounded for hours of data (the OS pages them out)."""

    def __init__(self, n_epochs: int, n_states: int, ram_limit_bytes: float = 1.0e9):
        self.n = n_states
        nbytes = 8 * n_epochs * (3 * n_states * n_states + n_states + 28)
        self._tmpdir = None
        if nbytes > ram_limit_bytes:
            self._tmpdir = tempfile.TemporaryDirectory(prefix="mmsba-nav-")

        def alloc(name, shape):
            if self._tmpdir is None:
                return np.zeros(shape)
            path = os.path.join(self._tmpdir.name, name + ".npy")
            return np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=shape)

        self.t = np.zeros(n_epochs)
        self.x = alloc("x", (n_epochs, 27))
        self.P = alloc("P", (n_epochs, n_states, n_states))
        self.Pm = alloc("Pm", (n_epochs, n_states, n_states))
        self.A = alloc("A", (n_epochs, n_states, n_states))
        self.dx = alloc("dx", (n_epochs, n_states))
        self.on_disk = self._tmpdir is not None

    def close(self) -> None:
        for a in ("x", "P", "Pm", "A", "dx"):
            setattr(self, a, None)
        if self._tmpdir is not None:
            self._tmpdir.cleanup()


@dataclass
class FilterStats:
    """Counts of applied updates and GNSS innovation statistics (NIS, chi-square 3 dof)."""

    n_epochs: int = 0
    n_gnss: int = 0
    n_gnss_rejected: int = 0
    n_zupt: int = 0
    #: detected stops refused because the horizontal specific force showed an acceleration (start-offs)
    n_zupt_refused: int = 0
    #: epoch times (s) of the applied ZUPT/ZARU and of the refused stops
    zupt_times: list = field(default_factory=list)
    zupt_refused_times: list = field(default_factory=list)
    #: times (s) of the GNSS fixes the innovation gate rejected, and of the float fixes (Q = 2) applied
    gnss_rejected_times: list = field(default_factory=list)
    gnss_float_times: list = field(default_factory=list)
    n_nhc: int = 0
    n_nhc_rejected: int = 0
    n_pose: int = 0
    n_pose_rejected: int = 0
    #: per pose update: (time s, NIS, accepted by the chi-square gate)
    pose_innovations: list = field(default_factory=list)
    #: control-point image updates (tight feedback): applied, rejected by the 2-dof gate, point behind its camera
    n_image: int = 0
    n_image_rejected: int = 0
    n_image_behind: int = 0
    #: exposures linearised at the iterated EKF's point (the prediction too far): (time s, position and
    #: attitude distance from the prediction, m and rad)
    image_refits: list = field(default_factory=list)
    #: exposure times whose iterated linearisation did not converge (their measurements rejected)
    image_refits_failed: list = field(default_factory=list)
    #: per image update: (time s, image id, point id, NIS, accepted, observations.csv line or -1)
    image_innovations: list = field(default_factory=list)
    gnss_nis_mean: float = float("nan")
    #: per GNSS update: (time s, innovation E, N, U m — predicted minus measured antenna, NIS)
    gnss_innovations: list = field(default_factory=list)


def _static_flags(imu: ImuData, idx: np.ndarray, cfg: NavConfig) -> np.ndarray:
    """Stop detector at epoch sample indices ``idx``: per-axis std of rates and specific forces over
    ``static_window_s`` below thresholds, and |mean rate| small."""
    dt = imu.dt[:, None]
    w = imu.dtheta / dt
    f = imu.dvel / dt
    win = max(2, int(round(cfg.static_window_s / float(np.median(imu.dt)))))
    cs = [np.vstack([np.zeros((1, 3)), np.cumsum(a, 0)]) for a in (w, w * w, f, f * f)]
    hi = idx + 1
    lo = np.maximum(hi - win, 0)
    cnt = (hi - lo)[:, None]

    def stats(c, c2):
        m = (c[hi] - c[lo]) / cnt
        v = (c2[hi] - c2[lo]) / cnt - m * m
        return m, np.sqrt(np.maximum(v, 0))

    wm, ws = stats(cs[0], cs[1])
    _, fs = stats(cs[2], cs[3])
    return ((ws.max(1) < np.radians(cfg.static_gyro_std_dps)) & (fs.max(1) < cfg.static_accel_std_mps2)
            & (np.linalg.norm(wm, axis=1) < np.radians(cfg.static_gyro_mean_dps)))


def _vibration_psd(imu: ImuData, idx: np.ndarray, cfg: NavConfig) -> np.ndarray:
    """Vibration-driven white-noise densities per epoch interval (N, 6): gyro (rad²/s) then accelerometer
    ((m/s²)²/s) per body axis, ``cfg.vibration_gyro_scale`` / ``vibration_accel_scale`` times the
    high-frequency power the IMU itself measures: σ² dt with σ² = mean((x_k − x_{k−1})²)/2 over
    ``cfg.vibration_window_s`` centred on the interval (x the rates and specific forces; first differences
    remove the motion, smooth at the sample rate, and keep the vibration; motion leaks in as (ẋ dt)²/2)."""
    dt = imu.dt[:, None]
    x = np.hstack([imu.dtheta / dt, imu.dvel / dt])
    d2 = np.vstack([np.zeros((1, 6)), np.diff(x, axis=0) ** 2]) / 2.0 * dt
    c = np.vstack([np.zeros((1, 6)), np.cumsum(d2, 0)])
    h = max(1, int(round(0.5 * cfg.vibration_window_s / float(np.median(imu.dt)))))
    mid = np.concatenate([[idx[0]], (idx[:-1] + idx[1:]) // 2])  # interval e runs idx[e-1] -> idx[e]
    lo, hi = np.maximum(mid - h, 0), np.minimum(mid + h, len(imu))
    k = np.repeat([cfg.vibration_gyro_scale, cfg.vibration_accel_scale], 3)
    return k * (c[hi] - c[lo]) / (hi - lo)[:, None]


class ForwardFilter:
    """Closed-loop error-state EKF over a whole IMU record.

    Parameters: ``imu`` (body-frame increments), ``cfg``, the initial nominal ``state`` at ``imu.t[0]``
    and its attitude ``alignment`` sigmas, ``gnss`` antenna fixes, ``pose_updates``, and
    ``static_windows`` [(t0, t1), ...] GPS s where ZUPT/ZARU apply (in addition to the detector, if
    ``detect_stops``); ``epoch_times`` GPS s get an epoch at their nearest IMU sample (output only).
    """

    def __init__(self, imu: ImuData, cfg: NavConfig, state: NavState, alignment: Alignment,
                 gnss: GnssFixes | None = None, pose_updates: list[PoseUpdate] | None = None,
                 static_windows=(), detect_stops: bool = True, epoch_times=(), shared: SharedErrors | None = None,
                 image_updates: ImageUpdates | None = None):
        self.imu, self.cfg, self.s = imu, cfg, state
        if image_updates is not None and len(image_updates) and image_updates.shared is not None:
            if shared is not None and shared.m > 0:
                raise ValueError("image updates and pose updates with shared errors cannot be combined")
            shared = image_updates.shared
        self.images = None
        if image_updates is not None:
            self.images = image_updates.select((image_updates.time > imu.t[0]) & (image_updates.time <= imu.t[-1]))
        self.shared = shared if shared is not None and shared.m > 0 else None
        self.tracker: SharedTracker | None = None
        #: epochs (bool mask over the epochs) where the smoother evaluates the shared part exactly
        self.shared_keep: np.ndarray | None = None
        self.dts = imu.dt  # computed once (ImuData.dt is a property)
        self.grade = cfg.grade
        self.n = 21 if cfg.estimate_scale_factors else 15
        self.gnss = gnss if gnss is not None else GnssFixes(np.zeros(0), np.zeros((0, 3)),
                                                           np.zeros((0, 3, 3)), np.zeros(0, int))
        if cfg.gnss_outages:
            self.gnss = self.gnss.without_windows(cfg.gnss_outages)
        self.gnss = self.gnss.select(np.isin(self.gnss.q, cfg.gnss_accept_q)
                                     & (self.gnss.t > imu.t[0]) & (self.gnss.t <= imu.t[-1]))
        self.poses = sorted(pose_updates or [], key=lambda p: p.time)
        self.poses = [p for p in self.poses if imu.t[0] < p.time <= imu.t[-1]]
        self.lever = np.asarray(cfg.lever_arm_antenna_m, float)
        self.stats = FilterStats()
        # epochs: regular grid + nearest samples of measurements
        step = max(1, int(round(1.0 / (cfg.epoch_rate_hz * float(np.median(imu.dt))))))
        regular = np.arange(0, len(imu), step)
        self.g_idx = self._nearest(self.gnss.t)
        self.p_idx = self._nearest(np.array([p.time for p in self.poses]))
        self.i_idx = self._nearest(self.images.time) if self.images is not None else np.zeros(0, int)
        # extra epochs (e.g. camera exposures) at their nearest samples: output there, no updates
        tx = np.asarray(epoch_times, float)
        x_idx = self._nearest(tx[(tx > imu.t[0]) & (tx <= imu.t[-1])])
        self.idx = np.unique(np.concatenate([regular, [len(imu) - 1], self.g_idx, self.p_idx, self.i_idx,
                                             x_idx])).astype(int)
        self.is_regular = np.isin(self.idx, regular)
        static = np.zeros(len(self.idx), bool)
        if detect_stops and cfg.zupt:
            static = _static_flags(imu, self.idx, cfg)
        te = imu.t[self.idx]
        if self.gnss.v_ecef is not None and len(self.gnss) and np.any(static):
            j = np.clip(np.searchsorted(self.gnss.t, te), 1, len(self.gnss) - 1)
            j -= (te - self.gnss.t[j - 1]) < (self.gnss.t[j] - te)
            near = np.abs(self.gnss.t[j] - te) < 1.0
            fast = np.linalg.norm(self.gnss.v_ecef[j], axis=1) > cfg.static_gnss_speed_mps
            static &= ~(near & fast)
        user = np.zeros(len(self.idx), bool)
        for t0, t1 in static_windows:
            user |= (te >= t0) & (te <= t1)
        self.static = (static | user) & cfg.zupt
        self.user_static = user  # the user's stop windows are not second-guessed (_accelerating)
        vib = cfg.vibration_gyro_scale + cfg.vibration_accel_scale > 0
        self.vib = _vibration_psd(imu, self.idx, cfg) if vib else None  # (N, 6) extra white noise
        self._P0(alignment)
        lat0, lon0, _ = pymap3d.ecef2geodetic(*self.s.r)
        self._enu_rot = ecef_from_enu_rotation(lat0, lon0)

    def _nearest(self, times) -> np.ndarray:
        t = self.imu.t
        if len(times) == 0:
            return np.zeros(0, int)
        k = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
        k -= (times - t[k - 1]) < (t[k] - times)
        return k.astype(int)

    def _P0(self, al: Alignment) -> None:
        c, g = self.cfg, self.grade
        n = self.n
        P = np.zeros((n, n))
        P[IP, IP] = np.eye(3) * c.init_sigma_pos_m**2
        P[IV, IV] = np.eye(3) * c.init_sigma_vel_mps**2
        sig = np.array(al.sigma_rpy, float).copy()
        sig[2] = np.hypot(sig[2], np.radians(c.init_sigma_heading_deg))
        # roll/pitch/heading sigmas -> rotation-vector covariance in NED (small angles), then ECEF
        r, p, h = al.rpy
        from mmsba.geometry.rotations import rot_y, rot_z

        E = np.column_stack([rot_z(h) @ rot_y(p) @ [1.0, 0, 0], rot_z(h) @ [0, 1.0, 0], [0, 0, 1.0]])
        Pn = E @ np.diag(sig**2) @ E.T
        lat, lon, _ = pymap3d.ecef2geodetic(*self.s.r)
        R_en = ecef_from_enu_rotation(lat, lon) @ ENU_FROM_NED
        P[IA, IA] = R_en @ Pn @ R_en.T
        P[IBG, IBG] = np.eye(3) * (g.gyro_bias**2 + g.gyro_bias_gm**2)
        P[IBA, IBA] = np.eye(3) * (g.accel_bias**2 + g.accel_bias_gm**2)
        if al.rpy_from_accel is not None:
            # the levelling read the accelerometer bias b as tilt: δrpy = J b and δb_a = 0 − b, so
            # Cov(ψ, δb_a) = −R_en E J Σ_b (without it the filter took tilt and bias as independent and,
            # once motion separated them, stated the tilt ~√2 too precise: open-sky (e/σ)² ~2)
            Pc = -(R_en @ E @ np.asarray(al.rpy_from_accel, float)) @ P[IBA, IBA]
            P[IA, IBA] = Pc
            P[IBA, IA] = Pc.T
            sub = np.ix_(np.r_[IA, IBA], np.r_[IA, IBA])
            lam = np.linalg.eigvalsh(P[sub])
            if lam.min() < 0:  # the levelling's noise added linearly keeps this PSD; guard all the same
                raise ValueError("initial covariance: the alignment's tilt-bias correlation is not positive "
                                 f"semidefinite (eigenvalue {lam.min():.3g})")
        if n == 21:
            P[ISG, ISG] = np.eye(3) * max(g.gyro_sf, 1e-7) ** 2
            P[ISA, ISA] = np.eye(3) * max(g.accel_sf, 1e-7) ** 2
        self.P = P
        qc = np.zeros(n)
        qc[IV] = g.vrw**2
        qc[IA] = g.arw**2
        qc[IBG] = 2 * g.gyro_bias_gm**2 / g.gyro_bias_tau
        qc[IBA] = 2 * g.accel_bias_gm**2 / g.accel_bias_tau
        qc = np.maximum(qc, 1e-30)
        if n == 21:
            qc[15:21] = 1e-16  # nearly constant scale factors (keeps P⁻ invertible)
        self.qc = qc
        self._Qc_diag = np.diag(qc)
        self._I_n = np.eye(n)

    # --- measurement update ---------------------------------------------------------------------
    def _update(self, y, H, R, dx_total, G=None) -> float:
        P = self.P
        PHt = P @ H.T
        S = H @ PHt + R
        Sinv_y = _solve(S, y)
        nis = float(y @ Sinv_y)
        if not np.isfinite(nis):  # _solve gives NaN, not LinAlgError, for a singular S
            raise np.linalg.LinAlgError(f"measurement update: innovation covariance not invertible (NIS {nis})")
        K = _solve(S, PHt.T).T
        if self.tracker is not None:
            self.tracker.update(K, H, G, S, y)
        dx = K @ y
        IKH = self._I_n - K @ H
        self.P = IKH @ P @ IKH.T + K @ R @ K.T
        self._correct(dx)
        dx_total += dx
        return nis

    def _correct(self, dx) -> None:
        s = self.s
        s.r -= dx[IP]
        s.v -= dx[IV]
        E = np.empty((3, 3))
        _exp_so3(-dx[6], -dx[7], -dx[8], E)
        s.C = E @ s.C
        s.bg -= dx[IBG]
        s.ba -= dx[IBA]
        if self.n == 21:
            s.sg -= dx[ISG]
            s.sa -= dx[ISA]

    def _accelerating(self, f_e, r) -> bool:
        """The epoch's mean specific force (ECEF, m/s²) has a horizontal part over
        ``cfg.static_accel_horizontal_mps2``: the vehicle accelerates (a start-off looks static to the
        detector's std: real drive, ~207 s). Counted in ``stats.n_zupt_refused``."""
        up = np.array([r[0], r[1], r[2] / (1.0 - E2_WGS84)])
        up /= np.linalg.norm(up)
        fh = f_e - up * float(up @ f_e)
        if float(np.linalg.norm(fh)) > self.cfg.static_accel_horizontal_mps2:
            self.stats.n_zupt_refused += 1
            self.stats.zupt_refused_times.append(self._t_e)
            return True
        return False

    def _iterated_linearisation(self, kk, tau: float, w_b, Y, Hs) -> NavState | bool | None:
        """A linearisation point for one exposure's measurements ``kk`` when the prediction is too far for its
        own (a measurement's NIS beyond the gate when linearised there, the predicted pixel sigma above
        :data:`ITERATE_ABOVE_PX`, or a point behind its camera): the
        iterated EKF's — Gauss–Newton on prior + measurements, x_{i+1} = x̂ − K_i (h(x_i) + H_i (x̂ − x_i) − z),
        the shared errors in each measurement's covariance, measurements whose residual after an iteration
        is beyond 4 times the gate left out of the next.

        Starts: the prediction; when its pixel sigma exceeds :data:`REACQUIRE_ABOVE_PX` (after a long gap the
        prediction can be metres off, where Gauss–Newton from it may settle in a wrong minimum) or its
        Gauss–Newton fails, the generalized resection of the exposure instead (LO-RANSAC GP3P over its cameras,
        :func:`mmsba.ba.resection.ransac_rig_from_world`; >= 3 measurements, else the exposure is rejected),
        whose solution must keep >= 4 measurements and pass the chi-square test of their residuals (at the
        gate's alpha, 2 dof per measurement kept). Measurements the accepted fit left
        out are rejected (not gated at a linearisation that may be far from linear for them). Gauss–Newton
        fails when the first step finds no descent, when it does not converge, and, from the prediction,
        when the solution's predicted pixel sigma exceeds :data:`REACQUIRE_ABOVE_PX` (it walked into a region
        where the projection is far from linear, e.g. a point grazing its camera). The cost's prior is the
        marginal of position, velocity and attitude (what the measurements see).

        None when not needed, False when no start gives such a solution (the exposure's measurements are then
        rejected: a linearisation that far off would corrupt the state). Counted in ``stats.image_refits``."""
        from mmsba.nav.image_updates import image_innovations

        u, n = self.images, self.n
        alpha = u.options.gate_alpha
        if alpha <= 0:
            return None
        gate = chi2_quantile(1 - alpha, 2)
        finite = np.all(np.isfinite(Y), axis=1) & np.all(np.isfinite(Hs), axis=(1, 2))
        sig_px = np.inf  # the prediction's pixel sigma over the finite rows (none finite: infinite)
        if finite.any():
            HPH = Hs[finite] @ self.P @ np.swapaxes(Hs[finite], 1, 2)
            sig_px = float(np.sqrt(np.max(np.diagonal(HPH, axis1=1, axis2=2))))
        if finite.all():
            nis = [float(Y[i] @ np.linalg.solve(HPH[i] + np.eye(2) * u.sigma_px[k] ** 2, Y[i]))
                   for i, k in enumerate(kk)]
            # linear enough: every NIS inside the gate and the prediction's pixel sigma small
            if max(nis) <= gate and sig_px <= ITERATE_ABOVE_PX:
                return None
        # the measurements see only position, velocity and attitude: their marginal prior (the other states
        # follow through the update, not through the cost)
        Pinv = np.zeros((n, n))
        Pinv[:9, :9] = np.linalg.inv(self.P[:9, :9])
        reacquire = sig_px > REACQUIRE_ABOVE_PX
        best = None
        if not reacquire:
            best = self._gauss_newton(NavState(self.s.r.copy(), self.s.v.copy(), self.s.C.copy()), kk, tau, w_b,
                                      Pinv, gate, image_innovations, False)
        if best is None:  # re-acquisition (or the prediction's start failed): the resection's start
            rs = self._resection_start(kk, tau, w_b)
            if rs is not None:  # its RANSAC outliers left out from the start
                best = self._gauss_newton(rs[0], kk, tau, w_b, Pinv, gate, image_innovations, True, rs[1])
        if best is None:
            return False
        x = best[0]
        self._fit_used = best[2]
        d = np.concatenate([self.s.r - x.r, log_so3(self.s.C @ x.C.T)])
        self.stats.image_refits.append((float(u.time[kk[0]]), float(np.linalg.norm(d[:3])),
                                        float(np.linalg.norm(d[3:]))))
        return x

    def _resection_start(self, kk, tau: float, w_b) -> tuple[NavState, np.ndarray] | None:
        """The nominal state at the epoch whose body pose at the exposure is the generalized resection of
        the measurements ``kk`` (>= 3; the velocity the prediction's) and its RANSAC inlier mask, or None."""
        from mmsba.ba.resection import ransac_rig_from_world

        u = self.images
        if len(kk) < 3:
            return None
        rig = u.rig
        cams = [u.camera_ids[k] for k in kk]
        pyc = {c: rig.projector._cams[c] for c in set(cams)}
        cfr = {c: rig.body_from_cam[c].inverse() for c in set(cams)}
        try:
            ans = ransac_rig_from_world(u.xy[kk], u.X_ecef[kk], cams, pyc, cfr,
                                        max_error_px=max(12.0, 4 * float(np.max(u.sigma_px[kk]))))
        except (RuntimeError, ValueError):
            return None
        if ans is None or ans[1].sum() < 3:
            return None
        world_from_body = ans[0].inverse()  # ECEF from body at the exposure
        # undo the carry of mmsba.nav.image_updates._carry: C_exp = a C b, r_exp = r + v tau
        a, b = np.empty((3, 3)), np.empty((3, 3))
        _exp_so3(*(-OMEGA_IE_ECEF * tau), a)
        _exp_so3(*(np.asarray(w_b, float) * tau), b)
        C = a.T @ world_from_body.R @ b.T
        return NavState(world_from_body.t - self.s.v * tau, self.s.v.copy(), C), ans[1]

    def _gauss_newton(self, x, kk, tau: float, w_b, Pinv, gate: float, image_innovations, check: bool,
                      inlier: np.ndarray | None = None):
        """Gauss–Newton from the nominal state ``x`` for the exposure ``kk`` (docstring of
        :meth:`_iterated_linearisation`; ``inlier``: the measurements to start with, default all): (state,
        cost, measurements used) when it converged (with ``check``: >= 4 used and their residuals within the
        chi-square quantile at the gate's alpha, 2 dof per measurement used), else None."""
        u, n = self.images, self.n
        inlier = np.ones(len(kk), bool) if inlier is None else np.asarray(inlier, bool).copy()

        def lin(x):  # innovations at x referred to x̂, their Jacobian and covariance, the cost at x
            Yi, Hi, Gi, _ = image_innovations(x, u, kk, tau, w_b, n)
            use = inlier & np.all(np.isfinite(Yi), axis=1) & np.all(np.isfinite(Hi), axis=(1, 2))
            idx = np.flatnonzero(use)
            dxl = np.zeros(n)
            dxl[IP] = self.s.r - x.r
            dxl[IV] = self.s.v - x.v
            dxl[IA] = log_so3(self.s.C @ x.C.T)
            Rk = np.eye(2) * (u.sigma_px[kk[idx]] ** 2)[:, None, None]
            if self.tracker is not None and Gi is not None and len(idx):  # G Σ Gᵀ with the sparse prior
                Gs2 = Gi[idx].reshape(-1, Gi.shape[2])
                Rk = Rk + np.einsum("kai,kbi->kab", (self.tracker.prior_sparse @ Gs2.T).T.reshape(len(idx), 2, -1),
                                    Gi[idx])
            w = np.einsum("ka,kab,kb->k", Yi[idx], np.linalg.inv(Rk), Yi[idx])
            cost = float(dxl @ Pinv @ dxl + w.sum()) + 1e6 * float((inlier & ~use).sum())
            return idx, Yi, Hi, Rk, dxl, w, cost

        def moved(delta):
            E = np.empty((3, 3))
            _exp_so3(*(-delta[IA]), E)
            return NavState(self.s.r - delta[IP], self.s.v - delta[IV], E @ self.s.C)

        idx, Yi, Hi, Rk, dxl, w, cost = lin(x)
        for it in range(25):
            if len(idx) == 0:
                return None
            yt = (Yi[idx] + Hi[idx] @ dxl).reshape(-1)
            H = Hi[idx].reshape(-1, n)
            R = np.zeros((len(yt), len(yt)))
            for a in range(len(idx)):
                R[2 * a:2 * a + 2, 2 * a:2 * a + 2] = Rk[a]
            PHt = self.P @ H.T
            try:
                delta = PHt @ np.linalg.solve(H @ PHt + R, yt)  # x_{i+1} = x̂ − δ (closed-loop convention)
            except np.linalg.LinAlgError:
                return None
            d_old = dxl.copy()
            for _half in range(8):  # step halving while the cost grows
                x_new = moved(delta)
                got = lin(x_new)
                if got[6] <= cost * (1 + 1e-9) + 1e-9:
                    break
                delta = 0.5 * (delta + d_old)  # halfway back towards the current iterate x = x̂ − d_old
            else:  # no descent left: x is the minimum (to the halving's resolution) unless it is the start
                if it == 0:
                    return None
                x_new, got = x, (idx, Yi, Hi, Rk, dxl, w, cost)
            step = np.concatenate([x_new.r - x.r, log_so3(x_new.C @ x.C.T)])
            x = x_new
            idx, Yi, Hi, Rk, dxl, w, cost = got
            if it >= 3:  # measurements far beyond the gate at the iterate: left out (a wrong id), refit
                bad = w > 4 * gate
                if bad.any():
                    inlier[idx[bad]] = False
                    idx, Yi, Hi, Rk, dxl, w, cost = lin(x)
                    continue
            if np.linalg.norm(step[:3]) < 1e-4 and np.linalg.norm(step[3:]) < 1e-6:
                # from a resection's start: >= 4 measurements kept (redundancy >= 2, so that the residual test
                # says something; a 3-ray GP3P fits exactly) and their residuals within χ²(2 per measurement).
                # Not the MAP's whole cost: after long gaps the prior term of valid re-acquisitions was far
                # beyond it (survey seeds 3 and 5 at 50 m: 0.13 → 2.8 m outage RMS with it)
                if len(idx) == 0 or check and (len(idx) < 4 or float(w.sum()) > chi2_quantile(
                        1 - u.options.gate_alpha, 2 * len(idx))):
                    return None
                if not check and np.sqrt(np.max(np.einsum("kai,ij,kaj->ka", Hi[idx], self.P, Hi[idx]))) > \
                        REACQUIRE_ABOVE_PX:  # from the prediction into a region where the projection is far
                    return None  # from linear (a point grazing its camera): not a Gaussian update's point
                used = np.zeros(len(kk), bool)
                used[idx] = True
                return x, cost, used
        return None

    def _image_group(self, ks, t_e: float, w_b, dx_total) -> None:
        """The image updates ``ks`` at the current epoch, linearised at the epoch's prediction (one batch per
        exposure time), ordered by their NIS there, then applied one by one (the sequential form of the
        batch update: each innovation moved by H times the corrections before it), each gated (2 dof,
        shared errors at their prior) against the covariance the updates before it left."""
        from mmsba.nav.image_updates import image_innovations

        u, n = self.images, self.n
        alpha = u.options.gate_alpha
        gate = chi2_quantile(1 - alpha, 2) if alpha > 0 else np.inf
        t_sig2 = u.time_sigma_s**2
        ks = np.asarray(list(ks), int)

        def line(k):
            return -1 if u.lines is None else int(u.lines[k])

        for tm in np.unique(u.time[ks]):
            kk = ks[u.time[ks] == tm]
            Y, Hs, Gs, dxdt = image_innovations(self.s, u, kk, float(tm) - t_e, w_b, n)
            s_fit = self._iterated_linearisation(kk, float(tm) - t_e, w_b, Y, Hs)
            if s_fit is False:  # the prediction too far and no iterated solution: the exposure is rejected
                for k in kk:
                    self.stats.n_image_rejected += 1
                    self.stats.image_innovations.append((float(tm), u.image_ids[k], u.point_ids[k], np.inf, False,
                                                         line(k)))
                self.stats.image_refits_failed.append(float(tm))
                continue
            if s_fit is not None:  # linearised at the iterated EKF's point: y = h(fit) + H (x̂ − fit) − z
                Y, Hs, Gs, dxdt = image_innovations(s_fit, u, kk, float(tm) - t_e, w_b, n)
                dx = np.zeros(n)
                dx[IP] = self.s.r - s_fit.r
                dx[IV] = self.s.v - s_fit.v
                dx[IA] = log_so3(self.s.C @ s_fit.C.T)
                Y = Y + Hs @ dx
            Rs = np.eye(2) * (u.sigma_px[kk] ** 2)[:, None, None] + t_sig2 * np.einsum("ki,kj->kij", dxdt, dxdt)
            ok = np.all(np.isfinite(Y), axis=1) & np.all(np.isfinite(Hs), axis=(1, 2))
            # left out of the iterated fit (its residual there far beyond the gate, or unusable): rejected, not
            # gated at a linearisation that may be far from linear for it (a point grazing its camera)
            far = np.zeros(len(kk), bool) if s_fit is None else ~self._fit_used & ok

            def nis_of(y, H, R, G):
                S = H @ self.P @ H.T + R
                if self.tracker is not None and G is not None:
                    S = self.tracker.gate_covariance(S, H, G)
                return float(y @ np.linalg.solve(S, y))

            Gi = [None] * len(kk) if Gs is None else Gs
            first = np.array([nis_of(Y[i], Hs[i], Rs[i], Gi[i]) if ok[i] else np.inf for i in range(len(kk))])
            applied = np.zeros(n)  # corrections since the linearisation
            order = np.argsort(first, kind="stable")
            for j, i in enumerate(order):
                k = kk[i]
                if s_fit is None and (np.linalg.norm(applied[IA]) > RELINEARISE_RAD
                                      or np.linalg.norm(applied[IP]) > RELINEARISE_M):
                    rest = order[j:]  # a large correction (a weak prediction): linearise the rest again
                    Y[rest], Hs[rest], g, dxdt[rest] = image_innovations(self.s, u, kk[rest], float(tm) - t_e, w_b, n)
                    if Gs is not None:
                        Gs[rest] = g
                    ok[rest] = np.all(np.isfinite(Y[rest]), axis=1) & np.all(np.isfinite(Hs[rest]), axis=(1, 2))
                    applied[:] = 0.0
                if far[i]:
                    self.stats.n_image_rejected += 1
                    self.stats.image_innovations.append((float(tm), u.image_ids[k], u.point_ids[k], np.inf, False,
                                                         line(k)))
                    continue
                if not ok[i]:
                    self.stats.n_image_behind += 1
                    self.stats.image_innovations.append((float(tm), u.image_ids[k], u.point_ids[k], np.inf, False,
                                                         line(k)))
                    continue
                y = Y[i] - Hs[i] @ applied
                nis = nis_of(y, Hs[i], Rs[i], Gi[i])
                accepted = nis <= gate
                self.stats.image_innovations.append((float(tm), u.image_ids[k], u.point_ids[k], nis, bool(accepted),
                                                     line(k)))
                if accepted:
                    before = dx_total.copy()
                    self._update(y, Hs[i], Rs[i], dx_total, Gi[i] if self.tracker is not None else None)
                    applied += dx_total - before
                    self.stats.n_image += 1
                else:
                    self.stats.n_image_rejected += 1

    def _H(self, m: int) -> np.ndarray:
        return np.zeros((m, self.n))

    # --- main loop --------------------------------------------------------------------------------
    def run(self, store: EpochStore | None = None,
            progress: Callable[[float], None] | None = None) -> EpochStore:
        imu, cfg, s, n = self.imu, self.cfg, self.s, self.n
        idx = self.idx
        N = len(idx)
        store = store or EpochStore(N, n)
        if self.shared is not None:  # keep: epochs where the smoother needs the shared part exactly
            self.tracker = SharedTracker(self.shared, n, N, self.shared_keep)
        tau_g, tau_a = self.grade.gyro_bias_tau, self.grade.accel_bias_tau
        g_by_epoch = np.searchsorted(idx, self.g_idx)
        p_by_epoch = np.searchsorted(idx, self.p_idx)
        i_by_epoch = np.searchsorted(idx, self.i_idx)
        g_ptr = p_ptr = i_ptr = 0
        nis_sum, nis_cnt = 0.0, 0
        store.t[0] = imu.t[idx[0]]
        store.x[0] = s.pack()
        store.P[0] = self.P
        store.Pm[0] = self.P
        I_n = np.eye(n)
        F = np.zeros((n, n))
        F[IP, IV] = np.eye(3)
        F[IV, IV] = -2 * _OMEGA
        F[IA, IA] = -_OMEGA
        F[IBG, IBG] = -np.eye(3) / tau_g
        F[IBA, IBA] = -np.eye(3) / tau_a
        every = max(1, N // 200)
        sig_nhc = np.asarray(cfg.nhc_sigma_mps, float)
        for e in range(1, N):
            k0, k1 = idx[e - 1] + 1, idx[e] + 1
            C_prev = s.C.copy()
            s.propagate(imu.dtheta[k0:k1], imu.dvel[k0:k1], self.dts[k0:k1])
            T = float(imu.t[idx[e]] - imu.t[idx[e - 1]])
            sums = s.sums
            C_mid = C_prev if k1 - k0 < 2 else 0.5 * (C_prev + s.C)
            f_e = sums[0:3] / T
            F[IV, IP] = gravity_gradient_ecef(s.r)
            F[IV, IA] = -_skew3(f_e)
            F[IV, IBA] = -C_mid
            F[IA, IBG] = -C_mid
            if n == 21:
                F[IV, ISA] = -C_mid * (sums[3:6] / T)[None, :]
                F[IA, ISG] = -C_mid * (sums[6:9] / T)[None, :]
            FT = F * T
            Phi = I_n + FT + 0.5 * FT @ FT
            if self.vib is None:
                Qd = Phi * self.qc[None, :] @ Phi.T
                Qd = 0.5 * (Qd + self._Qc_diag) * T
            else:  # vibration: extra white noise per body axis, rotated into ECEF
                Qc = self._Qc_diag.copy()
                Qc[IA, IA] += (C_mid * self.vib[e, 0:3][None, :]) @ C_mid.T
                Qc[IV, IV] += (C_mid * self.vib[e, 3:6][None, :]) @ C_mid.T
                Qd = 0.5 * (Phi @ Qc @ Phi.T + Qc) * T
            P_prev = self.P
            Pm = Phi @ P_prev @ Phi.T + Qd
            Pm = 0.5 * (Pm + Pm.T)
            store.A[e - 1] = _solve(Pm, Phi @ P_prev).T
            if self.tracker is not None:
                self.tracker.propagate(Phi, e)
            store.Pm[e] = Pm
            self.P = Pm
            dx_total = np.zeros(n)
            t_e = self._t_e = float(imu.t[idx[e]])
            # GNSS antenna positions
            while g_ptr < len(g_by_epoch) and g_by_epoch[g_ptr] == e:
                tau = self.gnss.t[g_ptr] - t_e
                Cl = s.C @ self.lever
                y = s.r + s.v * tau + Cl - self.gnss.r_ecef[g_ptr]
                H = self._H(3)
                H[:, IP] = _I3
                H[:, IA] = -_skew3(Cl)
                R = self.gnss.cov_ecef[g_ptr] * cfg.gnss_sigma_scale**2 + _I3 * cfg.gnss_sigma_min_m**2
                if cfg.gnss_gate_chi2 > 0:
                    S = H @ self.P @ H.T + R
                    if float(y @ _solve(S, y)) > cfg.gnss_gate_chi2:
                        self.stats.n_gnss_rejected += 1
                        self.stats.gnss_rejected_times.append(float(self.gnss.t[g_ptr]))
                        g_ptr += 1
                        continue
                R_ne = self._enu_rot
                nis = self._update(y, H, R, dx_total)
                self.stats.gnss_innovations.append((self.gnss.t[g_ptr], *(R_ne.T @ y), nis))
                nis_sum += nis
                nis_cnt += 1
                self.stats.n_gnss += 1
                if self.gnss.q[g_ptr] == 2:
                    self.stats.gnss_float_times.append(float(self.gnss.t[g_ptr]))
                if cfg.gnss_velocity_update and self.gnss.v_ecef is not None:
                    # v_ant = v + C (ω_ib × l) − Ω_ie C l; attitude enters through the lever-arm term
                    w_b = sums[6:9] / T
                    Cwl = s.C @ np.cross(w_b, self.lever)
                    y = s.v + Cwl - _OMEGA @ (s.C @ self.lever) - self.gnss.v_ecef[g_ptr]
                    H = self._H(3)
                    H[:, IV] = np.eye(3)
                    H[:, IA] = -skew(Cwl)
                    R = self.gnss.vcov_ecef[g_ptr] * cfg.gnss_sigma_scale**2 \
                        + np.eye(3) * cfg.gnss_velocity_sigma_min_mps**2
                    self._update(y, H, R, dx_total)
                g_ptr += 1
            # pose updates (control-point feedback): position + attitude at the exact exposure time
            while p_ptr < len(p_by_epoch) and p_by_epoch[p_ptr] == e:
                pu = self.poses[p_ptr]
                y, H = pose_innovation(s, pu, pu.time - t_e, sums[6:9] / T, self.n)
                S = H @ self.P @ H.T + pu.cov
                if self.tracker is not None and pu.G is not None:  # the shared errors at their prior
                    S = self.tracker.gate_covariance(S, H, pu.G)
                nis = float(y @ np.linalg.solve(S, y))
                gate = chi2_quantile(1 - cfg.pose_gate_alpha, len(y)) if cfg.pose_gate_alpha > 0 else np.inf
                accepted = nis <= gate
                self.stats.pose_innovations.append((pu.time, nis, bool(accepted)))
                if accepted:
                    self._update(y, H, pu.cov, dx_total, pu.G if self.tracker is not None else None)
                    self.stats.n_pose += 1
                else:
                    self.stats.n_pose_rejected += 1
                p_ptr += 1
            # control-point image updates (tight feedback): 2-D collinearity, one measurement at a time
            if i_ptr < len(i_by_epoch) and i_by_epoch[i_ptr] == e:
                j = i_ptr
                while j < len(i_by_epoch) and i_by_epoch[j] == e:
                    j += 1
                self._image_group(range(i_ptr, j), t_e, sums[6:9] / T, dx_total)
                i_ptr = j
            if self.is_regular[e]:
                if self.static[e] and float(np.linalg.norm(s.v)) < cfg.static_max_speed_mps \
                        and (self.user_static[e] or not self._accelerating(f_e, s.r)):
                    H = self._H(3)
                    H[:, IV] = _I3
                    self._update(s.v.copy(), H, _I3 * cfg.zupt_sigma_mps**2, dx_total)
                    # ZARU: body rate relative to the earth is zero
                    w_b = sums[6:9] / T
                    y = w_b - s.C.T @ OMEGA_IE_ECEF
                    H = self._H(3)
                    H[:, IA] = -s.C.T @ _OMEGA
                    H[:, IBG] = -_I3
                    if n == 21:
                        H[:, ISG] = -np.diag(w_b)
                    sig2 = self.grade.arw**2 / T + np.radians(cfg.zaru_sigma_min_dps) ** 2
                    self._update(y, H, _I3 * sig2, dx_total)
                    self.stats.n_zupt += 1
                    self.stats.zupt_times.append(t_e)
                elif cfg.nhc:
                    vb = s.C.T @ s.v
                    H = self._H(2)
                    H[:, IV] = s.C.T[1:3]
                    H[:, IA] = (s.C.T @ _skew3(s.v))[1:3]
                    Rn = np.diag(sig_nhc**2)
                    if cfg.nhc_gate_chi2 > 0:
                        S = H @ self.P @ H.T + Rn
                        if float(vb[1:3] @ _solve(S, vb[1:3])) > cfg.nhc_gate_chi2:
                            self.stats.n_nhc_rejected += 1
                            continue_nhc = False
                        else:
                            continue_nhc = True
                    else:
                        continue_nhc = True
                    if continue_nhc:
                        self._update(vb[1:3], H, Rn, dx_total)
                        self.stats.n_nhc += 1
            store.t[e] = t_e
            store.x[e] = s.pack()
            store.P[e] = self.P
            store.dx[e] = dx_total
            if self.tracker is not None:
                self.tracker.end_epoch(e)
            if progress is not None and e % every == 0:
                progress(e / N)
        store.A[N - 1] = 0.0
        self.stats.n_epochs = N
        self.stats.gnss_nis_mean = nis_sum / nis_cnt if nis_cnt else float("nan")
        if progress is not None:
            progress(1.0)
        return store


def _inverse_left_jacobian(phi) -> np.ndarray:
    """Inverse left Jacobian of SO(3) at rotation vector ``phi``: d log(exp([δ×]) exp([φ×])) / dδ."""
    th = float(np.linalg.norm(phi))
    S = skew(phi)
    if th < 1e-6:
        return np.eye(3) - 0.5 * S + S @ S / 12.0
    return np.eye(3) - 0.5 * S + (1 / th**2 - (1 + np.cos(th)) / (2 * th * np.sin(th))) * S @ S


def pose_innovation(s: NavState, pu: PoseUpdate, tau: float, w_body, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Innovation y (predicted minus measured) and Jacobian H (m, n) of a pose update taken ``tau`` s after
    the epoch of nominal state ``s``, the body turning at ``w_body`` (rad/s, body axes, w.r.t. inertial).

    The state is carried to the exposure time to first order: ``r + v tau`` and
    ``exp(-[w_ie x] tau) C exp([w_body x] tau)``. With δx = estimate − truth, ``C_est = exp([ψ×]) C_true``
    and the measurement error ``R_true = exp([ε×]) R_meas``, the attitude innovation
    ``log(C_pred R_measᵀ) ≈ ψ + ε``: ``H = J_l⁻¹(y)`` (≈ I) on ψ, ``R = Cov(ε)``; position ``H = [I, τI]``."""
    ys, Hs = [], []
    if pu.r_ecef is not None:
        H = np.zeros((3, n))
        H[:, IP] = np.eye(3)
        H[:, IV] = tau * np.eye(3)
        ys.append(s.r + s.v * tau - pu.r_ecef)
        Hs.append(H)
    if pu.C_ecef_from_body is not None:
        C_pred = exp_so3(-OMEGA_IE_ECEF * tau) @ s.C @ exp_so3(np.asarray(w_body, float) * tau)
        y = log_so3(C_pred @ pu.C_ecef_from_body.T)
        H = np.zeros((3, n))
        H[:, IA] = _inverse_left_jacobian(y)  # d log(exp(ψ) D) / dψ at the current innovation
        ys.append(y)
        Hs.append(H)
    return np.concatenate(ys), np.vstack(Hs)


def initial_state(r_ecef, ned_from_body) -> NavState:
    """A nominal state at rest at ECEF position ``r_ecef`` (m) with attitude ``ned_from_body``."""
    lat, lon, _ = pymap3d.ecef2geodetic(*np.asarray(r_ecef, float))
    C = ecef_from_enu_rotation(lat, lon) @ ENU_FROM_NED @ np.asarray(ned_from_body, float)
    return NavState(r_ecef, np.zeros(3), C)


__all__ = ["EpochStore", "FilterStats", "ForwardFilter", "initial_state", "pose_innovation", "OMEGA_IE"]
