"""Baarda data snooping: w-tests on redundancy numbers, remove, re-adjust, repeat.

For a whitened residual e_i (unit a-priori variance) with redundancy number
r_i = 1 − (J (JᵀJ)⁻¹ Jᵀ)_ii, Baarda's statistic is w_i = e_i / √r_i ~ N(0, 1) without a blunder.
An image point is flagged when either coordinate's |w| exceeds the two-sided critical value of
``alpha`` (3.29 for α = 0.001); control points' 3D priors are tested the same way per axis.
Per round a flagged measurement is removed only if its statistic is the largest flagged one of its
object point and of its image (a blunder leaks into the other rays of its point and the other
measurements of its image), then the adjustment is repeated from the current estimates.

A robust start (round 0) comes first: the adjustment with a Cauchy loss on the image measurements (scale
:data:`ROBUST_SCALE` σ), whose solution a blunder does not pull, so that its residual keeps the blunder's
size and leaks into no other. There, measurements whose normalised residual |e|/σ̂ (σ̂ = 1.4826 · the
median |e|, robust to a wrong a-priori σ) exceeds the two-sided critical value of α / (number of residual
coordinates) are removed at once (Bonferroni's bound for residuals that scatter as their σ). The rounds of
least squares and w-tests then go on from that solution; they see only the blunders the robust start left
and take as many rounds as those need (with 1 % blunders of 3–20 px on the default field: 4–5 rounds
instead of 8–9). When they find nothing more, measurements removed at the start that the least-squares
solution fits are taken back once (:func:`readmit`).

A round after the first removes its measurements from the built problem and re-solves from the current
solution; its redundancy numbers come from the last full statistics step by a Woodbury downdate
(:func:`mmsba.adjust.stats.downdated_hat`: exact at that step's linearisation, a few products with the
removed rows instead of a new Schur inverse). A round that flags nothing there is tested again on a full
statistics step, which also gives the covariances, before the snooping ends.

Ceres solves on one core and releases the GIL, so the work a round needs that does not depend on its solution
runs beside the solve on a second thread: the least-squares problem is built while the robust one solves; the
first least-squares round's statistics are computed at its start values (the robust solution) while it
solves, and each later round's downdate while it solves. The covariances always come from a statistics step
at the final solution.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import pyceres

from mmsba.adjust.stats import BlockStats, downdated_hat
from mmsba.ba.adjust import (
    AdjustmentResult,
    AdjustOptions,
    BAProblem,
    add_covariances,
    adjust,
    build_problem,
    collect_result,
    deferred_block_stats,
    labeller,
    remove_measurements,
    solve,
)
from mmsba.ba.problem import ROLE_TIE, FieldData, PointSpec, copy_camera
from mmsba.geometry.rigid import Rigid3
from mmsba.stats import normal_isf


@dataclass
class Flagged:
    """One measurement removed as a blunder, with its statistic at the round it was removed."""

    kind: str  # "image" (an image measurement) or "control" (a control point's coordinates)
    round: int  # 0: removed at the robust start (w: |e|/σ̂ there, redundancy NaN)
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
    robust_start: bool = False
    robust_sigma: float = float("nan")  # σ̂ of the whitened residuals at the robust solution
    gross_threshold: float = float("nan")  # the robust start's critical value of |e|/σ̂
    #: removed at the robust start but taken back: at the least-squares solution within the w-test's critical value
    readmitted: list[Flagged] = field(default_factory=list)


#: Cauchy loss scale of the robust start, in σ of the whitened image measurements
ROBUST_SCALE = 3.0
#: Ceres' function/gradient/parameter tolerances of the robust start: it only has to separate the blunders, and
#: the least-squares rounds converge from it (on the default field 4 iterations instead of 15 to the same flags)
ROBUST_TOLERANCES = (1e-3, 1e-10, 1e-8)


def critical_value(alpha: float) -> float:
    """Two-sided standard-normal critical value of the w-test."""
    return normal_isf(alpha / 2.0)


def robust_start(
    data: FieldData,
    cam_from_world: dict[int, Rigid3],
    point_xyz: dict[int, np.ndarray],
    options: AdjustOptions,
    alpha: float,
    mask: np.ndarray,
    report: SnoopingReport,
) -> tuple[BAProblem, FieldData, dict[int, Rigid3], dict[int, np.ndarray]]:
    """Round 0: solve with a Cauchy loss, remove the measurements with |e|/σ̂ above the Bonferroni critical value
    (``mask`` and ``report`` updated) and return the least-squares problem built from that solution, not yet
    solved, with that solution as start values (:func:`current_values`). A rebuild: re-adding the blocks without
    the loss to the same problem made every later Ceres solve ~1.7× slower."""
    ba = build_problem(data, cam_from_world, point_xyz, options, obs_mask=mask,
                       loss=pyceres.CauchyLoss(ROBUST_SCALE))
    # With the control datum (the only one where removal can equal a rebuild) the least-squares problem is built
    # on a second thread while Ceres solves the robust one (it releases the GIL); it gets the robust solution's
    # values and loses the gross measurements below.
    with ThreadPoolExecutor(max_workers=1) as pool:
        later = (pool.submit(build_problem, data, cam_from_world, point_xyz, options, obs_mask=mask.copy())
                 if options.datum == "control" else None)
        summary = solve(ba, replace(options, tolerance=ROBUST_TOLERANCES))
        ls = later.result() if later is not None else None
    M = len(ba.obs_blocks)
    e = ba.whitened_residuals()[: 2 * M].reshape(M, 2)
    s = 1.4826 * float(np.median(np.abs(e))) if M else 1.0
    g = critical_value(alpha / max(1, 2 * M))
    z = e / s
    zmax = np.abs(z).max(axis=1) if M else np.zeros(0)
    gross = np.flatnonzero(zmax > g)
    report.robust_start, report.robust_sigma, report.gross_threshold = True, s, g
    if options.progress is not None:
        options.progress(f"robust start: {summary.num_successful_steps + summary.num_unsuccessful_steps} "
                         f"iterations, sigma {s:.3f}, {len(gross)} measurements above |e|/sigma {g:.2f}")
    obs = data.observations
    sig = obs.sigma[ba.obs_index]
    for j in gross:
        oi = int(ba.obs_index[j])
        mask[oi] = False
        report.flagged.append(Flagged("image", 0, oi, int(obs.image_id[oi]), int(obs.point_id[oi]), float(zmax[j]),
                                      tuple(map(float, z[j])), (float("nan"), float("nan")),
                                      tuple(map(float, e[j] * sig[j]))))
    cur, cfw, pts = current_values(ba, data, point_xyz)
    if ls is not None:
        copy_values(ba, ls)
    if ls is None or not remove_measurements(ls, cur, ba.obs_index[gross], [], options.datum):
        ls = build_problem(cur, cfw, pts, options, obs_mask=mask)  # where removal would differ from a rebuild
    return ls, cur, cfw, pts


def copy_values(src: BAProblem, dst: BAProblem) -> None:
    """Set the poses, points and intrinsics of ``dst`` (the same blocks by id) to those of ``src``, in place."""
    for iid in dst.image_ids:
        dst.pose_block(iid)[:] = src.pose_block(iid)
    for pid in dst.point_ids:
        dst.point_block(pid)[:] = src.point_block(pid)
    for cid in dst.camera_ids:
        dst.camera_block(cid)[:] = src.camera_block(cid)


def readmit(data: FieldData, res: AdjustmentResult, report: SnoopingReport, k: float) -> list[int]:
    """The measurements removed at the robust start whose residuals at the least-squares solution ``res`` are
    within the w-test's critical value ``k`` in both coordinates, in units of their σ times σ0 (the robust start
    scaled by σ̂ too; the solution's uncertainty would only widen the bound); they move from ``report.flagged``
    to ``report.readmitted``. Where a robust solution is wrong for an image (seen once: two good rays of a
    border image off by 12–15 σ while least squares, without them, fits them within 2 σ), its good measurements
    come back here."""
    obs = data.observations
    imap = data.image_map()
    back, keep = [], []
    for f in report.flagged:
        if f.round != 0 or f.kind != "image":
            keep.append(f)
            continue
        j = f.obs_index
        iid, pid = int(obs.image_id[j]), int(obs.point_id[j])
        if iid not in res.cam_from_world or pid not in res.points:
            keep.append(f)
            continue
        cam = res.cameras[imap[iid].camera_id]
        xy = cam.img_from_cam(res.cam_from_world[iid].apply(res.points[pid]).reshape(1, 3))[0]
        if np.all(np.isfinite(xy)) and np.all(np.abs(xy - obs.xy[j]) < k * res.sigma0 * obs.sigma[j]):
            back.append(j)
            report.readmitted.append(f)
        else:
            keep.append(f)
    report.flagged[:] = keep
    return back


def current_values(ba: BAProblem, data: FieldData, point_xyz: dict[int, np.ndarray]
                   ) -> tuple[FieldData, dict[int, Rigid3], dict[int, np.ndarray]]:
    """The current estimates of a problem as start values: ``data`` with its cameras, poses, points (those of
    ``point_xyz`` that are not in the problem kept)."""
    cams = {cid: copy_camera(ba.reconstruction.cameras[cid]) for cid in ba.camera_ids}
    cfw = {iid: ba.cam_from_world(iid) for iid in ba.image_ids}
    pts = {**point_xyz, **{pid: np.array(ba.point_block(pid)) for pid in ba.point_ids}}
    return replace(data, cameras={**data.cameras, **cams}), cfw, pts


def solve_beside_downdate(ba: BAProblem, options: AdjustOptions, hat_from: tuple[BlockStats, np.ndarray]
                          ) -> tuple[pyceres.SolverSummary, tuple[BlockStats, np.ndarray, np.ndarray]]:
    """Warm-started solve of ``ba``; the Woodbury downdate of ``hat_from=(stats, keep)`` (which reads only the
    earlier statistics, not the problem) runs on a second thread meanwhile (Ceres releases the GIL and solves
    on one core). Returns the summary and ``(stats, keep, h)`` for :func:`mmsba.ba.adjust.collect_result`."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        h = pool.submit(downdated_hat, *hat_from)
        summary = solve(ba, options, warm=True)
        return summary, (*hat_from, h.result())


def solve_beside_statistics(ba: BAProblem, options: AdjustOptions, data: FieldData
                            ) -> tuple[pyceres.SolverSummary, BlockStats]:
    """Warm-started solve of ``ba``; its statistics at the start values (the Jacobian evaluated first) are
    computed on a second thread meanwhile. The start is a solution of nearly the same problem (the robust
    start's, or the last round's with a few measurements fewer), so its redundancy numbers are those at the new
    solution to far better than the w-test needs: the same approximation as the Woodbury downdate's."""
    later = deferred_block_stats(ba, label=labeller(data))
    with ThreadPoolExecutor(max_workers=1) as pool:
        stats = pool.submit(later)
        summary = solve(ba, options, warm=True)
        return summary, stats.result()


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
    robust: bool = True,
) -> tuple[AdjustmentResult, BAProblem, SnoopingReport]:
    """A robust start (``robust``; :func:`robust_start`), then adjust, flag by the w-test, remove, repeat until
    nothing is flagged (or ``max_rounds``)."""
    options = options or AdjustOptions()
    if max_rounds < 1:
        raise ValueError(f"data snooping needs at least one round, got max_rounds={max_rounds}")
    k = critical_value(alpha)
    mask = np.ones(len(data.observations), dtype=bool)
    report = SnoopingReport(alpha, k, 0, obs_mask=mask)
    cur = data
    cfw, pts = dict(cam_from_world), dict(point_xyz)
    ba: BAProblem | None = None
    if robust:
        ba, cur, cfw, pts = robust_start(data, cfw, pts, options, alpha, mask, report)
    removed: list[int] = []
    demoted: list[int] = []
    readmit_checked = not robust
    base = None  # (statistics, obs_index, control ids) of the last full statistics step of ``ba``

    def test_round(res: AdjustmentResult, rnd: int) -> int:
        """w-tests of one round: flag, mark for removal (``removed``, ``demoted``), return the count."""
        nonlocal cur
        wmax = np.abs(res.w).max(axis=1) if len(res.w) else np.zeros(0)
        new_flags = 0
        pid_of = cur.observations.point_id[res.obs_index]
        iid_of = cur.observations.image_id[res.obs_index]
        best = {int(pid_of[j]): j for j in select_blunders(wmax, pid_of, iid_of, k)}
        for p, j in best.items():
            oi = int(res.obs_index[j])
            mask[oi] = False
            removed.append(oi)
            report.flagged.append(Flagged("image", rnd, oi, int(cur.observations.image_id[oi]), p, float(wmax[j]),
                                          tuple(map(float, res.w[j])), tuple(map(float, res.redundancy[j])),
                                          tuple(map(float, res.residuals_px[j]))))
            new_flags += 1
        if test_control and len(res.control_ids):
            cw = np.abs(res.control_w).max(axis=1)
            demote = [i for i in np.flatnonzero(cw > k) if res.control_ids[i] not in best]
            if demote:
                i = max(demote, key=lambda i: cw[i])  # one control point per round
                pid = res.control_ids[i]
                report.flagged.append(Flagged("control", rnd, -1, -1, pid, float(cw[i]),
                                              tuple(map(float, res.control_w[i])), (),
                                              tuple(map(float, res.control_residuals[i]))))
                report.demoted_control.append(pid)
                demoted.append(pid)
                cur = replace(cur, points=[PointSpec(p.point_id, ROLE_TIE) if p.point_id == pid else p
                                           for p in cur.points])
                new_flags += 1
        return new_flags

    for rnd in range(1, max_rounds + 1):
        # Covariances are added once, at the end. A later round removes the flagged measurements from the
        # problem and goes on from the current solution where that equals a rebuild, else rebuilds; its
        # redundancy numbers then come from the last full statistics step by a downdate (or, for the first
        # round after the robust start, from statistics at its start values), and a round that flags nothing
        # there is tested again on a full statistics step at its solution before the snooping ends.
        approx = False  # the round's redundancy numbers are not from a statistics step at its solution
        if ba is not None and remove_measurements(ba, cur, removed, demoted, options.datum):
            t0 = time.perf_counter()
            if base is not None:
                ctrl = set(ba.control_ids)
                keep = np.r_[np.repeat(np.isin(base[1], ba.obs_index), 2),
                             np.repeat([pid in ctrl for pid in base[2]], 3)].astype(bool)
                summary, hat_from = solve_beside_downdate(ba, options, (base[0], keep))
                res = collect_result(ba, summary, cur, time.perf_counter() - t0, options.datum, pts,
                                     covariances=False, hat_from=hat_from)
            else:
                summary, stats = solve_beside_statistics(ba, options, cur)
                res = collect_result(ba, summary, cur, time.perf_counter() - t0, options.datum, pts,
                                     covariances=False, stats=stats)
                base = (ba.stats, ba.obs_index.copy(), list(ba.control_ids))
            approx = True
        else:
            res, ba = adjust(cur, cfw, pts, options, obs_mask=mask, covariances=False)
            base = (ba.stats, ba.obs_index.copy(), list(ba.control_ids))
        removed, demoted = [], []
        report.rounds = rnd
        if options.progress is not None:
            options.progress(
                f"snooping round {rnd}: sigma0 {res.sigma0:.3f}, max |w| {np.abs(res.w).max() if res.w.size else 0:.2f}"
            )
        new_flags = test_round(res, rnd)
        if new_flags == 0 and approx:
            res = collect_result(ba, summary, cur, res.time_s, options.datum, pts, covariances=False)
            approx = False
            base = (ba.stats, ba.obs_index.copy(), list(ba.control_ids))
            new_flags = test_round(res, rnd)
        if new_flags == 0 and not readmit_checked:
            readmit_checked = True
            back = readmit(cur, res, report, k)
            if back:
                mask[back] = True
                ba = None  # measurements added: rebuilt from the current solution
                new_flags = len(back)
                if options.progress is not None:
                    options.progress(f"{len(back)} measurements of the robust start taken back")
        if new_flags == 0:
            return add_covariances(res, ba), ba, report
        cfw = dict(res.cam_from_world)
        pts = {**pts, **res.points}
        cur = replace(cur, cameras={**cur.cameras, **res.cameras})
    # max_rounds reached: the covariances need a statistics step at the last solution
    if ba is None:  # measurements taken back in the last round: adjusted once more with them
        res, ba = adjust(cur, cfw, pts, options, obs_mask=mask, covariances=False)
    elif approx:
        res = collect_result(ba, summary, cur, res.time_s, options.datum, pts, covariances=False)
    return add_covariances(res, ba), ba, report
