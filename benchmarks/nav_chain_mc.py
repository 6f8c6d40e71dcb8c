"""Does the smoother's error chain (trajectory_cov.npz) describe how the real filter's errors correlate
in time? Monte Carlo over seeds of the simulated 10-min-outage survey (raw IMU + GNSS, the real
pipeline, the unmodelled errors on): the joint 12-dof NEES of the pose errors at two exposures
``--lag`` s apart inside the outage, with the chain's cross-covariance and with it set to zero
(what a per-epoch 6x6 alone would give) — equal in expectation, so also — the NEES of the error's
*change* over the lag, whose covariance C11 + C22 − C12 − C21 needs the cross-covariance, and the
sample correlation of the position errors against the predicted one.

    PYTHONPATH=. python benchmarks/nav_chain_mc.py --seeds 20 --lag 60
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np
from scipy.stats import chi2

from mmsba.geometry.rotations import log_so3
from mmsba.io.trajectory import read_trajectory
from mmsba.io.trajectory_cov import read_trajectory_cov
from mmsba.sim.field import ORIGIN
from mmsba.sim.missions import survey_mission
from mmsba.sim.raw_sensors import RawSensorOptions, simulate_raw_sensors
from mmsba.trajectory import Trajectory


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--lag", type=float, default=60.0)
    ap.add_argument("--grade", default="navigation")
    args = ap.parse_args()
    full, diag, e_all, C_all, dfull, ddiag = [], [], [], [], [], []
    for seed in range(args.seeds):
        m = survey_mission(seed=seed)
        (o0, o1), = m.outages
        t = np.unique(m.exposure_times)
        t1 = t[np.searchsorted(t, 0.5 * (o0 + o1) - 0.5 * args.lag)]
        t2 = t[np.searchsorted(t, t1 + args.lag)]
        tt = np.array([t1, t2])
        with tempfile.TemporaryDirectory() as tmp:
            r = simulate_raw_sensors(m, ORIGIN, tmp, RawSensorOptions(imu_grade=args.grade, chain_rate_hz=0.05),
                                     seed=seed, exposure_times=tt)
            traj = Trajectory(read_trajectory(r.files["trajectory"]), ORIGIN)
            chain = read_trajectory_cov(r.files["trajectory_cov"])
        est = traj.interpolate(tt)
        rot = [log_so3(a @ b.T) for a, b in zip(est.world_from_body, m.trajectory.world_from_body(tt), strict=True)]
        e = np.hstack([est.position - m.trajectory.position(tt), np.array(rot)]).ravel()
        C = chain.pose_covariance(tt, ORIGIN.ecef_from_world.T)
        Cd = C.copy()
        Cd[:6, 6:] = Cd[6:, :6] = 0.0
        full.append(e @ np.linalg.solve(C, e))
        diag.append(e @ np.linalg.solve(Cd, e))
        # the change of the error over the lag: its covariance needs the cross-covariance
        D = np.hstack([np.eye(6), -np.eye(6)])
        dd = D @ e
        dfull.append(dd @ np.linalg.solve(D @ C @ D.T, dd))
        ddiag.append(dd @ np.linalg.solve(D @ Cd @ D.T, dd))
        e_all.append(e)
        C_all.append(C)
        print(f"seed {seed}: NEES/12 with the chain {full[-1] / 12:.2f}, without cross-covariance {diag[-1] / 12:.2f}",
              flush=True)
    N = args.seeds
    lo, hi = chi2.ppf([0.025, 0.975], 12 * N) / (12 * N)
    E = np.array(e_all)
    C = np.array(C_all)
    pred = np.mean([c[0, 6] / np.sqrt(c[0, 0] * c[6, 6]) for c in C]), np.mean(
        [c[1, 7] / np.sqrt(c[1, 1] * c[7, 7]) for c in C])
    z = E / np.sqrt(np.einsum("kii->ki", C))
    samp = np.mean(z[:, 0] * z[:, 6]), np.mean(z[:, 1] * z[:, 7])
    print(f"\n| {args.grade}, two exposures {args.lag:g} s apart in the outage, {N} seeds | value | 95 % interval |")
    print("|---|---|---|")
    print(f"| joint NEES/12 with the chain's cross-covariance | {np.mean(full) / 12:.2f} | [{lo:.2f}, {hi:.2f}] |")
    print(f"| joint NEES/12 with the cross-covariance set to zero | {np.mean(diag) / 12:.2f} | [{lo:.2f}, {hi:.2f}] |")
    lo6, hi6 = chi2.ppf([0.025, 0.975], 6 * N) / (6 * N)
    print(f"| NEES/6 of the error's change over the lag, with the chain | {np.mean(dfull) / 6:.2f} | "
          f"[{lo6:.2f}, {hi6:.2f}] |")
    print(f"| the same with the cross-covariance set to zero | {np.mean(ddiag) / 6:.2f} | [{lo6:.2f}, {hi6:.2f}] |")
    band = 2 / np.sqrt(N)
    print(f"| correlation of E errors: predicted (mean) / sample | {pred[0]:.2f} / {samp[0]:.2f} | ±{band:.2f} |")
    print(f"| correlation of N errors: predicted (mean) / sample | {pred[1]:.2f} / {samp[1]:.2f} | ±{band:.2f} |")


if __name__ == "__main__":
    main()
