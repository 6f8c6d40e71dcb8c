"""Benchmark: data snooping with and without the robust start on simulated calibration fields with blunders.

Run: PYTHONPATH=. python benchmarks/snooping_robust.py [--seeds 0 1 2 3] [--blunders 0.01]
Per seed: `mmsba simulate --scenario calibration --seed S --blunders F`, then the field BA (run_field_ba) with the
rounds alone (robust_start=False) and with the robust start; the flags are compared with the simulator's
blunders (truth/blunders.csv). Prints the table of docs/ba.md ("Robust start").
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np


def one_seed(seed: int, blunders: float) -> dict:
    from mmsba.ba.pipeline import FieldBAOptions, run_field_ba
    from mmsba.ba.project import field_data_from_project
    from mmsba.io.project import load_project
    from mmsba.sim.scenario import simulate

    with tempfile.TemporaryDirectory() as tmp:
        sim, project, _ = simulate("calibration", seed, Path(tmp) / "sim", blunder_fraction=blunders)
        proj = load_project(project)
    data, _, start = field_data_from_project(proj)
    truth = set(np.flatnonzero(np.any(sim.blunder != 0, axis=1)).tolist())
    role = dict(zip(proj.control_points.ids, proj.control_points.role, strict=True))
    out = {"blunders": len(truth)}
    for name, robust in (("alone", False), ("robust", True)):
        t0 = time.process_time()
        fb = run_field_ba(data, FieldBAOptions(robust_start=robust), start_poses=start)
        flagged = {f.obs_index for f in fb.snooping.flagged if f.kind == "image"}
        missed = truth - flagged
        out[name] = {
            "rounds": fb.snooping.rounds,
            "found": len(flagged & truth),
            "good_flagged": len(flagged - truth),
            "control_demoted": len(fb.snooping.demoted_control),
            "round0": sum(f.round == 0 and f.kind == "image" for f in fb.snooping.flagged),
            "round0_good": sum(f.round == 0 and f.kind == "image" and f.obs_index not in truth
                               for f in fb.snooping.flagged),
            "taken_back": len(fb.snooping.readmitted),
            "taken_back_good": sum(f.obs_index not in truth for f in fb.snooping.readmitted),
            "missed_by_role": Counter(role.get(proj.observations.point_ids[j], "tie") for j in missed),
            "sigma0": fb.result.sigma0,
            "cpu_s": time.process_time() - t0,
            "flags": flagged,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--blunders", type=float, default=0.01)
    a = ap.parse_args()
    print("| seed | snooping rounds (alone → robust start) | blunders found (alone / robust start) | "
          "good measurements flagged (alone → robust start) | removed at round 0 (of them good) | "
          "taken back (of them good) | "
          "control points demoted (alone → robust start) | blunders not found, by point role | "
          "flags that differ | CPU s (alone → robust start) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in a.seeds:
        r = one_seed(s, a.blunders)
        al, ro = r["alone"], r["robust"]
        missed = ", ".join(f"{k} {v}" for k, v in sorted(ro["missed_by_role"].items()))
        print(f"| {s} | {al['rounds']} → {ro['rounds']} | {al['found']} / {ro['found']} of {r['blunders']} | "
              f"{al['good_flagged']} → {ro['good_flagged']} | {ro['round0']} ({ro['round0_good']}) | "
              f"{ro['taken_back']} ({ro['taken_back_good']}) | "
              f"{al['control_demoted']} → {ro['control_demoted']} | {missed} | {len(al['flags'] ^ ro['flags'])} | "
              f"{al['cpu_s']:.1f} → {ro['cpu_s']:.1f} |", flush=True)


if __name__ == "__main__":
    main()
