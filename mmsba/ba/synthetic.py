"""Small seeded calibration scenes for tests and benchmarks of the adjustment engine.

A 3D target field (mapping frame, metres) seen convergently by one FULL_OPENCV camera
(2448×2048 px, f≈1270 px, like one Ladybug5 head) from several stations, with image rolls of
0/90/270 degrees so that the principal point and the distortion decorrelate from the pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from mmsba.ba.problem import ROLE_CHECK, ROLE_CONTROL, ROLE_TIE, FieldData, ImageSpec, Observations, PointSpec
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import rot_z

TRUE_PARAMS = np.array([1270.0, 1271.5, 1230.0, 1018.0, -0.12, 0.05, 2e-4, -3e-4, -0.01, 0.0, 0.0, 0.0])


@dataclass
class SyntheticScene:
    data: FieldData  # noisy measurements, cameras at perturbed start parameters
    true_cam_from_world: dict[int, Rigid3]
    true_points: dict[int, np.ndarray]
    true_camera: pycolmap.Camera
    blunder_mask: np.ndarray  # (N,) True where a blunder was added
    blunder_size: np.ndarray  # (N,) px


def _look_at(centre: np.ndarray, target: np.ndarray, roll: float) -> Rigid3:
    z = target - centre
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    world_from_cam = Rigid3(np.column_stack([x, y, z]) @ rot_z(roll), centre)
    return world_from_cam.inverse()


def make_scene(
    n_stations: int = 8,
    n_points: int = 300,
    n_control: int = 40,
    n_check: int = 15,
    sigma_px: float = 0.5,
    sigma_control_m: float = 0.002,
    blunder_fraction: float = 0.0,
    blunder_range_px: tuple[float, float] = (3.0, 20.0),
    start_params: np.ndarray | None = None,
    seed: int = 0,
) -> SyntheticScene:
    """A seeded scene; measurements get N(0, sigma_px²) noise, control points N(0, sigma_control²)."""
    rng = np.random.default_rng(seed)
    W, H = 2448, 2048
    cam_true = pycolmap.Camera(model="FULL_OPENCV", width=W, height=H, params=TRUE_PARAMS.copy(), camera_id=1)
    # Target field: a wall (x along E, z up) with depth relief, 12 m × 6 m, in front of the stations.
    pts = np.column_stack([rng.uniform(-6, 6, n_points), rng.uniform(-1.5, 1.5, n_points), rng.uniform(0, 6, n_points)])
    target = np.array([0.0, 0.0, 3.0])
    poses: dict[int, Rigid3] = {}
    iid = 1
    for s in range(n_stations):
        ang = np.deg2rad(-50 + 100 * s / max(1, n_stations - 1))
        centre = np.array([10 * np.sin(ang), -10 * np.cos(ang), 1.5 + (s % 3)])
        for roll in (0.0, np.pi / 2, -np.pi / 2):
            poses[iid] = _look_at(centre, target + rng.normal(0, 0.5, 3), roll)
            iid += 1
    ids = np.arange(1, n_points + 1)
    roles = [ROLE_CONTROL] * n_control + [ROLE_CHECK] * n_check + [ROLE_TIE] * (n_points - n_control - n_check)
    rng.shuffle(roles)
    points = []
    for pid, role, X in zip(ids, roles, pts, strict=True):
        if role == ROLE_TIE:
            points.append(PointSpec(int(pid), role))
        else:
            points.append(PointSpec(int(pid), role, X + rng.normal(0, sigma_control_m, 3), np.full(3, sigma_control_m)))
    oi, op, oxy = [], [], []
    for i, T in poses.items():
        pc = T.apply(pts)
        front = pc[:, 2] > 0.5
        uv = np.full((n_points, 2), np.nan)
        uv[front] = np.asarray(cam_true.img_from_cam(pc[front]))
        inside = front & (uv[:, 0] > 20) & (uv[:, 0] < W - 20) & (uv[:, 1] > 20) & (uv[:, 1] < H - 20)
        for k in np.flatnonzero(inside):
            oi.append(i)
            op.append(int(ids[k]))
            oxy.append(uv[k])
    oxy = np.array(oxy) + rng.normal(0, sigma_px, (len(oxy), 2))
    n = len(oxy)
    bl = np.zeros(n, dtype=bool)
    size = np.zeros(n)
    if blunder_fraction > 0:
        k = rng.choice(n, int(round(blunder_fraction * n)), replace=False)
        bl[k] = True
        size[k] = rng.uniform(*blunder_range_px, len(k))
        a = rng.uniform(0, 2 * np.pi, len(k))
        oxy[k] += size[k, None] * np.column_stack([np.cos(a), np.sin(a)])
    start = TRUE_PARAMS.copy() if start_params is None else np.asarray(start_params, float)
    if start_params is None:
        start[:4] += [15.0, 15.0, -10.0, 8.0]
        start[4:9] = 0.0
    cam_start = pycolmap.Camera(model="FULL_OPENCV", width=W, height=H, params=start, camera_id=1)
    images = [ImageSpec(i, 1, f"img{i:03d}") for i in poses]
    data = FieldData({1: cam_start}, images, points, Observations(oi, op, oxy, sigma_px))
    return SyntheticScene(data, poses, {int(p): X for p, X in zip(ids, pts, strict=True)}, cam_true, bl, size)
