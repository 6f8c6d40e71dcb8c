"""Initial alignment: static levelling plus gyrocompassing, or levelling plus heading from motion.

Frames: body FRD, local level NED. At rest the accelerometers sense f^b = C_b^nᵀ (0, 0, −g) and the
gyros ω^b = C_b^nᵀ (ω_ie cos L, 0, −ω_ie sin L), so roll = atan2(−f_y, −f_z),
pitch = atan2(f_x, √(f_y² + f_z²)) and, with ω_h the gyro rates rotated to the levelled frame,
heading = atan2(−ω_h,y, ω_h,x).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.rotations import rot_x, rot_y, rpy_to_matrix
from mmsba.nav.earth import OMEGA_IE, normal_gravity
from mmsba.nav.imu import ImuData, ImuGrade


@dataclass
class Alignment:
    """Initial attitude: roll, pitch, heading (rad, FRD vs local NED) with 1-sigma (3,) rad, and
    ``rpy_from_accel`` (3, 3): how the levelling's roll, pitch (and heading: row 0) move with an error in
    the measured specific force (body, m/s²): an accelerometer bias b gives the attitude error
    ``rpy_from_accel @ b``, so the initial tilt and accelerometer-bias errors are correlated (None: not)."""

    rpy: np.ndarray
    sigma_rpy: np.ndarray
    rpy_from_accel: np.ndarray | None = None

    @property
    def ned_from_body(self) -> np.ndarray:
        return rpy_to_matrix(*self.rpy)


def static_alignment(imu: ImuData, t_end: float, lat_rad: float, h_m: float, grade: ImuGrade,
                     gyrocompass: bool = True) -> Alignment:
    """Align from the samples with t <= ``t_end`` (the IMU at rest). Heading by gyrocompassing if
    ``gyrocompass`` (needs a navigation-grade gyro: sigma ≈ gyro bias / (ω_ie cos L)), else 0 with an
    infinite sigma (to be set from motion)."""
    sel = imu.t <= t_end
    T = float(np.sum(imu.dt[sel]))
    if T <= 0:
        raise ValueError("no IMU samples in the static alignment window")
    f = imu.dvel[sel].sum(0) / T
    w = imu.dtheta[sel].sum(0) / T
    roll, pitch = _level(f)
    J = np.zeros((3, 3))  # d(roll, pitch)/d(specific force), central differences
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-4
        J[:2, k] = (np.array(_level(f + d)) - np.array(_level(f - d))) / 2e-4
    g = normal_gravity(lat_rad, h_m)
    acc_sig = np.hypot(grade.accel_bias, grade.accel_bias_gm) + grade.vrw / np.sqrt(T)
    sig_level = acc_sig / g
    if gyrocompass:
        wh = rot_y(pitch) @ rot_x(roll) @ w
        heading = np.arctan2(-wh[1], wh[0])
        gyro_sig = np.hypot(grade.gyro_bias, grade.gyro_bias_gm) + grade.arw / np.sqrt(T)
        sig_h = np.hypot(gyro_sig / (OMEGA_IE * np.cos(lat_rad)), sig_level * np.tan(lat_rad))
    else:
        heading, sig_h = 0.0, np.inf
    return Alignment(np.array([roll, pitch, heading]), np.array([sig_level, sig_level, sig_h]), J)


def _level(f: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (rad) of an FRD body at rest from its mean specific force ``f`` (m/s²)."""
    return float(np.arctan2(-f[1], -f[2])), float(np.arctan2(f[0], np.hypot(f[1], f[2])))


def heading_from_track(t_gnss, enu_gnss, imu: ImuData, t_start: float, rpy0, min_speed: float = 2.0,
                       span_s: float = 2.0) -> tuple[float, float]:
    """Heading (rad, NED) at ``t_start`` from the first GNSS track segment faster than ``min_speed``
    m/s, minus the heading change the gyros measured from ``t_start`` until then (levelled with
    ``rpy0``; earth rate neglected). Assumes the vehicle moves forward. Returns (heading, time used)."""
    t = np.asarray(t_gnss, float)
    p = np.asarray(enu_gnss, float)
    for i in range(len(t)):
        if t[i] < t_start:
            continue
        j = np.searchsorted(t, t[i] + span_s)
        if j >= len(t):
            break
        d = p[j, :2] - p[i, :2]
        if np.linalg.norm(d) / (t[j] - t[i]) > min_speed:
            tm = 0.5 * (t[i] + t[j])
            course = np.arctan2(d[0], d[1])
            sel = (imu.t > t_start) & (imu.t <= tm)
            r, pch = rpy0[0], rpy0[1]
            dth = imu.dtheta[sel]
            dpsi = np.sum((np.sin(r) * dth[:, 1] + np.cos(r) * dth[:, 2]) / np.cos(pch))
            return float(course - dpsi), float(tm)
    raise ValueError("no GNSS track segment fast enough for heading from motion")
