"""Resected body (IMU) poses with full covariances (`poses.csv`), written by `mmsba resect`, read by
`mmsba nav --pose-updates`.

Columns: ``exposure_id, time, image_ids, camera_ids, lat, lon, h, roll, pitch, heading, n_points,
n_measurements, redundancy, chi2`` then 21 covariance columns ``cov_<a>_<b>`` (upper triangle, row by
row, ``a, b`` in ``E N U aE aN aU``).

* time GPS s; image_ids / camera_ids ``;``-separated; lat/lon degrees, h ellipsoidal m of the body
  (IMU) origin; roll, pitch, heading degrees of the FRD body w.r.t. local NED (as trajectory.csv).
* The covariance is over ``[dE, dN, dU, aE, aN, aU]`` in the **local ENU frame at the body's position**
  (SI: m², m·rad, rad²): position error ``p_true = p + d``, attitude error the rotation vector ``a`` in
  ``R_true = exp([a x]) R`` with ``R = R_enu_from_body`` (a left, local-level-side perturbation).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.geometry.frames import MappingFrame
from mmsba.io.csvtable import read_csv, write_csv
from mmsba.io.errors import InputError

AXES = ["E", "N", "U", "aE", "aN", "aU"]
COV_COLUMNS = [f"cov_{AXES[i]}_{AXES[j]}" for i in range(6) for j in range(i, 6)]
COLUMNS = ["exposure_id", "time", "image_ids", "camera_ids", "lat", "lon", "h", "roll", "pitch", "heading"]
INFO = ["n_points", "n_measurements", "redundancy", "chi2"]


@dataclass
class PoseTable:
    """N body poses: ids, time (N,), image/camera id lists, lat_deg, lon_deg, h (N,), rpy (N, 3) rad,
    cov (N, 6, 6) local ENU at the body (m, rad), info columns (N, 4) and the file lines (when read)."""

    exposure_ids: list[str]
    time: np.ndarray
    image_ids: list[list[str]]
    camera_ids: list[list[str]]
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h: np.ndarray
    rpy: np.ndarray
    cov: np.ndarray
    info: np.ndarray
    lines: list[int] | None = None

    def __len__(self) -> int:
        return len(self.time)


def pose_table(poses, frame: MappingFrame) -> PoseTable:
    """From :class:`mmsba.resection.run.PoseEstimate` s (mapping frame) to a table in local-level terms."""
    n = len(poses)
    pos = np.array([p.world_from_body.t for p in poses]).reshape(n, 3)
    R = np.array([p.world_from_body.R for p in poses]).reshape(n, 3, 3)
    geo = frame.geodetic_from_enu(pos)
    rpy = frame.rpy_from_world_rotation(geo[:, 0], geo[:, 1], R)
    L = np.swapaxes(frame.world_from_local_enu(geo[:, 0], geo[:, 1]), -1, -2)  # enu_from_world
    B = np.zeros((n, 6, 6))
    B[:, :3, :3] = L
    B[:, 3:, 3:] = L
    cov = B @ np.array([p.cov for p in poses]).reshape(n, 6, 6) @ np.swapaxes(B, -1, -2)
    info = np.array([[p.n_points, p.n_measurements, p.redundancy, p.chi2] for p in poses], float).reshape(n, 4)
    return PoseTable([p.exposure_id for p in poses], np.array([p.time for p in poses], float),
                     [list(p.image_ids) for p in poses], [list(p.camera_ids) for p in poses],
                     geo[:, 0], geo[:, 1], geo[:, 2], rpy, 0.5 * (cov + np.swapaxes(cov, -1, -2)), info)


def write_poses(path: str | Path, t: PoseTable) -> None:
    deg = np.degrees(t.rpy).reshape(-1, 3)
    cols = {"exposure_id": t.exposure_ids, "time": t.time, "image_ids": [";".join(x) for x in t.image_ids],
            "camera_ids": [";".join(x) for x in t.camera_ids], "lat": t.lat_deg, "lon": t.lon_deg, "h": t.h,
            "roll": deg[:, 0], "pitch": deg[:, 1], "heading": deg[:, 2]}
    cols |= {c: (t.info[:, k].astype(int) if k < 3 else t.info[:, k]) for k, c in enumerate(INFO)}
    iu = np.triu_indices(6)
    for k, c in enumerate(COV_COLUMNS):
        cols[c] = t.cov[:, iu[0][k], iu[1][k]]
    write_csv(path, cols)


def read_poses(path: str | Path, images=None, time_span: tuple[float, float] | None = None,
               time_tolerance_s: float = 1e-3) -> PoseTable:
    """Read poses.csv. With ``images`` (:class:`mmsba.io.images.Images`) every image id must be known and
    its exposure time match ``time``; with ``time_span`` (t0, t1) GPS s every time must lie inside; every
    covariance must be symmetric positive definite. Any failure: InputError naming file, line, column."""
    t = read_csv(path, COLUMNS + COV_COLUMNS, INFO)
    time = t.number("time")
    lat = t.number("lat")
    for i in np.flatnonzero(np.abs(lat) > 90):
        raise InputError(t.path, "latitude outside [-90, 90]", t.line_of(i), "lat")
    image_ids = [s.split(";") for s in t.text("image_ids")]
    camera_ids = [s.split(";") for s in t.text("camera_ids")]
    if images is not None:
        idx = images.index()
        for i, ids in enumerate(image_ids):
            for im in ids:
                if im not in idx:
                    raise InputError(t.path, f"unknown image id '{im}'", t.line_of(i), "image_ids")
                if abs(images.time[idx[im]] - time[i]) > time_tolerance_s:
                    raise InputError(t.path, f"time {time[i]!r} is not image '{im}' exposure time "
                                     f"{images.time[idx[im]]!r}", t.line_of(i), "time")
    if time_span is not None:
        for i in np.flatnonzero((time < time_span[0]) | (time > time_span[1])):
            raise InputError(t.path, f"time {time[i]!r} outside the trajectory/IMU span "
                             f"({time_span[0]!r} … {time_span[1]!r})", t.line_of(i), "time")
    vals = t.numbers(COV_COLUMNS)
    cov = np.zeros((len(t), 6, 6))
    iu = np.triu_indices(6)
    cov[:, iu[0], iu[1]] = vals
    cov[:, iu[1], iu[0]] = vals
    for i in range(len(t)):
        try:
            np.linalg.cholesky(cov[i])
        except np.linalg.LinAlgError:
            raise InputError(t.path, "covariance is not positive definite", t.line_of(i), "cov_E_E") from None
    info = np.column_stack([t.number(c, default=np.nan) if t.has(c) else np.full(len(t), np.nan) for c in INFO])
    return PoseTable(t.ids("exposure_id"), time, image_ids, camera_ids, lat, t.number("lon"), t.number("h"),
                     np.radians(t.numbers(["roll", "pitch", "heading"])), cov, info.reshape(len(t), 4), t.lines)
