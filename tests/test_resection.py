"""`mmsba resect` on simulated survey images against the truth: body-pose NEES (image noise + control
survey + an injected calibration error with its stated covariance), data snooping of a blunder,
collinear control points, the P3P ambiguity settled by the predicted pose, rig vs single-image
resection, and poses.csv round trip and bad input."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from mmsba.geometry.rigid import body_from_cam_from_calibration, calibration_from_body_from_cam
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.errors import InputError
from mmsba.io.poses import pose_table, read_poses, write_poses
from mmsba.resection import ResectOptions, resect_project
from mmsba.resection.model import ExposureModel, fit_pose, pose_difference
from mmsba.resection.run import _groups, _Resector, predicted_pose
from mmsba.sim.scenario import SimOptions, run_simulation
from mmsba.trajectory import Trajectory

CAL_SIGMA = np.r_[np.full(3, 0.005), np.full(3, np.radians(0.01))]  # stated (and injected) calibration sigmas


def _calibration(sim, rng):
    """True body_from_cam plus an error drawn from the stated covariance (the upstream stage's output)."""
    cams = {}
    for c, T in sim.rig.body_from_cam.items():
        lever, opk = calibration_from_body_from_cam(T)
        p = np.r_[lever, opk] + rng.normal(0, CAL_SIGMA)
        cams[c] = CameraCalibration(body_from_cam_from_calibration(p[:3], *p[3:]), np.diag(CAL_SIGMA**2))
    return SystemCalibration(cams, "injected")


def _small(sim, n_exposures=40):
    """The project cut to its first ``n_exposures`` exposures that see control points."""
    p = sim.project
    t = np.unique(p.images.time)
    keep_t = set(t[: 3 * n_exposures])
    keep = {i for i, tt in zip(p.images.ids, p.images.time, strict=True) if tt in keep_t}
    obs = p.observations.subset([i in keep for i in p.observations.image_ids])
    return replace(p, observations=obs)


@pytest.fixture(scope="module")
def sims():
    return {s: run_simulation(SimOptions(scenario="survey", seed=s, indoor_minutes=1.0, exact_cameras=True))
            for s in range(2)}


def _truth_traj(sim):
    return Trajectory(sim.true_trajectory, sim.project.field.frame)


def _nees(res, sim):
    tt = _truth_traj(sim)
    out = []
    for pe in res.poses:
        e = pose_difference(tt.interpolate([pe.time]).rigid(0), pe.world_from_body)
        out.append(float(e @ np.linalg.solve(pe.cov, e)))
    return np.array(out)


def _pooled_nees(seeds, **opt):
    """Per-pose NEES: each pose's own covariance (``shared_control="independent"``; the default inflation
    for fusion is conservative by design and tested in test_nav_pose_updates / test_feedback_chain)."""
    vals = []
    for s in seeds:
        sim = run_simulation(SimOptions(scenario="survey", seed=s, indoor_minutes=1.0, exact_cameras=True))
        # per pose the plain covariance is the honest one (the inflation is for fusing shared errors)
        res = resect_project(_small(sim, 12), _calibration(sim, np.random.default_rng(50 + s)), None,
                             ResectOptions(**({"shared_control": "independent"} | opt)))
        vals.append(_nees(res, sim))
    return np.concatenate(vals)


@pytest.mark.slow
def test_body_pose_nees_pooled_over_seeds_is_inside_its_chi2_interval():
    v = _pooled_nees(range(20))
    lo, hi = chi2.ppf([0.025, 0.975], 6 * len(v)) / len(v)
    print(f"pooled NEES {v.mean():.2f} over {len(v)} poses, 95% interval [{lo:.2f}, {hi:.2f}]")
    # poses of one seed share its calibration and control-survey errors: widen by 15 % for that
    assert 0.85 * lo < v.mean() < 1.15 * hi, (v.mean(), lo, hi)


@pytest.mark.slow
def test_nees_of_one_seed_and_leaving_out_the_calibration_covariance_is_overconfident(sims):
    sim = sims[0]
    cal = _calibration(sim, np.random.default_rng(7))
    p = _small(sim, 12)
    full_res = resect_project(p, cal, None, ResectOptions(shared_control="independent"))
    full = _nees(full_res, sim)
    none = _nees(resect_project(p, cal, None, ResectOptions(calibration_covariance=False, control_covariance=False,
                                                             prediction_test=False, alpha=1e-12)), sim)
    # the default inflates each pose's control part by the number of poses sharing its points
    infl = resect_project(p, cal, None, ResectOptions())
    assert max(x.control_sharing for x in infl.poses) > 2
    for a, b in zip(infl.poses, full_res.poses, strict=True):
        assert np.all(np.linalg.eigvalsh(a.cov - b.cov) > -1e-12)
        np.testing.assert_allclose(sum(b.control_by_point.values()), b.cov_parts["control"], atol=1e-15)
        assert np.trace(a.cov - b.cov) <= (a.control_sharing - 1) * np.trace(b.cov_parts["control"]) + 1e-15
    assert len(full) >= 15
    assert 2 < full.mean() < 12, full.mean()
    assert none.mean() > 1.5 * full.mean(), (none.mean(), full.mean())


def test_a_blunder_is_dropped_by_data_snooping_and_the_pose_stays_right(sims):
    sim = sims[1]
    p = _small(sim, 12)
    cal = _calibration(sim, np.random.default_rng(8))
    base = resect_project(p, cal, None, ResectOptions())
    # the exposure with the most measurements; blunder one of them by 25 px
    pe = max(base.poses, key=lambda x: x.n_measurements)
    obs = p.observations
    k = next(i for i, im in enumerate(obs.image_ids) if im in pe.image_ids
             and obs.point_ids[i] in set(np.array(p.control_points.ids)[p.control_points.mask("control")]))
    xy = obs.xy.copy()
    xy[k] += [25.0, -10.0]
    bad = replace(p, observations=replace(obs, xy=xy))
    res = resect_project(bad, cal, None, ResectOptions())
    dropped = [(x.image_ids[0], x.point_id) for x in res.rejections if x.kind == "measurement"]
    assert (obs.image_ids[k], obs.point_ids[k]) in dropped
    got = next(x for x in res.poses if x.exposure_id == pe.exposure_id)
    e = pose_difference(_truth_traj(sim).interpolate([got.time]).rigid(0), got.world_from_body)
    assert e @ np.linalg.solve(got.cov, e) < chi2.ppf(0.999, 6)
    # without snooping the chi-square test rejects the exposure instead of accepting a biased pose
    res2 = resect_project(bad, cal, None, ResectOptions(min_redundancy=1000))
    assert pe.exposure_id not in {x.exposure_id for x in res2.poses}


def _one_image_project(sim, image_id, X, xy):
    """A project whose only control measurements are ``xy`` of points ``X`` in ``image_id``."""
    from mmsba.io.control_points import ControlPoints
    from mmsba.io.images import Observations

    p = sim.project
    ids = [f"L{j}" for j in range(len(X))]
    cp = ControlPoints(ids, np.asarray(X), np.full((len(X), 3), 0.002), ["control"] * len(X))
    obs = Observations([image_id] * len(X), ids, np.asarray(xy), np.full(len(X), np.nan))
    return replace(p, control_points=cp, observations=obs)


def _true_cam(sim, image_id):
    i = sim.project.images.index()[image_id]
    return sim.true_world_from_cam[i], sim.project.images.camera_ids[i]


def test_collinear_control_points_are_rejected(sims):
    sim = sims[0]
    im = sim.project.images.ids[10]
    wfc, cid = _true_cam(sim, im)
    cam = sim.rig.cameras[cid]
    s = np.linspace(-1.5, 1.5, 6)
    X_cam = np.column_stack([s, 0.3 * s, np.full(6, 7.0)])  # a row of targets along one line, 7 m away
    X = wfc.apply(X_cam)
    xy = cam.project(X_cam) + np.random.default_rng(1).normal(0, 0.5, (6, 2))
    p = _one_image_project(sim, im, X, xy)
    cal = SystemCalibration({c: CameraCalibration(T, np.diag(CAL_SIGMA**2)) for c, T in sim.rig.body_from_cam.items()})
    res = resect_project(p, cal, None, ResectOptions(per_image=True))
    assert not res.poses
    assert any(x.reason.startswith(("control points nearly collinear", "weak geometry")) for x in res.rejections)
    # the same targets spread over a plane are accepted
    X_cam[:, 1] = np.array([0.8, -0.9, 0.7, -0.6, 0.9, -0.8])
    res = resect_project(_one_image_project(sim, im, wfc.apply(X_cam), cam.project(X_cam)), cal, None,
                         ResectOptions(per_image=True))
    assert len(res.poses) == 1


def test_p3p_ambiguity_is_settled_by_the_predicted_pose(sims):
    sim = sims[0]
    im = sim.project.images.ids[12]
    wfc, cid = _true_cam(sim, im)
    cam = sim.rig.cameras[cid]
    X_cam = np.array([[-2.0, -1.0, 7.0], [2.5, -0.5, 6.0], [0.3, 1.8, 8.0]])
    p = _one_image_project(sim, im, wfc.apply(X_cam), cam.project(X_cam))
    cal = SystemCalibration({c: CameraCalibration(T, np.diag(CAL_SIGMA**2)) for c, T in sim.rig.body_from_cam.items()})
    r = _Resector(p, cal, sim.rig.cameras, ResectOptions(per_image=True, min_redundancy=0))
    eid, t, imgs = next(g for g in _groups(p, True) if g[0] == im)
    d, _, _ = r.data(imgs)
    pred, pred_cov = predicted_pose(r.traj, t, im)
    model = ExposureModel(d, r.proj)
    truth = _truth_traj(sim).interpolate([t]).rigid(0)
    # every P3P solution is a start; the others are exact too (chi2 ~ 0) but far from the truth
    fits = [f for f in (fit_pose(model, s) for s in r.starts(d, pred)[1:]) if f.converged]
    far = [f.world_from_body for f in fits
           if np.linalg.norm(pose_difference(f.world_from_body, truth)[:3]) > 0.3 and f.chi2 < 1e-6]
    assert len(fits) >= 2 and far, "these 3 points have more than one P3P solution"
    best = r.best_fit(model, [far[0], pred], pred, pred_cov)
    assert np.linalg.norm(pose_difference(best.world_from_body, truth)[:3]) < 0.05
    best = r.best_fit(model, [pred, far[0]], pred, pred_cov)  # order does not matter
    assert np.linalg.norm(pose_difference(best.world_from_body, truth)[:3]) < 0.05
    # the prediction is what decides: predicted at the other solution, that one is chosen
    best = r.best_fit(model, r.starts(d, far[0])[1:], far[0], pred_cov)
    assert np.linalg.norm(pose_difference(best.world_from_body, far[0])[:3]) < 0.05
    # and the whole run with redundancy 0 allowed gives that pose
    res = resect_project(p, cal, sim.rig.cameras, ResectOptions(per_image=True, min_redundancy=0))
    assert len(res.poses) == 1 and res.poses[0].redundancy == 0
    assert np.linalg.norm(pose_difference(res.poses[0].world_from_body, truth)[:3]) < 0.05


def test_rig_resection_beats_each_single_image_and_agrees_with_them(sims):
    sim = sims[1]
    p = _small(sim, 12)
    cal = _calibration(sim, np.random.default_rng(9))
    rig = resect_project(p, cal, None, ResectOptions(shared_control="independent"))
    single = resect_project(p, cal, None, ResectOptions(per_image=True, shared_control="independent"))
    by_time = {}
    for s in single.poses:
        by_time.setdefault(s.time, []).append(s)
    n = 0
    for r in rig.poses:
        singles = by_time.get(r.time, [])
        if len(singles) < 2:
            continue
        n += 1
        for s in singles:
            assert np.trace(r.cov[:3, :3]) < np.trace(s.cov[:3, :3])
            d = pose_difference(s.world_from_body, r.world_from_body)
            # the rig estimate uses the single one's data: Cov(d) = Cs - Cr <= Cs
            assert d @ np.linalg.solve(s.cov, d) < chi2.ppf(0.9999, 6)
    assert n >= 3
    assert len(rig.poses) >= len({s.time for s in single.poses})


def test_poses_csv_round_trip_and_bad_input(sims, tmp_path):
    sim = sims[0]
    p = _small(sim, 15)
    res = resect_project(p, _calibration(sim, np.random.default_rng(3)), None, ResectOptions())
    tab = pose_table(res.poses, p.field.frame)
    path = tmp_path / "poses.csv"
    write_poses(path, tab)
    traj = Trajectory(read_trajectory_table(sim), p.field.frame)
    back = read_poses(path, p.images, (traj.t_start, traj.t_end))
    np.testing.assert_allclose(back.cov, tab.cov, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(back.rpy, tab.rpy, atol=1e-12)
    lines = path.read_text().splitlines()

    def bad(row_edit, **kw):
        rows = [lines[0], row_edit(lines[1].split(",")), *lines[2:]]
        f = tmp_path / "bad.csv"
        f.write_text("\n".join(rows) + "\n")
        with pytest.raises(InputError) as e:
            read_poses(f, p.images, (traj.t_start, traj.t_end))
        assert e.value.line == 2 and "bad.csv" in str(e.value)
        return str(e.value)

    def unknown(c):
        c[2] = "nosuchimage"
        return ",".join(c)

    def late(c):
        c[1] = repr(traj.t_end + 100.0)
        return ",".join(c)

    def not_pd(c):
        c[lines[0].split(",").index("cov_E_E")] = "-1e-4"
        return ",".join(c)

    assert "unknown image id" in bad(unknown)
    assert "exposure time" in bad(late) or "outside" in bad(late)
    assert "positive definite" in bad(not_pd)


def read_trajectory_table(sim):
    return sim.project.trajectory


def test_calibration_jacobian_matches_brute_force_differences(sims):
    sim = sims[0]
    cal = _calibration(sim, np.random.default_rng(2))
    p = _small(sim, 10)
    r = _Resector(p, cal, sim.rig.cameras, ResectOptions())
    eid, t, imgs = next(g for g in _groups(p, False) if len(r.data(g[2])[0].cameras) >= 2)
    d, _, _ = r.data(imgs)
    pose, _ = predicted_pose(r.traj, t, eid)
    m = ExposureModel(d, r.proj)
    J = m.jacobian_calibration(pose)
    for ci, c in enumerate(d.cameras):
        p0 = np.concatenate(calibration_from_body_from_cam(d.body_from_cam[c]))
        for k in range(6):
            e = np.zeros(6)
            e[k] = 1e-7
            a, b = dict(d.body_from_cam), dict(d.body_from_cam)
            a[c] = body_from_cam_from_calibration((p0 + e)[:3], *(p0 + e)[3:])
            b[c] = body_from_cam_from_calibration((p0 - e)[:3], *(p0 - e)[3:])
            num = (m.predict(pose, body_from_cam=a) - m.predict(pose, body_from_cam=b)).ravel() / 2e-7
            np.testing.assert_allclose(J[:, 6 * ci + k], num, atol=1e-3 * max(1.0, np.abs(num).max()))


def test_poses_csv_to_pose_updates_is_the_mapping_frame_pose_in_ecef(sims, tmp_path):
    """poses.csv holds local-ENU-at-the-body covariances; through the file the filter must get exactly the
    mapping-frame pose and covariance rotated into ECEF."""
    from mmsba.nav.measurements import PoseUpdate, pose_updates_from_table

    sim = sims[0]
    p = _small(sim, 8)
    res = resect_project(p, _calibration(sim, np.random.default_rng(4)), None, ResectOptions())
    write_poses(tmp_path / "poses.csv", pose_table(res.poses, p.field.frame))
    ups = pose_updates_from_table(read_poses(tmp_path / "poses.csv"))
    frame = p.field.frame
    B = np.kron(np.eye(2), frame.ecef_from_world)
    for pe, u in zip(res.poses, ups, strict=True):
        ref = PoseUpdate.from_world(frame, pe.time, pe.world_from_body.t, pe.world_from_body.R,
                                    pe.cov[:3, :3], pe.cov[3:, 3:])
        np.testing.assert_allclose(u.r_ecef, ref.r_ecef, atol=1e-6)
        np.testing.assert_allclose(u.C_ecef_from_body, ref.C_ecef_from_body, atol=1e-10)
        np.testing.assert_allclose(u.cov, B @ pe.cov @ B.T, atol=1e-12 * np.abs(pe.cov).max() + 1e-16, rtol=1e-8)


def test_analytic_pose_and_point_jacobians_match_central_differences(sims):
    """The analytic rig-projection Jacobians against brute-force central differences of ``predict`` in the
    module's own perturbation (left, mapping-frame ``perturb``) and in the control coordinates."""
    from mmsba.resection.model import perturb

    sim = sims[0]
    p = _small(sim, 10)
    r = _Resector(p, _calibration(sim, np.random.default_rng(3)), sim.rig.cameras, ResectOptions())
    eid, t, imgs = next(g for g in _groups(p, False) if len(r.data(g[2])[0].cameras) >= 2)
    d, _, _ = r.data(imgs)
    pose = perturb(predicted_pose(r.traj, t, eid)[0], np.r_[0.05, -0.03, 0.02, 0.002, -0.001, 0.003])
    m = ExposureModel(d, r.proj)
    Jp, JX = m.jacobian_pose(pose), m.jacobian_points(pose)
    num_p = np.empty_like(Jp)
    for k, h in enumerate([1e-4] * 3 + [1e-7] * 3):
        e = np.zeros(6)
        e[k] = h
        num_p[:, k] = (m.predict(perturb(pose, e)) - m.predict(perturb(pose, -e))).ravel() / (2 * h)
    num_X = np.empty_like(JX)
    for k in range(JX.shape[1]):
        e = np.zeros(JX.shape[1])
        e[k] = 1e-4
        num_X[:, k] = (m.predict(pose, d.X + e.reshape(-1, 3)) - m.predict(pose, d.X - e.reshape(-1, 3))).ravel() / 2e-4
    assert np.abs(Jp).min(axis=0).max() > 1.0 and np.count_nonzero(JX) == 6 * len(d)
    np.testing.assert_allclose(Jp, num_p, rtol=1e-6, atol=1e-6 * np.abs(num_p).max())
    np.testing.assert_allclose(JX, num_X, rtol=1e-6, atol=1e-6 * np.abs(num_X).max())


def test_the_other_starts_are_skipped_only_when_the_predicted_start_settles_the_pose(sims):
    """Predicted well, the fit from the prediction passes the tests and the RANSAC/P3P starts are never
    computed; predicted 180 deg wrong in heading, that fit does not settle and the RANSAC start finds the
    true pose (which the prediction test then rejects in a full run, as before)."""
    from mmsba.geometry.rigid import Rigid3
    from mmsba.geometry.rotations import rot_z

    sim = sims[0]
    im = sim.project.images.ids[12]
    wfc, cid = _true_cam(sim, im)
    cam = sim.rig.cameras[cid]
    X_cam = np.array([[-2.0, -1.0, 7.0], [2.5, -0.5, 6.0], [0.3, 1.8, 8.0], [-1.2, 1.1, 9.0], [1.5, 1.4, 5.5],
                      [-2.4, 0.2, 6.5]])
    p = _one_image_project(sim, im, wfc.apply(X_cam), cam.project(X_cam))
    cal = SystemCalibration({c: CameraCalibration(T, np.diag(CAL_SIGMA**2)) for c, T in sim.rig.body_from_cam.items()})
    r = _Resector(p, cal, sim.rig.cameras, ResectOptions(per_image=True))
    eid, t, imgs = next(g for g in _groups(p, True) if g[0] == im)
    d, _, _ = r.data(imgs)
    pred, pred_cov = predicted_pose(r.traj, t, im)
    model = ExposureModel(d, r.proj)
    truth = _truth_traj(sim).interpolate([t]).rigid(0)
    asked = []
    more = lambda: asked.append(1) or r.starts(d, pred)[1:]  # noqa: E731
    best = r.best_fit(model, [pred], pred, pred_cov, more=more)
    assert not asked and np.linalg.norm(pose_difference(best.world_from_body, truth)[:3]) < 0.05
    # all_starts refines the others too and lands on the same pose
    r_all = _Resector(p, cal, sim.rig.cameras, ResectOptions(per_image=True, all_starts=True))
    ref = r_all.best_fit(model, r_all.starts(d, pred), pred, pred_cov)
    assert np.linalg.norm(pose_difference(best.world_from_body, ref.world_from_body)[:3]) < 1e-3
    # the wrong prediction: turned by 180 deg about the mapping-frame vertical, 3 m off
    wrong = Rigid3(rot_z(np.pi) @ pred.R, pred.t + [3.0, -2.0, 0.5])
    wide = np.diag(np.r_[np.full(3, 25.0), np.full(3, 4.0)])
    alone = fit_pose(model, wrong)
    assert not r.settled(alone, wrong, wide)
    assert not (alone.converged and np.linalg.norm(pose_difference(alone.world_from_body, truth)[:3]) < 0.05)
    best = r.best_fit(model, [wrong], wrong, wide, more=lambda: r.starts(d, wrong)[1:])
    assert best is not None and np.linalg.norm(pose_difference(best.world_from_body, truth)[:3]) < 0.05


def test_shared_error_sensitivities_predict_the_refit_and_the_sidecar_round_trips(sims, tmp_path):
    """G of a pose: moving a control point's listed coordinates (or a camera's calibration) by δ moves the
    re-fitted pose by G δ (first order); the poses' sidecar keeps G, the independent part and the prior,
    and cov_independent + G prior Gᵀ is each pose's covariance."""
    from mmsba.io.poses_shared import read_poses_shared, shared_errors, write_poses_shared

    sim = sims[0]
    cal = _calibration(sim, np.random.default_rng(4))
    p = _small(sim, 10)
    r = _Resector(p, cal, sim.rig.cameras, ResectOptions())
    eid, t, imgs = next(g for g in _groups(p, False) if len(r.data(g[2])[0].cameras) >= 2
                        and len(r.data(g[2])[0].X) >= 4)
    d, _, _ = r.data(imgs)
    pose, _ = predicted_pose(r.traj, t, eid)
    f0 = fit_pose(ExposureModel(d, r.proj), pose)
    q = int(d.point[0])
    dX = np.array([0.01, -0.02, 0.015])
    X1 = d.X.copy()
    X1[q] += dX
    f1 = fit_pose(ExposureModel(replace(d, X=X1), r.proj), f0.world_from_body)
    moved = pose_difference(f1.world_from_body, f0.world_from_body)
    np.testing.assert_allclose(moved, f0.control_sens[q] @ dX, atol=2e-3 * np.abs(moved).max())
    c = str(d.camera_ids[0])  # a camera with measurements
    ci = d.cameras.index(c)
    p0 = np.concatenate(calibration_from_body_from_cam(d.body_from_cam[c]))
    dc = np.r_[0.003, -0.002, 0.004, np.radians([0.02, -0.01, 0.03])]
    bfc = dict(d.body_from_cam)
    bfc[c] = body_from_cam_from_calibration((p0 + dc)[:3], *(p0 + dc)[3:])
    f2 = fit_pose(ExposureModel(replace(d, body_from_cam=bfc), r.proj), f0.world_from_body)
    moved = pose_difference(f2.world_from_body, f0.world_from_body)
    np.testing.assert_allclose(moved, f0.calibration_sens[:, 6 * ci:6 * ci + 6] @ dc, atol=2e-3 * np.abs(moved).max())

    res = resect_project(p, cal, None, ResectOptions())
    sh = shared_errors(res.poses, p.field.frame, p.control_points, cal)
    write_poses_shared(tmp_path / "poses_shared.npz", sh)
    back = read_poses_shared(tmp_path / "poses_shared.npz", [x.exposure_id for x in res.poses])
    np.testing.assert_array_equal(back.G, sh.G)
    table = pose_table(res.poses, p.field.frame)
    total = back.cov_independent + back.G @ back.prior @ np.swapaxes(back.G, 1, 2)
    np.testing.assert_allclose(total, table.cov, rtol=1e-6, atol=1e-12)
    with pytest.raises(InputError, match="exposure ids"):
        read_poses_shared(tmp_path / "poses_shared.npz", ["nope"])


def test_a_degenerate_measurement_covariance_gives_no_pose_instead_of_an_exception(sims, monkeypatch):
    """Seen on the tactical sweep: a start far off made the propagated covariance singular; the fit must
    report "not converged" (the exposure is then rejected with a reason), not raise."""
    sim = sims[0]
    cal = _calibration(sim, np.random.default_rng(6))
    p = _small(sim, 5)
    r = _Resector(p, cal, sim.rig.cameras, ResectOptions())
    eid, t, imgs = next(g for g in _groups(p, False) if len(r.data(g[2])[0].X) >= 3)
    d, _, _ = r.data(imgs)
    pose, _ = predicted_pose(r.traj, t, eid)
    m = ExposureModel(d, r.proj)
    monkeypatch.setattr(m, "measurement_covariance",
                        lambda pose, J=None: (np.zeros((2 * len(d), 2 * len(d))), {}))
    f = fit_pose(m, pose)
    assert not f.converged and not np.isfinite(f.chi2)


def test_survey_sigma_option_draws_and_states_the_control_survey_error():
    """SimOptions.survey_sigma_m: listed − true coordinates have that spread (χ² 99 % bounds on the pooled
    variance, both sides) and control_points.csv states it."""
    sim = run_simulation(SimOptions(scenario="survey", seed=3, indoor_minutes=1.0, survey_sigma_m=0.005,
                                    pos_source="error-model"))
    cp, tp = sim.project.control_points, sim.truth_points
    at = {p: i for i, p in enumerate(tp.ids)}
    d = cp.xyz - tp.xyz[[at[p] for p in cp.ids]]
    k = d.size
    lo, hi = chi2.ppf([0.005, 0.995], k) / k
    assert lo < np.mean(d**2) / 0.005**2 < hi
    assert np.allclose(cp.sigma, 0.005)
