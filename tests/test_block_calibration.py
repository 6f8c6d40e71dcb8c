"""The calibration as a prior of the block BA (mmsba.block.calibration_prior, `block-ba --refine-calibration`):
the cost's Jacobian, its whitening against calibration.json's covariances (also near gimbal lock and with
cross covariances), and end to end: a wrong calibration held spoils the block, refined it does not."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mmsba.adjust.tangent import calibration_tangent_jacobian, quat_left_plus, quat_plus_jacobian
from mmsba.block.calibration_prior import CalibrationPriorCost, tangent_covariance
from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration, calibration_from_body_from_cam
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.sim.rig import ladybug_rig


def _calibration(rng, cams=("cam1", "cam2", "cam3")) -> SystemCalibration:
    rig = ladybug_rig()
    out, A = {}, rng.normal(size=(6 * len(cams), 6 * len(cams)))
    S = np.diag(np.tile([1e-2] * 3 + [np.radians(0.05)] * 3, len(cams)))
    C = S @ (A @ A.T / (6 * len(cams)) + np.eye(6 * len(cams))) @ S  # correlated, also between cameras
    for k, c in enumerate(cams):
        out[c] = CameraCalibration(rig.body_from_cam[c], C[6 * k:6 * k + 6, 6 * k:6 * k + 6])
    cross = {(a, b): C[6 * i:6 * i + 6, 6 * j:6 * j + 6]
             for i, a in enumerate(cams) for j, b in enumerate(cams) if i < j}
    return SystemCalibration(out, "test", {}, cross), C


def _block(cfb: Rigid3) -> np.ndarray:
    """A cam_from_body pose block [qx, qy, qz, qw, t]."""
    return np.r_[Rotation.from_matrix(cfb.R).as_quat(), cfb.t]


def test_cost_jacobian_matches_differences_along_the_tangent():
    rng = np.random.default_rng(1)
    cal, _ = _calibration(rng)
    ids = list(cal.cameras)
    cfb0 = [cal.cameras[c].body_from_cam.inverse() for c in ids]
    cost = CalibrationPriorCost(cfb0, tangent_covariance(cal, ids))
    # evaluate away from the prior (rotations of ~1°, translations of cm)
    x = []
    for c in cfb0:
        b = _block(c)
        b[:4] = quat_left_plus(b[:4], rng.normal(0, 0.01, 3))
        b[4:] += rng.normal(0, 0.02, 3)
        x.append(b)
    r = np.zeros(6 * len(ids))
    J = [np.zeros(6 * len(ids) * 7) for _ in ids]  # row-major, as pyceres passes them
    cost.Evaluate(x, r, J)
    J = [j.reshape(6 * len(ids), 7) for j in J]
    for k in range(len(ids)):
        Jt = np.hstack([J[k][:, :4] @ quat_plus_jacobian(x[k][:4]), J[k][:, 4:]])
        num = np.zeros_like(Jt)
        for j in range(6):
            rr = []
            for s in (1e-6, -1e-6):
                y = [v.copy() for v in x]
                d = np.zeros(6)
                d[j] = s
                y[k][:4] = quat_left_plus(y[k][:4], d[:3])
                y[k][4:] += d[3:]
                out = np.zeros_like(r)
                cost.Evaluate(y, out, None)
                rr.append(out)
            num[:, j] = (rr[0] - rr[1]) / 2e-6
        np.testing.assert_allclose(Jt, num, atol=1e-5 * np.abs(num).max())


@pytest.mark.parametrize("cams", [("cam1",), ("cam1", "cam2", "cam3")])
def test_prior_is_whitened_against_the_calibration_covariance(cams):
    """Calibrations drawn from calibration.json's covariance (lever arm, OPK; cam1 is 1.6° from gimbal lock)
    give unit-covariance residuals, and the tangent covariance maps back to calibration.json's numbers."""
    rng = np.random.default_rng(2)
    cal, C = _calibration(rng, cams)
    ids = list(cams)
    Ct = tangent_covariance(cal, ids)
    cfb0 = [cal.cameras[c].body_from_cam.inverse() for c in ids]
    for k, c in enumerate(ids):  # back to (lever arm, OPK): the covariance calibration.json gave
        J = calibration_tangent_jacobian(cfb0[k])
        np.testing.assert_allclose(J @ Ct[6 * k:6 * k + 6, 6 * k:6 * k + 6] @ J.T, cal.cameras[c].covariance,
                                   rtol=1e-5, atol=1e-12)
    cost = CalibrationPriorCost(cfb0, Ct)
    L = np.linalg.cholesky(C)
    rs = []
    for _ in range(2000):
        d = L @ rng.normal(size=len(C))
        x = []
        for k, c in enumerate(ids):
            q = np.concatenate(calibration_from_body_from_cam(cal.cameras[c].body_from_cam)) + d[6 * k:6 * k + 6]
            x.append(_block(body_from_cam_from_calibration(q[:3], *q[3:]).inverse()))
        r = np.zeros(6 * len(ids))
        cost.Evaluate(x, r, None)
        rs.append(r)
    cov = np.cov(np.array(rs).T)
    n = 2000
    assert np.all(np.abs(np.diag(cov) - 1) < 5 * np.sqrt(2 / n)), np.diag(cov)
    assert np.all(np.abs(cov - np.diag(np.diag(cov))) < 5 / np.sqrt(n))


def test_a_calibration_without_covariance_cannot_be_a_prior():
    rig = ladybug_rig()
    cal = SystemCalibration({"cam1": CameraCalibration(rig.body_from_cam["cam1"], None)}, "test", {})
    with pytest.raises(ValueError, match="no covariance"):
        tangent_covariance(cal, ["cam1"])


@pytest.mark.slow
def test_a_wrong_calibration_refined_in_the_block(tmp_path):
    """Stand-in calibration 1 cm / 0.1° off (stated): held, the block's check points are far off their sigmas;
    refined (the CLI's --refine-calibration), they are honest, the calibration's sigmas shrink, and the run
    folder carries the refined calibration.json."""
    import json

    from mmsba.block.adjust import BlockOptions
    from mmsba.block.run import run_block_ba
    from mmsba.georef.stand_in import write_stand_in_calibration
    from mmsba.io.calibration import read_calibration
    from mmsba.io.control_points import read_control_points
    from mmsba.sim.scenario import simulate

    _, proj, truth = simulate("survey", 4, tmp_path / "sim", indoor_minutes=2.0, control_spacing_m=50.0,
                              sensors={"imu_grade": "tactical"}, tie_points=True)
    cal = write_stand_in_calibration(truth / "calibration.json", tmp_path / "cal.json", sigma_lever_m=0.01,
                                     sigma_boresight_deg=0.1, seed=4)
    tr = read_control_points(truth / "control_points.csv")
    at = {p: i for i, p in enumerate(tr.ids)}

    def check_nees(res):
        ck = [i for i, r in enumerate(res.point_role) if r == "check"]
        e = np.array([res.point_xyz[i] - tr.xyz[at[res.point_ids[i]]] for i in ck])
        return np.mean([v @ np.linalg.solve(res.point_cov[i], v) for v, i in zip(e, ck, strict=True)]) / 3

    held, _ = run_block_ba(proj, cal, truth / "cameras.json", tmp_path / "held", BlockOptions(max_rounds=8))
    res, summary = run_block_ba(proj, cal, truth / "cameras.json", tmp_path / "out",
                                BlockOptions(refine_calibration=True))
    assert 0.3 < check_nees(res) < 2.0, check_nees(res)
    assert check_nees(held) > 5 * check_nees(res)
    assert 0.9 < res.sigma0 < 1.1 and held.sigma0 > 1.2
    prior, refined = read_calibration(cal), read_calibration(tmp_path / "out" / "calibration.json")
    assert set(refined.cross) and refined.method == "block-ba"
    for c in prior.cameras:
        assert np.all(refined.cameras[c].sigma <= prior.cameras[c].sigma * 1.0001)
    assert np.median([refined.cameras[c].rotation_sigma_cam / prior.cameras[c].rotation_sigma_cam
                      for c in prior.cameras]) < 0.5
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert set(s["calibration"]) == set(prior.cameras)
    assert s["counts"]["variance_components"]["calibration prior"]["rows"] == 6 * len(prior.cameras)
    assert "refined" in (tmp_path / "out" / "summary.md").read_text()
    assert "were held" in (tmp_path / "held" / "summary.md").read_text()
