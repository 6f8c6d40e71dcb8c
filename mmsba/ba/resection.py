"""Start values without user input: single-image resection on control points, ray intersection.

Frames: points in the mapping frame (m), poses ``cam_from_world``, pixels with COLMAP's origin.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np
import pycolmap
from scipy.optimize import least_squares

from mmsba.ba.problem import ROLE_CONTROL, ROLE_TIE, FieldData
from mmsba.geometry.rigid import Rigid3


@dataclass
class ResectionReport:
    """Per image: pose found, or why not. ``inliers``: number of RANSAC inliers of the control points."""

    cam_from_world: dict[int, Rigid3] = field(default_factory=dict)
    inliers: dict[int, int] = field(default_factory=dict)
    failed: dict[int, str] = field(default_factory=dict)


def ransac_cam_from_world(xy: np.ndarray, xyz: np.ndarray, camera: pycolmap.Camera, max_error_px: float = 12.0,
                          seed: int = 0, refine: bool = True) -> tuple[Rigid3, np.ndarray] | None:
    """LO-RANSAC P3P + refinement (pycolmap) of one image on >= 3 points: (cam_from_world, inlier mask) or
    None. ``xy`` (N, 2) px, ``xyz`` (N, 3) mapping frame, m. With 3 points the P3P solution is one of up
    to four; callers that know a predicted pose settle the ambiguity themselves. ``refine=False``: the
    LO-RANSAC pose without the robust non-linear refinement (a start value that a bundle adjustment refines
    anyway; the refinement is 3/4 of the time of a 60-point image)."""
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = max_error_px
    est.ransac.random_seed = seed
    xy, xyz = np.asarray(xy, float), np.asarray(xyz, float)
    if refine:
        ref = pycolmap.AbsolutePoseRefinementOptions()
        ref.gradient_tolerance = 1e-10
        ans = pycolmap.estimate_and_refine_absolute_pose(xy, xyz, camera, est, ref)
    else:
        ans = pycolmap.estimate_absolute_pose(xy, xyz, camera, est)
    if ans is None:
        return None
    return Rigid3.from_pycolmap(ans["cam_from_world"]), np.asarray(ans["inlier_mask"], bool)


def ransac_rig_from_world(xy: np.ndarray, xyz: np.ndarray, camera_ids, cameras: dict, cam_from_rig: dict,
                          max_error_px: float = 12.0, seed: int = 0) -> tuple[Rigid3, np.ndarray] | None:
    """LO-RANSAC generalized absolute pose (GP3P) + refinement (pycolmap) of a rig exposure: rig_from_world
    and the inlier mask, or None. ``xy`` (N, 2) px in cameras ``camera_ids`` (N,), ``xyz`` (N, 3) points
    (m; centred here so large coordinates such as ECEF keep their precision), ``cameras`` pycolmap
    cameras and ``cam_from_rig`` :class:`Rigid3` by camera id. >= 3 measurements over all cameras; with
    exactly 3 the pose is one of several solutions (callers settle the ambiguity)."""
    xy, xyz = np.asarray(xy, float).reshape(-1, 2), np.asarray(xyz, float).reshape(-1, 3)
    if len(xy) < 3:
        return None
    ids = sorted(set(camera_ids))
    col = {c: i for i, c in enumerate(ids)}
    X0 = xyz.mean(axis=0)
    est = pycolmap.RANSACOptions()
    est.max_error = max_error_px
    est.random_seed = seed
    ans = pycolmap.estimate_and_refine_generalized_absolute_pose(
        xy, xyz - X0, [col[c] for c in camera_ids], [cam_from_rig[c].to_pycolmap() for c in ids],
        [cameras[c] for c in ids], est)
    if ans is None:
        return None
    r = Rigid3.from_pycolmap(ans["rig_from_world"])
    return Rigid3(r.R, r.t - r.R @ X0), np.asarray(ans["inlier_mask"], bool)


def p3p_solutions(xy: np.ndarray, xyz: np.ndarray, camera: pycolmap.Camera) -> list[Rigid3]:
    """Every cam_from_world solution (up to four) of the 3-point problem (OpenCV's solveP3P on the
    undistorted normalised image coordinates): the ambiguity a single P3P RANSAC pick hides."""
    import cv2

    uv = np.asarray(camera.cam_from_img(np.asarray(xy, float).reshape(-1, 2)), float)
    X0 = np.asarray(xyz, float).mean(axis=0)  # centred: keeps float32 precision inside OpenCV
    n, rvecs, tvecs = cv2.solveP3P((np.asarray(xyz, float) - X0).reshape(3, 1, 3), uv.reshape(3, 1, 2), np.eye(3),
                                   None, cv2.SOLVEPNP_P3P)
    out = []
    for rv, tv in zip(rvecs[:n], tvecs[:n], strict=True):
        R = cv2.Rodrigues(np.asarray(rv, float))[0]
        out.append(Rigid3(R, np.asarray(tv, float).ravel() - R @ X0))
    return out


def spread_ratio(xyz: np.ndarray) -> float:
    """Second over first singular value of centred points (N, 3): near 0 when they lie on a line."""
    xyz = np.asarray(xyz, float)
    if len(xyz) < 2:
        return 0.0
    sv = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
    return float(sv[1] / sv[0]) if sv[0] > 0 else 0.0


def resect_images(data: FieldData, max_error_px: float = 12.0, min_points: int = 4, seed: int = 0,
                  min_spread_ratio: float = 0.1, min_inlier_ratio: float = 0.5, refine: bool = True,
                  threads: int | None = None) -> ResectionReport:
    """RANSAC resection (P3P + LO + refinement, pycolmap) of every image on its control points.

    A pose is refused (and the image reported) when its inlier control points are nearly collinear in
    space (second over first singular value of their centred coordinates below ``min_spread_ratio``:
    a row of targets along one facade leaves the pose ambiguous) or when fewer than
    ``min_inlier_ratio`` of the image's control points agree with it. ``refine``: see
    :func:`ransac_cam_from_world`. The images are resected on ``threads`` threads (None: every core; pycolmap
    releases the GIL, and each image's RANSAC has its own seed, so the result does not depend on it)."""
    from concurrent.futures import ThreadPoolExecutor

    pmap = data.point_map()
    obs = data.observations
    cams = data.cameras
    out = ResectionReport()
    control_ids = np.array([p.point_id for p in data.points if p.role == ROLE_CONTROL], dtype=np.int64)
    is_ctrl = np.flatnonzero(np.isin(obs.point_id, control_ids))
    order = is_ctrl[np.argsort(obs.image_id[is_ctrl], kind="stable")]  # control measurements by image, in order
    img_sorted = obs.image_id[order]
    jobs = []
    for im in data.images:
        sel = order[np.searchsorted(img_sorted, im.image_id, "left"):np.searchsorted(img_sorted, im.image_id, "right")]
        if len(sel) < min_points:
            out.failed[im.image_id] = f"{len(sel)} control points (< {min_points})"
            continue
        xyz = np.array([pmap[int(p)].xyz for p in obs.point_id[sel]])
        jobs.append((im, sel, xyz))

    def one(job):
        im, sel, xyz = job
        return ransac_cam_from_world(obs.xy[sel], xyz, cams[im.camera_id], max_error_px, seed, refine)

    with ThreadPoolExecutor(max_workers=threads or os.cpu_count() or 1) as pool:
        answers = list(pool.map(one, jobs))
    for (im, sel, xyz), ans in zip(jobs, answers, strict=True):
        if ans is None:
            out.failed[im.image_id] = "RANSAC found no pose"
            continue
        cam_from_world, mask = ans
        n_in = int(mask.sum())
        if n_in < min_points:
            out.failed[im.image_id] = f"{n_in} inliers (< {min_points})"
            continue
        if n_in < min_inlier_ratio * len(sel):
            out.failed[im.image_id] = (f"{n_in} of {len(sel)} control points agree with the pose "
                                       f"(< {min_inlier_ratio:.0%})")
            continue
        ratio = spread_ratio(xyz[mask])
        if ratio < min_spread_ratio:
            out.failed[im.image_id] = f"control points nearly collinear (spread ratio {ratio:.3f})"
            continue
        out.cam_from_world[im.image_id] = cam_from_world
        out.inliers[im.image_id] = n_in
    out.failed = {im.image_id: out.failed[im.image_id] for im in data.images if im.image_id in out.failed}
    return out


def _rays(camera: pycolmap.Camera, xy: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates (N, 2) of pixels (N, 2)."""
    return np.asarray(camera.cam_from_img(np.asarray(xy, dtype=float)), dtype=float).reshape(-1, 2)


def intersect_point(
    cameras: list[pycolmap.Camera],
    cam_from_world: list[Rigid3],
    xy: np.ndarray,
    sigma_px: np.ndarray | None = None,
    refine: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Forward intersection of one point from ≥2 images: linear DLT then weighted Gauss–Newton.

    Returns xyz (m, mapping frame) and its 3×3 covariance (unit a-priori variance, m²) when refined.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    sigma_px = np.ones(n) if sigma_px is None else np.broadcast_to(np.asarray(sigma_px, float), (n,))
    ray = np.empty((n, 2))
    groups: dict[int, list[int]] = {}  # one undistortion call per camera object
    for k, cam in enumerate(cameras):
        groups.setdefault(id(cam), []).append(k)
    for ks in groups.values():
        ray[ks] = _rays(cameras[ks[0]], xy[ks])
    P = np.concatenate([np.array([T.R for T in cam_from_world]),
                        np.array([T.t for T in cam_from_world])[:, :, None]], axis=2)  # (n, 3, 4)
    rows = np.empty((2 * n, 4))
    rows[0::2] = ray[:, 0:1] * P[:, 2] - P[:, 0]
    rows[1::2] = ray[:, 1:2] * P[:, 2] - P[:, 1]
    _, _, vt = np.linalg.svd(rows)
    X = vt[-1, :3] / vt[-1, 3]
    if not refine:
        return X, None

    def resid(p: np.ndarray) -> np.ndarray:
        out = []
        for cam, T, uv, s in zip(cameras, cam_from_world, xy, sigma_px, strict=True):
            pc = T.apply(p)
            out.append((np.asarray(cam.img_from_cam(pc)) - uv) / s)
        return np.concatenate(out)

    sol = least_squares(resid, X, method="lm", xtol=1e-14, ftol=1e-14)
    J = sol.jac
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = None
    return sol.x, cov


def start_points(data: FieldData, cam_from_world: dict[int, Rigid3]) -> tuple[dict[int, np.ndarray], dict[int, str]]:
    """Start coordinates: surveyed xyz of control points, intersected (DLT) tie points.

    Returns (point id → xyz, point id → reason it has none). Check points get no start value (they
    never enter the adjustment).
    """
    obs = data.observations
    out: dict[int, np.ndarray] = {}
    missing: dict[int, str] = {}
    imap = data.image_map()
    by_point: dict[int, list[int]] = {}
    for k, pid in enumerate(obs.point_id):
        by_point.setdefault(int(pid), []).append(k)
    for p in data.points:
        if p.role == ROLE_CONTROL:
            out[p.point_id] = np.asarray(p.xyz, dtype=float).copy()
    tie_ids = {p.point_id for p in data.points if p.role == ROLE_TIE}
    tie_ids |= {pid for pid in by_point if pid not in data.point_map()}
    for pid in sorted(tie_ids):
        ks = [k for k in by_point.get(pid, []) if int(obs.image_id[k]) in cam_from_world]
        if len(ks) < 2:
            missing[pid] = f"seen in {len(ks)} oriented images (< 2)"
            continue
        cams = [data.cameras[imap[int(obs.image_id[k])].camera_id] for k in ks]
        Ts = [cam_from_world[int(obs.image_id[k])] for k in ks]
        X, _ = intersect_point(cams, Ts, obs.xy[ks], refine=False)
        depths = np.array([T.apply(X)[2] for T in Ts])
        if not np.all(np.isfinite(X)) or np.any(depths <= 0):
            missing[pid] = "intersection behind a camera or degenerate"
            continue
        out[pid] = X
    return out, missing
