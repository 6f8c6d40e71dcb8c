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
from mmsba.ba.resection import intersect_point
from mmsba.ba.snooping import critical_value


@dataclass
class CheckPointResult:
    point_id: int
    xyz: np.ndarray  # intersected, m
    cov: np.ndarray  # 3×3, m² (a-priori image sigmas)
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


def evaluate_check_points(
    data: FieldData, result: AdjustmentResult, alpha: float = 0.001, point_ids: list[int] | None = None
) -> CheckPointReport:
    """Intersect every check point seen in ≥2 adjusted images and compare with its survey."""
    obs = data.observations
    imap = data.image_map()
    k = critical_value(alpha)
    rep = CheckPointReport()
    ids = point_ids if point_ids is not None else [p.point_id for p in data.points if p.role == ROLE_CHECK]
    pmap = data.point_map()
    for pid in ids:
        sel = [int(j) for j in np.flatnonzero(obs.point_id == pid) if int(obs.image_id[j]) in result.cam_from_world]
        while True:
            if len(sel) < 2:
                rep.not_intersected[pid] = f"{len(sel)} rays in adjusted images (< 2)"
                break
            cams = [_cam(result, data, imap[int(obs.image_id[j])].camera_id) for j in sel]
            Ts = [result.cam_from_world[int(obs.image_id[j])] for j in sel]
            X, cov = intersect_point(cams, Ts, obs.xy[sel], obs.sigma[sel])
            if cov is None:
                rep.not_intersected[pid] = "degenerate intersection"
                break
            if len(sel) >= 3:
                # w-test of each ray: residuals, redundancy from the 2n×3 Jacobian.
                e, J = _whitened(cams, Ts, obs.xy[sel], obs.sigma[sel], X)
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


def _whitened(cams, Ts, xy, sigma, X, h: float = 1e-6):
    def f(p):
        return np.concatenate(
            [(np.asarray(c.img_from_cam(T.apply(p))) - uv) / s for c, T, uv, s in zip(cams, Ts, xy, sigma, strict=True)]
        )

    e = f(X)
    J = np.column_stack([(f(X + h * np.eye(3)[i]) - f(X - h * np.eye(3)[i])) / (2 * h) for i in range(3)])
    return e, J
