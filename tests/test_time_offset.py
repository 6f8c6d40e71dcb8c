"""Camera–IMU time offset in the one-step calibration (issue 18): the pose of an exposure stamped t is the
trajectory at t + δ; δ enters the pose prior through the trajectory's rate. Observable only while the rig
moves (mostly while it turns): the static stations must report it as unobservable."""

import numpy as np
import pytest

from mmsba.adjust.residuals import PoseErrorPrior
from mmsba.adjust.tangent import body_pose_error
from mmsba.calibration.one_step import OneStepOptions, UnobservableTimeOffsetError, one_step
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import ENU_FROM_NED, exp_so3, matrix_to_quat_xyzw, rpy_to_matrix
from mmsba.georef.poses import _time_jacobian
from mmsba.io.images import Images
from mmsba.sim.field import ORIGIN
from mmsba.sim.scenario import SimOptions, run_simulation
from mmsba.trajectory import Trajectory

DELAY_S = 0.003


def start_values(sim):
    rot = exp_so3(np.radians([0.5, -0.3, 0.2]))
    return {c: Rigid3(rot @ b.R, b.t + 0.05) for c, b in sim.rig.body_from_cam.items()}


def first_exposures(images: Images, n: int) -> Images:
    """The images of the first ``n`` exposure times."""
    keep = images.time <= np.unique(images.time)[n - 1]
    return Images([i for i, k in zip(images.ids, keep, strict=True) if k],
                  [c for c, k in zip(images.camera_ids, keep, strict=True) if k], images.time[keep])


def run(sim, mode, images=None):
    p = sim.project
    return one_step(p.cameras, images or p.images, p.observations, p.sigma_px(), p.control_points,
                    Trajectory(p.trajectory, ORIGIN), start_values(sim),
                    OneStepOptions(time_offset=mode, exposure_time_sigma_s=p.exposure_time_sigma_s),
                    chain=p.trajectory_cov)


@pytest.fixture(scope="module")
def kinematic():
    return run_simulation(SimOptions("calibration", seed=3, exact_cameras=True, mission="kinematic",
                                     trigger_delay_s=DELAY_S))


def test_offset_jacobian_against_finite_differences(kinematic):
    """∂r/∂δ of the prior = finite differences of the cost; the first-order model nav(t) + ṗ δ = the
    interpolated trajectory at t + δ (to O(δ²)) at the mission's exposures, turns included."""
    rng = np.random.default_rng(2)
    K = 3
    nav = [(rng.normal(0, 20, 3), np.radians([1.0, -2.0, 40.0 * k]), ENU_FROM_NED) for k in range(K)]
    rates = rng.normal(0, 1, (K, 6))
    A = rng.normal(size=(6 * K, 6 * K))
    W = np.linalg.cholesky(A @ A.T + np.eye(6 * K)).T
    blocks = []
    for pos0, rpy0, M in nav:
        R_wb = exp_so3(rng.normal(0, 0.01, 3)) @ M @ rpy_to_matrix(*rpy0)
        blocks.append(np.concatenate([matrix_to_quat_xyzw(R_wb.T), -R_wb.T @ (pos0 + rng.normal(0, 0.02, 3))]))
    cost = PoseErrorPrior(nav, W, rates)
    d = np.array([0.004])
    res = np.empty(6 * K)
    jac = [np.empty(6 * K * 7) for _ in range(K)] + [np.empty(6 * K)]
    assert cost.Evaluate(blocks + [d], res, jac)
    e = np.concatenate([body_pose_error(b, *n) for b, n in zip(blocks, nav, strict=True)]) - rates.ravel() * d[0]
    np.testing.assert_allclose(res, W @ e, rtol=1e-12)
    rp, rm = np.empty(6 * K), np.empty(6 * K)
    cost.Evaluate(blocks + [d + 1e-6], rp, None)
    cost.Evaluate(blocks + [d - 1e-6], rm, None)
    np.testing.assert_allclose(jac[-1], (rp - rm) / 2e-6, rtol=1e-6, atol=1e-9)
    # the rate against the interpolated trajectory itself
    traj = Trajectory(kinematic.project.trajectory, ORIGIN)
    t = np.unique(kinematic.project.images.time)
    rate = _time_jacobian(traj, t, 0.02)
    a, b = traj.interpolate(t), traj.interpolate(t + DELAY_S)
    step = np.hstack([b.position - a.position, (b.rpy - a.rpy + np.pi) % (2 * np.pi) - np.pi])
    assert np.abs(rate[:, 5]).max() > np.radians(20)  # the mission turns at its exposures
    # O(δ²) remainder: ½ |accel| δ² with < 2 m/s², < 2 rad/s² on this cart
    np.testing.assert_allclose(step, rate * DELAY_S, atol=2 * DELAY_S**2)


@pytest.mark.slow
def test_offset_recovered_on_the_kinematic_mission(kinematic):
    """3 ms delay, seed 3: δ within 3σ (σ from the adjustment, σ0-scaled) and σ ≤ 0.5 ms; calibration.json's
    meta carries it."""
    r = run(kinematic, "estimate")
    assert r.time_offset_sigma_s is not None and r.time_offset_sigma_s <= 0.5e-3, r.time_offset_sigma_s
    assert abs(r.time_offset_s - DELAY_S) < 3 * r.time_offset_sigma_s, (r.time_offset_s, r.time_offset_sigma_s)
    to = r.calibration.meta["time_offset"]
    assert to["estimated"] and to["value_s"] == r.time_offset_s and to["sigma_s"] == r.time_offset_sigma_s


@pytest.fixture(scope="module")
def static():
    return run_simulation(SimOptions("calibration", seed=0, exact_cameras=True, trigger_delay_s=DELAY_S))


def test_static_stations_report_the_offset_unobservable(static):
    """On the static stations δ does nothing: "estimate" refuses it, "auto" holds it at 0 and says why
    (first 24 exposures, to keep the test fast)."""
    images = first_exposures(static.project.images, 24)
    with pytest.raises(UnobservableTimeOffsetError, match="not observable"):
        run(static, "estimate", images)
    r = run(static, "auto", images)
    assert r.time_offset_s is None and "not observable" in r.time_offset_note
    to = r.calibration.meta["time_offset"]
    assert not to["estimated"] and to["value_s"] == 0.0 and to["sigma_s"] is None


def test_calibration_json_time_offset_round_trip_and_dg_applies_it(kinematic, tmp_path):
    """calibration.json's time_offset: written, read back, bad values refused naming the field; DG's poses
    with an offset d are the poses at images.csv time + d."""
    from mmsba.georef.poses import image_poses
    from mmsba.io.calibration import CameraCalibration, SystemCalibration, read_calibration, write_calibration
    from mmsba.io.errors import InputError

    cams = {c: CameraCalibration(b) for c, b in kinematic.rig.body_from_cam.items()}
    cal = SystemCalibration(cams, "one-step", {"time_offset": {"value_s": DELAY_S, "sigma_s": 2e-4, "estimated": True}})
    write_calibration(tmp_path / "c.json", cal)
    back = read_calibration(tmp_path / "c.json")
    assert back.time_offset_s == DELAY_S and back.time_offset_sigma_s == 2e-4
    assert SystemCalibration(cams).time_offset_s == 0.0
    text = (tmp_path / "c.json").read_text()
    for bad, field in (('"value_s": "3 ms"', "time_offset"), ('"sigma_s": -1', "time_offset.sigma_s"),
                       ('"value_s": 3.0', "time_offset.value_s")):
        (tmp_path / "b.json").write_text(text.replace(f'"value_s": {DELAY_S}', bad) if "value" in bad else
                                         text.replace('"sigma_s": 0.0002', bad))
        with pytest.raises(InputError, match=field.replace(".", r"\.")):
            read_calibration(tmp_path / "b.json")
    p = kinematic.project
    traj = Trajectory(p.trajectory, ORIGIN)
    with_d = image_poses(p.images, traj, back)
    shifted = image_poses(Images(p.images.ids, p.images.camera_ids, p.images.time + DELAY_S), traj,
                          SystemCalibration(cams))
    np.testing.assert_allclose(with_d.center, shifted.center, atol=1e-9)
    np.testing.assert_allclose(with_d.R, shifted.R, atol=1e-12)
    moved = np.linalg.norm(with_d.center - image_poses(p.images, traj, SystemCalibration(cams)).center, axis=1)
    assert moved.max() > 1e-3  # at 1.8 m/s, 3 ms is 5 mm


@pytest.mark.slow
def test_boresight_command_auto_on_static_stations(static, tmp_path):
    """`mmsba boresight --method one-step --time-offset auto` on the static stations: calibrates without the
    offset and says why in calibration.json, summary.json and report.md."""
    from mmsba.calibration.run import run_boresight
    from mmsba.io.calibration import read_calibration
    from mmsba.io.eop import write_eop
    from mmsba.io.project import save_project
    from tests.test_boresight import noisy_eops

    project = save_project(tmp_path / "project", static.project)
    write_eop(project / "eop.csv", noisy_eops(static, 0))
    notes = []
    summary = run_boresight(project, tmp_path / "out", eop_path=project / "eop.csv", method="one-step",
                            time_offset="auto", log=notes.append)
    to = summary["one_step"]["time_offset"]
    assert not to["estimated"] and "not observable" in to["unobservable"]
    assert read_calibration(tmp_path / "out" / "calibration.json").time_offset_s == 0.0
    assert "Camera-IMU time offset: not estimated" in (tmp_path / "out" / "report.md").read_text()
    assert any("not observable" in m for m in notes)
    with pytest.raises(ValueError, match="one-step method only"):
        run_boresight(project, tmp_path / "out2", eop_path=project / "eop.csv", time_offset="auto")


def _offset_calibration(sim, value_s: float, sigma_s: float):
    from mmsba.io.calibration import CameraCalibration, SystemCalibration

    cams = {c: CameraCalibration(b) for c, b in sim.rig.body_from_cam.items()}  # no lever/boresight covariance
    return SystemCalibration(cams, "one-step", {"time_offset": {"value_s": value_s, "sigma_s": sigma_s,
                                                                "estimated": True}})


def test_dg_propagates_the_time_offset_sigma_shared_by_all_exposures(kinematic):
    """DG: the time offset's sigma σ_d is one error of every exposure. With only it propagated (no
    trajectory sigmas, no lever-arm/boresight covariance), a point's propagated covariance is σ_d² b bᵀ,
    b = dX/dd by the forward model: every pose rebuilt at stamped time + d ± h and the same (noise-free)
    measurements intersected again. Per-exposure terms taken as independent between exposures, or the term
    dropped, give another covariance."""
    from mmsba.georef.camera_proj import Projector
    from mmsba.georef.intersect import IntersectOptions, intersect_points
    from mmsba.georef.poses import image_poses

    sim, sd = kinematic, 5e-4
    p = sim.project
    traj = Trajectory(p.trajectory, ORIGIN)
    poses = image_poses(p.images, traj, _offset_calibration(sim, DELAY_S, sd))
    assert poses.time_offset_sigma_s == sd
    obs = p.observations
    idx = poses.index()
    im = np.array([idx[i] for i in obs.image_ids])
    moving = np.linalg.norm(poses.time_jac[:, :3], axis=1) > 0.5  # exposures at > 0.5 m/s
    pid = np.asarray(obs.point_ids)
    ex = poses.exposure[im]
    n_ex = {q: len(set(ex[(pid == q) & moving[ex]])) for q in sorted(set(obs.point_ids))}
    pick = [q for q, n in sorted(n_ex.items(), key=lambda x: -x[1])[:8]]
    assert n_ex[pick[-1]] >= 3
    sel = np.flatnonzero(np.isin(pid, pick))
    ids, pts = [obs.image_ids[k] for k in sel], [obs.point_ids[k] for k in sel]
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    proj = Projector(p.cameras)
    cams = np.asarray(poses.camera_ids, dtype=object)[im[sel]]
    Xc = np.einsum("nji,nj->ni", poses.R[im[sel]], np.array([truth[q] for q in pts]) - poses.center[im[sel]])
    xy = proj.project(cams, Xc)  # exact at the poses of stamped time + d
    sig = np.full(len(xy), 0.5)
    opt = IntersectOptions(propagate_trajectory=False)
    res = intersect_points(poses, proj, ids, pts, xy, sig, opt)
    pred = res.cov - res.cov_image
    h = sd
    Xp = intersect_points(image_poses(p.images, traj, _offset_calibration(sim, DELAY_S + h, sd)), proj, ids, pts, xy,
                          sig, opt).xyz
    Xm = intersect_points(image_poses(p.images, traj, _offset_calibration(sim, DELAY_S - h, sd)), proj, ids, pts, xy,
                          sig, opt).xyz
    b = (Xp - Xm) / (2 * h)  # m/s, (points, 3)
    expected = sd**2 * b[:, :, None] * b[:, None, :]
    assert np.linalg.norm(b, axis=1).min() * sd > 2e-4  # ≥ 0.2 mm per point: the test sees the term
    for k in range(len(pick)):
        np.testing.assert_allclose(pred[k], expected[k], atol=0.03 * np.trace(expected[k]), err_msg=pick[k])


def test_resection_predicted_pose_carries_the_time_offset_sigma(kinematic):
    """The resection's predicted pose (trajectory at stamped time + d) gains σ_d² ṗ ṗᵀ: against the
    central difference of the interpolated pose (position, world-side rotation vector) at t ± 1 ms."""
    from mmsba.geometry.rotations import log_so3
    from mmsba.resection.run import ResectOptions, _Resector

    sim, sd = kinematic, 5e-4
    p = sim.project
    traj = Trajectory(p.trajectory, ORIGIN)
    t = np.unique(p.images.time)
    groups = [(f"e{k}", float(t[k]) + DELAY_S, [k]) for k in range(0, len(t), 7)]
    with_sd, without = (_Resector(p, _offset_calibration(sim, DELAY_S, s), p.cameras, ResectOptions()) for s in (sd, 0))
    with_sd.predict(groups)
    without.predict(groups)
    tt = np.array([g[1] for g in groups])
    h = 1e-3
    a, b = traj.interpolate(tt - h), traj.interpolate(tt + h)
    rate = np.hstack([(b.position - a.position) / (2 * h),
                      log_so3(traj.world_from_body_at(b.position, b.rpy)
                              @ np.swapaxes(traj.world_from_body_at(a.position, a.rpy), 1, 2)) / (2 * h)])
    assert np.abs(rate).max() > 0.5  # moving and turning exposures among them
    for k, (eid, _, _) in enumerate(groups):
        extra = with_sd.predicted[eid][1] - without.predicted[eid][1]
        expected = sd**2 * np.outer(rate[k], rate[k])
        # 2 % of the term, or a rate difference of 1 mm/s, 1 mrad/s (the ±50 ms central difference near a turn's
        # start against the ±1 ms one here; 0.5 µm, 0.5 µrad at σ_d = 0.5 ms)
        np.testing.assert_allclose(extra, expected, atol=0.02 * np.trace(expected) + sd**2 * 1e-3**2, err_msg=eid)
