"""INS/GNSS trajectory in the mapping frame, interpolated at exposure times.

Positions (body/IMU origin, mapping-frame ENU, m) by a cubic spline, attitude (``world_from_body``)
by spherical linear interpolation, sigmas linearly. An exposure outside the trajectory's time span,
or inside a gap between samples longer than ``max_gap_s``, is an error that names the image — never
an extrapolation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from mmsba.geometry.frames import MappingFrame
from mmsba.geometry.rigid import Rigid3
from mmsba.io.errors import InputError
from mmsba.io.trajectory import TrajectoryTable


class TrajectoryError(InputError):
    """An exposure the trajectory cannot give a pose for: names the image and the trajectory file (when
    the table was read from one): the two input files disagree."""

    def __init__(self, message: str, path=None):
        super().__init__(path if path is not None else "trajectory", message)


@dataclass
class PoseSample:
    """Interpolated body poses at M times: position ENU (M, 3) m, world_from_body (M, 3, 3), local-level
    roll/pitch/heading (M, 3) rad, and sigmas (M, 6) = E, N, U (m), roll, pitch, heading (rad) or None."""

    time: np.ndarray
    position: np.ndarray
    world_from_body: np.ndarray
    rpy: np.ndarray
    sigma: np.ndarray | None

    def rigid(self, i: int) -> Rigid3:
        return Rigid3(self.world_from_body[i], self.position[i])


class Trajectory:
    """A sampled trajectory (``TrajectoryTable``) in a mapping frame, ready for interpolation."""

    def __init__(self, table: TrajectoryTable, frame: MappingFrame, max_gap_s: float = 1.0):
        if len(table) < 2:
            raise TrajectoryError("a trajectory needs at least two samples", table.path)
        self.table = table
        self.frame = frame
        self.max_gap_s = float(max_gap_s)
        self.time = np.asarray(table.time, float)
        self.position = frame.enu_from_geodetic(table.lat_deg, table.lon_deg, table.h)
        self.world_from_body = frame.world_from_body_rotation(table.lat_deg, table.lon_deg, table.rpy)
        self._pos = CubicSpline(self.time, self.position, axis=0)
        self._att = Slerp(self.time, Rotation.from_matrix(self.world_from_body))
        self.sigma = (None if table.sigma_enu is None
                      else np.hstack([table.sigma_enu, table.sigma_rpy]))

    @property
    def t_start(self) -> float:
        return float(self.time[0])

    @property
    def t_end(self) -> float:
        return float(self.time[-1])

    def check(self, times, names: Sequence[str] | None = None) -> None:
        """Raise TrajectoryError for the first time outside the span or inside a gap > max_gap_s."""
        times = np.atleast_1d(np.asarray(times, float))
        names = names if names is not None else [f"t={t:.3f}" for t in times]
        unknown = np.flatnonzero(~np.isfinite(times))
        if unknown.size:
            i = unknown[0]
            raise TrajectoryError(f"image '{names[i]}' has no exposure time (images.csv): the trajectory cannot "
                                  f"be interpolated; {unknown.size} image(s) so", self.table.path)
        outside = np.flatnonzero((times < self.t_start) | (times > self.t_end))
        if outside.size:
            i = outside[0]
            raise TrajectoryError(f"image '{names[i]}' at t = {times[i]:.3f} s is outside the trajectory "
                                  f"({self.t_start:.3f} … {self.t_end:.3f} s); {outside.size} exposure(s) so",
                                  self.table.path)
        k = np.clip(np.searchsorted(self.time, times, side="right"), 1, len(self.time) - 1)
        gap = self.time[k] - self.time[k - 1]
        bad = np.flatnonzero(gap > self.max_gap_s)
        if bad.size:
            i = bad[0]
            raise TrajectoryError(f"image '{names[i]}' at t = {times[i]:.3f} s falls in a trajectory gap of "
                                  f"{gap[i]:.2f} s (limit {self.max_gap_s:.2f} s); {bad.size} exposure(s) so",
                                  self.table.path)

    def interpolate(self, times, names: Sequence[str] | None = None) -> PoseSample:
        """Poses at ``times`` (GPS s); ``names`` (image ids) are used in errors."""
        times = np.atleast_1d(np.asarray(times, float))
        self.check(times, names)
        pos = self._pos(times)
        R = self._att(times).as_matrix()
        geo = self.frame.geodetic_from_enu(pos)
        rpy = self.frame.rpy_from_world_rotation(geo[:, 0], geo[:, 1], R)
        sigma = None
        if self.sigma is not None:
            sigma = np.column_stack([np.interp(times, self.time, self.sigma[:, j]) for j in range(6)])
        return PoseSample(times, pos, R, rpy, sigma)

    def world_from_body_at(self, position, rpy) -> np.ndarray:
        """R_world_from_body (…, 3, 3) from a mapping-frame position and local-level roll/pitch/heading;
        the map that the trajectory sigmas refer to (used for error propagation)."""
        geo = self.frame.geodetic_from_enu(position)
        return self.frame.world_from_body_rotation(geo[..., 0], geo[..., 1], rpy)
