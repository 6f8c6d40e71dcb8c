"""Strapdown mechanization in ECEF with coning and sculling corrections (numba-compiled).

Nominal state: ECEF position r (m), ECEF velocity v (m/s) of the body origin, and attitude
C = R_ecef_from_body. One IMU interval of length dt with corrected increments Δθ, Δv (previous
interval's Δθ', Δv' for the second-order terms, Savage's two-sample forms):

    φ     = Δθ + (Δθ' × Δθ) / 12                                   (coning)
    Δv_b  = Δv + (Δθ × Δv) / 2 + (Δθ' × Δv + Δv' × Δθ) / 12        (rotation + sculling)
    v    += Rz(−ω_ie dt/2) C Δv_b + (g(r_mid) − 2 ω_ie × v_mid) dt  (earth rotation, Coriolis, gravity)
    r    += (v_old + v_new) dt / 2
    C     = Rz(−ω_ie dt) C exp([φ×])                                (earth rate, body rotation)

g is :func:`mmsba.nav.earth.gravity_ecef`, the same WGS84 normal gravity as the simulator uses.
Sensor errors are removed first: Δθ_c = (Δθ − b_g dt)(1 − s_g), Δv_c = (Δv − b_a dt)(1 − s_a).
"""

from __future__ import annotations

import numba
import numpy as np

from mmsba.nav.earth import OMEGA_IE, gravity_ecef


@numba.njit(cache=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@numba.njit(cache=True)
def _exp_so3(p0, p1, p2, out):
    th2 = p0 * p0 + p1 * p1 + p2 * p2
    th = np.sqrt(th2)
    if th < 1e-8:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / th2
    out[0, 0] = 1.0 - b * (p1 * p1 + p2 * p2)
    out[1, 1] = 1.0 - b * (p0 * p0 + p2 * p2)
    out[2, 2] = 1.0 - b * (p0 * p0 + p1 * p1)
    out[0, 1] = -a * p2 + b * p0 * p1
    out[1, 0] = a * p2 + b * p0 * p1
    out[0, 2] = a * p1 + b * p0 * p2
    out[2, 0] = -a * p1 + b * p0 * p2
    out[1, 2] = -a * p0 + b * p1 * p2
    out[2, 1] = a * p0 + b * p1 * p2


@numba.njit(cache=True)
def mechanize(r, v, C, prev, dtheta, dvel, dts, bg, ba, sg, sa, sums):
    """Mechanize samples ``dtheta``, ``dvel`` (n, 3), intervals ``dts`` (n,), in place.

    r, v (3,), C (3, 3) R_ecef_from_body: nominal state, updated in place. ``prev`` (6,): the previous
    corrected (Δθ, Δv), updated. bg, ba (3,) rad/s, m/s²; sg, sa (3,) scale factors.
    ``sums`` (9,) receives Σ C Δv_b (ECEF, m/s), Σ Δv_c (body, m/s) and Σ Δθ_c (body, rad) for the
    error-state dynamics.
    """
    E = np.empty((3, 3))
    Cn = np.empty((3, 3))
    sums[:] = 0.0
    for k in range(dtheta.shape[0]):
        dt = dts[k]
        t0 = (dtheta[k, 0] - bg[0] * dt) * (1.0 - sg[0])
        t1 = (dtheta[k, 1] - bg[1] * dt) * (1.0 - sg[1])
        t2 = (dtheta[k, 2] - bg[2] * dt) * (1.0 - sg[2])
        u0 = (dvel[k, 0] - ba[0] * dt) * (1.0 - sa[0])
        u1 = (dvel[k, 1] - ba[1] * dt) * (1.0 - sa[1])
        u2 = (dvel[k, 2] - ba[2] * dt) * (1.0 - sa[2])
        c0, c1, c2 = _cross(prev[0], prev[1], prev[2], t0, t1, t2)
        p0, p1, p2 = t0 + c0 / 12.0, t1 + c1 / 12.0, t2 + c2 / 12.0
        r0, r1, r2 = _cross(t0, t1, t2, u0, u1, u2)
        s0, s1, s2 = _cross(prev[0], prev[1], prev[2], u0, u1, u2)
        q0, q1, q2 = _cross(prev[3], prev[4], prev[5], t0, t1, t2)
        w0 = u0 + 0.5 * r0 + (s0 + q0) / 12.0
        w1 = u1 + 0.5 * r1 + (s1 + q1) / 12.0
        w2 = u2 + 0.5 * r2 + (s2 + q2) / 12.0
        # specific-force increment in ECEF at mid-interval earth orientation
        e0 = C[0, 0] * w0 + C[0, 1] * w1 + C[0, 2] * w2
        e1 = C[1, 0] * w0 + C[1, 1] * w1 + C[1, 2] * w2
        e2 = C[2, 0] * w0 + C[2, 1] * w1 + C[2, 2] * w2
        ha = 0.5 * OMEGA_IE * dt
        f0 = e0 + ha * e1
        f1 = e1 - ha * e0
        f2 = e2
        gx, gy, gz = gravity_ecef(r[0] + 0.5 * v[0] * dt, r[1] + 0.5 * v[1] * dt, r[2] + 0.5 * v[2] * dt)
        vm0 = v[0] + 0.5 * (f0 + gx * dt)
        vm1 = v[1] + 0.5 * (f1 + gy * dt)
        vn0 = v[0] + f0 + (gx + 2.0 * OMEGA_IE * vm1) * dt
        vn1 = v[1] + f1 + (gy - 2.0 * OMEGA_IE * vm0) * dt
        vn2 = v[2] + f2 + gz * dt
        r[0] += 0.5 * (v[0] + vn0) * dt
        r[1] += 0.5 * (v[1] + vn1) * dt
        r[2] += 0.5 * (v[2] + vn2) * dt
        v[0], v[1], v[2] = vn0, vn1, vn2
        # attitude: C <- Rz(-w dt) C exp(phi)
        _exp_so3(p0, p1, p2, E)
        for i in range(3):
            for j in range(3):
                Cn[i, j] = C[i, 0] * E[0, j] + C[i, 1] * E[1, j] + C[i, 2] * E[2, j]
        ce, se = np.cos(OMEGA_IE * dt), np.sin(OMEGA_IE * dt)
        for j in range(3):
            C[0, j] = ce * Cn[0, j] + se * Cn[1, j]
            C[1, j] = -se * Cn[0, j] + ce * Cn[1, j]
            C[2, j] = Cn[2, j]
        prev[0], prev[1], prev[2], prev[3], prev[4], prev[5] = t0, t1, t2, u0, u1, u2
        sums[0] += f0
        sums[1] += f1
        sums[2] += f2
        sums[3] += u0
        sums[4] += u1
        sums[5] += u2
        sums[6] += t0
        sums[7] += t1
        sums[8] += t2
    # re-orthonormalise (first-order polar correction)
    for i in range(3):
        for j in range(3):
            E[i, j] = C[0, i] * C[0, j] + C[1, i] * C[1, j] + C[2, i] * C[2, j]
    for i in range(3):
        for j in range(3):
            Cn[i, j] = C[i, j]
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(3):
                acc += Cn[i, m] * ((1.5 if m == j else 0.0) - 0.5 * E[m, j])
            C[i, j] = acc


class NavState:
    """Nominal navigation state: ECEF position r (m), velocity v (m/s), C = R_ecef_from_body, sensor
    biases bg (rad/s), ba (m/s²) and scale factors sg, sa; plus the previous increments for coning."""

    def __init__(self, r, v, C, bg=None, ba=None, sg=None, sa=None):
        self.r = np.array(r, dtype=float)
        self.v = np.array(v, dtype=float)
        self.C = np.array(C, dtype=float)
        z = np.zeros(3)
        self.bg = z.copy() if bg is None else np.array(bg, float)
        self.ba = z.copy() if ba is None else np.array(ba, float)
        self.sg = z.copy() if sg is None else np.array(sg, float)
        self.sa = z.copy() if sa is None else np.array(sa, float)
        self.prev = np.zeros(6)
        self.sums = np.zeros(9)

    def propagate(self, dtheta, dvel, dts) -> None:
        """Mechanize IMU increments (n, 3) with intervals (n,) s."""
        mechanize(self.r, self.v, self.C, self.prev, dtheta, dvel, dts, self.bg, self.ba, self.sg, self.sa,
                  self.sums)

    def pack(self) -> np.ndarray:
        """(27,) = r, v, C row-major, bg, ba, sg, sa."""
        return np.concatenate([self.r, self.v, self.C.ravel(), self.bg, self.ba, self.sg, self.sa])

    @staticmethod
    def unpack(x) -> NavState:
        return NavState(x[0:3], x[3:6], np.asarray(x[6:15]).reshape(3, 3), x[15:18], x[18:21], x[21:24],
                        x[24:27])
