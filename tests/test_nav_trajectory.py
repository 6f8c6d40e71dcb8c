"""The survey's trajectory comes from the navigation filter: raw files in the project, the trajectory
and its error chain reproducible by `mmsba nav`, DG using the chain (and saying so), and the chain
against the truth of a short simulated outage.

Small missions (a 1-minute indoor loop, exposures every 4 s) keep these tests to seconds."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.georef.intersect import IntersectOptions
from mmsba.georef.run import DGOptions, georeference, run_dg
from mmsba.georef.stand_in import stand_in_calibration
from mmsba.io.calibration import CameraCalibration, SystemCalibration, write_calibration
from mmsba.io.project import load_project
from mmsba.io.trajectory import read_trajectory
from mmsba.io.trajectory_cov import read_trajectory_cov
from mmsba.nav.config import NavConfig
from mmsba.nav.pipeline import navigate_files
from mmsba.sim.field import ORIGIN
from mmsba.sim.scenario import simulate

SMALL = dict(indoor_minutes=1.0, exposure_interval_s=4.0)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("nav-survey")
    sim, proj, truth = simulate("survey", 3, out, **SMALL)
    return sim, proj, truth


def truth_calibration(sim) -> SystemCalibration:
    return SystemCalibration({c: CameraCalibration(p) for c, p in sim.rig.body_from_cam.items()}, "truth")


def test_project_holds_raw_files_and_mmsba_nav_reproduces_its_trajectory(small, tmp_path):
    sim, proj, truth = small
    p = load_project(proj)
    for key, name in (("imu", "imu.csv"), ("gnss", "gnss.pos"), ("nav_config", "nav.toml"),
                      ("trajectory_cov", "trajectory_cov.npz")):
        assert p.meta["files"][key] == name and (proj / name).is_file()
    assert p.trajectory_cov is not None and p.exposure_time_sigma_s == pytest.approx(0.002)
    cfg = NavConfig.from_toml(p.file("nav_config"))
    assert cfg.zupt is False and cfg.nhc is False and cfg.time_scale == "gps_seconds"  # the paper's baseline
    # what `mmsba nav` makes of the project's raw files is the project's trajectory (to rounding)
    s = navigate_files(p.file("imu"), p.file("gnss"), cfg, tmp_path / "trajectory.csv",
                       chain_rate_hz=0.2, chain_times=p.images.time)
    a, b = read_trajectory(tmp_path / "trajectory.csv"), p.trajectory
    np.testing.assert_array_equal(a.time, b.time)
    for f in ("lat_deg", "lon_deg", "h", "rpy", "sigma_enu", "sigma_rpy"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=1e-12, atol=1e-12)
    again = read_trajectory_cov(s["trajectory_cov"])
    np.testing.assert_array_equal(again.t, p.trajectory_cov.t)
    np.testing.assert_allclose(again.P, p.trajectory_cov.P, rtol=1e-9, atol=1e-20)
    np.testing.assert_allclose(again.B, p.trajectory_cov.B, rtol=1e-9, atol=1e-12)
    # the degraded entrance: float fixes before and after the outage, stated in gnss.pos
    q = np.array([int(line.split()[5]) for line in (proj / "gnss.pos").read_text().splitlines()
                  if not line.startswith("%")])
    assert 30 <= np.sum(q == 2) <= 42 and set(q) == {1, 2}
    # trigger jitter: recorded exposure times differ from the true ones by ~2 ms
    true_t = np.unique(sim.mission.exposure_times)
    d = np.unique(p.images.time) - true_t
    assert 0.001 < d.std() < 0.004 and np.abs(d).max() < 0.01


def test_chain_sigmas_agree_with_trajectory_csv(small):
    sim, proj, _ = small
    p = load_project(proj)
    from mmsba.georef.poses import image_poses
    from mmsba.trajectory import Trajectory

    traj = Trajectory(p.trajectory, ORIGIN)
    poses = image_poses(p.images, traj, truth_calibration(sim), p.trajectory_cov)
    csv_sigma = traj.interpolate(poses.exposure_time).sigma
    # the same smoother covariances, up to the (local vs mapping-frame) axes, the exposure's offset
    # from its epoch (<= 5 ms) and the csv's linear interpolation of sigmas
    np.testing.assert_allclose(poses.traj_sigma, csv_sigma, rtol=1e-2, atol=1e-9)
    # position-attitude correlation is carried, and exposures correlate
    C = poses.traj_cov.reshape(len(poses.exposure_time), 6, -1, 6)
    k = len(poses.exposure_time) // 2
    rho = C[k, :, k, :] / np.outer(poses.traj_sigma[k], poses.traj_sigma[k])
    assert np.abs(rho[:3, 3:]).max() > 0.1
    assert 0.2 < C[k, 0, k + 1, 0] / (poses.traj_sigma[k, 0] * poses.traj_sigma[k + 1, 0]) <= 1.0


def test_dg_uses_the_chain_and_says_so(small, tmp_path):
    sim, proj, truth = small
    cal = stand_in_calibration(truth_calibration(sim), 0.01, 0.02, seed=3)
    write_calibration(tmp_path / "calibration.json", cal)
    r = run_dg(proj, tmp_path / "calibration.json", tmp_path / "dg", truth / "cameras.json",
               DGOptions(IntersectOptions(), write_ply=False))
    tc = json.loads((tmp_path / "dg" / "dg.json").read_text())["trajectory_correlation"]
    assert tc["source"] == "smoother chain" and tc["tau_pos_s"] is None and tc["exposure_time_sigma_s"] == 0.002
    # another trajectory without a sidecar: the tau fallback, recorded
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "trajectory.csv").write_bytes((proj / "trajectory.csv").read_bytes())
    r2 = run_dg(proj, tmp_path / "calibration.json", tmp_path / "dg2", truth / "cameras.json",
                DGOptions(IntersectOptions(), write_ply=False), trajectory_path=tmp_path / "other" / "trajectory.csv")
    tc2 = r2.summary["trajectory_correlation"]
    assert tc2["source"] == "gauss-markov" and tc2["tau_pos_s"] == 30.0
    assert r2.summary["trajectory"].endswith("other/trajectory.csv")
    # same trajectory, other correlation model: same points, different covariances
    np.testing.assert_allclose(r.points.xyz, r2.points.xyz, atol=1e-9, equal_nan=True)
    assert not np.allclose(r.points.cov, r2.points.cov, equal_nan=True)
    # a chain that belongs to another trajectory is refused
    from dataclasses import replace

    p = load_project(proj)
    shifted = replace(p.trajectory_cov, r_ecef=p.trajectory_cov.r_ecef + 1.0)
    with pytest.raises(ValueError, match="does not belong"):
        georeference(replace(p, trajectory_cov=shifted), cal, sim.rig.cameras)


@pytest.mark.slow
def test_cli_simulate_grade_and_error_model_and_dg_trajectory(tmp_path):
    runner = CliRunner()
    out = tmp_path / "sim"
    r = runner.invoke(app, ["simulate", "--scenario", "survey", "--indoor-minutes", "0.5", "--exposure-interval",
                            "6", "--pos-source", "error-model", "--out", str(out)])
    assert r.exit_code == 0, r.output
    files = (out / "project" / "project.toml").read_text()
    assert "imu.csv" not in files and "trajectory_cov" not in files and not (out / "project/imu.csv").exists()
    r = runner.invoke(app, ["simulate", "--scenario", "survey", "--indoor-minutes", "0.5", "--exposure-interval",
                            "6", "--imu-grade", "tactical", "--out", str(tmp_path / "tac")])
    assert r.exit_code == 0, r.output
    assert 'imu_grade = "tactical"' in (tmp_path / "tac/project/nav.toml").read_text()
    r = runner.invoke(app, ["simulate", "--scenario", "survey", "--imu-grade", "ring-laser", "--out",
                            str(tmp_path / "bad")])
    assert r.exit_code != 0 and "unknown IMU grade" in r.output
    cal = str(tmp_path / "tac/truth/calibration.json")
    r = runner.invoke(app, ["dg", str(tmp_path / "tac/project"), "--calibration", cal, "--out", str(tmp_path / "dg"),
                            "--no-ply"])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "dg/dg.json").read_text())["trajectory_correlation"]["source"] == "smoother chain"
    # --trajectory: the error-model project's trajectory (no sidecar) on the same route: tau fallback
    r = runner.invoke(app, ["dg", str(tmp_path / "tac/project"), "--calibration", cal, "--out", str(tmp_path / "dg2"),
                            "--no-ply", "--trajectory", str(out / "project/trajectory.csv")])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "dg2/dg.json").read_text())
    assert s["trajectory_correlation"]["source"] == "gauss-markov" and s["trajectory"].endswith("trajectory.csv")


def test_simulated_trajectory_is_the_filters_not_the_error_model(small):
    sim, proj, truth = small
    tab = read_trajectory(proj / "trajectory.csv")
    err = sim.pos_errors
    assert len(err) == len(tab) and "navigation" in json.loads((truth / "scenario.json").read_text())
    # open sky at the start: centimetres; in the 1-minute outage: larger, and the stated sigmas grow too
    (o0, o1), = sim.mission.outages
    inside = (tab.time > o0) & (tab.time < o1)
    assert np.abs(err[~inside, :3]).max() < 0.3
    assert tab.sigma_enu[inside].max() > 3 * np.median(tab.sigma_enu[~inside])
