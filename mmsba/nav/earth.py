"""WGS84 earth model of the navigation filter (the IMU simulator has its own, :mod:`mmsba.sim.gravity`).

Everything is in ECEF (metres, m/s², rad/s) or geodetic radians. The functions are numba-compiled and
written element-wise, so they accept scalars inside compiled loops and equal-shape arrays from Python.
"""

from __future__ import annotations

import numba
import numpy as np

#: WGS84 semi-major axis (m), flattening, first eccentricity squared.
A_WGS84 = 6378137.0
F_WGS84 = 1.0 / 298.257223563
E2_WGS84 = F_WGS84 * (2.0 - F_WGS84)
B_WGS84 = A_WGS84 * (1.0 - F_WGS84)
#: earth rotation rate (rad/s) and geocentric gravitational constant (m³/s²), WGS84.
OMEGA_IE = 7.292115e-5
GM_WGS84 = 3.986004418e14
#: Somigliana constants of WGS84 normal gravity: equatorial gravity (m/s²), k, and m = ω²a²b/GM.
GAMMA_E = 9.7803253359
K_SOMIGLIANA = 0.00193185265241
M_WGS84 = 0.00344978650684

_EP2 = E2_WGS84 / (1.0 - E2_WGS84)


@numba.njit(cache=True)
def geodetic_from_ecef(x, y, z):
    """ECEF (m) to geodetic latitude, longitude (rad) and ellipsoidal height (m), Bowring, 2 iterations
    (sub-millimetre for terrestrial heights)."""
    p = np.sqrt(x * x + y * y)
    lon = np.arctan2(y, x)
    beta = np.arctan2(z * A_WGS84, p * B_WGS84)
    for _ in range(2):
        sb, cb = np.sin(beta), np.cos(beta)
        lat = np.arctan2(z + _EP2 * B_WGS84 * sb**3, p - E2_WGS84 * A_WGS84 * cb**3)
        beta = np.arctan2((1.0 - F_WGS84) * np.sin(lat), np.cos(lat))
    sl = np.sin(lat)
    n = A_WGS84 / np.sqrt(1.0 - E2_WGS84 * sl * sl)
    h = p * np.cos(lat) + z * sl - A_WGS84 * A_WGS84 / n
    return lat, lon, h


@numba.njit(cache=True)
def normal_gravity(lat, h):
    """WGS84 normal gravity magnitude (m/s²) at geodetic latitude ``lat`` (rad) and height ``h`` (m):
    Somigliana's closed formula with the second-order height term."""
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2_WGS84 * s2)
    return g0 * (1.0 - 2.0 / A_WGS84 * (1.0 + F_WGS84 + M_WGS84 - 2.0 * F_WGS84 * s2) * h
                 + 3.0 * h * h / (A_WGS84 * A_WGS84))


@numba.njit(cache=True)
def gravity_ecef(x, y, z):
    """Normal gravity vector (gravitation plus centrifugal) in ECEF (m/s²) at ECEF point (m), along the
    downward ellipsoid normal. Returns (gx, gy, gz)."""
    lat, lon, h = geodetic_from_ecef(x, y, z)
    g = normal_gravity(lat, h)
    cl = np.cos(lat)
    return -g * cl * np.cos(lon), -g * cl * np.sin(lon), -g * np.sin(lat)


def gravity_ecef_array(r_ecef) -> np.ndarray:
    """:func:`gravity_ecef` for an (..., 3) array of ECEF points (m); returns (..., 3) m/s²."""
    r = np.ascontiguousarray(r_ecef, dtype=float)
    gx, gy, gz = gravity_ecef(r[..., 0], r[..., 1], r[..., 2])
    return np.stack([gx, gy, gz], axis=-1)


_I3 = np.eye(3)
_I3.flags.writeable = False


def gravity_gradient_ecef(r_ecef) -> np.ndarray:
    """d(gravity)/d(position) (3, 3), 1/s², in ECEF: point-mass gravitation gradient plus the centrifugal
    term. Used only in the error-state dynamics, where this approximation is standard."""
    r = np.asarray(r_ecef, dtype=float)
    rn = np.linalg.norm(r)
    u = r / rn
    G = -GM_WGS84 / rn**3 * (_I3 - 3.0 * (u[:, None] * u[None, :]))  # = np.outer(u, u), once per epoch
    G[0, 0] += OMEGA_IE**2
    G[1, 1] += OMEGA_IE**2
    return G


#: earth rotation vector in ECEF (rad/s).
OMEGA_IE_ECEF = np.array([0.0, 0.0, OMEGA_IE])
