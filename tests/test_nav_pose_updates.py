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
