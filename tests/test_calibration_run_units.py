"""`mmsba boresight` (mmsba.calibration.run) on a small simulated calibration mission (one round, three
headings, POS from the error model: under a second to simulate) with EOPs drawn from their stated
covariance: the run folder of both methods, cameras left out and why, the principal-point term from
camera_precision.json, and the refusals. Fast enough for the mutation run (benchmarks/mutation.py)."""

import json

import numpy as np
import pytest

from mmsba.calibration.run import run_boresight
from mmsba.geometry.rigid import calibration_from_body_from_cam
from mmsba.io.calibration import read_calibration
from mmsba.io.eop import EOPTable, write_eop
from mmsba.io.errors import InputError
from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation

SIG = np.array([0.004, 0.005, 0.003] + list(np.radians([0.01, 0.012, 0.008])))


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    sim = run_simulation(SimOptions("calibration", 0, pos_source="error-model", exact_cameras=True,
                                    mission_options={"rounds": 1, "headings_deg": (0.0, 120.0, 240.0)}))
    root = tmp_path_factory.mktemp("cal")
    project_dir, _ = write_simulation(sim, root / "sim")
    rng = np.random.default_rng(1)
    eop = EOPTable.from_poses(sim.project.images.ids, sim.true_world_from_cam)
    eop.center += rng.normal(0, SIG[:3], eop.center.shape)
    eop.opk += rng.normal(0, SIG[3:], eop.opk.shape)
    eop.sigma = np.tile(SIG, (len(eop), 1))
    path = root / "eop.csv"
    write_eop(path, eop)
    return sim, project_dir, eop, path, root


def _errors_in_sigmas(sim, cal_path) -> np.ndarray:
    cal = read_calibration(cal_path)
    z = []
    for c, k in cal.cameras.items():
        l1, o1 = calibration_from_body_from_cam(k.body_from_cam)
        l0, o0 = calibration_from_body_from_cam(sim.rig.body_from_cam[c])
        z.append(np.r_[l1 - l0, (o1 - o0 + np.pi) % (2 * np.pi) - np.pi] / k.sigma)
    return np.array(z)


def test_two_step_run_folder(mission):
    sim, project_dir, eop, path, root = mission
    out = root / "two"
    logged = []
    s = run_boresight(project_dir, out, eop_path=path, distance_m=12.0, log=logged.append)
    for f in ("calibration.json", "report.md", "summary.json", "per_image.csv", "run.json"):
        assert (out / f).is_file()
    assert not (out / "cameras.json").exists()
    assert s["distance_m"] == 12.0 and set(s["cameras"]) == set(sim.rig.body_from_cam)
    z = _errors_in_sigmas(sim, out / "calibration.json")
    assert np.abs(z).max() < 5.0
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "boresight" and run["options"]["method"] == "two-step"
    assert run["options"]["project"] == str(project_dir) and run["options"]["pose"] == "prior"
    assert run["options"]["time_offset"] == "off" and run["options"]["cameras"] == "None"
    assert run["options"]["distance_m"] == 12.0 and run["options"]["eop"] == str(path)
    assert s["eop_errors"]["source"] == "per-image sigmas (eop.csv, no correlations)"
    assert s["trajectory_errors"]["source"] in ("gauss-markov", "smoother chain")
    assert all(w.startswith("warning: spread test failed: ") for w in logged)
    # options pass through to the two-step
    s2 = run_boresight(project_dir, root / "tau", eop_path=path, tau_pos_s=5.0, tau_att_s=9.0,
                       use_trajectory_chain=False)
    assert s2["trajectory_errors"] == {"source": "gauss-markov", "tau_pos_s": 5.0, "tau_att_s": 9.0,
                                       "exposures": s2["trajectory_errors"]["exposures"]}


def test_one_step_run_folder(mission):
    sim, project_dir, eop, path, root = mission
    out = root / "one"
    s = run_boresight(project_dir, out, eop_path=path, method="one-step")
    for f in ("calibration.json", "calibration_two_step.json", "cameras.json", "report.md", "summary.json"):
        assert (out / f).is_file()
    assert read_calibration(out / "calibration.json").method == "one-step"
    assert read_calibration(out / "calibration_two_step.json").method == "two-step"
    assert s["one_step"]["sigma0"] == pytest.approx(1.0, abs=0.2)
    assert np.abs(_errors_in_sigmas(sim, out / "calibration.json")).max() < 5.0
    assert json.loads((out / "run.json").read_text())["options"]["method"] == "one-step"
    # intrinsics from another cameras.json that lacks one camera: it is left out of the rig adjustment, with why
    from mmsba.io.cameras import read_cameras, write_cameras

    cams = read_cameras(out / "cameras.json")
    gone = sorted(cams)[0]
    del cams[gone]
    other = root / "other_cameras.json"
    write_cameras(other, cams)
    s2 = run_boresight(project_dir, root / "one_b", eop_path=path, method="one-step", cameras_path=other)
    assert s2["cameras_left_out"] == {gone: "not in other_cameras.json: no intrinsics for the rig adjustment (its "
                                            "two-step result is in calibration_two_step.json)"}
    assert gone not in read_calibration(root / "one_b" / "calibration.json").cameras
    assert gone in read_calibration(root / "one_b" / "calibration_two_step.json").cameras
    assert json.loads((root / "one_b" / "run.json").read_text())["options"]["cameras"] == str(other)


def test_cameras_left_out_and_the_principal_point_term(mission, tmp_path):
    sim, project_dir, eop, path, root = mission
    cam_of = dict(zip(sim.project.images.ids, sim.project.images.camera_ids, strict=True))
    cams = sorted(set(cam_of.values()))
    n = {c: list(cam_of.values()).count(c) for c in cams}
    keep = [k for k, i in enumerate(eop.image_ids) if cam_of[i] != cams[0]]
    one_of_b = [k for k, i in enumerate(eop.image_ids) if cam_of[i] == cams[1]]
    keep = [k for k in keep if cam_of[eop.image_ids[k]] != cams[1]] + one_of_b[:1]
    part = tmp_path / "eop.csv"
    write_eop(part, eop.subset(sorted(keep)))
    (tmp_path / "camera_precision.json").write_text(json.dumps({
        cams[2]: {"parameters": {"cx": {"value": 1200.0, "sigma": 0.8}, "cy": {"value": 1000.0, "sigma": 1.2},
                                 "fx": {"value": 1270.0, "sigma": 1.0}, "fy": {"value": 1271.0, "sigma": 1.0}},
                  "correlation_order": ["cx", "cy"], "correlation": [[1.0, 0.3], [0.3, 1.0]]}}))
    s = run_boresight(project_dir, tmp_path / "out", eop_path=part)
    assert s["cameras_left_out"] == {
        cams[0]: f"no EOPs in eop.csv for any of its {n[cams[0]]} images (the field adjustment oriented none)",
        cams[1]: f"only 1 of its {n[cams[1]]} images has an EOP in eop.csv; the two-step mean needs 2"}
    assert set(s["cameras"]) == set(cams[2:])
    assert s["eop_errors"]["principal_point_term"] is True
    ref = run_boresight(project_dir, tmp_path / "ref", eop_path=path)
    from mmsba.calibration.two_step import principal_point_rotation_cov

    extra = principal_point_rotation_cov(1270.0, 1271.0, np.array([[0.64, 0.3 * 0.96], [0.3 * 0.96, 1.44]]))
    grow = np.array(s["cameras"][cams[2]]["boresight_sigma_cam_deg"]) ** 2 - np.array(
        ref["cameras"][cams[2]]["boresight_sigma_cam_deg"]) ** 2
    np.testing.assert_allclose(np.radians(np.sqrt(np.maximum(grow, 0)))[:2] ** 2, np.diag(extra)[:2], rtol=0.05)
    pp = {"cx": {"sigma": 1.0}, "cy": {"sigma": 1.0}}
    (tmp_path / "camera_precision.json").write_text(json.dumps({cams[2]: {"parameters": pp}}))
    with pytest.raises(InputError, match=f"camera '{cams[2]}': no readable cx, cy sigmas"):
        run_boresight(project_dir, tmp_path / "bad", eop_path=part)
    pp = {"cx": {"sigma": -1.0}, "cy": {"sigma": 1.0}, "f": {"value": 1270.0}}
    (tmp_path / "camera_precision.json").write_text(json.dumps({cams[2]: {"parameters": pp}}))
    with pytest.raises(InputError, match=f"camera '{cams[2]}': cx/cy sigmas -1.0, 1.0, correlation 0.0 or focal "
                                         "length 1270.0, 1270.0 out of range"):
        run_boresight(project_dir, tmp_path / "bad", eop_path=part)
    assert not (tmp_path / "bad").exists()


def test_refusals(mission, tmp_path):
    sim, project_dir, eop, path, root = mission
    with pytest.raises(ValueError, match="unknown method 'three-step'"):
        run_boresight(project_dir, tmp_path / "a", eop_path=path, method="three-step")
    with pytest.raises(ValueError, match="estimated by the one-step method only"):
        run_boresight(project_dir, tmp_path / "b", eop_path=path, time_offset="auto")
    import shutil

    bare = tmp_path / "bare"
    shutil.copytree(project_dir, bare)
    toml = (bare / "project.toml").read_text()
    (bare / "project.toml").write_text("\n".join(line for line in toml.splitlines()
                                                 if not line.startswith("trajectory")))
    with pytest.raises(InputError, match="the project names no trajectory file") as e:
        run_boresight(bare, tmp_path / "c", eop_path=path)
    assert "project.toml" in str(e.value) and "files.trajectory" in str(e.value)
    stranger = EOPTable.from_poses(["nope"] + list(eop.image_ids[1:3]), [eop.world_from_cam(i) for i in range(3)])
    stranger.sigma = np.tile(SIG, (3, 1))
    write_eop(tmp_path / "s.csv", stranger)
    with pytest.raises(InputError, match="1 EOP image.s. not in images.csv, e.g. 'nope'"):
        run_boresight(project_dir, tmp_path / "d", eop_path=tmp_path / "s.csv")
    single = eop.subset([0])
    write_eop(tmp_path / "one.csv", single)
    with pytest.raises(InputError, match="no camera has 2 images with EOPs: nothing to calibrate"):
        run_boresight(project_dir, tmp_path / "e", eop_path=tmp_path / "one.csv")
    for d in "abcde":
        assert not (tmp_path / d).exists()  # nothing half-written
