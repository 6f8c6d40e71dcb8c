"""Direct georeferencing: intersection, error propagation, ground intersection and flags.

Truth comes from the seeded simulator (open-sky survey, object distances ~6-10 m). Tolerances are
chi-square bounds of the normalized errors, never guessed metres.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from mmsba.georef.camera_proj import Projector
from mmsba.georef.ground import GroundPlane, intersect_ground
from mmsba.georef.intersect import IntersectOptions, intersect_points
from mmsba.georef.poses import image_poses, trajectory_covariance
from mmsba.georef.run import DGOptions, georeference
from mmsba.georef.stand_in import stand_in_calibration
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.images import Images
from mmsba.sim.scenario import SimOptions, run_simulation
from mmsba.trajectory import Trajectory

ALPHA = 0.001  # two-sided false-failure rate of the chi-square bounds


def chi2_bounds(dof: int) -> tuple[float, float]:
    return chi2.ppf(ALPHA / 2, dof) / dof, chi2.ppf(1 - ALPHA / 2, dof) / dof


def truth_calibration(sim) -> SystemCalibration:
    return SystemCalibration({c: CameraCalibration(p) for c, p in sim.rig.body_from_cam.items()}, "truth")


def nees_vs_truth(result, sim) -> np.ndarray:
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    pts = result.points
    e = pts.xyz - np.array([truth[p] for p in pts.point_ids])
    return np.array([x @ np.linalg.solve(c, x) / 3 for x, c in zip(e, pts.cov, strict=True)]), e


@pytest.fixture(scope="module")
def sims():
    # no trigger jitter: these tests check the geometry against the true trajectory at the image times
    return [run_simulation(SimOptions("survey", seed, indoor_minutes=0.0, trigger_jitter_s=0.0)) for seed in (0, 1, 2)]


def test_perfect_geometry_errors_at_image_noise_level(sims):
    """True trajectory, calibration and intrinsics: errors are image noise only, independent between
    points, so 3 n * mean NEES is chi-square with 3 n dof; RMS matches the image-only prediction."""
    nees, sq, pred = [], [], []
    for sim in sims:
        proj = replace(sim.project, trajectory=sim.true_trajectory, trajectory_cov=None)
        r = georeference(proj, truth_calibration(sim), sim.rig.cameras,
                         DGOptions(IntersectOptions(), check_roles=("check", "control")))
        assert r.summary["counts"]["intersected"] == len(sim.truth_points)
        v, e = nees_vs_truth(r, sim)
        nees.append(v)
        sq.append(np.sum(e**2, 1))
        pred.append(np.einsum("pii->p", r.points.cov_image))
        np.testing.assert_allclose(r.points.cov, r.points.cov_image)  # no sigmas: nothing to propagate
        assert not any(r.points.flag)
    nees, sq, pred = map(np.concatenate, (nees, sq, pred))
    lo, hi = chi2_bounds(3 * len(nees))
    assert lo < nees.mean() < hi and 0.5 < nees.mean() < 2.0
    rms, rms_pred = np.sqrt(sq.mean()), np.sqrt(pred.mean())
    assert rms < 0.005  # millimetres at 0.5 px and ~8 m, against centimetres from the POS
    assert 0.7 < rms / rms_pred < 1.4


@pytest.fixture(scope="module")
def pos_runs(sims):
    """Trajectories from the navigation filter (errors not drawn from any model DG assumes; DG uses the
    smoother's error chain) and a stand-in calibration with errors drawn from its stated sigmas; the
    "independent" run drops the chain and treats the exposures' errors as independent."""
    out = []
    for k, sim in enumerate(sims):
        cal = stand_in_calibration(truth_calibration(sim), 0.01, 0.02, seed=10 + k)
        runs = {}
        for name, (it, chain) in {
                "on": (IntersectOptions(), True),
                "off": (IntersectOptions(propagate_trajectory=False, propagate_calibration=False), True),
                "independent": (IntersectOptions(tau_pos_s=0.0, tau_att_s=0.0), False)}.items():
            runs[name] = georeference(sim.project, cal, sim.rig.cameras,
                                      DGOptions(it, ("check", "control"), use_trajectory_chain=chain))
        out.append((sim, runs))
    return out


@pytest.mark.slow
def test_propagation_makes_sigmas_consistent(pos_runs):
    """With trajectory and calibration propagation the stated sigmas match the actual errors (mean
    NEES in [0.5, 2]); image sigmas alone are far too optimistic."""
    on = np.concatenate([nees_vs_truth(r["on"], s)[0] for s, r in pos_runs])
    off = np.concatenate([nees_vs_truth(r["off"], s)[0] for s, r in pos_runs])
    assert 0.5 < on.mean() < 2.0
    assert off.mean() > 50.0  # ~cm POS errors against ~mm image-only sigmas
    # the chi-square test of the rays with the stated model flags about alpha of the points
    flags = sum(sum(bool(f) for f in r["on"].points.flag) for _, r in pos_runs)
    n = sum(len(r["on"].points.flag) for _, r in pos_runs)
    assert flags <= max(2, 5 * 0.001 * n)


@pytest.fixture(scope="module")
def outage_runs():
    """A 2-minute indoor GNSS outage (pure INS smoothing): there the trajectory errors dominate DG and are
    shared by every exposure of a point; DG with the smoother's chain, and with independent exposures."""
    out = []
    for seed in (0, 1):
        sim = run_simulation(SimOptions("survey", seed, indoor_minutes=2.0))
        cal = stand_in_calibration(truth_calibration(sim), 0.002, 0.01, seed=20 + seed)
        runs = {name: georeference(sim.project, cal, sim.rig.cameras,
                                   DGOptions(it, ("check", "control"), pass_gap_s=20.0, max_range_m=9.0,
                                             write_ply=False, use_trajectory_chain=chain))
                for name, (it, chain) in {"on": (IntersectOptions(), True),
                                          "independent": (IntersectOptions(tau_pos_s=0.0, tau_att_s=0.0),
                                                          False)}.items()}
        out.append((sim, runs))
    return out


@pytest.mark.slow
def test_shared_trajectory_errors_are_not_averaged_away(outage_runs):
    """Treating the exposures' trajectory errors as independent under-states the point sigmas where the
    trajectory errors dominate (in the outage); the smoother's chain keeps them honest."""
    on = np.concatenate([nees_vs_truth(r["on"], s)[0] for s, r in outage_runs])
    ind = np.concatenate([nees_vs_truth(r["independent"], s)[0] for s, r in outage_runs])
    ok = np.isfinite(on) & np.isfinite(ind)
    on, ind = on[ok], ind[ok]
    assert 0.5 < on.mean() < 2.0
    assert ind.mean() > 2.0 * on.mean()
    assert ind.mean() > 2.0


def test_scale_s_is_depth_along_the_ray(perfect):
    sim, poses, proj = perfect
    obs = sim.project.observations
    pts = intersect_points(poses, proj, obs.image_ids, obs.point_ids, obs.xy, np.full(len(obs), 0.5))
    for j in range(0, len(pts.ray_obs), 97):
        k, i, p = pts.ray_obs[j], pts.ray_image[j], pts.ray_point[j]
        Xc = poses.world_from_cam(i).inverse().apply(pts.xyz[p])
        assert pts.ray_s[j] == pytest.approx(Xc[2])
        ray = proj.unproject(np.array([poses.camera_ids[i]], dtype=object), obs.xy[k][None])[0]
        # Eq. (1): X = world_from_cam (s * ray_cam) with ray_cam at z = 1, off by the ray's residual only
        X = poses.world_from_cam(i).apply(pts.ray_s[j] * ray / ray[2])
        miss = np.linalg.norm(pts.ray_residual[j]) / 1275.0 * pts.ray_range[j]
        assert np.linalg.norm(X - pts.xyz[p]) == pytest.approx(miss, rel=0.2, abs=2e-4)
    assert 4.0 < np.median(pts.object_distance) < 12.0


def test_trajectory_covariance_limits():
    t = np.array([0.0, 1.0, 100.0])
    sig = np.tile([0.02, 0.02, 0.03, 1e-4, 1e-4, 3e-4], (3, 1))
    full = trajectory_covariance(t, sig, np.inf, np.inf).reshape(3, 6, 3, 6)
    ind = trajectory_covariance(t, sig, 0.0, 0.0).reshape(3, 6, 3, 6)
    gm = trajectory_covariance(t, sig, 30.0, 60.0).reshape(3, 6, 3, 6)
    assert full[0, 2, 2, 2] == pytest.approx(0.03**2) and ind[0, 2, 1, 2] == 0.0
    assert gm[0, 0, 1, 0] == pytest.approx(0.02**2 * np.exp(-1 / 30))
    assert gm[0, 0, 0, 1] == 0.0  # components independent


@pytest.fixture(scope="module")
def perfect(sims):
    sim = sims[0]
    p = sim.project
    poses = image_poses(p.images, Trajectory(sim.true_trajectory, p.field.frame), truth_calibration(sim))
    return sim, poses, Projector(sim.rig.cameras)


def test_single_ray_on_the_wall_plane(perfect):
    """Every single measurement of a wall point intersected with the (true) wall plane: with perfect
    geometry the in-plane errors are image noise, chi-square with 2 dof per ray."""
    sim, poses, proj = perfect
    obs = sim.project.observations
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    stat = []
    for k in range(0, len(obs), 7):
        X0 = truth[obs.point_ids[k]]
        n = np.array([0.0, np.sign(X0[1]), 0.0])  # street walls at N = +-6 m
        g = intersect_ground(poses, proj, obs.image_ids[k], obs.xy[k], 0.5, GroundPlane(tuple(n), float(n @ X0)))
        if g.flag:
            continue
        e = g.xyz - X0
        assert abs(n @ e) < 1e-9  # on the plane
        assert g.s > 0 and g.range_m > 1.0
        stat.append(e @ np.linalg.pinv(g.cov, rcond=1e-10, hermitian=True) @ e)
    stat = np.array(stat)
    lo, hi = chi2_bounds(2 * len(stat))
    assert len(stat) > 100 and lo < stat.mean() / 2 < hi


def test_ground_height_and_misses(perfect):
    sim, poses, proj = perfect
    i = next(k for k, c in enumerate(poses.camera_ids) if c == "cam1")
    h = float(poses.center[i, 2]) - 1.5
    cam = sim.rig.cameras["cam1"]
    below = np.array([cam.width / 2, cam.height - 50.0])  # lower image edge looks down ~ 38 deg
    g = intersect_ground(poses, proj, poses.image_ids[i], below, 0.5, GroundPlane.height(h, 0.01))
    assert g.flag == "" and g.xyz[2] == pytest.approx(h)
    assert np.sqrt(g.cov[2, 2]) > 0.009  # the height sigma goes into U
    above = np.array([cam.width / 2, 50.0])  # looks up: never meets a plane below the camera
    assert intersect_ground(poses, proj, poses.image_ids[i], above, 0.5, GroundPlane.height(h)).flag.startswith(
        "failed")


def test_single_ray_points_use_the_ground_option(sims):
    sim = sims[0]
    obs = sim.project.observations
    first = [k for k, p in enumerate(obs.point_ids) if p == "K001"][:1]
    keep = np.array([p != "K001" or k in first for k, p in enumerate(obs.point_ids)])
    proj = replace(sim.project, observations=obs.subset(keep), trajectory=sim.true_trajectory, trajectory_cov=None)
    X0 = sim.truth_points.xyz[sim.truth_points.ids.index("K001")]
    r = georeference(proj, truth_calibration(sim), sim.rig.cameras,
                     DGOptions(IntersectOptions(), ground_height_m=float(X0[2])))
    k = r.points.index()["K001"]
    assert r.points.n_rays[k] == 1 and r.points.method[k].startswith("ground")
    assert r.points.xyz[k, 2] == pytest.approx(X0[2]) and r.summary["counts"]["ground"] == 1
    r2 = georeference(proj, truth_calibration(sim), sim.rig.cameras)
    assert r2.points.flag[r2.points.index()["K001"]] == "single ray"
    assert np.isnan(r2.points.xyz[r2.points.index()["K001"]]).all()


def test_bad_rays_and_weak_angles_are_flagged(perfect):
    sim, poses, proj = perfect
    obs = sim.project.observations
    sig = np.full(len(obs), 0.5)
    xy = obs.xy.copy()
    k = obs.point_ids.index("K003")
    xy[k] += [12.0, -9.0]  # a 15 px blunder in one ray
    res = intersect_points(poses, proj, obs.image_ids, obs.point_ids, xy, sig)
    idx = res.index()
    assert res.flag[idx["K003"]].startswith("rays meet badly")
    assert sum(bool(f) for f in res.flag) <= 2
    # two images of (almost) the same pose: the rays are parallel
    i = poses.index()[obs.image_ids[k]]
    images = Images([obs.image_ids[k], "twin"], [poses.camera_ids[i]] * 2,
                    np.array([poses.exposure_time[poses.exposure[i]]] * 2) + [0.0, 0.01])
    p2 = image_poses(images, Trajectory(sim.true_trajectory, sim.project.field.frame), truth_calibration(sim))
    r2 = intersect_points(p2, proj, images.ids, ["K003", "K003"], np.vstack([obs.xy[k], obs.xy[k]]),
                          np.array([0.5, 0.5]))
    assert "weak intersection angle" in r2.flag[0]
    # the very same ray twice (same pose, same pixel): singular, flagged as failed, not an exception
    images = Images([obs.image_ids[k], "twin"], [poses.camera_ids[i]] * 2,
                    np.array([poses.exposure_time[poses.exposure[i]]] * 2))
    p3 = image_poses(images, Trajectory(sim.true_trajectory, sim.project.field.frame), truth_calibration(sim))
    r3 = intersect_points(p3, proj, images.ids, ["K003", "K003"], np.vstack([obs.xy[k], obs.xy[k]]),
                          np.array([0.5, 0.5]))
    assert r3.flag[0].startswith("failed"), r3.flag[0]
    assert np.isnan(r3.xyz[0]).all()


def test_projected_crs_columns(tmp_path, sims):
    from mmsba.geometry.frames import ProjectedCRS
    from mmsba.georef.run import write_dg
    from mmsba.io.csvtable import read_csv

    sim = sims[0]
    r = georeference(sim.project, truth_calibration(sim), sim.rig.cameras)
    write_dg(r, tmp_path, write_ply=False)
    t = read_csv(tmp_path / "points.csv", ["E", "N", "U", "easting", "northing", "height"])
    enu = t.numbers(["E", "N", "U"])
    back = ProjectedCRS(sim.project.field.crs_epsg).enu_from_projected(sim.project.field.frame,
                                                                       t.numbers(["easting", "northing", "height"]))
    np.testing.assert_allclose(back, enu, atol=1e-4)
    s_enu, s_crs = t.numbers(["sigma_E", "sigma_N", "sigma_U"]), t.numbers(["sigma_easting", "sigma_northing",
                                                                          "sigma_height"])
    np.testing.assert_allclose(s_crs, s_enu, rtol=0.02)  # TM grid near the origin: nearly the same axes
    assert (tmp_path / "dg.json").is_file() and (tmp_path / "checkpoints.csv").is_file()


@pytest.mark.slow
def test_first_order_propagation_matches_monte_carlo(sims):
    """Draw trajectory errors (exposures correlated) and calibration errors (shared per camera) from
    their stated covariances, rebuild every pose from the drawn parameters by the forward model (not
    the Jacobians), re-intersect noise-free measurements: the scatter of the points matches the
    propagated covariance (chi-square bound of the normalized errors)."""
    from mmsba.geometry.rigid import body_from_cam_from_calibration, calibration_from_body_from_cam
    from mmsba.georef.intersect import pose_parameter_covariance

    sim = sims[0]
    p = sim.project
    traj = Trajectory(p.trajectory, p.field.frame)
    cal = stand_in_calibration(truth_calibration(sim), 0.01, 0.05, seed=None)
    poses = image_poses(p.images, traj, cal)
    proj = Projector(sim.rig.cameras)
    obs = p.observations
    pick = {"K002", "K005", "K009", "C013"}
    sel = np.array([q in pick for q in obs.point_ids])
    ids = [obs.image_ids[k] for k in np.flatnonzero(sel)]
    pts = [obs.point_ids[k] for k in np.flatnonzero(sel)]
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    idx = poses.index()
    im = np.array([idx[i] for i in ids])
    cams = np.asarray(poses.camera_ids, dtype=object)[im]
    Xc = np.einsum("nji,nj->ni", poses.R[im], np.array([truth[q] for q in pts]) - poses.center[im])
    xy = proj.project(cams, Xc)  # exact at the nominal poses
    sig = np.full(len(xy), 0.5)
    opt = IntersectOptions(tau_pos_s=30.0, tau_att_s=60.0)
    base = intersect_points(poses, proj, ids, pts, xy, sig, opt)
    pred = base.cov - base.cov_image

    allimg = np.arange(len(poses))
    tc, cc, _, S = pose_parameter_covariance(poses, allimg, True, True, 30.0, 60.0)
    L = np.linalg.cholesky(S + 1e-18 * np.eye(len(S)))
    sample = traj.interpolate(poses.exposure_time)
    ex_of_col = {c: k for k, c in zip(poses.exposure, tc, strict=True)}
    cams_all = np.asarray(poses.camera_ids, dtype=object)
    rng = np.random.default_rng(7)
    stats = []
    for _ in range(150):
        z = L @ rng.normal(size=len(S))
        dtraj = np.zeros((len(poses.exposure_time), 6))
        for c, k in ex_of_col.items():
            dtraj[k] = z[c:c + 6]
        Rwb = traj.world_from_body_at(sample.position + dtraj[:, :3], sample.rpy + dtraj[:, 3:])
        bfc = {}
        for cid, c0 in cal.cameras.items():
            col = cc[np.flatnonzero(cams_all == cid)[0]]
            lever, opk = calibration_from_body_from_cam(c0.body_from_cam)
            q = np.concatenate([lever, opk]) + z[col:col + 6]
            bfc[cid] = body_from_cam_from_calibration(q[:3], *q[3:])
        R = np.array([Rwb[k] @ bfc[c].R for k, c in zip(poses.exposure, poses.camera_ids, strict=True)])
        C = np.array([sample.position[k] + dtraj[k, :3] + Rwb[k] @ bfc[c].t
                      for k, c in zip(poses.exposure, poses.camera_ids, strict=True)])
        r = intersect_points(replace(poses, R=R, center=C), proj, ids, pts, xy, sig, opt)
        for j in range(len(r.point_ids)):
            e = r.xyz[j] - base.xyz[j]
            stats.append(e @ np.linalg.solve(pred[j], e))
    stats = np.array(stats).reshape(150, -1)
    # points share the draws, so test each point's 150 independent samples on its own
    lo, hi = chi2_bounds(3 * 150)
    for j in range(stats.shape[1]):
        assert lo < stats[:, j].mean() / 3 < hi, (base.point_ids[j], stats[:, j].mean() / 3)


def test_pose_jacobian_matches_the_forward_model(sims):
    """Every image's 6x12 Jacobian (camera rotation vector in the world frame and centre, w.r.t. the
    trajectory's E, N, U, roll, pitch, heading and the calibration's lever arm and omega, phi, kappa)
    against central differences of the forward model R = R_wb R_bc, C = p + R_wb t_bc. A flipped sign
    of the lever-arm coupling or a transposed rotation is off by the size of the term, far beyond
    the difference error (< 1e-8). The cart is nearly level, so R_wb is nearly a half-turn (symmetric):
    a transposed R_wb shows only through roll and pitch (~2e-5 here), still 100x the tolerance."""

    sim = sims[1]
    p = sim.project
    traj = Trajectory(p.trajectory, p.field.frame)
    cal = truth_calibration(sim)
    # exposures in turns: a level cart heading along a map axis has a symmetric R_wb (a 180° turn),
    # under which a transposed rotation would go unseen
    heading = traj.interpolate(p.images.time).rpy[:, 2]
    oblique = np.flatnonzero(np.abs(np.sin(2 * heading)) > 0.5)
    pick = list(oblique[:: max(1, len(oblique) // 12)][:12])
    images = Images([p.images.ids[i] for i in pick], [p.images.camera_ids[i] for i in pick], p.images.time[pick])
    poses = image_poses(images, traj, cal)
    sample = traj.interpolate(poses.exposure_time)
    assert len({c for c in images.camera_ids}) >= 4  # several boresights and lever arms

    from tests.test_georef_units import forward_pose_jacobian

    for i, cid in enumerate(images.camera_ids):
        k = poses.exposure[i]
        R0, C0, J = forward_pose_jacobian(traj, cal, sample.position[k], sample.rpy[k], cid)
        np.testing.assert_allclose(R0, poses.R[i], atol=1e-12)
        np.testing.assert_allclose(C0, poses.center[i], atol=1e-9)
        np.testing.assert_allclose(poses.G[i], J, atol=2e-7, rtol=0, err_msg=f"image {images.ids[i]}")
