"""Baarda data snooping: w-tests on redundancy numbers, remove, re-adjust, repeat.

For a whitened residual e_i (unit a-priori variance) with redundancy number
r_i = 1 − (J (JᵀJ)⁻¹ Jᵀ)_ii, Baarda's statistic is w_i = e_i / √r_i ~ N(0, 1) without a blunder.
An image point is flagged when either coordinate's |w| exceeds the two-sided critical value of
``alpha`` (3.29 for α = 0.001); control points' 3D priors are tested the same way per axis.
Per round a flagged measurement is removed only if its statistic is the largest flagged one of its
object point and of its image (a blunder leaks into the other rays of its point and the other
measurements of its image), then the adjustment is repeated from the current estimates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import norm

from mmsba.ba.adjust import (
    AdjustmentResult,
    AdjustOptions,
    BAProblem,
    add_covariances,
    adjust,
    collect_result,
    remove_measurements,
    solve,
)
from mmsba.ba.problem import ROLE_TIE, FieldData, PointSpec
from mmsba.geometry.rigid import Rigid3


@dataclass
class Flagged:
    """One measurement removed as a blunder, with its statistic at the round it was removed."""

    kind: str  # "image" (an image measurement) or "control" (a control point's coordinates)
    round: int
    obs_index: int  # index into FieldData.observations (-1 for control)
    image_id: int
    point_id: int
    w: float  # largest |w| of its coordinates
    w_xy: tuple[float, ...]
    redundancy: tuple[float, ...]
    residual: tuple[float, ...]  # px for image measurements, m for control


@dataclass
class SnoopingReport:
    alpha: float
    critical_value: float
    rounds: int
    flagged: list[Flagged] = field(default_factory=list)
    obs_mask: np.ndarray | None = None  # (N,) False for removed image measurements
    demoted_control: list[int] = field(default_factory=list)  # control points turned into tie points


def critical_value(alpha: float) -> float:
    """Two-sided standard-normal critical value of the w-test."""
    return float(norm.ppf(1.0 - alpha / 2.0))


def select_blunders(wmax: np.ndarray, point_of: np.ndarray, image_of: np.ndarray, k: float) -> list[int]:
    """Measurements to remove in one round: |w| (per measurement, the larger of its coordinates) above ``k``
    and the largest flagged statistic of both its object point and its image (a blunder leaks into the other
    rays of its point and the other measurements of its image). Indices in increasing order."""
    best_p: dict = {}
    best_i: dict = {}
    for j in np.flatnonzero(wmax > k):
        p, i = point_of[j].item(), image_of[j].item()
        if p not in best_p or wmax[j] > wmax[best_p[p]]:
            best_p[p] = j
        if i not in best_i or wmax[j] > wmax[best_i[i]]:
            best_i[i] = j
    return sorted(int(j) for j in set(best_p.values()) & set(best_i.values()))


def data_snooping(
    data: FieldData,
    cam_from_world: dict[int, Rigid3],
    point_xyz: dict[int, np.ndarray],
    options: AdjustOptions | None = None,
    alpha: float = 0.001,
    max_rounds: int = 30,
    test_control: bool = True,
) -> tuple[AdjustmentResult, BAProblem, SnoopingReport]:
    """Adjust, flag by the w-test, remove, repeat until nothing is flagged (or ``max_rounds``)."""
    options = options or AdjustOptions()
    k = critical_value(alpha)
    mask = np.ones(len(data.observations), dtype=bool)
    report = SnoopingReport(alpha, k, 0, obs_mask=mask)
    cur = data
    cfw, pts = dict(cam_from_world), dict(point_xyz)
    ba: BAProblem | None = None
    removed: list[int] = []
    demoted: list[int] = []
    for rnd in range(1, max_rounds + 1):
        # Covariances are added once, at the end. A later round removes the flagged measurements from the
        # problem and goes on from the current solution where that equals a rebuild, else rebuilds.
        if ba is not None and remove_measurements(ba, cur, removed, demoted, options.datum):
            t0 = time.perf_counter()
            summary = solve(ba, options, warm=True)
            res = collect_result(ba, summary, cur, time.perf_counter() - t0, options.datum, pts, covariances=False)
        else:
            res, ba = adjust(cur, cfw, pts, options, obs_mask=mask, covariances=False)
        removed, demoted = [], []
        report.rounds = rnd
        if options.progress is not None:
            options.progress(
                f"snooping round {rnd}: sigma0 {res.sigma0:.3f}, max |w| {np.abs(res.w).max() if res.w.size else 0:.2f}"
            )
        wmax = np.abs(res.w).max(axis=1) if len(res.w) else np.zeros(0)
        new_flags = 0
        pid_of = cur.observations.point_id[res.obs_index]
        iid_of = cur.observations.image_id[res.obs_index]
        best = {int(pid_of[j]): j for j in select_blunders(wmax, pid_of, iid_of, k)}
        for p, j in best.items():
            oi = int(res.obs_index[j])
            mask[oi] = False
            removed.append(oi)
            report.flagged.append(
                Flagged(
                    "image",
                    rnd,
                    oi,
                    int(cur.observations.image_id[oi]),
                    p,
                    float(wmax[j]),
                    tuple(map(float, res.w[j])),
                    tuple(map(float, res.redundancy[j])),
                    tuple(map(float, res.residuals_px[j])),
                )
            )
            new_flags += 1
        if test_control and len(res.control_ids):
            cw = np.abs(res.control_w).max(axis=1)
            demote = [i for i in np.flatnonzero(cw > k) if res.control_ids[i] not in best]
            if demote:
                i = max(demote, key=lambda i: cw[i])  # one control point per round
                pid = res.control_ids[i]
                report.flagged.append(
                    Flagged(
                        "control",
                        rnd,
                        -1,
                        -1,
                        pid,
                        float(cw[i]),
                        tuple(map(float, res.control_w[i])),
                        (),
                        tuple(map(float, res.control_residuals[i])),
                    )
                )
                report.demoted_control.append(pid)
                demoted.append(pid)
                cur = replace(
                    cur,
                    points=[PointSpec(p.point_id, ROLE_TIE) if p.point_id == pid else p for p in cur.points],
                )
                new_flags += 1
        if new_flags == 0:
            return add_covariances(res, ba), ba, report
        cfw = dict(res.cam_from_world)
        pts = {**pts, **res.points}
        cur = replace(cur, cameras={**cur.cameras, **res.cameras})
    return add_covariances(res, ba), ba, report
