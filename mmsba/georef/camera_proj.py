"""Batched projection with pycolmap camera models and its numerical Jacobian (camera frame, px)."""

from __future__ import annotations

import numpy as np

from mmsba.io.cameras import CameraModel


class Projector:
    """Projects camera-frame points (m) to pixels with one cached pycolmap camera per camera id."""

    def __init__(self, cameras: dict[str, CameraModel]):
        self.models = cameras
        self._cams = {cid: c.to_pycolmap() for cid, c in cameras.items()}

    def project(self, camera_ids: np.ndarray, Xc: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points Xc (N, 3) in the frames of cameras ``camera_ids`` (N,); NaN behind."""
        out = np.full((len(Xc), 2), np.nan)
        for cid in np.unique(camera_ids):
            sel = np.flatnonzero(camera_ids == cid)
            front = sel[Xc[sel, 2] > 1e-9]
            if front.size:
                out[front] = np.asarray(self._cams[cid].img_from_cam(np.ascontiguousarray(Xc[front])))
        return out

    def project_with_jacobian(self, camera_ids: np.ndarray, Xc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and d(pixel)/d(Xc) (N, 2, 3) in px/m by central differences (steps 1e-6 |Xc|), the
        point and its 6 steps projected in one call per camera."""
        n = len(Xc)
        h = 1e-6 * np.maximum(np.linalg.norm(Xc, axis=1), 1e-3)
        steps = np.zeros((7, n, 3))
        for k in range(3):
            steps[1 + 2 * k, :, k] = h
            steps[2 + 2 * k, :, k] = -h
        P = self.project(np.tile(camera_ids, 7), (Xc[None] + steps).reshape(-1, 3)).reshape(7, n, 2)
        D = np.stack([(P[1 + 2 * k] - P[2 + 2 * k]) / (2 * h[:, None]) for k in range(3)], axis=2)
        return P[0], D

    def unproject(self, camera_ids: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in the camera frame of pixels xy (N, 2)."""
        out = np.empty((len(xy), 3))
        for cid in np.unique(camera_ids):
            sel = np.flatnonzero(camera_ids == cid)
            uv = np.asarray(self._cams[cid].cam_from_img(np.ascontiguousarray(xy[sel], dtype=float)))
            out[sel] = np.column_stack([uv, np.ones(len(sel))])
        return out / np.linalg.norm(out, axis=1, keepdims=True)
