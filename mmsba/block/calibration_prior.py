"""The system calibration (lever arms, boresights: calibration.json) as a prior of the block adjustment, so
that the block refines it and its uncertainty reaches every adjusted pose, point and trajectory epoch.

The rig's camera blocks are pycolmap's ``cam_from_rig`` = cam_from_body poses ``[qx, qy, qz, qw, t]``
(rotation updated as ``q ← exp(2δ) ⊗ q``, camera frame; translation ``t ← t + δt``: see
:mod:`mmsba.adjust.tangent`). The prior is one residual block over every refined camera,
``r = W τ``, with ``τ_c = [½ log(R_c R0_cᵀ), t_c − t0_c]`` the tangent difference of camera c's block from the
calibration's, and ``W`` whitening the joint covariance of all the cameras' τ: calibration.json's 6×6 per
camera and its cross covariances (a two-step or one-step calibration correlates the cameras), both over
(lever arm x, y, z in the body frame m, body_from_photo omega, phi, kappa rad), mapped through the
Jacobian of τ with respect to those numbers (smooth also near phi = ±90°, where the angles are not)."""

from __future__ import annotations

import numpy as np
import pyceres

from mmsba.adjust.residuals import whitening
from mmsba.adjust.tangent import ambient_jacobian, quat_matrix
from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration, calibration_from_body_from_cam
from mmsba.geometry.rotations import log_so3, skew
from mmsba.io.calibration import SystemCalibration


def _tau(R: np.ndarray, t: np.ndarray, R0: np.ndarray, t0: np.ndarray) -> np.ndarray:
    return np.concatenate([0.5 * log_so3(R @ R0.T), t - t0])


def _inverse_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """J_l⁻¹(φ) of SO(3): log(exp(ε) exp(φ)) = φ + J_l⁻¹(φ) ε + O(ε²)."""
    th = float(np.linalg.norm(phi))
    S = skew(phi)
    if th < 1e-8:
        return np.eye(3) - 0.5 * S + S @ S / 12.0
    return np.eye(3) - 0.5 * S + (1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))) * S @ S


def tangent_covariance(calibration: SystemCalibration, cam_ids: list[str]) -> np.ndarray:
    """Joint covariance (6n × 6n) of the cameras' τ (module docstring) from calibration.json's covariances."""
    n = len(cam_ids)
    G = []
    for cid in cam_ids:
        c = calibration.cameras[cid]
        if c.covariance is None:
            raise ValueError(f"block BA --refine-calibration: calibration.json gives camera {cid} no covariance: "
                             "the calibration cannot be a prior without its uncertainty (hold it: the default)")
        cfb0 = c.body_from_cam.inverse()
        q0 = np.concatenate(calibration_from_body_from_cam(c.body_from_cam))
        Gc = np.empty((6, 6))
        for j in range(6):
            d = np.zeros(6)
            d[j] = 1e-7
            hi = body_from_cam_from_calibration(q0[:3] + d[:3], *(q0[3:] + d[3:])).inverse()
            lo = body_from_cam_from_calibration(q0[:3] - d[:3], *(q0[3:] - d[3:])).inverse()
            Gc[:, j] = (_tau(hi.R, hi.t, cfb0.R, cfb0.t) - _tau(lo.R, lo.t, cfb0.R, cfb0.t)) / 2e-7
        G.append(Gc)
    C = np.zeros((6 * n, 6 * n))
    for a, ca in enumerate(cam_ids):
        C[6 * a:6 * a + 6, 6 * a:6 * a + 6] = G[a] @ calibration.cameras[ca].covariance @ G[a].T
        for b in range(a + 1, n):
            X = calibration.cross_covariance(ca, cam_ids[b])
            if X is not None:
                C[6 * a:6 * a + 6, 6 * b:6 * b + 6] = G[a] @ X @ G[b].T
                C[6 * b:6 * b + 6, 6 * a:6 * a + 6] = C[6 * a:6 * a + 6, 6 * b:6 * b + 6].T
    return 0.5 * (C + C.T)


class CalibrationPriorCost(pyceres.CostFunction):
    """r = W [τ_1; …; τ_n] over the cam_from_body blocks of n cameras (module docstring); analytic
    Jacobians (J_l⁻¹ of the rotation difference, identity for the translation)."""

    def __init__(self, cam_from_body0: list[Rigid3], cov: np.ndarray):
        pyceres.CostFunction.__init__(self)
        self.R0 = [c.R for c in cam_from_body0]
        self.t0 = [c.t for c in cam_from_body0]
        self.W = whitening(cov, "block BA: the calibration's covariance")
        self.set_num_residuals(6 * len(cam_from_body0))
        self.set_parameter_block_sizes([7] * len(cam_from_body0))

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802  (pyceres API)
        taus, D = [], []
        for x, R0, t0 in zip(parameters, self.R0, self.t0, strict=True):
            x = np.asarray(x, dtype=float)
            R = quat_matrix(x[:4])
            tau = _tau(R, x[4:], R0, t0)
            taus.append(tau)
            Jt = np.zeros((6, 6))
            Jt[:3, :3] = _inverse_left_jacobian(2.0 * tau[:3])  # d(½ log(exp(2ε) R R0ᵀ))/dε
            Jt[3:, 3:] = np.eye(3)
            D.append(ambient_jacobian(Jt, x))
        residuals[:] = self.W @ np.concatenate(taus)
        if jacobians is not None:
            for c, Dc in enumerate(D):
                if jacobians[c] is not None:
                    jacobians[c][:] = (self.W[:, 6 * c:6 * c + 6] @ Dc).ravel()
        return True
