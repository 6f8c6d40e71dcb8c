"""Measurement containers of the navigation filter: GNSS antenna positions and generic pose updates.

All are held in ECEF (m) with covariances in ECEF axes; constructors take geodetic or mapping-frame
values and convert once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from mmsba.geometry.frames import MappingFrame, ecef_from_enu_rotation


@dataclass
class GnssFixes:
    """GNSS antenna positions: ``t`` (N,) GPS s, ``r_ecef`` (N, 3) m, ``cov_ecef`` (N, 3, 3) m², the
    receiver quality flag ``q`` (N,) (RTKLIB: 1 fix, 2 float, 5 single), and optionally the antenna
    velocity ``v_ecef`` (N, 3) m/s with covariance ``vcov_ecef`` (N, 3, 3) (m/s)²."""

    t: np.ndarray
    r_ecef: np.ndarray
    cov_ecef: np.ndarray
    q: np.ndarray
    v_ecef: np.ndarray | None = None
    vcov_ecef: np.ndarray | None = None

    @staticmethod
    def from_geodetic(t, lat_deg, lon_deg, h, sigma_enu, q=None, cov_enu=None) -> GnssFixes:
        """From geodetic antenna positions (deg, deg, m) and per-axis local E, N, U sigmas (N, 3) m, or
        full local E, N, U covariances ``cov_enu`` (N, 3, 3) m² (then ``sigma_enu`` is ignored)."""
        t = np.asarray(t, float)
        x, y, z = pymap3d.geodetic2ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float),
                                        np.asarray(h, float))
        R = ecef_from_enu_rotation(lat_deg, lon_deg)
        if cov_enu is None:
            cov_enu = np.asarray(sigma_enu, float)[:, :, None] ** 2 * np.eye(3)
        cov = R @ np.asarray(cov_enu, float) @ np.swapaxes(R, 1, 2)
        q = np.ones(len(t), int) if q is None else np.asarray(q, int)
        return GnssFixes(t, np.stack([x, y, z], -1), cov, q)

    def __len__(self) -> int:
        return len(self.t)

    def select(self, mask) -> GnssFixes:
        v = None if self.v_ecef is None else self.v_ecef[mask]
        vc = None if self.vcov_ecef is None else self.vcov_ecef[mask]
        return GnssFixes(self.t[mask], self.r_ecef[mask], self.cov_ecef[mask], self.q[mask], v, vc)

    def with_velocity_enu(self, vel_enu, sigma_enu) -> GnssFixes:
        """The same fixes with antenna velocities given in local E, N, U (N, 3) m/s and their sigmas."""
        import pymap3d as pm

        lat, lon, _ = pm.ecef2geodetic(self.r_ecef[:, 0], self.r_ecef[:, 1], self.r_ecef[:, 2])
        R = ecef_from_enu_rotation(lat, lon)
        v = np.einsum("nij,nj->ni", R, np.asarray(vel_enu, float))
        s2 = np.asarray(sigma_enu, float)[:, :, None] ** 2 * np.eye(3)
        return GnssFixes(self.t, self.r_ecef, self.cov_ecef, self.q, v, R @ s2 @ np.swapaxes(R, 1, 2))

    def without_windows(self, windows) -> GnssFixes:
        """Drop fixes inside any [t0, t1] window (GNSS outages)."""
        keep = np.ones(len(self), bool)
        for t0, t1 in windows:
            keep &= ~((self.t >= t0) & (self.t <= t1))
        return self.select(keep)


@dataclass
class PoseUpdate:
    """A pose measurement of the body at ``time`` (GPS s): ECEF position of the body origin (3,) m
    and/or attitude R_ecef_from_body, with covariance ``cov`` (3, 3) or (6, 6) [position first] in
    ECEF axes; the attitude covariance is of the rotation vector ε in R_true = exp([ε×]) R_meas (rad²).
    This is what control-point feedback (resection through the boresight and lever arm) feeds in."""

    time: float
    r_ecef: np.ndarray | None
    C_ecef_from_body: np.ndarray | None
    cov: np.ndarray
    #: (6, m) sensitivity of this update's error (estimate − truth, ECEF [δr, ψ]) to the shared errors
    #: (:class:`mmsba.nav.shared_errors.SharedErrors`); ``cov`` is then the independent part only
    G: np.ndarray | None = None

    @staticmethod
    def from_world(frame: MappingFrame, time: float, position_world=None, world_from_body=None,
                   cov_position_world=None, cov_attitude_world=None) -> PoseUpdate:
        """From a mapping-frame position (ENU, m) and/or R_world_from_body with covariances in
        mapping-frame axes (m², rad² of the world-side rotation vector)."""
        R = frame.ecef_from_world
        r = None if position_world is None else frame.ecef_from_enu(np.asarray(position_world, float))
        C = None if world_from_body is None else R @ np.asarray(world_from_body, float)
        blocks = []
        if r is not None:
            blocks.append(R @ np.asarray(cov_position_world, float) @ R.T)
        if C is not None:
            blocks.append(R @ np.asarray(cov_attitude_world, float) @ R.T)
        if not blocks:
            raise ValueError("a pose update needs a position and/or an attitude")
        cov = np.zeros((3 * len(blocks), 3 * len(blocks)))
        for i, b in enumerate(blocks):
            cov[3 * i:3 * i + 3, 3 * i:3 * i + 3] = b
        return PoseUpdate(float(time), r, C, cov)


def pose_updates_from_table(table, shared=None) -> list[PoseUpdate]:
    """Pose updates from a :class:`mmsba.io.poses.PoseTable` (poses.csv): body position and attitude
    with the full 6x6 covariance, rotated from the local ENU frame at each body position into ECEF.
    With ``shared`` (:class:`mmsba.io.poses_shared.PoseSharedErrors` of the same poses) the covariance
    is the independent part and each update carries its sensitivity G to the shared errors."""
    from mmsba.geometry.rotations import ENU_FROM_NED, rpy_to_matrix

    out = []
    for i in range(len(table)):
        lat, lon, h = float(table.lat_deg[i]), float(table.lon_deg[i]), float(table.h[i])
        R = ecef_from_enu_rotation(lat, lon)
        r = np.array(pymap3d.geodetic2ecef(lat, lon, h), float)
        C = R @ ENU_FROM_NED @ rpy_to_matrix(*table.rpy[i])
        B = np.zeros((6, 6))
        B[:3, :3] = R
        B[3:, 3:] = R
        cov = B @ (table.cov[i] if shared is None else shared.cov_independent[i]) @ B.T
        G = None if shared is None else B @ shared.G[i]
        out.append(PoseUpdate(float(table.time[i]), r, C, 0.5 * (cov + cov.T), G))
    return out
