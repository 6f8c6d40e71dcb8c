"""Two-step lever-arm/boresight calibration (Eq. 2/3) against the simulator's truth.

The EOPs here are the true ones plus Gaussian noise of stated sigma (what a field adjustment
delivers), so that this stage is tested on its own; the POS trajectory carries the simulator's
time-correlated errors with their stated sigmas.
"""

import numpy as np
import pytest
from scipy.stats import chi2

from mmsba.calibration.report import write_report
from mmsba.calibration.two_step import rotation_covariance, two_step
from mmsba.geometry.rigid import calibration_from_body_from_cam
from mmsba.geometry.rotations import angle_between
from mmsba.io.eop import EOPTable
from mmsba.sim.field import ORIGIN
from mmsba.sim.scenario import SimOptions, run_simulation
from mmsba.trajectory import Trajectory

EOP_SIGMA = np.array([0.005, 0.005, 0.005] + [np.radians(0.01)] * 3)


def noisy_eops(sim, seed):
    rng = np.random.default_rng(1000 + seed)
    eop = EOPTable.from_poses(sim.project.images.ids, sim.true_world_from_cam)
    eop.center += rng.normal(0, EOP_SIGMA[:3], eop.center.shape)
    eop.opk += rng.normal(0, EOP_SIGMA[3:], eop.opk.shape)
    eop.sigma = np.tile(EOP_SIGMA, (len(eop), 1))
    return eop


def rotation_sigma_max(c) -> float:
    """Largest 1-sigma (rad) of the rotation error (camera-frame rotation vector) the calibration states."""
    return float(np.sqrt(np.linalg.eigvalsh(rotation_covariance(c)).max()))


#: a rotation error of stated covariance C has |dtheta|^2 <= lambda_max(C) chi2_3 — at 99.9 %: 4.03 sigma_max
ROT_BOUND = float(np.sqrt(chi2.ppf(0.999, 3)))


def calibrate(seed, **rig):
    sim = run_simulation(SimOptions("calibration", seed=seed, rig=rig))
    eop = noisy_eops(sim, seed)
    cal, res = two_step(eop, sim.project.images, Trajectory(sim.project.trajectory, ORIGIN),
                        chain=sim.project.trajectory_cov)
    return sim, eop, cal, res


def errors(sim, cal):
    """Per camera: (lever error (3,) m, boresight opk error (3,) rad, rotation angle error rad)."""
    out = {}
    for cid, c in cal.cameras.items():
        truth = sim.rig.body_from_cam[cid]
        d_opk = calibration_from_body_from_cam(c.body_from_cam)[1] - calibration_from_body_from_cam(truth)[1]
        out[cid] = (
            c.lever_arm - truth.t,
            (d_opk + np.pi) % (2 * np.pi) - np.pi,
            angle_between(c.body_from_cam.R, truth.R),
        )
    return out


def test_two_step_recovers_truth_within_2cm_and_its_sigmas():
    sim, _, cal, res = calibrate(0)
    assert set(cal.cameras) == {f"cam{k}" for k in range(1, 7)}
    assert cal.meta["trajectory_errors"]["source"] == "smoother chain"
    for cid, (dl, dopk, ang) in errors(sim, cal).items():
        s = cal.cameras[cid].sigma
        assert np.all(np.abs(dl) < 0.02), (cid, dl)
        # the POS comes from the navigation filter: its attitude error on this mostly static mission
        # (heading sigma ~0.02 deg) is nearly constant, so all images share it and it bounds the boresight;
        # the stated rotation sigma says so (the chain's correlation), and the error stays inside it
        s_rot = rotation_sigma_max(cal.cameras[cid])
        assert np.degrees(s_rot) < 0.03, (cid, np.degrees(s_rot))
        assert ang < ROT_BOUND * s_rot, (cid, np.degrees(ang), np.degrees(s_rot))
        assert np.all(np.abs(dl) < 3 * s[:3]) and np.all(np.abs(dopk) < 3 * s[3:]), cid
        assert res[cid].outliers == []
        # Table 2 spread is what the simulated noise explains: POS 2-3 cm per axis, EOP 5 mm
        assert np.all(res[cid].spread_lever_m < 0.05) and np.all(res[cid].spread_lever_m > 0.005)


def test_swapped_lever_arm_and_boresight_recovered_for_every_camera():
    """Known, unusual lever arms and boresight rotations go into the simulator and come back: signs
    and frames right for every camera, the up-looking one included."""
    lever = {"cam1": [1.2, -0.4, -1.5], "cam3": [-0.7, 0.6, -0.3], "cam6": [-0.25, -0.5, -1.8]}
    rot = {"cam1": [0.02, -0.03, 0.05], "cam4": [-0.04, 0.0, 0.03], "cam6": [0.05, 0.04, -0.06]}
    sim, _, cal, _ = calibrate(1, lever_arm=lever, boresight_rotvec=rot)
    for cid, (dl, dopk, ang) in errors(sim, cal).items():
        s = cal.cameras[cid].sigma
        assert np.all(np.abs(dl) < 3 * s[:3]), (cid, dl, s[:3])
        assert np.all(np.abs(dopk) < 3 * s[3:]), (cid, dopk, s[3:])
        assert np.degrees(ang) < 0.05, cid
    np.testing.assert_allclose(cal.cameras["cam6"].lever_arm, lever["cam6"], atol=0.02)
    np.testing.assert_allclose(cal.cameras["cam1"].lever_arm, lever["cam1"], atol=0.02)


@pytest.mark.slow
def test_stated_sigmas_match_errors_over_seeds():
    """Mean squared normalized error per component over 8 seeds: inside the chi-square 99.8 % band
    (the cameras of one seed share the POS errors, so 8 seeds count as 8 samples, not 48). With the
    30 s / 60 s Gauss–Markov assumption instead of the smoother's chain the boresight NEES was 2.2, 4.3,
    2.4 (omega, phi, kappa): the filter's attitude errors hardly change over the mission."""
    z = []
    for seed in range(8):
        sim, _, cal, _ = calibrate(10 + seed)
        for cid, (dl, dopk, _) in errors(sim, cal).items():
            z.append(np.concatenate([dl, dopk]) / cal.cameras[cid].sigma)
    nees = np.mean(np.square(z), axis=0)
    lo, hi = chi2.ppf([0.001, 0.999], 8) / 8
    assert np.all((nees > lo) & (nees < hi)), nees


def test_outlier_image_is_reported_and_left_out(tmp_path):
    sim = run_simulation(SimOptions("calibration", seed=2))
    eop = noisy_eops(sim, 2)
    bad = eop.image_ids.index("cal0005_cam3")
    eop.opk[bad] += np.radians([0.3, -0.2, 0.1])
    cal, res = two_step(eop, sim.project.images, Trajectory(sim.project.trajectory, ORIGIN))
    assert [i for i, _ in res["cam3"].outliers] == ["cal0005_cam3"]
    assert res["cam3"].n_images == res["cam2"].n_images - 1
    # without the error chain: the Gauss-Markov fallback, and the report says so
    assert cal.meta["trajectory_errors"] == {"source": "gauss-markov", "tau_pos_s": 30.0, "tau_att_s": 60.0,
                                             "exposures": 96}
    summary = write_report(tmp_path, res, distance_m=20.0, trajectory_errors=cal.meta["trajectory_errors"])
    md = (tmp_path / "report.md").read_text()
    assert "assumed Gauss–Markov correlation (tau 30.0 s position" in md
    assert summary["trajectory_errors"]["source"] == "gauss-markov"
    assert "| STD | Lever-Arm X (m)" in md and "cal0005_cam3" in md
    assert summary["cameras"]["cam3"]["outliers"][0]["image_id"] == "cal0005_cam3"
    assert (tmp_path / "per_image.csv").read_text().count("outlier") == 1


def test_needs_precision_of_inputs():
    sim = run_simulation(SimOptions("calibration", seed=3))
    eop = noisy_eops(sim, 3)
    eop.sigma = None
    with pytest.raises(ValueError, match="no sigmas"):
        two_step(eop, sim.project.images, Trajectory(sim.project.trajectory, ORIGIN))


def test_principal_point_term_read_with_fixed_focal(tmp_path):
    """camera_precision.json of a field adjustment that held the focal length fixed."""
    import json

    from mmsba.calibration.run import _principal_point_common
    from mmsba.calibration.two_step import principal_point_rotation_cov

    d = {"cam1": {"parameters": {"cx": {"value": 1224.0, "sigma": 0.3}, "cy": {"value": 1024.0, "sigma": 0.2}},
                  "fixed": {"fx": 1275.0, "fy": 1276.0}, "correlation_order": ["cx", "cy"],
                  "correlation": [[1.0, 0.5], [0.5, 1.0]]}}
    (tmp_path / "camera_precision.json").write_text(json.dumps(d))
    got = _principal_point_common(tmp_path / "camera_precision.json")["cam1"]
    want = principal_point_rotation_cov(1275.0, 1276.0, [[0.09, 0.03], [0.03, 0.04]])
    np.testing.assert_allclose(got, want)
    assert got[0, 0] == pytest.approx((0.2 / 1276.0) ** 2) and got[1, 1] == pytest.approx((0.3 / 1275.0) ** 2)
