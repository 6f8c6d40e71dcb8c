"""Residual blocks, one kind per measurement type, all whitened (unit a-priori variance).

- image measurement: pycolmap's C++ ``ReprojErrorCost`` (point, cam_from_world, intrinsics) or
  ``RigReprojErrorCost`` (point, cam_from_rig, rig_from_world, intrinsics), px / σ;
- control point: ``pyceres.factors.NormalPrior`` on the point block (mapping frame, m / σ);
- navigation pose errors: :class:`PoseErrorPrior`, a linear whitened prior ``r = W e`` on the body-pose
  errors e of one or more ``body_from_world`` blocks (position m, roll/pitch/heading rad), analytic
  Jacobians. pycolmap's ``AbsolutePosePriorCost`` / ``RelativePosePriorCost`` whiten one pose or one pair in
  the sensor frame and cannot carry the correlation of a navigation error chain across exposures.

A :class:`ResidualGroup` keeps the residual blocks of one kind in the order their rows are evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyceres
import pycolmap
import pycolmap.cost_functions  # noqa: F401  (loads the C++ cost functions)

from mmsba.adjust.tangent import ambient_jacobian, body_pose_error, body_pose_error_jacobian

_EYE2 = np.eye(2)


@dataclass
class ResidualGroup:
    """Residual blocks of one kind (``rows`` residuals each) and a key per block (e.g. an observation index)."""

    kind: str
    rows: int
    blocks: list = field(default_factory=list)
    keys: list = field(default_factory=list)

    def add(self, block, key) -> None:
        self.blocks.append(block)
        self.keys.append(key)

    def remove(self, problem: pyceres.Problem, drop: np.ndarray) -> None:
        """Take the blocks where ``drop`` (bool per block) is True out of the problem and the group."""
        for j in np.flatnonzero(drop):
            problem.remove_residual_block(self.blocks[j])
        self.blocks = [b for b, d in zip(self.blocks, drop, strict=True) if not d]
        self.keys = [k for k, d in zip(self.keys, drop, strict=True) if not d]


def reprojection(problem: pyceres.Problem, model, xy: np.ndarray, sigma_px: float, point: np.ndarray,
                 cam_from_world: np.ndarray, camera: np.ndarray, loss: pyceres.LossFunction | None = None):
    """An image measurement ``xy`` (px) of σ ``sigma_px``, optionally under a robust ``loss``; returns the residual
    block."""
    reproj = pycolmap.cost_functions.ReprojErrorCost
    cost = reproj(model, xy) if sigma_px == 1.0 else reproj(model, _EYE2 * (sigma_px * sigma_px), xy)
    return problem.add_residual_block(cost, loss, [point, cam_from_world, camera])


def rig_reprojection(problem: pyceres.Problem, model, xy: np.ndarray, sigma_px: float, point: np.ndarray,
                     cam_from_rig: np.ndarray, rig_from_world: np.ndarray, camera: np.ndarray):
    """An image measurement of a rig camera; returns the residual block."""
    cost = pycolmap.cost_functions.RigReprojErrorCost(model, _EYE2 * (sigma_px * sigma_px), xy)
    return problem.add_residual_block(cost, None, [point, cam_from_rig, rig_from_world, camera])


def point_prior(problem: pyceres.Problem, xyz: np.ndarray, sigma: np.ndarray, point: np.ndarray):
    """Surveyed coordinates ``xyz`` (m) with per-axis σ (m) of a point block; returns the residual block."""
    cov = np.diag(np.maximum(np.asarray(sigma, dtype=float), 1e-9) ** 2)
    return problem.add_residual_block(pyceres.factors.NormalPrior(np.asarray(xyz, dtype=float), cov), None, [point])


class PoseErrorPrior(pyceres.CostFunction):
    """r = W e with e the stacked body-pose errors (:func:`mmsba.adjust.tangent.body_pose_error`) of the
    ``body_from_world`` blocks against their navigation poses ``nav`` = [(position, rpy, world_from_ned)];
    W (n × 6·len(nav)) whitens e (e.g. L⁻¹ of the errors' joint covariance L Lᵀ). Jacobians analytic:
    W times the per-block error Jacobian along the tangent, mapped to the 7 block numbers.

    With ``rates`` ((len(nav), 6): d(E, N, U, roll, pitch, heading)/dt of the navigation poses at their
    stamped times, m/s and rad/s) a last parameter block of size 1 is the camera–IMU time offset δ (s):
    the exposure's navigation pose is the trajectory at (stamped time + δ), to first order
    ``nav + rates δ``, so e_k = body_pose_error(pose_k, nav_k) − rates_k δ and ∂r/∂δ = −W vec(rates)."""

    def __init__(self, nav: list, W: np.ndarray, rates: np.ndarray | None = None):
        pyceres.CostFunction.__init__(self)
        self.nav = nav
        self.W = np.asarray(W, dtype=float)
        if self.W.shape[1] != 6 * len(nav):
            raise ValueError("PoseErrorPrior: W needs 6 columns per pose")
        self.rates = None if rates is None else np.asarray(rates, dtype=float).reshape(-1)
        if self.rates is not None and len(self.rates) != 6 * len(nav):
            raise ValueError("PoseErrorPrior: rates need 6 numbers per pose")
        self.set_num_residuals(self.W.shape[0])
        self.set_parameter_block_sizes([7] * len(nav) + ([1] if self.rates is not None else []))

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802  (pyceres API)
        n = len(self.nav)
        blocks = [np.asarray(p, dtype=float) for p in parameters[:n]]
        e = np.concatenate([body_pose_error(b, *nv) for b, nv in zip(blocks, self.nav, strict=True)])
        if self.rates is not None:
            e = e - self.rates * float(parameters[n][0])
        residuals[:] = self.W @ e
        if jacobians is not None:
            for b, x in enumerate(blocks):
                if jacobians[b] is None:
                    continue
                D = ambient_jacobian(body_pose_error_jacobian(x, self.nav[b][2]), x)
                jacobians[b][:] = (self.W[:, 6 * b : 6 * b + 6] @ D).ravel()
            if self.rates is not None and jacobians[n] is not None:
                jacobians[n][:] = -(self.W @ self.rates)
        return True


def whitening(cov: np.ndarray, what: str) -> np.ndarray:
    """L⁻¹ for C = L Lᵀ (lower-triangular Cholesky factor), so that L⁻¹ e has unit covariance."""
    from scipy.linalg import cholesky, solve_triangular

    try:
        L = cholesky(cov, lower=True)
    except np.linalg.LinAlgError:
        raise ValueError(f"{what}: the joint covariance is not positive definite") from None
    return solve_triangular(L, np.eye(len(cov)), lower=True)
