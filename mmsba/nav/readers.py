"""Readers for raw navigation data: RTKLIB ``.pos`` solutions and rtklibexplorer IMU CSV files.

Time is returned as GPS seconds of week (float64, GPST), the scale the IMU and the RTKLIB files share;
the GPS week is returned beside it. Raw IMU *rates* are turned into interval increments by the
trapezoidal rule and rotated into the FRD body frame with ``body_from_imu``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from mmsba.nav.measurements import GnssFixes
from mmsba.sim.imu import G0, ImuData

GPS_EPOCH_UNIX = 315964800  # 1980-01-06T00:00:00 (GPST has no leap seconds: a fixed offset)
WEEK = 604800.0


class NavInputError(ValueError):
    """A navigation input file that cannot be read; names the file and line."""

    def __init__(self, path, message: str, line: int | None = None):
        where = f"{path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {message}")


def _gpst_sow(date: str, time: str) -> tuple[int, float]:
    """'YYYY/MM/DD', 'hh:mm:ss.sss' (GPST) -> (GPS week, seconds of week)."""
    dt = datetime.strptime(date + " " + time.split(".")[0], "%Y/%m/%d %H:%M:%S").replace(tzinfo=UTC)
    frac = float("0." + time.split(".")[1]) if "." in time else 0.0
    s = int(dt.timestamp()) - GPS_EPOCH_UNIX
    week = s // int(WEEK)
    return week, float(s - week * int(WEEK)) + frac


@dataclass
class RtklibPos:
    """An RTKLIB solution: fixes (antenna, with the sdn/sde/sdu/sdne/sdeu/sdun covariance, Q, and the
    velocity with sdvn/sdve/sdvu when the file has them), the raw (vn, ve, vu) columns (N, 3) m/s or
    None, and the GPS week."""

    fixes: GnssFixes
    vel_neu: np.ndarray | None
    week: int
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h: np.ndarray


def read_rtklib_pos(path: str | Path) -> RtklibPos:
    """Read an RTKLIB ``.pos`` file with GPST date/time and lat/lon/height columns."""
    path = Path(path)
    rows, vel, week = [], [], None
    with open(path, encoding="utf-8", errors="replace") as f:
        for ln, line in enumerate(f, 1):
            if line.startswith("%") or not line.strip():
                continue
            p = line.split()
            try:
                wk, sow = _gpst_sow(p[0], p[1])
                vals = [float(x) for x in p[2:13]]
            except (ValueError, IndexError) as e:
                raise NavInputError(path, f"cannot parse solution line ({e})", ln) from None
            if week is None:
                week = wk
            rows.append([sow + (wk - week) * WEEK] + vals)
            if len(p) >= 21:  # vn, ve, vu, sdvn, sdve, sdvu
                try:
                    vel.append([float(x) for x in p[15:21]])
                except ValueError:
                    raise NavInputError(path, "cannot parse velocity columns", ln) from None
    if not rows:
        raise NavInputError(path, "no solution lines")
    a = np.asarray(rows)
    t, lat, lon, h, q = a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4].astype(int)
    # columns after Q, ns: sdn, sde, sdu, sdne, sdeu, sdun (off-diagonals as signed square roots)
    sdn, sde, sdu, sdne, sdeu, sdun = (a[:, 6 + i] for i in range(6))
    cov = np.zeros((len(t), 3, 3))
    cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2] = sde**2, sdn**2, sdu**2
    ssq = lambda x: np.sign(x) * x**2  # noqa: E731
    cov[:, 0, 1] = cov[:, 1, 0] = ssq(sdne)
    cov[:, 0, 2] = cov[:, 2, 0] = ssq(sdeu)
    cov[:, 1, 2] = cov[:, 2, 1] = ssq(sdun)
    fixes = GnssFixes.from_geodetic(t, lat, lon, h, np.ones((len(t), 3)), q, cov_enu=cov)
    v = None
    if len(vel) == len(rows):
        vv = np.asarray(vel)
        v = vv[:, 0:3]
        fixes = fixes.with_velocity_enu(vv[:, [1, 0, 2]], np.maximum(np.abs(vv[:, [4, 3, 5]]), 1e-3))
    return RtklibPos(fixes, v, int(week), lat, lon, h)


@dataclass
class ImuRates:
    """Raw IMU samples in the sensor frame: t (N,) GPS s of week, gyro (N, 3) rad/s, accel (N, 3) m/s²."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray


def rates_to_increments(rates: ImuRates, body_from_imu=None, time_offset_s: float = 0.0) -> ImuData:
    """Trapezoidal increments over (t[k-1], t[k]] in the body frame (drops the first sample)."""
    R = np.eye(3) if body_from_imu is None else np.asarray(body_from_imu, float)
    t = rates.t + time_offset_s
    order = np.argsort(t, kind="stable")
    t, w, f = t[order], rates.gyro[order], rates.accel[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, w, f = t[keep], w[keep], f[keep]
    dt = np.diff(t)[:, None]
    dth = 0.5 * (w[1:] + w[:-1]) * dt @ R.T
    dv = 0.5 * (f[1:] + f[:-1]) * dt @ R.T
    return ImuData(t[1:], dth, dv)


def read_imu_gpst_csv(path: str | Path) -> ImuRates:
    """The rtklibexplorer IMU CSV with GPS time applied: columns gps_week, gps_sow_s, acc_x_g..acc_z_g,
    gyro_x_dps..gyro_z_dps (sensor frame; '#' comment lines and a header line allowed)."""
    path = Path(path)
    header, skip = None, 0
    with open(path, encoding="utf-8") as f:
        for line in f:
            skip += 1
            if line.startswith("#"):
                continue
            header = line.strip().split(",")
            break
    need = ["gps_sow_s", "acc_x_g", "acc_y_g", "acc_z_g", "gyro_x_dps", "gyro_y_dps", "gyro_z_dps"]
    if header is None or any(c not in header for c in need):
        raise NavInputError(path, f"header must contain {', '.join(need)}", 1)
    cols = [header.index(c) for c in need]
    d = np.loadtxt(path, delimiter=",", comments="#", skiprows=skip, usecols=cols, ndmin=2)
    return ImuRates(d[:, 0], np.radians(d[:, 4:7]), d[:, 1:4] * G0)


@dataclass
class TimeTag:
    """RTKLIB time-tag file header: GPST start (week, seconds of week) and its records
    (tick_ms (M,), file_pos (M,))."""

    week: int
    sow: float
    tick_f: int
    ticks: np.ndarray
    file_pos: np.ndarray


def read_time_tag(path: str | Path) -> TimeTag:
    """Read an RTKLIB ``.tag`` file: 60-byte ASCII header, uint32 tick_f, uint32 time (GPST seconds since
    1970), float64 fraction, then (uint32 tick_ms, uint32 file_pos) records, little-endian."""
    path = Path(path)
    b = path.read_bytes()
    if len(b) < 76 or not b.startswith(b"TIMETAG"):
        raise NavInputError(path, "not an RTKLIB time-tag file (no TIMETAG header)")
    tick_f, sec = struct.unpack("<II", b[60:68])
    (frac,) = struct.unpack("<d", b[68:76])
    rec = np.frombuffer(b[76:76 + (len(b) - 76) // 8 * 8], dtype="<u4").reshape(-1, 2)
    s = int(sec) - GPS_EPOCH_UNIX
    week = s // int(WEEK)
    return TimeTag(week, float(s - week * int(WEEK)) + frac, int(tick_f), rec[:, 0].astype(np.int64),
                   rec[:, 1].astype(np.int64))


def read_imu_csv_tag(path: str | Path, tag_path: str | Path | None = None,
                     scale: float | None = None) -> tuple[ImuRates, TimeTag]:
    """The raw rtklibexplorer IMU CSV (acc_x, acc_y, acc_z [g], gyro_x, gyro_y, gyro_z [deg/s], time
    [ms since power-up]) with its RTKLIB time tag (default: ``path + '.tag'``).

    Times: t = tag start + (ms − ms₀)/1000 · scale, with ms₀ the counter of the first complete line
    after the first (the first and last lines may be partial and are dropped). ``scale`` defaults to
    the ratio of the tag's tick span to the CSV's counter span.
    """
    path = Path(path)
    tag = read_time_tag(tag_path if tag_path is not None else path.with_name(path.name + ".tag"))
    rows = []
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = f.read().splitlines()
    for line in lines[1:-1]:
        p = line.split(",")
        if len(p) != 7:
            continue
        try:
            rows.append([float(x) for x in p])
        except ValueError:
            continue
    if len(rows) < 2:
        raise NavInputError(path, "fewer than two complete IMU lines")
    d = np.asarray(rows)
    ms = d[:, 6]
    if scale is None:
        scale = float((tag.ticks[-1] - tag.ticks[0]) / (ms[-1] - ms[0]))
    t = tag.sow + (ms - ms[0]) / 1000.0 * scale
    return ImuRates(t, np.radians(d[:, 3:6]), d[:, 0:3] * G0), tag
