"""Issue 4 end to end on the simulated calibration mission (defaults): field adjustment of the
calibration images → two-step (Eq. 2/3) and one-step (rig adjustment) lever arm and boresight."""

import numpy as np
import pytest

from mmsba.ba.job import field_ba_job
from mmsba.calibration.run import run_boresight
from mmsba.geometry.rigid import calibration_from_body_from_cam
from mmsba.geometry.rotations import angle_between
from mmsba.io.calibration import read_calibration
from mmsba.sim.scenario import simulate
from tests.test_boresight import ROT_BOUND, rotation_sigma_max


@pytest.mark.slow
def test_field_ba_then_two_step_and_one_step(tmp_path):
    _, project, truth = simulate("calibration", 0, tmp_path / "sim")
    field_ba_job(project, tmp_path / "ba")
    summary = run_boresight(project, tmp_path / "cal", eop_path=tmp_path / "ba" / "eop.csv",
                            cameras_path=tmp_path / "ba" / "cameras.json", method="one-step")
    true = read_calibration(truth / "calibration.json").cameras
    # the simulated project has the smoother's error chain beside trajectory.csv: both methods use it
    assert summary["trajectory_errors"]["source"] == "smoother chain"
    assert summary["one_step"]["trajectory_errors"] == "smoother chain"
    # field-ba wrote the EOPs' joint covariance beside eop.csv: the two-step uses it (no separate principal-point term)
    assert summary["eop_errors"]["between_images"] and not summary["eop_errors"]["principal_point_term"]
    for name in ("calibration_two_step.json", "calibration.json"):
        cal = read_calibration(tmp_path / "cal" / name)
        assert set(cal.cameras) == set(true)  # every camera, the up-looking one included
        # the cameras share the trajectory's height error: their lever arms are correlated, and say so
        a, b = cal.cameras["cam1"].sigma[2], cal.cameras["cam4"].sigma[2]
        assert cal.cross_covariance("cam1", "cam4")[2, 2] / (a * b) > 0.9
        for cid, c in cal.cameras.items():
            t = true[cid].body_from_cam
            dl = c.lever_arm - t.t
            d_opk = calibration_from_body_from_cam(c.body_from_cam)[1] - calibration_from_body_from_cam(t)[1]
            z = np.concatenate([dl, (d_opk + np.pi) % (2 * np.pi) - np.pi]) / c.sigma
            assert np.all(np.abs(dl) < 0.02), (name, cid, dl)
            # 72 normalized errors over both methods: 4 sigma keeps a correct estimator's false alarms < 0.5 %
            assert np.all(np.abs(z) < 4), (name, cid, z)
            # boresight: the filter-made POS attitude (heading sigma ~0.02 deg, the same error at every
            # exposure of this mostly static mission) and the principal point (~0.01 deg) bound both methods
            ang, s_rot = angle_between(c.body_from_cam.R, t.R), rotation_sigma_max(c)
            assert np.degrees(s_rot) < 0.03 and ang < ROT_BOUND * s_rot, (name, cid, np.degrees([ang, s_rot]))
