"""Block BA against no correction and loose control-point feedback on the 10-minute-outage survey, against
the *true* coordinates of the check points, per seed and pooled.

Per seed: the survey scenario with natural tie points (``tie_points=True``), control groups every
``--control-spacing`` m (or ``--control-layout indoor-corners``: four single control points at the indoor
loop's corners, none on the street), raw IMU + GNSS of ``--grade`` through the navigation filter (all the errors the
filter does not model switched on), true intrinsics, and for every row the true calibration or, with
``--stand-in LEVER_M BORESIGHT_DEG``, one off by errors drawn from those (stated) sigmas, which DG
propagates and the block BA holds or, with ``--refine-calibration``, refines with it as a prior. Rows:

- ``open sky``: the same seed's survey without the outage (no ties), DG with its smoothed trajectory;
- ``without``: DG with the pure-INS-smoothed trajectory (``mmsba feedback``'s nav-without → DG);
- ``with``: loose control-point feedback (resection → nav with pose updates → DG), ``mmsba feedback``;
- ``tight`` (``--tight``): tight feedback (every control-point measurement a 2-D image update of the
  navigation, ``mmsba feedback --mode tight``), which needs no image seeing >= 3 control points;
- ``block``: :func:`mmsba.block.run.run_block_ba` (check points free in the adjustment); its corrected
  trajectory.csv is checked against the truth between exposures inside the outage.

NEES: eᵀ C⁻¹ e / 3 with the stated covariance (the truth has no survey error); intervals as in
benchmarks/feedback_outage.py (bootstrap over seeds), and the χ² interval of the pooled NEES as if the check
points were independent (points of one block share errors: the bootstrap is the fairer interval). The
block's check points are also tested against their **joint** covariance
(:meth:`mmsba.block.adjust.BlockResult.joint_point_covariance`): the joint NEES eᵀ C⁻¹ e (χ² with 3n dof
when the stated covariance is right) and the pooled per-point NEES against its exact distribution under
the same hypothesis (a weighted sum of χ²(1)).

    PYTHONPATH=. python benchmarks/block_outage.py --seeds 10 --grade tactical --results block.jsonl
    PYTHONPATH=. python benchmarks/block_outage.py --seeds 10 --control-layout indoor-corners --results corners.jsonl
    PYTHONPATH=. python benchmarks/block_outage.py --seeds 10 --stand-in 0.002 0.02 --refine-calibration \
        --results refine.jsonl
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from benchmarks.feedback_outage import _boot, _rms3, errors_vs_truth, run_seeds
from mmsba.io.csvtable import read_csv
from mmsba.report.accuracy import joint_check_test

ROWS = ("open sky", "without", "with", "tight", "block")


def trajectory_inside_2sigma(block_dir: Path, proj: Path, truth: Path) -> dict:
    """The corrected trajectory (``block_dir/trajectory.csv``) against the truth at the epochs inside the
    outage more than 0.5 s from any exposure: how many have both horizontal errors within their stated 2σ."""
    from mmsba.sim.checks import trajectory_error_series
    from mmsba.sim.field import ORIGIN

    t, e, sig = trajectory_error_series(block_dir / "trajectory.csv", truth / "trajectory.csv", ORIGIN)
    (o0, o1), = json.loads((truth / "scenario.json").read_text())["gnss_outages"]
    ex = np.unique(read_csv(proj / "images.csv", ["image_id", "camera_id", "time"]).number("time"))
    gap = np.min(np.abs(t[:, None] - ex[None]), axis=1)
    between = (t > o0) & (t < o1) & (gap > 0.5)
    e, sig = e[between, :2], sig[between, :2]
    return {"epochs": int(between.sum()), "inside": int(np.all(np.abs(e) <= 2 * sig, axis=1).sum()),
            "rms_m": float(np.sqrt(np.mean(e**2))), "nees_per_axis": float(np.mean((e / sig) ** 2))}


def run_seed(seed: int, args, work: Path) -> dict:
    from mmsba.block.adjust import BlockOptions
    from mmsba.block.run import run_block_ba
    from mmsba.georef.intersect import IntersectOptions
    from mmsba.georef.run import DGOptions, run_dg
    from mmsba.pipelines.feedback import FeedbackOptions, run_feedback
    from mmsba.sim.scenario import simulate

    out = {"seed": seed, "rows": {}, "time_s": {}, "layout": args.control_layout}
    t0 = time.perf_counter()
    sens = {"imu_grade": args.grade} | ({"unmodelled_imu": False} if args.modelled_imu_only else {})
    _, proj, truth = simulate("survey", seed, work / "sim", indoor_minutes=args.indoor_minutes, sensors=sens,
                              control_spacing_m=args.control_spacing, tie_points=True,
                              mission_options={"control_layout": args.control_layout})
    _, sproj, struth = simulate("survey", seed, work / "sky", indoor_minutes=0.0, sensors=sens)
    out["time_s"]["simulate"] = time.perf_counter() - t0
    cal, cams = truth / "calibration.json", truth / "cameras.json"
    if args.stand_in:  # every row with a calibration off by errors drawn from its stated sigmas
        from mmsba.georef.stand_in import write_stand_in_calibration

        cal = write_stand_in_calibration(cal, work / "calibration.json", sigma_lever_m=args.stand_in[0],
                                         sigma_boresight_deg=args.stand_in[1], seed=10 + seed)
    dgo = DGOptions(IntersectOptions(), pass_gap_s=20.0, max_range_m=9.0, write_ply=False)
    run_dg(sproj, struth / "calibration.json", work / "dg-sky", struth / "cameras.json", dgo)
    e, nees, pid = errors_vs_truth(work / "dg-sky", _truth_xyz(struth))
    out["rows"]["open sky"] = {"e": e.tolist(), "nees": nees.tolist(), "ids": pid}
    true_xyz = _truth_xyz(truth)
    t1 = time.perf_counter()
    try:
        fb = run_feedback(proj, cal, cams, work / "fb", FeedbackOptions(dg=dgo, baselines=("without",)))
        out["resected"] = fb.summary["resection"]["counts"]["resected"]
        runs = {name: work / "fb" / name for name in ("without", "with")}
    except RuntimeError as exc:  # no image sees >= 3 control points (the corner layout): no loose feedback
        if "no exposure could be resected" not in str(exc):
            raise
        out["resected"], out["no_feedback"] = 0, str(exc)
        run_dg(proj, cal, work / "dg-nav", cams, dgo)  # the project's trajectory: the pure-INS smoothing
        runs = {"without": work / "dg-nav"}
    out["time_s"]["feedback"] = time.perf_counter() - t1
    if args.tight:  # tight feedback: every control-point measurement an image update (no resection needed)
        t3 = time.perf_counter()
        run_feedback(proj, cal, cams, work / "fb-tight", FeedbackOptions(dg=dgo, baselines=("without",), mode="tight"))
        runs["tight"] = work / "fb-tight" / "with"
        out["time_s"]["tight"] = time.perf_counter() - t3
    for name, d in runs.items():
        e, nees, pid = errors_vs_truth(d, true_xyz)
        out["rows"][name] = {"e": e.tolist(), "nees": nees.tolist(), "ids": pid}
    t2 = time.perf_counter()
    res, _ = run_block_ba(proj, cal, cams, work / "block", BlockOptions(refine_calibration=args.refine_calibration))
    out["time_s"]["block"] = time.perf_counter() - t2
    ck = [i for i, r in enumerate(res.point_role) if r == "check"]
    e = np.array([res.point_xyz[i] - true_xyz[res.point_ids[i]] for i in ck]).reshape(-1, 3)
    nees = [float(v @ np.linalg.solve(res.point_cov[i], v) / 3) for v, i in zip(e, ck, strict=True)]
    out["rows"]["block"] = {"e": e.tolist(), "nees": nees, "ids": [res.point_ids[i] for i in ck],
                            "sigma": np.sqrt(np.einsum("nii->ni", res.point_cov[ck])).tolist()}
    C = res.joint_point_covariance([res.point_ids[i] for i in ck])
    out["block_joint"] = joint_check_test(e, C) | {"z2_by_decile": _z2_by_decile(e, C)}
    bl = read_csv(truth / "blunders.csv", ["image_id", "point_id"])
    tie_bl = {(a, b) for a, b in zip(bl.rows["image_id"], bl.rows["point_id"], strict=True) if b.startswith("T")}
    fl = {(f["image_id"], f["point_id"]) for f in res.flagged if f["reason"] == "w-test"}
    out["block"] = {"sigma0": res.sigma0, "rounds": res.rounds, "counts": res.counts, "seconds": res.seconds,
                    "tie_blunders": len(tie_bl), "tie_blunders_found": len(tie_bl & fl),
                    "flagged_w": len(fl), "flagged_behind": sum(f["reason"] != "w-test" for f in res.flagged),
                    "trajectory": trajectory_inside_2sigma(work / "block", proj, truth)}
    if res.state.get("calibration") is not None:
        out["block"]["calibration_nees"] = calibration_nees(res.state["calibration"], truth / "calibration.json")
    return out


def _z2_by_decile(e: np.ndarray, C: np.ndarray) -> list[float]:
    """Mean squared whitened error along C's eigenvectors, in ten groups from the smallest variance up: which
    directions of the joint covariance are too small."""
    mu, V = np.linalg.eigh(C)
    z2 = (V.T @ e.ravel()) ** 2 / mu
    return [float(b.mean()) for b in np.array_split(z2, 10)]


def calibration_nees(refined, truth_path: Path) -> dict:
    """The refined lever arms and boresights against the truth: joint NEES over all cameras (with the cross
    covariances) and per camera, in the (lever arm, OPK) numbers of calibration.json."""
    from mmsba.geometry.rigid import calibration_from_body_from_cam
    from mmsba.io.calibration import read_calibration

    tru = read_calibration(truth_path)
    ids = list(refined.cameras)
    e = []
    for c in ids:
        d = (np.concatenate(calibration_from_body_from_cam(refined.cameras[c].body_from_cam))
             - np.concatenate(calibration_from_body_from_cam(tru.cameras[c].body_from_cam)))
        d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi
        e.append(d)
    C = np.zeros((6 * len(ids), 6 * len(ids)))
    for a, ca in enumerate(ids):
        for b, cb in enumerate(ids):
            C[6 * a:6 * a + 6, 6 * b:6 * b + 6] = (refined.cameras[ca].covariance if a == b else
                                                   refined.cross_covariance(ca, cb))
    e = np.concatenate(e)
    per = [float(v @ np.linalg.solve(refined.cameras[c].covariance, v) / 6) for c, v in zip(ids, e.reshape(-1, 6),
                                                                                           strict=True)]
    return {"joint_nees_per_dof": float(e @ np.linalg.solve(C, e) / len(e)), "per_camera": per}


def _truth_xyz(truth: Path) -> dict[str, np.ndarray]:
    pts = read_csv(truth / "control_points.csv", ["point_id", "E", "N", "U"])
    return dict(zip(pts.rows["point_id"], np.column_stack([pts.number(c) for c in ("E", "N", "U")]), strict=True))


def joint_lines(results: list[dict]) -> list[str]:
    """The block's check points against their joint covariance: the joint NEES with its χ² interval, and the
    pooled per-point NEES/3 with its exact interval (a weighted sum of χ²(1), weights the eigenvalues of
    :func:`mmsba.report.accuracy.joint_check_test`; Monte Carlo), which the independent-points χ² interval is not."""
    js = [r["block_joint"] for r in results if "block_joint" in r]
    if not js:
        return []
    dof = sum(j["dof"] for j in js)
    J = sum(j["chi2"] for j in js) / dof
    c0, c1 = chi2.ppf([0.025, 0.975], dof) / dof
    lam = np.concatenate([j["eigenvalues"] for j in js])
    rng = np.random.default_rng(2)
    sims = rng.chisquare(1, (4000, len(lam))) @ lam / len(lam)
    used = [r for r in results if "block_joint" in r]
    per = np.mean(np.concatenate([r["rows"]["block"]["nees"] for r in used]))
    m = np.mean([j["mean_nees_3"] for j in js])
    m0, m1 = chi2.ppf([0.025, 0.975], 3 * len(js)) / (3 * len(js))
    return [f"- block BA check points against their **joint** covariance (the block correlates them through the "
            f"poses and knots; {len(js)} seeds): joint NEES per dof **{J:.3f}** [95 % χ² interval {c0:.3f}, "
            f"{c1:.3f}] (per seed {min(j['chi2'] / j['dof'] for j in js):.2f}-"
            f"{max(j['chi2'] / j['dof'] for j in js):.2f}); the pooled per-point NEES/3 {per:.2f} against "
            f"its exact 95 % interval [{np.quantile(sims, 0.025):.2f}, {np.quantile(sims, 0.975):.2f}] (the "
            f"independent-points interval above is too narrow: the largest eigenvalue is "
            f"{max(max(j['eigenvalues']) for j in js):.0f}, i.e. a shared error); the mean error of a seed's check "
            f"points (σ {1e3 * np.mean([j['mean_sigma_m'] for j in js]):.1f} mm per "
            f"axis): NEES/3 {m:.2f} "
            f"[{m0:.2f}, {m1:.2f}]"]


def summarize(results: list[dict], args) -> str:
    rng = np.random.default_rng(1)
    layout = ("4 single control points at the indoor loop's corners" if args.control_layout == "indoor-corners"
              else f"control every ~{args.control_spacing:g} m")
    calib = (f"stand-in calibration {args.stand_in[0]:g} m / {args.stand_in[1]:g}° off (stated)"
             + (", refined in the block" if args.refine_calibration else ", held in the block")
             if args.stand_in else "true calibration")
    calib += ", only IMU errors the filter models" if args.modelled_imu_only else ""
    lines = [f"## {args.grade} grade, {args.indoor_minutes:g}-min outage, {layout}, {calib}, {len(results)} seeds "
             f"({results[0]['seed']}-{results[-1]['seed']})", "",
             "| trajectory | check points | 3D RMS (m) [95 % seed bootstrap] | mean NEES/3 [bootstrap] "
             "[95 % χ² interval] | time per seed (s) |", "|---|---|---|---|---|"]
    tkey = {"open sky": "simulate", "without": "feedback", "with": "feedback", "tight": "tight", "block": "block"}
    for name in ROWS:
        if name == "tight" and not any(name in r["rows"] for r in results):
            continue
        if any(name not in r["rows"] for r in results):
            lines.append(f"| {name} | — (not run on {sum(name not in r['rows'] for r in results)} seeds: no image "
                         "sees >= 3 control points, so no resection) | | | |")
            continue
        es = [np.asarray(r["rows"][name]["e"]).reshape(-1, 3) for r in results]
        ns = [np.asarray(r["rows"][name]["nees"]) for r in results]
        n = sum(len(x) for x in ns)
        lo, hi = _boot(es, _rms3, rng)
        nlo, nhi = _boot(ns, lambda p: float(np.mean(np.concatenate(p))), rng)
        c0, c1 = chi2.ppf([0.025, 0.975], 3 * n) / (3 * n)
        tm = "—" if name == "open sky" else f"{np.mean([r['time_s'][tkey[name]] for r in results]):.0f}"
        lines.append(f"| {name} | {n} | {_rms3(es):.3f} [{lo:.3f}, {hi:.3f}] | "
                     f"{np.mean(np.concatenate(ns)):.2f} [{nlo:.2f}, {nhi:.2f}] [{c0:.2f}, {c1:.2f}] | {tm} |")
    sky = [np.asarray(r["rows"]["open sky"]["e"]).reshape(-1, 3) for r in results]
    blk = [np.asarray(r["rows"]["block"]["e"]).reshape(-1, 3) for r in results]
    idx = [rng.integers(len(results), size=len(results)) for _ in range(2000)]
    ratios = [_rms3([blk[i] for i in ii]) / _rms3([sky[i] for i in ii]) for ii in idx]
    b = [r["block"] for r in results]
    tr = [x["trajectory"] for x in b]
    frac = [x["inside"] / x["epochs"] for x in tr]
    fb = [np.mean([tr[i]["inside"] for i in ii]) / np.mean([tr[i]["epochs"] for i in ii]) for ii in idx]
    pooled = sum(x["inside"] for x in tr) / sum(x["epochs"] for x in tr)
    lines += ["", f"- block BA / open sky, 3D RMS: {_rms3(blk) / _rms3(sky):.2f} "
              f"[{np.percentile(ratios, 2.5):.2f}, {np.percentile(ratios, 97.5):.2f}] (target <= 2)",
              f"- corrected trajectory inside the outage, epochs > 0.5 s from an exposure: both horizontal axes within "
              f"2σ at {100 * pooled:.1f} % of {sum(x['epochs'] for x in tr)} epochs "
              f"[{100 * np.percentile(fb, 2.5):.1f}, {100 * np.percentile(fb, 97.5):.1f}] "
              f"(seed bootstrap; per seed {100 * min(frac):.0f}-"
              f"{100 * max(frac):.0f} %; target 85-97 %, honest 91 %); horizontal RMS "
              f"{np.sqrt(np.mean([x['rms_m'] ** 2 for x in tr])):.3f} m, NEES per axis "
              f"{np.mean([x['nees_per_axis'] for x in tr]):.2f}",
              *joint_lines(results),
              f"- block BA: sigma0 {np.mean([x['sigma0'] for x in b]):.3f}, tie-point blunders found "
              f"{sum(x['tie_blunders_found'] for x in b)} / {sum(x['tie_blunders'] for x in b)}, flagged by the "
              f"w-test {sum(x['flagged_w'] for x in b)}, rays dropped behind the camera "
              f"{sum(x['flagged_behind'] for x in b)}; snooping rounds {np.mean([x['rounds'] for x in b]):.1f}",
              *([f"- refined calibration against the truth: joint NEES per dof over all cameras "
                 f"{np.mean([x['calibration_nees']['joint_nees_per_dof'] for x in b]):.2f} (per seed "
                 f"{min(x['calibration_nees']['joint_nees_per_dof'] for x in b):.2f}-"
                 f"{max(x['calibration_nees']['joint_nees_per_dof'] for x in b):.2f})"]
                if all("calibration_nees" in x for x in b) else []),
              f"- loose feedback resected {np.mean([r['resected'] for r in results]):.0f} images per seed",
              "- times are wall seconds (feedback: both navigations, resection, both DGs; block: `run_block_ba` with "
              "its files)"]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--grade", default="tactical", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--indoor-minutes", type=float, default=10.0)
    ap.add_argument("--control-spacing", type=float, default=50.0)
    ap.add_argument("--control-layout", default="groups", choices=("groups", "indoor-corners"),
                    help="groups of 4 every --control-spacing m, or 4 single points at the indoor loop's corners")
    ap.add_argument("--stand-in", type=float, nargs=2, metavar=("LEVER_M", "BORESIGHT_DEG"), default=None,
                    help="every row with a stand-in calibration: the truth off by errors of these sigmas (stated)")
    ap.add_argument("--refine-calibration", action="store_true", help="block BA refines the calibration")
    ap.add_argument("--modelled-imu-only", action="store_true",
                    help="simulate no IMU errors the filter does not model (misalignment, vibration): a test of "
                         "whether those make the block's sigmas too small")
    ap.add_argument("--results", type=Path, default=None, help="JSON lines file: per-seed results (appended; "
                                                               "seeds already there are not re-run)")
    ap.add_argument("--tight", action="store_true", help="also a tight-feedback row (mmsba feedback --mode tight: "
                                                          "every control-point measurement an image update)")
    ap.add_argument("--only-done", action="store_true", help="summarize the seeds already in --results, run none")
    args = ap.parse_args()
    results = run_seeds(args, run_seed)
    print()
    print(summarize(results, args))


if __name__ == "__main__":
    main()
