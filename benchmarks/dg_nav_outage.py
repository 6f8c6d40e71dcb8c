"""Is DG through a 10-minute GNSS outage honest when its trajectory comes from the navigation filter?

For each seed: the survey scenario (street, 10-min indoor loop, street) is simulated with raw IMU +
GNSS (and the errors the filter does not model: degraded GNSS at the entrance, IMU misalignment and
vibration, trigger jitter), navigated by the real pipeline (forward EKF + RTS smoother, paper baseline:
no ZUPT, no NHC) and georeferenced with a stand-in calibration (truth disturbed by 1 cm / 0.02° with
those sigmas) and the true intrinsics. Errors against the *true* coordinates.

Printed: the smoother's 6-DOF NEES inside the outage (one exposure per seed at the outage middle:
independent across seeds, χ²(6·N); and all outage exposures pooled), and the DG check-point NEES
(e^T Σ^-1 e / 3) with the error chain, with the old 30 s / 60 s Gauss–Markov fallback, and with
independent exposures. Intervals: χ² 95 % for one check point per seed (independent across seeds);
for all check points pooled the points of one seed share the trajectory errors, so the interval is a
bootstrap over seeds.

    PYTHONPATH=. python benchmarks/dg_nav_outage.py --seeds 20 [--grade tactical] [--zupt] [--nhc] [--no-unmodelled]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import chi2

from mmsba.georef.intersect import IntersectOptions
from mmsba.georef.run import DGOptions, georeference
from mmsba.georef.stand_in import stand_in_calibration
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.sim.field import ORIGIN
from mmsba.sim.scenario import SimOptions, run_simulation

VARIANTS = {
    "error chain (trajectory_cov.npz)": dict(),
    "fallback: Gauss-Markov 30 s / 60 s": dict(use_trajectory_chain=False),
    "exposures independent": dict(use_trajectory_chain=False, tau=0.0),
}


def smoother_nees(sim) -> tuple[float, np.ndarray]:
    """6-DOF NEES of the smoothed pose at the exposure nearest the outage middle, and at every
    exposure inside the outage (mapping-frame position m, world-side rotation vector rad)."""
    from mmsba.trajectory import Trajectory

    (o0, o1), = sim.mission.outages
    true_t = np.unique(sim.mission.exposure_times)
    inside = (true_t > o0 + 5) & (true_t < o1 - 5)
    traj = Trajectory(sim.project.trajectory, ORIGIN)
    est = traj.interpolate(true_t[inside])  # the navigation solution at the true exposure times
    tp = sim.mission.trajectory.position(true_t[inside])
    tR = sim.mission.trajectory.world_from_body(true_t[inside])
    from mmsba.geometry.rotations import log_so3

    e = np.hstack([est.position - tp, np.array([log_so3(a @ b.T) for a, b in zip(est.world_from_body, tR,
                                                                                 strict=True)])])
    P = sim.project.trajectory_cov.pose_marginals(true_t[inside], ORIGIN.ecef_from_world.T)
    nees = np.einsum("ki,ki->k", e, np.linalg.solve(P, e[..., None])[..., 0])
    k = len(nees) // 2
    return float(nees[k]), nees, e[k] / np.sqrt(np.diag(P[k]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--grade", default="navigation")
    ap.add_argument("--zupt", action="store_true")
    ap.add_argument("--nhc", action="store_true")
    ap.add_argument("--indoor-minutes", type=float, default=10.0)
    ap.add_argument("--no-unmodelled", action="store_true",
                    help="without the errors the filter does not model (IMU misalignment/vibration, float GNSS)")
    args = ap.parse_args()
    rng = np.random.default_rng(12345)
    mid, pooled_sm, zmids = [], [], []
    per_seed = {k: [] for k in VARIANTS}
    one_point = {k: [] for k in VARIANTS}
    rms, t_sim, t_dg = [], [], []
    for seed in range(args.seeds):
        t0 = time.perf_counter()
        sensors = {"imu_grade": args.grade, "nav": {"zupt": args.zupt, "nhc": args.nhc}}
        if args.no_unmodelled:
            sensors |= {"unmodelled_imu": False, "degraded_s": 0.0}
        sim = run_simulation(SimOptions("survey", seed, indoor_minutes=args.indoor_minutes, sensors=sensors))
        t_sim.append(time.perf_counter() - t0)
        m, allk, zmid = smoother_nees(sim)
        mid.append(m)
        zmids.append(zmid)
        pooled_sm.append(allk)
        truth_cal = SystemCalibration({c: CameraCalibration(p) for c, p in sim.rig.body_from_cam.items()}, "truth")
        cal = stand_in_calibration(truth_cal, 0.01, 0.02, seed=10 + seed)
        truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
        pick = None
        for name, v in VARIANTS.items():
            tau = v.get("tau")
            it = IntersectOptions() if tau is None else IntersectOptions(tau_pos_s=tau, tau_att_s=tau)
            t0 = time.perf_counter()
            r = georeference(sim.project, cal, sim.rig.cameras,
                             DGOptions(it, ("check",), pass_gap_s=20.0, max_range_m=9.0, write_ply=False,
                                       use_trajectory_chain=v.get("use_trajectory_chain", True)))
            if name.startswith("error chain"):
                t_dg.append(time.perf_counter() - t0)
            c = r.checks
            ok = np.array([not f for f in c.flag]) & np.isfinite(c.d).all(1)
            idx = r.points.index()
            e = np.array([r.points.xyz[idx[p]] - truth[p] for p in c.ids])[ok]
            cov = np.array([r.points.cov[idx[p]] for p in c.ids])[ok]
            nees = np.einsum("ki,ki->k", e, np.linalg.solve(cov, e[..., None])[..., 0]) / 3
            per_seed[name].append(nees)
            if pick is None:
                pick = int(rng.integers(len(nees)))
                rms.append(float(np.sqrt(np.mean(np.sum(e**2, 1)))))
            one_point[name].append(nees[min(pick, len(nees) - 1)])
        print(f"seed {seed}: sim+nav {t_sim[-1]:.1f} s, DG {t_dg[-1]:.1f} s, smoother NEES (mid) {m / 6:.2f}, "
              f"DG check 3D RMS {rms[-1]:.3f} m, NEES " + ", ".join(
                  f"{np.mean(per_seed[k][-1]):.2f}" for k in VARIANTS), flush=True)
    N = args.seeds
    lo6, hi6 = chi2.ppf([0.025, 0.975], 6 * N) / (6 * N)
    lo3, hi3 = chi2.ppf([0.025, 0.975], 3 * N) / (3 * N)
    pooled = np.concatenate(pooled_sm) / 6
    print(f"\n## {args.grade} grade, {args.indoor_minutes:g}-min outage, ZUPT {args.zupt}, NHC {args.nhc}, "
          f"{N} seeds\n")
    print("| quantity | value | 95 % interval | inside |\n|---|---|---|---|")
    print(f"| smoother 6-DOF NEES/6 at the outage middle (one per seed, chi2 {6 * N} dof) | {np.mean(mid) / 6:.2f} | "
          f"[{lo6:.2f}, {hi6:.2f}] | {'yes' if lo6 < np.mean(mid) / 6 < hi6 else 'NO'} |")
    zm = np.sqrt(np.mean(np.square(zmids), axis=0))
    print(f"| smoother RMS normalised error at the outage middle, E N U roll pitch heading (world axes) | "
          f"{' '.join(f'{v:.2f}' for v in zm)} | chi2 {N} dof: [{np.sqrt(chi2.ppf(0.025, N) / N):.2f}, "
          f"{np.sqrt(chi2.ppf(0.975, N) / N):.2f}] | — |")
    boot = [np.mean(np.concatenate([pooled_sm[i] for i in rng.integers(N, size=N)])) / 6 for _ in range(2000)]
    print(f"| smoother NEES/6, all {len(pooled)} outage exposures (seed bootstrap) | {pooled.mean():.2f} | "
          f"[{np.percentile(boot, 2.5):.2f}, {np.percentile(boot, 97.5):.2f}] | — |")
    for name in VARIANTS:
        one = np.mean(one_point[name])
        allp = np.concatenate(per_seed[name])
        bs = [np.mean(np.concatenate([per_seed[name][i] for i in rng.integers(N, size=N)])) for _ in range(2000)]
        print(f"| DG check NEES/3, {name}: one point per seed (chi2 {3 * N} dof) | {one:.2f} | "
              f"[{lo3:.2f}, {hi3:.2f}] | {'yes' if lo3 < one < hi3 else 'NO'} |")
        print(f"| DG check NEES/3, {name}: all {len(allp)} points (seed bootstrap of the mean) | {allp.mean():.2f} | "
              f"[{np.percentile(bs, 2.5):.2f}, {np.percentile(bs, 97.5):.2f}] | — |")
    print(f"\nDG check-point 3D RMS (true coordinates): {np.sqrt(np.mean(np.square(rms))):.3f} m "
          f"(paper, Table 4 without feedback: 4.78 m). Time per seed: simulation + navigation "
          f"{np.mean(t_sim):.1f} s, DG with the chain {np.mean(t_dg):.1f} s.")


if __name__ == "__main__":
    main()
