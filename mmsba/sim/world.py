"""Simulated scenes: vertical walls (plan segments with a height) and ground, with target points on
them. Walls also occlude: a point is hidden when the plan-view line of sight crosses another wall
below the wall's top. Mapping-frame metres (ENU); the ground is U = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Wall:
    """A vertical wall from plan point a to b (E, N), from U = 0 up to ``height``; its targets face
    ``normal`` (unit plan vector on the side the targets are on)."""

    a: np.ndarray
    b: np.ndarray
    height: float
    inward_left: bool = True  # targets on the left of a→b

    @property
    def normal(self) -> np.ndarray:
        d = (self.b - self.a) / np.linalg.norm(self.b - self.a)
        left = np.array([-d[1], d[0]])
        return np.array([*(left if self.inward_left else -left), 0.0])


@dataclass
class Scene:
    """Walls plus target points: ids, true xyz (N, 3) m, unit normals (N, 3), role ('control'|'check'),
    and the index of the wall each point is on (-1 = ground)."""

    walls: list[Wall]
    ids: list[str] = field(default_factory=list)
    xyz: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    normal: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    role: list[str] = field(default_factory=list)
    wall_index: np.ndarray = field(default_factory=lambda: np.empty(0, int))

    def add(self, ids, xyz, normal, role, wall_index) -> None:
        n = len(ids)
        self.ids += list(ids)
        self.xyz = np.vstack([self.xyz, np.asarray(xyz, float).reshape(n, 3)])
        self.normal = np.vstack([self.normal, np.asarray(normal, float).reshape(n, 3)])
        self.role += list(role) if not isinstance(role, str) else [role] * n
        self.wall_index = np.concatenate([self.wall_index, np.broadcast_to(wall_index, (n,)).astype(int)])

    def occluded(self, eye: np.ndarray) -> np.ndarray:
        """(N,) True where a wall other than the point's own hides the point from ``eye`` (3,)."""
        hidden = np.zeros(len(self.ids), bool)
        p = self.xyz
        d = p[:, :2] - eye[:2]
        for k, w in enumerate(self.walls):
            e = w.b - w.a
            denom = d[:, 0] * e[1] - d[:, 1] * e[0]
            with np.errstate(divide="ignore", invalid="ignore"):
                r = w.a - eye[:2]
                s = (r[0] * e[1] - r[1] * e[0]) / denom  # along the line of sight, 0..1
                u = (r[0] * d[:, 1] - r[1] * d[:, 0]) / denom  # along the wall, 0..1
            z = eye[2] + s * (p[:, 2] - eye[2])
            cross = (np.abs(denom) > 1e-12) & (s > 1e-6) & (s < 1 - 1e-6) & (u >= 0) & (u <= 1) & (z < w.height)
            hidden |= cross & (self.wall_index != k)
        return hidden


def targets_on_wall(rng: np.random.Generator, wall: Wall, count: int, z_range: tuple[float, float],
                    margin: float = 0.5) -> np.ndarray:
    """``count`` target positions (count, 3) spread along ``wall`` (stratified in length)."""
    length = np.linalg.norm(wall.b - wall.a)
    f = (np.arange(count) + rng.uniform(0.15, 0.85, count)) / count
    f = (margin + f * (length - 2 * margin)) / length
    xy = wall.a + np.outer(f, wall.b - wall.a)
    z = rng.uniform(*z_range, count)
    return np.column_stack([xy, z])
