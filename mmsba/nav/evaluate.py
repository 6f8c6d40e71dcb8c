"""Errors of a navigation solution against a simulated truth, with the filter's own sigmas."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.frames import MappingFrame, ecef_from_enu_rotation
from mmsba.geometry.rotations import log_so3
from mmsba.nav.smoother import NavSolution
from mmsba.sim.trajectory import SplineTrajectory


@dataclass
class NavErrors:
    """Per epoch: position error (N, 3) m in local E, N, U; attitude error (N, 3) rad in roll, pitch,
    heading; the solution's sigmas of both; NEES of position and of the attitude rotation vector
    (3 dof each, expectation 3 for an honest filter)."""

    t: np.ndarray
    pos: np.ndarray
    att: np.ndarray
    sigma_pos: np.ndarray
    sigma_att: np.ndarray
    nees_pos: np.ndarray
    nees_att: np.ndarray

    def window(self, t0: float, t1: float) -> NavErrors:
        m = (self.t >= t0) & (self.t <= t1)
        return NavErrors(*(getattr(self, f)[m] for f in self.__dataclass_fields__))


def errors_against_truth(sol: NavSolution, traj: SplineTrajectory, frame: MappingFrame) -> NavErrors:
    """Compare ``sol`` (body origin, ECEF) with the truth ``traj`` at the solution epochs."""
    R = frame.ecef_from_world
    r_true = frame.ecef_from_enu(traj.position(sol.t))
    C_true = R @ traj.world_from_body(sol.t)
    dr = sol.r - r_true
    psi = log_so3(sol.C @ np.swapaxes(C_true, 1, 2))
    lat, lon, h, rpy, sig_enu, sig_rpy = sol.local_level()
    R_ee = ecef_from_enu_rotation(lat, lon)
    d_enu = np.einsum("nji,nj->ni", R_ee, dr)
    rpy_true = frame.rpy_from_world_rotation(lat, lon, traj.world_from_body(sol.t))
    d_rpy = (rpy - rpy_true + np.pi) % (2 * np.pi) - np.pi
    nees_p = np.einsum("ni,nij,nj->n", dr, np.linalg.inv(sol.cov_r), dr)
    nees_a = np.einsum("ni,nij,nj->n", psi, np.linalg.inv(sol.cov_att), psi)
    return NavErrors(sol.t, d_enu, d_rpy, sig_enu, sig_rpy, nees_p, nees_a)
