"""Plain, file-format-free inputs of a calibration-field bundle adjustment.

Frames and units: points and camera centres in the mapping frame (local ENU, metres); poses as
``cam_from_world`` (camera x right, y down, z forward); image measurements in pixels with COLMAP's
origin (the top-left pixel's centre is (0.5, 0.5)); sigmas are 1-sigma in the unit of the quantity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pycolmap

from mmsba.geometry.rigid import Rigid3

ROLE_CONTROL = "control"
ROLE_CHECK = "check"
ROLE_TIE = "tie"
ROLES = (ROLE_CONTROL, ROLE_CHECK, ROLE_TIE)


@dataclass
class ImageSpec:
    """One image: its camera and, optionally, a start value of ``cam_from_world``."""

    image_id: int
    camera_id: int
    name: str = ""
    cam_from_world: Rigid3 | None = None


@dataclass
class PointSpec:
    """An object point. ``role`` is control, check or tie; xyz (m, mapping frame) and per-axis
    sigma (m) are given for control and check points, unknown (None) for tie points."""

    point_id: int
    role: str
    xyz: np.ndarray | None = None
    sigma: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"point {self.point_id}: unknown role {self.role!r}")
        if self.xyz is not None:
            self.xyz = np.asarray(self.xyz, dtype=float).reshape(3)
        if self.sigma is not None:
            self.sigma = np.broadcast_to(np.asarray(self.sigma, dtype=float), (3,)).copy()
        if self.role == ROLE_CONTROL and (self.xyz is None or self.sigma is None):
            raise ValueError(f"control point {self.point_id} needs xyz and sigma")


@dataclass
class Observations:
    """Image measurements: (N,) image ids, (N,) point ids, (N, 2) pixels, (N,) isotropic sigma px."""

    image_id: np.ndarray
    point_id: np.ndarray
    xy: np.ndarray
    sigma: np.ndarray

    def __post_init__(self) -> None:
        self.image_id = np.asarray(self.image_id, dtype=np.int64).reshape(-1)
        self.point_id = np.asarray(self.point_id, dtype=np.int64).reshape(-1)
        self.xy = np.asarray(self.xy, dtype=float).reshape(-1, 2)
        n = len(self.image_id)
        self.sigma = np.broadcast_to(np.asarray(self.sigma, dtype=float), (n,)).copy()
        if not (len(self.point_id) == len(self.xy) == n):
            raise ValueError("observation arrays differ in length")
        if np.any(~(self.sigma > 0)):
            raise ValueError("observation sigmas must be positive")

    def __len__(self) -> int:
        return len(self.image_id)

    def subset(self, mask: np.ndarray) -> Observations:
        return Observations(self.image_id[mask], self.point_id[mask], self.xy[mask], self.sigma[mask])


@dataclass
class FieldData:
    """Everything an adjustment needs: cameras (pycolmap.Camera by camera id), images, points and
    image measurements. Nothing here refers to a file format."""

    cameras: dict[int, pycolmap.Camera]
    images: list[ImageSpec]
    points: list[PointSpec]
    observations: Observations
    meta: dict = field(default_factory=dict)

    def point_map(self) -> dict[int, PointSpec]:
        return {p.point_id: p for p in self.points}

    def image_map(self) -> dict[int, ImageSpec]:
        return {im.image_id: im for im in self.images}


def copy_camera(camera: pycolmap.Camera) -> pycolmap.Camera:
    """A deep copy of a pycolmap camera (same id, model, size, params)."""
    return pycolmap.Camera(
        model=camera.model_name,
        width=camera.width,
        height=camera.height,
        params=np.array(camera.params, dtype=float),
        camera_id=camera.camera_id,
    )
