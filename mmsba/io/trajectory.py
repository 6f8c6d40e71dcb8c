"""INS/GNSS trajectory (`trajectory.csv`): ``time,lat,lon,h,roll,pitch,heading`` plus optional
``sigma_E,sigma_N,sigma_U,sigma_roll,sigma_pitch,sigma_heading``.

Time in GPS seconds; lat/lon degrees, h ellipsoidal metres, of the body (IMU) origin; roll, pitch,
heading degrees of the FRD body relative to the local NED frame at its position; sigmas metres
(local E, N, U) and degrees. Inside, angles are radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.io.csvtable import read_csv, write_csv
from mmsba.io.errors import InputError

COLUMNS = ["time", "lat", "lon", "h", "roll", "pitch", "heading"]
SIGMA_POS = ["sigma_E", "sigma_N", "sigma_U"]
SIGMA_ATT = ["sigma_roll", "sigma_pitch", "sigma_heading"]


@dataclass
class TrajectoryTable:
    """Trajectory samples: time (N,) s, lat_deg, lon_deg, h (N,), rpy (N, 3) rad, optional sigmas
    sigma_enu (N, 3) m and sigma_rpy (N, 3) rad."""

    time: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h: np.ndarray
    rpy: np.ndarray
    sigma_enu: np.ndarray | None = None
    sigma_rpy: np.ndarray | None = None
    path: Path | None = None  # the file it was read from (named in errors)

    def __len__(self) -> int:
        return len(self.time)


def read_trajectory(path: str | Path) -> TrajectoryTable:
    """Read trajectory.csv; times must increase strictly."""
    t = read_csv(path, COLUMNS, SIGMA_POS + SIGMA_ATT)
    time = t.number("time")
    bad = np.flatnonzero(np.diff(time) <= 0)
    if bad.size:
        i = bad[0] + 1
        what = (f"time {time[i]!r} given twice (also on line {t.line_of(i - 1)})" if time[i] == time[i - 1]
                else f"time {time[i]!r} does not increase (previous {time[i - 1]!r})")
        raise InputError(t.path, what, t.line_of(i), "time")
    lat = t.number("lat")
    out_of_range = np.flatnonzero(np.abs(lat) > 90)
    if out_of_range.size:
        raise InputError(t.path, "latitude outside [-90, 90]", t.line_of(out_of_range[0]), "lat")
    lon = t.number("lon")
    out_of_range = np.flatnonzero((lon < -180) | (lon > 360))
    if out_of_range.size:
        raise InputError(t.path, "longitude outside [-180, 360]", t.line_of(out_of_range[0]), "lon")
    sig_p = sig_a = None
    present = [c for c in SIGMA_POS + SIGMA_ATT if t.has(c)]
    if present:
        missing = [c for c in SIGMA_POS + SIGMA_ATT if not t.has(c)]
        if missing:
            raise InputError(t.path, f"sigma columns come as a set; missing {', '.join(missing)}", 1)
        sig_p = t.numbers(SIGMA_POS, positive=True)
        sig_a = np.radians(t.numbers(SIGMA_ATT, positive=True))
    if len(t) < 2:
        raise InputError(t.path, f"{len(t)} sample(s): a trajectory needs at least 2 to interpolate", 1)
    return TrajectoryTable(time, lat, lon, t.number("h"),
                           np.radians(t.numbers(["roll", "pitch", "heading"])), sig_p, sig_a, t.path)


def write_trajectory(path: str | Path, tr: TrajectoryTable) -> None:
    deg = np.degrees(tr.rpy)
    cols = {"time": tr.time, "lat": tr.lat_deg, "lon": tr.lon_deg, "h": tr.h,
            "roll": deg[:, 0], "pitch": deg[:, 1], "heading": deg[:, 2]}
    if tr.sigma_enu is not None and tr.sigma_rpy is not None:
        sd = np.degrees(tr.sigma_rpy)
        cols |= {"sigma_E": tr.sigma_enu[:, 0], "sigma_N": tr.sigma_enu[:, 1], "sigma_U": tr.sigma_enu[:, 2],
                 "sigma_roll": sd[:, 0], "sigma_pitch": sd[:, 1], "sigma_heading": sd[:, 2]}
    write_csv(path, cols)
