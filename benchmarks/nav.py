"""Benchmark: one hour of simulated 200 Hz IMU (navigation grade, 1 Hz GNSS, a 10-minute outage),
forward filter plus RTS smoother. Prints wall and CPU time (user + system of this process: the figure
that holds on a loaded machine) and peak memory (targets, issue #12: 12 s, 1 GB on 2 cores).

    PYTHONPATH=. python benchmarks/nav.py [--minutes 60] [--rate 200]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from mmsba.nav.config import NavConfig
from mmsba.nav.evaluate import errors_against_truth
from mmsba.nav.pipeline import run_navigation
from mmsba.sim.gnss import nav_mission, simulate_gnss
from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

LEVER = (0.1, 0.2, -0.8)


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=200.0)
    a = ap.parse_args(argv)
    open_s = max(60.0, (a.minutes * 60.0 - 60.0 - 600.0 - 60.0) / 2.0)
    t = time.perf_counter()
    m = nav_mission(outage_minutes=10.0, open_seconds=open_s)
    imu0 = simulate_ideal_imu(m.traj, m.frame, a.rate)
    imu, _ = add_imu_errors(imu0, IMU_GRADES["navigation"], seed=1)
    del imu0
    gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, outages=m.outages, seed=2)
    t_sim = time.perf_counter() - t
    rss_sim = peak_rss_mb()
    cfg = NavConfig(lever_arm_antenna_m=LEVER, nhc_sigma_mps=(0.01, 0.03))
    t, c = time.perf_counter(), time.process_time()
    res = run_navigation(imu, gnss, cfg, static_windows=m.stops, detect_stops=False)
    t_nav, c_nav = time.perf_counter() - t, time.process_time() - c
    e = errors_against_truth(res.smoothed, m.traj, m.frame)
    minutes = (m.traj.t_end - m.traj.t_start) / 60
    print(f"mission {minutes:.1f} min, {len(imu)} IMU samples at {a.rate:.0f} Hz, "
          f"{res.stats.n_epochs} epochs, {res.stats.n_gnss} GNSS updates")
    print(f"simulation: {t_sim:.1f} s (peak RSS {rss_sim:.0f} MB)")
    print(f"forward filter + RTS smoother: {t_nav:.1f} s wall, {c_nav:.1f} s CPU (target <= 12 s), "
          f"peak RSS of the process {peak_rss_mb():.0f} MB (target <= 1024 MB)")
    print(f"smoothed position error max {np.abs(e.pos).max(0).round(3)} m (E, N, U)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
