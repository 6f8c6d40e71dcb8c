"""Benchmark: the field bundle adjustment and the two-step and one-step lever-arm/boresight calibration
from measured (rendered → `mmsba measure`) images beside the same from the simulator's own
observations of the same images.

Run (a reduced mission: the first N exposures of the calibration mission):
    PYTHONPATH=. python -m cli.main simulate --scenario calibration --render --max-exposures 16 --out SIM
    PYTHONPATH=. python -m cli.main measure SIM/project/images --field SIM/project/field.toml \\
        --cameras SIM/project/cameras.json --images SIM/project/images.csv \\
        --trajectory SIM/project/trajectory.csv --out MEASURED
    PYTHONPATH=. python benchmarks/targets_ba.py --sim SIM --measured MEASURED --work WORK
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def simulator_project_of_same_images(sim: Path, measured: Path, out: Path) -> Path:
    """The simulator's project cut to the images that were rendered and measured."""
    from mmsba.io.project import load_project, save_project

    p = load_project(sim / "project")
    keep = set(load_project(measured).images.ids)
    im = p.images
    sel = [i for i, s in enumerate(im.ids) if s in keep]
    from mmsba.io.images import Images

    p.images = Images([im.ids[i] for i in sel], [im.camera_ids[i] for i in sel], im.time[sel])
    p.observations = p.observations.subset([s in keep for s in p.observations.image_ids])
    p.field.targets = None
    return save_project(out, p)


METHODS = ("two-step", "one-step")


def calibrate(project: Path, work: Path) -> dict:
    """`mmsba field-ba` then `mmsba boresight` two-step and one-step (the latter from the field
    adjustment's cameras, as the commands would be run), each into its own folder."""
    from mmsba.ba.job import field_ba_job
    from mmsba.calibration.run import run_boresight

    ba = field_ba_job(project, work / "ba")
    for m in METHODS:
        run_boresight(project, work / m, eop_path=work / "ba" / "eop.csv", method=m,
                      cameras_path=work / "ba" / "cameras.json" if m == "one-step" else None)
    return ba


def errors(calib: Path, truth: Path) -> dict:
    from mmsba.geometry.rotations import log_so3
    from mmsba.io.calibration import read_calibration

    est, tru = read_calibration(calib), read_calibration(truth)
    out = {}
    for cid, c in est.cameras.items():
        t = tru.cameras[cid]
        dl = c.body_from_cam.t - t.body_from_cam.t
        dr = log_so3(c.body_from_cam.R @ t.body_from_cam.R.T)
        s = c.sigma
        out[cid] = {"lever_mm": np.linalg.norm(dl) * 1e3, "bore_deg": np.degrees(np.linalg.norm(dr)),
                    "lever_sigma_mm": None if s is None else float(np.linalg.norm(s[:3]) * 1e3),
                    "bore_sigma_deg": None if s is None else float(np.degrees(np.linalg.norm(s[3:])))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim", type=Path, required=True)
    ap.add_argument("--measured", type=Path, required=True)
    ap.add_argument("--work", type=Path, required=True)
    args = ap.parse_args()
    simp = simulator_project_of_same_images(args.sim, args.measured, args.work / "sim_project")
    rows = {}
    for label, proj in [("simulator observations (0.5 px noise)", simp),
                        ("measured from rendered images", args.measured)]:
        work = args.work / label.split()[0]
        ba = calibrate(proj, work)
        rows[label] = (ba, {m: errors(work / m / "calibration.json", args.sim / "truth" / "calibration.json")
                            for m in METHODS})
    print("| observations | images adjusted | measurements used | flagged | sigma0 | method "
          "| lever arm error mm (RMS over cameras) | boresight error deg (RMS) |")
    print("|" + "---|" * 8)
    for label, (ba, em) in rows.items():
        c = ba["counts"]
        for k, (m, e) in enumerate(em.items()):
            lever = np.sqrt(np.mean([v["lever_mm"] ** 2 for v in e.values()]))
            bore = np.sqrt(np.mean([v["bore_deg"] ** 2 for v in e.values()]))
            head = (f"{label} | {c['images_adjusted']} | {c['observations_used']} | {c['observations_flagged']} "
                    f"| {ba['sigma0']:.3f}") if k == 0 else " | | | |"
            print(f"| {head} | {m} | {lever:.1f} | {bore:.4f} |")
    print()
    heads = [f"{k.split()[0]} {m}" for k in rows for m in METHODS]
    print("| camera | " + " | ".join(f"{h}: lever mm, bore deg" for h in heads) + " |")
    print("|---|" + "---|" * len(heads))
    first = next(iter(rows.values()))[1][METHODS[0]]
    for cid in first:
        cells = [f"{em[m][cid]['lever_mm']:.1f}, {em[m][cid]['bore_deg']:.4f}" for _, em in rows.values()
                 for m in METHODS]
        print(f"| {cid} | " + " | ".join(cells) + " |")
    (args.work / "targets_ba.json").write_text(json.dumps(
        {k: {"sigma0": v[0]["sigma0"], "counts": v[0]["counts"], "errors": v[1]} for k, v in rows.items()}, indent=1))


if __name__ == "__main__":
    main()
