"""Simulated GNSS antenna positions and the navigation test mission.

:func:`simulate_gnss` samples the truth antenna position (body origin plus the FRD lever arm rotated
by the true attitude) at a set rate, adds white noise with the stated local E, N, U sigmas and drops the
epochs inside outage windows. :func:`nav_mission` is the one place that builds the cart mission used
by the navigation tests and benchmarks (to be pointed to ``mmsba.sim.missions.survey_mission``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from mmsba.geometry.frames import MappingFrame
from mmsba.nav.measurements import GnssFixes
from mmsba.sim.trajectory import MissionBuilder, SplineTrajectory


def simulate_gnss(traj: SplineTrajectory, frame: MappingFrame, lever_arm_body, rate_hz: float = 1.0,
                  sigma_enu=(0.02, 0.02, 0.04), outages=(), seed: int = 0,
                  t_start: float | None = None, t_end: float | None = None) -> tuple[GnssFixes, np.ndarray]:
    """GNSS antenna fixes at ``rate_hz`` with white noise ``sigma_enu`` (m, local E, N, U); returns the
    fixes (with sigmas) and the true antenna positions in the mapping frame (N, 3) m."""
    rng = np.random.default_rng(seed)
    t0 = traj.t_start if t_start is None else t_start
    t1 = traj.t_end if t_end is None else t_end
    t = np.arange(np.ceil(t0 * rate_hz), np.floor(t1 * rate_hz) + 1) / rate_hz
    keep = np.ones(len(t), bool)
    for a, b in outages:
        keep &= ~((t >= a) & (t <= b))
    t = t[keep]
    ant = traj.position(t) + np.einsum("nij,j->ni", traj.world_from_body(t), np.asarray(lever_arm_body))
    sig = np.broadcast_to(np.asarray(sigma_enu, float), (len(t), 3))
    geo = frame.geodetic_from_enu(ant)
    # noise in the local ENU at the antenna (equal to mapping-frame ENU to first order)
    noise = rng.standard_normal((len(t), 3)) * sig
    e, n, u = pymap3d.geodetic2enu(geo[:, 0], geo[:, 1], geo[:, 2], geo[:, 0], geo[:, 1], geo[:, 2])
    lat, lon, h = pymap3d.enu2geodetic(e + noise[:, 0], n + noise[:, 1], u + noise[:, 2],
                                       geo[:, 0], geo[:, 1], geo[:, 2])
    return GnssFixes.from_geodetic(t, lat, lon, h, sig), ant


@dataclass
class NavMission:
    """A simulated mission: truth, mapping frame, GNSS outage windows and stop windows (GPS s)."""

    traj: SplineTrajectory
    frame: MappingFrame
    outages: list
    stops: list
    align_until: float


def nav_mission(outage_minutes: float = 10.0, open_seconds: float = 120.0, speed: float = 1.0,
                static_seconds: float = 60.0, t0: float = 200000.0, seed: int = 0) -> NavMission:
    """Cart survey: ``static_seconds`` at rest (alignment), ``open_seconds`` of driving in open sky,
    then ``outage_minutes`` of loops at ``speed`` m/s with a stop each lap (indoor, no GNSS), then
    ``open_seconds`` of driving outside and a final stop. Field near the NCKU campus (Tainan)."""
    frame = MappingFrame(22.9968, 120.2188, 30.0)
    mb = MissionBuilder(start_xy=(0.0, 0.0), t0=t0, seed=seed)
    mb.stop(static_seconds)
    align_until = mb.now

    def open_drive(duration):
        end = mb.now + duration
        while mb.now < end - 20:
            x, y = mb._xy
            mb.drive([[x + 25, y], [x + 25, y + 15], [x, y + 15], [x, y]], speed=1.5)
            mb.stop(3.0)

    open_drive(open_seconds)
    t_in = mb.now
    mb.drive([[60.0, 0.0]], speed=speed)
    end = t_in + 60.0 * outage_minutes
    lap = 0
    while mb.now < end - 80.0 / speed:
        lap += 1
        w = 20.0 + 5.0 * (lap % 2)
        mb.drive([[60.0 + w, 0.0], [60.0 + w, 12.0], [60.0, 12.0], [60.0, 0.0]], speed=speed)
        mb.stop(5.0)
    mb.drive([[0.0, 0.0]], speed=speed)
    t_out = mb.now
    open_drive(open_seconds)
    mb.stop(20.0)
    traj = mb.build()
    stops = [(a + 0.05, b - 0.05) for a, b in mb.stops]
    return NavMission(traj, frame, [(t_in + 1.0, t_out - 1.0)], stops, align_until)


def write_rtklib_pos(path, fixes: GnssFixes, week: int) -> None:
    """Write fixes as an RTKLIB ``.pos`` file (GPST date/time, lat/lon/height, Q, ns, sdn/sde/sdu),
    times ``fixes.t`` being seconds of GPS week ``week``."""
    from datetime import UTC, datetime, timedelta

    lat, lon, h = pymap3d.ecef2geodetic(fixes.r_ecef[:, 0], fixes.r_ecef[:, 1], fixes.r_ecef[:, 2])
    from mmsba.geometry.frames import ecef_from_enu_rotation

    R = ecef_from_enu_rotation(lat, lon)
    cov_enu = np.swapaxes(R, 1, 2) @ fixes.cov_ecef @ R
    sd = np.sqrt(np.diagonal(cov_enu, axis1=1, axis2=2))
    epoch = datetime(1980, 1, 6, tzinfo=UTC)
    lines = ["% program   : mmsba.sim.gnss (simulated)",
             "%  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)"
             "   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio"]
    for i in range(len(fixes)):
        ms = int(round((week * 604800.0 + fixes.t[i]) * 1000.0))
        ts = epoch + timedelta(milliseconds=ms)
        lines.append(f"{ts:%Y/%m/%d %H:%M:%S}.{ms % 1000:03d} {lat[i]:14.9f} {lon[i]:14.9f} {h[i]:10.4f}"
                     f" {int(fixes.q[i]):3d} {10:3d} {sd[i, 1]:8.4f} {sd[i, 0]:8.4f} {sd[i, 2]:8.4f}"
                     f" {0.0:8.4f} {0.0:8.4f} {0.0:8.4f} {0.0:6.2f} {0.0:6.1f}")
    with open(path, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")


def as_nav_mission(mission, frame: MappingFrame, align_s: float = 60.0) -> NavMission:
    """Adapt a :class:`mmsba.sim.missions.Mission` (``trajectory``, ``outages``, ``stops``; static for
    ``align_s`` at the start) to :class:`NavMission`, so the navigation stages can run on it."""
    stops = [(a + 0.05, b - 0.05) for a, b in mission.stops]
    traj = mission.trajectory
    return NavMission(traj, frame, list(mission.outages), stops, traj.t_start + align_s)
