"""Check points: intersected from the adjusted images, compared with their surveyed coordinates.

Differences are intersected − surveyed in the mapping frame (E, N, U in metres); 2D is the
horizontal length, 3D the spatial length. Each intersection is itself snooped: a ray whose
w-statistic (a-priori sigma) exceeds the critical value is removed and the point re-intersected.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pycolmap

from mmsba.ba.adjust import AdjustmentResult
from mmsba.ba.problem import ROLE_CHECK, FieldData
from mmsba.ba.snooping import critical_value
from mmsba.geometry.rotations import CAM_FROM_PHOTO, opk_to_matrix


@dataclass
class CheckPointResult:
    point_id: int
    xyz: np.ndarray  # intersected, m
    cov: np.ndarray  # 3×3, m² (image sigmas and the adjusted EOPs' covariance)
    diff: np.ndarray  # intersected − surveyed, E N U m
    n_rays: int


@dataclass
class CheckPointReport:
    points: list[CheckPointResult] = field(default_factory=list)
    not_intersected: dict[int, str] = field(default_factory=dict)
    flagged_obs: list[tuple[int, float]] = field(default_factory=list)  # (observation index, |w|)

    def statistics(self) -> dict[str, dict[str, float]]:
        """AVG, STD (sample, n−1), RMS of E, N, U, 2D and 3D differences (m)."""
        if not self.points:
            return {}
        d = np.array([p.diff for p in self.points])
        cols = {
            "E": d[:, 0],
            "N": d[:, 1],
            "U": d[:, 2],
            "2D": np.hypot(d[:, 0], d[:, 1]),
            "3D": np.linalg.norm(d, axis=1),
        }
        out = {}
        for k, v in cols.items():
            out[k] = {
                "AVG": float(v.mean()),
                "STD": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
                "RMS": float(np.sqrt(np.mean(v**2))),
            }
        return out


def _cam(result: AdjustmentResult, data: FieldData, cid: int) -> pycolmap.Camera:
    return result.cameras.get(cid, data.cameras[cid])


def _perturbed(eops: np.ndarray, h: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world (R (n, 12, 3, 3), t (n, 12, 3)) of EOPs (n, 6) ± h along each of the 6 components (for
    numerical Jacobians; order +h, −h per component)."""
    d = np.repeat(np.eye(6), 2, axis=0) * np.tile([h, -h], 6)[:, None]
    e = (np.asarray(eops, dtype=float)[:, None, :] + d).reshape(-1, 6)
    R = np.swapaxes(opk_to_matrix(e[:, 3], e[:, 4], e[:, 5]) @ CAM_FROM_PHOTO, 1, 2)  # cam_from_world
    t = -np.einsum("kij,kj->ki", R, e[:, :3])
    return R.reshape(-1, 12, 3, 3), t.reshape(-1, 12, 3)


def _project(cams: list[pycolmap.Camera], camera: np.ndarray, Xc: np.ndarray) -> np.ndarray:
    """Pixels (n, m, 2) of camera-frame points Xc (n, m, 3; m), ray k through ``cams[camera[k]]``; one
    projection call per camera."""
    n, m = Xc.shape[:2]
    uv = np.empty((n, m, 2))
    for c in np.unique(camera):
        ks = np.flatnonzero(camera == c)
        uv[ks] = np.asarray(cams[c].img_from_cam(Xc[ks].reshape(-1, 3))).reshape(len(ks), m, 2)
    return uv


class _Rays:
    """The rays of a batch of check points, flattened: per ray its point (index into the batch), camera
    (``camera``: index into ``cams``), pose (cam_from_world R, t; mapping frame, m), its 12 perturbed poses, its
    image's EOP covariance and the measurement (px) with its σ."""

    def __init__(self, sel: list[list[int]], data: FieldData, result: AdjustmentResult, per_image: dict):
        obs = data.observations
        self.obs = np.concatenate([np.asarray(s, dtype=np.int64) for s in sel])
        self.point = np.repeat(np.arange(len(sel)), [len(s) for s in sel])
        img = np.searchsorted(per_image["index"], obs.image_id[self.obs])  # each ray's image in the per-image arrays
        self.cams = per_image["camera"]
        self.camera = per_image["camera_of"][img]
        self.R, self.t = per_image["R"][img], per_image["t"][img]
        self.xy = obs.xy[self.obs].reshape(-1, 2)
        self.sigma = obs.sigma[self.obs].astype(float)
        self.Rp, self.tp = per_image["Rp"][img], per_image["tp"][img]  # (n, 12, 3, 3), (n, 12, 3)
        self.C = per_image["C"][img]
        self.n_points = len(sel)

    def sum_per_point(self, v: np.ndarray) -> np.ndarray:
        """Sum of per-ray arrays (n, ...) over each point's rays: (points, ...)."""
        out = np.zeros((self.n_points,) + v.shape[1:])
        np.add.at(out, self.point, v)
        return out


def _per_image(data: FieldData, result: AdjustmentResult, images: list[int]) -> dict:
    """Per adjusted image that a check point's ray comes from: pose, EOP covariance, its 12 perturbed poses and
    its camera, stacked in the order of ``images`` (sorted ids; ``index``: those ids)."""
    imap = data.image_map()
    index = np.asarray(images, dtype=np.int64)  # sorted: positions by searchsorted
    cids = sorted({imap[i].camera_id for i in images})
    Rp, tp = _perturbed(np.array([result.eop[i] for i in images]).reshape(-1, 6))
    return {"index": index, "Rp": Rp, "tp": tp,
            "R": np.array([result.cam_from_world[i].R for i in images]).reshape(-1, 3, 3),
            "t": np.array([result.cam_from_world[i].t for i in images]).reshape(-1, 3),
            "C": np.array([result.eop_cov[i] for i in images]).reshape(-1, 6, 6),
            "camera": [_cam(result, data, c) for c in cids],
            "camera_of": np.array([cids.index(imap[i].camera_id) for i in images], dtype=np.int64)}


def _linear_intersections(rays: _Rays) -> np.ndarray:
    """DLT intersection (points, 3) of each point's rays (the null vector of its stacked 2×4 rows)."""
    ray = np.empty((len(rays.obs), 2))
    for c in np.unique(rays.camera):
        ks = np.flatnonzero(rays.camera == c)
        ray[ks] = np.asarray(rays.cams[c].cam_from_img(rays.xy[ks]), dtype=float).reshape(-1, 2)
    P = np.concatenate([rays.R, rays.t[:, :, None]], axis=2)  # (n, 3, 4)
    rows = np.stack([ray[:, 0:1] * P[:, 2] - P[:, 0], ray[:, 1:2] * P[:, 2] - P[:, 1]], axis=1)  # (n, 2, 4)
    X = np.empty((rays.n_points, 3))
    for p in range(rays.n_points):  # an SVD per point (the rows' scale spans orders of magnitude)
        _, _, vt = np.linalg.svd(rows[rays.point == p].reshape(-1, 4))
        X[p] = vt[-1, :3] / vt[-1, 3]
    return X


def _ray_covariances(rays: _Rays, X: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """(n, 2, 2) covariances (px²) of the rays' residuals at their points ``X`` (points, 3): measurement noise
    plus the adjusted EOPs' covariance (central differences over the 12 perturbed poses of each ray's image)."""
    Xr = X[rays.point]
    uv = _project(rays.cams, rays.camera, np.einsum("nkij,nj->nki", rays.Rp, Xr) + rays.tp)  # (n, 12, 2)
    J = np.swapaxes((uv[:, 0::2] - uv[:, 1::2]) / (2 * h), 1, 2)  # (n, 2, 6)
    return rays.sigma[:, None, None] ** 2 * np.eye(2) + J @ rays.C @ np.swapaxes(J, 1, 2)


def _intersect(rays: _Rays, covs: np.ndarray, X0: np.ndarray, max_iterations: int = 30):
    """Weighted (full 2×2 per ray) intersections by Gauss–Newton from ``X0`` (points, 3), all points at once;
    the Jacobian by central differences (±1e-6 of the point's median range; 7 points per ray, one projection call
    per camera). Returns X, the covariances (points, 3, 3), whitened residuals (n, 2) and Jacobians (n, 2, 3) at
    X, and per point whether its normal equations were invertible."""
    Linv = np.linalg.inv(np.linalg.cholesky(covs))
    X = np.array(X0, dtype=float)
    steps = np.vstack([np.zeros(3), np.eye(3), -np.eye(3)])  # (7, 3)
    start = np.r_[0, np.cumsum(np.bincount(rays.point, minlength=rays.n_points))]  # rays of point p: start[p]:…

    def f_and_jac(X, pts):
        """Whitened residuals (m, 2) and Jacobians (m, 2, 3) of the rays of points ``pts``, in their order."""
        idx = np.concatenate([np.arange(start[p], start[p + 1]) for p in pts])
        R, t, pt = rays.R[idx], rays.t[idx], rays.point[idx]
        rng = np.linalg.norm(np.einsum("nij,nj->ni", R, X[pt]) + t, axis=1)
        h = np.zeros(rays.n_points)
        o = np.r_[0, np.cumsum(start[pts + 1] - start[pts])]
        h[pts] = [1e-6 * max(1.0, float(np.median(rng[o[k]:o[k + 1]]))) for k in range(len(pts))]
        P = X[:, None, :] + h[:, None, None] * steps  # (points, 7, 3)
        Xc = np.einsum("nij,npj->npi", R, P[pt]) + t[:, None, :]  # (m, 7, 3)
        uv = _project(rays.cams, rays.camera[idx], Xc)
        r = np.einsum("nij,npj->npi", Linv[idx], uv - rays.xy[idx][:, None, :])
        J = np.swapaxes((r[:, 1:4] - r[:, 4:7]) / (2 * h[pt, None, None]), 1, 2)  # (m, 2, 3)
        return r[:, 0], J, pt

    def normal(J, e, pt):
        N = np.zeros((rays.n_points, 3, 3))
        g = np.zeros((rays.n_points, 3))
        np.add.at(N, pt, np.einsum("nki,nkj->nij", J, J))
        np.add.at(g, pt, np.einsum("nki,nk->ni", J, e))
        return N, g

    active = np.arange(rays.n_points)
    ok = np.ones(rays.n_points, dtype=bool)
    for _ in range(max_iterations):
        e, J, pt = f_and_jac(X, active)
        N, g = normal(J, e, pt)
        ok[active] &= np.abs(np.linalg.det(N[active])) > 0
        live = active[ok[active]]
        dx = -np.linalg.solve(N[live], g[live][:, :, None])[:, :, 0]
        X[live] += dx
        active = live[np.linalg.norm(dx, axis=1) > 1e-12 * np.maximum(1.0, np.linalg.norm(X[live], axis=1))]
        if not len(active):
            break
    every = np.arange(rays.n_points)
    e, J, pt = f_and_jac(X, every)
    N, _ = normal(J, e, pt)
    ok &= np.abs(np.linalg.det(N)) > 0
    cov = np.full_like(N, np.nan)
    cov[ok] = np.linalg.inv(N[ok])
    return X, cov, e, J, ok


def evaluate_check_points(
    data: FieldData, result: AdjustmentResult, alpha: float = 0.001, point_ids: list[int] | None = None
) -> CheckPointReport:
    """Intersect every check point seen in ≥2 adjusted images and compare with its survey.

    Each ray is weighted by its measurement sigma plus the propagated covariance of its image's
    adjusted EOP (intrinsics' covariance is not propagated). With ≥3 rays the worst ray is removed
    while its w-statistic exceeds the critical value of ``alpha``. All points are intersected together (a
    point whose ray is removed goes on in the next batch).
    """
    obs = data.observations
    k = critical_value(alpha)
    ids = point_ids if point_ids is not None else [p.point_id for p in data.points if p.role == ROLE_CHECK]
    pmap = data.point_map()
    oriented = np.isin(obs.image_id, np.array(list(result.cam_from_world), dtype=np.int64))
    sel: dict[int, list[int]] = {pid: [] for pid in ids}
    for j in np.flatnonzero(oriented & np.isin(obs.point_id, ids)).tolist():
        sel[int(obs.point_id[j])].append(j)
    per_image = _per_image(data, result, sorted({int(i) for s in sel.values() for i in obs.image_id[s]}))
    flagged: dict[int, list[tuple[int, float]]] = {pid: [] for pid in ids}
    reason: dict[int, str] = {}
    done: dict[int, CheckPointResult] = {}
    todo = list(ids)
    while todo:
        for pid in [p for p in todo if len(sel[p]) < 2]:
            reason[pid] = f"{len(sel[pid])} rays in adjusted images (< 2)"
        todo = [p for p in todo if len(sel[p]) >= 2]
        if not todo:
            break
        rays = _Rays([sel[p] for p in todo], data, result, per_image)
        X0 = _linear_intersections(rays)
        depth = np.einsum("ni,ni->n", rays.R[:, 2], X0[rays.point]) + rays.t[:, 2]
        bad = ~np.isfinite(X0).all(axis=1) | (rays.sum_per_point((depth <= 0).astype(float)) > 0)
        for b in np.flatnonzero(bad):
            reason[todo[b]] = "degenerate intersection (rays parallel or from one position)"
        if bad.any():
            todo = [p for b, p in zip(bad, todo, strict=True) if not b]
            continue  # the batch again without them
        covs = _ray_covariances(rays, X0)
        lowest = np.linalg.eigvalsh(covs)[:, 0]
        if not np.all(lowest > 0):
            bad = rays.sum_per_point((lowest <= 0).astype(float)) > 0
            for b in np.flatnonzero(bad):
                reason[todo[b]] = "degenerate intersection"
            todo = [p for b, p in zip(bad, todo, strict=True) if not b]
            continue
        X, cov, e, J, ok = _intersect(rays, covs, X0)
        again = []
        for b, pid in enumerate(todo):
            if not ok[b]:
                reason[pid] = "degenerate intersection"
                continue
            if not np.all(np.diag(cov[b]) > 0):
                reason[pid] = "degenerate intersection (no positive variance)"
                continue
            mine = np.flatnonzero(rays.point == b)
            if len(mine) >= 3:
                Jb, eb = J[mine].reshape(-1, 3), e[mine].ravel()
                r = np.clip(1.0 - np.einsum("ij,jk,ik->i", Jb, cov[b], Jb), 1e-12, None)
                w = np.abs(eb / np.sqrt(r)).reshape(-1, 2).max(axis=1)
                worst = int(np.argmax(w))
                if w[worst] > k:
                    flagged[pid].append((sel[pid][worst], float(w[worst])))
                    sel[pid].pop(worst)
                    again.append(pid)
                    continue
            done[pid] = CheckPointResult(pid, X[b], cov[b], X[b] - pmap[pid].xyz, len(mine))
        todo = again
    rep = CheckPointReport()
    for pid in ids:
        rep.flagged_obs.extend(flagged[pid])
        if pid in done:
            rep.points.append(done[pid])
        else:
            rep.not_intersected[pid] = reason[pid]
    return rep
