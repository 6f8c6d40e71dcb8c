"""The batched check-point intersection (mmsba.ba.checkpoints) against the one-point-at-a-time code it replaced
(kept here as the reference): the same points, rays removed in the same order, coordinates and covariances."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from mmsba.ba.adjust import AdjustmentResult
from mmsba.ba.checkpoints import CheckPointReport, CheckPointResult, _cam, evaluate_check_points
from mmsba.ba.problem import ROLE_CHECK, FieldData
from mmsba.ba.resection import intersect_point, resect_images, start_points
from mmsba.ba.snooping import critical_value, data_snooping
from mmsba.ba.synthetic import make_scene
from mmsba.geometry.rotations import CAM_FROM_PHOTO, opk_to_matrix


def _perturbed(eop: np.ndarray, h: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world (R (12, 3, 3), t (12, 3)) of eop ± h along each of the 6 EOP components (for numerical
    Jacobians; order +h, −h per component)."""
    d = np.repeat(np.eye(6), 2, axis=0) * np.tile([h, -h], 6)[:, None]
    e = np.asarray(eop, dtype=float) + d
    R = np.swapaxes(opk_to_matrix(e[:, 3], e[:, 4], e[:, 5]) @ CAM_FROM_PHOTO, 1, 2)  # cam_from_world
    return R, -np.einsum("kij,kj->ki", R, e[:, :3])


def _ray_covariances(cams: list[pycolmap.Camera], perturbed: list[tuple[np.ndarray, np.ndarray]],
                     eop_covs: list[np.ndarray], X: np.ndarray, sigma_px: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """(n, 2, 2) covariances (px²) of the rays' residuals: measurement noise plus the adjusted EOPs' covariance
    (central differences over the 12 perturbed poses of each ray's image, one projection call per camera)."""
    n = len(cams)
    out = np.empty((n, 2, 2))
    groups: dict[int, list[int]] = {}
    for k, c in enumerate(cams):
        groups.setdefault(id(c), []).append(k)
    for ks in groups.values():
        Rs = np.stack([perturbed[k][0] for k in ks])  # (g, 12, 3, 3)
        ts = np.stack([perturbed[k][1] for k in ks])
        uv = np.asarray(cams[ks[0]].img_from_cam((Rs @ X + ts).reshape(-1, 3))).reshape(len(ks), 12, 2)
        J = np.swapaxes((uv[:, 0::2] - uv[:, 1::2]) / (2 * h), 1, 2)  # (g, 2, 6)
        C = np.stack([eop_covs[k] for k in ks])
        s2 = np.asarray(sigma_px, dtype=float)[ks] ** 2
        out[ks] = s2[:, None, None] * np.eye(2) + J @ C @ np.swapaxes(J, 1, 2)
    return out


def _intersect(cams, Ts, covs, xy, X0, max_iterations: int = 30):
    """Weighted (full 2×2 per ray) intersection by Gauss–Newton from ``X0`` (the linear intersection); the
    Jacobian by central differences (±1e-6 of the range, the 7 points of all rays projected in one call per
    camera). Returns X, its covariance, whitened residuals and the Jacobian at X."""
    Linv = np.linalg.inv(np.linalg.cholesky(np.asarray(covs)))
    R = np.array([T.R for T in Ts])
    t = np.array([T.t for T in Ts])
    xy = np.asarray(xy, dtype=float)
    groups: dict[int, list[int]] = {}  # rays per camera object: one projection call each
    for k, c in enumerate(cams):
        groups.setdefault(id(c), []).append(k)
    by_cam = [(cams[ks[0]], np.array(ks)) for ks in groups.values()]
    n = len(cams)

    def f_and_jac(X):
        h = 1e-6 * max(1.0, float(np.median(np.linalg.norm(R @ X + t, axis=1))))
        P = X + np.vstack([np.zeros(3), h * np.eye(3), -h * np.eye(3)])  # (7, 3)
        Xc = np.einsum("nij,pj->npi", R, P) + t[:, None, :]  # (n, 7, 3)
        uv = np.empty((n, 7, 2))
        for c, ks in by_cam:
            uv[ks] = np.asarray(c.img_from_cam(Xc[ks].reshape(-1, 3))).reshape(len(ks), 7, 2)
        r = np.einsum("nij,npj->npi", Linv, uv - xy[:, None, :])  # (n, 7, 2) whitened
        J = np.transpose((r[:, 1:4] - r[:, 4:7]) / (2 * h), (0, 2, 1)).reshape(2 * n, 3)
        return r[:, 0].ravel(), J

    X = np.asarray(X0, dtype=float).copy()
    for _ in range(max_iterations):
        e, J = f_and_jac(X)
        dx = np.linalg.lstsq(J, -e, rcond=None)[0]
        X = X + dx
        if np.linalg.norm(dx) <= 1e-12 * max(1.0, np.linalg.norm(X)):
            break
    e, J = f_and_jac(X)
    return X, np.linalg.inv(J.T @ J), e, J


def _one_by_one(
    data: FieldData, result: AdjustmentResult, alpha: float = 0.001, point_ids: list[int] | None = None
) -> CheckPointReport:
    """Intersect every check point seen in ≥2 adjusted images and compare with its survey.

    Each ray is weighted by its measurement sigma plus the propagated covariance of its image's
    adjusted EOP (intrinsics' covariance is not propagated). With ≥3 rays the worst ray is removed
    while its w-statistic exceeds the critical value of ``alpha``.
    """
    obs = data.observations
    imap = data.image_map()
    k = critical_value(alpha)
    rep = CheckPointReport()
    ids = point_ids if point_ids is not None else [p.point_id for p in data.points if p.role == ROLE_CHECK]
    pmap = data.point_map()
    perturbed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for pid in ids:
        sel = [int(j) for j in np.flatnonzero(obs.point_id == pid) if int(obs.image_id[j]) in result.cam_from_world]
        while True:
            if len(sel) < 2:
                rep.not_intersected[pid] = f"{len(sel)} rays in adjusted images (< 2)"
                break
            iids = [int(obs.image_id[j]) for j in sel]
            cams = [_cam(result, data, imap[i].camera_id) for i in iids]
            Ts = [result.cam_from_world[i] for i in iids]
            X0, _ = intersect_point(cams, Ts, obs.xy[sel], obs.sigma[sel], refine=False)
            depth = np.array([T.R[2] for T in Ts]) @ X0 + np.array([T.t[2] for T in Ts])
            if not np.isfinite(X0).all() or np.any(depth <= 0):
                rep.not_intersected[pid] = "degenerate intersection (rays parallel or from one position)"
                break
            for i in iids:
                if i not in perturbed:
                    perturbed[i] = _perturbed(result.eop[i])
            covs = _ray_covariances(cams, [perturbed[i] for i in iids], [result.eop_cov[i] for i in iids], X0,
                                    obs.sigma[sel])
            try:
                X, cov, e, J = _intersect(cams, Ts, covs, obs.xy[sel], X0)
            except np.linalg.LinAlgError:
                rep.not_intersected[pid] = "degenerate intersection"
                break
            if not np.all(np.diag(cov) > 0):
                rep.not_intersected[pid] = "degenerate intersection (no positive variance)"
                break
            if len(sel) >= 3:
                r = np.clip(1.0 - np.einsum("ij,jk,ik->i", J, cov, J), 1e-12, None)
                w = np.abs(e / np.sqrt(r)).reshape(-1, 2).max(axis=1)
                worst = int(np.argmax(w))
                if w[worst] > k:
                    rep.flagged_obs.append((sel[worst], float(w[worst])))
                    sel.pop(worst)
                    continue
            rep.points.append(CheckPointResult(pid, X, cov, X - pmap[pid].xyz, len(sel)))
            break
    return rep


@pytest.mark.parametrize("seed", [2, 7])
def test_batched_check_points_equal_one_point_at_a_time(seed):
    sc = make_scene(seed=seed, n_stations=5, n_points=150, n_control=25, n_check=25, blunder_fraction=0.03)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    res, _, _ = data_snooping(sc.data, rep.cam_from_world, pts)
    ids = [p.point_id for p in sc.data.points if p.role == ROLE_CHECK] + [10**6]  # one point nobody saw
    new, ref = evaluate_check_points(sc.data, res, point_ids=ids), _one_by_one(sc.data, res, point_ids=ids)
    assert len(ref.flagged_obs) >= 3  # rays were removed, some points went through several passes
    assert [j for j, _ in new.flagged_obs] == [j for j, _ in ref.flagged_obs]
    np.testing.assert_allclose([w for _, w in new.flagged_obs], [w for _, w in ref.flagged_obs], rtol=1e-6)
    assert new.not_intersected == ref.not_intersected and 10**6 in ref.not_intersected
    assert [p.point_id for p in new.points] == [p.point_id for p in ref.points]
    for a, b in zip(new.points, ref.points, strict=True):
        assert a.n_rays == b.n_rays
        np.testing.assert_allclose(a.xyz, b.xyz, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-6, atol=1e-18)
