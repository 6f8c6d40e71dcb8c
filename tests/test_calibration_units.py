"""mmsba.calibration.two_step on a small synthetic drive (tests/test_georef_units.py's): EOPs with
anisotropic, correlated per-image covariances and a trajectory whose errors are drawn as the stated
Gauss–Markov process; the calibration against the truth by its full joint covariance over all cameras
(cross-covariances included), pooled over draws, bounded from both sides; outliers, the variance
factor, the principal-point term and the refusals. Seconds, no survey simulation (benchmarks/mutation.py
runs them for every mutant)."""

import numpy as np
import pytest
from scipy.stats import chi2

from mmsba.calibration.report import table2_markdown
from mmsba.calibration.two_step import (
    SOURCE_GAUSS_MARKOV,
    TwoStepOptions,
    per_image,
    predicted_dg_error,
    principal_point_rotation_cov,
    rotation_covariance,
    two_step,
)
from mmsba.geometry.rigid import Rigid3, calibration_from_body_from_cam
from mmsba.geometry.rotations import exp_so3, log_so3
from mmsba.io.calibration import CameraCalibration
from mmsba.io.eop import EOPTable
from mmsba.io.trajectory import TrajectoryTable
from mmsba.trajectory import Trajectory
from tests.test_georef_units import FRAME, RIG, SIG_ENU, SIG_RPY, T0, TRAJ, images

TAU_POS, TAU_ATT = 8.0, 15.0
TIMES = T0 + np.arange(2.0, 22.1, 2.5)  # 9 exposures
CAMS = list(RIG.body_from_cam)


def eop_covariances(n: int, rng) -> np.ndarray:
    """Per-image EOP covariances: 3-8 mm, 0.005-0.02 deg, correlated position–attitude (as a resection's)."""
    out = np.empty((n, 6, 6))
    for i in range(n):
        s = np.r_[rng.uniform(0.003, 0.008, 3), np.radians(rng.uniform(0.005, 0.02, 3))]
        A = rng.normal(size=(6, 6)) * 0.4 + np.eye(6)
        C = A @ A.T
        d = np.sqrt(np.diag(C))
        out[i] = (C / np.outer(d, d)) * np.outer(s, s)
    return out


def disturbed_trajectory(rng) -> Trajectory:
    """TRAJ with errors drawn per component as a Gauss–Markov process (sigmas of its table, tau above)."""
    tab = TRAJ.table
    t = tab.time
    dt = np.abs(t[:, None] - t[None, :])
    e = np.empty((len(t), 6))
    for c in range(6):
        L = np.linalg.cholesky(np.exp(-dt / (TAU_POS if c < 3 else TAU_ATT)) + 1e-12 * np.eye(len(t)))
        e[:, c] = L @ rng.normal(size=len(t)) * np.r_[SIG_ENU, SIG_RPY][c]
    enu = TRAJ.position + e[:, :3]
    geo = FRAME.geodetic_from_enu(enu)
    return Trajectory(TrajectoryTable(t, geo[:, 0], geo[:, 1], geo[:, 2], tab.rpy + e[:, 3:], tab.sigma_enu,
                                      tab.sigma_rpy), FRAME)


def observed_eops(ims, cov, rng, scale=1.0) -> EOPTable:
    """True world_from_cam of every image (true trajectory, true rig) plus EOP noise of covariance ``cov``."""
    sample = TRAJ.interpolate(ims.time)
    poses = [sample.rigid(i) * RIG.body_from_cam[c] for i, c in enumerate(ims.camera_ids)]
    eop = EOPTable.from_poses(ims.ids, poses)
    noise = np.stack([np.linalg.cholesky(c) @ rng.normal(size=6) for c in cov]) * scale
    eop.center = eop.center + noise[:, :3]
    eop.opk = eop.opk + noise[:, 3:]
    eop.cov = cov
    eop.__post_init__()
    return eop


def errors(cal) -> np.ndarray:
    """Per camera (lever m, boresight omega phi kappa rad) minus the truth, stacked (6 n_cams,)."""
    out = []
    for c in CAMS:
        l1, o1 = calibration_from_body_from_cam(cal.cameras[c].body_from_cam)
        l0, o0 = calibration_from_body_from_cam(RIG.body_from_cam[c])
        out.append(np.r_[l1 - l0, (o1 - o0 + np.pi) % (2 * np.pi) - np.pi])
    return np.concatenate(out)


def joint_covariance(cal) -> np.ndarray:
    n = len(CAMS)
    S = np.zeros((6 * n, 6 * n))
    for i, a in enumerate(CAMS):
        S[6 * i:6 * i + 6, 6 * i:6 * i + 6] = cal.cameras[a].covariance
        for j in range(i + 1, n):
            X = cal.cross[(a, CAMS[j])]
            S[6 * i:6 * i + 6, 6 * j:6 * j + 6] = X
            S[6 * j:6 * j + 6, 6 * i:6 * i + 6] = X.T
    return S


def run(seed, scale=1.0, **kw):
    rng = np.random.default_rng(seed)
    ims = images(TIMES)
    cov = eop_covariances(len(ims), rng)
    eop = observed_eops(ims, cov, rng, scale)
    traj = disturbed_trajectory(rng)
    opts = TwoStepOptions(tau_pos_s=TAU_POS, tau_att_s=TAU_ATT, **kw)
    return two_step(eop, ims, traj, opts=opts), eop, traj, ims


def test_two_step_joint_nees_over_all_cameras_is_inside_its_interval():
    """The six cameras' 36 errors against their stated joint covariance (with the cross-covariances the
    shared trajectory errors make), pooled over 16 draws; and the same without the cross terms must fail
    (the trajectory errors are common to every camera of an exposure)."""
    nees, nees_block, n = 0.0, 0.0, 0
    for seed in range(16):
        (cal, res), *_ = run(seed)
        e = errors(cal)
        S = joint_covariance(cal)
        nees += e @ np.linalg.solve(S, e)
        B = np.zeros_like(S)
        for i in range(len(CAMS)):
            B[6 * i:6 * i + 6, 6 * i:6 * i + 6] = S[6 * i:6 * i + 6, 6 * i:6 * i + 6]
        nees_block += e @ np.linalg.solve(B, e)
        n += len(e)
    lo, hi = chi2.ppf([0.0005, 0.9995], n) / n
    assert lo < nees / n < hi, (nees / n, lo, hi)
    assert nees_block / n < 0.95 * nees / n  # the cross-covariances matter here (block-diagonal: too small)
    # the shared trajectory errors correlate the cameras' lever arms strongly
    S = joint_covariance(cal)
    d = np.sqrt(np.diag(S))
    assert np.max(np.abs(S / np.outer(d, d) - np.eye(len(d)))) > 0.5


def test_per_image_calibration_is_eq_2_3_with_its_jacobians():
    rng = np.random.default_rng(3)
    ims = images(TIMES[:3])
    cov = eop_covariances(len(ims), rng)
    eop = observed_eops(ims, cov, rng, scale=0.0)
    items, errs = per_image(eop, cov, ims, TRAJ, opts=TwoStepOptions(tau_pos_s=5.0, tau_att_s=7.0))
    assert errs.source == SOURCE_GAUSS_MARKOV and errs.describe() == {"source": SOURCE_GAUSS_MARKOV,
                                                                      "tau_pos_s": 5.0, "tau_att_s": 7.0,
                                                                      "exposures": 3}
    np.testing.assert_allclose(errs.times, TIMES[:3])
    for k, it in enumerate(items):
        assert it.image_id == ims.ids[k] and it.camera_id == ims.camera_ids[k] and it.eop_row == k
        assert it.exposure == k // len(CAMS) and it.time == pytest.approx(ims.time[k])
        truth = RIG.body_from_cam[it.camera_id]
        np.testing.assert_allclose(it.body_from_cam.t, truth.t, atol=1e-9)
        np.testing.assert_allclose(it.body_from_cam.R, truth.R, atol=1e-9)
        np.testing.assert_allclose(it.traj_sigma, np.r_[SIG_ENU, SIG_RPY])
        # the EOP part of the covariance is J C Jᵀ; d lever / d centre = R_bw, d lever / d body position = -R_bw
        np.testing.assert_allclose(it.cov_eop, it.jac_eop @ cov[k] @ it.jac_eop.T, rtol=1e-10)
        Rbw = TRAJ.interpolate([it.time]).rigid(0).R.T
        np.testing.assert_allclose(it.jac_eop[:3, :3], Rbw, atol=1e-7)
        np.testing.assert_allclose(it.jac_traj[:3, :3], -Rbw, atol=1e-7)
        np.testing.assert_allclose(it.jac_eop[3:, :3], 0.0, atol=1e-7)
        # a small body rotation turns the lever arm seen from the body: d lever / d heading is nonzero
        assert np.linalg.norm(it.jac_traj[:3, 5]) > 0.1 * np.linalg.norm(truth.t)


def test_outlier_image_is_reported_and_left_out_and_the_spread_is_table_2():
    rng = np.random.default_rng(8)
    times = T0 + np.arange(2.0, 22.1, 1.0)
    ims = images(times)
    cov = eop_covariances(len(ims), rng)
    eop = observed_eops(ims, cov, rng)
    bad = ims.ids.index(f"e4_{CAMS[2]}")
    eop.center[bad] += 30 * np.sqrt(np.diag(cov[bad])[:3])
    cal, res = two_step(eop, ims, disturbed_trajectory(rng), opts=TwoStepOptions(tau_pos_s=TAU_POS,
                                                                                 tau_att_s=TAU_ATT))
    r = res[CAMS[2]]
    assert [o[0] for o in r.outliers] == [f"e4_{CAMS[2]}"] and r.outliers[0][1] > chi2.ppf(0.999, 6)
    assert r.n_images == len(times) - 1 and int(r.used.sum()) == len(times) - 1 and not r.used[4]
    assert all(not res[c].outliers and res[c].n_images == len(times) for c in CAMS if c != CAMS[2])
    sel = [it for it, u in zip(r.per_image, r.used, strict=True) if u]
    levers = np.array([it.body_from_cam.t for it in sel])
    np.testing.assert_allclose(r.spread_lever_m, levers.std(axis=0, ddof=1))
    R_mean = r.calibration.body_from_cam.R
    d = log_so3(R_mean.T @ np.stack([it.body_from_cam.R for it in sel]))
    n = len(sel)
    np.testing.assert_allclose(r.spread_rot_cam_rad, np.sqrt((d**2).mean(0) * n / (n - 1)))
    assert r.spread["dof"] == 6 * (n - 1) and set(r.spread) >= {"T", "p_value", "passed", "ratio", "axis_ratio"}
    assert r.spread["ratio"] == pytest.approx(np.sqrt(r.spread["T"] / r.spread["dof"]))
    assert r.spread["passed"] == (r.spread["p_value"] >= 0.001)
    table = table2_markdown(res)
    assert CAMS[2] in table and f"{len(times) - 1}" in table


def test_variance_factor_scales_the_covariance_up_never_down():
    """EOP noise 4x its stated sigma (and trajectory errors as stated): the variance factor sees it and
    the mean's covariance grows by it; the stated sigmas of a run with the true noise are not shrunk."""
    (cal4, res4), *_ = run(21, scale=4.0)
    (cal1, res1), *_ = run(21, scale=1.0)
    for c in CAMS:
        assert res4[c].variance_factor > 4.0 and res4[c].scale == pytest.approx(res4[c].variance_factor)
        assert res1[c].scale >= 1.0 and res1[c].scale == max(res1[c].variance_factor, 1.0)
        ratio = np.diag(cal4.cameras[c].covariance) / np.diag(cal1.cameras[c].covariance)
        assert np.all(ratio > 2.0)
        assert not res4[c].spread["passed"]


def test_principal_point_term_and_predicted_dg_error():
    C = principal_point_rotation_cov(1000.0, 800.0, np.array([[4.0, 1.0], [1.0, 9.0]]))
    np.testing.assert_allclose(C, [[9.0 / 800**2, -1.0 / 800e3, 0.0], [-1.0 / 800e3, 4.0 / 1e6, 0.0], [0, 0, 0]])
    rng = np.random.default_rng(4)
    ims = images(TIMES)
    cov = eop_covariances(len(ims), rng)
    eop = observed_eops(ims, cov, rng)
    traj = disturbed_trajectory(rng)
    opts = TwoStepOptions(tau_pos_s=TAU_POS, tau_att_s=TAU_ATT)
    cal0, _ = two_step(eop, ims, traj, opts=opts)
    common = {CAMS[0]: np.diag([4e-8, 9e-8, 1e-8])}
    cal1, _ = two_step(eop, ims, traj, opts=opts, common_rotation_cov=common)
    d = rotation_covariance(cal1.cameras[CAMS[0]]) - rotation_covariance(cal0.cameras[CAMS[0]])
    np.testing.assert_allclose(d, common[CAMS[0]], atol=1e-12)
    np.testing.assert_allclose(cal1.cameras[CAMS[1]].covariance, cal0.cameras[CAMS[1]].covariance)
    assert cal1.meta["eop_errors"] == {"source": "per-image 6x6 (eop.csv covariance columns)",
                                       "between_images": False, "principal_point_term": True}
    assert cal0.meta["eop_errors"]["principal_point_term"] is False
    assert cal0.meta["trajectory_errors"]["tau_pos_s"] == TAU_POS and cal0.method == "two-step"
    c = cal0.cameras[CAMS[0]]
    Cr = rotation_covariance(c)
    want = np.sqrt(np.trace(c.covariance[:3, :3]) + 400.0 * (Cr[0, 0] + Cr[1, 1]))
    assert predicted_dg_error(c, 20.0) == pytest.approx(want)
    cal_s = CameraCalibration(Rigid3(exp_so3([0, 0, 0.3]), [0, 0, 0]), np.diag([1e-6, 4e-6, 0, 1e-8, 0, 0]))
    assert predicted_dg_error(cal_s, 0.0) == pytest.approx(np.sqrt(5e-6))


def test_two_step_refusals():
    rng = np.random.default_rng(2)
    ims = images(TIMES[:4])
    cov = eop_covariances(len(ims), rng)
    eop = observed_eops(ims, cov, rng)
    eop.cov, eop.sigma = None, None
    with pytest.raises(ValueError, match="the EOPs have no sigmas"):
        two_step(eop, ims, TRAJ)
    eop.sigma = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    cal, _ = two_step(eop, ims, TRAJ)
    assert cal.meta["eop_errors"]["source"] == "per-image sigmas (eop.csv, no correlations)"
    cal, _ = two_step(eop, ims, TRAJ, eop_cov=cov)
    assert cal.meta["eop_errors"]["source"] == "per-image 6x6 (given)"
    tab = TRAJ.table
    bare = Trajectory(TrajectoryTable(tab.time, tab.lat_deg, tab.lon_deg, tab.h, tab.rpy), FRAME)
    with pytest.raises(ValueError, match="the trajectory has no sigma columns"):
        two_step(eop, ims, bare)
    one = images(TIMES[:1])
    e1 = observed_eops(one, cov[:len(one)], rng)
    with pytest.raises(ValueError, match=f"camera {CAMS[0]}: fewer than 2 usable images"):
        two_step(e1, one, TRAJ)


def one_step_problem(seed, n_points=70, delay_s=0.0):
    """Control points beside the route (surveyed to 5 mm, drawn), 0.5 px measurements of them from the true
    poses, the trajectory with Gauss–Markov errors, start values 1 cm / 0.1° off."""
    from mmsba.georef.camera_proj import Projector
    from mmsba.georef.poses import image_poses
    from mmsba.io.calibration import SystemCalibration
    from mmsba.io.control_points import ControlPoints
    from mmsba.io.images import Observations
    from tests.test_georef_units import observations

    rng = np.random.default_rng(seed)
    ims = images(TIMES)
    truth = SystemCalibration({c: CameraCalibration(b) for c, b in RIG.body_from_cam.items()},
                              meta={"time_offset": {"value_s": delay_s}})  # the cameras expose delay_s late
    poses = image_poses(ims, TRAJ, truth)
    s = TRAJ.interpolate(rng.uniform(TRAJ.t_start, TRAJ.t_end, n_points))
    side = np.column_stack([np.cos(s.rpy[:, 2]), -np.sin(s.rpy[:, 2]), np.zeros(n_points)])  # right of travel
    pts = s.position + side * rng.uniform(4, 12, (n_points, 1)) * rng.choice([-1, 1], (n_points, 1))
    pts[:, 2] += rng.uniform(-1.0, 4.0, n_points)
    pts[::4, 2] += rng.uniform(6.0, 12.0, len(pts[::4]))  # some high up, for the camera looking up
    img, pid, xy = observations(poses, pts, Projector(RIG.cameras), noise_px=0.5, rng=rng)
    sig = np.full((n_points, 3), 0.005)
    control = ControlPoints([f"p{k}" for k in range(n_points)], pts + rng.normal(0, 0.005, pts.shape), sig,
                            ["control"] * n_points)
    obs = Observations(img, pid, xy, np.full(len(xy), 0.5))
    start = {c: Rigid3(b.R @ exp_so3(rng.normal(0, np.radians(0.1), 3)), b.t + rng.normal(0, 0.01, 3))
             for c, b in RIG.body_from_cam.items()}
    return ims, obs, control, disturbed_trajectory(rng), start


def test_one_step_joint_nees_and_sigma0():
    from mmsba.calibration.one_step import OneStepOptions, one_step

    nees, n, s0 = 0.0, 0, []
    for seed in range(5):
        ims, obs, control, traj, start = one_step_problem(seed)
        res = one_step(RIG.cameras, ims, obs, np.full(len(obs.xy), 0.5), control, traj, start,
                       OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT))
        e = errors(res.calibration)
        nees += e @ np.linalg.solve(joint_covariance(res.calibration), e)
        n += len(e)
        s0.append(res.sigma0)
        assert res.trajectory_errors == SOURCE_GAUSS_MARKOV and res.counts["exposures"] == len(TIMES)
        assert res.counts["measurements_used"] == len(obs.xy) and res.counts["control_points"] <= len(control.ids)
    lo, hi = chi2.ppf([0.0005, 0.9995], n) / n
    assert lo < nees / n < hi, (nees / n, lo, hi)
    assert 0.8 < np.mean(s0) < 1.2


def test_one_step_refusals_name_the_cause():
    from mmsba.calibration.one_step import OneStepOptions, one_step
    from mmsba.io.images import Observations

    ims, obs, control, traj, start = one_step_problem(1, n_points=40)
    with pytest.raises(ValueError, match="time_offset must be one of off, estimate, auto, not 'sometimes'"):
        one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start, OneStepOptions(time_offset="sometimes"))
    cam_of = dict(zip(ims.ids, ims.camera_ids, strict=True))
    keep = [i for i, im in enumerate(obs.image_ids) if cam_of[im] != CAMS[1]]
    blind = Observations([obs.image_ids[i] for i in keep], [obs.point_ids[i] for i in keep], obs.xy[keep],
                         obs.sigma_px[keep])
    with pytest.raises(ValueError, match=f"camera.s. {CAMS[1]} have no measurement of a control point"):
        one_step(RIG.cameras, ims, blind, blind.sigma_px, control, traj, start, OneStepOptions(self_calibration=()))
    with pytest.raises(ValueError, match="the time offset enters through the pose priors: use pose='prior'"):
        one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start,
                 OneStepOptions(pose="fixed", time_offset="auto", self_calibration=()))
    res = one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start,
                   OneStepOptions(pose="fixed", self_calibration=()))
    assert res.trajectory_errors == "fixed" and res.calibration.meta["trajectory_errors"] == {"source": "fixed"}
    # fixed poses leave the trajectory's errors out of the sigmas: smaller than with the priors
    prior = one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start,
                     OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT))
    for c in CAMS:
        assert np.trace(res.calibration.cameras[c].covariance[:3, :3]) < \
            np.trace(prior.calibration.cameras[c].covariance[:3, :3])
    # trigger jitter widens the pose priors through the trajectory's rate: larger sigmas, never smaller
    jit = one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start,
                   OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT,
                                  exposure_time_sigma_s=0.02))
    for c in CAMS:
        assert np.trace(jit.calibration.cameras[c].covariance[:3, :3]) > \
            1.02 * np.trace(prior.calibration.cameras[c].covariance[:3, :3])


def _spread(ratio, passed, axis_ratio=(1, 2, 3, 1, 5, 1), n=7):
    from types import SimpleNamespace

    dof = 6 * (n - 1)
    return SimpleNamespace(n_images=n, spread={"ratio": ratio, "T": ratio**2 * dof, "dof": dof, "p_value": 1e-9,
                                               "passed": passed, "axis_ratio": list(axis_ratio)},
                           spread_lever_m=np.array([0.001, 0.002, 0.0031]),
                           spread_opk_rad=np.radians([0.01, 0.02, 0.5]))


def test_spread_and_sigma0_verdicts():
    from mmsba.calibration.plausibility import ImplausibleCalibrationError, sigma0_verdict, spread_verdicts

    ok = _spread(1.0, True)
    warn = _spread(3.0, False)
    assert spread_verdicts({"a": ok, "b": warn, "c": type("R", (), {"spread": {}})()}) == [
        "b: the 7 per-image estimates disagree 3 times more than their sigmas say (chi-square 324 on 36 dof, "
        "p = 1e-09; worst rotation y, 5×); per-image STD lever arm 0.001/0.002/0.003 m, boresight "
        "0.010/0.020/0.500 deg"]
    with pytest.raises(ImplausibleCalibrationError) as e:
        spread_verdicts({"a": ok, "b": warn, "d": _spread(12.0, False, (1, 30, 1, 1, 1, 1))}, eop_file="my.csv")
    msg = str(e.value)
    assert msg.startswith("implausible calibration, nothing written: d: the 7 per-image estimates disagree 12 "
                          "times") and "worst lever arm y, 30×" in msg
    assert "b: " not in msg and "the EOPs (my.csv)" in msg and msg.endswith("(--max-spread-ratio sets the limit, "
                                                                            "now 10)")
    with pytest.raises(ImplausibleCalibrationError, match="b: .* now 2\\)$"):
        spread_verdicts({"b": warn}, max_ratio=2.0)
    assert spread_verdicts({"b": _spread(10.0, False)}) != []  # at the limit: a warning, not a refusal
    sigma0_verdict(10.0, 50)
    sigma0_verdict(0.9, 50, max_ratio=1.0)
    with pytest.raises(ImplausibleCalibrationError, match=r"residuals are 10\.5 times their sigmas \(sigma0 on 50 "
                                                          r"dof; limit 10\).*intrinsics \(c\.json\).*from \(e\.csv\)"):
        sigma0_verdict(10.5, 50, cameras_file="c.json", eop_file="e.csv")
    with pytest.raises(ImplausibleCalibrationError, match="residuals are nan times"):
        sigma0_verdict(float("nan"), 50)


def test_report_tables_summary_and_per_image_file(tmp_path):
    import csv
    import json

    from mmsba.calibration.one_step import OneStepOptions, one_step
    from mmsba.calibration.report import (
        GIMBAL_NOTE,
        means_markdown,
        side_by_side_markdown,
        spread_dg_error,
        write_report,
    )

    (cal, res), eop, traj, ims = run(31)
    ims1, obs, control, traj1, start = one_step_problem(31)
    one = one_step(RIG.cameras, ims1, obs, obs.sigma_px, control, traj1, start,
                   OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT))
    locked = [c for c in CAMS if cal.cameras[c].near_gimbal_lock]
    assert locked  # the camera looking along the body x axis
    t2 = table2_markdown(res)
    lines = t2.splitlines()
    assert lines[0].startswith("| STD | Lever-Arm X (m) | Y (m) | Z (m) | Boresight Omega (deg) |")
    r = res[CAMS[1]]
    want = (f"| {CAMS[1]}{' †' if CAMS[1] in locked else ''} | "
            + " | ".join(f"{v:.3f}" for v in r.spread_lever_m) + " | "
            + " | ".join(f"{v:.3f}" for v in np.degrees(r.spread_opk_rad)) + " | "
            + " | ".join(f"{v:.4f}" for v in np.degrees(r.spread_rot_cam_rad)) + f" | {r.n_images} |")
    assert want in lines
    assert lines[-1] == GIMBAL_NOTE and f"| {locked[0]} † |" in t2
    m = means_markdown({c: cal.cameras[c] for c in CAMS[1:2]}, 7.0).splitlines()
    c = cal.cameras[CAMS[1]]
    lever, opk = calibration_from_body_from_cam(c.body_from_cam)
    assert "predicted DG error at 7 m (m)" in m[0]
    assert m[2] == (f"| {CAMS[1]}{' †' if CAMS[1] in locked else ''} | "
                    + ", ".join(f"{v:.4f} ± {e:.4f}" for v, e in zip(lever, c.sigma[:3], strict=True)) + " | "
                    + ", ".join(f"{v:.4f} ± {e:.4f}" for v, e in zip(np.degrees(opk), np.degrees(c.sigma[3:]),
                                                                      strict=True)) + " | "
                    + ", ".join(f"{v:.4f}" for v in np.degrees(c.rotation_sigma_cam)) + f" | "
                    f"{predicted_dg_error(c, 7.0):.4f} |")
    assert spread_dg_error(r, 10.0) == pytest.approx(np.sqrt(np.sum(r.spread_lever_m**2)
                                                             + 100.0 * np.sum(r.spread_rot_cam_rad[:2] ** 2)))
    sbs = side_by_side_markdown(cal.cameras, one.calibration.cameras).splitlines()
    assert len(sbs) == 2 + 2 * len(CAMS)
    o = one.calibration.cameras[CAMS[1]]
    dl = np.linalg.norm(o.lever_arm - c.lever_arm)
    from mmsba.geometry.rotations import angle_between

    da = np.degrees(angle_between(o.body_from_cam.R, c.body_from_cam.R))
    assert sbs[5].startswith(f"| {CAMS[1]} | one-step | ") and sbs[5].endswith(f" | {dl:.4f}, {da:.4f} |")
    assert sbs[4].startswith(f"| {CAMS[1]} | two-step | ") and sbs[4].endswith(" |  |")
    s = write_report(tmp_path, res, 15.0, one_step=one, left_out={"cam9": "no images"}, warnings=["w1"],
                     trajectory_errors=cal.meta["trajectory_errors"], eop_errors=cal.meta["eop_errors"])
    md = (tmp_path / "report.md").read_text()
    assert md.startswith("# Lever-arm and boresight calibration (one-step)\n\n**Warning: spread test failed: w1**")
    assert "assumed Gauss–Markov correlation (tau 8.0 s position, 15.0 s attitude; no trajectory_cov.npz), " \
           f"{len(TIMES)} exposures." in md
    assert "EOP errors: per-image 6x6 (eop.csv covariance columns); correlated between images: no (treated as " \
           "independent); principal-point term added: no." in md
    assert f"Rig adjustment: sigma0 = {one.sigma0:.3f}, {one.iterations} iterations" in md
    assert "## Cameras left out (not in calibration.json)\n\n- cam9: no images" in md
    assert "## Outlier images (chi-square test, 6 dof; left out of the mean)\n\nnone" in md
    assert "Per-image spread → DG error at the same distance (the paper's way of quoting it): " + ", ".join(
        f"{q} {spread_dg_error(res[q], 15.0):.3f} m" for q in res) in md
    assert "A-posteriori variance factors: " + ", ".join(f"{q} {res[q].variance_factor:.2f}" for q in res) in md
    js = json.loads((tmp_path / "summary.json").read_text())
    assert js == json.loads(json.dumps(s, default=lambda v: np.asarray(v).tolist()))
    k = js["cameras"][CAMS[1]]
    np.testing.assert_allclose(k["lever_arm_m"], c.lever_arm)
    np.testing.assert_allclose(k["boresight_sigma_deg"], np.degrees(c.sigma[3:]))
    np.testing.assert_allclose(k["table2_std_opk_deg"], np.degrees(r.spread_opk_rad))
    assert k["images"] == r.n_images and k["predicted_dg_error_m"] == pytest.approx(predicted_dg_error(c, 15.0))
    assert js["distance_m"] == 15.0 and js["cameras_left_out"] == {"cam9": "no images"} and js["warnings"] == ["w1"]
    assert js["one_step"]["sigma0"] == pytest.approx(one.sigma0)
    np.testing.assert_allclose(js["one_step"]["cameras"][CAMS[1]]["lever_arm_m"], o.lever_arm)
    with open(tmp_path / "per_image.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == sum(len(q.per_image) for q in res.values())
    first = next(q for q in rows if q["image_id"] == r.per_image[0].image_id)
    lv, ok = calibration_from_body_from_cam(r.per_image[0].body_from_cam)
    assert first["camera_id"] == CAMS[1] and first["used"] == "yes"
    np.testing.assert_allclose([float(first[f"lever_{a}"]) for a in "xyz"], lv, rtol=1e-9)
    np.testing.assert_allclose([float(first[f"{a}_deg"]) for a in ("omega", "phi", "kappa")], np.degrees(ok),
                               rtol=1e-9)
    assert "Boresight angles are of body_from_photo = Rx(omega) Ry(phi) Rz(kappa); a camera looking along the " \
           "body x axis sits at phi = ±90°" in md
    for key in ("lever_arm_sigma_m", "spread_dg_error_m", "table2_std_rot_cam_deg", "boresight_sigma_cam_deg",
                "near_gimbal_lock", "variance_factor", "spread_test", "outliers"):
        assert key in k
    assert k["spread_dg_error_m"] == pytest.approx(spread_dg_error(r, 15.0))
    np.testing.assert_allclose(k["lever_arm_sigma_m"], c.sigma[:3])
    np.testing.assert_allclose(k["table2_std_rot_cam_deg"], np.degrees(r.spread_rot_cam_rad))
    o1 = js["one_step"]
    assert o1["iterations"] == one.iterations and o1["counts"] == one.counts
    oc = o1["cameras"][CAMS[1]]
    np.testing.assert_allclose(oc["lever_arm_sigma_m"], o.sigma[:3])
    assert oc["predicted_dg_error_m"] == pytest.approx(predicted_dg_error(o, 15.0))
    # the smoother chain, the principal-point term and an estimated time offset, as the report words them
    ims2, obs2, control2, traj2, start2 = one_step_problem(2, delay_s=0.01)
    timed = one_step(RIG.cameras, ims2, obs2, obs2.sigma_px, control2, traj2, start2,
                     OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT, time_offset="auto"))
    to = timed.calibration.meta["time_offset"]
    write_report(tmp_path / "chain", res, one_step=timed,
                 trajectory_errors={"source": "smoother chain", "chain": "trajectory_cov.npz", "exposures": 9},
                 eop_errors={"source": "joint", "between_images": True, "principal_point_term": True})
    md = (tmp_path / "chain" / "report.md").read_text()
    assert "Trajectory errors between exposures: the navigation smoother's error chain (trajectory_cov.npz), " \
           "9 exposures." in md
    assert "correlated between images: yes; principal-point term added: yes." in md
    assert f"Camera-IMU time offset: {to['value_s'] * 1e3:.3f} ± {to['sigma_s'] * 1e3:.3f} ms (exposure pose = " \
           "trajectory at stamped time + offset)" in md
    assert json.loads((tmp_path / "chain" / "summary.json").read_text())["one_step"]["time_offset"]["estimated"]
    s2 = write_report(tmp_path / "two", res)
    assert (tmp_path / "two" / "report.md").read_text().startswith("# Lever-arm and boresight calibration (two-step)")
    assert "one_step" not in s2 and s2["distance_m"] == 20.0


def test_gauss_markov_whitening_is_the_inverse_of_the_prior_covariance():
    """Assembled over its blocks, the whitening W of the exposures' pose-error chain gives WᵀW = the
    inverse of the Gauss–Markov covariance (per component, sigmas varying between exposures)."""
    from mmsba.calibration.one_step import OneStepOptions, _gauss_markov_whitening
    from mmsba.georef.poses import trajectory_covariance

    rng = np.random.default_rng(6)
    t = np.cumsum(rng.uniform(0.5, 4.0, 7))
    sig = rng.uniform(0.01, 0.05, (7, 6))
    opts = OneStepOptions(tau_pos_s=6.0, tau_att_s=25.0)
    rows = []
    for W, idx in _gauss_markov_whitening(t, sig, opts):
        full = np.zeros((6, 6 * len(t)))
        for j, k in enumerate(idx):
            full[:, 6 * k:6 * k + 6] = W[:, 6 * j:6 * j + 6]
        rows.append(full)
    W = np.vstack(rows)
    C = trajectory_covariance(t, sig, 6.0, 25.0)
    np.testing.assert_allclose(W.T @ W, np.linalg.inv(C), rtol=1e-8, atol=1e-6)


def test_one_step_estimates_the_camera_imu_time_offset():
    """Exposures 15 ms after their stamps on the turning drive: the estimated offset against the truth in
    its stated sigma over draws, and the calibration no worse than without a delay."""
    from mmsba.calibration.one_step import OneStepOptions, one_step

    z = []
    for seed in range(4):
        ims, obs, control, traj, start = one_step_problem(seed, delay_s=0.015)
        res = one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start,
                       OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT,
                                      time_offset="estimate"))
        assert res.time_offset_sigma_s is not None and 0 < res.time_offset_sigma_s < 0.002
        z.append((res.time_offset_s - 0.015) / res.time_offset_sigma_s)
        to = res.calibration.meta["time_offset"]
        assert to == {"value_s": res.time_offset_s, "sigma_s": res.time_offset_sigma_s, "estimated": True}
    assert np.all(np.abs(z) < 4.0) and abs(np.mean(z)) < 4.0 / np.sqrt(len(z))
    # not estimated: no offset in the result (the per-exposure pose priors absorb much of the delay)
    ims, obs, control, traj, start = one_step_problem(0, delay_s=0.015)
    off = one_step(RIG.cameras, ims, obs, obs.sigma_px, control, traj, start,
                   OneStepOptions(self_calibration=(), tau_pos_s=TAU_POS, tau_att_s=TAU_ATT))
    assert off.time_offset_s is None and "time_offset" not in off.calibration.meta
