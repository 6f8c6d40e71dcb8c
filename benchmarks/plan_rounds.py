"""Missions built from the target search's answer, simulated over seeds: do they reach the boresight
target (σ per axis about the camera's own axes, every camera) in the pooled sense?

    PYTHONPATH=$PWD python benchmarks/plan_rounds.py --work /tmp/pr --seeds 0-23 --results /tmp/pr/results.jsonl \
        (--rounds one-step=9,two-step=11 | --from-plan PLAN) [--target-deg 0.01] [--drop]

The answer: ``--from-plan PLAN`` reads the rounds per method from a ``mmsba plan --boresight-deg …`` run's
plan.json (``search.reached``); ``--rounds`` gives them (docs/plan.md: 9 rounds for the one-step and 11 for
the two-step on the default field, from ``mmsba plan --mission m9.toml --sweep 9`` and the 11-round run).
Per seed and mission (the default calibration mission with that many rounds, the headings turned by
90°/rounds each round), end to end as benchmarks/calibration_nees.py does: ``simulate`` (raw IMU + GNSS
through mmsba nav: POS errors from the navigation filter) → ``field-ba`` → ``boresight --method one-step``
(which also writes the two-step result), errors against the truth as benchmarks/plan_nees.py takes them
(boresight: the rotation about the camera's own axes ``log(R_trueᵀ R_est)``).

Printed and written to WORK/plan_rounds.json, per mission and method: per camera and axis the RMS actual
boresight error over the seeds with its 99 % chi-square interval (n·RMS²/σ² ~ χ²(n)) against the target,
"reached" when the interval lies below it, "not reached" when above, "undecided" when it holds it; and
the pipeline's stated σ (RMS over the seeds). Pooled: the axes that decide the target (stated σ at least
half of it: the rotation about camera y of cams 1-5, the POS heading, and cam6's about its optical axis),
their RMS error over axes and seeds with its 99 % interval taken with every error independent and with
only the seeds independent (the widest: the heading axes share the POS heading error of a seed); and
RMS error / stated σ over all 18 axes and seeds. Seeds in ``--results`` (one JSON line per seed and
mission) are not run again (resumable); ``--drop`` deletes a seed's folder once its line is written. The
seeds run interleaved over the missions (seed 0 of each, then seed 1, …) so that a run stopped early
has as many seeds of each.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration_nees import _seeds, save_seed_record  # noqa: E402
from plan_nees import FILES, prepare_rounds, seed_record  # noqa: E402

from mmsba.io.calibration import read_calibration  # noqa: E402

AXES = ("x", "y", "z")


def answer(args) -> dict[str, int]:
    """Method → rounds: from ``--from-plan`` (plan.json's search) or ``--rounds``."""
    if args.from_plan is not None:
        js = json.loads((args.from_plan / "plan.json").read_text())
        got = {m: n for m, n in js["search"]["reached"].items() if n is not None}
        if js["search"]["over"] != "rounds" or not got:
            raise SystemExit(f"{args.from_plan}/plan.json: no rounds reach the target")
        return got
    out = {}
    for part in args.rounds.split(","):
        m, _, n = part.partition("=")
        if m not in FILES or not n.isdigit():
            raise SystemExit(f"--rounds: METHOD=ROUNDS,… with METHOD in {', '.join(FILES)}, got {part!r}")
        out[m] = int(n)
    return out


def evaluate(records: list[dict], method: str, target_rad: float) -> dict:
    """Per camera and axis: RMS boresight error about the camera axes over the seeds, its 99 % interval,
    the stated sigma (RMS over seeds) and the verdict against ``target_rad``."""
    n = len(records)
    q = chi2.ppf([0.995, 0.005], n)
    out = {"seeds": n, "per_camera": {}}
    cams = records[0]["methods"][method]["cameras"]
    for i, c in enumerate(cams):
        rows = []
        for a in range(3):
            k = 6 * i + 3 + a
            e = np.array([r["methods"][method]["errors"][k] for r in records])
            s = np.array([np.sqrt(r["methods"][method]["stated_cov"][k][k]) for r in records])
            rms = float(np.sqrt(np.mean(e**2)))
            lo, hi = (float(x) for x in rms * np.sqrt(n / q))
            verdict = "reached" if hi <= target_rad else "not reached" if lo > target_rad else "undecided"
            rows.append({"axis": AXES[a], "rms_deg": float(np.degrees(rms)),
                         "interval_99_deg": [float(np.degrees(lo)), float(np.degrees(hi))],
                         "stated_sigma_deg": float(np.degrees(np.sqrt(np.mean(s**2)))),
                         "rms_over_stated": float(rms / np.sqrt(np.mean(s**2))), "verdict": verdict})
        out["per_camera"][c] = rows
    allr = [x for rows in out["per_camera"].values() for x in rows]
    out["worst_rms_deg"] = max(x["rms_deg"] for x in allr)
    out["worst_stated_deg"] = max(x["stated_sigma_deg"] for x in allr)
    out["axes_above_target_point"] = int(sum(x["rms_deg"] > np.degrees(target_rad) for x in allr))
    out["verdicts"] = {v: int(sum(x["verdict"] == v for x in allr)) for v in ("reached", "undecided", "not reached")}
    # pooled over all cameras and axes: (RMS error / stated sigma)² over 18 × n errors; its 99 % interval
    # with the 18 n errors independent, and with the n seeds as the only independent draws (the widest: the
    # heading axes of cams 1-5 share the POS heading error). Times the worst stated sigma: the worst axis's
    # actual sigma if every axis's error is the same fraction of its stated sigma (the pooled reading).
    z2 = [r["methods"][method]["errors"][6 * i + 3 + a] ** 2 / r["methods"][method]["stated_cov"][6 * i + 3 + a][
        6 * i + 3 + a] for r in records for i in range(len(cams)) for a in range(3)]
    m = float(np.mean(z2))
    out["pooled_nees_per_axis_stated"] = m
    for name, dof in (("independent", len(z2)), ("seeds_only", n)):
        lo, hi = (float(np.sqrt(m * dof / x)) for x in chi2.ppf([0.995, 0.005], dof))
        w = out["worst_stated_deg"]
        out[f"pooled_ratio_interval_99_{name}"] = [lo, hi]
        out[f"pooled_worst_sigma_deg_{name}"] = [w * lo, w * np.sqrt(m), w * hi]
    # the axes that decide the target: stated sigma at least half of it (the others would have to err by
    # twice their sigma); their RMS error pooled over axes and seeds, 99 % interval as above
    near = [(i, a) for i, c in enumerate(cams) for a in range(3)
            if out["per_camera"][c][a]["stated_sigma_deg"] >= 0.5 * np.degrees(target_rad)]
    out["near_target_axes"] = [f"{cams[i]} rot cam {AXES[a]}" for i, a in near]
    if near:
        e2 = [r["methods"][method]["errors"][6 * i + 3 + a] ** 2 for r in records for i, a in near]
        rms = float(np.sqrt(np.mean(e2)))
        out["near_target_rms_deg"] = float(np.degrees(rms))
        for name, dof in (("independent", len(e2)), ("seeds_only", n)):
            lo, hi = (float(np.degrees(rms * np.sqrt(dof / x))) for x in chi2.ppf([0.995, 0.005], dof))
            out[f"near_target_rms_interval_99_deg_{name}"] = [lo, hi]
    return out


def print_table(rounds: int, method: str, r: dict, target_deg: float) -> None:
    print(f"\n{rounds} rounds, {method}, {r['seeds']} seeds: RMS boresight error about the camera axes (deg) "
          f"[99 % chi-square interval]; stated σ (RMS over seeds); target {target_deg:g}°")
    print("| camera | " + " | ".join(f"rot cam {a}: RMS [99 %] | stated σ" for a in AXES) + " |")
    print("|---" * 7 + "|")
    mark = {"reached": "", "undecided": " ?", "not reached": " ✗"}
    for c, rows in r["per_camera"].items():
        cells = [f"{x['rms_deg']:.4f} [{x['interval_99_deg'][0]:.4f}, {x['interval_99_deg'][1]:.4f}]"
                 f"{mark[x['verdict']]} | {x['stated_sigma_deg']:.4f}" for x in rows]
        print(f"| {c} | " + " | ".join(cells) + " |")
    print(f"worst axis: RMS {r['worst_rms_deg']:.4f}°, stated {r['worst_stated_deg']:.4f}°; axes with RMS above the "
          f"target {r['axes_above_target_point']} of 18; verdicts {r['verdicts']} (?: interval holds the target, "
          f"✗: above it); pooled per-axis NEES against the stated σ {r['pooled_nees_per_axis_stated']:.2f}, "
          "RMS / stated σ pooled [99 %] "
          + ", ".join(f"{np.sqrt(r['pooled_nees_per_axis_stated']):.2f} [{r[f'pooled_ratio_interval_99_{k}'][0]:.2f}, "
                      f"{r[f'pooled_ratio_interval_99_{k}'][1]:.2f}] ({k})" for k in ("independent", "seeds_only"))
          + "; × the worst stated σ: " + ", ".join(
              "{1:.4f}° [{0:.4f}, {2:.4f}] ({k})".format(*r[f"pooled_worst_sigma_deg_{k}"], k=k)
              for k in ("independent", "seeds_only")), flush=True)
    if r.get("near_target_axes"):
        print(f"axes with stated σ ≥ half the target ({', '.join(r['near_target_axes'])}): RMS error pooled "
              f"{r['near_target_rms_deg']:.4f}° [99 %: " + ", ".join(
                  "{0:.4f}, {1:.4f} ({k})".format(*r[f"near_target_rms_interval_99_deg_{k}"], k=k)
                  for k in ("independent", "seeds_only")) + "]", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--seeds", default="0-23")
    ap.add_argument("--rounds", default="one-step=9,two-step=11", help="METHOD=ROUNDS,… (the search's answer)")
    ap.add_argument("--from-plan", type=Path, default=None, help="take the answer from this plan folder's search")
    ap.add_argument("--target-deg", type=float, default=0.01)
    ap.add_argument("--results", type=Path, default=None)
    ap.add_argument("--drop", action="store_true")
    ap.add_argument("--ready-only", action="store_true", help="evaluate the lines in --results only")
    args = ap.parse_args()
    ans = answer(args)
    missions = sorted(set(ans.values()))
    done = {}
    if args.results is not None and args.results.is_file():
        for k, line in enumerate(args.results.read_text().splitlines(), 1):
            if line.strip():
                try:
                    rec = json.loads(line)
                    done[(int(rec["seed"]), int(rec["rounds"]))] = rec
                    rec["methods"]
                except (ValueError, KeyError, TypeError) as exc:
                    raise SystemExit(f"{args.results}:{k}: not a plan_rounds result line ({exc})") from exc
    runs: dict[int, list] = {n: [] for n in missions}
    for s in _seeds(args.seeds):
        for n in missions:
            if (rec := done.get((s, n))) is not None:
                runs[n].append(rec)
                continue
            if args.ready_only:
                continue
            w = args.work / f"r{n}"
            prepare_rounds(w, s, "cal", n)
            d = w / f"s{s}"
            truth = read_calibration(d / "sim" / "truth" / "calibration.json")
            rec = {"seed": s, "rounds": n, "methods": {m: seed_record(read_calibration(d / "cal" / f), truth)
                                                       for m, f in FILES.items()}}
            runs[n].append(rec)
            save_seed_record(args.results, rec, d, args.drop)
            print(f"seed {s}, {n} rounds ready", flush=True)
    res = {"answer": ans, "target_deg": args.target_deg, "missions": {}}
    tgt = np.radians(args.target_deg)
    for n in missions:
        if not runs[n]:
            continue
        res["missions"][n] = {m: evaluate(runs[n], m, tgt) for m in FILES}
        for m in FILES:
            tag = " (the search's answer for it)" if ans.get(m) == n else ""
            print_table(n, m + tag, res["missions"][n][m], args.target_deg)
    args.work.mkdir(parents=True, exist_ok=True)
    (args.work / "plan_rounds.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
