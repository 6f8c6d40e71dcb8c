"""Probe: estimator-level nonsense through field-ba, boresight, dg and report (issue 9).

Simulates a small calibration project (first ``--exposures`` exposures of the calibration mission) and
an open-sky survey, corrupts what the estimators get (identical poses, swapped angles, one control
point, every observation in one image, a 10 px focal, a 100 m lever arm, empty or disagreeing run
folders, ...) and runs the commands. Each case is counted as

- ``clear``: a non-zero exit with a one-line message and no result file that looks complete;
- ``unclear``: a non-zero exit whose message names no file/camera/point, or leaves results behind;
- ``exit0``: exit 0 on nonsense (``exit0 warned`` when it at least printed a warning);
- ``crash``: a traceback, an abort (Ceres ``Check failed``) or a signal;
- ``control ok`` / ``control FALSE ALARM``: the sound inputs (cases ``ok-*``) must exit 0.

Usage: PYTHONPATH=$PWD python benchmarks/bad_inputs_estimators.py --work /tmp/probe [--only NAME]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the tree whose CLI runs (--code to compare with another)
RESULT_FILES = ("dg.json", "summary.json", "calibration.json", "report.json", "eop.csv")


def cli(*args: str, timeout: float = 900) -> tuple[int, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    try:
        p = subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True, env=env,
                           timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return -999, "timeout"
    return p.returncode, p.stdout + p.stderr


def read_rows(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        return list(r.fieldnames or []), list(r)


def write_rows(path: Path, head: list[str], rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, head)
        w.writeheader()
        w.writerows(rows)


def edit_csv(path: Path, fn) -> None:
    head, rows = read_rows(path)
    write_rows(path, head, fn(rows))


def copy(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    return dst


# ------------------------------------------------------------------ base data
def base_data(work: Path, exposures: int) -> dict[str, Path]:
    """Small calibration project with its field-ba (eop.csv), a survey with a stand-in calibration and
    its DG run."""
    b = {"cal": work / "cal" / "project", "ba": work / "cal" / "ba", "sur": work / "sur" / "project",
         "sur_truth": work / "sur" / "truth", "sur_cal": work / "sur" / "calibration.json",
         "dg": work / "sur" / "dg"}
    if not (b["ba"] / "eop.csv").is_file():
        rc, out = cli("simulate", "--seed", "1", "--out", str(work / "cal_full"))
        assert rc == 0, out
        copy(work / "cal_full" / "project", b["cal"])
        copy(work / "cal_full" / "truth", work / "cal" / "truth")
        head, rows = read_rows(b["cal"] / "images.csv")
        times = sorted({float(r["time"]) for r in rows})[:exposures]
        keep = [r for r in rows if float(r["time"]) in set(times)]
        write_rows(b["cal"] / "images.csv", head, keep)
        ids = {r["image_id"] for r in keep}
        edit_csv(b["cal"] / "observations.csv", lambda rs: [r for r in rs if r["image_id"] in ids])
        rc, out = cli("field-ba", str(b["cal"]), "--out", str(b["ba"]))
        assert rc == 0, out
    if not (b["dg"] / "dg.json").is_file():
        rc, out = cli("simulate", "--scenario", "survey", "--indoor-minutes", "0", "--seed", "1",
                      "--out", str(work / "sur"))
        assert rc == 0, out
        from mmsba.georef.stand_in import write_stand_in_calibration

        write_stand_in_calibration(b["sur_truth"] / "calibration.json", b["sur_cal"], seed=1)
        rc, out = cli("dg", str(b["sur"]), "--calibration", str(b["sur_cal"]), "--cameras",
                      str(b["sur_truth"] / "cameras.json"), "--out", str(b["dg"]), "--no-ply")
        assert rc == 0, out
    return b


# ------------------------------------------------------------------ corruptions
def set_focal(cameras_json: Path, f: float) -> None:
    d = json.loads(cameras_json.read_text())
    for c in d.values():
        c["params"][0] = f
        if c["model"] in ("PINHOLE", "OPENCV", "FULL_OPENCV"):
            c["params"][1] = f
    cameras_json.write_text(json.dumps(d, indent=2))


def identical_poses(rows):
    first = rows[0]
    return [{**r, **{k: first[k] for k in ("X", "Y", "Z", "omega", "phi", "kappa")}} for r in rows]


def swapped_omega_kappa(rows):
    return [{**r, "omega": r["kappa"], "kappa": r["omega"]} for r in rows]


def one_image_per_camera(rows):
    seen, out = set(), []
    for r in rows:
        cam = r["image_id"].rsplit("_", 1)[-1]
        if cam not in seen:
            seen.add(cam)
            out.append(r)
    return out


def first_image_only(rows):
    return [r for r in rows if r["image_id"] == rows[0]["image_id"]]


def each_point_once(rows):
    seen, out = set(), []
    for r in rows:
        if r["point_id"] not in seen:
            seen.add(r["point_id"])
            out.append(r)
    return out


def same_observations_everywhere(rows):
    first = [r for r in rows if r["image_id"] == rows[0]["image_id"]]
    ids = sorted({r["image_id"] for r in rows})
    return [{**r, "image_id": i} for i in ids for r in first]


def one_control_point(rows):
    ctrl = [r for r in rows if r["role"] == "control"]
    return [ctrl[0]] + [r for r in rows if r["role"] != "control"]


def roles(to: str):
    return lambda rows: [{**r, "role": to} for r in rows]


def lever_100m(path: Path) -> None:
    d = json.loads(path.read_text())
    for c in d["cameras"].values():
        c["lever_arm_m"] = [100.0, 0.0, 0.0]
    path.write_text(json.dumps(d, indent=2))


def cases(b: dict[str, Path], work: Path):
    """(name, command, argv-builder(case folder) -> argv, result folder name)."""

    def ba_case(mutate):
        def run(d: Path):
            proj = copy(b["cal"], d / "project")
            mutate(proj)
            return ["field-ba", str(proj), "--out", str(d / "out")]
        return run

    def bs_case(mutate, method="two-step", extra=()):
        def run(d: Path):
            d.mkdir(parents=True, exist_ok=True)
            eop = d / "eop.csv"
            shutil.copy(b["ba"] / "eop.csv", eop)
            shutil.copy(b["ba"] / "camera_precision.json", d / "camera_precision.json")
            shutil.copy(b["ba"] / "cameras.json", d / "cameras.json")
            mutate(d)
            return ["boresight", str(b["cal"]), "--eop", str(eop), "--method", method, "--cameras",
                    str(d / "cameras.json"), "--out", str(d / "out"), *extra]
        return run

    def dg_case(mutate, cameras="truth"):
        def run(d: Path):
            proj = copy(b["sur"], d / "project")
            cal = d / "calibration.json"
            shutil.copy(b["sur_cal"], cal)
            cams = d / "cameras.json"
            shutil.copy(b["sur_truth"] / "cameras.json", cams)
            mutate(d)
            argv = ["dg", str(proj), "--calibration", str(cal), "--out", str(d / "out"), "--no-ply"]
            return argv + (["--cameras", str(cams)] if cameras == "truth" else [])
        return run

    def rep_case(mutate):
        def run(d: Path):
            run_dir = copy(b["dg"], d / "dg")
            mutate(run_dir)
            return ["report", str(run_dir), "--out", str(d / "out"), "--no-render"]
        return run

    def rep_of_dg(dg_mutate, cameras="truth"):
        def run(d: Path):
            argv = dg_case(dg_mutate, cameras)(d)
            rc, out = cli(*argv)
            if rc != 0:
                return None  # the DG run already refused: nothing to report on
            return ["report", str(d / "out"), "--out", str(d / "rep"), "--no-render"]
        return run

    C = []
    # controls: sound inputs must still pass (exit 0) — a refusal here is a false alarm
    C += [("ok-boresight", "boresight", bs_case(lambda d: None)),
          ("ok-dg", "dg", dg_case(lambda d: None)),
          ("ok-report", "report", rep_case(lambda r: None))]
    # field-ba
    C += [("ba-focal-10px", "field-ba", ba_case(lambda p: set_focal(p / "cameras.json", 10.0))),
          ("ba-one-control-point", "field-ba", ba_case(lambda p: edit_csv(p / "control_points.csv",
                                                                          one_control_point))),
          ("ba-no-control-points", "field-ba", ba_case(lambda p: edit_csv(p / "control_points.csv",
                                                                          roles("check")))),
          ("ba-one-image-observed", "field-ba", ba_case(lambda p: edit_csv(p / "observations.csv",
                                                                           first_image_only))),
          ("ba-points-seen-once", "field-ba", ba_case(lambda p: edit_csv(p / "observations.csv",
                                                                         each_point_once))),
          ("ba-identical-observations", "field-ba", ba_case(lambda p: edit_csv(p / "observations.csv",
                                                                               same_observations_everywhere))),
          ("ba-no-observations", "field-ba", ba_case(lambda p: edit_csv(p / "observations.csv", lambda r: []))),
          ("ba-free-one-image", "field-ba", lambda d: ba_case(lambda p: edit_csv(p / "observations.csv",
                                                                                first_image_only))(d)
           + ["--datum", "free"]),
          ("ba-identical-start-eop", "field-ba", ba_case(_identical_start_eop(b)))]
    # boresight
    C += [("bs2-identical-poses", "boresight", bs_case(lambda d: edit_csv(d / "eop.csv", identical_poses))),
          ("bs1-identical-poses", "boresight", bs_case(lambda d: edit_csv(d / "eop.csv", identical_poses),
                                                       "one-step")),
          ("bs2-swapped-omega-kappa", "boresight", bs_case(lambda d: edit_csv(d / "eop.csv", swapped_omega_kappa))),
          ("bs1-swapped-omega-kappa", "boresight", bs_case(lambda d: edit_csv(d / "eop.csv", swapped_omega_kappa),
                                                           "one-step")),
          ("bs2-one-image-per-camera", "boresight", bs_case(lambda d: edit_csv(d / "eop.csv",
                                                                               one_image_per_camera))),
          ("bs2-empty-eop", "boresight", bs_case(lambda d: edit_csv(d / "eop.csv", lambda r: []))),
          ("bs1-focal-10px", "boresight", bs_case(lambda d: set_focal(d / "cameras.json", 10.0), "one-step"))]
    # dg
    C += [("dg-lever-100m", "dg", dg_case(lambda d: lever_100m(d / "calibration.json"))),
          ("dg-nominal-intrinsics", "dg", dg_case(lambda d: None, cameras="project")),
          ("dg-focal-10px", "dg", dg_case(lambda d: set_focal(d / "cameras.json", 10.0))),
          ("dg-no-check-points", "dg", dg_case(lambda d: edit_csv(d / "project" / "control_points.csv",
                                                                  roles("control")))),
          ("dg-points-seen-once", "dg", dg_case(lambda d: edit_csv(d / "project" / "observations.csv",
                                                                   each_point_once))),
          ("dg-no-observations", "dg", dg_case(lambda d: edit_csv(d / "project" / "observations.csv",
                                                                  lambda r: [])))]
    # report
    C += [("rep-header-only-checkpoints", "report", rep_case(lambda r: edit_csv(r / "checkpoints.csv",
                                                                                lambda rows: []))),
          ("rep-checkpoint-row-missing", "report", rep_case(lambda r: edit_csv(r / "checkpoints.csv",
                                                                               lambda rows: rows[1:]))),
          ("rep-no-check-points", "report", rep_of_dg(lambda d: edit_csv(d / "project" / "control_points.csv",
                                                                         roles("control")))),
          ("rep-all-flagged", "report", rep_of_dg(lambda d: None, cameras="project")),
          ("rep-checkpoints-edited", "report", rep_case(lambda r: edit_csv(
              r / "checkpoints.csv", lambda rows: [{**x, "dE": str(float(x["dE"]) + 1.0)} for x in rows])))]
    return C


def _identical_start_eop(b):
    def mutate(p: Path):
        shutil.copy(b["ba"] / "eop.csv", p / "eop.csv")
        edit_csv(p / "eop.csv", identical_poses)
        toml = (p / "project.toml").read_text()
        (p / "project.toml").write_text(toml.replace("[files]\n", '[files]\neop = "eop.csv"\n'))
    return mutate


# ------------------------------------------------------------------ classification
NAMES = re.compile(r"\.(csv|json|toml)\b|\bcam\d+\b")  # a file or a camera named
INTERNAL = ("SVD did not converge", "need at least one array", "Singular matrix", "not finite in the initial point",
            "rank-deficient rig adjustment")


def classify(rc: int, out: str, outdir: Path, control: bool = False) -> str:
    if control:
        return "control ok" if rc == 0 else "control FALSE ALARM"
    if rc == -999:
        return "crash (timeout)"
    if "Traceback" in out or "Check failed" in out or rc < 0 or rc > 2:
        return "crash"  # pycolmap turns Ceres' CHECK aborts into exceptions; they are crashes all the same
    left = [f for f in RESULT_FILES if (outdir / f).is_file()]
    if rc == 0:
        return "exit0 warned" if re.search(r"warning|WARNING|refus|implausible|degenerate", out) else "exit0"
    if left:
        return f"unclear (left {', '.join(left)})"
    if any(m in out for m in INTERNAL):
        return "unclear (internal message)"
    return "clear" if NAMES.search(out) else "unclear (names no file or camera)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/mmsba-probe"))
    ap.add_argument("--exposures", type=int, default=32)
    ap.add_argument("--only", default=None, help="run only cases whose name contains this")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    ap.add_argument("--code", type=Path, default=None, help="run the CLI of this source tree (e.g. the main branch)")
    a = ap.parse_args()
    global ROOT
    ROOT = (a.code or ROOT).resolve()
    a.work.mkdir(parents=True, exist_ok=True)
    b = base_data(a.work, a.exposures)
    results = []
    for name, cmd, build in cases(b, a.work):
        if a.only and a.only not in name:
            continue
        d = a.work / "cases" / name
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        argv = build(d)
        if argv is None:
            results.append({"case": name, "command": cmd, "rc": None, "class": "refused upstream", "message": ""})
            print(f"{name:32s} refused upstream (the dg run it needs exited non-zero)", flush=True)
            continue
        rc, out = cli(*argv)
        outdir = Path(argv[argv.index("--out") + 1])
        cls = classify(rc, out, outdir, name.startswith("ok-"))
        lines = [ln for ln in out.strip().splitlines() if ln.strip()]
        msg = " | ".join(lines[-3:])[:400]
        results.append({"case": name, "command": cmd, "rc": rc, "class": cls, "message": msg})
        print(f"{name:32s} rc={rc:<4} {cls:28s} {msg}", flush=True)
    counts: dict[str, int] = {}
    for r in results:
        k = r["class"].split(" (")[0]
        counts[k] = counts.get(k, 0) + 1
    print("\ncounts:", json.dumps(counts))
    if a.json:
        a.json.write_text(json.dumps({"counts": counts, "results": results}, indent=2))


if __name__ == "__main__":
    main()
