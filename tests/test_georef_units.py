"""mmsba.georef on a small synthetic drive (a curve with roll, pitch and heading changing, the Ladybug rig,
points beside the route): image poses and their 12-parameter Jacobians, the exposures' covariance,
intersection and single-ray ground points with their covariances checked by Monte Carlo under pose
errors drawn from the stated covariance, flags, and the refusal of a run that measured nothing.
Each test runs in well under a second (no simulation of a survey), so the mutation run
(benchmarks/mutation.py) can afford them for every mutant."""

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from mmsba.geometry.frames import MappingFrame
from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration, calibration_from_body_from_cam
from mmsba.geometry.rotations import exp_so3, log_so3
from mmsba.georef.camera_proj import Projector
from mmsba.georef.ground import GroundPlane, intersect_ground
from mmsba.georef.intersect import IntersectOptions, intersect_points, pose_parameter_covariance
from mmsba.georef.nothing_measured import NothingMeasuredError, refuse_if_nothing_measured
from mmsba.georef.poses import SAME_EXPOSURE_S, image_poses, trajectory_covariance
from mmsba.georef.stand_in import stand_in_calibration
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.errors import InputError
from mmsba.io.images import Images
from mmsba.io.trajectory import TrajectoryTable
from mmsba.sim.rig import ladybug_rig
from mmsba.trajectory import Trajectory

FRAME = MappingFrame(24.0, 121.0, 50.0)
T0 = 1000.0
SIG_ENU = np.array([0.02, 0.03, 0.05])
SIG_RPY = np.radians([0.01, 0.012, 0.03])


def trajectory(duration_s: float = 24.0, rate_hz: float = 20.0) -> Trajectory:
    """A 3 m/s drive on a 30 m radius curve, gently rolling and pitching, with constant stated sigmas."""
    t = T0 + np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    a = 0.1 * (t - T0)
    enu = np.column_stack([30 * np.sin(a), 30 * (1 - np.cos(a)), 0.4 * np.sin(0.3 * (t - T0))])
    heading = np.arctan2(np.cos(a), np.sin(a))  # direction of travel, clockwise from north
    rpy = np.column_stack([0.05 * np.sin(0.7 * (t - T0)), 0.03 * np.cos(0.5 * (t - T0)), heading])
    geo = FRAME.geodetic_from_enu(enu)
    n = len(t)
    return Trajectory(TrajectoryTable(t, geo[:, 0], geo[:, 1], geo[:, 2], rpy, np.tile(SIG_ENU, (n, 1)),
                                      np.tile(SIG_RPY, (n, 1))), FRAME)


RIG = ladybug_rig(seed=3)
TRAJ = trajectory()


def calibration(sig_lever=0.004, sig_deg=0.03, offset=None) -> SystemCalibration:
    """The rig's true calibration with an anisotropic, correlated covariance per camera (different per camera)."""
    rng = np.random.default_rng(11)
    cams = {}
    for cid, bfc in RIG.body_from_cam.items():
        L = np.diag(np.r_[np.full(3, sig_lever), np.full(3, np.radians(sig_deg))] * rng.uniform(0.5, 2.0, 6))
        L[3:, :3] += rng.normal(0, 0.3, (3, 3)) * np.radians(sig_deg) / sig_lever * 1e-3
        cams[cid] = CameraCalibration(bfc, L @ L.T)
    meta = {} if offset is None else {"time_offset": {"value_s": offset[0], "sigma_s": offset[1]}}
    return SystemCalibration(cams, "test", meta)


def images(times, cams=None) -> Images:
    cams = cams or list(RIG.body_from_cam)
    ids, cid, tt = [], [], []
    for k, t in enumerate(times):
        for c in cams:
            ids.append(f"e{k}_{c}")
            cid.append(c)
            tt.append(t)
    return Images(ids, cid, np.asarray(tt, float))


def test_image_poses_compose_trajectory_and_calibration_and_group_exposures():
    cal = calibration(offset=(0.004, 0.001))
    times = T0 + np.array([3.0, 7.5, 5.0])
    ims = images(times)
    # one image of the second exposure stamped 0.1 µs later: still the same exposure
    ims.time[len(RIG.body_from_cam)] += 0.1 * SAME_EXPOSURE_S
    poses = image_poses(ims, TRAJ, cal, time_sigma_s=0.002)
    assert len(poses) == len(ims) and poses.traj_correlation == "gauss-markov"
    np.testing.assert_allclose(poses.exposure_time, np.sort(times) + 0.004, atol=1e-6)
    ncam = len(RIG.body_from_cam)
    assert list(poses.exposure) == [0] * ncam + [2] * ncam + [1] * ncam
    sample = TRAJ.interpolate(np.sort(times) + 0.004)
    for i, cid in enumerate(ims.camera_ids):
        k = poses.exposure[i]
        want = sample.rigid(k) * RIG.body_from_cam[cid]
        np.testing.assert_allclose(poses.R[i], want.R, atol=1e-12)
        np.testing.assert_allclose(poses.center[i], want.t, atol=1e-9)
        w = poses.world_from_cam(i)
        np.testing.assert_allclose(w.R, want.R, atol=1e-12)
    np.testing.assert_allclose(poses.body_position, sample.position, atol=1e-9)
    np.testing.assert_allclose(poses.traj_sigma, np.tile(np.r_[SIG_ENU, SIG_RPY], (3, 1)), rtol=1e-12)
    assert poses.time_sigma_s == 0.002 and poses.time_offset_sigma_s == 0.001
    assert poses.index()[ims.ids[4]] == 4
    assert set(poses.cal_cov) == set(RIG.body_from_cam)
    # the rate of the trajectory parameters against the drive's analytic rates (the attitude is interpolated
    # between 20 Hz samples: 1e-3 rad/s)
    tau = poses.exposure_time - T0
    a = 0.1 * tau
    rate = np.column_stack([3 * np.cos(a), 3 * np.sin(a), 0.12 * np.cos(0.3 * tau), 0.035 * np.cos(0.7 * tau),
                            -0.015 * np.sin(0.5 * tau), np.full(len(tau), -0.1)])
    np.testing.assert_allclose(poses.time_jac[:, :3], rate[:, :3], atol=2e-3)
    np.testing.assert_allclose(poses.time_jac[:, 3:], rate[:, 3:], atol=1e-3)
    assert np.linalg.norm(poses.time_jac[:, :2], axis=1) == pytest.approx(3.0, rel=2e-3)  # 3 m/s
    # neither jitter nor an offset sigma: no rates
    assert image_poses(ims, TRAJ, calibration()).time_jac is None


def test_time_rates_at_the_ends_of_the_trajectory_stay_inside_it():
    cal = calibration(offset=(0.0, 0.001))
    poses = image_poses(images([TRAJ.t_start, TRAJ.t_end], ["cam1"]), TRAJ, cal)
    assert np.all(np.isfinite(poses.time_jac))
    assert np.linalg.norm(poses.time_jac[:, :2], axis=1) == pytest.approx([3.0, 3.0], rel=1e-2)


def test_image_poses_refuse_a_camera_without_calibration():
    cal = calibration()
    del cal.cameras["cam2"], cal.cameras["cam5"]
    with pytest.raises(ValueError, match="no lever arm/boresight for camera.s. cam2, cam5$"):
        image_poses(images([T0 + 1.0]), TRAJ, cal)


def forward_pose_jacobian(traj, cal, position, rpy, cid):
    """The forward model of an image pose (R = R_wb R_bc, C = p + R_wb t_bc at a body position (m) and
    roll/pitch/heading (rad)) and, by central differences, its 6x12 Jacobian (world rotation vector rad,
    centre m; per E, N, U, roll, pitch, heading, lever x, y, z, omega, phi, kappa): (R0, C0, J)."""

    def camera(d):
        Rwb = traj.world_from_body_at(position + d[:3], rpy + d[3:6])
        lever, opk = calibration_from_body_from_cam(cal.cameras[cid].body_from_cam)
        bfc = body_from_cam_from_calibration(lever + d[6:9], *(opk + d[9:12]))
        return Rwb @ bfc.R, position + d[:3] + Rwb @ bfc.t

    steps = np.r_[np.full(3, 1e-3), np.full(3, 1e-6), np.full(3, 1e-4), np.full(3, 1e-6)]
    J = np.zeros((6, 12))
    for j, h in enumerate(steps):
        d = np.zeros(12)
        d[j] = h
        Ra, Ca = camera(d)
        Rb, Cb = camera(-d)
        J[:3, j] = log_so3(Ra @ Rb.T) / (2 * h)
        J[3:, j] = (Ca - Cb) / (2 * h)
    return (*camera(np.zeros(12)), J)


def test_pose_jacobian_matches_the_forward_model_on_a_rolling_turning_drive():
    cal = calibration()
    times = T0 + np.array([2.0, 9.0, 17.0])
    ims = images(times)
    poses = image_poses(ims, TRAJ, cal)
    sample = TRAJ.interpolate(poses.exposure_time)
    for i, cid in enumerate(ims.camera_ids):
        k = poses.exposure[i]
        _, _, J = forward_pose_jacobian(TRAJ, cal, sample.position[k], sample.rpy[k], cid)
        np.testing.assert_allclose(poses.G[i], J, atol=2e-8)


def test_gauss_markov_trajectory_covariance():
    t = np.array([0.0, 10.0, 40.0])
    sig = np.arange(1, 19, dtype=float).reshape(3, 6) * 0.01
    full = trajectory_covariance(t, sig).reshape(3, 6, 3, 6)
    np.testing.assert_allclose(full[0, :, 2, :], np.outer(sig[0], sig[2]) * np.eye(6))
    ind = trajectory_covariance(t, sig, 0.0, 0.0).reshape(3, 6, 3, 6)
    assert np.all(ind[0, :, 1, :] == 0) and ind[1, 2, 1, 2] == pytest.approx(sig[1, 2] ** 2)
    gm = trajectory_covariance(t, sig, tau_pos_s=20.0, tau_att_s=5.0).reshape(3, 6, 3, 6)
    assert gm[0, 1, 1, 1] == pytest.approx(np.exp(-0.5) * sig[0, 1] * sig[1, 1])
    assert gm[0, 4, 1, 4] == pytest.approx(np.exp(-2.0) * sig[0, 4] * sig[1, 4])
    assert gm[0, 0, 0, 1] == 0.0 and gm[0, 0, 1, 1] == 0.0  # components do not correlate
    np.testing.assert_allclose(gm.reshape(18, 18), gm.reshape(18, 18).T)


def test_trajectory_block_adds_the_trigger_jitter_to_each_exposure_only():
    cal = calibration()
    poses = image_poses(images(T0 + np.array([2.0, 3.0, 4.0]), ["cam1"]), TRAJ, cal, time_sigma_s=0.01)
    S = poses.trajectory_block(np.array([0, 2]), np.inf, np.inf)
    base = trajectory_covariance(poses.exposure_time[[0, 2]], poses.traj_sigma[[0, 2]])
    j0, j2 = poses.time_jac[0], poses.time_jac[2]
    np.testing.assert_allclose(S[:6, :6] - base[:6, :6], 1e-4 * np.outer(j0, j0), atol=1e-15)
    np.testing.assert_allclose(S[6:, 6:] - base[6:, 6:], 1e-4 * np.outer(j2, j2), atol=1e-15)
    np.testing.assert_allclose(S[:6, 6:], base[:6, 6:], atol=1e-15)
    # the Gauss–Markov fallback with its own position and attitude correlation times
    S = poses.trajectory_block(np.array([0, 2]), 3.0, 40.0)
    base = trajectory_covariance(poses.exposure_time[[0, 2]], poses.traj_sigma[[0, 2]], 3.0, 40.0)
    np.testing.assert_allclose(S[:6, 6:], base[:6, 6:], atol=1e-15)
    assert S[0, 6] == pytest.approx(np.exp(-2.0 / 3.0) * SIG_ENU[0] ** 2)
    assert S[5, 11] == pytest.approx(np.exp(-2.0 / 40.0) * SIG_RPY[2] ** 2)
    # with a joint covariance (as from the smoother's chain) the block is taken from it
    poses.traj_cov = np.arange(18 * 18, dtype=float).reshape(18, 18)
    poses.time_sigma_s = 0.0
    S = poses.trajectory_block(np.array([2, 0]), 1.0, 1.0)
    idx = np.r_[12:18, 0:6]
    np.testing.assert_array_equal(S, poses.traj_cov[np.ix_(idx, idx)])
    assert poses.traj_correlation == "smoother chain"


def observations(poses, points, projector, noise_px=0.0, rng=None):
    """Measurements of every point in every image where it projects inside the image."""
    img, pid, xy = [], [], []
    for i in range(len(poses)):
        cid = poses.camera_ids[i]
        m = RIG.cameras[cid]
        Xc = (points - poses.center[i]) @ poses.R[i]
        cids = np.array([cid] * len(points), dtype=object)
        uv = projector.project(cids, Xc)
        ok = np.isfinite(uv).all(1) & (uv[:, 0] > 0) & (uv[:, 0] < m.width) & (uv[:, 1] > 0) & (uv[:, 1] < m.height)
        # inside the lens model's valid field (where unprojecting the pixel gives the ray back)
        ray = projector.unproject(cids, np.nan_to_num(uv))
        ok &= np.einsum("ni,ni->n", ray, Xc / np.linalg.norm(Xc, axis=1, keepdims=True)) > 1 - 1e-9
        for p in np.flatnonzero(ok):
            img.append(poses.image_ids[i])
            pid.append(f"p{p}")
            xy.append(uv[p] + (rng.normal(0, noise_px, 2) if noise_px else 0.0))
    return img, pid, np.array(xy)


def scene():
    times = T0 + np.arange(4.0, 12.1, 2.0)
    ims = images(times)
    cal = calibration()
    poses = image_poses(ims, TRAJ, cal)
    rng = np.random.default_rng(5)
    # points 6-12 m from the route, 0-3 m up
    s = TRAJ.interpolate(times[:, None].repeat(3, 1).ravel())
    side = np.column_stack([-np.sin(s.rpy[:, 2] - np.pi / 2), -np.cos(s.rpy[:, 2] - np.pi / 2), np.zeros(len(s.rpy))])
    pts = s.position + side * rng.uniform(6, 12, (len(side), 1)) * rng.choice([-1, 1], (len(side), 1))
    pts[:, 2] += rng.uniform(0, 3, len(pts))
    return ims, cal, poses, Projector(RIG.cameras), pts


def test_intersection_is_exact_on_perfect_rays_and_reports_its_geometry():
    ims, cal, poses, proj, pts = scene()
    img, pid, xy = observations(poses, pts, proj)
    img, pid, xy = img + [img[0]], pid + ["lonely"], np.vstack([xy, xy[0] + 50.0])  # a point seen once
    res = intersect_points(poses, proj, img, pid, xy, np.full(len(xy), 0.5))
    idx = res.index()
    assert res.flag[idx["lonely"]] == "single ray" and res.n_rays[idx["lonely"]] == 1
    multi = [p for p in res.point_ids if res.n_rays[idx[p]] >= 2]
    assert len(multi) >= 8
    for p in multi:
        k = idx[p]
        np.testing.assert_allclose(res.xyz[k], pts[int(p[1:])], atol=1e-6)
        rows = res.ray_point == k
        C = poses.center[res.ray_image[rows]]
        rng_ = np.linalg.norm(pts[int(p[1:])] - C, axis=1)
        np.testing.assert_allclose(res.ray_range[rows], rng_, rtol=1e-9)
        assert res.min_range[k] == pytest.approx(rng_.min()) and res.object_distance[k] == pytest.approx(rng_.mean())
        depth = np.einsum("nj,nj->n", pts[int(p[1:])] - C, poses.R[res.ray_image[rows]][:, :, 2])
        np.testing.assert_allclose(res.ray_s[rows], depth, rtol=1e-9)
        np.testing.assert_allclose(res.ray_residual[rows], 0.0, atol=1e-6)
        assert res.dof[k] == 2 * res.n_rays[k] - 3
        assert res.chi2_limit[k] == pytest.approx(chi2.ppf(0.999, res.dof[k]))
        assert res.chi2[k] < 1e-6 and res.method[k] == "intersection"
        assert np.all(np.isfinite(res.sigma[k])) and np.all(res.sigma[k] > 0)
    assert res.options["tau_pos_s"] == 30.0 and res.options["alpha"] == 0.001
    # a point of two rays: one degree of freedom, its limit the 1-dof quantile
    two = [i for i, q in enumerate(pid) if q == multi[0]][:2]
    r2 = intersect_points(poses, proj, [img[i] for i in two], [pid[i] for i in two], xy[two], np.full(2, 0.5))
    assert r2.dof[0] == 1 and r2.chi2_limit[0] == pytest.approx(chi2.ppf(0.999, 1))
    single = [p for p in res.point_ids if res.n_rays[idx[p]] == 1]
    for p in single:
        assert res.flag[idx[p]] == "single ray" and np.all(np.isnan(res.xyz[idx[p]]))
        assert np.all(np.isnan(res.cov[idx[p]])) and res.angle_deg[idx[p]] == 0.0


def test_rays_that_meet_behind_the_cameras_are_a_failure():
    """One camera at two exposures along the track, the first ray tilted back, the second forward: they
    diverge in front of the cameras and meet behind them."""
    ims, cal, poses, proj, pts = scene()
    cam = poses.camera_ids[1]
    i1, i2 = [i for i in range(len(poses)) if poses.camera_ids[i] == cam][:2]
    u = poses.center[i2] - poses.center[i1]
    u /= np.linalg.norm(u)
    n = poses.R[i1][:, 2]
    xy = []
    for i, tilt in ((i1, -0.3), (i2, 0.3)):
        P = poses.center[i] + 8.0 * (n + tilt * u)
        Xc = (P - poses.center[i]) @ poses.R[i]
        xy.append(proj.project(np.array([cam], dtype=object), Xc[None])[0])
    r = intersect_points(poses, proj, [poses.image_ids[i1], poses.image_ids[i2]], ["q", "q"], np.array(xy),
                         np.full(2, 0.5))
    assert r.flag[0] == "failed: no solution in front of the cameras" and np.all(np.isnan(r.xyz[0]))
    r = intersect_points(poses, proj, [poses.image_ids[i1], poses.image_ids[i2]], ["q", "q"], np.array(xy),
                         np.full(2, 0.5), IntersectOptions(min_angle_deg=90.0))
    assert r.flag[0] == f"failed: no solution in front of the cameras; weak intersection angle {r.angle_deg[0]:.2f} " \
                        "deg < 90"


def _perturbed(poses, e_traj, e_cal, ex_of, cam_of):
    """The poses moved by trajectory errors (K, 6) and calibration errors (camera -> 6) through G."""
    R, C = poses.R.copy(), poses.center.copy()
    for i in range(len(poses)):
        p = np.r_[e_traj[ex_of[i]], e_cal[cam_of[i]]]
        d = poses.G[i] @ p
        R[i] = exp_so3(d[:3]) @ R[i]
        C[i] = C[i] + d[3:]
    return R, C


@pytest.mark.parametrize("traj,cal", [(True, True), (True, False), (False, True), (False, False)])
def test_intersection_covariance_matches_monte_carlo(traj, cal):
    """Pixel noise and pose errors drawn from the stated covariances (correlated exposures,
    anisotropic per-camera calibrations); the spread of the intersections against the stated covariance,
    with each error source switched on alone or together. Bound from both sides: the mean NEES over
    points and draws within the 99.9 % chi-square interval."""
    ims, calib, poses, proj, pts = scene()
    img, pid, xy0 = observations(poses, pts, proj)
    opt = IntersectOptions(propagate_trajectory=traj, propagate_calibration=cal, tau_pos_s=10.0, tau_att_s=20.0)
    res0 = intersect_points(poses, proj, img, pid, xy0, np.full(len(xy0), 0.5), opt)
    idx = res0.index()
    keep = [p for p in res0.point_ids if res0.n_rays[idx[p]] >= 2]
    cams = sorted(set(poses.camera_ids))
    S_traj = trajectory_covariance(poses.exposure_time, poses.traj_sigma, 10.0, 20.0)
    Lt = np.linalg.cholesky(S_traj)
    rng = np.random.default_rng(17)
    nees, n = 0.0, 0
    stat, dof = 0.0, 0
    draws = 40
    for _ in range(draws):
        e_traj = (Lt @ rng.normal(size=len(S_traj))).reshape(-1, 6) if traj else np.zeros((len(S_traj) // 6, 6))
        e_cal = {c: (np.linalg.cholesky(calib.cameras[c].covariance) @ rng.normal(size=6) if cal else np.zeros(6))
                 for c in cams}
        R, C = _perturbed(poses, e_traj, e_cal, poses.exposure, poses.camera_ids)
        moved = replace(poses, R=R, center=C)
        xy = xy0 + rng.normal(0, 0.5, xy0.shape)
        res = intersect_points(moved, proj, img, pid, xy, np.full(len(xy), 0.5), opt)
        for p in keep:
            k = idx[p]
            e = res.xyz[k] - pts[int(p[1:])]
            nees += e @ np.linalg.solve(res0.cov[k], e)
            n += 3
            stat += res.chi2[k]
            dof += res.dof[k]
    lo, hi = chi2.ppf([0.0005, 0.9995], n) / n
    assert lo < nees / n < hi, (nees / n, lo, hi)
    # the points' chi-square statistics are always against the full stated model (image, trajectory and
    # calibration errors): they follow their distribution when all three are drawn, fall short otherwise
    lo, hi = chi2.ppf([0.0005, 0.9995], dof) / dof
    if traj and cal:
        assert lo < stat / dof < hi, (stat / dof, lo, hi)
    else:
        assert stat / dof < lo
    if traj or cal:
        assert np.all(np.linalg.eigvalsh(res0.cov[idx[keep[0]]] - res0.cov_image[idx[keep[0]]]) > -1e-12)
        assert np.trace(res0.cov[idx[keep[0]]]) > 1.5 * np.trace(res0.cov_image[idx[keep[0]]])
    else:
        np.testing.assert_allclose(res0.cov, res0.cov_image, equal_nan=True)


def test_chi_square_flags_a_blunder_weak_angle_and_a_point_behind():
    ims, cal, poses, proj, pts = scene()
    img, pid, xy = observations(poses, pts, proj)
    res0 = intersect_points(poses, proj, img, pid, xy, np.full(len(xy), 0.5))
    idx = res0.index()
    p = next(q for q in res0.point_ids if res0.n_rays[idx[q]] >= 3)
    bad = xy.copy()
    bad[pid.index(p)] += [40.0, -30.0]
    res = intersect_points(poses, proj, img, pid, bad, np.full(len(xy), 0.5))
    assert res.flag[idx[p]].startswith("rays meet badly (chi2 ")
    assert res.chi2[idx[p]] > res.chi2_limit[idx[p]]
    assert sum(bool(f) for f in res.flag) == sum(bool(f) for f in res0.flag) + 1
    opt = IntersectOptions(min_angle_deg=170.0)
    res = intersect_points(poses, proj, img, pid, xy, np.full(len(xy), 0.5), opt)
    k = idx[p]
    assert res.flag[k] == f"weak intersection angle {res.angle_deg[k]:.2f} deg < 170"
    assert 0 < res.angle_deg[k] < 170
    # a ray pair made to diverge (rays that meet behind the cameras: the test below)
    one = [i for i, q in enumerate(pid) if q == p][:2]
    bp = [pid[i] for i in one]
    bim = [img[i] for i in one]
    bxy = [xy[i].copy() for i in one]
    # mirror the second pixel about the image centre
    m = RIG.cameras[poses.camera_ids[poses.index()[bim[1]]]]
    bxy[1] = np.array([m.width, m.height]) - bxy[1]
    r = intersect_points(poses, proj, bim, bp, np.array(bxy), np.full(2, 0.5))
    assert r.flag[0].startswith("failed: ") or r.flag[0].startswith("rays meet badly")


def test_pose_parameter_covariance_layout():
    cal = calibration(offset=(0.0, 0.002))
    cal.cross[("cam1", "cam2")] = np.full((6, 6), 1e-9)
    poses = image_poses(images(T0 + np.array([3.0, 5.0]), ["cam1", "cam2"]), TRAJ, cal, time_sigma_s=0.0)
    ims = np.arange(4)  # e0_cam1, e0_cam2, e1_cam1, e1_cam2
    tc, cc, oc, S = pose_parameter_covariance(poses, ims, True, True, np.inf, np.inf)
    assert list(tc) == [0, 0, 6, 6] and list(cc) == [12, 18, 12, 18] and oc == 24 and S.shape == (25, 25)
    np.testing.assert_allclose(S[12:18, 12:18], cal.cameras["cam1"].covariance)
    np.testing.assert_allclose(S[18:24, 18:24], cal.cameras["cam2"].covariance)
    np.testing.assert_allclose(S[12:18, 18:24], 1e-9)
    np.testing.assert_allclose(S[18:24, 12:18], 1e-9)
    assert S[24, 24] == pytest.approx(0.002**2) and np.all(S[24, :24] == 0)
    np.testing.assert_allclose(S[:12, :12], trajectory_covariance(poses.exposure_time, poses.traj_sigma))
    # errors shared between the fed-back trajectory and the calibration (control-point feedback)
    rng = np.random.default_rng(9)
    poses.shared_rows = rng.normal(size=(2, 6, 20)) * 1e-3
    poses.shared_cov = np.diag(rng.uniform(0.5, 2.0, 20))
    poses.shared_cal_cols = {"cam2": 8}
    _, _, _, S2 = pose_parameter_covariance(poses, ims, True, True, np.inf, np.inf)
    X = poses.shared_rows.reshape(12, 20) @ poses.shared_cov[:, 8:14]
    np.testing.assert_allclose(S2[:12, 18:24], X)
    np.testing.assert_allclose(S2[18:24, :12], X.T)
    assert np.all(S2[:12, 12:18] == 0)  # cam1 shares nothing
    np.testing.assert_array_equal(np.delete(np.delete(S2, np.r_[18:24], 0), np.r_[18:24], 1),
                                  np.delete(np.delete(S, np.r_[18:24], 0), np.r_[18:24], 1))
    _, _, _, S3 = pose_parameter_covariance(poses, ims[2:], True, True, np.inf, np.inf)  # the second exposure
    np.testing.assert_allclose(S3[:6, 12:18], poses.shared_rows[1] @ poses.shared_cov[:, 8:14])
    poses.shared_rows = None
    tc, cc, oc, S = pose_parameter_covariance(poses, ims, False, True, np.inf, np.inf)
    assert list(tc) == [-1] * 4 and list(cc) == [0, 6, 0, 6] and oc == 12
    tc, cc, oc, S = pose_parameter_covariance(poses, ims, True, False, np.inf, np.inf)
    assert list(cc) == [-1] * 4 and oc == -1 and S.shape == (12, 12)


def test_ground_point_on_a_plane_and_its_covariance_by_monte_carlo():
    cal = calibration()
    ims = images([T0 + 6.0])
    poses = image_poses(ims, TRAJ, cal)
    proj = Projector(RIG.cameras)
    plane = GroundPlane.height(-1.5, 0.01)
    np.testing.assert_allclose(plane.unit_normal(), [0, 0, 1])
    assert GroundPlane((0, 0, 2.0)).unit_normal()[2] == 1.0
    # a point on the ground 5 m beside the cart, seen by the camera that looks at it best
    X = poses.body_position[0] + np.array([3.0, -4.0, 0.0])
    X[2] = -1.5
    best, xy = None, None
    for i, c in enumerate(ims.camera_ids):
        Xc = (X - poses.center[i]) @ poses.R[i]
        uv = proj.project(np.array([c], dtype=object), Xc[None])[0]
        m = RIG.cameras[c]
        if np.isfinite(uv).all() and 0 < uv[0] < m.width and 0 < uv[1] < m.height:
            best, xy = i, uv
            break
    assert best is not None
    g = intersect_ground(poses, proj, ims.ids[best], xy, 0.5, plane)
    np.testing.assert_allclose(g.xyz, X, atol=1e-6)
    assert g.flag == "" and g.range_m == pytest.approx(np.linalg.norm(X - poses.center[best]), rel=1e-9)
    assert g.s == pytest.approx(((X - poses.center[best]) @ poses.R[best])[2], rel=1e-9)
    rng = np.random.default_rng(3)
    ex = poses.exposure
    St = np.diag(np.r_[SIG_ENU, SIG_RPY] ** 2)
    nees, draws = 0.0, 300
    for _ in range(draws):
        e_t = {0: rng.multivariate_normal(np.zeros(6), St)}
        e_c = {c: rng.multivariate_normal(np.zeros(6), cal.cameras[c].covariance) for c in set(ims.camera_ids)}
        R, C = _perturbed(poses, e_t, e_c, ex, ims.camera_ids)
        moved = replace(poses, R=R, center=C)
        pl = GroundPlane.height(-1.5 + rng.normal(0, 0.01))
        gi = intersect_ground(moved, proj, ims.ids[best], xy + rng.normal(0, 0.5, 2), 0.5, pl)
        e = gi.xyz - X
        nees += e @ np.linalg.pinv(g.cov, rcond=1e-10, hermitian=True) @ e
    # the covariance of a point on a plane has rank 3 here (the plane's height sigma is the third axis)
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * draws) / (3 * draws)
    assert lo < nees / (3 * draws) < hi
    # a ray that looks up misses the ground; one nearly parallel to it grazes
    up = intersect_ground(poses, proj, ims.ids[best], xy, 0.5, GroundPlane.height(50.0))
    assert up.flag == "failed: ray does not meet the ground surface in front of the camera"
    graze = intersect_ground(poses, proj, ims.ids[best], xy, 0.5, plane, max_incidence_deg=1.0)
    assert graze.flag == f"grazing ray: incidence {graze.incidence_deg:.1f} deg > 1"


def test_stand_in_calibration_draws_its_stated_sigmas():
    truth = SystemCalibration({f"c{k}": CameraCalibration(Rigid3(exp_so3([0.1 * k, 0.2, -0.3]), [0.1, k, 0.3]))
                               for k in range(60)})
    same = stand_in_calibration(truth, seed=None)
    for cid, c in same.cameras.items():
        np.testing.assert_allclose(c.body_from_cam.R, truth.cameras[cid].body_from_cam.R, atol=1e-12)
        np.testing.assert_allclose(c.body_from_cam.t, truth.cameras[cid].body_from_cam.t, atol=1e-12)
    sc = stand_in_calibration(truth, sigma_lever_m=0.02, sigma_boresight_deg=0.05, seed=4)
    sig = np.r_[np.full(3, 0.02), np.full(3, np.radians(0.05))]
    z = []
    for cid, c in sc.cameras.items():
        np.testing.assert_allclose(c.covariance, np.diag(sig**2))
        l0, o0 = calibration_from_body_from_cam(truth.cameras[cid].body_from_cam)
        l1, o1 = calibration_from_body_from_cam(c.body_from_cam)
        z.append(np.r_[l1 - l0, o1 - o0] / sig)
    z = np.array(z)
    lo, hi = chi2.ppf([0.0005, 0.9995], z.size) / z.size
    assert lo < np.mean(z**2) < hi
    assert abs(z.mean()) < 4 / np.sqrt(z.size)
    assert sc.method == "stand-in" and "0.02 m, 0.05 deg (seed 4)" in sc.meta["note"]
    other = stand_in_calibration(truth, seed=5)
    assert not np.allclose(other.cameras["c1"].body_from_cam.t, stand_in_calibration(truth, seed=4).cameras["c1"]
                           .body_from_cam.t)


def _result(flags, chi2_=None, dof=None, xyz=None, cameras="project cameras.json"):
    n = len(flags)
    pts = SimpleNamespace(point_ids=[f"p{i}" for i in range(n)], flag=list(flags),
                          xyz=np.zeros((n, 3)) if xyz is None else xyz,
                          chi2=np.asarray(chi2_ if chi2_ is not None else np.zeros(n), float),
                          dof=np.asarray(dof if dof is not None else np.ones(n), float))
    return SimpleNamespace(points=pts, summary={"calibration": "cal.json", "cameras": cameras},
                           project=SimpleNamespace(meta={"files": {"observations": "obs.csv", "cameras": "cams.json"}}))


def test_a_run_that_measured_nothing_is_refused_with_its_reasons(tmp_path):
    refuse_if_nothing_measured(_result(["single ray", ""]), tmp_path)  # one usable point: a result
    with pytest.raises(InputError, match="no measurements of the project's images"):
        refuse_if_nothing_measured(_result([]), tmp_path)
    flags = ["single ray", "single ray", "rays meet badly (chi2 900.0 > 16.3, dof 3)",
             "failed: no solution in front of the cameras", "weak intersection angle 0.50 deg < 2"]
    with pytest.raises(NothingMeasuredError) as e:
        refuse_if_nothing_measured(_result(flags, chi2_=[0, 0, 900.0, 0, 0], dof=[1, 1, 4, 1, 1]), tmp_path)
    msg = str(e.value)
    assert msg.startswith("no usable point: all 5 of 5 points are flagged — 2 × single ray (e.g. 'single ray'): ")
    assert f"measured in one image only ({tmp_path / 'obs.csv'})" in msg
    assert "1 × rays meet badly (e.g. 'rays meet badly (chi2 900.0 > 16.3, dof 3)'); the residuals are a " \
           "median 15 times their stated sigmas: " in msg
    assert "1 × failed (e.g. 'failed: no solution in front of the cameras'): " in msg
    assert f"the intrinsics ({tmp_path / 'cams.json'}, the project's own; a field adjustment's cameras.json " \
           "goes in with --cameras)" in msg
    assert "check the lever arms/boresights (cal.json)" in msg
    assert "1 × weak intersection angle (e.g. 'weak intersection angle 0.50 deg < 2'): the rays are nearly " \
           "parallel" in msg
    assert msg.endswith(". Nothing written.")
    # non-finite coordinates are not usable either, flag or not; other cameras files are named as given
    with pytest.raises(NothingMeasuredError, match=r"all 1 of 1 .* \(other.json\)"):
        refuse_if_nothing_measured(_result(["rays meet badly"], chi2_=[4.0], dof=[1], xyz=np.full((1, 3), np.nan),
                                           cameras="other.json"), tmp_path)
    with pytest.raises(NothingMeasuredError):
        refuse_if_nothing_measured(_result([""], xyz=np.full((1, 3), np.nan)), tmp_path)


def test_best_pass_keeps_each_points_longest_pass():
    from mmsba.georef.run import best_pass

    pid = ["a", "a", "b", "a", "b", "a", "a", "c"]
    t = np.array([0.0, 1.0, 5.0, 50.0, 5.5, 51.0, 52.0, 9.0])
    keep, dropped = best_pass(pid, t, gap_s=10.0)
    assert list(keep) == [False, False, True, True, True, True, True, True]
    assert dropped == {"a": 2}
    keep, dropped = best_pass(pid, t, gap_s=100.0)
    assert keep.all() and dropped == {}
    keep, dropped = best_pass(pid, t, gap_s=49.0)  # a jump of exactly 49 s is one pass
    assert list(keep) == [True] * 8 and dropped == {}
    keep, dropped = best_pass(["a", "a", "a", "a"], np.array([10.0, 0.0, 11.0, 1.0]), 5.0)  # unsorted times
    assert list(keep) == [False, True, False, True]  # a tie: the earlier pass
    assert dropped == {"a": 2}


def _chain(traj: Trajectory, seed: int = 5, n: int = 15, shared_q: int = 0, cal: SystemCalibration | None = None):
    """A smoother-like error chain on ``traj`` (epochs every 1 s, random SPD covariances and gains), optionally
    with a shared part of ``shared_q`` parameters whose first six are camera cam0's calibration errors."""
    from mmsba.io.poses_shared import CAL_PARAMS
    from mmsba.io.trajectory_cov import SharedPart, TrajectoryCovariance

    rng = np.random.default_rng(seed)
    t = np.arange(traj.t_start, traj.t_end + 1e-9, 1.0)
    M = len(t)
    G = rng.normal(size=(M, n, n)) * 0.05
    P = G @ np.swapaxes(G, 1, 2) + 1e-4 * np.eye(n)
    B = 0.9 * np.eye(n) + 0.02 * rng.normal(size=(M - 1, n, n))
    r = FRAME.ecef_from_enu(traj.interpolate(t).position)
    shared = None
    if shared_q:
        cam = next(iter(cal.cameras))
        lever, opk = calibration_from_body_from_cam(cal.cameras[cam].body_from_cam)
        names = [f"cal:{cam}:{p}" for p in CAL_PARAMS] + [f"x{k}" for k in range(shared_q - 6)]
        A = rng.normal(size=(shared_q, shared_q))
        shared = SharedPart(0.01 * rng.normal(size=(M, 6, shared_q)), A @ A.T * 1e-4, names,
                            {cam: np.concatenate([lever, opk]), "not-a-camera": np.zeros(6)})
    return TrajectoryCovariance(t, P, B, r, shared=shared)


def test_parameter_transform_inverts_the_pose_error_of_a_parameter_change():
    """[δp, ε] of a small change of (E, N, U, roll, pitch, heading), ε the world-frame rotation vector of
    world_from_body (the chain's convention), mapped back by the transform gives the change."""
    from mmsba.georef.poses import _parameter_transform

    rng = np.random.default_rng(2)
    s = TRAJ.interpolate(T0 + np.array([1.3, 7.9, 15.2, 22.0]))
    T = _parameter_transform(TRAJ, s.position, s.rpy)
    for _ in range(5):
        # metres of position: the local level turns with it (~1.6e-7 rad/m), which the transform must undo
        d = rng.normal(size=(len(s.position), 6)) * np.r_[np.full(3, 10.0), np.full(3, 1e-5)]
        R0 = TRAJ.world_from_body_at(s.position, s.rpy)
        R1 = TRAJ.world_from_body_at(s.position + d[:, :3], s.rpy + d[:, 3:])
        pose_err = np.hstack([d[:, :3], log_so3(R1 @ np.swapaxes(R0, 1, 2))])
        back = np.einsum("kij,kj->ki", T, pose_err)  # second-order terms: < 1e-9 rad here
        np.testing.assert_allclose(back[:, :3], d[:, :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(back[:, 3:], d[:, 3:], rtol=0, atol=1e-8)


def test_chain_parameter_covariance_is_the_transformed_pose_covariance_and_refuses_a_foreign_chain():
    from mmsba.georef.poses import _parameter_transform, chain_parameter_covariance

    chain = _chain(TRAJ)
    times = T0 + np.array([2.25, 2.75, 11.0, 19.6])
    s = TRAJ.interpolate(times)
    out = chain_parameter_covariance(chain, TRAJ, times, s.position, s.rpy)
    C = chain.pose_covariance(times, FRAME.ecef_from_world.T)
    T = _parameter_transform(TRAJ, s.position, s.rpy)
    K = len(times)
    ref = np.zeros((6 * K, 6 * K))
    for i in range(K):
        for j in range(K):
            ref[6 * i:6 * i + 6, 6 * j:6 * j + 6] = T[i] @ C[6 * i:6 * i + 6, 6 * j:6 * j + 6] @ T[j].T
    np.testing.assert_allclose(out, ref, rtol=1e-10, atol=1e-14)
    assert np.abs(ref[:6, 6:12]).max() > 0.1 * np.abs(ref[:6, :6]).max()  # epochs correlated: a real test
    foreign = replace(chain, r_ecef=chain.r_ecef + np.array([0.0, 0.0, 0.01]))
    with pytest.raises(ValueError, match="does not belong"):
        chain_parameter_covariance(foreign, TRAJ, times, s.position, s.rpy)
    near = replace(chain, r_ecef=chain.r_ecef + np.array([0.0, 0.0, 2e-4]))  # within the 1 mm tolerance
    np.testing.assert_allclose(chain_parameter_covariance(near, TRAJ, times, s.position, s.rpy), out)


def test_chain_shared_rows_map_the_shared_errors_to_trajectory_parameters():
    from mmsba.georef.poses import _parameter_transform, chain_shared_rows

    cal = calibration()
    times = T0 + np.array([3.1, 9.0, 17.4])
    s = TRAJ.interpolate(times)
    assert chain_shared_rows(_chain(TRAJ), TRAJ, cal, times, s.position, s.rpy) is None
    chain = _chain(TRAJ, shared_q=9, cal=cal)
    rows, cov, cols = chain_shared_rows(chain, TRAJ, cal, times, s.position, s.rpy)
    F = chain.shared_factor(times, FRAME.ecef_from_world.T).reshape(len(times), 6, 9)
    T = _parameter_transform(TRAJ, s.position, s.rpy)
    np.testing.assert_allclose(rows, np.einsum("kij,kjq->kiq", T, F), rtol=1e-12, atol=1e-16)
    assert rows.shape == (3, 6, 9) and np.abs(rows).max() > 0
    np.testing.assert_array_equal(cov, chain.shared.cov)
    cam = next(iter(cal.cameras))
    assert cols == {cam: 0}  # the camera's first calibration column; a camera not in the calibration left out
    wrong = replace(chain, shared=replace(chain.shared, calibration={cam: chain.shared.calibration[cam] + 1e-6}))
    with pytest.raises(ValueError, match="other lever-arm/boresight values"):
        chain_shared_rows(wrong, TRAJ, cal, times, s.position, s.rpy)
