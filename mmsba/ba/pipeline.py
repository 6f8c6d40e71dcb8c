"""Calibration-field bundle adjustment end to end: start values → adjustment with data snooping →
check points. Plain inputs (FieldData); the project-folder and report layers sit on top.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mmsba.ba.adjust import AdjustmentResult, AdjustOptions, BAProblem, adjust
from mmsba.ba.checkpoints import CheckPointReport, evaluate_check_points
from mmsba.ba.degenerate import (
    require_distinct_images,
    require_measured_control,
    require_oriented_images,
    screen_start_poses,
)
from mmsba.ba.problem import ROLE_CHECK, FieldData
from mmsba.ba.resection import ResectionReport, resect_images, start_points
from mmsba.ba.snooping import SnoopingReport, data_snooping
from mmsba.geometry.rigid import Rigid3


@dataclass
class FieldBAOptions:
    adjust: AdjustOptions = field(default_factory=AdjustOptions)
    snooping: bool = True
    #: a robust start before the snooping rounds (:func:`mmsba.ba.snooping.robust_start`)
    robust_start: bool = True
    alpha: float = 0.001
    max_rounds: int = 30
    resection_max_error_px: float = 12.0


@dataclass
class FieldBAResult:
    result: AdjustmentResult
    problem: BAProblem
    resection: ResectionReport
    snooping: SnoopingReport | None
    check_points: CheckPointReport
    points_without_start: dict[int, str]
    counts: dict[str, int]
    time_s: float
    #: start poses (eop.csv) not used: image name → RMS (px) of its control points with that pose
    start_poses_not_used: dict[str, float] = field(default_factory=dict)


def _counts(
    data: FieldData,
    res: AdjustmentResult,
    rs: ResectionReport,
    sn: SnoopingReport | None,
    chk: CheckPointReport,
    no_start: dict[int, str],
) -> dict[str, int]:
    obs = data.observations
    n = len(obs)
    pmap = data.point_map()
    is_check = np.array(
        [pmap.get(int(p)) is not None and pmap[int(p)].role == ROLE_CHECK for p in obs.point_id], dtype=bool
    )
    in_img = np.array([int(i) in res.cam_from_world for i in obs.image_id], dtype=bool)

    def mask(idx) -> np.ndarray:
        m = np.zeros(n, dtype=bool)
        m[np.asarray(list(idx), dtype=np.int64)] = True
        return m

    # A partition of the measurements, by priority: each one is counted exactly once.
    left = np.ones(n, dtype=bool)
    parts = {}
    for name, m in (
        ("observations_used", mask(res.obs_index)),
        ("observations_flagged", mask(f.obs_index for f in (sn.flagged if sn else []) if f.kind == "image")),
        ("observations_of_check_points", is_check & in_img),
        ("observations_single_ray", mask(res.single_ray)),
        ("observations_in_images_with_fewer_than_3", mask(res.weak_image)),
        ("observations_point_without_start", in_img & np.isin(obs.point_id, list(no_start))),
        ("observations_in_unoriented_images", ~in_img),
    ):
        parts[name] = int((left & m).sum())
        left &= ~m
    parts["observations_other"] = int(left.sum())  # 0 unless a category is missing
    c = {
        "images": len(data.images),
        "images_adjusted": len(res.eop),
        "images_failed_resection": len(rs.failed),
        "observations": n,
        **parts,
        "check_point_rays_flagged": len(chk.flagged_obs),
        "control_points_used": len(res.control_ids),
        "control_points_demoted": len(sn.demoted_control) if sn else 0,
        "points_adjusted": len(res.points),
        "check_points_intersected": len(chk.points),
        "check_points_not_intersected": len(chk.not_intersected),
        "cameras_adjusted": len(res.cameras),
    }
    c["observations_accounted"] = sum(parts.values())
    return c


def run_field_ba(
    data: FieldData, options: FieldBAOptions | None = None, start_poses: dict[int, Rigid3] | None = None
) -> FieldBAResult:
    """Resect every image on its control points (given start poses take precedence where they fit the
    image's control points within the resection's error bound, else the resection is used and the
    start pose counted as not used), intersect tie points, adjust with data snooping, intersect and
    compare check points. Degenerate data are refused (:mod:`mmsba.ba.degenerate`)."""
    from threadpoolctl import threadpool_limits

    # Many small and mid-sized BLAS products (resection, statistics, check points): on a shared 2-core machine
    # OpenBLAS threads spin more CPU than they save (block statistics: 6.5 s CPU with 2 threads, 1.3 s with 1).
    with threadpool_limits(limits=1, user_api="blas"):
        return _run_field_ba(data, options or FieldBAOptions(), start_poses)


def _run_field_ba(data: FieldData, options: FieldBAOptions, start_poses: dict[int, Rigid3] | None) -> FieldBAResult:
    t0 = time.perf_counter()
    progress = options.adjust.progress
    require_distinct_images(data)
    if options.adjust.datum == "control":
        require_measured_control(data)
    rs = resect_images(data, max_error_px=options.resection_max_error_px, refine=False)  # the adjustment refines
    poses, rejected = screen_start_poses(data, start_poses or {}, rs.cam_from_world, rs.failed,
                                         options.resection_max_error_px)
    if progress:
        progress(f"resection: {len(rs.cam_from_world)} images oriented, {len(rs.failed)} failed")
    require_oriented_images(data, poses, rs.failed)
    pts, no_start = start_points(data, poses)
    if options.snooping:
        res, ba, sn = data_snooping(
            data, poses, pts, options.adjust, alpha=options.alpha, max_rounds=options.max_rounds,
            robust=options.robust_start,
        )
    else:
        res, ba = adjust(data, poses, pts, options.adjust)
        sn = None
    chk = evaluate_check_points(data, res, alpha=options.alpha)
    counts = _counts(data, res, rs, sn, chk, no_start)
    counts["start_poses_not_used"] = len(rejected)
    return FieldBAResult(res, ba, rs, sn, chk, no_start, counts, time.perf_counter() - t0, rejected)
