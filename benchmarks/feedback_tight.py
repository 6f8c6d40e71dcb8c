"""Pure INS smoothing, loose and tight control-point feedback on the same seeds (issue 13): DG of check points
through the indoor GNSS outage against the *true* coordinates, over a control-density sweep and a sparse
network, and tight feedback with 2 % mis-identified control-point measurements.

Per seed: the survey scenario (tactical IMU by default; the errors the filter does not model switched on as in
``feedback_outage.py``) simulated with control groups every ~10 m; a stand-in calibration (2 mm / 0.02°
drawn and stated) and the true intrinsics; then

- ``mmsba feedback --mode loose`` at 10 m and thinned to 20 / 50 / 100 m (``thin_control``) and on the
  sparse network (``sparse_control``: no exposure sees more than 2 control points, so no resection runs);
- ``mmsba feedback --mode tight`` on the same networks (its pure-INS navigation taken from the loose run);
- tight on a copy of the project where 2 % of the control-point measurements carry the ID of the nearest
  control point within 5 m (its group) not measured in that image (a project holds a point once per image),
  at 10 m and thinned to 100 m (long gaps, weak predictions): the share of them the 2-dof gate rejects, and
  the DG RMS against the clean run's.

Rows: 3D RMS over all check points and over those seen in the outage, with seed-bootstrap 95 % intervals;
mean NEES/3 (bootstrap) and NEES/3 of one check point per seed (the one seen nearest the outage middle,
independent across seeds) with its χ² 95 % interval.

    PYTHONPATH=. python benchmarks/feedback_tight.py --seeds 20 --indoor-minutes 1 --results tight.jsonl
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).parent))
from feedback_outage import _boot, _rms3, errors_vs_truth, run_seeds  # noqa: E402

SPACINGS = (20.0, 50.0, 100.0)  # thinned from the simulated 10 m


def swap_ids(project_dir: Path, out_dir: Path, fraction: float, rng) -> list[int]:
    """A copy of the project where ``fraction`` of the control-point measurements get the ID of the nearest
    other control point measured in the same image; returns the observations.csv lines changed."""
    from mmsba.io.images import write_observations
    from mmsba.io.project import load_project

    shutil.copytree(project_dir, out_dir)
    p = load_project(out_dir)
    cp, obs = p.control_points, p.observations
    ci = cp.index()
    ctrl = [k for k, q in enumerate(obs.point_ids) if q in ci and cp.role[ci[q]] == "control"]
    by_image: dict[str, list[int]] = {}
    for k in ctrl:
        by_image.setdefault(obs.image_ids[k], []).append(k)
    ctrl_ids = [q for q in cp.ids if cp.role[ci[q]] == "control"]
    X = np.array([cp.xyz[ci[q]] for q in ctrl_ids])

    taken: set = set()  # (image, id) given to a swapped measurement

    def neighbour(k):  # the nearest control point within 5 m not measured in the same image (a file holds a
        # point once per image), or None
        seen = {obs.point_ids[j] for j in by_image[obs.image_ids[k]]} | {q for im, q in taken if im == obs.image_ids[k]}
        d = np.linalg.norm(X - cp.xyz[ci[obs.point_ids[k]]], axis=1)
        for i in np.argsort(d):
            if d[i] > 5.0:
                return None
            if ctrl_ids[i] not in seen:
                return ctrl_ids[i]
        return None

    eligible = [k for k in ctrl if neighbour(k) is not None]
    n = int(round(fraction * len(ctrl)))
    pick = rng.choice(eligible, size=min(n, len(eligible)), replace=False)
    ids = list(obs.point_ids)
    for k in pick:
        ids[k] = neighbour(k)
        if ids[k] is None:  # its neighbour went to another swap in this image
            ids[k] = obs.point_ids[k]
        else:
            taken.add((obs.image_ids[k], ids[k]))
    pick = [k for k in pick if ids[k] != obs.point_ids[k]]
    obs.point_ids = ids
    write_observations(out_dir / p.meta["files"]["observations"], obs)
    return sorted(int(k) + 2 for k in pick)  # line numbers (header is line 1)


def _rows_of(fb: Path, r, prefix: str) -> dict[str, Path]:
    runs = {f"{prefix} 10 m": fb / "with"}
    for s in r.summary["sweep"]:
        key = f"{prefix} {s['network'].replace('m', ' m')}" if s.get("spacing_m") else f"{prefix} sparse"
        if "failed" not in s:
            runs[key] = Path(s["run"])
    return runs


def _rejected_lines(nav_json: Path) -> set[int]:
    s = json.loads(nav_json.read_text())
    return {int(x["line"]) for x in s.get("image_rejected", [])}


def run_seed(seed: int, args, work: Path) -> dict:
    from mmsba.georef.intersect import IntersectOptions
    from mmsba.georef.run import DGOptions
    from mmsba.georef.stand_in import write_stand_in_calibration
    from mmsba.io.csvtable import read_csv
    from mmsba.pipelines.feedback import FeedbackOptions, run_feedback
    from mmsba.sim.scenario import simulate

    t0 = time.perf_counter()
    _, proj, truth = simulate("survey", seed, work / "sim", indoor_minutes=args.indoor_minutes,
                              sensors={"imu_grade": args.grade}, control_spacing_m=10.0,
                              survey_sigma_m=args.survey_sigma)
    cal = write_stand_in_calibration(truth / "calibration.json", work / "calibration.json", sigma_lever_m=0.002,
                                     sigma_boresight_deg=0.02, seed=10 + seed)
    cams = truth / "cameras.json"
    dgo = DGOptions(IntersectOptions(), pass_gap_s=20.0, max_range_m=9.0, write_ply=False)
    base = dict(dg=dgo, baselines=("without",), sweep_spacings_m=SPACINGS, sweep_sparse=True, workers=1,
                feedback_on=args.feedback_on)
    times = {}
    tt = time.perf_counter()
    loose = run_feedback(proj, cal, cams, work / "loose", FeedbackOptions(mode="loose", **base))
    times["loose"] = time.perf_counter() - tt
    tt = time.perf_counter()
    tight = run_feedback(proj, cal, cams, work / "tight", FeedbackOptions(mode="tight", navigated=work / "loose",
                                                                         **base))
    times["tight"] = time.perf_counter() - tt
    runs = {"pure INS smoothing": work / "loose" / "without"}
    runs |= _rows_of(work / "loose", loose, "loose")
    runs |= _rows_of(work / "tight", tight, "tight")
    out = {"seed": seed, "rows": {}, "counts": {}}
    out["counts"]["loose resected"] = {s["network"]: s.get("pose_updates", 0) for s in loose.summary["sweep"]}
    out["counts"]["loose resected"]["10m"] = loose.summary["resection"]["counts"]["resected"]
    out["counts"]["tight"] = {s["network"]: s.get("image_updates") for s in tight.summary["sweep"]}
    out["counts"]["tight"]["10m"] = tight.summary["image_updates"]
    if args.wrong_id > 0:
        tt = time.perf_counter()
        lines = swap_ids(proj, work / "wrong-project", args.wrong_id, np.random.default_rng(1000 + seed))
        wopt = FeedbackOptions(mode="tight", navigated=work / "loose", **{**base, "sweep_spacings_m": (100.0,),
                                                                          "sweep_sparse": False})
        wrong = run_feedback(work / "wrong-project", cal, cams, work / "wrong", wopt)
        times["wrong"] = time.perf_counter() - tt
        runs |= _rows_of(work / "wrong", wrong, "tight, 2 % wrong IDs,")
        from mmsba.io.project import load_project

        thin100 = {p for p, r in zip(*_control_roles(load_project(work / "wrong-project"), 100.0), strict=True)
                   if r == "control"}
        obs = read_csv(work / "wrong-project" / "observations.csv", ["point_id"])
        swapped_pid = {ln: obs.rows["point_id"][ln - 2] for ln in lines}
        for name, nav in (("10m", work / "wrong" / "nav-with" / "trajectory.json"),
                          ("100m", work / "wrong" / "sweep" / "100m" / "nav-with" / "trajectory.json")):
            rej = _rejected_lines(nav)
            used = [ln for ln in lines if name == "10m" or swapped_pid[ln] in thin100]
            n_rej_all = len(rej)
            out["counts"][f"wrong {name}"] = {"swapped": len(used), "swapped_rejected": sum(ln in rej for ln in used),
                                             "rejected_total": n_rej_all}
    pts = read_csv(truth / "control_points.csv", ["point_id", "E", "N", "U"])
    true_xyz = dict(zip(pts.rows["point_id"], np.column_stack([pts.number(c) for c in ("E", "N", "U")]),
                        strict=True))
    scen = json.loads((truth / "scenario.json").read_text())
    (o0, o1), = scen["gnss_outages"]
    cps = json.loads((work / "loose" / "report" / "feedback.json").read_text())["rows"]["without"]["check_points"]
    inside = [c for c in cps if o0 < c["time_s"] < o1 and not c["flag"]]
    out["outage_points"] = sorted({c["point_id"] for c in inside})
    mid = 0.5 * (o0 + o1)
    out["mid_point"] = min(inside, key=lambda c: abs(c["time_s"] - mid))["point_id"] if inside else None
    for name, d in runs.items():
        e, nees, pid = errors_vs_truth(d, true_xyz)
        out["rows"][name] = {"e": e.tolist(), "nees": nees.tolist(), "ids": pid}
    out["times_s"] = times
    out["time_s"] = time.perf_counter() - t0
    return out


def _control_roles(project, spacing):
    from mmsba.pipelines.feedback import thin_control

    t = thin_control(project.control_points, spacing)
    return t.ids, t.role


def summarize(results: list[dict], args) -> str:
    rng = np.random.default_rng(1)
    N = len(results)
    names = list(dict.fromkeys(k for r in results for k in r["rows"]))
    lines = [f"## {args.grade} grade, {args.indoor_minutes:g}-min indoor outage, survey sigma "
             f"{args.survey_sigma * 1000:g} mm, feedback on {args.feedback_on}, {N} seeds "
             f"({', '.join(str(r['seed']) for r in results)})", "",
             "| trajectory | seeds | check points | 3D RMS (m) [95 %] | in the outage: points, 3D RMS (m) [95 %] | "
             "mean NEES/3 [95 %] | NEES/3 one point per seed (χ² 95 %) |", "|---|---|---|---|---|---|---|"]
    for name in names:
        have = [r for r in results if name in r["rows"]]
        es = [np.asarray(r["rows"][name]["e"]).reshape(-1, 3) for r in have]
        ns = [np.asarray(r["rows"][name]["nees"]) for r in have]
        io = [np.asarray(r["rows"][name]["e"]).reshape(-1, 3)[np.isin(r["rows"][name]["ids"], r["outage_points"])]
              for r in have]
        lo, hi = _boot(es, _rms3, rng)
        ilo, ihi = _boot(io, _rms3, rng)
        nlo, nhi = _boot(ns, lambda p: float(np.mean(np.concatenate(p))), rng)
        one = [r["rows"][name]["nees"][r["rows"][name]["ids"].index(r["mid_point"])]
               for r in have if r["mid_point"] in r["rows"][name]["ids"]]
        k = 3 * len(one)
        one_txt = (f"{np.mean(one):.2f} (n = {len(one)}; [{chi2.ppf(0.025, k) / k:.2f}, {chi2.ppf(0.975, k) / k:.2f}])"
                   if one else "—")
        lines.append(f"| {name} | {len(have)} | {sum(len(n) for n in ns)} | {_rms3(es):.3f} [{lo:.3f}, {hi:.3f}] | "
                     f"{sum(len(x) for x in io)}, {_rms3(io):.3f} [{ilo:.3f}, {ihi:.3f}] | "
                     f"{np.mean(np.concatenate(ns)):.2f} [{nlo:.2f}, {nhi:.2f}] | {one_txt} |")
    lines.append("")
    loose_sparse = [r["counts"]["loose resected"].get("sparse", 0) for r in results]
    lines.append(f"- loose on the sparse network: {sum(loose_sparse)} exposures resected over all seeds "
                 "(no exposure sees 3 control points)")
    mx = [r["counts"]["tight"]["sparse"]["max_control_points_per_exposure"] for r in results
          if r["counts"]["tight"].get("sparse")]
    if mx:
        lines.append(f"- sparse network: at most {max(mx)} control points seen by one exposure")
    for key in ("tight",):
        for net in ("10m", "20m", "50m", "100m", "sparse"):
            c = [r["counts"][key].get(net) for r in results if r["counts"][key].get(net)]
            if c:
                lines.append(f"- tight {net}: {np.mean([x['measurements'] for x in c]):.0f} measurements per seed, "
                             f"{np.mean([x['rejected'] for x in c]):.1f} gated (false alarms at α = 0.001: "
                             f"{sum(x['rejected'] for x in c)} / {sum(x['measurements'] for x in c)})")
    for net in ("10m", "100m"):
        c = [r["counts"].get(f"wrong {net}") for r in results if r["counts"].get(f"wrong {net}")]
        if c:
            sw, rj = sum(x["swapped"] for x in c), sum(x["swapped_rejected"] for x in c)
            from scipy.stats import beta

            lo = beta.ppf(0.025, rj, sw - rj + 1) if rj > 0 else 0.0
            hi = beta.ppf(0.975, rj + 1, sw - rj) if rj < sw else 1.0
            lines.append(f"- 2 % wrong IDs, network {net}: {rj} / {sw} rejected = {rj / max(sw, 1):.1%} "
                         f"[{lo:.1%}, {hi:.1%}] (Clopper–Pearson 95 %); all rejections "
                         f"{sum(x['rejected_total'] for x in c)}")
    lines += _ratios(results, rng)
    parts = [f"{k} {np.mean([r['times_s'].get(k, 0) for r in results]):.0f} s" for k in results[0]["times_s"]]
    lines.append(f"- time per seed {np.mean([r['time_s'] for r in results]):.0f} s ({', '.join(parts)})")
    return "\n".join(lines) + "\n"


def _rms_of(results, name) -> list[np.ndarray]:
    return [np.asarray(r["rows"][name]["e"]).reshape(-1, 3) for r in results if name in r["rows"]]


def _ratios(results: list[dict], rng) -> list[str]:
    """Issue 13's ratios with paired seed-bootstrap 95 % intervals: tight on the sparse network over loose at
    its best density (the lowest pooled RMS), and each wrong-ID row over the clean tight row."""
    out = []
    loose = [n for n in results[0]["rows"] if n.startswith("loose")]
    pairs = [("tight sparse", min(loose, key=lambda n: _rms3(_rms_of(results, n))))]
    pairs += [(n, "tight " + n.split(",")[-1].strip()) for n in results[0]["rows"] if "wrong" in n]
    for num, den in pairs:
        have = [r for r in results if num in r["rows"] and den in r["rows"]]
        if not have:
            continue
        a, b = _rms_of(have, num), _rms_of(have, den)
        idx = [rng.integers(len(have), size=len(have)) for _ in range(2000)]
        vals = [_rms3([a[i] for i in k]) / _rms3([b[i] for i in k]) for k in idx]
        out.append(f"- {num} / {den}: {_rms3(a) / _rms3(b):.2f} [{np.percentile(vals, 2.5):.2f}, "
                   f"{np.percentile(vals, 97.5):.2f}] (3D RMS ratio, paired seed bootstrap 95 %)")
    return out


def density_plot(results: list[dict], path: Path, what: str = "") -> None:
    """DG check-point 3D RMS (seed-bootstrap 95 % bars) against control spacing for loose and tight, the
    sparse network and pure INS smoothing as horizontal references."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(2)
    fig, ax = plt.subplots(figsize=(6.4, 4.5))
    for mode, mk in (("loose", "o-"), ("tight", "s-")):
        xs, ys, lo, hi = [], [], [], []
        for sp in (10, 20, 50, 100):
            es = _rms_of(results, f"{mode} {sp} m")
            if es:
                b = _boot(es, _rms3, rng)
                xs.append(sp)
                ys.append(_rms3(es))
                lo.append(ys[-1] - b[0])
                hi.append(b[1] - ys[-1])
        ax.errorbar(xs, ys, yerr=[lo, hi], fmt=mk, capsize=3, label=f"{mode} feedback")
    for name, ls in (("tight sparse", "--"), ("pure INS smoothing", ":")):
        es = _rms_of(results, name)
        if es:
            ax.axhline(_rms3(es), ls=ls, color="grey", label=f"{name} ({_rms3(es):.3f} m)")
    ax.set(xscale="log", yscale="log", xlabel="control group spacing (m)", ylabel="DG check points 3D RMS (m)",
           title=f"DG error against control density\n({what}{len(results)} seeds)")
    ax.set_xticks([10, 20, 50, 100], ["10", "20", "50", "100"])
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--grade", default="tactical", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--indoor-minutes", type=float, default=1.0)
    ap.add_argument("--feedback-on", default="without", choices=("without", "zupt-nhc"),
                    help="the navigation the feedback runs in (the paper: pure INS smoothing)")
    ap.add_argument("--survey-sigma", type=float, default=0.02,
                    help="control / check point survey sigma per axis (m; the paper's field: about 2 cm)")
    ap.add_argument("--wrong-id", type=float, default=0.02, help="fraction of control measurements mis-identified")
    ap.add_argument("--results", type=Path, default=None, help="JSON lines file: per-seed results (appended; "
                                                               "seeds already there are not re-run)")
    ap.add_argument("--only-done", action="store_true", help="summarize the seeds already in --results, run none")
    ap.add_argument("--plot", type=Path, default=None, help="PNG: DG 3D RMS against control density")
    args = ap.parse_args()
    results = run_seeds(args, run_seed)
    print()
    if results:
        print(summarize(results, args))
        if args.plot:
            density_plot(results, args.plot, f"{args.grade}, {args.indoor_minutes:g}-min outage, "
                                              f"survey {args.survey_sigma * 1000:g} mm, ")
            print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
