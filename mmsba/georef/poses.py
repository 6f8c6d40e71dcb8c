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
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dataclass_field

import numpy as np

from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration
from mmsba.geometry.rotations import log_so3, skew
from mmsba.io.calibration import SystemCalibration
from mmsba.io.images import Images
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

    def __len__(self) -> int:
        return len(self.image_ids)

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.image_ids)}

    def world_from_cam(self, i: int) -> Rigid3:
        return Rigid3(self.R[i], self.center[i])


def calibration_jacobian(body_from_cam: Rigid3, h: float = 1e-6) -> np.ndarray:
    """6x6: d[dtheta_body, dlever] / d[lever x, y, z, omega, phi, kappa] of body_from_cam (central diff.)."""
    from mmsba.geometry.rigid import calibration_from_body_from_cam

    lever, opk = calibration_from_body_from_cam(body_from_cam)
    p0 = np.concatenate([lever, opk])
    J = np.zeros((6, 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        a = body_from_cam_from_calibration(p0[:3] + d[:3], *(p0[3:] + d[3:]))
        b = body_from_cam_from_calibration(p0[:3] - d[:3], *(p0[3:] - d[3:]))
        J[:3, k] = log_so3(a.R @ b.R.T) / (2 * h)
        J[3:, k] = (a.t - b.t) / (2 * h)
    return J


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


def image_poses(images: Images, trajectory: Trajectory, calibration: SystemCalibration) -> ImagePoses:
    """Pose and 12-parameter Jacobian of every image at its exposure time.

    Raises ValueError when an image's camera has no calibration, TrajectoryError (naming the image)
    when the trajectory cannot give its pose.
    """
    missing = sorted({c for c in images.camera_ids if c not in calibration.cameras})
    if missing:
        raise ValueError(f"calibration has no lever arm/boresight for camera(s) {', '.join(missing)}")
    t = np.asarray(images.time, float)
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
    return ImagePoses(list(images.ids), list(images.camera_ids), R, C, exposure, etime, sample.sigma, G,
                      {c: cal.covariance for c, cal in calibration.cameras.items()}, sample.position,
                      dict(calibration.cross))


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
