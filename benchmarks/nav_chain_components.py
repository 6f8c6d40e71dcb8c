"""Is the navigation smoother's error chain honest per pose component? Monte Carlo over seeds of the
simulated 10-minute-outage survey (raw IMU + GNSS through the real filter and smoother, the IMU errors the
filter does not model switched on), at every exposure: the mean squared normalised error (e/σ)² of E, N, U,
roll, pitch and yaw-about-vertical (world-side rotation vector) against the chain's marginal sigmas, inside
the outage and under open sky, and the joint NEES of all exposures' pose errors against the chain's joint
covariance (which the many small-variance directions dominate: a component can be off while it is fine).

Errors within a seed are correlated in time, so the intervals are seed bootstraps (95 %).

    PYTHONPATH=. python benchmarks/nav_chain_components.py --seeds 10 --grade tactical [--modelled-imu-only]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from mmsba.geometry.rotations import log_so3
from mmsba.io.trajectory import read_trajectory
from mmsba.io.trajectory_cov import read_trajectory_cov
from mmsba.sim.field import ORIGIN
from mmsba.sim.missions import survey_mission
from mmsba.sim.raw_sensors import RawSensorOptions, simulate_raw_sensors
from mmsba.trajectory import Trajectory

COMPONENTS = ("E", "N", "U", "roll (x)", "pitch (y)", "about vertical (z)")


def seed_errors(seed: int, grade: str, unmodelled: bool = True) -> dict:
    m = survey_mission(seed=seed)
    (o0, o1), = m.outages
    t = np.unique(m.exposure_times)
    with tempfile.TemporaryDirectory() as tmp:
        so = RawSensorOptions(imu_grade=grade, unmodelled_imu=unmodelled)
        r = simulate_raw_sensors(m, ORIGIN, tmp, so, seed=seed, exposure_times=t)
        traj = Trajectory(read_trajectory(r.files["trajectory"]), ORIGIN)
        chain = read_trajectory_cov(r.files["trajectory_cov"])
    est = traj.interpolate(t)
    rot = np.array([log_so3(a @ b.T) for a, b in zip(est.world_from_body, m.trajectory.world_from_body(t),
                                                      strict=True)])
    E = np.hstack([est.position - m.trajectory.position(t), rot])
    R = ORIGIN.ecef_from_world.T
    z2 = E**2 / np.einsum("kii->ki", chain.pose_marginals(t, R))
    v = E.ravel()
    joint = float(v @ np.linalg.solve(chain.pose_covariance(t, R), v) / len(v))
    inside = (t > o0) & (t < o1)
    return {"outage": z2[inside].mean(0), "open sky": z2[~inside].mean(0), "joint": joint}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--grade", default="tactical", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--modelled-imu-only", action="store_true", help="no IMU errors the filter does not model")
    args = ap.parse_args()
    res = []
    for s in range(args.seeds):
        res.append(seed_errors(s, args.grade, not args.modelled_imu_only))
        print(f"seed {s}: joint NEES/dof {res[-1]['joint']:.2f}", flush=True)
    rng = np.random.default_rng(0)
    idx = rng.integers(args.seeds, size=(2000, args.seeds))
    what = args.grade + (", modelled IMU errors only" if args.modelled_imu_only else "")
    print(f"\n| {what}, {args.seeds} seeds, mean (e/σ)² at the exposures [seed bootstrap] | "
          + " | ".join(COMPONENTS) + " |")
    print("|---" * (len(COMPONENTS) + 1) + "|")
    for region in ("outage", "open sky"):
        z = np.array([r[region] for r in res])
        lo, hi = np.percentile(z[idx].mean(1), [2.5, 97.5], axis=0)
        print(f"| {region} | " + " | ".join(f"{a:.2f} [{b:.2f}, {c:.2f}]" for a, b, c in
                                             zip(z.mean(0), lo, hi, strict=True)) + " |")
    j = np.array([r["joint"] for r in res])
    print(f"\njoint NEES/dof of all exposures' pose errors: {j.mean():.2f} (per seed {j.min():.2f}-{j.max():.2f})")


if __name__ == "__main__":
    main()
