"""Datum of a free network: a minimal datum (one pose and one point coordinate held) and the
S-transformation of its solution and covariances to inner constraints over the object points."""

from __future__ import annotations

import numpy as np
import pyceres

from mmsba.adjust.blocks import hold_point_axis
from mmsba.adjust.stats import BlockStats
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import skew


def minimal_datum(problem: pyceres.Problem, pose: np.ndarray, centre: np.ndarray,
                  points: dict[int, np.ndarray]) -> tuple[int, int]:
    """Hold the pose block ``pose`` (6 dof; its camera centre ``centre``) and, for the scale, the coordinate
    of the point farthest from that centre along which it lies farthest; returns (point id, axis)."""
    problem.set_parameter_block_constant(pose)
    pids = list(points)
    xyz = np.array([points[p] for p in pids])
    far = int(np.argmax(np.linalg.norm(xyz - centre, axis=1)))
    axis = int(np.argmax(np.abs(xyz[far] - centre)))
    hold_point_axis(problem, points[pids[far]], axis)
    return pids[far], axis


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising Σ|s R src + t − dst|² (Umeyama 1991)."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    U, D, Vt = np.linalg.svd(b.T @ a / len(src))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / np.mean(np.sum(a * a, axis=1)))
    return s, R, md - s * R @ ms


def _point_pieces(stats: BlockStats, pids: list[int], held: tuple[int, int] | None):
    """Per point A⁻¹ (3×3) and Y (3×m) in x, y, z (a held coordinate: zero rows/columns)."""
    m = stats.Qkk.shape[0]
    Ainv = np.zeros((len(pids), 3, 3))
    Y = np.zeros((len(pids), 3, m))
    for k, pid in enumerate(pids):
        e, n = stats.elim[("point", pid)], stats.elim_size[("point", pid)]
        ax = [a for a in range(3) if not (held and held[0] == pid and held[1] == a)]
        assert len(ax) == n
        Ainv[np.ix_([k], ax, ax)] = stats.Ainv[e][:n, :n]
        Y[k, ax] = stats.Y[e][:n]
    return Ainv, Y


def to_inner_constraints(stats: BlockStats, point_ids: list[int], held: tuple[int, int] | None,
                         pose_params: dict, points: dict, start: dict):
    """S-transformation of a minimal-datum solution to inner constraints over the object points.

    ``stats`` eliminated the points (tangent space, unit variance); ``held`` the minimal datum's
    (point id, axis); ``pose_params``: image id → cam_from_world block; ``start``: the points' start values.
    Returns (poses, points, pose covariances, point covariances) in the moved frame.

    Covariances: Q' = S Q Sᵀ with S = I − E (EᵀWE)⁻¹ EᵀW, E the 7 similarity directions (translation,
    rotation, scale) and W selecting the points. For a pose (cam_from_world R, t; tangent δ = half
    rotation vector, left) E = [[0, −R/2, 0], [−R, 0, t]]; for a point X, E = [I, −[X]×, X]. The
    coordinates are moved by the similarity that fits the adjusted points to their start values (the
    linearised inner constraints).
    """
    if stats.eliminated != "points":
        raise ValueError("inner constraints need statistics with the points eliminated")
    pids = point_ids
    npts = len(pids)
    # 1. Move the coordinates: the similarity fitting the adjusted points to their start values.
    Xa = np.array([points[p] for p in pids])
    X0 = np.array([start.get(p, points[p]) for p in pids])
    s, R, t = umeyama(Xa, X0)
    pts = {p: s * R @ points[p] + t for p in pids}
    poses = {}
    for iid, p in pose_params.items():
        w = Rigid3.from_quat_xyzw(p[:4], p[4:]).inverse()  # world_from_cam
        c = Rigid3(R @ w.R, s * R @ w.t + t).inverse()
        poses[iid] = np.r_[c.quat_xyzw, c.t]
    # 2. The minimal-datum covariance in the moved frame: points dX' = sR dX, pose δt' = s δt.
    pose_cols = {key: sl for (kind, key), sl in stats.kept.items() if kind == "pose"}
    m = stats.Qkk.shape[0]
    dc = np.ones(m)
    for sl in pose_cols.values():
        dc[sl.start + 3 : sl.stop] = s
    Qcc = stats.Qkk * np.outer(dc, dc)
    Ainv0, Y0 = _point_pieces(stats, pids, held)
    Ainv = s * s * np.einsum("ij,pjk,lk->pil", R, Ainv0, R)
    Y = s * np.einsum("ij,pjm->pim", R, Y0) / dc

    def qpp(k: int) -> np.ndarray:
        return Ainv[k] + Y[k] @ Qcc @ Y[k].T

    # 3. S-transformation with E at the moved values.
    X = np.array([pts[p] for p in pids])
    Ep = np.zeros((npts, 3, 7))
    Ep[:, :, :3] = np.eye(3)
    Ep[:, :, 3:6] = -skew(X)
    Ep[:, :, 6] = X
    YE = np.einsum("pim,pik->mk", Y, Ep)  # Σ_p Y_pᵀ E_p  (m×7)
    QYE = Qcc @ YE
    QppE = np.einsum("pij,pjk->pik", Ainv, Ep) + np.einsum("pim,mk->pik", Y, QYE)
    Uc = -QYE  # (EᵀW Q_pc)ᵀ, m×7
    F = np.linalg.inv(np.einsum("pik,pil->kl", Ep, Ep))
    G = F @ np.einsum("pik,pil->kl", Ep, QppE) @ F

    def transformed(E_b: np.ndarray, Q_b: np.ndarray, U_b: np.ndarray) -> np.ndarray:
        """Q'_bb of a block with E rows E_b (k×7), Q_bb, and U_b = (EᵀWQ)[:, b]ᵀ (k×7)."""
        K = E_b @ F @ U_b.T
        return Q_b - K - K.T + E_b @ G @ E_b.T

    pose_cov = {}
    for iid, p in poses.items():
        T = Rigid3.from_quat_xyzw(p[:4], p[4:])
        E_b = np.zeros((6, 7))
        E_b[:3, 3:6] = -T.R / 2
        E_b[3:, :3] = -T.R
        E_b[3:, 6] = T.t
        if iid in pose_cols:
            sl = pose_cols[iid]
            Q_b, U_b = Qcc[sl, sl], Uc[sl]
        else:  # the image held by the minimal datum
            Q_b, U_b = np.zeros((6, 6)), np.zeros((6, 7))
        pose_cov[iid] = transformed(E_b, Q_b, U_b)
    point_cov = {pid: transformed(Ep[k], qpp(k), QppE[k]) for k, pid in enumerate(pids)}
    return poses, pts, pose_cov, point_cov
