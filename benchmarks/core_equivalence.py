"""Check: the field BA and the one-step calibration of this tree give the same results as a reference tree
(e.g. main before the adjustment core moved to mmsba/adjust): the field BA on the default calibration field
with 1 % blunders, the one-step on the calibration scenario with its three pose-prior kinds.

Issue 10's bar: EOPs and points within 0.05 sigma, the same sigma0 and flagged set, covariances (EOP,
point, camera) within 1e-3 relative (Frobenius norm of the difference over that of the reference).

Run: PYTHONPATH=. python benchmarks/core_equivalence.py --reference /path/to/main/checkout
     [--seed 0] [--blunders 0.01] [--only field-ba|one-step]
Each tree runs in its own interpreter (``--dump OUT.npz``, with PYTHONPATH naming that tree), the same
way ``mmsba field-ba`` does it (project folder → field_data_from_project → run_field_ba).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()


def dump(out: Path, seed: int, blunders: float) -> None:
    """Run the field BA of the tree on PYTHONPATH and save what the comparison needs."""
    from mmsba.ba.pipeline import FieldBAOptions, run_field_ba
    from mmsba.ba.project import field_data_from_project
    from mmsba.io.project import load_project
    from mmsba.sim.scenario import simulate

    with tempfile.TemporaryDirectory() as tmp:
        _, project, _ = simulate("calibration", seed, Path(tmp) / "sim", blunder_fraction=blunders)
        data, _, start = field_data_from_project(load_project(project))
        c0 = time.process_time()
        fb = run_field_ba(data, FieldBAOptions(), start_poses=start)
        cpu = time.process_time() - c0
    r = fb.result
    iids = np.array(sorted(r.eop))
    pids = np.array(sorted(r.points))
    cids = np.array(sorted(r.cameras))
    flagged = sorted((f.kind, f.obs_index, f.point_id) for f in (fb.snooping.flagged if fb.snooping else []))
    np.savez(
        out,
        cpu=cpu,
        sigma0=r.sigma0,
        image_ids=iids,
        eop=np.array([r.eop[i] for i in iids]),
        eop_cov=np.array([r.eop_cov[i] for i in iids]),
        point_ids=pids,
        points=np.array([r.points[p] for p in pids]),
        point_cov=np.array([r.point_cov[p] for p in pids]),
        camera_ids=cids,
        camera_params=np.array([r.cameras[c].params for c in cids]),
        camera_cov=np.array([r.camera_cov[c][1] for c in cids]),
        flagged=np.array([f"{k}:{o}:{p}" for k, o, p in flagged]),
        rounds=fb.snooping.rounds if fb.snooping else 0,
    )


def dump_one_step(out: Path, seed: int) -> None:
    """One-step rig adjustments (chain prior, Gauss–Markov prior, fixed poses) of the tree on PYTHONPATH."""
    from mmsba.calibration.one_step import OneStepOptions, one_step
    from mmsba.geometry.rigid import Rigid3, calibration_from_body_from_cam
    from mmsba.geometry.rotations import exp_so3
    from mmsba.sim.field import ORIGIN
    from mmsba.sim.scenario import SimOptions, run_simulation
    from mmsba.trajectory import Trajectory

    sim = run_simulation(SimOptions("calibration", seed=seed, exact_cameras=True))
    p = sim.project
    rot = exp_so3(np.radians([0.5, -0.3, 0.2]))
    start = {c: Rigid3(rot @ b.R, b.t + 0.05) for c, b in sim.rig.body_from_cam.items()}
    saved = {}
    for name, kw in (("chain", {"chain": p.trajectory_cov}), ("gauss-markov", {}),
                     ("fixed", {"opts": OneStepOptions(pose="fixed")})):
        c0 = time.process_time()
        r = one_step(p.cameras, p.images, p.observations, p.sigma_px(), p.control_points,
                     Trajectory(p.trajectory, ORIGIN), start, **kw)
        cids = sorted(r.calibration.cameras)
        cal = [r.calibration.cameras[c] for c in cids]
        saved[f"{name}.cpu"] = time.process_time() - c0
        saved[f"{name}.sigma0"] = r.sigma0
        saved[f"{name}.x"] = np.array([np.concatenate(calibration_from_body_from_cam(c.body_from_cam)) for c in cal])
        saved[f"{name}.cov"] = np.array([c.covariance for c in cal])
        saved[f"{name}.cross"] = np.array([r.calibration.cross[k] for k in sorted(r.calibration.cross)])
    np.savez(out, **saved)


def compare_one_step(new: dict, ref: dict) -> bool:
    ok = True
    for name in ("chain", "gauss-markov", "fixed"):
        d = new[f"{name}.x"] - ref[f"{name}.x"]
        d[:, 3:] = (d[:, 3:] + np.pi) % (2 * np.pi) - np.pi
        z = np.abs(d) / np.sqrt(np.diagonal(ref[f"{name}.cov"], axis1=1, axis2=2))
        rc = float(_rel(new[f"{name}.cov"], ref[f"{name}.cov"]).max())
        rx = float(_rel(new[f"{name}.cross"], ref[f"{name}.cross"]).max()) if len(ref[f"{name}.cross"]) else 0.0
        ds = abs(float(new[f"{name}.sigma0"]) / float(ref[f"{name}.sigma0"]) - 1)
        good = z.max() <= 0.05 and rc <= 1e-3 and rx <= 1e-3 and ds <= 1e-4
        ok &= good
        print(f"  one-step {name:<12}: max |difference| / sigma {z.max():.2g}, covariance {rc:.2g} (cross {rx:.2g}), "
              f"sigma0 {ds:.2g} relative; CPU {float(new[f'{name}.cpu']):.2f} s here, "
              f"{float(ref[f'{name}.cpu']):.2f} s reference {'ok' if good else 'FAILED'}")
    return ok


def _rel(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per block ‖a − b‖_F / ‖b‖_F (b the reference)."""
    ax = tuple(range(1, a.ndim))
    return np.sqrt(np.sum((a - b) ** 2, axis=ax) / np.maximum(np.sum(b**2, axis=ax), 1e-300))


def compare(new: dict, ref: dict) -> bool:
    """Print the figures and return whether issue 10's bar is met."""
    ok = True

    def check(name: str, value: float, bound: float) -> None:
        nonlocal ok
        good = value <= bound
        ok &= good
        print(f"  {name:<44} {value:10.3g}  (bound {bound:g}) {'ok' if good else 'FAILED'}")

    for key in ("image_ids", "point_ids", "camera_ids"):
        if not np.array_equal(new[key], ref[key]):
            print(f"  {key} differ")
            return False
    d = new["eop"] - ref["eop"]
    d[:, 3:] = (d[:, 3:] + np.pi) % (2 * np.pi) - np.pi
    s_eop = np.sqrt(np.maximum(np.diagonal(ref["eop_cov"], axis1=1, axis2=2), 1e-300))
    s_pt = np.sqrt(np.maximum(np.diagonal(ref["point_cov"], axis1=1, axis2=2), 1e-300))
    held = np.diagonal(ref["point_cov"], axis1=1, axis2=2) == 0
    dp = np.where(held, 0.0, (new["points"] - ref["points"]) / s_pt)
    check("EOP max |difference| / sigma", float(np.abs(d / s_eop).max()), 0.05)
    check("point max |difference| / sigma", float(np.abs(dp).max()), 0.05)
    check("sigma0 relative difference", abs(float(new["sigma0"]) / float(ref["sigma0"]) - 1), 1e-4)
    check("EOP covariance max relative difference", float(_rel(new["eop_cov"], ref["eop_cov"]).max()), 1e-3)
    check("point covariance max relative difference", float(_rel(new["point_cov"], ref["point_cov"]).max()), 1e-3)
    check("camera covariance max relative difference", float(_rel(new["camera_cov"], ref["camera_cov"]).max()), 1e-3)
    same = list(new["flagged"]) == list(ref["flagged"])
    ok &= same
    print(f"  flagged set: {len(new['flagged'])} here, {len(ref['flagged'])} reference, "
          f"{'identical' if same else 'DIFFERENT'}; snooping rounds {int(new['rounds'])} / {int(ref['rounds'])}")
    print(f"  CPU of run_field_ba: {float(new['cpu']):.2f} s here, {float(ref['cpu']):.2f} s reference")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reference", type=Path, help="the reference tree (a checkout with mmsba/ at its top)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blunders", type=float, default=0.01)
    ap.add_argument("--dump", type=Path, help="(internal) run the tree on PYTHONPATH and save to this file")
    ap.add_argument("--what", choices=("field-ba", "one-step"), default="field-ba", help="(internal, with --dump)")
    ap.add_argument("--only", choices=("field-ba", "one-step"), help="compare only this estimator")
    args = ap.parse_args()
    if args.dump:
        if args.what == "one-step":
            dump_one_step(args.dump, args.seed)
        else:
            dump(args.dump, args.seed, args.blunders)
        return
    if args.reference is None:
        ap.error("--reference is required")
    here = HERE.parents[1]
    whats = [args.only] if args.only else ["field-ba", "one-step"]
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for what in whats:
            for name, tree in (("new", here), ("ref", args.reference.resolve())):
                path = Path(tmp) / f"{what}-{name}.npz"
                env = {**os.environ, "PYTHONPATH": str(tree)}
                subprocess.run([sys.executable, str(HERE), "--dump", str(path), "--what", what, "--seed",
                                str(args.seed), "--blunders", str(args.blunders)], check=True, env=env, cwd=tree)
                out[(what, name)] = dict(np.load(path))
    print(f"{here} against {args.reference} (seed {args.seed})")
    ok = True
    if "field-ba" in whats:
        print(f"field BA, default calibration field, blunders {args.blunders:g}:")
        ok &= compare(out[("field-ba", "new")], out[("field-ba", "ref")])
    if "one-step" in whats:
        print("one-step rig adjustment, calibration scenario (exact cameras), start 5 cm / 0.5 deg off:")
        ok &= compare_one_step(out[("one-step", "new")], out[("one-step", "ref")])
    print("same results" if ok else "NOT the same results")
    sys.exit(0 if ok else 1)

if __name__ == "__main__":
    main()
