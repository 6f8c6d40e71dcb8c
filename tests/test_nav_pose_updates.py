"""Pose updates (control-point feedback) in the navigation filter: the update's Jacobian against finite
differences of the error-state definition, and resected-pose-like updates every 10 s through an outage
cutting the smoothed error with honest sigmas."""

import numpy as np
import pytest

from mmsba.geometry.rotations import exp_so3
from mmsba.nav.config import NavConfig
from mmsba.nav.ekf import IA, IP, IV, pose_innovation
from mmsba.nav.evaluate import errors_against_truth
from mmsba.nav.measurements import PoseUpdate
from mmsba.nav.mechanization import NavState
from mmsba.nav.pipeline import run_navigation
from mmsba.sim.gnss import nav_mission, simulate_gnss
from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

LEVER = (0.1, 0.2, -0.8)


def test_pose_update_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    r = np.array([-2.95e6, 5.07e6, 2.47e6])
    C = exp_so3(rng.normal(size=3))
    truth = NavState(r, np.array([1.0, -0.5, 0.2]), C)
    pu = PoseUpdate(0.0, r + rng.normal(0, 0.1, 3), exp_so3(rng.normal(0, 0.01, 3)) @ C, np.eye(6))
    tau, w = 0.004, np.array([0.3, -0.2, 0.5])
    y0, H = pose_innovation(truth, pu, tau, w, 15)
    for k in list(range(0, 9)):
        for h in (1e-4, -1e-4):
            dx = np.zeros(15)
            dx[k] = h
            # error state δx = estimate − truth: r_est = r + δr, v_est = v + δv, C_est = exp([ψ×]) C
            est = NavState(truth.r + dx[IP], truth.v + dx[IV], exp_so3(dx[IA]) @ truth.C)
            y, _ = pose_innovation(est, pu, tau, w, 15)
            np.testing.assert_allclose((y - y0) / h, H[:, k], atol=2e-4)
    # the attitude innovation carries the measurement error with the stated sign: R_true = exp(ε) R_meas
    eps = np.array([1e-3, -2e-3, 5e-4])
    pu2 = PoseUpdate(0.0, r, exp_so3(-eps) @ C, np.eye(6))
    y, _ = pose_innovation(NavState(r, np.zeros(3), C), pu2, 0.0, np.zeros(3), 15)
    np.testing.assert_allclose(y[3:], eps, atol=1e-8)


@pytest.fixture(scope="module")
def mission():
    m = nav_mission(outage_minutes=2.0, open_seconds=60.0)
    return m, simulate_ideal_imu(m.traj, m.frame, 200.0)


def _updates(m, rng, sig_pos, sig_att, every_s=10.0, offset_s=0.0071):
    """Pose fixes every ``every_s`` inside the outage, off the IMU grid, with a correlated 6x6 noise."""
    t0, t1 = m.outages[0]
    A = np.diag(np.r_[np.full(3, sig_pos), np.full(3, sig_att)])
    Cr = np.eye(6)
    Cr[0, 4] = Cr[4, 0] = Cr[1, 3] = Cr[3, 1] = 0.8  # position strongly correlated with attitude
    cov = A @ Cr @ A
    L = np.linalg.cholesky(cov)
    out = []
    for tm in np.arange(t0 + every_s, t1, every_s) + offset_s:
        e = L @ rng.normal(size=6)
        R = exp_so3(-e[3:]) @ m.traj.world_from_body(tm)  # truth = exp(e) R_meas
        out.append(PoseUpdate.from_world(m.frame, tm, m.traj.position(tm) - e[:3], R, cov[:3, :3], cov[3:, 3:]))
        # from_world takes block-diagonal parts; put the full cross term back (mapping -> ECEF rotation)
        Rf = m.frame.ecef_from_world
        B = np.kron(np.eye(2), Rf)
        out[-1].cov = B @ cov @ B.T
    return out


@pytest.mark.slow
def test_pose_updates_cut_the_outage_error_with_honest_sigmas(mission):
    m, imu0 = mission
    t0, t1 = m.outages[0]
    g = IMU_GRADES["tactical"]
    ratios, z = [], []
    n_rej = 0
    for seed in range(3):
        imu, _ = add_imu_errors(imu0, g, seed=100 + seed)
        gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, sigma_enu=(0.02, 0.02, 0.04), outages=m.outages,
                                seed=200 + seed)
        cfg = NavConfig(imu_grade="tactical", lever_arm_antenna_m=LEVER, align_static_s=50.0, nhc=False)
        base = run_navigation(imu, gnss, cfg, static_windows=m.stops, detect_stops=False)
        ups = _updates(m, np.random.default_rng(seed), 0.05, np.radians(0.05))
        upd = run_navigation(imu, gnss, cfg, pose_updates=ups, static_windows=m.stops, detect_stops=False)
        assert upd.stats.n_pose + upd.stats.n_pose_rejected == len(ups)
        n_rej += upd.stats.n_pose_rejected
        eb = errors_against_truth(base.smoothed, m.traj, m.frame).window(t0, t1)
        eu = errors_against_truth(upd.smoothed, m.traj, m.frame).window(t0, t1)
        ratios.append(np.abs(eb.pos[:, :2]).max() / np.abs(eu.pos[:, :2]).max())
        z.append((eu.pos[:, :2] / eu.sigma_pos[:, :2])[::50])
    z = np.vstack(z)
    nees = float(np.mean(z**2))
    print(f"max-horizontal-error ratio without/with updates {ratios}, NEES per horizontal axis {nees:.2f}, "
          f"{len(z)} samples, {n_rej} gated")
    assert min(ratios) > 3, ratios
    assert n_rej <= 1
    # NEES per horizontal axis, samples every 5 s (correlated: a wide interval, overconfidence fails)
    assert 0.3 < nees < 2.0, nees


def _shared_updates(m, rng, every_s=2.0, block=8, sig_img=(0.01, np.radians(0.03)),
                    sig_ctl=(0.05, np.radians(0.3)), inflate=False, exact=False):
    """Updates every ``every_s`` whose control-survey error is shared by ``block`` consecutive updates
    (as resected poses sharing control points are), stated as independent, with the control part
    inflated by ``block``, or (``exact``) as the independent part plus a sensitivity G to the shared
    errors of their block (returned as (updates, SharedErrors); the position parts estimated, the
    attitude parts considered, so that both paths of the two-stage estimator run)."""
    from mmsba.nav.shared_errors import SharedErrors

    t0, t1 = m.outages[0]
    Ci = np.diag(np.r_[np.full(3, sig_img[0] ** 2), np.full(3, sig_img[1] ** 2)])
    Cc = np.diag(np.r_[np.full(3, sig_ctl[0] ** 2), np.full(3, sig_ctl[1] ** 2)])
    stated = Ci if exact else Ci + (block if inflate else 1) * Cc
    B = np.kron(np.eye(2), m.frame.ecef_from_world)
    times = np.arange(t0 + every_s, t1, every_s) + 0.0071
    n_blocks = (len(times) + block - 1) // block
    out = []
    shared = None
    for i, tm in enumerate(times):
        if i % block == 0:
            shared = np.sqrt(np.diag(Cc)) * rng.normal(size=6)
        e = np.sqrt(np.diag(Ci)) * rng.normal(size=6) + shared  # truth − measurement (world-side)
        R = exp_so3(-e[3:]) @ m.traj.world_from_body(tm)
        pu = PoseUpdate.from_world(m.frame, tm, m.traj.position(tm) - e[:3], R, stated[:3, :3], stated[3:, 3:])
        pu.cov = B @ stated @ B.T
        if exact:  # measurement ⊖ truth = −e: G = −B on the block's six shared errors
            pu.G = np.zeros((6, 6 * n_blocks))
            j = i // block
            pu.G[:, 6 * j:6 * j + 6] = -B
        out.append(pu)
    if not exact:
        return out
    est = np.tile(np.r_[np.ones(3, bool), np.zeros(3, bool)], n_blocks)
    return out, SharedErrors([f"s{k}" for k in range(6 * n_blocks)], np.kron(np.eye(n_blocks), Cc), est)


@pytest.mark.slow
def test_shared_control_errors_stated_independent_are_overconfident_and_inflation_fixes_it(mission):
    """Independent: overconfident; inflated: an upper bound; carried exactly (two-stage): honest and the
    most accurate. 6 seeds, samples every 10 s per axis."""
    m, imu0 = mission
    t0, t1 = m.outages[0]
    g = IMU_GRADES["tactical"]
    modes = ("independent", "inflate", "exact")
    z = {k: [] for k in modes}
    err = {k: [] for k in modes}
    for seed in range(6):
        imu, _ = add_imu_errors(imu0, g, seed=300 + seed)
        gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, sigma_enu=(0.02, 0.02, 0.04), outages=m.outages,
                                seed=400 + seed)
        cfg = NavConfig(imu_grade="tactical", lever_arm_antenna_m=LEVER, align_static_s=50.0, nhc=False,
                        pose_gate_alpha=0.0)
        for mode in modes:
            ups = _shared_updates(m, np.random.default_rng(seed), inflate=mode == "inflate", exact=mode == "exact")
            shared = None
            if mode == "exact":
                ups, shared = ups
            res = run_navigation(imu, gnss, cfg, pose_updates=ups, static_windows=m.stops, detect_stops=False,
                                 shared=shared)
            e = errors_against_truth(res.smoothed, m.traj, m.frame).window(t0 + 10, t1 - 10)
            z[mode].append(np.c_[e.pos / e.sigma_pos, e.att / e.sigma_att][::100])
            err[mode].append(e.pos[::100])
    nees = {k: float(np.mean(np.vstack(v) ** 2)) for k, v in z.items()}
    rms = {k: float(np.sqrt(np.mean(np.vstack(v) ** 2))) for k, v in err.items()}
    n = np.vstack(z["exact"]).size
    print(f"NEES per axis (position + attitude, {n} samples): independent {nees['independent']:.2f}, inflated "
          f"{nees['inflate']:.2f}, exact {nees['exact']:.2f}; position RMS (m) {rms}")
    assert nees["independent"] > 2.0
    assert nees["inflate"] < 0.5 * nees["independent"]
    # samples of one seed correlate (shared errors, slow INS drift): a wide band, both sides bounded
    assert 0.6 < nees["exact"] < 1.6, nees
    assert rms["exact"] <= 1.05 * rms["inflate"], rms
