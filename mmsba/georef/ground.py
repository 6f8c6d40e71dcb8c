"""Single-ray georeferencing: the ray of one image measurement intersected with a ground surface.

The surface is a plane ``n . X = d`` in the mapping frame (ENU, m; ``n`` a unit normal) or a
horizontal plane at a given height ``U = h`` (m). Eq. (1) then gives ``s`` directly:
``X = C + s' * d_world`` with ``d_world = R_world_from_cam ray_cam`` and ``s' = (d - n . C) / (n . d_world)``.
Covariance by first-order propagation of the pixel sigma, the pose error parameters (trajectory,
calibration; see :mod:`mmsba.georef.poses`) and the plane's offset sigma (m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.rotations import skew
from mmsba.georef.camera_proj import Projector
from mmsba.georef.intersect import pose_design
from mmsba.georef.poses import ImagePoses


@dataclass(frozen=True)
class GroundPlane:
    """Plane ``normal . X = offset`` in the mapping frame (m); ``sigma_offset`` its 1-sigma (m)."""

    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    offset: float = 0.0
    sigma_offset: float = 0.0

    @staticmethod
    def height(h_m: float, sigma_m: float = 0.0) -> GroundPlane:
        """Horizontal plane at mapping-frame height ``h_m`` (U, m)."""
        return GroundPlane((0.0, 0.0, 1.0), float(h_m), float(sigma_m))

    def unit_normal(self) -> np.ndarray:
        n = np.asarray(self.normal, float)
        return n / np.linalg.norm(n)


@dataclass
class GroundPoint:
    """A single-ray point: xyz (3,) m, covariance (3, 3) m², its image part, scale s (depth, m),
    range (m), incidence angle between ray and plane normal (deg), flag ("" when fine)."""

    xyz: np.ndarray
    cov: np.ndarray
    cov_image: np.ndarray
    s: float
    range_m: float
    incidence_deg: float
    flag: str


def intersect_ground(poses: ImagePoses, projector: Projector, image_id: str, xy, sigma_px: float,
                     plane: GroundPlane, propagate_trajectory: bool = True, propagate_calibration: bool = True,
                     tau_pos_s: float = np.inf, tau_att_s: float = np.inf,
                     max_incidence_deg: float = 85.0) -> GroundPoint:
    """Georeference pixel ``xy`` (px) of image ``image_id`` on ``plane``; flags a ray that misses the
    plane (behind the camera) or grazes it (incidence above ``max_incidence_deg``)."""
    i = poses.index()[image_id]
    cam = np.array([poses.camera_ids[i]], dtype=object)
    xy = np.asarray(xy, float).reshape(1, 2)
    R, C = poses.R[i], poses.center[i]
    n = plane.unit_normal()

    def point(pix: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        dw = R @ projector.unproject(cam, pix)[0]
        denom = float(n @ dw)
        lam = (plane.offset - n @ C) / denom if abs(denom) > 1e-12 else np.nan
        return C + lam * dw, lam, dw

    X, lam, dw = point(xy)
    denom = float(n @ dw)
    incidence = float(np.degrees(np.arccos(min(1.0, abs(denom)))))
    flag = ""
    if not np.isfinite(lam) or lam <= 0:
        flag = "failed: ray does not meet the ground surface in front of the camera"
    elif incidence > max_incidence_deg:
        flag = f"grazing ray: incidence {incidence:.1f} deg > {max_incidence_deg:g}"
    # image part: numerical d X / d pixel
    h = 1e-3
    Jxy = np.zeros((3, 2))
    for k in range(2):
        dpx = np.zeros((1, 2))
        dpx[0, k] = h
        Jxy[:, k] = (point(xy + dpx)[0] - point(xy - dpx)[0]) / (2 * h)
    cov_img = sigma_px**2 * Jxy @ Jxy.T
    # pose part: X = C + lam dw, lam = (d - n.C) / (n.dw); d dw = dtheta x dw
    Pm = np.eye(3) - np.outer(dw, n) / denom
    J_pose = np.hstack([-lam * Pm @ skew(dw), Pm])  # d X / d [dtheta, dC]
    Jp = J_pose @ poses.G[i]
    A, S = pose_design(poses, np.array([i]), Jp[None], propagate_trajectory, propagate_calibration, tau_pos_s,
                       tau_att_s)
    j_off = dw / denom
    cov = cov_img + A @ S @ A.T + plane.sigma_offset**2 * np.outer(j_off, j_off)
    s = float(lam * (R.T @ dw)[2])
    return GroundPoint(X, cov, cov_img, s, float(lam), incidence, flag)
