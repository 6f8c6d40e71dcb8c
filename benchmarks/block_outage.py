"""Block BA against no correction and loose control-point feedback on the 10-minute-outage survey, against
the *true* coordinates of the check points, per seed and pooled.

Per seed: the survey scenario with natural tie points (``tie_points=True``), control groups every
``--control-spacing`` m, raw IMU + GNSS of ``--grade`` through the navigation filter (all the errors the
filter does not model switched on), true intrinsics and the true calibration for every row (the block BA
holds the calibration and does not propagate its uncertainty yet: docs/block.md). Rows:

- ``without``: DG with the pure-INS-smoothed trajectory (``mmsba feedback``'s nav-without → DG);
- ``with``: loose control-point feedback (resection → nav with pose updates → DG), ``mmsba feedback``;
- ``block``: :func:`mmsba.block.adjust.block_adjust` (check points free in the adjustment).

NEES: eᵀ C⁻¹ e / 3 with the stated covariance (the truth has no survey error); intervals as in
benchmarks/feedback_outage.py (bootstrap over seeds).

    PYTHONPATH=. python benchmarks/block_outage.py --seeds 3 --grade tactical --results block.jsonl
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.feedback_outage import _boot, _rms3, errors_vs_truth, run_seeds

ROWS = ("without", "with", "block")


def run_seed(seed: int, args, work: Path) -> dict:
    from mmsba.block.adjust import BlockOptions, block_adjust
    from mmsba.georef.intersect import IntersectOptions
    from mmsba.georef.run import DGOptions
    from mmsba.io.calibration import read_calibration
    from mmsba.io.cameras import read_cameras
    from mmsba.io.csvtable import read_csv
    from mmsba.io.project import load_project
    from mmsba.pipelines.feedback import FeedbackOptions, run_feedback
    from mmsba.sim.scenario import simulate

    out = {"seed": seed, "rows": {}, "time_s": {}}
    t0 = time.perf_counter()
    _, proj, truth = simulate("survey", seed, work / "sim", indoor_minutes=args.indoor_minutes,
                              sensors={"imu_grade": args.grade}, control_spacing_m=args.control_spacing,
                              tie_points=True)
    out["time_s"]["simulate"] = time.perf_counter() - t0
    pts = read_csv(truth / "control_points.csv", ["point_id", "E", "N", "U"])
    true_xyz = dict(zip(pts.rows["point_id"], np.column_stack([pts.number(c) for c in ("E", "N", "U")]),
                        strict=True))
    cal, cams = truth / "calibration.json", truth / "cameras.json"
    t1 = time.perf_counter()
    dgo = DGOptions(IntersectOptions(), pass_gap_s=20.0, max_range_m=9.0, write_ply=False)
    run_feedback(proj, cal, cams, work / "fb", FeedbackOptions(dg=dgo, baselines=("without",)))
    out["time_s"]["feedback"] = time.perf_counter() - t1
    for name in ("without", "with"):
        e, nees, pid = errors_vs_truth(work / "fb" / name, true_xyz)
        out["rows"][name] = {"e": e.tolist(), "nees": nees.tolist(), "ids": pid}
    t2 = time.perf_counter()
    res = block_adjust(load_project(proj), read_calibration(cal), read_cameras(cams), BlockOptions())
    out["time_s"]["block"] = time.perf_counter() - t2
    ck = [i for i, r in enumerate(res.point_role) if r == "check"]
    e = np.array([res.point_xyz[i] - true_xyz[res.point_ids[i]] for i in ck]).reshape(-1, 3)
    nees = [float(v @ np.linalg.solve(res.point_cov[i], v) / 3) for v, i in zip(e, ck, strict=True)]
    out["rows"]["block"] = {"e": e.tolist(), "nees": nees, "ids": [res.point_ids[i] for i in ck]}
    bl = read_csv(truth / "blunders.csv", ["image_id", "point_id"])
    tie_bl = {(a, b) for a, b in zip(bl.rows["image_id"], bl.rows["point_id"], strict=True) if b.startswith("T")}
    fl = {(f["image_id"], f["point_id"]) for f in res.flagged if f["reason"] == "w-test"}
    out["block"] = {"sigma0": res.sigma0, "rounds": res.rounds, "counts": res.counts, "seconds": res.seconds,
                    "tie_blunders": len(tie_bl), "tie_blunders_found": len(tie_bl & fl),
                    "flagged_w": len(fl), "flagged_behind": sum(f["reason"] != "w-test" for f in res.flagged)}
    return out


def summarize(results: list[dict], args) -> str:
    rng = np.random.default_rng(1)
    lines = [f"## {args.grade} grade, {args.indoor_minutes:g}-min outage, control every ~{args.control_spacing:g} m, "
             f"{len(results)} seeds", "", "| trajectory | check points | 3D RMS (m) [95 % seed bootstrap] | "
             "mean NEES/3 [bootstrap] | time per seed (s) |", "|---|---|---|---|---|"]
    tkey = {"without": "feedback", "with": "feedback", "block": "block"}
    for name in ROWS:
        es = [np.asarray(r["rows"][name]["e"]).reshape(-1, 3) for r in results]
        ns = [np.asarray(r["rows"][name]["nees"]) for r in results]
        lo, hi = _boot(es, _rms3, rng)
        nlo, nhi = _boot(ns, lambda p: float(np.mean(np.concatenate(p))), rng)
        tm = np.mean([r["time_s"][tkey[name]] for r in results])
        lines.append(f"| {name} | {sum(len(n) for n in ns)} | {_rms3(es):.3f} [{lo:.3f}, {hi:.3f}] | "
                     f"{np.mean(np.concatenate(ns)):.2f} [{nlo:.2f}, {nhi:.2f}] | {tm:.0f} |")
    b = [r["block"] for r in results]
    lines += ["", f"- block BA: sigma0 {np.mean([x['sigma0'] for x in b]):.3f}, tie-point blunders found "
              f"{sum(x['tie_blunders_found'] for x in b)} / {sum(x['tie_blunders'] for x in b)}, flagged by the "
              f"w-test {sum(x['flagged_w'] for x in b)}, rays dropped behind the camera "
              f"{sum(x['flagged_behind'] for x in b)}; snooping rounds {np.mean([x['rounds'] for x in b]):.1f}",
              "- times are wall seconds on the shared machine (feedback: both navigations, resection, both DGs)"]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--grade", default="tactical", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--indoor-minutes", type=float, default=10.0)
    ap.add_argument("--control-spacing", type=float, default=50.0)
    ap.add_argument("--results", type=Path, default=None, help="JSON lines file: per-seed results (appended; "
                                                               "seeds already there are not re-run)")
    ap.add_argument("--only-done", action="store_true", help="summarize the seeds already in --results, run none")
    args = ap.parse_args()
    results = run_seeds(args, run_seed)
    print()
    print(summarize(results, args))


if __name__ == "__main__":
    main()
