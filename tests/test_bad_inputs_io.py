"""Bad project, calibration and run-folder files through the commands that read them: exit code 2, a
message naming the file (and the line or field where there is one), no traceback, nothing written.

One tiny simulated project (8 exposures x 6 cameras, true intrinsics, EOPs with sigmas, a calibration
with covariances and a DG run folder) is built once; each case copies it and breaks one file.
"""

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.io.calibration import CameraCalibration, SystemCalibration, write_calibration
from mmsba.io.eop import EOPTable
from mmsba.io.images import Images
from mmsba.io.project import save_project
from mmsba.io.trajectory import TrajectoryTable
from mmsba.sim.scenario import SimOptions, run_simulation

runner = CliRunner()


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bad-inputs")
    sim = run_simulation(SimOptions("calibration", seed=3, exact_cameras=True))
    p = sim.project
    times = np.unique(p.images.time)[::12][:8]
    sel = np.flatnonzero(np.isin(p.images.time, times))
    ids = [p.images.ids[i] for i in sel]
    p.images = Images(ids, [p.images.camera_ids[i] for i in sel], p.images.time[sel])
    p.observations = p.observations.subset(np.isin(p.observations.image_ids, ids))
    tr = p.trajectory
    m = (tr.time >= times[0] - 3) & (tr.time <= times[-1] + 3)
    p.trajectory = TrajectoryTable(tr.time[m], tr.lat_deg[m], tr.lon_deg[m], tr.h[m], tr.rpy[m], tr.sigma_enu[m],
                                   tr.sigma_rpy[m])
    sigma = np.tile([0.003] * 3 + [np.radians(0.02)] * 3, (len(ids), 1))
    p.eop = EOPTable.from_poses(ids, [sim.true_world_from_cam[i] for i in sel], sigma)
    save_project(root / "project", p)
    cov = np.diag([1e-6] * 3 + [1e-8] * 3)
    write_calibration(root / "calibration.json", SystemCalibration(
        {c: CameraCalibration(b, cov) for c, b in sim.rig.body_from_cam.items()}, "truth"))
    r = runner.invoke(app, ["dg", str(root / "project"), "--calibration", str(root / "calibration.json"),
                            "--out", str(root / "dg"), "--no-ply"])
    assert r.exit_code == 0, r.output
    return root


def args(command: str, w: Path) -> list[str]:
    p, out = str(w / "project"), str(w / "out")
    return {"field-ba": ["field-ba", p, "--out", out],
            "boresight": ["boresight", p, "--out", out],
            "dg": ["dg", p, "--calibration", str(w / "calibration.json"), "--out", out, "--no-ply"],
            "report": ["report", str(w / "dg"), "--out", out, "--no-render"]}[command]


def run_broken(base: Path, tmp_path: Path, command: str, rel: str, mutate, *expect: str):
    """Copy the base, break ``rel`` with ``mutate(path)``, run ``command``; assert a clean exit 2 whose
    message names the file and every ``expect`` fragment (whitespace ignored: rich wraps lines)."""
    w = tmp_path / "w"
    shutil.copytree(base, w)
    mutate(w / rel)
    r = runner.invoke(app, args(command, w))
    flat = re.sub(r"\s+", "", r.output)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and isinstance(r.exception, SystemExit), r.output
    for fragment in (Path(rel).name, *expect):
        assert re.sub(r"\s+", "", fragment) in flat, (fragment, r.output)
    assert not (w / "out").exists() or not any((w / "out").iterdir()), "a failed run wrote output"
    return r.output


# ---- mutations -------------------------------------------------------------------------------------

def lines_of(p: Path) -> list[str]:
    return p.read_text().splitlines()


def put(p: Path, lines: list[str]) -> None:
    p.write_text("\n".join(lines) + "\n")


def duplicate_row(k: int):
    def f(p):
        ls = lines_of(p)
        put(p, ls[: k + 1] + [ls[k]] + ls[k + 1:])  # line k + 1 again as line k + 2
    return f


def set_cell(column: str, value: str, k: int = 3):
    def f(p):
        ls = lines_of(p)
        i = ls[0].split(",").index(column)
        cells = ls[k].split(",")
        cells[i] = value
        ls[k] = ",".join(cells)
        put(p, ls)
    return f


def edit_json(fn):
    def f(p):
        d = json.loads(p.read_text())
        fn(d)
        p.write_text(json.dumps(d, indent=2))
    return f


def first_cal(fn):
    return edit_json(lambda d: fn(d["cameras"]["cam1"]))


def set_cov(i, j, value, symmetric=True):
    def fn(c):
        c["covariance"][i][j] = value
        if symmetric:
            c["covariance"][j][i] = value
    return first_cal(fn)


def rename_second_camera(p):
    t = p.read_text()
    p.write_text(t.replace('"cam2":', '"cam1":', 1))


def replace_text(old, new):
    def f(p):
        t = p.read_text()
        assert old in t
        p.write_text(t.replace(old, new, 1))
    return f


def non_utf8(k: int):
    def f(p):
        b = p.read_bytes().split(b"\n")
        b[k] = b[k][:3] + b"\xe9\xff" + b[k][3:]
        p.write_bytes(b"\n".join(b))
    return f


def far_point(value: str, role: str):
    def f(p):
        ls = lines_of(p)
        measured = {x.split(",")[1] for x in lines_of(p.parent / "observations.csv")[1:]}
        k = next(i for i, x in enumerate(ls) if x.split(",")[-1] == role and x.split(",")[0] in measured)
        cells = ls[k].split(",")
        cells[1] = value
        ls[k] = ",".join(cells)
        put(p, ls)
        f.line = k + 1
    return f


PROJECT = ["field-ba", "boresight", "dg"]


# ---- duplicate ids ---------------------------------------------------------------------------------

@pytest.mark.parametrize("command", PROJECT)
@pytest.mark.parametrize("rel, mutate, expect", [
    ("project/cameras.json", rename_second_camera, ["cam1", "giventwice"]),
    ("project/images.csv", duplicate_row(5), ["line 7", "image_id", "duplicate id"]),
    ("project/images.csv", lambda p: put(p, lines_of(p) + [lines_of(p)[3].replace(",", "_copy,", 1)]),
     ["line 50", "second image at time", "first on line 4"]),
    ("project/control_points.csv", duplicate_row(5), ["line 7", "point_id", "duplicate id"]),
    ("project/observations.csv", duplicate_row(5), ["line 7", "measured twice"]),
    ("project/eop.csv", duplicate_row(5), ["line 7", "duplicate id"]),
    ("project/trajectory.csv", duplicate_row(5), ["line 7", "given twice"]),
], ids=["cameras", "images", "exposure", "control_points", "observations", "eop", "trajectory"])
def test_duplicate_ids_are_refused(base, tmp_path, command, rel, mutate, expect):
    run_broken(base, tmp_path, command, rel, mutate, *expect)


def test_duplicate_ids_in_calibration_and_run_folder(base, tmp_path):
    out = run_broken(base, tmp_path, "dg", "calibration.json", rename_second_camera, "cam1", "given twice")
    assert re.search(r"line\s+\d+", out)
    shutil.rmtree(tmp_path / "w")
    run_broken(base, tmp_path, "report", "dg/checkpoints.csv", duplicate_row(2), "line 4", "duplicate id")
    shutil.rmtree(tmp_path / "w")
    run_broken(base, tmp_path, "report", "dg/points.csv", duplicate_row(2), "line 4", "duplicate id")


# ---- calibration.json and cameras.json values ------------------------------------------------------

@pytest.mark.parametrize("mutate, expect", [
    (first_cal(lambda c: c["lever_arm_m"].__setitem__(1, float("nan"))), ["cam1", "lever_arm_m", "finite"]),
    (set_cov(0, 0, -1e-6), ["cam1", "covariance", "negative variance"]),
    (set_cov(0, 1, 5e-7, symmetric=False), ["cam1", "covariance", "not symmetric"]),
    (set_cov(0, 1, 5e-6), ["cam1", "covariance", "not positive semi-definite"]),
    (first_cal(lambda c: c["covariance"].pop()), ["cam1", "covariance", "6 x 6"]),
    (first_cal(lambda c: c["covariance"][5].pop()), ["cam1", "covariance", "6 x 6"]),
    (first_cal(lambda c: c.__setitem__("lever_arm_sigma_m", [0.001, -0.001, 0.001])),
     ["cam1", "lever_arm_sigma_m", "negative"]),
    (first_cal(lambda c: c.__setitem__("body_from_cam_quat_xyzw", [0.0, 0.0, 0.0, 1.0])),
     ["cam1", "body_from_cam_quat_xyzw", "disagree"]),
    (edit_json(lambda d: [d["cameras"].pop(c) for c in ("cam5", "cam6")]), ["cam5", "cam6", "no lever arm"]),
    (edit_json(lambda d: d.__setitem__("cameras", {f"x{k}": v for k, v in enumerate(d["cameras"].values())})),
     ["cam1", "no lever arm"]),
], ids=["nan", "negative-variance", "asymmetric", "not-psd", "5x6", "ragged", "negative-sigma", "quaternion",
        "fewer-cameras", "other-cameras"])
def test_calibration_values_are_refused_by_dg(base, tmp_path, mutate, expect):
    out = run_broken(base, tmp_path, "dg", "calibration.json", mutate, *expect)
    if expect[0] == "cam1" and len(expect) > 2:  # a field of one camera: its line
        assert re.search(r"line\s+\d+", out), out


@pytest.mark.parametrize("command", PROJECT)
@pytest.mark.parametrize("mutate, expect", [
    (replace_text('"params": [', '"params": [NaN, '), ["params"]),  # JSON NaN literal (then one too many)
    (edit_json(lambda d: d["cam3"]["params"].__setitem__(0, float("nan"))), ["cam3", "params", "finite"]),
    (edit_json(lambda d: d["cam3"]["params"].__setitem__(0, -1000.0)), ["cam3", "focal length", "positive"]),
    (edit_json(lambda d: d["cam3"]["params"].__setitem__(2, 1e5)), ["cam3", "principal point", "outside"]),
], ids=["nan-literal", "nan", "negative-focal", "principal-point"])
def test_camera_values_are_refused(base, tmp_path, command, mutate, expect):
    run_broken(base, tmp_path, command, "project/cameras.json", mutate, *expect)


def test_boresight_reports_cameras_left_out_and_dg_refuses_its_calibration(base, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(base, w)
    eop = w / "project" / "eop.csv"
    cam5 = [x for x in lines_of(eop) if "_cam5," in x]
    put(eop, [x for x in lines_of(eop) if "_cam6," not in x and "_cam5," not in x] + cam5[:1])
    r = runner.invoke(app, args("boresight", w))
    assert r.exit_code == 0, r.output
    assert "cam6 left out" in r.output and "no EOPs" in r.output and "cam5 left out" in r.output
    summary = json.loads((w / "out" / "summary.json").read_text())
    assert sorted(summary["cameras_left_out"]) == ["cam5", "cam6"] and "cam6" not in summary["cameras"]
    assert "only 1 of its 8 images" in summary["cameras_left_out"]["cam5"]
    assert "Cameras left out" in (w / "out" / "report.md").read_text()
    r = runner.invoke(app, ["dg", str(w / "project"), "--calibration", str(w / "out" / "calibration.json"),
                            "--out", str(w / "dg2"), "--no-ply"])
    flat = re.sub(r"\s+", "", r.output)
    assert r.exit_code == 2 and "calibration.json" in flat and "cam6(8images)" in flat and "cam5" in flat, r.output


# ---- physically absurd control and check points ----------------------------------------------------

@pytest.mark.parametrize("command", PROJECT)
@pytest.mark.parametrize("value, role, expect", [
    ("1e12", "check", ["not a point these cameras saw", "column 'E'"]),
    ("1e12", "control", ["not a point these cameras saw", "column 'E'"]),
    ("inf", "check", ["not a finite number"]),
], ids=["check-1e12", "control-1e12", "inf"])
def test_absurd_points_are_refused(base, tmp_path, command, value, role, expect):
    mutate = far_point(value, role)
    out = run_broken(base, tmp_path, command, "project/control_points.csv", mutate, *expect)
    assert re.sub(r"\s+", "", f"line {mutate.line}") in re.sub(r"\s+", "", out)


# ---- non-UTF-8 bytes -------------------------------------------------------------------------------

@pytest.mark.parametrize("command, rel, line", [
    ("field-ba", "project/observations.csv", 10), ("boresight", "project/images.csv", 4),
    ("boresight", "project/project.toml", 2), ("dg", "project/field.toml", 3), ("dg", "calibration.json", 5),
    ("dg", "project/cameras.json", 6), ("report", "dg/dg.json", 4), ("report", "dg/checkpoints.csv", 3),
])
def test_non_utf8_bytes_name_file_and_line(base, tmp_path, command, rel, line):
    run_broken(base, tmp_path, command, rel, non_utf8(line - 1), f"line {line}", "not UTF-8")


# ---- broken files: empty, header only, missing columns, wrong field counts, TOML syntax -------------

@pytest.mark.parametrize("command", PROJECT)
@pytest.mark.parametrize("rel, mutate, expect", [
    ("project/cameras.json", lambda p: p.write_text(""), ["not valid JSON"]),
    ("project/images.csv", lambda p: put(p, lines_of(p)[:1]), ["line 1", "0 record(s)"]),
    ("project/observations.csv", lambda p: put(p, lines_of(p)[:1]), ["line 1", "0 record(s)"]),
    ("project/control_points.csv", replace_text(",role", ",kind"), ["line 1", "missing column(s) role"]),
    ("project/trajectory.csv", set_cell("lat", "1.0,2.0"), ["line 4", "fields"]),
    ("project/project.toml", lambda p: p.write_text(p.read_text() + "\n[files\n"), ["line", "not valid TOML"]),
    ("project/field.toml", replace_text("[origin]", "[origin]\nlat = = 3"), ["line", "not valid TOML"]),
    ("project/project.toml", replace_text('images = "images.csv"', "images = 3"), ["line", "files.images"]),
    ("project/field.toml", replace_text("lon = ", "lon = 999.0\nx = "), ["origin.lon", "outside"]),
    ("project/observations.csv", set_cell("x", "-50.0"), ["line 4", "outside image"]),
], ids=["empty-json", "images-header-only", "observations-header-only", "missing-column", "field-count",
        "project-toml-syntax", "field-toml-syntax", "files-type", "longitude", "pixel-outside"])
def test_broken_project_files(base, tmp_path, command, rel, mutate, expect):
    run_broken(base, tmp_path, command, rel, mutate, *expect)


@pytest.mark.parametrize("rel, mutate, expect", [
    ("dg/dg.json", lambda p: p.write_text(""), ["not valid JSON"]),
    ("dg/dg.json", edit_json(lambda d: d.pop("table3")), ["table3"]),
    ("dg/points.csv", replace_text("point_id,", "pid,"), ["line 1", "missing column"]),
    ("dg/checkpoints.csv", set_cell("point_id", "NOWHERE", 2), ["line 3", "not in points.csv"]),
    ("dg/trajectory.csv", set_cell("E", "", 2), ["line 3", "not a number"]),
    ("dg/images.csv", lambda p: p.write_bytes(bytes(range(256))), ["not UTF-8"]),
], ids=["empty-summary", "no-table3", "missing-column", "unknown-check-point", "empty-cell", "binary"])
def test_broken_run_folder_for_report(base, tmp_path, rel, mutate, expect):
    run_broken(base, tmp_path, "report", rel, mutate, *expect)


@pytest.mark.parametrize("text, expect", [
    ('{"cam1": {"c": 1}, "cam1": {"c": 2}}', ["line 1", "given twice"]),
    ('{"cam1": {"c": NaN}}', ["cam1", "missing"]),
    ('[1, 2]', ["non-empty object"]),
], ids=["duplicate", "incomplete", "not-an-object"])
def test_broken_australis_file_for_field_ba(base, tmp_path, text, expect):
    w = tmp_path / "w"
    shutil.copytree(base, w)
    (w / "australis.json").write_text(text)
    r = runner.invoke(app, ["field-ba", str(w / "project"), "--out", str(w / "out"), "--australis",
                            str(w / "australis.json")])
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    for fragment in ("australis.json", *expect):
        assert re.sub(r"\s+", "", fragment) in re.sub(r"\s+", "", r.output), (fragment, r.output)


@pytest.mark.parametrize("command", ["boresight", "dg"])
def test_image_outside_the_trajectory_names_both(base, tmp_path, command):
    w = tmp_path / "w"
    shutil.copytree(base, w)
    images = w / "project" / "images.csv"
    image = lines_of(images)[4].split(",")[0]
    set_cell("time", "1e9", 4)(images)
    r = runner.invoke(app, args(command, w))
    flat = re.sub(r"\s+", "", r.output)
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    assert "trajectory.csv" in flat and f"image'{image}'" in flat and "outsidethetrajectory" in flat, r.output


def test_one_step_says_which_cameras_its_cameras_file_leaves_out(base, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(base, w)
    cams = json.loads((w / "project" / "cameras.json").read_text())
    cams.pop("cam5")
    (w / "cams.json").write_text(json.dumps(cams))
    r = runner.invoke(app, ["boresight", str(w / "project"), "--method", "one-step", "--cameras", str(w / "cams.json"),
                            "--out", str(w / "out")])
    assert r.exit_code == 0, r.output
    assert "cam5 left out" in r.output and "not in cams.json" in re.sub(r"\s+", " ", r.output)
    summary = json.loads((w / "out" / "summary.json").read_text())
    assert list(summary["cameras_left_out"]) == ["cam5"] and "cam5" not in summary["one_step"]["cameras"]
    assert "cam5" not in json.loads((w / "out" / "calibration.json").read_text())["cameras"]
