"""Navigation output: :class:`TrajectoryTable` from a :class:`NavSolution`, ``trajectory.csv`` writing.

``trajectory.csv``: ``time,lat,lon,h,roll,pitch,heading,sigma_E,sigma_N,sigma_U,sigma_roll,
sigma_pitch,sigma_heading`` — GPS s, degrees, ellipsoidal m of the body (IMU) origin, attitude of the
FRD body vs the local NED at its position, sigmas in m (local E, N, U) and degrees. The table type and
the writer are ``mmsba.io.trajectory``'s when that module is present; the local fallback writes the same
header atomically (temporary file + rename).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.nav.smoother import NavSolution

HEADER = ["time", "lat", "lon", "h", "roll", "pitch", "heading",
          "sigma_E", "sigma_N", "sigma_U", "sigma_roll", "sigma_pitch", "sigma_heading"]

try:  # the project's I/O layer (lands with the lead's mmsba.io)
    from mmsba.io.trajectory import TrajectoryTable
    from mmsba.io.trajectory import write_trajectory as _io_write_trajectory
except ImportError:  # pragma: no cover - exercised until mmsba.io is merged
    _io_write_trajectory = None

    @dataclass
    class TrajectoryTable:  # type: ignore[no-redef]
        """Trajectory samples: time (N,) s, lat_deg, lon_deg, h (N,), rpy (N, 3) rad, optional sigmas
        sigma_enu (N, 3) m and sigma_rpy (N, 3) rad (same fields as mmsba.io.trajectory's)."""

        time: np.ndarray
        lat_deg: np.ndarray
        lon_deg: np.ndarray
        h: np.ndarray
        rpy: np.ndarray
        sigma_enu: np.ndarray | None = None
        sigma_rpy: np.ndarray | None = None

        def __len__(self) -> int:
            return len(self.time)


def trajectory_table(sol: NavSolution) -> TrajectoryTable:
    """The solution as a trajectory table (geodetic position, local-level attitude, sigmas)."""
    lat, lon, h, rpy, sig_enu, sig_rpy = sol.local_level()
    return TrajectoryTable(sol.t.copy(), lat, lon, h, rpy, sig_enu, sig_rpy)


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_trajectory_csv(path: str | Path, table: TrajectoryTable) -> None:
    """Write ``trajectory.csv`` (the one place to switch to mmsba.io when merged)."""
    if _io_write_trajectory is not None:
        _io_write_trajectory(path, table)
    else:
        write_trajectory_csv_local(path, table)


def write_trajectory_csv_local(path: str | Path, table) -> None:
    """The fallback writer: same header, atomic (temporary file + rename)."""
    deg = np.degrees(table.rpy)
    cols = [table.time, table.lat_deg, table.lon_deg, table.h, deg[:, 0], deg[:, 1], deg[:, 2]]
    fmts = ["%.4f", "%.10f", "%.10f", "%.4f", "%.6f", "%.6f", "%.6f"]
    header = HEADER[:7]
    if table.sigma_enu is not None and table.sigma_rpy is not None:
        sd = np.degrees(table.sigma_rpy)
        cols += [table.sigma_enu[:, 0], table.sigma_enu[:, 1], table.sigma_enu[:, 2], sd[:, 0], sd[:, 1],
                 sd[:, 2]]
        fmts += ["%.5f"] * 3 + ["%.6f"] * 3
        header = HEADER
    data = np.column_stack(cols)
    import io

    buf = io.StringIO()
    np.savetxt(buf, data, fmt=fmts, delimiter=",", header=",".join(header), comments="")
    _atomic_write_text(Path(path), buf.getvalue())


def write_json_summary(path: str | Path, summary: dict) -> None:
    """Write a JSON summary atomically (numpy values converted)."""

    def conv(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        return str(o)

    _atomic_write_text(Path(path), json.dumps(summary, indent=2, default=conv) + "\n")
