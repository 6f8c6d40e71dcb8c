"""Pose blocks and their Ceres tangent space, and Jacobians of derived quantities along it.

A pose block is the 7 numbers ``[qx, qy, qz, qw, tx, ty, tz]`` of a ``*_from_world`` Rigid3 (pycolmap's
layout). Its manifold (given by pycolmap: Eigen quaternion × Euclidean) updates the rotation as
``q ← [sin|δ| δ/|δ|, cos|δ|] ⊗ q`` — a rotation vector of ``2δ`` left-multiplied, in the block's own
(sensor) frame — and the translation as ``t ← t + δt``; the tangent is ``[δ, δt]`` (6).
"""

from __future__ import annotations

import numpy as np

from mmsba.geometry.rigid import Rigid3, calibration_from_body_from_cam, eop_from_world_from_cam
from mmsba.geometry.rotations import CAM_FROM_PHOTO, exp_so3, matrix_to_opk, matrix_to_rpy, rot_x, rot_y, rot_z, skew


def quat_left_plus(q: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The manifold's update of a quaternion [qx, qy, qz, qw] by the tangent step ``d`` (3)."""
    n = np.linalg.norm(d)
    dq = np.r_[np.sinc(n / np.pi) * d, np.cos(n)]  # [sin|d| d/|d|, cos|d|]
    ax, ay, az, aw = dq
    bx, by, bz, bw = q
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_plus_jacobian(q: np.ndarray) -> np.ndarray:
    """4×3 derivative of :func:`quat_left_plus` at d = 0 (orthonormal columns, orthogonal to a unit q).

    A function of the normalised quaternion has the ambient derivative ``J_tangent @ P.T``."""
    x, y, z, w = q
    return np.array([[w, z, -y], [-z, w, x], [y, -x, w], [-x, -y, -z]])


def ambient_jacobian(J_tangent: np.ndarray, params: np.ndarray) -> np.ndarray:
    """(n×7) Jacobian w.r.t. a pose block's 7 numbers from the (n×6) one along its tangent, for a function
    of the normalised quaternion (exact for a unit quaternion)."""
    P = quat_plus_jacobian(np.asarray(params[:4], dtype=float) / np.linalg.norm(params[:4]))
    return np.hstack([J_tangent[:, :3] @ P.T, J_tangent[:, 3:]])


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion [qx, qy, qz, qw] (normalised first)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def eop_of_pose_params(params: np.ndarray) -> np.ndarray:
    """Pose block [qx qy qz qw tx ty tz] of cam_from_world to EOP [X Y Z (m) omega phi kappa (rad)]."""
    R_cw = quat_matrix(np.asarray(params[:4], dtype=float))
    c, opk = eop_from_world_from_cam(Rigid3(R_cw.T, -R_cw.T @ np.asarray(params[4:], dtype=float)))
    return np.r_[c, opk]


def eops_of_pose_params(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`eop_of_pose_params` of many pose blocks (n, 7) at once: (EOPs (n, 6), R_cam_from_world (n, 3, 3))."""
    P = np.asarray(params, dtype=float).reshape(-1, 7)
    x, y, z, w = (P[:, :4] / np.linalg.norm(P[:, :4], axis=1, keepdims=True)).T
    R = np.empty((len(P), 3, 3))
    R[:, 0] = np.column_stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)])
    R[:, 1] = np.column_stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)])
    R[:, 2] = np.column_stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])
    Rt = np.swapaxes(R, 1, 2)  # world_from_cam
    centre = -np.einsum("nij,nj->ni", Rt, P[:, 4:])
    return np.column_stack([centre, matrix_to_opk(Rt @ CAM_FROM_PHOTO)]), R


def eop_jacobian(params: np.ndarray) -> np.ndarray:
    """6×6 Jacobian of the EOP [X Y Z omega phi kappa] w.r.t. the pose block's Ceres tangent [δ, δt].

    With R = R_cam_from_world, t its translation and the tangent q ← exp(2δ) ⊗ q, t ← t + δt: the centre
    C = −Rᵀt moves by −2Rᵀ[t]× δ − Rᵀ δt; world_from_photo M = Rᵀ F (F = CAM_FROM_PHOTO) becomes
    M exp(−2Fδ), and a right rotation θ of M = Rx(ω) Ry(φ) Rz(κ) changes the angles by H⁻¹θ with
    H = [Rz(κ)ᵀ Ry(φ)ᵀ x̂, Rz(κ)ᵀ ŷ, ẑ] (singular at φ = ±90°, as the angles are)."""
    return eop_jacobians(np.asarray(params, dtype=float).reshape(1, 7))[0]


def eop_jacobians(params: np.ndarray) -> np.ndarray:
    """:func:`eop_jacobian` of many pose blocks (n, 7) at once: (n, 6, 6)."""
    P = np.asarray(params, dtype=float).reshape(-1, 7)
    eops, R = eops_of_pose_params(P)
    Rt = np.swapaxes(R, 1, 2)
    Rz_t = np.swapaxes(rot_z(eops[:, 5]), 1, 2)
    H = np.zeros((len(P), 3, 3))
    H[:, :, 0] = np.einsum("nij,nj->ni", Rz_t, rot_y(eops[:, 4])[:, 0, :])  # Rz(κ)ᵀ Ry(φ)ᵀ x̂: Ry(φ)'s first row
    H[:, :, 1] = Rz_t[:, :, 1]
    H[:, 2, 2] = 1.0
    J = np.zeros((len(P), 6, 6))
    J[:, :3, :3] = -2.0 * Rt @ skew(P[:, 4:])
    J[:, :3, 3:] = -Rt
    J[:, 3:, :3] = np.linalg.solve(H, np.broadcast_to(-2.0 * CAM_FROM_PHOTO, (len(P), 3, 3)))
    return J


def body_pose_error(params: np.ndarray, position: np.ndarray, rpy: np.ndarray, world_from_ned: np.ndarray
                    ) -> np.ndarray:
    """Body-pose error of a ``body_from_world`` block against a navigation pose: (body position − ``position``
    in world m; roll, pitch, heading of ``ned_from_body = world_from_nedᵀ world_from_body`` − ``rpy``, rad,
    wrapped to (−π, π])."""
    R_bw = quat_matrix(np.asarray(params[:4], dtype=float))
    R_wb = R_bw.T
    p = -R_wb @ np.asarray(params[4:], dtype=float)
    d_rpy = matrix_to_rpy(world_from_ned.T @ R_wb) - rpy
    return np.concatenate([p - position, (d_rpy + np.pi) % (2 * np.pi) - np.pi])


def body_pose_error_jacobian(params: np.ndarray, world_from_ned: np.ndarray) -> np.ndarray:
    """6×6 Jacobian of :func:`body_pose_error` along the block's tangent [δ, δt].

    R = R_body_from_world: the position −Rᵀt moves by −2Rᵀ[t]× δ − Rᵀ δt; ned_from_body A = Mᵀ Rᵀ becomes
    A exp(−2δ), and a right rotation θ of A = Rz(h) Ry(p) Rx(r) changes (r, p, h) by H⁻¹θ with
    H = [x̂, Rx(r)ᵀ ŷ, Rx(r)ᵀ Ry(p)ᵀ ẑ] (singular at pitch ±90°)."""
    params = np.asarray(params, dtype=float)
    R = quat_matrix(params[:4])
    roll, pitch, _ = matrix_to_rpy(world_from_ned.T @ R.T)
    Rx_t = rot_x(roll).T
    H = np.column_stack([[1.0, 0.0, 0.0], Rx_t[:, 1], Rx_t @ rot_y(pitch).T[:, 2]])
    J = np.zeros((6, 6))
    J[:3, :3] = -2.0 * R.T @ skew(params[4:])
    J[:3, 3:] = -R.T
    J[3:, :3] = np.linalg.solve(H, -2.0 * np.eye(3))
    return J


def calibration_tangent_jacobian(cam_from_body: Rigid3) -> np.ndarray:
    """6×6 Jacobian of (lever arm, body_from_photo omega, phi, kappa) w.r.t. the tangent [δ, δt] of a
    cam_from_body block (rotation q ← exp(2δ) q, camera frame; translation t ← t + δt), central differences:
    a rig camera's covariance in calibration.json's numbers."""
    def f(x):
        R = exp_so3(2 * x[:3]) @ cam_from_body.R
        lever, opk = calibration_from_body_from_cam(Rigid3(R, cam_from_body.t + x[3:]).inverse())
        return np.concatenate([lever, opk])

    J = np.empty((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = 1e-7
        J[:, j] = (f(d) - f(-d)) / 2e-7
    return J
