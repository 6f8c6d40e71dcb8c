"""IMU simulation: gravity model, exact inverse mechanization, error model statistics."""

import numpy as np
import pytest

from mmsba.geometry.frames import MappingFrame
from mmsba.geometry.rotations import log_so3
from mmsba.nav.earth import OMEGA_IE, gravity_ecef_array, normal_gravity
from mmsba.nav.mechanization import NavState
from mmsba.sim.imu import IMU_GRADES, ImuData, add_imu_errors, imu_kinematics, simulate_ideal_imu
from mmsba.sim.trajectory import MissionBuilder


def test_normal_gravity_golden_values():
    # WGS84 (NIMA TR8350.2): equator 9.7803253359, pole 9.8321849378 m/s²; free-air gradient ≈ 3.086e-6 /s²
    assert normal_gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert normal_gravity(np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-9)
    grad = (normal_gravity(0.7, 0.0) - normal_gravity(0.7, 100.0)) / 100.0
    assert grad == pytest.approx(3.086e-6, rel=2e-3)


def test_static_imu_senses_gravity_and_earth_rate():
    frame = MappingFrame(40.0, -105.0, 1600.0)
    mb = MissionBuilder(start_xy=(0.0, 0.0), start_heading=np.radians(30.0), vibration_rad=0.0)
    traj = mb.stop(10.0).build()
    w, f = imu_kinematics(traj, frame, np.array([2.0, 5.0]))
    lat = np.radians(40.0)
    g = np.linalg.norm(gravity_ecef_array(frame.ecef_from_enu(traj.position(2.0))))
    # FRD body level, heading 30 deg: f = (0, 0, -g); ω = C_nᵀ (ω cos L, 0, -ω sin L)
    np.testing.assert_allclose(f[0], [0.0, 0.0, -g], atol=1e-9)
    h = np.radians(30.0)
    w_n = OMEGA_IE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
    w_b = np.array([np.cos(h) * w_n[0], -np.sin(h) * w_n[0], w_n[2]])
    np.testing.assert_allclose(w[1], w_b, atol=1e-9 * OMEGA_IE)


def _mission():
    mb = MissionBuilder(start_xy=(0.0, 0.0), t0=1000.0)
    mb.stop(5).drive([[50, 0], [50, 40], [0, 40], [0, 0]], speed=1.5).stop(3).drive([[30, 20]], speed=2.0)
    return mb.stop(2).build()


def test_noise_free_imu_mechanizes_back_to_truth():
    """Exact increments + coning/sculling mechanization reproduce a 2.8-minute drive to a millimetre."""
    frame = MappingFrame(22.99, 120.22, 30.0)
    traj = _mission()
    imu = simulate_ideal_imu(traj, frame, 200.0)
    R = frame.ecef_from_world
    t0 = imu.t[0] - imu.dt[0]
    s = NavState(frame.ecef_from_enu(traj.position(t0)), R @ traj.velocity(t0), R @ traj.world_from_body(t0))
    half = len(imu) // 2
    s.propagate(imu.dtheta[:half], imu.dvel[:half], imu.dt[:half])
    s.propagate(imu.dtheta[half:], imu.dvel[half:], imu.dt[half:])
    te = imu.t[-1]
    assert traj.t_end - t0 > 160
    assert np.linalg.norm(s.r - frame.ecef_from_enu(traj.position(te))) < 2e-3
    assert np.linalg.norm(s.v - R @ traj.velocity(te)) < 2e-5
    assert np.linalg.norm(log_so3(s.C @ (R @ traj.world_from_body(te)).T)) < 1e-8


def test_increments_are_integrals_not_rate_times_dt():
    frame = MappingFrame(22.99, 120.22, 30.0)
    traj = _mission()
    imu = simulate_ideal_imu(traj, frame, 200.0, t_start=1010.0, t_end=1030.0)
    fine = simulate_ideal_imu(traj, frame, 1000.0, t_start=1010.0, t_end=1030.0)
    # 5 fine intervals make one 200 Hz interval: the sums agree to quadrature precision (4-point
    # Gauss-Legendre is exact within a spline piece; intervals straddling a knot leave ~1e-10 m/s),
    # while rate x dt at the interval end is off by ~ jerk dt² / 2 > 1e-6 m/s
    np.testing.assert_allclose(fine.dvel.reshape(-1, 5, 3).sum(1), imu.dvel, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fine.dtheta.reshape(-1, 5, 3).sum(1), imu.dtheta, rtol=0, atol=1e-11)
    w, f = imu_kinematics(traj, frame, imu.t)
    assert np.abs(f * 0.005 - imu.dvel).max() > 1e-6


@pytest.mark.parametrize("name", ["navigation", "mems"])
def test_error_model_statistics(name):
    grade = IMU_GRADES[name]
    n, dt = 200000, 0.005
    t = dt * np.arange(1, n + 1)
    ideal = ImuData(t, np.zeros((n, 3)), np.zeros((n, 3)))
    noisy, err = add_imu_errors(ideal, grade, seed=3)
    resid_g = noisy.dtheta - err.gyro_bias * dt
    resid_a = noisy.dvel - err.accel_bias * dt
    # white-noise std per sample is ARW·√dt; 600k samples -> 0.2 % standard error, 2 % tolerance
    assert np.std(resid_g) / np.sqrt(dt) == pytest.approx(grade.arw, rel=0.02)
    assert np.std(resid_a) / np.sqrt(dt) == pytest.approx(grade.vrw, rel=0.02)
    # Gauss-Markov part: differences over lag << tau have variance 2σ²(1 - exp(-lag/τ))
    lag = 20000
    d = err.gyro_bias[lag:] - err.gyro_bias[:-lag]
    expect = 2 * grade.gyro_bias_gm**2 * (1 - np.exp(-lag * dt / grade.gyro_bias_tau))
    assert np.var(d) == pytest.approx(expect, rel=0.5)  # few correlation lengths: loose but able to fail
