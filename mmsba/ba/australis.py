"""Australis-style camera parameters (c, xp, yp, K1–K3, P1, P2, B1, B2; mm) ⇄ pycolmap models.

Australis uses the photogrammetric model of Fraser (1997, "Digital camera self-calibration",
ISPRS J. 52:149–159). Image coordinates (x, y) are in mm, origin at the image centre, x right,
**y up**; the principal point (xp, yp) is given in that system. With x̄ = x − xp, ȳ = y − yp,
r² = x̄² + ȳ², the correction is *added to the measured coordinates*::

    Δx = x̄(K1 r² + K2 r⁴ + K3 r⁶) + P1(r² + 2x̄²) + 2 P2 x̄ȳ + B1 x̄ + B2 ȳ
    Δy = ȳ(K1 r² + K2 r⁴ + K3 r⁶) + 2 P1 x̄ȳ + P2(r² + 2ȳ²)
    x̄ + Δx = −c X/Z,   ȳ + Δy = −c Y/Z      (X, Y, Z in the photo frame: y up, z backward)

so ``x̄ + Δx = c·x_n`` and ``ȳ + Δy = −c·y_n`` with (x_n, y_n) the undistorted normalised camera
ray (COLMAP frame, y down). The correction maps measured → ideal, OpenCV's distortion ideal →
measured, and B2 (shear) has no OpenCV counterpart: the two models are related by a least-squares
fit over a grid of the image, and the largest fit residual is reported in pixels.
Pixel ↔ mm: x = (u − W/2)·s, y = −(v − H/2)·s with COLMAP pixel coordinates (u, v) and pixel size s.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pycolmap
from scipy.optimize import least_squares

NAMES = ("c", "xp", "yp", "K1", "K2", "K3", "P1", "P2", "B1", "B2")


@dataclass
class AustralisCamera:
    """Australis parameters (mm based: c, xp, yp in mm; K1 mm⁻², K2 mm⁻⁴, K3 mm⁻⁶, P1/P2 mm⁻¹,
    B1/B2 unitless), with the sensor's pixel size (mm) and image size (px)."""

    c: float
    xp: float
    yp: float
    K1: float = 0.0
    K2: float = 0.0
    K3: float = 0.0
    P1: float = 0.0
    P2: float = 0.0
    B1: float = 0.0
    B2: float = 0.0
    pixel_size_mm: float = 0.00345
    width: int = 0
    height: int = 0

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in NAMES])

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_vector(v, pixel_size_mm: float, width: int, height: int) -> AustralisCamera:
        return AustralisCamera(*map(float, v), pixel_size_mm=pixel_size_mm, width=width, height=height)


def pixels_to_mm(uv: np.ndarray, width: int, height: int, pixel_size_mm: float) -> np.ndarray:
    uv = np.asarray(uv, dtype=float)
    return np.column_stack([(uv[:, 0] - width / 2) * pixel_size_mm, -(uv[:, 1] - height / 2) * pixel_size_mm])


def ideal_from_measured(v: np.ndarray, xy_mm: np.ndarray) -> np.ndarray:
    """Australis: measured image coordinates (mm) → ideal (x̄ + Δx, ȳ + Δy) (mm)."""
    c, xp, yp, K1, K2, K3, P1, P2, B1, B2 = v
    xb, yb = xy_mm[:, 0] - xp, xy_mm[:, 1] - yp
    r2 = xb * xb + yb * yb
    rad = K1 * r2 + K2 * r2**2 + K3 * r2**3
    dx = xb * rad + P1 * (r2 + 2 * xb * xb) + 2 * P2 * xb * yb + B1 * xb + B2 * yb
    dy = yb * rad + 2 * P1 * xb * yb + P2 * (r2 + 2 * yb * yb)
    return np.column_stack([xb + dx, yb + dy])


def _grid(width: int, height: int, n: int = 25, margin: float = 0.02) -> np.ndarray:
    u = np.linspace(margin * width, (1 - margin) * width, n)
    v = np.linspace(margin * height, (1 - margin) * height, max(2, int(round(n * height / width))))
    U, V = np.meshgrid(u, v)
    return np.column_stack([U.ravel(), V.ravel()])


def australis_from_camera(
    camera: pycolmap.Camera, pixel_size_mm: float, n_grid: int = 25
) -> tuple[AustralisCamera, float]:
    """Fit Australis parameters to a pycolmap camera; returns them and the largest residual (px)."""
    W, H = camera.width, camera.height
    uv = _grid(W, H, n_grid)
    rays = np.asarray(camera.cam_from_img(uv))
    ok = np.all(np.isfinite(rays), axis=1)
    uv, rays = uv[ok], rays[ok]
    xy = pixels_to_mm(uv, W, H, pixel_size_mm)
    target = np.column_stack([rays[:, 0], -rays[:, 1]])

    def resid(v):
        return ((ideal_from_measured(v, xy) - v[0] * target) / pixel_size_mm).ravel()

    f = camera.mean_focal_length()
    cx, cy = camera.principal_point_x, camera.principal_point_y
    v0 = np.array([f * pixel_size_mm, (cx - W / 2) * pixel_size_mm, -(cy - H / 2) * pixel_size_mm, 0, 0, 0, 0, 0, 0, 0])
    scale = np.array([1, 1, 1, 1e-3, 1e-6, 1e-9, 1e-4, 1e-4, 1e-4, 1e-4])
    sol = least_squares(resid, v0, x_scale=scale, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    r = sol.fun.reshape(-1, 2)
    return AustralisCamera.from_vector(sol.x, pixel_size_mm, W, H), float(np.max(np.linalg.norm(r, axis=1)))


def camera_from_australis(
    a: AustralisCamera, model: str = "FULL_OPENCV", camera_id: int = 1, n_grid: int = 25
) -> tuple[pycolmap.Camera, float]:
    """Fit a pycolmap camera (OPENCV or FULL_OPENCV; k4–k6 = 0) to Australis parameters.

    Returns the camera and the largest residual (px) over the image grid.
    """
    W, H, s = a.width, a.height, a.pixel_size_mm
    uv = _grid(W, H, n_grid)
    ideal = ideal_from_measured(a.vector(), pixels_to_mm(uv, W, H, s))
    rays = np.column_stack([ideal[:, 0] / a.c, -ideal[:, 1] / a.c, np.ones(len(uv))])
    n_par = {"OPENCV": 8, "FULL_OPENCV": 12}[model]
    free = [0, 1, 2, 3, 4, 5, 6, 7] + ([8] if model == "FULL_OPENCV" else [])
    p0 = np.zeros(n_par)
    p0[:4] = [a.c / s * (1 - a.B1), a.c / s, W / 2 + a.xp / s, H / 2 - a.yp / s]
    cam = pycolmap.Camera(model=model, width=W, height=H, params=p0, camera_id=camera_id)

    def resid(x):
        p = np.zeros(n_par)
        p[free] = x
        cam.params = p
        return (np.asarray(cam.img_from_cam(rays)) - uv).ravel()

    sol = least_squares(resid, p0[free], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    p = np.zeros(n_par)
    p[free] = sol.x
    cam.params = p
    r = sol.fun.reshape(-1, 2)
    return cam, float(np.max(np.linalg.norm(r, axis=1)))


def write_australis(path, cameras: dict[str, AustralisCamera], fit_px: dict[str, float] | None = None) -> None:
    """Write Australis parameters per camera id as JSON (mm units, see module docstring)."""
    from mmsba.io.atomic import write_json

    fit_px = fit_px or {}
    write_json(
        path,
        {k: {**a.to_dict(), **({"max_fit_residual_px": fit_px[k]} if k in fit_px else {})} for k, a in cameras.items()},
    )


def read_australis(path) -> dict[str, AustralisCamera]:
    """Read the JSON written by :func:`write_australis` (extra keys are ignored); a missing, non-numeric
    or non-finite value, or a pixel size or image size that is not positive, is an InputError."""
    import math
    from pathlib import Path

    from mmsba.io.errors import InputError, load_json

    path = Path(path)
    data = load_json(path)
    if not isinstance(data, dict) or not data:
        raise InputError(path, "expected a non-empty object of camera_id: {Australis parameters}", 1)
    out = {}
    for cid, d in data.items():
        if not isinstance(d, dict):
            raise InputError(path, f"camera '{cid}' must be an object", column=cid)
        missing = [k for k in (*NAMES, "pixel_size_mm", "width", "height") if k not in d]
        if missing:
            raise InputError(path, f"camera '{cid}': missing {', '.join(missing)}", column=cid)
        for k in (*NAMES, "pixel_size_mm", "width", "height"):
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(path, f"camera '{cid}': {k} must be a finite number, got {v!r}", column=k)
            if k in ("pixel_size_mm", "width", "height") and v <= 0:
                raise InputError(path, f"camera '{cid}': {k} must be positive, got {v!r}", column=k)
        out[cid] = AustralisCamera(
            *(float(d[k]) for k in NAMES),
            pixel_size_mm=float(d["pixel_size_mm"]),
            width=int(d["width"]),
            height=int(d["height"]),
        )
    return out
