"""One-step rig adjustment: body_from_cam of every camera as unknowns of a bundle adjustment whose
exposure poses are the INS/GNSS trajectory (priors correlated as the smoother's error chain says) and
whose datum is the weighted control."""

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
from tests.test_boresight import ROT_BOUND, noisy_eops, rotation_sigma_max


@pytest.fixture(scope="module")
def sim():
    return run_simulation(SimOptions("calibration", seed=0, exact_cameras=True))


def start_values(sim):
    """Deliberately wrong start: 5 cm and 0.5 deg off."""
    rot = exp_so3(np.radians([0.5, -0.3, 0.2]))
    return {c: Rigid3(rot @ b.R, b.t + 0.05) for c, b in sim.rig.body_from_cam.items()}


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
        chain=p.trajectory_cov,
    )
    # sigma0 of a correctly weighted adjustment: 1 within a few 1/sqrt(2 dof)
    assert abs(r.sigma0 - 1) < 0.05
    assert r.counts["measurements_used"] + r.counts["measurements_not_control"] == len(p.observations)
    assert r.trajectory_errors == "smoother chain"
    for cid, c in r.calibration.cameras.items():
        truth = sim.rig.body_from_cam[cid]
        dl = c.lever_arm - truth.t
        d_opk = calibration_from_body_from_cam(c.body_from_cam)[1] - calibration_from_body_from_cam(truth)[1]
        # boresight bounded by the filter-made POS attitude (heading sigma ~0.02 deg, common to all
        # exposures: the chain's joint prior), see test_boresight
        s_rot = rotation_sigma_max(c)
        assert np.all(np.abs(dl) < 0.02) and np.degrees(s_rot) < 0.03, (cid, dl, np.degrees(s_rot))
        assert angle_between(c.body_from_cam.R, truth.R) < ROT_BOUND * s_rot, cid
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
    # the project has the smoother's error chain (trajectory_cov.npz): both methods used it, and say so
    assert summary["trajectory_errors"]["source"] == summary["one_step"]["trajectory_errors"] == "smoother chain"
    assert "the navigation smoother's error chain" in md and "pose priors: smoother chain" in md
    assert cal.meta["trajectory_errors"]["source"] == "smoother chain"
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["options"]["method"] == "one-step"


def test_joint_pose_prior_whitens_with_the_chain_covariance():
    """The chain's joint prior over all exposures: |r|² = eᵀ C⁻¹ e for pose errors e of a known
    covariance C (strongly correlated, as the filter's attitude errors), analytic Jacobians = finite differences
    in all 7 numbers of each pose block."""
    from mmsba.adjust.residuals import PoseErrorPrior, whitening
    from mmsba.adjust.tangent import body_pose_error
    from mmsba.geometry.rotations import ENU_FROM_NED, matrix_to_quat_xyzw, rpy_to_matrix

    rng = np.random.default_rng(5)
    K = 4
    ins = [(rng.normal(0, 50, 3), np.radians([1.0, -2.0, 30.0 * k]), ENU_FROM_NED) for k in range(K)]
    A = rng.normal(size=(6 * K, 6 * K))
    C = 1e-4 * (A @ A.T / (6 * K) + 0.01 * np.eye(6 * K)) + 1e-4 * np.kron(np.ones((K, K)), np.eye(6))
    cost = PoseErrorPrior(ins, whitening(C, "test"))
    blocks = []
    for pos0, rpy0, M in ins:
        R_wb = exp_so3(rng.normal(0, 0.01, 3)) @ M @ rpy_to_matrix(*rpy0)
        p = pos0 + rng.normal(0, 0.02, 3)
        blocks.append(np.concatenate([matrix_to_quat_xyzw(R_wb.T), -R_wb.T @ p]))
    e = np.concatenate([body_pose_error(b, *i) for b, i in zip(blocks, ins, strict=True)])
    res = np.empty(6 * K)
    jac = [np.empty(6 * K * 7) for _ in range(K)]
    assert cost.Evaluate(blocks, res, jac)
    np.testing.assert_allclose(res @ res, e @ np.linalg.solve(C, e), rtol=1e-8)
    for b in range(K):
        for j in range(7):
            h = np.zeros(7)
            h[j] = 1e-6
            rp, rm = np.empty(6 * K), np.empty(6 * K)
            cost.Evaluate([x + h if k == b else x for k, x in enumerate(blocks)], rp, None)
            cost.Evaluate([x - h if k == b else x for k, x in enumerate(blocks)], rm, None)
            np.testing.assert_allclose(jac[b].reshape(6 * K, 7)[:, j], (rp - rm) / 2e-6, rtol=1e-4, atol=1e-3)
