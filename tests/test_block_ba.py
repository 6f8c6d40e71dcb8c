"""Block bundle adjustment (mmsba.block) end to end on a short simulated outage survey with natural tie
points: check points against the truth with their stated covariances, tie-point blunders, the corrected
trajectory between exposures, the run folder."""

import json

import numpy as np
import pytest

from mmsba.block.adjust import BlockOptions
from mmsba.block.run import run_block_ba
from mmsba.io.control_points import read_control_points
from mmsba.io.csvtable import read_csv
from mmsba.io.trajectory import read_trajectory
from mmsba.sim.scenario import simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("block")
    _, proj, truth = simulate("survey", 4, tmp / "sim", indoor_minutes=2.0, control_spacing_m=50.0,
                              sensors={"imu_grade": "tactical"}, tie_points=True)
    res, summary = run_block_ba(proj, truth / "calibration.json", truth / "cameras.json", tmp / "out",
                                BlockOptions())
    return res, summary, proj, truth, tmp / "out"


def test_check_points_agree_with_the_truth_within_their_covariance(block):
    res, _, _, truth, _ = block
    tr = read_control_points(truth / "control_points.csv")
    at = {p: i for i, p in enumerate(tr.ids)}
    ck = [i for i, r in enumerate(res.point_role) if r == "check"]
    assert len(ck) >= 15
    e = np.array([res.point_xyz[i] - tr.xyz[at[res.point_ids[i]]] for i in ck])
    nees = np.array([v @ np.linalg.solve(res.point_cov[i], v) for v, i in zip(e, ck, strict=True)])
    # points of one block share their errors: a loose band around 3 for the mean, and no 3D error beyond the
    # 99.9 % chi-square quantile (16.3) by more than a few points
    assert 0.3 < nees.mean() / 3 < 2.0, nees.mean() / 3
    assert (nees > 16.3).sum() <= max(1, len(nees) // 20)
    assert 0.8 < res.sigma0 < 1.2
    C = res.joint_point_covariance([res.point_ids[i] for i in ck])
    for k, i in enumerate(ck):  # its diagonal blocks are the per-point covariances
        np.testing.assert_allclose(C[3 * k:3 * k + 3, 3 * k:3 * k + 3], res.point_cov[i], rtol=1e-8, atol=1e-14)
    assert np.linalg.eigvalsh(C).min() > 0


def test_tie_point_blunders_are_found(block):
    res, _, _, truth, _ = block
    bl = read_csv(truth / "blunders.csv", ["image_id", "point_id", "dx", "dy"])
    big = {(a, b) for a, b, x, y in zip(bl.rows["image_id"], bl.rows["point_id"], bl.number("dx"), bl.number("dy"),
                                         strict=True) if b.startswith("T") and np.hypot(x, y) >= 10.0}
    found = {(f["image_id"], f["point_id"]) for f in res.flagged}
    assert len(big) >= 20
    assert len(big & found) >= 0.9 * len(big)


def test_corrected_trajectory_is_honest_between_exposures(block):
    _, _, proj, truth, out = block
    cor = read_trajectory(out / "trajectory.csv")
    err = read_csv(truth / "pos_errors.csv", ["time", "dE", "dN"])
    nav = read_trajectory(proj / "trajectory.csv")
    np.testing.assert_allclose(cor.time, err.number("time"))
    from mmsba.sim.field import ORIGIN

    d_nav = ORIGIN.enu_from_geodetic(nav.lat_deg, nav.lon_deg, nav.h)
    d_cor = ORIGIN.enu_from_geodetic(cor.lat_deg, cor.lon_deg, cor.h)
    e = np.column_stack([err.number("dE"), err.number("dN")]) - (d_nav - d_cor)[:, :2]  # corrected − truth
    scen = json.loads((truth / "scenario.json").read_text())
    (o0, o1), = scen["gnss_outages"]
    ex = np.unique(read_csv(proj / "images.csv", ["image_id", "camera_id", "time"]).number("time"))
    between = (cor.time > o0) & (cor.time < o1) & (np.min(np.abs(cor.time[:, None] - ex[None]), axis=1) > 0.5)
    inside = np.all(np.abs(e[between]) <= 2 * cor.sigma_enu[between, :2], axis=1)
    assert between.sum() > 100
    assert 0.8 <= inside.mean() <= 1.0, inside.mean()
    raw = np.all(np.abs(np.column_stack([err.number("dE"), err.number("dN")])[between])
                 <= 2 * nav.sigma_enu[between, :2], axis=1)
    assert np.sqrt(np.mean(e[between] ** 2)) < 0.5 * np.sqrt(np.mean((d_nav - d_cor)[between, :2] ** 2)) or raw.all()


def test_run_folder(block):
    _, summary, _, _, out = block
    for f in ("run.json", "summary.json", "summary.md", "points.csv", "check_points.csv", "flagged.csv",
              "exposure_poses.csv", "trajectory.csv"):
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["table3"]["number"] == summary["table3"]["number"] > 0
    j = s["check_points_joint"]
    assert j["dof"] == 3 * s["table3"]["number"] and j["interval"][0] < 1 < j["interval"][1]
    assert "joint covariance" in (out / "summary.md").read_text()


def test_single_control_points_at_corners_without_resection(tmp_path):
    """One loop indoors with 4 single control points at its corners: no exposure sees 3, so nothing is
    resected; the start follows the control passes through the error chain, and the block converges."""
    _, proj, truth = simulate("survey", 5, tmp_path / "sim", indoor_minutes=4.0, sensors={"imu_grade": "tactical"},
                              tie_points=True, mission_options={"control_layout": "indoor-corners"})
    res, _ = run_block_ba(proj, truth / "calibration.json", truth / "cameras.json", tmp_path / "out",
                          BlockOptions())
    assert res.counts["exposures_resected_for_start"] == 0
    assert res.counts["control_passes_for_start"] >= 3
    assert res.counts["loop_closure_rays_deferred"] > 0
    assert 0.9 < res.sigma0 < 1.1
    tr = read_control_points(truth / "control_points.csv")
    at = {p: i for i, p in enumerate(tr.ids)}
    ck = [i for i, r in enumerate(res.point_role) if r == "check"]
    e = np.array([res.point_xyz[i] - tr.xyz[at[res.point_ids[i]]] for i in ck])
    nees = np.array([v @ np.linalg.solve(res.point_cov[i], v) for v, i in zip(e, ck, strict=True)]) / 3
    assert len(ck) >= 20 and np.sqrt(np.mean(np.sum(e**2, 1))) < 0.05
    assert 0.3 < nees.mean() < 2.0, nees.mean()
    # a start far from the solution also converges, but only after rounds of flagging good rays (measured
    # without the chain start: 23 rounds, 1314 flagged; with it 4 and 171)
    n_blunders = len(read_csv(truth / "blunders.csv", ["image_id", "point_id"]).rows["point_id"])
    assert res.rounds <= 8 and len(res.flagged) <= 2 * n_blunders, (res.rounds, len(res.flagged), n_blunders)
