"""Multi-image intersection of points of interest with first-order error propagation.

Every measured point is intersected from its rays (across cameras and stations) in the mapping frame
(ENU, m): a linear start (the point nearest to all rays in the least-squares sense), then Gauss–Newton
on the reprojection error weighted by the image sigmas (px). Per ray the scale ``s`` of Eq. (1) (the
depth along the camera's z axis, m: ``X_cam = s * ray_cam`` with ``ray_cam`` at z = 1) and the range
are reported.

Covariance (m²) of each point::

    Sigma_X = N^-1                                   image part, N = J^T W J, W = diag(1 / sigma_px²)
            + B Sigma_p B^T                          trajectory and calibration part (switchable)

with ``B = dX/dp = -N^-1 J^T W A`` and ``A`` the Jacobian of the reprojections w.r.t. the pose error
parameters ``p`` of all images seeing the point (:mod:`mmsba.georef.poses`). ``p`` holds one
6-vector per *exposure* (images of one exposure share it; exposures correlate through
:func:`trajectory_covariance`) and one 6-vector per *camera* (all its images share it), so errors
that are common to many rays are not averaged away.

Quality test: ``Omega = v^T Sigma_v^+ v`` of the reprojection residuals ``v`` with the stated error
model (image sigmas plus the trajectory and calibration sigmas when the files give them, regardless
of what the reported covariance includes), chi-square with ``2 n - 3`` degrees of freedom; a point is
flagged when ``Omega`` exceeds the ``1 - alpha`` quantile. A point whose largest angle between two
rays is below ``min_angle_deg`` is flagged as weak; one with a ray behind its camera as failed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mmsba.geometry.rotations import skew
from mmsba.georef.camera_proj import Projector
from mmsba.georef.poses import ImagePoses
from mmsba.stats import chi2_quantiles


@dataclass
class IntersectOptions:
    """Options of the intersection (defaults in brackets in the CLI)."""

    propagate_trajectory: bool = True
    propagate_calibration: bool = True
    # fallback without the smoother's error chain (trajectory_cov.npz): correlation time of trajectory
    # position errors between exposures (s); the same for attitude; inf = fully correlated, 0 = independent
    tau_pos_s: float = 30.0
    tau_att_s: float = 60.0
    alpha: float = 0.001  # false-alarm rate of the per-point chi-square test
    min_angle_deg: float = 2.0  # smallest acceptable largest intersection angle
    max_iter: int = 20


@dataclass
class Intersection:
    """Per point (P): ids, xyz (P, 3) m, covariances (P, 3, 3) m² (total and image part), n_rays,
    largest intersection angle (deg), mean and min range (m), chi-square statistic, its degrees of
    freedom and limit, flag ("" when fine). Per ray (R): point index, image index, scale s (m),
    range (m), residual (R, 2) px (measured minus projected)."""

    point_ids: list[str]
    xyz: np.ndarray
    cov: np.ndarray
    cov_image: np.ndarray
    n_rays: np.ndarray
    angle_deg: np.ndarray
    object_distance: np.ndarray
    min_range: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray
    chi2_limit: np.ndarray
    flag: list[str]
    method: list[str]
    ray_point: np.ndarray
    ray_image: np.ndarray
    ray_obs: np.ndarray
    ray_s: np.ndarray
    ray_range: np.ndarray
    ray_residual: np.ndarray
    options: dict = field(default_factory=dict)

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.point_ids)}

    @property
    def sigma(self) -> np.ndarray:
        with np.errstate(invalid="ignore"):  # NaN for a degenerate (flagged) point
            return np.sqrt(np.einsum("pii->pi", self.cov))


def _linear_start(d: np.ndarray, C: np.ndarray, pt: np.ndarray, P: int) -> np.ndarray:
    """Point nearest to the rays (unit directions d, origins C) of each point in the LS sense."""
    M = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    A = np.zeros((P, 3, 3))
    b = np.zeros((P, 3))
    np.add.at(A, pt, M)
    np.add.at(b, pt, np.einsum("nij,nj->ni", M, C))
    X = np.full((P, 3), np.nan)
    ok = np.isfinite(A).all((1, 2))  # a ray that could not be formed (NaN) leaves its point without a start
    ok[ok] = np.linalg.cond(A[ok]) < 1e12
    X[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    return X


def intersect_points(poses: ImagePoses, projector: Projector, image_ids: list[str], point_ids: list[str],
                     xy: np.ndarray, sigma_px: np.ndarray, options: IntersectOptions | None = None,
                     ) -> Intersection:
    """Intersect every point measured in two or more images.

    ``image_ids``, ``point_ids`` (N,) and ``xy`` (N, 2) px, ``sigma_px`` (N,) are the measurements;
    measurements in images without a pose must be removed beforehand. Points with one ray get NaN
    coordinates and the flag ``single ray`` (see :mod:`mmsba.georef.ground`).
    """
    from threadpoolctl import threadpool_limits

    # thousands of small (<= a few hundred) matrix products: BLAS threads only cost time here
    with threadpool_limits(limits=1, user_api="blas"):
        return _intersect_points(poses, projector, image_ids, point_ids, xy, sigma_px, options)


def _intersect_points(poses: ImagePoses, projector: Projector, image_ids: list[str], point_ids: list[str],
                      xy: np.ndarray, sigma_px: np.ndarray, options: IntersectOptions | None) -> Intersection:
    opt = options or IntersectOptions()
    img_index = poses.index()
    im = np.array([img_index[i] for i in image_ids], int)
    ids = sorted(set(point_ids))
    pidx = {p: k for k, p in enumerate(ids)}
    pt = np.array([pidx[p] for p in point_ids], int)
    P, N = len(ids), len(pt)
    cams = np.asarray(poses.camera_ids, dtype=object)[im]
    xy = np.asarray(xy, float)
    w = 1.0 / np.asarray(sigma_px, float) ** 2
    R, C = poses.R[im], poses.center[im]
    n_rays = np.bincount(pt, minlength=P)

    d = np.einsum("nij,nj->ni", R, projector.unproject(cams, xy))
    no_ray = ~np.isfinite(d).all(1)  # the camera model cannot turn the pixel into a ray (wrong intrinsics?)
    X = _linear_start(d, C, pt, P)
    X[(n_rays < 2) | (np.bincount(pt[no_ray], minlength=P) > 0)] = np.nan
    # Gauss–Newton on the weighted reprojection error, all points at once
    for _ in range(opt.max_iter):
        Xc = np.einsum("nji,nj->ni", R, X[pt] - C)
        proj, D = projector.project_with_jacobian(cams, Xc)
        r = xy - proj
        Jx = D @ np.swapaxes(R, -1, -2)
        good = np.isfinite(r).all(1) & np.isfinite(Jx).all((1, 2))
        Nm = np.zeros((P, 3, 3))
        b = np.zeros((P, 3))
        np.add.at(Nm, pt[good], w[good, None, None] * np.swapaxes(Jx[good], 1, 2) @ Jx[good])
        np.add.at(b, pt[good], w[good, None] * np.einsum("nki,nk->ni", Jx[good], r[good]))
        solvable = np.isfinite(X).all(1) & (np.linalg.cond(Nm) < 1e14)
        dX = np.zeros((P, 3))
        dX[solvable] = np.linalg.solve(Nm[solvable], b[solvable][..., None])[..., 0]
        X = X + dX
        if np.nanmax(np.abs(dX), initial=0.0) < 1e-8:
            break
    Xc = np.einsum("nji,nj->ni", R, X[pt] - C)
    proj, D = projector.project_with_jacobian(cams, Xc)
    r = xy - proj
    Jx = D @ np.swapaxes(R, -1, -2)
    s = Xc[:, 2]
    rng = np.linalg.norm(X[pt] - C, axis=1)

    cov = np.full((P, 3, 3), np.nan)
    cov_img = np.full((P, 3, 3), np.nan)
    angle = np.zeros(P)
    dist = np.full(P, np.nan)
    min_rng = np.full(P, np.nan)
    stat = np.full(P, np.nan)
    dof = 2 * n_rays - 3
    limit = np.where(dof > 0, chi2_quantiles(1 - opt.alpha, np.maximum(dof, 1)), np.nan)
    flags = [""] * P
    order = np.argsort(pt, kind="stable")
    bounds = np.searchsorted(pt[order], np.arange(P + 1))
    for p in range(P):
        rows = order[bounds[p]:bounds[p + 1]]
        if len(rows) < 2:
            flags[p] = "single ray"
            continue
        if no_ray[rows].any():
            k = rows[no_ray[rows]][0]
            flags[p] = (f"failed: {int(no_ray[rows].sum())} measurement(s) give no ray with the intrinsics of "
                        f"camera {cams[k]} (e.g. {image_ids[k]} at {xy[k, 0]:.0f}, {xy[k, 1]:.0f} px)")
            continue
        dd = d[rows]
        cosang = np.clip(dd @ dd.T, -1.0, 1.0)
        angle[p] = np.degrees(np.arccos(cosang.min()))
        dist[p] = rng[rows].mean()
        min_rng[p] = rng[rows].min()
        weak = (f"weak intersection angle {angle[p]:.2f} deg < {opt.min_angle_deg:g}"
                if angle[p] < opt.min_angle_deg else "")
        if not np.isfinite(X[p]).all() or not np.isfinite(r[rows]).all() or np.any(s[rows] <= 0):
            flags[p] = "; ".join(filter(None, ["failed: no solution in front of the cameras", weak]))
            X[p] = np.nan
            continue
        J = Jx[rows].reshape(-1, 3)
        wr = np.repeat(w[rows], 2)
        Nm = J.T @ (wr[:, None] * J)
        if not np.isfinite(Nm).all() or np.linalg.cond(Nm) > 1e14:  # rays (nearly) parallel at the solution
            flags[p] = "; ".join(filter(None, ["failed: singular intersection (the rays are parallel)", weak]))
            X[p] = np.nan
            continue
        Ninv = np.linalg.inv(Nm)
        cov_img[p] = Ninv
        A, Sp, A_rep, Sp_rep = _pose_part(poses, im[rows], Xc[rows], D[rows], R[rows], X[p], C[rows], opt)
        B = -Ninv @ (J.T * wr) @ A
        cov[p] = Ninv + B @ Sp @ B.T
        # chi-square test with the full stated model (image + available trajectory/calibration sigmas)
        Sl = np.diag(1.0 / wr) + A_rep @ Sp_rep @ A_rep.T
        Sli = np.linalg.inv(Sl)
        rv = r[rows].reshape(-1)
        JS = J.T @ Sli
        stat[p] = rv @ Sli @ rv - (JS @ rv) @ np.linalg.solve(JS @ J, JS @ rv)
        reasons = []
        if stat[p] > limit[p]:
            reasons.append(f"rays meet badly (chi2 {stat[p]:.1f} > {limit[p]:.1f}, dof {dof[p]})")
        flags[p] = "; ".join(filter(None, [*reasons, weak]))
    return Intersection(ids, X, cov, cov_img, n_rays, angle, dist, min_rng, stat, dof, limit, flags,
                        ["intersection"] * P, pt, im, np.arange(N), s, rng, r,
                        {"propagate_trajectory": opt.propagate_trajectory,
                         "propagate_calibration": opt.propagate_calibration,
                         "tau_pos_s": opt.tau_pos_s, "tau_att_s": opt.tau_att_s, "alpha": opt.alpha,
                         "min_angle_deg": opt.min_angle_deg})


def pose_parameter_covariance(poses: ImagePoses, images: np.ndarray, use_traj: bool, use_cal: bool,
                              tau_pos_s: float, tau_att_s: float) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """Column map and covariance of the pose error parameters of a set of images.

    Returns ``traj_col`` (n, ) first column of each image's trajectory block (or -1), ``cal_col`` (n,)
    of its calibration block (or -1), ``off_col`` the column of the calibration's camera–IMU time offset
    (one error of every exposure, variance σ_d²; -1 without a stated sigma or without ``use_cal``), and the
    joint covariance ``Sigma_p`` (m, rad, s; exposures correlated through the smoother's error chain when
    the trajectory has one, else by :func:`mmsba.georef.poses.trajectory_covariance`; trigger jitter
    added; cameras correlated where the calibration gives cross-covariances, else independent; the time
    offset independent of the lever arms and boresights, whose cross-covariance calibration.json does not
    keep). The offset enters the images through :func:`pose_design` (``ṗ`` of each image's exposure).
    """
    blocks: list[np.ndarray] = []
    ncol = 0
    traj_col = np.full(len(images), -1)
    cal_col = np.full(len(images), -1)
    off_col = -1
    if use_traj and poses.traj_sigma is not None:
        ex, inv = np.unique(poses.exposure[images], return_inverse=True)
        traj_col = 6 * inv
        blocks.append(poses.trajectory_block(ex, tau_pos_s, tau_att_s))
        ncol = 6 * len(ex)
    if use_cal:
        cams = np.asarray(poses.camera_ids, dtype=object)[images]
        with_cov = sorted({c for c in cams if poses.cal_cov.get(c) is not None})
        cal_start = {}
        for c in with_cov:
            cal_col[cams == c] = ncol
            cal_start[c] = ncol
            blocks.append(np.asarray(poses.cal_cov[c], float))
            ncol += 6
        if poses.time_offset_sigma_s > 0 and poses.time_jac is not None:
            off_col = ncol
            blocks.append(np.array([[poses.time_offset_sigma_s**2]]))
            ncol += 1
    S = np.zeros((ncol, ncol))
    k = 0
    for b in blocks:
        S[k:k + len(b), k:k + len(b)] = b
        k += len(b)
    if use_cal:
        for (a, b), cov in poses.cal_cross.items():
            if a in cal_start and b in cal_start:
                i, j = cal_start[a], cal_start[b]
                S[i:i + 6, j:j + 6] = cov
                S[j:j + 6, i:i + 6] = np.asarray(cov).T
    if use_traj and use_cal and poses.shared_rows is not None and poses.traj_sigma is not None:
        # the fed-back trajectory's errors share the calibration's: Cov(traj_k, cal_c) from the chain
        W = poses.shared_rows[ex].reshape(6 * len(ex), -1)
        for c, i in cal_start.items():
            if c in poses.shared_cal_cols:
                q = poses.shared_cal_cols[c]
                X = W @ poses.shared_cov[:, q:q + 6]
                S[:6 * len(ex), i:i + 6] = X
                S[i:i + 6, :6 * len(ex)] = X.T
    return traj_col, cal_col, off_col, S


def pose_design(poses: ImagePoses, images: np.ndarray, Jp: np.ndarray, use_traj: bool, use_cal: bool,
                tau_pos_s: float, tau_att_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (n r, m), the derivatives of r quantities per image (``Jp`` (n, r, 12): with respect to the
    image's 12 pose error parameters, :mod:`mmsba.georef.poses`) with respect to the m parameters of
    :func:`pose_parameter_covariance`, and their covariance ``Sigma_p`` (m, m). The time offset's column
    is ``Jp[:, :, :6] ṗ`` of every image's exposure: one error moving all exposures along their rates."""
    n, r = Jp.shape[:2]
    tc, cc, oc, S = pose_parameter_covariance(poses, images, use_traj, use_cal, tau_pos_s, tau_att_s)
    A = np.zeros((n * r, len(S)))
    for i in range(n):
        if tc[i] >= 0:
            A[r * i:r * i + r, tc[i]:tc[i] + 6] += Jp[i, :, :6]
        if cc[i] >= 0:
            A[r * i:r * i + r, cc[i]:cc[i] + 6] += Jp[i, :, 6:]
        if oc >= 0:
            A[r * i:r * i + r, oc] += Jp[i, :, :6] @ poses.time_jac[poses.exposure[images[i]]]
    return A, S


def _pose_part(poses: ImagePoses, images: np.ndarray, Xc: np.ndarray, D: np.ndarray, R: np.ndarray,
               X: np.ndarray, C: np.ndarray, opt: IntersectOptions):
    """A (2n, m) = d(projection)/d(pose error parameters) and Sigma_p, for the reported covariance
    (the switches) and for the test (everything available)."""
    # d pixel / d [dtheta, dC] (2 x 6) per ray, then through G (6 x 12)
    Jpose = np.concatenate([D @ np.swapaxes(R, -1, -2) @ skew(X - C), -D @ np.swapaxes(R, -1, -2)], axis=2)
    Jp = Jpose @ poses.G[images]  # (n, 2, 12)

    def build(use_traj: bool, use_cal: bool):
        return pose_design(poses, images, Jp, use_traj, use_cal, opt.tau_pos_s, opt.tau_att_s)

    A, S = build(opt.propagate_trajectory, opt.propagate_calibration)
    if opt.propagate_trajectory and opt.propagate_calibration:
        return A, S, A, S
    A_all, S_all = build(True, True)
    return A, S, A_all, S_all
