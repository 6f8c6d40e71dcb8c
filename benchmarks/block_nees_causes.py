"""Where does the block BA's check-point excess come from? One simulated seed of the 10-minute-outage survey
(control every 50 m, natural ties, tactical grade), the block adjusted again with one input replaced by
its truth, and the check points tested against their joint covariance each time (eᵀ C⁻¹ e / 3n against
the true coordinates; per axis the mean (e/σ)²):

- ``as simulated``: the project as the simulator wrote it;
- ``true control``: the control points' surveyed coordinates replaced by the true ones (still stated at
  their survey sigma: the covariance then over-states, a NEES below 1 is expected);
- ``true control + trajectory``: the navigation solution replaced by the true trajectory too (its
  sigmas and error chain kept): only the image noise is left;
- ``true control, chain x2``: the trajectory's error chain doubled (a weaker prior);
- the ``as simulated`` problem solved again to 1e-15 tolerances: is it converged (check points moved, in σ)?

And the chain against the real filter's pose errors at every exposure: the joint NEES of
[position, attitude] errors over all exposures with the chain's joint covariance
(:meth:`mmsba.io.trajectory_cov.TrajectoryCovariance.pose_covariance`).

    PYTHONPATH=. python benchmarks/block_nees_causes.py --seed 2
    PYTHONPATH=. python benchmarks/block_nees_causes.py --seed 2 --trigger-jitter 0 --as-simulated-only
    PYTHONPATH=. python benchmarks/block_nees_causes.py --seed 2 --grade navigation --as-simulated-only
"""

from __future__ import annotations

import argparse
import csv
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyceres

from mmsba.block.adjust import BlockOptions
from mmsba.block.run import run_block_ba
from mmsba.geometry.rotations import log_so3
from mmsba.io.control_points import read_control_points, write_control_points
from mmsba.io.trajectory import read_trajectory
from mmsba.io.trajectory_cov import read_trajectory_cov, write_trajectory_cov
from mmsba.sim.field import ORIGIN
from mmsba.sim.scenario import simulate
from mmsba.trajectory import Trajectory


def _variant(src: Path, truth: Path, dst: Path, control: bool, trajectory: bool, chain_scale: float) -> Path:
    shutil.copytree(src, dst)
    if control:
        tr, ls = read_control_points(truth / "control_points.csv"), read_control_points(dst / "control_points.csv")
        at = {p: i for i, p in enumerate(tr.ids)}
        ls.xyz[:] = np.array([tr.xyz[at[p]] for p in ls.ids])
        write_control_points(dst / "control_points.csv", ls)
    if trajectory:  # the true poses in the navigation file's rows (same epochs), its sigma columns kept
        rows_t = list(csv.reader(open(truth / "trajectory.csv")))
        rows_p = list(csv.reader(open(dst / "trajectory.csv")))
        if len(rows_t) != len(rows_p) or any(a[0] != b[0] for a, b in zip(rows_t, rows_p, strict=True)):
            raise SystemExit("the true and the navigated trajectory have different epochs")
        with open(dst / "trajectory.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(rows_p[0])
            for a, b in zip(rows_t[1:], rows_p[1:], strict=True):
                w.writerow(a[:7] + b[7:])
    if chain_scale != 1.0:
        ch = read_trajectory_cov(dst / "trajectory_cov.npz")
        ch.P = ch.P * chain_scale
        write_trajectory_cov(dst / "trajectory_cov.npz", ch)
    return dst


def _check_stats(res, truth_xyz: dict) -> tuple[float, np.ndarray, list[str]]:
    ck = [i for i, r in enumerate(res.point_role) if r == "check"]
    ids = [res.point_ids[i] for i in ck]
    e = np.array([res.point_xyz[i] - truth_xyz[p] for i, p in zip(ck, ids, strict=True)])
    s = np.sqrt(np.einsum("nii->ni", res.point_cov[ck]))
    C = res.joint_point_covariance(ids)
    return float(e.ravel() @ np.linalg.solve(C, e.ravel()) / e.size), ((e / s) ** 2).mean(0), ids


def chain_nees_at_exposures(proj: Path, truth: Path) -> tuple[float, float]:
    """Joint NEES per dof of the navigation's pose errors at every exposure against the chain, and the same
    with the chain's covariance of the stored epochs themselves (up to half an IMU interval from the
    exposures: the error without its velocity-error carry-over, :meth:`TrajectoryCovariance.time_rows`)."""
    nav = Trajectory(read_trajectory(proj / "trajectory.csv"), ORIGIN)
    tru = Trajectory(read_trajectory(truth / "trajectory.csv"), ORIGIN)
    times = np.unique([float(r["time"]) for r in csv.DictReader(open(proj / "images.csv"))])
    a, b = nav.interpolate(times), tru.interpolate(times)
    rot = np.array([log_so3(x @ y.T) for x, y in zip(a.world_from_body, b.world_from_body, strict=True)])
    v = np.hstack([a.position - b.position, rot]).ravel()
    chain = read_trajectory_cov(proj / "trajectory_cov.npz")
    C = chain.pose_covariance(times, ORIGIN.ecef_from_world.T)
    stored = chain.t[np.abs(chain.t[None, :] - times[:, None]).argmin(axis=1)]
    C0 = chain.pose_covariance(stored, ORIGIN.ecef_from_world.T)
    return float(v @ np.linalg.solve(C, v) / len(v)), float(v @ np.linalg.solve(C0, v) / len(v))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--indoor-minutes", type=float, default=10.0)
    ap.add_argument("--grade", default="tactical", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--trigger-jitter", type=float, default=None, help="the simulated trigger jitter (s; stated "
                                                                        "as the exposure-time sigma)")
    ap.add_argument("--as-simulated-only", action="store_true", help="only the first row")
    args = ap.parse_args()
    extra = {} if args.trigger_jitter is None else {"trigger_jitter_s": args.trigger_jitter}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        _, proj, truth = simulate("survey", args.seed, work / "sim", indoor_minutes=args.indoor_minutes,
                                  sensors={"imu_grade": args.grade}, control_spacing_m=50.0, tie_points=True,
                                  **extra)
        tr = read_control_points(truth / "control_points.csv")
        truth_xyz = dict(zip(tr.ids, tr.xyz, strict=True))
        cal, cams = truth / "calibration.json", truth / "cameras.json"
        with_dv, without = chain_nees_at_exposures(proj, truth)
        print(f"seed {args.seed}: the chain against the filter's pose errors at the exposures, joint NEES/dof "
              f"{with_dv:.2f} (the stored epochs' covariance without the velocity carry-over: {without:.2f})",
              flush=True)
        rows = []
        for name, ctl, trj, k in (("as simulated", False, False, 1.0), ("true control", True, False, 1.0),
                                  ("true control + trajectory", True, True, 1.0),
                                  ("true control, chain x2", True, False, 2.0))[:1 if args.as_simulated_only else 4]:
            p = proj if name == "as simulated" else _variant(proj, truth, work / name.replace(" ", "_"), ctl, trj, k)
            res, _ = run_block_ba(p, cal, cams, work / f"out_{len(rows)}", BlockOptions())
            j, z2, ids = _check_stats(res, truth_xyz)
            rows.append((name, j, z2, res.sigma0))
            print(f"{name}: joint NEES/dof {j:.3f}", flush=True)
            if name == "as simulated":  # converged? its problem solved again to tight tolerances
                rec, blk = res.state["reconstruction"], res.state["point_block"]
                so = pyceres.SolverOptions()
                so.max_num_iterations = 500
                so.function_tolerance = so.gradient_tolerance = so.parameter_tolerance = 1e-15
                so.linear_solver_type = pyceres.LinearSolverType.SPARSE_SCHUR
                summ = pyceres.SolverSummary()
                pyceres.solve(so, res.state["problem"], summ)
                ck = [i for i, r in enumerate(res.point_role) if r == "check"]
                moved = np.array([rec.point3D(blk[res.point_ids[i]]).xyz - res.point_xyz[i] for i in ck])
                s = np.sqrt(np.einsum("nii->ni", res.point_cov[ck]))
                print(f"re-solved to 1e-15: cost {summ.initial_cost:.8g} -> {summ.final_cost:.8g}; check points "
                      f"moved by at most {np.abs(moved / s).max():.4f} sigma", flush=True)
    print(f"\n{args.grade} grade" + (f", trigger jitter {args.trigger_jitter:g} s" if extra else ""))
    print(f"\n| seed {args.seed} | check-point joint NEES/dof | mean (e/σ)² E, N, U | σ0 |\n|---|---|---|---|")
    for name, j, z2, s0 in rows:
        print(f"| {name} | {j:.3f} | {z2[0]:.2f}, {z2[1]:.2f}, {z2[2]:.2f} | {s0:.3f} |")


if __name__ == "__main__":
    main()
