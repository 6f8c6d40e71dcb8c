"""One-step rig adjustment: body_from_cam of every camera as unknowns of a bundle adjustment whose
exposure poses are the INS/GNSS trajectory (Gauss–Markov-correlated priors) and whose datum is the
weighted control."""

import json

import numpy as np
import pytest

from mmsba.calibration.one_step import OneStepOptions, one_step
from mmsba.calibration.run import run_boresight
from mmsba.geometry.rigid import Rigid3, calibration_from_body_from_cam
from mmsba.geometry.rotations import angle_between, exp_so3
from mmsba.io.calibration import read_calibration
from mmsba.io.eop import write_eop
from mmsba.io.project import save_project
from mmsba.sim.field import ORIGIN
from mmsba.sim.scenario import SimOptions, run_simulation
from mmsba.trajectory import Trajectory
from tests.test_boresight import noisy_eops


@pytest.fixture(scope="module")
def sim():
    return run_simulation(SimOptions("calibration", seed=0, exact_cameras=True))


def start_values(sim):
    """Deliberately wrong start: 5 cm and 0.5 deg off."""
    rot = exp_so3(np.radians([0.5, -0.3, 0.2]))
    return {c: Rigid3(rot @ b.R, b.t + 0.05) for c, b in sim.rig.body_from_cam.items()}


@pytest.mark.xfail(strict=True, reason="filter-made POS vs the assumed 30 s / 60 s correlation: see "
                   "tests/test_boresight.py FILTER_POS")
def test_one_step_recovers_truth(sim):
    p = sim.project
    r = one_step(
        p.cameras,
        p.images,
        p.observations,
        p.sigma_px(),
        p.control_points,
        Trajectory(p.trajectory, ORIGIN),
        start_values(sim),
    )
    # sigma0 of a correctly weighted adjustment: 1 within a few 1/sqrt(2 dof)
    assert abs(r.sigma0 - 1) < 0.05
    assert r.counts["measurements_used"] + r.counts["measurements_not_control"] == len(p.observations)
    for cid, c in r.calibration.cameras.items():
        truth = sim.rig.body_from_cam[cid]
        dl = c.lever_arm - truth.t
        d_opk = calibration_from_body_from_cam(c.body_from_cam)[1] - calibration_from_body_from_cam(truth)[1]
        # boresight bounded by the filter-made POS heading (sigma ~0.024 deg here), see test_boresight
        assert np.all(np.abs(dl) < 0.02) and np.degrees(angle_between(c.body_from_cam.R, truth.R)) < 0.05, cid
        assert np.all(np.abs(dl) < 3 * c.sigma[:3]) and np.all(np.abs(d_opk) < 3 * c.sigma[3:]), cid


def test_fixed_poses(sim):
    """Poses held fixed: with the true trajectory the adjustment fits (sigma0 ~ 1) and recovers the rig to
    millimetres; with the erroneous POS trajectory held fixed its errors show up as misfit (sigma0 > 1)."""
    p = sim.project
    args = (p.cameras, p.images, p.observations, p.sigma_px(), p.control_points)
    true = one_step(*args, Trajectory(sim.true_trajectory, ORIGIN), start_values(sim), OneStepOptions(pose="fixed"))
    assert abs(true.sigma0 - 1) < 0.05
    for cid, c in true.calibration.cameras.items():
        dl = c.lever_arm - sim.rig.body_from_cam[cid].t
        # 36 normalized errors in all: 4 sigma keeps the false-alarm rate of a correct estimator below 0.3 %
        assert np.all(np.abs(dl) < 4 * c.sigma[:3]) and np.all(np.abs(dl) < 0.005), (cid, dl)
    pos = one_step(*args, Trajectory(p.trajectory, ORIGIN), start_values(sim), OneStepOptions(pose="fixed"))
    assert pos.sigma0 > 1.2


def test_boresight_command_one_step_sets_methods_side_by_side(sim, tmp_path):
    project = save_project(tmp_path / "project", sim.project)
    write_eop(project / "eop.csv", noisy_eops(sim, 0))
    summary = run_boresight(project, tmp_path / "out", eop_path=project / "eop.csv", method="one-step")
    md = (tmp_path / "out" / "report.md").read_text()
    assert "One-step rig adjustment beside the two-step result" in md and "| cam6 | one-step |" in md
    cal = read_calibration(tmp_path / "out" / "calibration.json")
    assert cal.method == "one-step" and set(cal.cameras) == set(sim.rig.body_from_cam)
    assert read_calibration(tmp_path / "out" / "calibration_two_step.json").method == "two-step"
    assert abs(summary["one_step"]["sigma0"] - 1) < 0.05
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["options"]["method"] == "one-step"
