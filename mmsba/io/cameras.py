"""Camera intrinsics (`cameras.json`): per camera id a pycolmap model name, width, height (px) and
the model's parameters in pycolmap's order, e.g.::

    {"cam1": {"model": "FULL_OPENCV", "width": 2448, "height": 2048,
              "params": [fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6]}}

Pixel coordinates follow COLMAP: the top-left pixel's centre is (0.5, 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_json
from mmsba.io.errors import InputError, json_key_line, parse_json, read_text


@dataclass
class CameraModel:
    """Intrinsics of one camera: pycolmap model name, image size (px), parameters (pycolmap order)."""

    camera_id: str
    model: str
    width: int
    height: int
    params: np.ndarray

    def to_pycolmap(self, colmap_id: int = 1):
        import pycolmap

        cam = pycolmap.Camera.create_from_model_name(colmap_id, self.model, 1.0, self.width, self.height)
        cam.params = np.asarray(self.params, dtype=float)
        return cam

    @property
    def param_names(self) -> list[str]:
        return [s.strip() for s in self.to_pycolmap().params_info.split(",")]

    def project(self, xyz_cam) -> np.ndarray:
        """Camera-frame points (N, 3) to pixels (N, 2); NaN for points with z <= 0."""
        xyz = np.asarray(xyz_cam, dtype=float).reshape(-1, 3)
        return np.asarray(self.to_pycolmap().img_from_cam(xyz))

    def unproject(self, xy) -> np.ndarray:
        """Pixels (N, 2) to normalised camera-frame rays (N, 3) with z = 1 (undistorted)."""
        cam = self.to_pycolmap()
        uv = np.asarray(cam.cam_from_img(np.asarray(xy, dtype=float).reshape(-1, 2)))
        return np.hstack([uv, np.ones((len(uv), 1))])


def read_cameras(path: str | Path) -> dict[str, CameraModel]:
    """Read cameras.json; raises InputError naming the file, the line of the camera and the field.

    Refused: a camera id given twice, unknown models, a parameter count that does not fit the model,
    non-finite parameters, a focal length that is not positive, a principal point outside the image."""
    import pycolmap

    path = Path(path)
    text = read_text(path)
    data = parse_json(text, path)
    if not isinstance(data, dict) or not data:
        raise InputError(path, "expected a non-empty object of camera_id: {model, width, height, params}", 1)
    cams = {}
    for cid, d in data.items():
        line = json_key_line(text, cid)
        if not isinstance(d, dict):
            raise InputError(path, f"camera '{cid}' must be an object", line, cid)
        for key in ("model", "width", "height", "params"):
            if key not in d:
                raise InputError(path, f"camera '{cid}' has no '{key}'", line, key)
        try:
            proto = pycolmap.Camera.create_from_model_name(1, str(d["model"]), 1.0, 1, 1)
        except (ValueError, RuntimeError):  # pycolmap: "Check failed: ExistsCameraModelWithId"
            raise InputError(path, f"camera '{cid}': unknown pycolmap camera model '{d['model']}'",
                             line, "model") from None
        n_params = proto.params.size
        for key in ("width", "height"):
            if not isinstance(d[key], int) or isinstance(d[key], bool) or d[key] <= 0:
                raise InputError(path, f"camera '{cid}': {key} must be a positive integer, got {d[key]!r}",
                                 line, key)
        params = d["params"]
        if (not isinstance(params, list) or len(params) != n_params
                or not all(isinstance(p, (int, float)) and not isinstance(p, bool) for p in params)):
            raise InputError(path, f"camera '{cid}': params must be {n_params} numbers for {d['model']}",
                             line, "params")
        if not np.all(np.isfinite(params)):
            raise InputError(path, f"camera '{cid}': params must be finite", line, "params")
        names = [s.strip() for s in proto.params_info.split(",")]
        for name, v in zip(names, params, strict=True):
            if name in ("f", "fx", "fy") and v <= 0:
                raise InputError(path, f"camera '{cid}': focal length {name} = {v} must be positive", line, "params")
            limit = {"cx": d["width"], "cy": d["height"]}.get(name)
            if limit is not None and not 0 <= v <= limit:
                raise InputError(path, f"camera '{cid}': principal point {name} = {v} lies outside the image "
                                 f"(0 to {limit} px)", line, "params")
        cams[cid] = CameraModel(cid, str(d["model"]), d["width"], d["height"], np.asarray(params, float))
    return cams


def write_cameras(path: str | Path, cameras: dict[str, CameraModel]) -> None:
    write_json(path, {cid: {"model": c.model, "width": c.width, "height": c.height,
                            "params": [float(p) for p in c.params]} for cid, c in cameras.items()})
