"""A Ladybug5-like panoramic rig on a cart: 5 horizontal cameras 72 deg apart and one looking up,
2448 x 2048 px, f = 4.4 mm / 3.45 um = 1275 px, FULL_OPENCV distortion (k1, k2, p1, p2, k3).

Body frame FRD (IMU). Camera i (1..5) looks at azimuth 72 deg * (i - 1) clockwise from forward;
camera 6 looks up with its image top towards the front. The truth records each camera's
body_from_cam (lever arm and boresight) and its true intrinsics; ``nominal`` intrinsics are the
"factory" values a user starts from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import exp_so3, rot_z
from mmsba.io.cameras import CameraModel

WIDTH, HEIGHT = 2448, 2048
FOCAL_PX = 4.4e-3 / 3.45e-6
#: camera frame axes expressed in the body frame for a camera looking forward (x_c = right, y_c = down)
BODY_FROM_CAM_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: looking up (z_c = -z_b), image x to the right (y_b), image y towards the front (x_b)
BODY_FROM_CAM_UP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class RigTruth:
    """Per camera id: true body_from_cam, true and nominal intrinsics."""

    body_from_cam: dict[str, Rigid3]
    cameras: dict[str, CameraModel]
    nominal: dict[str, CameraModel]

    @property
    def camera_ids(self) -> list[str]:
        return list(self.body_from_cam)


def ladybug_rig(seed: int = 0, rig_center=(0.32, 0.02, -0.95), radius: float = 0.045,
                mount_rpy_deg=(0.8, -0.5, 1.5), lever_arm=None, boresight_rotvec=None) -> RigTruth:
    """Build the rig truth.

    ``rig_center`` is the rig's centre in the body frame (m, FRD: 0.95 m above the IMU);
    ``mount_rpy_deg`` rotates the whole rig relative to the body. ``lever_arm`` / ``boresight_rotvec``
    (dicts camera id → (3,)) override a camera's lever arm (m) or add a rotation (rad, body axes)
    for tests that swap in known values.
    """
    rng = np.random.default_rng(seed)
    r, p, y = np.radians(mount_rpy_deg)
    from mmsba.geometry.rotations import rpy_to_matrix

    body_from_rig = Rigid3(rpy_to_matrix(r, p, y), rig_center)
    bfc, cams, nominal = {}, {}, {}
    for i in range(6):
        cid = f"cam{i + 1}"
        if i < 5:
            az = np.radians(72.0 * i)
            R = rot_z(az) @ BODY_FROM_CAM_FORWARD
            t = radius * np.array([np.cos(az), np.sin(az), 0.0])
        else:
            R = BODY_FROM_CAM_UP
            t = np.array([0.0, 0.0, -0.06])
        R = exp_so3(rng.normal(0, np.radians(0.05), 3)) @ R  # assembly tolerance
        t = t + rng.normal(0, 0.0005, 3)
        pose = body_from_rig * Rigid3(R, t)
        if lever_arm is not None and cid in lever_arm:
            pose = Rigid3(pose.R, lever_arm[cid])
        if boresight_rotvec is not None and cid in boresight_rotvec:
            pose = Rigid3(exp_so3(boresight_rotvec[cid]) @ pose.R, pose.t)
        bfc[cid] = pose
        f = FOCAL_PX * (1 + rng.normal(0, 0.002))  # these sigmas: nominal_camera_cov() below
        params = np.array([f, f * (1 + rng.normal(0, 2e-5)),
                           WIDTH / 2 + rng.normal(0, 8), HEIGHT / 2 + rng.normal(0, 8),
                           -0.12 + rng.normal(0, 0.005), 0.03 + rng.normal(0, 0.002),
                           rng.normal(0, 2e-4), rng.normal(0, 2e-4), -0.004 + rng.normal(0, 5e-4),
                           0.0, 0.0, 0.0])
        cams[cid] = CameraModel(cid, "FULL_OPENCV", WIDTH, HEIGHT, params)
        nom = np.array([FOCAL_PX, FOCAL_PX, WIDTH / 2, HEIGHT / 2, -0.12, 0.03, 0.0, 0.0, -0.004, 0, 0, 0])
        nominal[cid] = CameraModel(cid, "FULL_OPENCV", WIDTH, HEIGHT, nom)
    return RigTruth(bfc, cams, nominal)


def nominal_camera_cov() -> tuple[np.ndarray, np.ndarray]:
    """(parameter indices, covariance) of the true intrinsics about the nominal ones, as drawn above:
    fx = F (1 + 0.002 n), fy = fx (1 + 2e-5 n'), c 8 px, k1 0.005, k2 0.002, p1 p2 2e-4, k3 5e-4;
    k4-k6 are 0 in both. The factory sigmas a user would state for these cameras."""
    sf = 0.002 * FOCAL_PX
    cov = np.zeros((9, 9))
    cov[:2, :2] = sf**2
    cov[1, 1] += (2e-5 * FOCAL_PX) ** 2
    cov[2:, 2:] = np.diag(np.array([8.0, 8.0, 0.005, 0.002, 2e-4, 2e-4, 5e-4]) ** 2)
    return np.arange(9), cov
