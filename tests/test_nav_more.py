"""Stop detection, heading from motion with a MEMS IMU, GNSS velocity updates, and the real drive."""

from pathlib import Path

import numpy as np
import pytest

from mmsba.nav.config import NavConfig
from mmsba.nav.ekf import _static_flags
from mmsba.nav.evaluate import errors_against_truth, held_back_errors
from mmsba.nav.pipeline import load_imu, run_navigation
from mmsba.nav.readers import read_rtklib_pos
from mmsba.sim.gnss import nav_mission, simulate_gnss
from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

_ROOT = Path(__file__).resolve().parents[1]
#: the shared data beside the main checkout (/work/main) or beside the worktrees' folder (/work/wt/NAME)
DRIVE = next((p for p in (_ROOT.parent / "shared", _ROOT.parents[1] / "shared")
              if (p / "data" / "rtklibexplorer_drive_0708").is_dir()), _ROOT.parent / "shared") \
    / "data" / "rtklibexplorer_drive_0708"
CONFIG = Path(__file__).resolve().parents[1] / "benchmarks" / "configs" / "rtklibexplorer_drive_0708.toml"
LEVER = (0.1, 0.2, -0.8)


@pytest.fixture(scope="module")
def mission():
    m = nav_mission(outage_minutes=1.0, open_seconds=60.0)
    return m, simulate_ideal_imu(m.traj, m.frame, 200.0)


def test_stop_detector_finds_the_stops(mission):
    m, imu0 = mission
    imu, _ = add_imu_errors(imu0, IMU_GRADES["tactical"], seed=1)
    idx = np.arange(0, len(imu), 20)
    flags = _static_flags(imu, idx, NavConfig(static_gyro_std_dps=0.05))
    t = imu.t[idx]
    # moving: any speed, or turning faster than the detector's mean-rate threshold (0.2 deg/s; slower
    # starts of a turn on the spot are indistinguishable from a stop over a 1-s window)
    moving = (np.linalg.norm(m.traj.velocity(t), axis=1) > 1e-3) | (
        np.linalg.norm(m.traj.angular_rate_body(t), axis=1) > np.radians(0.2))
    inner = np.zeros(len(t), bool)  # well inside a stop: the 1-s window sees only the stop
    for a, b in m.stops:
        inner |= (t >= a + 1.1) & (t <= b)
    assert not np.any(flags & moving)  # never a stop while moving (a false ZUPT is the damaging error)
    assert np.mean(flags[inner]) > 0.95


def test_mems_heading_from_motion_and_velocity_updates(mission):
    m, imu0 = mission
    imu, _ = add_imu_errors(imu0, IMU_GRADES["mems"], seed=2)
    gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, rate_hz=2.0, outages=m.outages, seed=3)
    t = gnss.t
    R = m.frame.ecef_from_world
    v_ant = m.traj.velocity(t)  # antenna velocity = body velocity + rotation × lever arm (added below)
    w_world = np.einsum("nij,nj->ni", m.traj.world_from_body(t),
                        np.cross(m.traj.angular_rate_body(t), np.asarray(LEVER)))
    v_enu_noisy = (v_ant + w_world) + np.random.default_rng(4).normal(0, 0.02, (len(t), 3))
    gnss_v = gnss.with_velocity_enu(v_enu_noisy @ (R.T @ R), np.full((len(t), 3), 0.02))
    cfg = NavConfig(imu_grade="mems", lever_arm_antenna_m=LEVER, alignment="motion", align_static_s=50.0,
                    align_motion_speed_mps=1.0, nhc_sigma_mps=(0.01, 0.03))
    a = run_navigation(imu, gnss, cfg, static_windows=m.stops, detect_stops=False)
    heading_true = m.traj.rpy_world(m.traj.t_start)[2]
    assert abs(a.alignment_rpy[2] - heading_true) < np.radians(3.0)
    b = run_navigation(imu, gnss_v, NavConfig(**{**cfg.to_dict(), "gnss_velocity_update": True}),
                       static_windows=m.stops, detect_stops=False)
    for res in (a, b):
        e = errors_against_truth(res.smoothed, m.traj, m.frame)
        z = np.sqrt(np.mean((e.pos / e.sigma_pos) ** 2))
        assert 0.3 < z < 2.0, z
    ea = errors_against_truth(a.smoothed, m.traj, m.frame)
    eb = errors_against_truth(b.smoothed, m.traj, m.frame)
    open_sky = ~((ea.t > m.outages[0][0]) & (ea.t < m.outages[0][1]))
    # velocity updates sharpen the open-sky attitude of a MEMS IMU
    assert np.sqrt(np.mean(eb.att[open_sky] ** 2)) < np.sqrt(np.mean(ea.att[open_sky] ** 2))


@pytest.mark.skipif(not (DRIVE / "imu_1934.csv.tag").exists(), reason=f"real drive data not found at {DRIVE}")
def test_real_drive_outage_against_held_back_rtk():
    cfg = NavConfig.from_toml(CONFIG)
    imu = load_imu(DRIVE / "imu_1934.csv", cfg)
    pos = read_rtklib_pos(DRIVE / "gnss_1934_sf.pos")
    win = [(imu.t[0] + 250.0, imu.t[0] + 280.0)]
    res = run_navigation(imu, pos.fixes, NavConfig(**{**cfg.to_dict(), "gnss_outages": win}))
    # sigmas of the right size (3 expected; 0.6 since the vibration-driven noise, whose white model
    # over-predicts at the 0.25-s spacing of the fixes: docs/nav.md)
    assert 0.3 < res.stats.gnss_nis_mean < 6.0
    (row,), _ = held_back_errors(res.forward, res.smoothed, pos.fixes.select(pos.fixes.q == 1),
                                 cfg.lever_arm_antenna_m, win)
    assert row.smo_h_max < 1.0 and row.smo_h_rms < 0.5 * row.fwd_h_rms


def test_static_alignment_warns_when_gyrocompassing_is_meaningless():
    """A MEMS gyro (100 deg/h bias, 7x the earth rate's horizontal part) cannot gyrocompass: the heading
    sigma (~400 deg) is beyond the EKF's small-angle model (a simulated MEMS cart converged 48 deg off),
    so static alignment warns; a navigation-grade one (sigma ~0.01 deg) does not."""
    import warnings

    m = nav_mission(outage_minutes=1.0, open_seconds=60.0)
    imu0 = simulate_ideal_imu(m.traj, m.frame, 100.0, t_end=m.traj.t_start + 12.0)
    gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, t_end=m.traj.t_start + 12.0, seed=1)
    kw = dict(lever_arm_antenna_m=LEVER, align_static_s=10.0)
    with pytest.warns(UserWarning, match="gyrocompassing"):
        run_navigation(imu0, gnss, NavConfig(imu_grade="mems", **kw), smooth=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run_navigation(imu0, gnss, NavConfig(imu_grade="navigation", **kw), smooth=False)


def test_levelling_error_follows_the_accelerometer_bias():
    """Static levelling reads an accelerometer bias b as tilt: the roll/pitch error is
    Alignment.rpy_from_accel @ b (what the filter's initial tilt-bias correlation is built from)."""
    from mmsba.nav.alignment import static_alignment
    from mmsba.nav.imu import IMU_GRADES, ImuData

    m = nav_mission(outage_minutes=1.0, open_seconds=60.0)
    imu0 = simulate_ideal_imu(m.traj, m.frame, 100.0, t_end=m.traj.t_start + 12.0)
    lat = np.radians(m.frame.lat0_deg)
    t_end = m.traj.t_start + 10.0
    al0 = static_alignment(imu0, t_end, lat, m.frame.h0_m, IMU_GRADES["tactical"], gyrocompass=False)
    J = al0.rpy_from_accel
    assert J.shape == (3, 3) and np.all(J[2] == 0.0)
    rng = np.random.default_rng(3)
    for _ in range(5):
        b = rng.normal(0.0, 0.01, 3)  # 1 mg
        imu_b = ImuData(imu0.t, imu0.dtheta, imu0.dvel + b[None, :] * imu0.dt[:, None])
        alb = static_alignment(imu_b, t_end, lat, m.frame.h0_m, IMU_GRADES["tactical"], gyrocompass=False)
        d = alb.rpy[:2] - al0.rpy[:2]
        assert np.abs(d).max() > 1e-4  # ~b / g
        np.testing.assert_allclose(d, (J @ b)[:2], rtol=5e-3, atol=1e-9)  # to first order in b
