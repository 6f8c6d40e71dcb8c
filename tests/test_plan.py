"""Mission planning (mmsba.plan): mission.toml errors, the noise-free prediction against the covariance
the pipeline states on noisy data of the same mission, and `mmsba plan` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mmsba.io.errors import InputError
from mmsba.plan.mission import MissionSpec, read_mission, station_ring

SMALL = "[mission]\nrounds = 1\nstation_count = 4\nheadings_deg = [0, 180]\n"


def _expect(tmp_path, text: str, key: str, words: str) -> None:
    p = tmp_path / "m.toml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        read_mission(p)
    assert str(p) in str(e.value) and e.value.column == key and words in str(e.value), str(e.value)
    if e.value.line is not None:
        assert text.splitlines()[e.value.line - 1].lstrip().startswith(key.split(".")[-1])


def test_mission_toml_reads_and_refuses_bad_values(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(SMALL + "[pos]\nimu_grade = \"tactical\"\n[survey]\natt_sigma_deg = [0.01, 0.01, 0.05]\n")
    s = read_mission(p)
    assert s.rounds == 1 and len(s.stations) == 4 and s.imu_grade == "tactical"
    np.testing.assert_allclose(np.degrees(s.headings_rad), [0, 180])
    np.testing.assert_allclose(np.degrees(s.survey_att_sigma_rad), [0.01, 0.01, 0.05])
    (tmp_path / "empty.toml").write_text("")
    d = read_mission(tmp_path / "empty.toml")
    assert d.rounds == MissionSpec().rounds and len(d.stations) == 8
    assert len(station_ring(6)) == 6
    _expect(tmp_path, "[mission]\nrounds = 0\n", "mission.rounds", "1..50")
    _expect(tmp_path, "[mission]\nround = 2\n", "mission.round", "unknown key")
    _expect(tmp_path, "[pos]\nimu_grade = \"consumer\"\n", "pos.imu_grade", "navigation")
    _expect(tmp_path, "[mission]\nstations = [[1, 2]]\n", "mission.stations", "at least 2")
    _expect(tmp_path, "[survey]\npos_sigma_m = [0.1, -1, 0.1]\n", "survey.pos_sigma_m", "positive")
    _expect(tmp_path, "[images]\nnoise_px = \"half\"\n", "images.noise_px", "must be")
    _expect(tmp_path, "[pos]\nmodel = \"stated\"\n", "pos.model", "filter | imu")
    p.write_text("[pos]\nmodel = \"imu\"\n")
    assert read_mission(p).pos_model == "imu" and d.pos_model == "filter"
    with pytest.raises(InputError, match="unknown section"):
        (tmp_path / "m.toml").write_text("[rig]\nx = 1\n")
        read_mission(tmp_path / "m.toml")


@pytest.fixture(scope="module")
def small_prediction(tmp_path_factory):
    from mmsba.plan.predict import predict

    p = tmp_path_factory.mktemp("plan") / "m.toml"
    p.write_text(SMALL)
    spec = read_mission(p)
    return predict(None, spec, p.parent / "work", one_step=True)


def test_noise_free_prediction_matches_the_pipelines_stated_covariance(small_prediction, tmp_path):
    """The planner's covariance is what the two-step states on noisy data of the same mission (same
    geometry, same filter chain), at the a-posteriori variance factor: the noise-free estimates sit at the
    truth, and the stated sigmas of a noisy run agree with the prediction to within the spread of σ0
    (a few %) and the scaling of the variance factor (≥ 1)."""
    from mmsba.plan.predict import _two_step, field_ba_a_priori, plan_sim_options
    from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation

    pred = small_prediction
    assert np.degrees(pred.estimate_error("two-step")) < 1e-3  # noise-free: at the truth (chain interpolation)
    assert np.degrees(pred.estimate_error("one-step")) < 1e-6
    for m in ("two-step", "one-step"):
        for c, k in pred.methods[m].cameras.items():
            assert np.all(np.isfinite(k.covariance)) and np.all(k.rotation_sigma_cam > 0), (m, c)
    # the same mission with noise, through the pipeline (the a-posteriori factor of a noisy run is ≈ 1)
    sim = run_simulation(SimOptions(**plan_sim_options(pred.spec), exact_cameras=True, trigger_jitter_s=0.0))
    write_simulation(sim, tmp_path / "sim")
    field_ba_a_priori(tmp_path / "sim" / "project", tmp_path / "ba")
    *_, cal, _ = _two_step(tmp_path / "sim" / "project", tmp_path / "ba")
    for c, k in cal.cameras.items():
        p = pred.methods["two-step"].cameras[c]
        r_rot = k.rotation_sigma_cam / p.rotation_sigma_cam
        r_lev = k.sigma[:3] / p.sigma[:3]
        # a noisy run's GLS may scale up by its variance factor (never down): ratios in [0.9, 1.6]
        assert np.all((r_rot > 0.9) & (r_rot < 1.6)), (c, r_rot)
        assert np.all((r_lev > 0.9) & (r_lev < 1.6)), (c, r_lev)


def test_plan_pos_model_runs_the_filter_at_the_imus_own_noise():
    """POS model "imu": the plan's filter runs at the grade's ARW, not at the project's tuned one (whose
    isotropic cover of the misalignment's roll/pitch states the heading at 1/0.60 of its actual error:
    benchmarks/plan_nees.py --pos); "filter" (the default) keeps the project's tuning."""
    from dataclasses import replace

    from mmsba.nav.imu import IMU_GRADES
    from mmsba.plan.predict import plan_sim_options

    for grade in ("navigation", "tactical", "mems"):
        o = plan_sim_options(replace(MissionSpec(), imu_grade=grade, pos_model="imu"))
        arw = o["sensors"]["nav"]["imu"]["arw_deg_rth"]
        assert np.radians(arw) / 60.0 == pytest.approx(IMU_GRADES[grade].arw, rel=1e-12)
        assert o["sensors"]["imu_grade"] == grade
        assert "nav" not in plan_sim_options(replace(MissionSpec(), imu_grade=grade, pos_model="filter"))["sensors"]
    assert "nav" not in plan_sim_options(MissionSpec())["sensors"]
    assert "nav" not in plan_sim_options(replace(MissionSpec(), pos_source="error-model", pos_model="imu"))["sensors"]


def test_dg_prediction_parts(small_prediction):
    from mmsba.plan.search import dg_sigma, focal_lengths, survey_pos_sigma
    from mmsba.report.accuracy import predicted_calibration_sigma

    pred = small_prediction
    f = focal_lengths(pred)
    d = [1.0, 1000.0, 2000.0]
    g = dg_sigma(pred, "two-step", d, f)
    calib = predicted_calibration_sigma(pred.methods["two-step"], d)["per_camera"]
    # the survey's POS: the default survey's filter at its GNSS-fixed exposures (1 m/s, 2 ms trigger jitter)
    sp = survey_pos_sigma(pred.spec)
    assert "default survey" in g["pos_from"] and sp["exposures"] > 20
    np.testing.assert_allclose(g["pos_sigma_m"], sp["sigma"][:3])
    assert g["along_track_jitter_m"] == pytest.approx(sp["speed_mps"] * sp["time_sigma_s"])
    for cid, rows in g["per_camera"].items():
        tot = [r["total"] for r in rows]
        assert tot[0] < tot[1] < tot[2]
        for k, r in enumerate(rows):
            parts = np.array([r["calibration"], r["pos_position"], r["pos_attitude"], r["image"]])
            assert r["total"] == pytest.approx(np.sqrt(np.sum(parts**2)))
            # on the optical axis: the calibration part is predicted_calibration_sigma's, the image part
            # D σ_px / f on each of the two axes across the ray
            assert r["calibration"] == pytest.approx(calib[cid][k], rel=1e-9)
            assert r["image"] == pytest.approx(np.sqrt(2.0) * d[k] * pred.spec.noise_px / f[cid], rel=1e-9)
            assert r["pos_position"] == pytest.approx(np.sqrt(np.sum(sp["sigma"][:3] ** 2)
                                                              + g["along_track_jitter_m"] ** 2), rel=1e-9)
        # far beyond the 1 m lever arm (also for the up camera, whose ray heading does not turn) the
        # attitude, boresight and image terms grow linearly with distance
        for part in ("pos_attitude", "calibration", "image"):
            assert rows[2][part] == pytest.approx(2 * rows[1][part], rel=0.02), part


@pytest.mark.slow
def test_plan_cli_with_target_writes_report(tmp_path):
    import subprocess
    import sys

    m = tmp_path / "m.toml"
    m.write_text(SMALL)
    out = tmp_path / "plan"
    r = subprocess.run([sys.executable, "-m", "cli.main", "plan", "--mission", str(m), "--out", str(out),
                        "--boresight-deg", "0.5", "--max-rounds", "2", "--methods", "two-step"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    js = json.loads((out / "plan.json").read_text())
    assert js["search"]["reached"]["two-step"] == 1  # 0.5° is reached at once
    assert js["search"]["factors"]["limiting"] in ("pos", "control", "principal_point", "geometry")
    for name in ("report.md", "report.html", "boresight_sigma.png", "dg_sigma.png", "eop_predicted.csv",
                 "calibration_predicted_two-step.json", "run.json"):
        assert (out / name).is_file(), name
    r = subprocess.run([sys.executable, "-m", "cli.main", "plan", "--mission", str(tmp_path / "none.toml"),
                        "--out", str(tmp_path / "p2")], capture_output=True, text=True)
    assert r.returncode == 2 and "none.toml" in r.stderr


def test_noise_free_simulation_is_the_truth_with_the_stated_sigmas():
    from mmsba.sim.scenario import SimOptions, run_simulation

    spec = MissionSpec(rounds=1, stations=station_ring(3), headings_rad=(0.0,))
    sim = run_simulation(SimOptions(**(spec.sim_options() | {"pos_source": "error-model", "noise_px": 0.7}),
                                    noise_free=True))
    p = sim.project
    assert p.observation_sigma_px == 0.7
    at = {q: i for i, q in enumerate(sim.truth_points.ids)}
    np.testing.assert_allclose(p.control_points.xyz, sim.truth_points.xyz[[at[q] for q in p.control_points.ids]])
    assert np.all(p.control_points.sigma > 0.001)
    np.testing.assert_allclose(np.unique(p.images.time), sim.mission.exposure_times)
    np.testing.assert_allclose(sim.pos_errors, 0.0)
    np.testing.assert_allclose(p.trajectory.rpy, sim.true_trajectory.rpy)
    assert p.trajectory.sigma_enu is not None and np.all(p.trajectory.sigma_enu > 0)
    # image points: the true projections (the measurement noise is 0, the stated sigma is kept)
    cam = {c: m for c, m in sim.rig.cameras.items()}
    img = {i: k for k, i in enumerate(p.images.ids)}
    o = p.observations
    k = 0
    cfw = sim.true_world_from_cam[img[o.image_ids[k]]].inverse()
    xyz = sim.truth_points.xyz[at[o.point_ids[k]]]
    uv = cam[p.images.camera_ids[img[o.image_ids[k]]]].to_pycolmap(1).img_from_cam(cfw.apply(xyz))
    np.testing.assert_allclose(o.xy[k], uv, atol=1e-6)


def test_dg_point_covariance_is_the_forward_models(tmp_path):
    """Eq. (1) with the distance known, X = p + R_wb (lever + D R_bc r), perturbed by draws of each error
    source (POS position, roll/pitch/heading of a level vehicle, lever arm + boresight OPK, pixel noise on an
    off-axis ray) against mmsba.plan.search.dg_point_covariance of that source: the sample variance along
    each principal axis of the predicted covariance, (n-1) s²/σ² ~ χ²(n-1), inside its 99.9 % interval
    (Bonferroni over every part and axis) — about ±8 % in σ² for 4000 draws, against a 20 % change when the
    lever arm is left out of the attitude part at 2 m."""
    from scipy.stats import chi2

    from mmsba.geometry.rigid import body_from_cam_from_calibration
    from mmsba.geometry.rotations import ENU_FROM_NED, rpy_to_matrix
    from mmsba.io.calibration import CameraCalibration
    from mmsba.plan.search import dg_point_covariance

    rng = np.random.default_rng(5)
    lever, opk = np.array([0.33, 0.06, -0.95]), np.radians([88.0, 2.0, -91.0])
    L = np.diag([1e-3, 1.5e-3, 2e-3, *np.radians([0.01, 0.02, 0.015])]) @ (np.eye(6) + 0.3 * rng.normal(size=(6, 6)))
    cal_cov = L @ L.T
    cam = CameraCalibration(body_from_cam_from_calibration(lever, *opk), cal_cov)
    rpy0 = np.array([0.0, 0.0, np.radians(30.0)])
    att_sigma = np.radians([0.02, 0.025, 0.03])
    A = rng.normal(size=(3, 3)) * 4e-3
    pos_cov = A @ A.T + np.diag([1e-5, 1e-5, 2e-5])
    xy0, pix, D = np.array([0.3, -0.2]), 0.5 / 1200.0, 2.0

    def point(dp=np.zeros(3), drpy=np.zeros(3), dcal=np.zeros(6), dxy=np.zeros(2)):
        Rwb = ENU_FROM_NED @ rpy_to_matrix(*(rpy0 + drpy))
        bfc = body_from_cam_from_calibration(lever + dcal[:3], *(opk + dcal[3:]))
        r = np.array([*(xy0 + dxy), 1.0])
        return dp + Rwb @ (bfc.t + D * bfc.R @ (r / np.linalg.norm(r)))

    Rwb0 = ENU_FROM_NED @ rpy_to_matrix(*rpy0)
    P = dg_point_covariance(cam, D, [*xy0, 1.0], pos_cov, np.diag(att_sigma**2), pix, Rwb0)
    X0, n = point(), 4000
    draws = {"pos_position": lambda: point(dp=rng.multivariate_normal(np.zeros(3), pos_cov)),
             "pos_attitude": lambda: point(drpy=rng.normal(0, att_sigma)),
             "calibration": lambda: point(dcal=rng.multivariate_normal(np.zeros(6), cal_cov)),
             "image": lambda: point(dxy=rng.normal(0, pix, 2))}
    checks = []
    for part, draw in draws.items():
        E = np.array([draw() - X0 for _ in range(n)])
        w, V = np.linalg.eigh(P[part])
        for lam, v in zip(w, V.T, strict=True):
            if lam > 1e-6 * w.max():
                checks.append((part, float(np.var(E @ v, ddof=1) / lam)))
            else:  # a direction the source does not move the point along (rank 2: the image noise)
                assert np.std(E @ v) < 1e-3 * np.sqrt(w.max()), part
    lo, hi = chi2.ppf([0.0005 / len(checks), 1 - 0.0005 / len(checks)], n - 1) / (n - 1)
    bad = [(p, round(r, 3)) for p, r in checks if not lo <= r <= hi]
    assert not bad, f"sample / predicted variance outside [{lo:.3f}, {hi:.3f}]: {bad}"
    np.testing.assert_allclose(P["total"], sum(P[k] for k in draws), rtol=1e-12)
