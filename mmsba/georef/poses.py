"""Image poses for direct georeferencing, Eq. (1): ``world_from_cam = world_from_body(t) * body_from_cam``.

``world_from_body(t)`` is the INS/GNSS pose interpolated at the exposure time, ``body_from_cam`` the
camera's lever arm and boresight from calibration.json. Beside each pose we keep the Jacobian ``G``
(6 x 12) of the pose perturbation ``[dtheta, dC]`` (world-frame rotation vector, rad; projection-centre
shift, m; left perturbation ``R' = exp(dtheta) R``, ``C' = C + dC``) with respect to the 12 error
parameters of that image:

* 0..5  trajectory: E, N, U (m) and roll, pitch, heading (rad) of the body at the exposure, exactly
  the quantities whose sigmas trajectory.csv states (attitude errors add to the local-level angles);
* 6..11 calibration: lever arm x, y, z (m, body FRD) and boresight omega, phi, kappa (rad, of
  body_from_photo), the order of calibration.json's 6x6 covariance.

Images of one exposure (same time) share the trajectory parameters; images of one camera share the
calibration parameters: :class:`ImagePoses` records both groupings so that propagation is correlated.

Correlation of the trajectory errors between exposures: when the trajectory comes with the
navigation smoother's error chain (``trajectory_cov.npz``, :mod:`mmsba.io.trajectory_cov`), the joint
covariance of all exposures' 6-DOF pose errors is taken from it (full 6×6 per exposure, position–
attitude correlation and the filter's own time correlation). The chain's pose error ``[δp, ε]``
(mapping-frame position, m; world-side rotation vector, rad; estimate − truth) maps to the
parameters above by ``ε = J_p δp + J_r δrpy`` (``J`` = :func:`_attitude_jacobian`), i.e.
``δrpy = J_r⁻¹ (ε − J_p δp)``. Without a chain, :func:`trajectory_covariance` assumes first-order
Gauss–Markov correlation with ``tau_pos`` / ``tau_att`` (a fallback). A camera trigger jitter
σ_t adds ``σ_t² ṗ ṗᵀ`` per exposure (ṗ the parameters' rate of change), independent between exposures.
The calibration's camera–IMU time offset d (calibration.json ``time_offset``) moves every exposure to
stamped time + d; its error e_d (sigma σ_d) is one error of all exposures: the trajectory parameters of
exposure k err by ``ṗ_k e_d``, so ``Cov(traj_k, traj_l)`` gains ``σ_d² ṗ_k ṗ_lᵀ`` for every pair. It is
carried as one more shared calibration parameter (:attr:`ImagePoses.time_offset_sigma_s`,
:func:`mmsba.georef.intersect.pose_parameter_covariance`).
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dataclass_field

import numpy as np

from mmsba.geometry.rigid import Rigid3, calibration_jacobian
from mmsba.geometry.rotations import log_so3, skew
from mmsba.io.calibration import SystemCalibration
from mmsba.io.images import Images
from mmsba.io.trajectory_cov import TrajectoryCovariance
from mmsba.trajectory import Trajectory

N_TRAJ = 6
N_CAL = 6
#: time difference (s) below which two images belong to one exposure
SAME_EXPOSURE_S = 1e-6


@dataclass
class ImagePoses:
    """Poses of M images in the mapping frame (ENU, m).

    ``R`` (M, 3, 3) world_from_cam rotations, ``center`` (M, 3) projection centres; ``exposure`` (M,)
    index into ``exposure_time`` (K,) GPS s; ``traj_sigma`` (K, 6) sigmas (m, rad) or None;
    ``G`` (M, 6, 12) pose Jacobians (see module docstring); ``cal_cov`` camera id -> 6x6 (m, rad) or
    None.
    """

    image_ids: list[str]
    camera_ids: list[str]
    R: np.ndarray
    center: np.ndarray
    exposure: np.ndarray
    exposure_time: np.ndarray
    traj_sigma: np.ndarray | None
    G: np.ndarray
    cal_cov: dict[str, np.ndarray | None]
    body_position: np.ndarray
    #: Cov(calibration of a, calibration of b) for camera pairs, from one trajectory's shared errors
    cal_cross: dict = dataclass_field(default_factory=dict)
    #: joint covariance (6K, 6K) of the exposures' trajectory parameters from the smoother's chain, or None
    traj_cov: np.ndarray | None = None
    #: (K, 6) rate of change of the trajectory parameters at each exposure (m/s, rad/s)
    time_jac: np.ndarray | None = None
    #: 1-sigma of the exposure times (trigger jitter), s
    time_sigma_s: float = 0.0
    #: 1-sigma of the calibration's camera–IMU time offset (s): one error shared by every exposure, through
    #: ``time_jac`` (a calibration error: propagated with the calibration)
    time_offset_sigma_s: float = 0.0
    #: errors shared with the calibration (control-point feedback, :mod:`mmsba.nav.shared_errors`): the
    #: trajectory parameters' sensitivity (K, 6, q) to θ, Cov θ (q, q), and camera → first column of its
    #: 6 calibration errors in θ (Cov(traj_k, cal_c) = shared_rows[k] Cov θ[:, cols])
    shared_rows: np.ndarray | None = None
    shared_cov: np.ndarray | None = None
    shared_cal_cols: dict = dataclass_field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.image_ids)

    @property
    def traj_correlation(self) -> str:
        """Where the exposures' trajectory-error correlation comes from."""
        return "smoother chain" if self.traj_cov is not None else "gauss-markov"

    def trajectory_block(self, exposures: np.ndarray, tau_pos_s: float, tau_att_s: float) -> np.ndarray:
        """Joint covariance (6k, 6k) of the trajectory parameters of ``exposures`` (indices): the
        smoother chain when present, else the Gauss–Markov fallback; plus the trigger jitter."""
        exposures = np.asarray(exposures, int)
        if self.traj_cov is not None:
            idx = (6 * exposures[:, None] + np.arange(6)[None, :]).ravel()
            S = self.traj_cov[np.ix_(idx, idx)].copy()
        else:
            S = trajectory_covariance(self.exposure_time[exposures], self.traj_sigma[exposures], tau_pos_s,
                                      tau_att_s)
        if self.time_sigma_s > 0 and self.time_jac is not None:
            for a, k in enumerate(exposures):
                j = self.time_jac[k]
                S[6 * a:6 * a + 6, 6 * a:6 * a + 6] += self.time_sigma_s**2 * np.outer(j, j)
        return S

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.image_ids)}

    def world_from_cam(self, i: int) -> Rigid3:
        return Rigid3(self.R[i], self.center[i])


def _attitude_jacobian(traj: Trajectory, position: np.ndarray, rpy: np.ndarray,
                       h_pos: float = 1e-2, h_att: float = 1e-6) -> np.ndarray:
    """(K, 3, 6): world-frame rotation vector of world_from_body w.r.t. (E, N, U, roll, pitch, heading)."""
    K = len(position)
    J = np.zeros((K, 3, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h_pos if k < 3 else h_att
        Ra = traj.world_from_body_at(position + d[:3], rpy + d[3:])
        Rb = traj.world_from_body_at(position - d[:3], rpy - d[3:])
        J[:, :, k] = log_so3(Ra @ np.swapaxes(Rb, -1, -2)) / (2 * d[k])
    return J


def _time_jacobian(trajectory: Trajectory, times: np.ndarray, h: float = 0.05) -> np.ndarray:
    """(K, 6): d(E, N, U, roll, pitch, heading)/dt at ``times`` by central differences (inside the span)."""
    lo = np.maximum(times - h, trajectory.t_start)
    hi = np.minimum(times + h, trajectory.t_end)
    a, b = trajectory.interpolate(lo), trajectory.interpolate(hi)
    d_att = (b.rpy - a.rpy + np.pi) % (2 * np.pi) - np.pi
    return np.hstack([b.position - a.position, d_att]) / (hi - lo)[:, None]


def chain_parameter_covariance(chain: TrajectoryCovariance, trajectory: Trajectory, times: np.ndarray,
                               position: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """Joint covariance (6K, 6K) of the trajectory parameters (E, N, U m; roll, pitch, heading rad) at
    ``times`` from the smoother's error chain, through ``δrpy = J_r⁻¹ (ε − J_p δp)``.

    Raises ValueError when the chain does not belong to the trajectory (positions differ) or does
    not cover the times."""
    frame = trajectory.frame
    inside = (chain.t >= trajectory.t_start) & (chain.t <= trajectory.t_end)
    if inside.any():
        gap = np.linalg.norm(frame.enu_from_ecef(chain.r_ecef[inside]) - trajectory._pos(chain.t[inside]), axis=1)
        if gap.max() > 1e-3:
            raise ValueError(f"the trajectory's error chain ({chain.source or 'trajectory_cov.npz'}) does not "
                             f"belong to this trajectory: body positions differ by up to {gap.max():.2f} m")
    C = chain.pose_covariance(times, frame.ecef_from_world.T)
    T = _parameter_transform(trajectory, position, rpy)
    K = len(times)
    C = C.reshape(K, 6, K, 6)
    out = np.einsum("iab,ibjc,jdc->iajd", T, C, T, optimize=True).reshape(6 * K, 6 * K)
    return 0.5 * (out + out.T)


def _parameter_transform(trajectory: Trajectory, position: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """(K, 6, 6): pose error [δp, ε] → trajectory parameters (E, N, U, roll, pitch, heading)."""
    J = _attitude_jacobian(trajectory, position, rpy)
    T = np.zeros((len(position), 6, 6))
    T[:, :3, :3] = np.eye(3)
    Jr_inv = np.linalg.inv(J[:, :, 3:6])
    T[:, 3:, :3] = -Jr_inv @ J[:, :, 0:3]
    T[:, 3:, 3:] = Jr_inv
    return T


def chain_shared_rows(chain: TrajectoryCovariance, trajectory: Trajectory, calibration: SystemCalibration,
                      times: np.ndarray, position: np.ndarray, rpy: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, dict[str, int]] | None:
    """The trajectory parameters' sensitivity (K, 6, q) to the chain's shared errors θ, Cov θ and the
    column of each camera's calibration errors in θ; None when the chain has no shared part.

    Raises ValueError when the chain's calibration errors refer to other calibration values than
    ``calibration`` (the cross-covariance would not hold)."""
    from mmsba.geometry.rigid import calibration_from_body_from_cam
    from mmsba.io.poses_shared import CAL_PARAMS

    sp = chain.shared
    if sp is None:
        return None
    cols: dict[str, int] = {}
    for c, vals in sp.calibration.items():
        if c not in calibration.cameras:
            continue
        lever, opk = calibration_from_body_from_cam(calibration.cameras[c].body_from_cam)
        if np.abs(np.concatenate([lever, opk]) - vals).max() > 1e-9:
            raise ValueError(f"the trajectory's error chain ({chain.source or 'trajectory_cov.npz'}) carries the "
                             f"calibration errors of other lever-arm/boresight values for camera {c} than the "
                             f"calibration given to DG: use the calibration the pose updates were made with")
        cols[c] = sp.names.index(f"cal:{c}:{CAL_PARAMS[0]}")
    F = chain.shared_factor(times, trajectory.frame.ecef_from_world.T).reshape(len(times), 6, -1)
    return _parameter_transform(trajectory, position, rpy) @ F, sp.cov, cols


def image_poses(images: Images, trajectory: Trajectory, calibration: SystemCalibration,
                chain: TrajectoryCovariance | None = None, time_sigma_s: float = 0.0) -> ImagePoses:
    """Pose and 12-parameter Jacobian of every image at its exposure time; with the smoother's
    error ``chain`` the exposures' joint trajectory covariance (their sigmas then come from it);
    ``time_sigma_s`` the exposure-time jitter. The calibration's time offset d (0 without one) is applied:
    every pose is the trajectory at (images.csv time + d); ``exposure_time`` holds those times; its sigma
    (``time_offset.sigma_s``) is kept as :attr:`ImagePoses.time_offset_sigma_s`.

    Raises ValueError when an image's camera has no calibration, TrajectoryError (naming the image)
    when the trajectory cannot give its pose.
    """
    missing = sorted({c for c in images.camera_ids if c not in calibration.cameras})
    if missing:
        raise ValueError(f"calibration has no lever arm/boresight for camera(s) {', '.join(missing)}")
    # the rig's camera–IMU time offset (calibration.json "time_offset"): the exposure is at stamped time + d
    t = np.asarray(images.time, float) + calibration.time_offset_s
    order = np.argsort(t, kind="stable")
    exposure = np.empty(len(t), int)
    times: list[float] = []
    for i in order:
        if not times or t[i] - times[-1] > SAME_EXPOSURE_S:
            times.append(float(t[i]))
        exposure[i] = len(times) - 1
    etime = np.asarray(times)
    first = np.array([np.flatnonzero(exposure == k)[0] for k in range(len(etime))])
    sample = trajectory.interpolate(etime, [images.ids[i] for i in first])
    Jatt = _attitude_jacobian(trajectory, sample.position, sample.rpy)
    cal_J = {c: calibration_jacobian(cal.body_from_cam) for c, cal in calibration.cameras.items()}

    M = len(images)
    R = np.empty((M, 3, 3))
    C = np.empty((M, 3))
    G = np.zeros((M, 6, N_TRAJ + N_CAL))
    for i, cid in enumerate(images.camera_ids):
        k = exposure[i]
        wfb = sample.rigid(k)
        bfc = calibration.cameras[cid].body_from_cam
        wfc = wfb * bfc
        R[i], C[i] = wfc.R, wfc.t
        arm = wfb.R @ bfc.t  # lever arm in the world frame
        # trajectory part: rotation follows the body; centre = position + R_wb lever
        G[i, :3, :6] = Jatt[k]
        G[i, 3:, :3] = np.eye(3)
        G[i, 3:, :6] += -skew(arm) @ Jatt[k]
        # calibration part: body-frame perturbations rotated into the world frame
        G[i, :3, 6:] = wfb.R @ cal_J[cid][:3]
        G[i, 3:, 6:] = wfb.R @ cal_J[cid][3:]
    traj_cov, sigma, shared = None, sample.sigma, None
    if chain is not None:
        traj_cov = chain_parameter_covariance(chain, trajectory, etime, sample.position, sample.rpy)
        sigma = np.sqrt(np.diag(traj_cov)).reshape(-1, 6)
        shared = chain_shared_rows(chain, trajectory, calibration, etime, sample.position, sample.rpy)
    offset_sigma = calibration.time_offset_sigma_s or 0.0
    time_jac = _time_jacobian(trajectory, etime) if time_sigma_s > 0 or offset_sigma > 0 else None
    return ImagePoses(list(images.ids), list(images.camera_ids), R, C, exposure, etime, sigma, G,
                      {c: cal.covariance for c, cal in calibration.cameras.items()}, sample.position,
                      dict(calibration.cross), traj_cov, time_jac, float(time_sigma_s), float(offset_sigma),
                      *(shared if shared is not None else (None, None, {})))


def trajectory_covariance(times: np.ndarray, sigma: np.ndarray, tau_pos_s: float = np.inf,
                          tau_att_s: float = np.inf) -> np.ndarray:
    """Joint covariance (6K, 6K) of the trajectory errors at K exposure times (s) with sigmas (K, 6).

    Per component, the errors of two exposures correlate as ``exp(-|dt| / tau)`` (first-order
    Gauss–Markov); ``tau = inf`` makes them fully correlated, ``tau = 0`` independent. Components do
    not correlate with each other.
    """
    times = np.asarray(times, float)
    K = len(times)
    dt = np.abs(times[:, None] - times[None, :])
    out = np.zeros((K, 6, K, 6))
    for c in range(6):
        tau = tau_pos_s if c < 3 else tau_att_s
        if np.isinf(tau):
            rho = np.ones_like(dt)
        elif tau <= 0:
            rho = np.eye(K)
        else:
            rho = np.exp(-dt / tau)
        out[:, c, :, c] = rho * np.outer(sigma[:, c], sigma[:, c])
    return out.reshape(6 * K, 6 * K)
