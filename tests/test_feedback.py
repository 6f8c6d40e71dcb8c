"""The GNSS-outage workflow with control-point feedback, end to end on a short simulated survey:
nav (pure INS, ZUPT + NHC) → DG; resection → nav with pose updates → DG; the report. And the control
thinning of the density sweep."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.io.control_points import ControlPoints
from mmsba.io.trajectory import read_trajectory
from mmsba.pipelines.feedback import parse_spacings, thin_control
from mmsba.sim.field import ORIGIN


def _groups(xs):
    ids, xyz, role = [], [], []
    for g, x in enumerate(xs):
        for k in range(4):
            ids.append(f"C{g}_{k}")
            xyz.append([x + 0.7 * k, 6.0, 1.0 + 0.5 * k])
            role.append("control")
    ids.append("K1")
    xyz.append([3.0, 6.0, 2.0])
    role.append("check")
    xyz = np.array(xyz)
    return ControlPoints(ids, xyz, np.full(xyz.shape, 0.02), role)


def test_thin_control_keeps_whole_groups_at_the_spacing():
    pts = _groups(np.arange(0.0, 101.0, 10.0))  # a group every 10 m
    for spacing, expect in ((10.0, 11), (20.0, 6), (50.0, 3), (0.0, 11)):
        t = thin_control(pts, spacing)
        kept = [i for i, r in zip(t.ids, t.role, strict=True) if r == "control"]
        groups = sorted({i.split("_")[0] for i in kept})
        assert len(groups) == expect, spacing
        assert len(kept) == 4 * len(groups)  # whole groups only
        assert t.role[-1] == "check"  # other roles untouched
        x = sorted({pts.xyz[pts.ids.index(g + "_0"), 0] for g in groups})
        if spacing > 0:
            assert np.min(np.diff(x)) >= 0.9 * spacing


def test_parse_spacings():
    assert parse_spacings("10, 20,50") == (10.0, 20.0, 50.0) and parse_spacings("") == ()
    with pytest.raises(ValueError, match="--sweep"):
        parse_spacings("10,x")
    with pytest.raises(ValueError, match="> 0"):
        parse_spacings("10,-5")


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    base = tmp_path_factory.mktemp("feedback")
    r = CliRunner().invoke(app, ["simulate", "--scenario", "survey", "--seed", "5", "--indoor-minutes", "2",
                                 "--out", str(base / "sim")])
    assert r.exit_code == 0, r.output
    truth = base / "sim" / "truth"
    r = CliRunner().invoke(app, ["feedback", str(base / "sim" / "project"), "--calibration",
                                 str(truth / "calibration.json"), "--cameras", str(truth / "cameras.json"),
                                 "--sweep", "50", "--out", str(base / "fb")])
    assert r.exit_code == 0, r.output
    return base


@pytest.mark.slow
def test_feedback_chain_writes_every_stage(chain):
    fb = chain / "fb"
    for row in ("without", "zupt-nhc", "with"):
        assert (fb / row / "dg.json").is_file() and (fb / row / "points.csv").is_file()
        assert (fb / f"nav-{row}" / "trajectory.csv").is_file()
    assert (fb / "trajectory.csv").is_file() and (fb / "trajectory_cov.npz").is_file()
    assert (fb / "resection" / "poses.csv").is_file()
    for name in ("feedback.html", "feedback.md", "feedback.json", "error_along_route.png", "density_sweep.png"):
        assert (fb / "report" / name).is_file(), name
    s = json.loads((fb / "feedback.json").read_text())
    scen = json.loads((chain / "sim" / "truth" / "scenario.json").read_text())
    # the outage read back from the GNSS file is the simulated one (to the 1 Hz solution spacing)
    assert len(s["gnss_outages"]) == 1
    assert np.allclose(s["gnss_outages"][0], scen["gnss_outages"][0], atol=1.5)
    nw = s["nav"]["with"]
    assert nw["pose_updates_given"] == s["resection"]["counts"]["resected"] > 10
    assert nw["pose_updates"] + nw["pose_updates_rejected"] + nw["pose_updates_outside_imu"] == nw["pose_updates_given"]
    assert nw["pose_updates_rejected"] == len(nw["pose_rejected"]) <= 0.05 * nw["pose_updates_given"]
    assert s["nav"]["without"]["zupt_updates"] == 0 and s["nav"]["zupt-nhc"]["zupt_updates"] > 0
    assert len(s["sweep"]) == 1 and s["sweep"][0]["pose_updates"] < s["resection"]["counts"]["resected"]


@pytest.mark.slow
def test_feedback_corrects_the_trajectory_in_the_outage(chain):
    """The corrected trajectory is closer to the truth inside the outage than pure INS smoothing, and
    its errors stay within what its sigmas allow (per axis |e| < 4.5 sigma over the outage epochs)."""
    truth = read_trajectory(chain / "sim" / "truth" / "trajectory.csv")
    scen = json.loads((chain / "sim" / "truth" / "scenario.json").read_text())
    t0, t1 = scen["gnss_outages"][0]
    frame = ORIGIN
    err = {}
    for row in ("without", "with"):
        est = read_trajectory(chain / "fb" / f"nav-{row}" / "trajectory.csv")
        m = (est.time >= t0) & (est.time <= t1)
        e_enu = frame.enu_from_geodetic(est.lat_deg[m], est.lon_deg[m], est.h[m]) - \
            frame.enu_from_geodetic(np.interp(est.time[m], truth.time, truth.lat_deg),
                                    np.interp(est.time[m], truth.time, truth.lon_deg),
                                    np.interp(est.time[m], truth.time, truth.h))
        err[row] = (e_enu, est.sigma_enu[m])
    e_with, s_with = err["with"]
    e_wo, _ = err["without"]
    assert np.max(np.linalg.norm(e_with[:, :2], axis=1)) < 0.5 * np.max(np.linalg.norm(e_wo[:, :2], axis=1))
    assert np.all(np.abs(e_with) < 4.5 * s_with)
    s = json.loads((chain / "fb" / "feedback.json").read_text())
    assert s["rows"]["with"]["table3"]["rows"]["RMS"]["3D"] < s["rows"]["without"]["table3"]["rows"]["RMS"]["3D"]


def test_feedback_needs_raw_navigation_files(tmp_path):
    from mmsba.sim.scenario import simulate

    _, proj, truth = simulate("survey", 1, tmp_path / "s", indoor_minutes=0.0, pos_source="error-model")
    r = CliRunner().invoke(app, ["feedback", str(proj), "--calibration", str(truth / "calibration.json"),
                                 "--out", str(tmp_path / "fb")])
    assert r.exit_code != 0
    assert "project.toml" in r.output and "imu" in r.output
    assert not (Path(tmp_path / "fb") / "feedback.json").exists()


@pytest.mark.slow
def test_navigation_made_beforehand_is_taken_only_when_inputs_and_config_match(chain, tmp_path):
    """navigate_baselines → run_feedback(navigated=…): the rows without feedback are copied (same bytes
    as navigating again), and a folder made with another configuration is not taken."""
    from dataclasses import replace

    from mmsba.io.project import load_project
    from mmsba.pipelines.feedback import (
        _baseline_configs,
        _reuse_navigation,
        navigate_baselines,
        raw_nav_files,
    )

    proj = chain / "sim" / "project"
    made = navigate_baselines(proj, tmp_path / "navs", ("without",))
    project = load_project(proj)
    imu, gnss = raw_nav_files(project)
    cfg = _baseline_configs(project)["without"]
    s = _reuse_navigation(made, "without", imu, gnss, cfg, tmp_path / "copy")
    assert s is not None and s["navigated_in"] == str(made / "nav-without")
    assert s["trajectory"] == str(tmp_path / "copy" / "trajectory.csv")
    fb = chain / "fb" / "nav-without" / "trajectory.csv"  # navigated inside run_feedback
    assert (tmp_path / "copy" / "trajectory.csv").read_bytes() == fb.read_bytes()
    other = replace(cfg, zupt=True)
    assert _reuse_navigation(made, "without", imu, gnss, other, tmp_path / "copy2") is None
    assert _reuse_navigation(made, "without", gnss, gnss, cfg, tmp_path / "copy3") is None
    assert _reuse_navigation(made, "zupt-nhc", imu, gnss, cfg, tmp_path / "copy4") is None  # not made


def test_sparse_control_leaves_no_exposure_with_more_than_two_points():
    """Greedy sparse network: no exposure (images at one time) sees more than 2 kept control points, a point is
    dropped only when keeping it would break that, check points untouched."""
    from mmsba.io.control_points import Field
    from mmsba.io.images import Images, Observations
    from mmsba.io.project import Project
    from mmsba.pipelines.feedback import sparse_control

    rng = np.random.default_rng(2)
    pts = _groups(np.arange(0.0, 61.0, 10.0))  # 7 groups of 4 + a check point
    img_ids, cams, times, o_img, o_pt = [], [], [], [], []
    for e, x in enumerate(np.arange(-5.0, 66.0, 2.0)):  # exposures every 2 m, two cameras, seeing 6 m around
        for c in ("c0", "c1"):
            iid = f"E{e}_{c}"
            img_ids.append(iid)
            cams.append(c)
            times.append(100.0 + e)
            for i, p in enumerate(pts.ids):
                if abs(pts.xyz[i, 0] - x) < 6.0 and rng.uniform() < 0.8:
                    o_img.append(iid)
                    o_pt.append(p)
    obs = Observations(o_img, o_pt, np.zeros((len(o_img), 2)), np.full(len(o_img), np.nan))
    project = Project("t", Field("f", ORIGIN), pts, {}, Images(img_ids, cams, np.array(times)), obs)
    sp = sparse_control(project)
    kept = {p for p, r in zip(sp.ids, sp.role, strict=True) if r == "control"}
    assert sp.role[-1] == "check" and len(kept) >= 5
    per_exposure: dict[float, set] = {}
    for im, p in zip(o_img, o_pt, strict=True):
        if p in kept:
            per_exposure.setdefault(times[img_ids.index(im)], set()).add(p)
    assert max(len(v) for v in per_exposure.values()) == 2
    # maximal: every dropped point would push some exposure that sees it above 2
    for p in set(pts.ids[:-1]) - kept:
        seen = {times[img_ids.index(im)] for im, q in zip(o_img, o_pt, strict=True) if q == p}
        assert any(len(per_exposure.get(t, set())) >= 2 for t in seen), p


def test_cli_tight_options_are_checked(tmp_path):
    r = CliRunner().invoke(app, ["feedback", str(tmp_path), "--calibration", str(tmp_path / "c.json"),
                                 "--mode", "snug", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--mode" in r.output
    f = tmp_path / "x.csv"
    f.write_text("a\n")
    r = CliRunner().invoke(app, ["nav", "--imu", str(f), "--gnss", str(f), "--image-updates", str(f),
                                 "--out", str(tmp_path / "t.csv")])
    assert r.exit_code == 2 and "--calibration" in r.output


@pytest.mark.slow
def test_feedback_tight_mode_writes_the_same_folders(tmp_path):
    """``mmsba feedback --mode tight`` on a 1-min outage: the loose mode's run folders and report, the image
    updates counted, and the sparse network (no exposure with more than 2 control points) in the sweep."""
    r = CliRunner().invoke(app, ["simulate", "--scenario", "survey", "--seed", "2", "--indoor-minutes", "1",
                                 "--imu-grade", "tactical", "--out", str(tmp_path / "sim")])
    assert r.exit_code == 0, r.output
    truth = tmp_path / "sim" / "truth"
    r = CliRunner().invoke(app, ["feedback", str(tmp_path / "sim" / "project"), "--calibration",
                                 str(truth / "calibration.json"), "--cameras", str(truth / "cameras.json"),
                                 "--mode", "tight", "--baselines", "without", "--sweep", "sparse",
                                 "--out", str(tmp_path / "fb")])
    assert r.exit_code == 0, r.output
    fb = tmp_path / "fb"
    for row in ("without", "with"):
        assert (fb / row / "points.csv").is_file() and (fb / f"nav-{row}" / "trajectory.csv").is_file()
    assert (fb / "trajectory_cov.npz").is_file() and (fb / "report" / "feedback.html").is_file()
    s = json.loads((fb / "feedback.json").read_text())
    assert s["mode"] == "tight" and s["image_updates"]["applied"] > 0.99 * s["image_updates"]["measurements"]
    (sparse,) = s["sweep"]
    assert sparse["network"] == "sparse" and sparse["image_updates"]["max_control_points_per_exposure"] <= 2
    nav = json.loads((fb / "nav-with" / "trajectory.json").read_text())
    assert nav["image_updates"] == s["image_updates"]["applied"] and "image_rejected" in nav
    c = s["image_updates"]
    assert c["exposures_relinearised"] == len(nav["image_refits"]) >= c["exposures_reacquired"]
    assert c["exposures_rejected"] == len(nav["image_refits_failed"])
