"""Simulated image measurements: project the true points with the true geometry, keep the visible
ones (in front, inside the image, within range, target facing the camera, not behind a wall), add
Gaussian noise, and optionally turn a fraction into blunders whose indices the truth records."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.io.cameras import CameraModel
from mmsba.sim.world import Scene


@dataclass
class MeasureOptions:
    noise_px: float = 0.5
    max_range_m: float = 40.0
    min_range_m: float = 1.0
    max_incidence_deg: float = 75.0
    max_normalized_radius: float = 1.6  # keeps rays inside the distortion model's monotonic range
    border_px: float = 5.0
    blunder_fraction: float = 0.0
    blunder_px: tuple[float, float] = (3.0, 20.0)


@dataclass
class Measurements:
    """Per measurement: image index, point index, noisy xy (px), true xy (px), blunder offset (px)."""

    image: np.ndarray
    point: np.ndarray
    xy: np.ndarray
    xy_true: np.ndarray
    blunder: np.ndarray


def visible_projections(scene: Scene, camera: CameraModel, cam_from_world: Rigid3,
                        opts: MeasureOptions) -> tuple[np.ndarray, np.ndarray]:
    """Indices of visible points and their exact pixel positions (K, 2)."""
    X = cam_from_world.apply(scene.xyz)
    eye = cam_from_world.inverse().t
    rng_m = np.linalg.norm(X, axis=1)
    ok = (X[:, 2] > 0.05) & (rng_m < opts.max_range_m) & (rng_m > opts.min_range_m)
    ok &= np.hypot(X[:, 0], X[:, 1]) < opts.max_normalized_radius * np.maximum(X[:, 2], 1e-9)
    view = eye - scene.xyz
    cos_inc = np.einsum("ij,ij->i", view, scene.normal) / np.linalg.norm(view, axis=1)
    ok &= cos_inc > np.cos(np.radians(opts.max_incidence_deg))
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return idx, np.empty((0, 2))
    xy = camera.project(X[idx])
    b = opts.border_px
    inside = np.isfinite(xy).all(1) & (xy[:, 0] > b) & (xy[:, 0] < camera.width - b) & (xy[:, 1] > b) & (
        xy[:, 1] < camera.height - b)
    idx, xy = idx[inside], xy[inside]
    hidden = scene.occluded(eye)[idx]
    return idx[~hidden], xy[~hidden]


def measure(scene: Scene, cameras: list[CameraModel], cam_from_world: list[Rigid3], opts: MeasureOptions,
            rng: np.random.Generator) -> Measurements:
    """Measure every image (camera model and pose per image)."""
    im, pt, xy = [], [], []
    for i, (cam, pose) in enumerate(zip(cameras, cam_from_world, strict=True)):
        idx, p = visible_projections(scene, cam, pose, opts)
        im.append(np.full(len(idx), i))
        pt.append(idx)
        xy.append(p)
    image = np.concatenate(im).astype(int) if im else np.empty(0, int)
    point = np.concatenate(pt).astype(int) if pt else np.empty(0, int)
    xy_true = np.vstack(xy) if xy else np.empty((0, 2))
    noisy = xy_true + rng.normal(0, opts.noise_px, xy_true.shape)
    blunder = np.zeros_like(xy_true)
    n_bl = int(round(opts.blunder_fraction * len(image)))
    if n_bl:
        sel = rng.choice(len(image), n_bl, replace=False)
        mag = rng.uniform(*opts.blunder_px, n_bl)
        ang = rng.uniform(0, 2 * np.pi, n_bl)
        d = np.column_stack([mag * np.cos(ang), mag * np.sin(ang)])
        # A blunder stays inside its image (a measurement off the image is refused as bad input, not a blunder):
        # an offset that would leave it points the other way on that axis.
        size = np.array([[cameras[i].width, cameras[i].height] for i in image[sel]], dtype=float)
        out = (noisy[sel] + d < 0.0) | (noisy[sel] + d > size)
        d[out] = -d[out]
        blunder[sel] = d
    return Measurements(image, point, noisy + blunder, xy_true, blunder)
