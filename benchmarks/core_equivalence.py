"""Check: the field BA of this tree gives the same results as a reference tree (e.g. main before the
adjustment core moved to mmsba/adjust) on the default calibration field with 1 % blunders.

Issue 10's bar: EOPs and points within 0.05 sigma, the same sigma0 and flagged set, covariances (EOP,
point, camera) within 1e-3 relative (Frobenius norm of the difference over that of the reference).

Run: PYTHONPATH=. python benchmarks/core_equivalence.py --reference /path/to/main/checkout
     [--seed 0] [--blunders 0.01]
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
    args = ap.parse_args()
    if args.dump:
        dump(args.dump, args.seed, args.blunders)
        return
    if args.reference is None:
        ap.error("--reference is required")
    here = HERE.parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        out = {}
        for name, tree in (("new", here), ("ref", args.reference.resolve())):
            path = Path(tmp) / f"{name}.npz"
            env = {**os.environ, "PYTHONPATH": str(tree)}
            subprocess.run([sys.executable, str(HERE), "--dump", str(path), "--seed", str(args.seed),
                            "--blunders", str(args.blunders)], check=True, env=env, cwd=tree)
            out[name] = dict(np.load(path))
    print(f"field BA, default calibration field (seed {args.seed}, blunders {args.blunders:g}): {here} against "
          f"{args.reference}")
    ok = compare(out["new"], out["ref"])
    print("same results" if ok else "NOT the same results")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
