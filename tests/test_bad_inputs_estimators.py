"""Estimator-level nonsense (issue 9): degenerate or implausible inputs to field-ba, boresight, dg and
report exit non-zero with a message naming the file, field or camera, and leave no result that looks
complete; legitimate edge cases (no check points) exit 0 and say so instead of printing NaN.

Tiny simulated projects: the first exposures of the calibration mission, an open-sky survey."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.georef.stand_in import write_stand_in_calibration
from mmsba.io.calibration import read_calibration, write_calibration
from mmsba.io.cameras import read_cameras, write_cameras
from mmsba.io.control_points import ControlPoints
from mmsba.io.eop import EOPTable, write_eop
from mmsba.io.images import Images, Observations, read_observations
from mmsba.io.project import save_project
from mmsba.sim.scenario import SimOptions, run_simulation, simulate

runner = CliRunner()
EOP_SIGMA = np.array([0.005, 0.005, 0.005] + [np.radians(0.01)] * 3)


def run(*args):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exception  # no traceback
    return r


def squeezed(text: str) -> str:
    """Text without whitespace: rich wraps long lines anywhere, paths included."""
    return "".join(str(text).split())


def strict_json(path):
    """Parse as real JSON: NaN / Infinity are not JSON."""
    def refuse(c):
        raise AssertionError(f"{path}: non-JSON constant {c}")

    return json.loads(path.read_text(), parse_constant=refuse)


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def cal_sim():
    return run_simulation(SimOptions("calibration", seed=2))


def first_exposures(sim, n):
    """The simulated calibration project cut to its first ``n`` exposures (6 images each) and the ids."""
    p = sim.project
    t = np.unique(p.images.time)[:n]
    keep = np.isin(p.images.time, t)
    ids = [i for i, k in zip(p.images.ids, keep, strict=True) if k]
    images = Images(ids, [c for c, k in zip(p.images.camera_ids, keep, strict=True) if k], p.images.time[keep])
    obs = p.observations.subset(np.isin(p.observations.image_ids, ids))
    tr = p.trajectory  # the POS samples of those minutes only (reading 70,000 lines takes seconds)
    m = (tr.time > t[0] - 20) & (tr.time < t[-1] + 20)
    traj = replace(tr, time=tr.time[m], lat_deg=tr.lat_deg[m], lon_deg=tr.lon_deg[m], h=tr.h[m], rpy=tr.rpy[m],
                   sigma_enu=tr.sigma_enu[m], sigma_rpy=tr.sigma_rpy[m])
    return replace(p, images=images, observations=obs, trajectory=traj), keep


def save(project, folder, **changes):
    return save_project(folder, replace(project, **changes))


@pytest.fixture(scope="module")
def tiny(cal_sim):
    """4 exposures, 24 images: enough for the guards, which act before any adjustment."""
    return first_exposures(cal_sim, 4)[0]


@pytest.fixture(scope="module")
def calib(cal_sim, tmp_path_factory):
    """16 exposures with the true EOPs plus noise of their stated sigmas (what a field adjustment gives)."""
    base = tmp_path_factory.mktemp("calib")
    proj, keep = first_exposures(cal_sim, 16)
    true = [p for p, k in zip(cal_sim.true_world_from_cam, keep, strict=True) if k]
    eop = EOPTable.from_poses(proj.images.ids, true)
    rng = np.random.default_rng(5)
    eop.center += rng.normal(0, EOP_SIGMA[:3], eop.center.shape)
    eop.opk += rng.normal(0, EOP_SIGMA[3:], eop.opk.shape)
    eop.sigma = np.tile(EOP_SIGMA, (len(eop), 1))
    return save_project(base / "project", proj), eop


def write_eop_variant(eop, path, fn):
    e = EOPTable(list(eop.image_ids), eop.center.copy(), eop.opk.copy(), eop.sigma.copy())
    fn(e)
    write_eop(path, e)
    return path


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    base = tmp_path_factory.mktemp("survey")
    sim, proj, truth = simulate("survey", 3, base / "sim", indoor_minutes=0.0)
    cal = write_stand_in_calibration(truth / "calibration.json", base / "calibration.json", seed=1)
    r = run("dg", proj, "--calibration", cal, "--cameras", truth / "cameras.json", "--out", base / "dg", "--no-ply")
    assert r.exit_code == 0, r.output
    return sim, proj, truth, cal, base / "dg"


def assert_refused(r, code, *names, out=None, results=("dg.json", "summary.json", "calibration.json", "report.json")):
    assert r.exit_code == code, r.output
    text = squeezed(r.output)
    for n in names:
        assert squeezed(n) in text, (n, r.output)
    if out is not None:
        left = [f for f in results if (out / f).exists()]
        assert not left, left


# ------------------------------------------------------------------ JSON: no NaN, ever
def test_write_json_refuses_nan_and_names_the_key(tmp_path):
    from mmsba.io.atomic import finite_or_none, json_setting, write_json

    with pytest.raises(ValueError, match=r"a\.b\[1\]"):
        write_json(tmp_path / "x.json", {"a": {"b": [1.0, np.float64("nan")]}})
    assert not (tmp_path / "x.json").exists()
    with pytest.raises(ValueError, match="inf"):
        write_json(tmp_path / "x.json", {"a": np.array([np.inf])})
    write_json(tmp_path / "x.json", {"a": finite_or_none(float("nan")), "tau": json_setting(math.inf)})
    assert strict_json(tmp_path / "x.json") == {"a": None, "tau": "inf"}


# ------------------------------------------------------------------ field-ba
def test_field_ba_intrinsics_that_orient_no_image(tiny, tmp_path):
    cams = {c: replace(m, params=np.r_[10.0, 10.0, m.params[2:]]) for c, m in tiny.cameras.items()}
    proj = save(tiny, tmp_path / "p", cameras=cams)
    r = run("field-ba", proj, "--out", tmp_path / "out")
    assert_refused(r, 1, "no image could be oriented", "cameras.json", "RANSAC", out=tmp_path / "out")


def test_field_ba_one_control_point(tiny, tmp_path):
    cp = tiny.control_points
    first = cp.role.index("control")
    keep = [i for i, r in enumerate(cp.role) if r != "control" or i == first]
    one = ControlPoints([cp.ids[i] for i in keep], cp.xyz[keep], cp.sigma[keep], [cp.role[i] for i in keep])
    proj = save(tiny, tmp_path / "p", control_points=one)
    r = run("field-ba", proj, "--out", tmp_path / "out")
    assert_refused(r, 1, "1 control point(s)", "control_points.csv", "(< 4)", out=tmp_path / "out")


def test_field_ba_no_control_point_measured(tiny, tmp_path):
    """Every surveyed point a check point: no datum, refused before the resection with the file named."""
    cp = tiny.control_points
    none = ControlPoints(list(cp.ids), cp.xyz, cp.sigma, ["check"] * len(cp.ids))
    proj = save(tiny, tmp_path / "p", control_points=none)
    r = run("field-ba", proj, "--out", tmp_path / "out")
    assert_refused(r, 1, "0 control point(s)", "control_points.csv", "observations.csv", out=tmp_path / "out")


def test_field_ba_every_image_the_same(tiny, tmp_path):
    """Every image holds the first image's measurements: copies, refused before Ceres."""
    o = tiny.observations
    first = [k for k, i in enumerate(o.image_ids) if i == o.image_ids[0]]
    n = len(tiny.images)
    copied = Observations([i for i in tiny.images.ids for _ in first], [o.point_ids[k] for k in first] * n,
                          np.tile(o.xy[first], (n, 1)), np.tile(o.sigma_px[first], n))
    proj = save(tiny, tmp_path / "p", observations=copied)
    r = run("field-ba", proj, "--out", tmp_path / "out")
    assert_refused(r, 1, "observations.csv", "identical", tiny.images.ids[1], out=tmp_path / "out")


def test_field_ba_points_seen_once_in_a_free_network(tiny, tmp_path):
    o = tiny.observations
    _, first = np.unique(o.point_ids, return_index=True)
    proj = save(tiny, tmp_path / "p", observations=o.subset(np.isin(np.arange(len(o)), first)))
    r = run("field-ba", proj, "--out", tmp_path / "out", "--datum", "free")
    assert_refused(r, 1, "nothing to adjust", "observations.csv", "seen in one image", out=tmp_path / "out")


def test_field_ba_all_measurements_in_one_image(tiny, tmp_path):
    o = tiny.observations
    proj = save(tiny, tmp_path / "p", observations=o.subset(np.array([i == o.image_ids[0] for i in o.image_ids])))
    r = run("field-ba", proj, "--out", tmp_path / "out")
    assert_refused(r, 1, "observations.csv", "only 1 image", o.image_ids[0], out=tmp_path / "out")


def test_field_ba_camera_without_an_oriented_image(tiny, tmp_path):
    """cam3's images keep a single control point each: no resection, so no intrinsics for cam3."""
    o = tiny.observations
    cam_of = dict(zip(tiny.images.ids, tiny.images.camera_ids, strict=True))
    ctrl = {p for p, r in zip(tiny.control_points.ids, tiny.control_points.role, strict=True) if r == "control"}
    seen: set = set()
    keep = []
    for i, p in zip(o.image_ids, o.point_ids, strict=True):
        drop = cam_of[i] == "cam3" and p in ctrl and i in seen
        seen |= {i} if cam_of[i] == "cam3" and p in ctrl else set()
        keep.append(not drop)
    proj = save(tiny, tmp_path / "p", observations=o.subset(np.array(keep)))
    r = run("field-ba", proj, "--out", tmp_path / "out")
    assert_refused(r, 1, "cam3", "without an adjusted image", "control_points.csv", out=tmp_path / "out",
                   results=("summary.json", "cameras.json", "eop.csv"))


def test_singular_normal_equations_name_the_parameters():
    from mmsba.ba.degenerate import DegenerateAdjustmentError, check_blocks, conditioned_inverse

    S = np.diag([4.0, 9.0, 1.0])
    np.testing.assert_allclose(conditioned_inverse(S, ["a", "b", "c"], "t"), np.linalg.inv(S))
    S[2, 2] = S[1, 1]
    S[1, 2] = S[2, 1] = 9.0  # columns b and c identical: rank 2
    with pytest.raises(DegenerateAdjustmentError, match=r"singular.*b \(0\.71\), c \(0\.71\)"):
        conditioned_inverse(S, ["a", "b", "c"], "t")
    with pytest.raises(DegenerateAdjustmentError, match="not determined by any measurement"):
        conditioned_inverse(np.diag([1.0, 0.0]), ["a", "b"], "t")
    d = np.array([0.6, 0.0, 0.8])  # a point all of whose rays run along d: its depth is undetermined
    A = np.stack([np.eye(3), np.eye(3) - np.outer(d, d) + 1e-16 * np.outer(d, d)])
    with pytest.raises(DegenerateAdjustmentError, match="point P2"):
        check_blocks(A, ["point P1", "point P2"], "t")


# ------------------------------------------------------------------ boresight
def test_boresight_honest_eops_pass_the_spread_test(calib, tmp_path):
    proj, eop = calib
    r = run("boresight", proj, "--eop", write_eop_variant(eop, tmp_path / "eop.csv", lambda e: None),
            "--out", tmp_path / "out")
    assert r.exit_code == 0, r.output
    s = strict_json(tmp_path / "out" / "summary.json")
    for c in s["cameras"].values():
        t = c["spread_test"]
        assert 0.7 < t["ratio"] < 1.3 and t["dof"] == 6 * (c["images"] - 1), t


def identical(e):
    e.center[:] = e.center[0]
    e.opk[:] = e.opk[0]


def swapped(e):
    e.opk[:] = e.opk[:, ::-1].copy()


@pytest.mark.parametrize("name,fn,what", [("identical", identical, "lever arm"),
                                          ("swapped", swapped, "worst rotation")])
def test_boresight_refuses_poses_the_images_disagree_on(calib, tmp_path, name, fn, what):
    """Identical poses for every image (lever arms of metres) and swapped omega/kappa (60-100 deg spreads)
    look fine per camera ("0 outliers") but the images disagree thousands of times their sigmas."""
    proj, eop = calib
    path = write_eop_variant(eop, tmp_path / f"eop_{name}.csv", fn)
    r = run("boresight", proj, "--eop", path, "--out", tmp_path / "out")
    assert_refused(r, 1, "implausible calibration", "cam1:", "cam6:", f"eop_{name}.csv", "times more than their sigmas",
                   out=tmp_path / "out")
    assert squeezed(what) in squeezed(r.output)


def test_boresight_empty_eop_file(calib, tmp_path):
    proj, eop = calib
    path = write_eop_variant(eop, tmp_path / "eop.csv", lambda e: None)
    path.write_text(path.read_text().splitlines()[0] + "\n")
    r = run("boresight", proj, "--eop", path, "--out", tmp_path / "out")
    assert_refused(r, 2, "eop.csv", "0 record(s) below the header", out=tmp_path / "out")


def test_one_step_refuses_residuals_far_beyond_their_sigmas():
    from mmsba.calibration.plausibility import ImplausibleCalibrationError, sigma0_verdict

    sigma0_verdict(1.2, 100)
    with pytest.raises(ImplausibleCalibrationError, match=r"45 times their sigmas.*cams\.json"):
        sigma0_verdict(45.0, 100, cameras_file="cams.json")
    with pytest.raises(ImplausibleCalibrationError):
        sigma0_verdict(float("nan"), 100)


def test_one_step_with_intrinsics_that_cannot_be_right(calib, tmp_path):
    proj, eop = calib
    cams = read_cameras(proj / "cameras.json")
    write_cameras(tmp_path / "cameras.json",
                  {c: replace(m, params=np.r_[10.0, 10.0, m.params[2:]]) for c, m in cams.items()})
    r = run("boresight", proj, "--eop", write_eop_variant(eop, tmp_path / "eop.csv", lambda e: None),
            "--method", "one-step", "--cameras", tmp_path / "cameras.json", "--out", tmp_path / "out")
    assert_refused(r, 1, "one-step", str(tmp_path / "cameras.json"), out=tmp_path / "out")


# ------------------------------------------------------------------ dg
def test_dg_nominal_intrinsics_flag_every_point(survey, tmp_path):
    _, proj, _, cal, _ = survey
    n = len(set(read_observations(proj / "observations.csv").point_ids))
    r = run("dg", proj, "--calibration", cal, "--out", tmp_path / "out", "--no-ply")
    assert_refused(r, 1, f"all {n} of {n} points are flagged", "rays meet badly", "cameras.json", "--cameras",
                   out=tmp_path / "out")


def test_dg_lever_arm_of_100_m(survey, tmp_path):
    _, proj, truth, cal, _ = survey
    c = read_calibration(cal)
    from mmsba.geometry.rigid import Rigid3

    far = replace(c, cameras={k: replace(v, body_from_cam=Rigid3(v.body_from_cam.R, np.array([100.0, 0, 0])))
                              for k, v in c.cameras.items()})
    write_calibration(tmp_path / "calibration.json", far)
    r = run("dg", proj, "--calibration", tmp_path / "calibration.json", "--cameras", truth / "cameras.json",
            "--out", tmp_path / "out", "--no-ply")
    assert_refused(r, 1, "points are flagged", str(tmp_path / "calibration.json"), out=tmp_path / "out")


def test_dg_focal_of_10_px(survey, tmp_path):
    """The camera model cannot turn the pixels into rays: named, not 'SVD did not converge'."""
    _, proj, truth, cal, _ = survey
    cams = read_cameras(truth / "cameras.json")
    write_cameras(tmp_path / "cameras.json",
                  {c: replace(m, params=np.r_[10.0, 10.0, m.params[2:]]) for c, m in cams.items()})
    r = run("dg", proj, "--calibration", cal, "--cameras", tmp_path / "cameras.json", "--out", tmp_path / "out",
            "--no-ply")
    assert_refused(r, 1, "give no ray with the intrinsics of camera cam", "cameras.json", out=tmp_path / "out")


def test_dg_points_seen_once(survey, tmp_path):
    sim, _, truth, cal, _ = survey
    o = sim.project.observations
    _, first = np.unique(o.point_ids, return_index=True)
    proj = save(sim.project, tmp_path / "p", observations=o.subset(np.isin(np.arange(len(o)), first)))
    r = run("dg", proj, "--calibration", cal, "--cameras", truth / "cameras.json", "--out", tmp_path / "out")
    assert_refused(r, 1, "single ray", "observations.csv", "--ground-height", out=tmp_path / "out")


def test_dg_without_measurements(survey, tmp_path):
    sim, _, truth, cal, _ = survey
    proj = save(sim.project, tmp_path / "p", observations=sim.project.observations.subset(np.zeros(
        len(sim.project.observations), bool)))
    r = run("dg", proj, "--calibration", cal, "--cameras", truth / "cameras.json", "--out", tmp_path / "out")
    assert_refused(r, 2, "observations.csv", "0 record(s) below the header", out=tmp_path / "out")


@pytest.fixture(scope="module")
def no_checks(survey, tmp_path_factory):
    """A DG run of a project without check points: legitimate, exits 0, writes null (not NaN)."""
    sim, _, truth, cal, _ = survey
    base = tmp_path_factory.mktemp("nocheck")
    cp = sim.project.control_points
    proj = save(sim.project, base / "p", control_points=replace(cp, role=["control"] * len(cp.ids)))
    r = run("dg", proj, "--calibration", cal, "--cameras", truth / "cameras.json", "--out", base / "dg",
            "--no-ply")
    return r, base / "dg"


def test_dg_without_check_points_says_so_and_writes_null(no_checks):
    r, dg = no_checks
    assert r.exit_code == 0, r.output
    assert "nocheckpoints" in squeezed(r.output) and "nan" not in r.output.lower()
    s = strict_json(dg / "dg.json")
    assert s["table3"]["number"] == 0 and s["table3"]["rows"]["RMS"]["3D"] is None
    assert s["nees"]["mean_nees"] is None and s["predicted_rms_3d_m"] is None


# ------------------------------------------------------------------ report
def test_report_without_check_points_says_so(no_checks, tmp_path):
    _, dg = no_checks
    r = run("report", dg, "--out", tmp_path / "rep", "--no-render")
    assert r.exit_code == 0, r.output
    assert "nocheckpoints" in squeezed(r.output)
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "No check points" in md and "nan" not in md.lower()
    assert strict_json(tmp_path / "rep" / "report.json")["measured_rms_3d_m"] is None


def _run_copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_report_refuses_a_header_only_checkpoints_csv(survey, tmp_path):
    dg = _run_copy(survey[4], tmp_path / "dg")
    ck = dg / "checkpoints.csv"
    ck.write_text(ck.read_text().splitlines()[0] + "\n")
    r = run("report", dg, "--out", tmp_path / "rep", "--no-render")
    assert_refused(r, 2, "checkpoints.csv", "0 check point(s)", "dg.json", "not from the same run",
                   out=tmp_path / "rep")


def test_report_refuses_an_edited_checkpoints_csv(survey, tmp_path):
    from mmsba.io.csvtable import read_csv, write_csv

    dg = _run_copy(survey[4], tmp_path / "dg")
    t = read_csv(dg / "checkpoints.csv", ["point_id"])
    cols = dict(t.rows)
    cols["dE"] = [str(float(v) + 1.0) for v in cols["dE"]]
    write_csv(dg / "checkpoints.csv", cols)
    r = run("report", dg, "--out", tmp_path / "rep", "--no-render")
    assert_refused(r, 2, "dg.json", "table3.rows.AVG.E", "checkpoints.csv", out=tmp_path / "rep")


def test_report_of_a_consistent_run_still_works(survey, tmp_path):
    r = run("report", survey[4], "--out", tmp_path / "rep", "--no-render")
    assert r.exit_code == 0, r.output
    j = strict_json(tmp_path / "rep" / "report.json")
    assert j["table3"] == strict_json(survey[4] / "dg.json")["table3"] and j["table3"]["number"] > 10
