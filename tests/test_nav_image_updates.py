"""Tight control-point feedback (:mod:`mmsba.nav.image_updates`): the collinearity update's Jacobians with
respect to the error state and to the shared errors (control point, calibration, time offset) against
finite differences, and the filter with image updates through a short outage: a mis-identified point
rejected by the gate and listed, the outage error cut."""

import numpy as np
import pytest

from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration, calibration_jacobian
from mmsba.geometry.rotations import exp_so3
from mmsba.georef.camera_proj import Projector
from mmsba.io.cameras import CameraModel
from mmsba.nav.ekf import IA, IP, IV
from mmsba.nav.image_updates import ImageRig, ImageUpdates, image_innovation, project_point
from mmsba.nav.mechanization import NavState
from mmsba.nav.shared_errors import SharedErrors

PARAMS = [1200.0, 1210.0, 1024.0, 1224.0, -0.12, 0.03, 2e-4, -3e-4]  # OPENCV fx fy cx cy k1 k2 p1 p2
R_RIGHT = np.column_stack([[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])  # cam z -> body +y (looks right)
R_LEFT = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def _rig(bfc: dict, R_ew, points=(), time_col=True) -> ImageRig:
    cams = {c: CameraModel(c, "OPENCV", 2048, 2448, np.array(PARAMS)) for c in bfc}
    point_col = {p: 3 * i for i, p in enumerate(points)}
    k = 3 * len(points)
    cam_col = {c: k + 6 * i for i, c in enumerate(sorted(bfc))}
    m = k + 6 * len(bfc) + (1 if time_col else 0)
    return ImageRig(Projector(cams), bfc, {c: calibration_jacobian(b) for c, b in bfc.items()}, R_ew, point_col,
                    cam_col, m - 1 if time_col else -1, m)


def _updates(rig, t, cams, pids, xy, X_ecef, m, sigma_px=0.5) -> ImageUpdates:
    sh = SharedErrors([f"s{i}" for i in range(m)], np.eye(m), np.zeros(m, bool))
    n = len(t)
    return ImageUpdates(np.asarray(t, float), [f"I{i}" for i in range(n)], list(cams), list(pids),
                        np.asarray(xy, float).reshape(n, 2), np.full(n, sigma_px), np.asarray(X_ecef).reshape(n, 3),
                        np.arange(n), rig, sh)


def _single():
    rng = np.random.default_rng(4)
    r = np.array([-2.95e6, 5.07e6, 2.47e6])
    C = exp_so3(rng.normal(size=3))
    s = NavState(r, np.array([1.0, -0.5, 0.2]), C)
    bfc = body_from_cam_from_calibration(np.array([0.3, 0.05, -0.9]), 0.02, 1.55, -0.03)
    R_ew = exp_so3(np.array([0.3, -1.1, 0.4]))
    rig = _rig({"c1": bfc}, R_ew, points=["P1"])
    X = r + C @ (bfc.t + bfc.R @ np.array([0.8, -0.4, 6.0]))  # 6 m in front of the camera, off-axis
    u = _updates(rig, [0.0], ["c1"], ["P1"], [[900.0, 1300.0]], [X], rig.m)
    return s, u, rng


def test_collinearity_jacobian_matches_finite_differences_of_the_error_state():
    s, u, _ = _single()
    tau, w = 0.004, np.array([0.3, -0.2, 0.5])
    y0, H, _, _ = image_innovation(s, u, 0, tau, w, 15)
    assert np.all(np.isfinite(y0))
    for k in range(9):
        h = 1e-4 if k < 6 else 1e-6
        yy = []
        for sgn in (1, -1):
            dx = np.zeros(15)
            dx[k] = sgn * h
            # error state δx = estimate − truth: r_est = r + δr, v_est = v + δv, C_est = exp([ψ×]) C
            est = NavState(s.r + dx[IP], s.v + dx[IV], exp_so3(dx[IA]) @ s.C)
            yy.append(image_innovation(est, u, 0, tau, w, 15)[0])
        fd = (yy[0] - yy[1]) / (2 * h)
        np.testing.assert_allclose(H[:, k], fd, rtol=1e-4, atol=1e-3 * max(1.0, np.abs(fd).max()) * 1e-2)
    assert np.abs(H[:, 3:6]).max() > 0 and np.abs(H[:, 6:9]).max() > 100  # rates of px per m·s / rad
    assert np.all(H[:, 9:] == 0)


def test_shared_error_sensitivities_match_finite_differences():
    """y = H δx − v − G a: moving the listed control point, the calibration used and the time offset used by a
    moves the innovation by −G a."""
    s, u, _ = _single()
    rig = u.rig
    tau, w = 0.003, np.array([0.1, 0.4, -0.3])
    y0, _, G, _ = image_innovation(s, u, 0, tau, w, 15)
    # control point (mapping-frame E, N, U, listed − true)
    for a in range(3):
        h = 1e-4
        d = np.zeros(3)
        d[a] = h
        ys = []
        for sgn in (1, -1):
            v = _updates(rig, [0.0], ["c1"], ["P1"], u.xy, [u.X_ecef[0] + sgn * rig.R_ew @ d], rig.m)
            ys.append(image_innovation(s, v, 0, tau, w, 15)[0])
        np.testing.assert_allclose(-(ys[0] - ys[1]) / (2 * h), G[:, a], rtol=1e-4, atol=1e-3)
    # calibration: lever x, y, z (m), omega, phi, kappa (rad) of camera c1, used − true
    from mmsba.geometry.rigid import calibration_from_body_from_cam

    lever, opk = calibration_from_body_from_cam(rig.body_from_cam["c1"])
    p0 = np.concatenate([lever, opk])
    c0 = rig.cam_col["c1"]
    for k in range(6):
        h = 1e-5 if k < 3 else 1e-6
        ys = []
        for sgn in (1, -1):
            p = p0.copy()
            p[k] += sgn * h
            b = body_from_cam_from_calibration(p[:3], *p[3:])
            r2 = ImageRig(rig.projector, {"c1": b}, {"c1": calibration_jacobian(b)}, rig.R_ew, rig.point_col,
                          rig.cam_col, rig.time_col, rig.m)
            v = _updates(r2, [0.0], ["c1"], ["P1"], u.xy, u.X_ecef, rig.m)
            ys.append(image_innovation(s, v, 0, tau, w, 15)[0])
        fd = -(ys[0] - ys[1]) / (2 * h)
        np.testing.assert_allclose(G[:, c0 + k], fd, rtol=2e-4, atol=1e-4 * np.abs(fd).max() + 1e-6)
    # time offset used − true: the pose is predicted at a later time
    h = 1e-4
    ys = [image_innovation(s, u, 0, tau + sgn * h, w, 15)[0] for sgn in (1, -1)]
    np.testing.assert_allclose(G[:, rig.time_col], -(ys[0] - ys[1]) / (2 * h), rtol=1e-4, atol=1e-6)


def test_point_behind_the_camera_gives_no_finite_innovation():
    s, u, _ = _single()
    bfc = u.rig.body_from_cam["c1"]
    X = s.r + s.C @ (bfc.t - bfc.R @ np.array([0.0, 0.0, 5.0]))
    v = _updates(u.rig, [0.0], ["c1"], ["P1"], u.xy, [X], u.rig.m)
    y = image_innovation(s, v, 0, 0.0, np.zeros(3), 15)[0]
    assert not np.all(np.isfinite(y))


# --- the filter with image updates through a short outage -------------------------------------------------


@pytest.fixture(scope="module")
def outage():
    from mmsba.sim.gnss import nav_mission, simulate_gnss
    from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

    m = nav_mission(outage_minutes=1.0, open_seconds=30.0)
    ideal = simulate_ideal_imu(m.traj, m.frame, 100.0)
    imu, _ = add_imu_errors(ideal, IMU_GRADES["tactical"], seed=11)
    gnss, _ = simulate_gnss(m.traj, m.frame, (0.1, 0.2, -0.8), sigma_enu=(0.02, 0.02, 0.04), outages=m.outages,
                            seed=12)
    return m, imu, gnss


def _survey(m, rng, sigma_cp=0.02, sigma_px=0.5, spacing_s=8.0, from_s=0.0):
    """Control points 6 m to the right and left of the route every ``spacing_s`` s of the outage (from
    ``from_s`` s after its start), measured every 2 s by two side cameras (true pose, 0.5 px noise); listed
    coordinates with 2 cm survey errors."""
    t0, t1 = m.outages[0]
    t0 = t0 + from_s
    R_ew = m.frame.ecef_from_world
    bfc = {"cL": Rigid3(R_LEFT, np.array([0.3, -0.05, -0.9])), "cR": Rigid3(R_RIGHT, np.array([0.3, 0.05, -0.9]))}
    ids, X = [], []
    for k, tm in enumerate(np.arange(t0, t1, spacing_s)):
        R = m.traj.world_from_body(tm)
        for j, side in enumerate((6.0, -6.0, 6.5)):
            X.append(m.traj.position(tm) + R @ np.array([0.7 * j, side, -1.0 + 0.6 * j]))
            ids.append(f"C{k}_{j}")
    X = np.array(X)
    X_list = X + rng.normal(0, sigma_cp, X.shape)
    rig = _rig(bfc, R_ew, points=ids, time_col=False)
    t, cams, pids, xy, Xe = [], [], [], [], []
    for tm in np.arange(t0 + 1.0, t1, 2.0) + 0.0037:
        r = m.frame.ecef_from_enu(m.traj.position(tm))
        C = R_ew @ m.traj.world_from_body(tm)
        for c in bfc:
            for i, p in enumerate(ids):
                x, _ = project_point(rig, c, r, C, m.frame.ecef_from_enu(X[i]))
                near = np.linalg.norm(X[i] - m.traj.position(tm)) < 12
                if near and np.all(np.isfinite(x)) and 0 < x[0] < 2048 and 0 < x[1] < 2448:
                    t.append(tm)
                    cams.append(c)
                    pids.append(p)
                    xy.append(x + rng.normal(0, sigma_px, 2))
                    Xe.append(m.frame.ecef_from_enu(X_list[i]))
    # the calibration used: the truth disturbed by a draw of its stated sigmas (1 mm, 0.01°), considered
    from mmsba.geometry.rigid import calibration_from_body_from_cam

    sig_cal = np.r_[np.full(3, 0.001), np.full(3, np.radians(0.01))]
    used = {}
    for c, b in bfc.items():
        p = np.concatenate(calibration_from_body_from_cam(b)) + sig_cal * rng.normal(size=6)
        used[c] = body_from_cam_from_calibration(p[:3], *p[3:])
    rig = _rig(used, R_ew, points=ids, time_col=False)
    u = _updates(rig, t, cams, pids, np.array(xy), np.array(Xe), rig.m, sigma_px)
    prior = np.diag(np.r_[np.full(3 * len(ids), sigma_cp**2), np.tile(sig_cal**2, len(bfc))])
    names = [f"cp:{p}:{a}" for p in ids for a in "ENU"] + [f"cal:{c}:{k}" for c in sorted(bfc) for k in range(6)]
    u.shared = SharedErrors(names, prior, np.array([x.startswith("cp:") for x in names]))
    u.exposure = np.concatenate([[0], np.cumsum(np.diff(u.time) > 1e-3)])
    return u, X_list, ids


def test_image_updates_cut_the_outage_error_and_the_gate_rejects_a_wrong_id(outage):
    from mmsba.nav.config import NavConfig
    from mmsba.nav.evaluate import errors_against_truth
    from mmsba.nav.pipeline import image_update_summary, run_navigation

    m, imu, gnss = outage
    t0, t1 = m.outages[0]
    u, X_list, ids = _survey(m, np.random.default_rng(3))
    # one measurement mid-outage given the id of a neighbouring point seen in the same image
    k = int(np.searchsorted(u.time, 0.5 * (t0 + t1)))
    same = [j for j in range(len(u)) if u.time[j] == u.time[k] and u.camera_ids[j] == u.camera_ids[k]
            and u.point_ids[j] != u.point_ids[k]]
    assert same
    wrong = ids.index(u.point_ids[same[0]])
    u.X_ecef[k] = m.frame.ecef_from_enu(X_list[wrong])
    u.point_ids[k] = ids[wrong]
    cfg = NavConfig(imu_grade="tactical", lever_arm_antenna_m=(0.1, 0.2, -0.8), align_static_s=50.0, nhc=False,
                    zupt=False)
    base = run_navigation(imu, gnss, cfg, detect_stops=False)
    res = run_navigation(imu, gnss, cfg, detect_stops=False, image_updates=u)
    summ = image_update_summary(res.stats, len(u))
    assert summ["image_updates"] + summ["image_updates_rejected"] + summ["image_updates_behind_camera"] == len(u)
    listed = {(r["time"], r["point_id"]) for r in summ["image_rejected"]}
    assert (float(u.time[k]), ids[wrong]) in listed  # the wrong id is rejected and listed
    assert summ["image_updates_rejected"] <= 1 + 0.01 * len(u)  # alpha = 0.001: hardly any good one
    eb = errors_against_truth(base.smoothed, m.traj, m.frame).window(t0, t1)
    eu = errors_against_truth(res.smoothed, m.traj, m.frame).window(t0, t1)
    assert np.abs(eu.pos).max() < 0.2 * np.abs(eb.pos).max()
    z = (eu.pos / eu.sigma_pos)[::20]
    assert np.mean(z**2) < 4.0  # stated sigmas not grossly overconfident (one seed; pooled in the benchmark)


def test_reacquisition_after_a_long_gap_resects_instead_of_trusting_the_prediction():
    """Tactical grade, no control for the first 150 s of a 3-min outage: the prediction is metres off (pixel sigma
    far above REACQUIRE_ABOVE_PX) when the first exposure with control arrives; the update must start from
    the exposure's generalized resection, not walk from the prediction into a wrong minimum; a blunder in
    that exposure is left out of the fit and rejected."""
    from mmsba.nav.config import NavConfig
    from mmsba.nav.evaluate import errors_against_truth
    from mmsba.nav.pipeline import run_navigation
    from mmsba.sim.gnss import nav_mission, simulate_gnss
    from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

    m = nav_mission(outage_minutes=3.0, open_seconds=30.0)
    imu, _ = add_imu_errors(simulate_ideal_imu(m.traj, m.frame, 100.0), IMU_GRADES["tactical"], seed=21)
    gnss, _ = simulate_gnss(m.traj, m.frame, (0.1, 0.2, -0.8), sigma_enu=(0.02, 0.02, 0.04), outages=m.outages,
                            seed=22)
    t0, t1 = m.outages[0]
    u, _, _ = _survey(m, np.random.default_rng(5), spacing_s=4.0, from_s=150.0)
    first_exp = np.flatnonzero(u.time == u.time[0])
    assert len(first_exp) >= 4
    u.xy[first_exp[1]] += np.array([250.0, -180.0])  # a blunder in the re-acquired exposure
    cfg = NavConfig(imu_grade="tactical", lever_arm_antenna_m=(0.1, 0.2, -0.8), align_static_s=50.0, nhc=False,
                    zupt=False)
    base = run_navigation(imu, gnss, cfg, detect_stops=False, smooth=False)
    res = run_navigation(imu, gnss, cfg, detect_stops=False, smooth=False, image_updates=u)
    first = float(u.time[0])
    eb = errors_against_truth(base.forward, m.traj, m.frame).window(first - 1.0, first)
    assert np.abs(eb.pos).max() > 2.0  # the gap is long: metres of drift before the first control exposure
    big = [r for r in res.stats.image_refits if r[1] > 1.0]
    assert big and abs(big[0][0] - first) < 1e-6  # the first exposure re-acquired (moved by metres)
    bad = (first, u.point_ids[first_exp[1]])
    assert bad in {(t, p) for t, _, p, _, acc, _ in res.stats.image_innovations if not acc}  # left out, rejected
    e = errors_against_truth(res.forward, m.traj, m.frame).window(first + 5.0, t1)
    assert np.abs(e.pos).max() < 0.1
    z = e.pos / e.sigma_pos
    assert np.mean(z**2) < 9.0  # locked on, not overconfident by orders of magnitude


def test_generalized_resection_recovers_a_rig_pose_at_ecef_scale_from_three_rays_in_two_cameras():
    """ransac_rig_from_world (the re-acquisition's start): 2 points in the right camera, 2 in the left, ECEF
    coordinates (6e6 m: centred inside), noise-free rays: the body pose to 0.1 mm / 1e-4°, and a wrong id flagged
    (what the update needs is a start; its precision is the filter's business)."""
    from mmsba.ba.resection import ransac_rig_from_world
    from mmsba.geometry.rotations import log_so3

    rng = np.random.default_rng(8)
    r = np.array([-2.95e6, 5.07e6, 2.47e6])
    C = exp_so3(rng.normal(size=3))
    bfc = {"cL": Rigid3(R_LEFT, np.array([0.3, -0.05, -0.9])), "cR": Rigid3(R_RIGHT, np.array([0.3, 0.05, -0.9]))}
    rig = _rig(bfc, np.eye(3), time_col=False)
    xy, X, cams = [], [], []
    for c, pts in (("cR", [(0.8, -0.4, 6.0), (-1.0, 0.5, 7.0), (0.1, 0.9, 5.0)]),
                   ("cL", [(0.5, 0.3, 6.5), (-0.7, -0.6, 5.5), (0.9, -0.2, 8.0)])):
        for p in pts:
            Xe = r + C @ (bfc[c].t + bfc[c].R @ np.array(p))
            x, _ = project_point(rig, c, r, C, Xe)
            xy.append(x)
            X.append(Xe)
            cams.append(c)
    xy[4] = xy[4] + np.array([80.0, -60.0])  # a wrong id
    pyc = {c: rig.projector._cams[c] for c in bfc}
    ans = ransac_rig_from_world(np.array(xy), np.array(X), cams, pyc, {c: b.inverse() for c, b in bfc.items()})
    assert ans is not None
    wfb = ans[0].inverse()
    assert np.linalg.norm(wfb.t - r) < 1e-4
    assert np.degrees(np.linalg.norm(log_so3(wfb.R @ C.T))) < 1e-4
    assert not ans[1][4] and ans[1].sum() == 5
    assert ransac_rig_from_world(np.array(xy[:2]), np.array(X[:2]), cams[:2], pyc, {}) is None
