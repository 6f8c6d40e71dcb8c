"""The paper's outage experiment over many seeds: DG of check points through a 10-minute indoor GNSS outage
without feedback (pure INS smoothing; ZUPT + NHC) and with control-point feedback, against the *true*
coordinates, with pooled NEES and confidence intervals; optionally the control-point density sweep.

Per seed: the survey scenario with raw IMU + GNSS of the chosen grade (and the errors the filter does not
model: degraded GNSS at the entrance, IMU misalignment and vibration, trigger jitter), the same seed's
open-sky survey, and the whole ``mmsba feedback`` workflow on the files (nav → DG; resection → nav with
pose updates → DG). Calibration: ``--calibration stand-in`` (the truth disturbed by draws of the
``--stand-in`` sigmas, default 2 mm / 0.02° like our calibration's; fast) or ``real`` (the seed's
calibration mission through field BA and the two-step calibration).
Intrinsics: the true ones (DG's intrinsics are not propagated, docs/dg.md).

Intervals: check points of one seed share their trajectory errors, so the pooled mean NEES gets a
bootstrap-over-seeds 95 % interval; the χ² 95 % interval is given for one check point per seed (the
point nearest the outage middle, independent across seeds). RMS and ratios: bootstrap over seeds.

    PYTHONPATH=. python benchmarks/feedback_outage.py --seeds 20 --grade navigation
    PYTHONPATH=. python benchmarks/feedback_outage.py --seeds 20 --grade tactical --sweep 10,20,50
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from mmsba.io.csvtable import read_csv

ROWS = ("without", "zupt-nhc", "with")


def errors_vs_truth(run_dir: Path, truth: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Check points of a DG run folder: DG − true (n, 3) m, NEES e^T C^-1 e / 3 with the DG covariance
    only (the truth has no survey error), point ids; flagged points left out."""
    t = read_csv(run_dir / "points.csv", ["point_id", "role", "E", "N", "U", "flag"])
    ids = t.rows["point_id"]
    keep = [i for i, (r, f) in enumerate(zip(t.rows["role"], t.rows["flag"], strict=True)) if r == "check" and not f]
    xyz = np.column_stack([t.number(c, default=np.nan) for c in ("E", "N", "U")])[keep]
    c = {k: t.number(k, default=np.nan)[keep] for k in ("cov_EE", "cov_EN", "cov_EU", "cov_NN", "cov_NU", "cov_UU")}
    cov = np.stack([np.stack([c["cov_EE"], c["cov_EN"], c["cov_EU"]], -1),
                    np.stack([c["cov_EN"], c["cov_NN"], c["cov_NU"]], -1),
                    np.stack([c["cov_EU"], c["cov_NU"], c["cov_UU"]], -1)], -2)
    pid = [ids[i] for i in keep]
    e = xyz - np.array([truth[p] for p in pid]).reshape(-1, 3)
    nees = np.einsum("ki,ki->k", e, np.linalg.solve(cov, e[..., None])[..., 0]) / 3
    return e, nees, pid


def run_seed(seed: int, args, work: Path) -> dict:
    from mmsba.georef.intersect import IntersectOptions
    from mmsba.georef.run import DGOptions, run_dg
    from mmsba.georef.stand_in import write_stand_in_calibration
    from mmsba.pipelines.feedback import FeedbackOptions, run_feedback
    from mmsba.sim.scenario import simulate

    t0 = time.perf_counter()
    spacing = min(args.sweep) if args.sweep else 20.0
    sens = {"imu_grade": args.grade}
    _, proj, truth = simulate("survey", seed, work / "sim", indoor_minutes=args.indoor_minutes, sensors=sens,
                              control_spacing_m=spacing)
    _, sproj, struth = simulate("survey", seed, work / "sky", indoor_minutes=0.0, sensors=sens)
    cal = work / "calibration.json"
    if args.calibration == "real":
        from mmsba.ba.job import field_ba_job
        from mmsba.calibration.run import run_boresight

        _, cproj, _ = simulate("calibration", seed, work / "cal")
        field_ba_job(cproj, work / "field-ba")
        run_boresight(cproj, work / "boresight", eop_path=work / "field-ba" / "eop.csv", method="two-step")
        cal = work / "boresight" / "calibration.json"
    else:
        write_stand_in_calibration(truth / "calibration.json", cal, sigma_lever_m=args.stand_in[0],
                                   sigma_boresight_deg=args.stand_in[1],
                                   seed=10 + seed)
    cams = truth / "cameras.json"
    dgo = DGOptions(IntersectOptions(), pass_gap_s=20.0, max_range_m=9.0, write_ply=False)
    run_dg(sproj, cal, work / "dg-sky", cams, dgo)
    sweep = tuple(s for s in args.sweep if s != spacing)
    r = run_feedback(proj, cal, cams, work / "fb", FeedbackOptions(dg=dgo, sweep_spacings_m=sweep))
    pts = read_csv(truth / "control_points.csv", ["point_id", "E", "N", "U"])
    true_xyz = dict(zip(pts.rows["point_id"], np.column_stack([pts.number(c) for c in ("E", "N", "U")]),
                        strict=True))
    spts = read_csv(struth / "control_points.csv", ["point_id", "E", "N", "U"])
    sky_xyz = dict(zip(spts.rows["point_id"], np.column_stack([spts.number(c) for c in ("E", "N", "U")]),
                       strict=True))
    scen = json.loads((truth / "scenario.json").read_text())
    (o0, o1), = scen["gnss_outages"]
    out = {"seed": seed, "rows": {}, "time_s": 0.0, "resected": r.summary["resection"]["counts"]["resected"]}
    runs = {k: work / "fb" / k for k in ROWS} | {"open sky": work / "dg-sky"}
    for s in r.summary["sweep"]:
        runs[f"sweep {s['spacing_m']:g} m"] = Path(s["run"])
    if args.sweep:
        runs[f"sweep {spacing:g} m"] = work / "fb" / "with"
    for name, d in runs.items():
        e, nees, pid = errors_vs_truth(d, sky_xyz if name == "open sky" else true_xyz)
        out["rows"][name] = {"e": e.tolist(), "nees": nees.tolist(), "ids": pid}
    # the check point seen nearest the outage middle (one per seed, independent across seeds)
    cps = json.loads((work / "fb" / "report" / "feedback.json").read_text())["rows"]["without"]["check_points"]
    mid = 0.5 * (o0 + o1)
    inside = [c for c in cps if o0 < c["time_s"] < o1 and not c["flag"]]
    out["mid_point"] = min(inside, key=lambda c: abs(c["time_s"] - mid))["point_id"] if inside else None
    out["time_s"] = time.perf_counter() - t0
    return out


def _boot(per_seed: list[np.ndarray], stat, rng, n: int = 2000) -> tuple[float, float]:
    N = len(per_seed)
    vals = [stat([per_seed[i] for i in rng.integers(N, size=N)]) for _ in range(n)]
    return float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))


def _rms3(parts) -> float:
    e = np.concatenate(parts)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def summarize(results: list[dict], args) -> str:
    rng = np.random.default_rng(1)
    N = len(results)
    names = list(results[0]["rows"])
    lines = [f"## {args.grade} grade, {args.indoor_minutes:g}-min indoor outage, {N} seeds, calibration "
             f"{args.calibration}", "",
             "| trajectory | check points | 3D RMS (m) [95 % seed bootstrap] | mean NEES/3 [bootstrap] | "
             "NEES/3 one point per seed (χ² 95 %) |", "|---|---|---|---|---|"]
    rms = {}
    for name in names:
        es = [np.asarray(r["rows"][name]["e"]).reshape(-1, 3) for r in results]
        ns = [np.asarray(r["rows"][name]["nees"]) for r in results]
        rms[name] = (_rms3(es), es)
        lo, hi = _boot(es, _rms3, rng)
        nlo, nhi = _boot(ns, lambda p: float(np.mean(np.concatenate(p))), rng)
        one = [r["rows"][name]["nees"][r["rows"][name]["ids"].index(r["mid_point"])]
               for r in results if r["mid_point"] in r["rows"][name]["ids"]]
        one_txt = (f"{np.mean(one):.2f} (n = {len(one)}; [{chi2.ppf(0.025, 3 * len(one)) / (3 * len(one)):.2f}, "
                   f"{chi2.ppf(0.975, 3 * len(one)) / (3 * len(one)):.2f}])" if one and name != "open sky" else "—")
        lines.append(f"| {name} | {sum(len(n) for n in ns)} | {rms[name][0]:.3f} [{lo:.3f}, {hi:.3f}] | "
                     f"{np.mean(np.concatenate(ns)):.2f} [{nlo:.2f}, {nhi:.2f}] | {one_txt} |")

    def ratio(a: str, b: str) -> str:
        ea, eb = rms[a][1], rms[b][1]
        vals = []
        for _ in range(2000):
            k = rng.integers(N, size=N)
            vals.append(_rms3([ea[i] for i in k]) / _rms3([eb[i] for i in k]))
        return (f"{rms[a][0] / rms[b][0]:.2f} [{np.percentile(vals, 2.5):.2f}, {np.percentile(vals, 97.5):.2f}]")

    lines += ["", f"- with feedback / open sky, 3D RMS: {ratio('with', 'open sky')} (target <= 2; the paper 3.5)",
              f"- without / with feedback (Table 6 ratio): {ratio('without', 'with')} (the paper 11.7)",
              f"- ZUPT + NHC / with feedback: {ratio('zupt-nhc', 'with')} (> 1: feedback beats ZUPT + NHC)",
              f"- pose updates per seed: {np.mean([r['resected'] for r in results]):.0f}; time per seed "
              f"{np.mean([r['time_s'] for r in results]):.0f} s"]
    return "\n".join(lines) + "\n"


def run_seeds(args, run_seed) -> list[dict]:
    """Per-seed results of seeds ``args.first_seed`` … ``+ args.seeds``: read from the JSON-lines file
    ``args.results`` where a seed is there already, else ``run_seed(seed, args, tmp_dir)`` (appended to
    it); with ``args.only_done`` only those already there. Prints each seed's 3D RMS per row."""
    done: dict[int, dict] = {}
    if args.results and args.results.is_file():
        for line in args.results.read_text().splitlines():
            r = json.loads(line)
            done[r["seed"]] = r
    results = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        if seed not in done and args.only_done:
            continue
        if seed not in done:
            with tempfile.TemporaryDirectory() as tmp:
                done[seed] = run_seed(seed, args, Path(tmp))
            if args.results:
                with open(args.results, "a") as f:
                    f.write(json.dumps(done[seed]) + "\n")
        r = done[seed]
        results.append(r)
        took = f" ({r['time_s']:.0f} s)" if isinstance(r.get("time_s"), (int, float)) else ""
        print(f"seed {seed}: " + ", ".join(
            f"{k} {np.sqrt(np.mean(np.sum(np.asarray(v['e']).reshape(-1, 3) ** 2, 1))):.3f} m"
            for k, v in r["rows"].items()) + took, flush=True)
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--grade", default="navigation", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--indoor-minutes", type=float, default=10.0)
    ap.add_argument("--calibration", default="stand-in", choices=("stand-in", "real"))
    ap.add_argument("--stand-in", type=float, nargs=2, default=(0.002, 0.02), metavar=("LEVER_M", "BORESIGHT_DEG"),
                    help="stand-in calibration: sigmas of the lever arm (m) and boresight (deg), drawn and stated")
    ap.add_argument("--sweep", default="", help="control spacings (m), e.g. 10,20,50")
    ap.add_argument("--results", type=Path, default=None, help="JSON lines file: per-seed results (appended; "
                                                               "seeds already there are not re-run)")
    ap.add_argument("--only-done", action="store_true", help="summarize the seeds already in --results, run none")
    args = ap.parse_args()
    args.sweep = tuple(float(x) for x in args.sweep.split(",") if x.strip())
    results = run_seeds(args, run_seed)
    print()
    print(summarize(results, args))


if __name__ == "__main__":
    main()
