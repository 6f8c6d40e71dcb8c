"""Weighted calibration-field bundle adjustment: the field BA as a job on the adjustment core
(:mod:`mmsba.adjust`).

Residuals (all C++): image measurements by ``ReprojErrorCost`` (whitened, px/σ), control points by a
``NormalPrior`` on the point block (mapping frame, m), camera intrinsics per-group free/fixed by a
``SubsetManifold``; pose blocks ``cam_from_world`` with the tangent of :mod:`mmsba.adjust.tangent`.

Precision follows Australis: all covariances are σ0² (JᵀJ)⁻¹ of the whitened Jacobian, from one Schur
complement step (:func:`mmsba.adjust.stats.block_stats`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pyceres
import pycolmap

from mmsba.adjust import residuals
from mmsba.adjust.blocks import (
    IntrinsicsGroups,
    PoseProblem,
    hold_camera_params,
    image_with_spare_keypoint,
    pose_problem,
)
from mmsba.adjust.datum import minimal_datum, to_inner_constraints
from mmsba.adjust.solve import CERES_TOLERANCES, WARM_TRUST_REGION_RADIUS, SolveOptions, solver_options
from mmsba.adjust.solve import solve as core_solve
from mmsba.adjust.stats import BlockStats, downdated_hat, w_tests, whitened_jacobian
from mmsba.adjust.stats import block_stats as core_block_stats
from mmsba.adjust.stats import sigma0 as sigma0_of
from mmsba.adjust.tangent import (  # noqa: F401 (re-exported)
    eop_jacobian,
    eop_jacobians,
    eop_of_pose_params,
    eops_of_pose_params,
)
from mmsba.ba.problem import ROLE_CHECK, ROLE_CONTROL, FieldData, copy_camera
from mmsba.geometry.rigid import Rigid3


@dataclass
class AdjustOptions:
    """Options of :func:`adjust`.

    intrinsics: groups per camera id (a single value applies to all cameras).
    datum: ``"control"`` (weighted control points), ``"free"`` (minimal datum: first image's pose
    fixed and the scale by one coordinate of the point farthest from it; covariances then refer to
    that datum), ``"inner"`` (free network solved with the minimal datum, then solution and
    covariances S-transformed to inner constraints over all object points) or ``"none"`` (gauge left to
    the damping, as a plain pycolmap BA; only :func:`solve_only`).
    """

    intrinsics: IntrinsicsGroups | dict[int, IntrinsicsGroups] = field(default_factory=IntrinsicsGroups)
    datum: str = "control"
    max_iterations: int = 100
    #: Ceres' function/gradient/parameter tolerance: one value, a triple, or None (pycolmap's defaults)
    tolerance: float | tuple[float, float, float] | None = CERES_TOLERANCES
    num_threads: int | None = 1  # None: pycolmap's choice
    progress: Callable[[str], None] | None = None
    #: Ceres linear solver where pycolmap chooses SPARSE_SCHUR (100–1000 images; None: SPARSE_SCHUR). On the
    #: default calibration field Ceres' automatic Schur ordering mixes points and poses (409 of 875 blocks
    #: eliminated), and the sparse Cholesky of the whole normal equations solves ~1.4× faster to the same cost
    #: (benchmarks/field_ba.py).
    sparse_solver: str | None = "SPARSE_NORMAL_CHOLESKY"

    def solve_options(self, warm: bool = False) -> SolveOptions:
        """``warm``: the start is the solution of the same problem with a few measurements removed."""
        return SolveOptions(self.max_iterations, self.tolerance, self.num_threads,
                            WARM_TRUST_REGION_RADIUS if warm else None, self.sparse_solver)

    def groups(self, camera_id: int) -> IntrinsicsGroups:
        if isinstance(self.intrinsics, dict):
            return self.intrinsics.get(camera_id, IntrinsicsGroups.fixed())
        return self.intrinsics


@dataclass
class BAProblem:
    """A built adjustment: the pycolmap reconstruction (live parameter blocks), the Ceres problem, and
    the bookkeeping that maps residual rows back to measurements."""

    reconstruction: pycolmap.Reconstruction
    problem: pyceres.Problem
    config: pycolmap.BundleAdjustmentConfig
    ba_options: pycolmap.BundleAdjustmentOptions
    adjuster: object  # keeps pycolmap's problem alive
    obs_index: np.ndarray  # (M,) index into FieldData.observations of each reprojection block
    obs_blocks: list
    control_ids: list[int]
    control_blocks: list
    image_ids: list[int]
    point_ids: list[int]
    camera_ids: list[int]
    free_camera_idx: dict[int, list[int]]
    fixed_image_ids: set[int] = field(default_factory=set)
    datum_point: tuple[int, int] | None = None  # (point id, fixed axis) of a minimal datum
    single_ray: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # left out: 1 ray
    weak_image: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # left out: image < 3
    stats: BlockStats | None = None  # normal-equation statistics of the last collect_result

    @property
    def pose_problem(self) -> PoseProblem:
        return PoseProblem(self.problem, self.config, self.ba_options, self.adjuster)

    def pose_block(self, image_id: int) -> np.ndarray:
        return self.reconstruction.frames[image_id].rig_from_world.params

    def point_block(self, point_id: int) -> np.ndarray:
        return self.reconstruction.points3D[point_id].xyz

    def camera_block(self, camera_id: int) -> np.ndarray:
        return self.reconstruction.cameras[camera_id].params

    def stat_blocks(self) -> list[tuple[str, int, np.ndarray]]:
        """The variable parameter blocks for the statistics: points, poses, free intrinsics."""
        prob = self.problem
        out = [("point", pid, b) for pid in self.point_ids
               if not prob.is_parameter_block_constant(b := self.point_block(pid))]
        out += [("pose", iid, self.pose_block(iid)) for iid in self.image_ids if iid not in self.fixed_image_ids]
        out += [("camera", cid, self.camera_block(cid)) for cid in self.camera_ids if self.free_camera_idx[cid]]
        return out

    def residual_blocks(self) -> list:
        return self.obs_blocks + self.control_blocks

    def whitened_residuals(self) -> np.ndarray:
        """Whitened residuals (unit-less), reprojection rows first (2 each) then control (3 each); a robust
        loss is not applied."""
        eo = pyceres.EvaluateOptions()
        eo.set_residual_blocks(self.residual_blocks())
        eo.apply_loss_function = False
        return np.asarray(self.problem.evaluate_residuals(eo), dtype=float)

    def cam_from_world(self, image_id: int) -> Rigid3:
        return Rigid3.from_pycolmap(self.reconstruction.frames[image_id].rig_from_world)


def build_problem(
    data: FieldData,
    cam_from_world: dict[int, Rigid3],
    point_xyz: dict[int, np.ndarray],
    options: AdjustOptions,
    obs_mask: np.ndarray | None = None,
    loss: pyceres.LossFunction | None = None,
) -> BAProblem:
    """Build the weighted problem for the images in ``cam_from_world`` and points in ``point_xyz``.

    Observations of check points, of images or points without start values and those masked out
    (``obs_mask`` False) are left out. Start values: cam_from_world, points in the mapping frame (m).
    ``loss``: a robust loss on the image measurements (a robust start).
    """
    obs = data.observations
    pmap = data.point_map()
    imap = data.image_map()
    if obs_mask is None:
        obs_mask = np.ones(len(obs), dtype=bool)
    check_ids = [p.point_id for p in data.points if p.role == ROLE_CHECK]
    prior_ids = [p.point_id for p in data.points if p.role == ROLE_CONTROL] if options.datum == "control" else []
    role_ok = ~np.isin(obs.point_id, check_ids)
    known = np.isin(obs.image_id, list(cam_from_world)) & np.isin(obs.point_id, list(point_xyz))
    use = obs_mask & role_ok & known
    # Points that only observations fix (tie points; every point in a free network) need two rays.
    is_prior = np.isin(obs.point_id, prior_ids)
    ids_p, n_p = np.unique(obs.point_id[use], return_counts=True)
    weak = use & ~is_prior & ~np.isin(obs.point_id, ids_p[n_p >= 2])
    single_ray = np.flatnonzero(weak)
    use &= ~weak
    # An image needs three measurements to have a pose (a start value alone does not orient it).
    ids_u, n_img = np.unique(obs.image_id[use], return_counts=True)
    few = set(ids_u[n_img < 3].tolist())
    weak_image = use & np.isin(obs.image_id, list(few))
    use &= ~weak_image
    obs_index = np.flatnonzero(use)
    image_ids = sorted({int(i) for i in obs.image_id[use]})
    point_ids = sorted({int(p) for p in obs.point_id[use]})
    from mmsba.ba.degenerate import require_something_to_adjust, require_two_images

    require_something_to_adjust(data, len(obs_index), {
        "masked out (flagged)": int((~obs_mask).sum()), "of check points": int((obs_mask & ~role_ok).sum()),
        "in images without a pose or of points without a start value": int((obs_mask & role_ok & ~known).sum()),
        "of points seen in one image": len(single_ray), "in images with fewer than 3": int(weak_image.sum())})
    require_two_images(data, image_ids)

    rec = pycolmap.Reconstruction()
    camera_ids = sorted({imap[i].camera_id for i in image_ids})
    for cid in camera_ids:
        rec.add_camera(copy_camera(data.cameras[cid]))
        rig = pycolmap.Rig(rig_id=cid)
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid))
        rec.add_rig(rig)

    # Per image: its measurements (in obs_index order), then the core's spare keypoint (no tracks: the
    # reconstruction only owns the parameter blocks).
    per_image: dict[int, list[int]] = {i: [] for i in image_ids}
    for k in obs_index:
        per_image[int(obs.image_id[k])].append(int(k))
    for iid in image_ids:
        ks = per_image[iid]
        img = image_with_spare_keypoint(imap[iid].name or str(iid), obs.xy[ks], imap[iid].camera_id, iid)
        frame = pycolmap.Frame(
            rig_id=imap[iid].camera_id, frame_id=iid, rig_from_world=cam_from_world[iid].to_pycolmap()
        )
        frame.add_data_id(img.data_id)
        rec.add_frame(frame)
        img.frame_id = iid
        rec.add_image(img)
        rec.register_frame(iid)
    for pid in point_ids:
        p = pycolmap.Point3D()
        p.xyz = np.asarray(point_xyz[pid], dtype=float)
        rec.add_point3D_with_id(pid, p)
    pp = pose_problem(rec, image_ids)
    problem = pp.problem

    pt_view = {pid: rec.points3D[pid].xyz for pid in point_ids}
    pose_view = {iid: rec.frames[iid].rig_from_world.params for iid in image_ids}
    cam_of = {iid: rec.cameras[imap[iid].camera_id] for iid in image_ids}
    cam_view = {iid: c.params for iid, c in cam_of.items()}
    model_of = {iid: c.model for iid, c in cam_of.items()}
    obs_blocks = []
    for iid, pid, xy, s in zip(
        obs.image_id[obs_index].tolist(),
        obs.point_id[obs_index].tolist(),
        obs.xy[obs_index],
        obs.sigma[obs_index].tolist(),
        strict=True,
    ):
        obs_blocks.append(residuals.reprojection(problem, model_of[iid], xy, s, pt_view[pid], pose_view[iid],
                                                 cam_view[iid], loss))

    control_ids, control_blocks = [], []
    n_fixed_control = 0
    for pid in point_ids:
        spec = pmap.get(pid)
        if spec is None or spec.role != ROLE_CONTROL or options.datum != "control":
            continue
        sig = np.asarray(spec.sigma, dtype=float)
        if np.all(sig <= 0):  # error-free control: held fixed
            problem.set_parameter_block_constant(rec.points3D[pid].xyz)
            n_fixed_control += 1
            continue
        control_blocks.append(residuals.point_prior(problem, spec.xyz, sig, rec.points3D[pid].xyz))
        control_ids.append(pid)

    free_camera_idx: dict[int, list[int]] = {}
    for cid in camera_ids:
        cam = rec.cameras[cid]
        free_camera_idx[cid] = options.groups(cid).free_indices(cam.model_name)
        if free_camera_idx[cid]:
            hold_camera_params(problem, cam.params, free_camera_idx[cid])

    result = BAProblem(
        rec,
        problem,
        pp.config,
        pp.ba_options,
        pp.adjuster,
        obs_index,
        obs_blocks,
        control_ids,
        control_blocks,
        image_ids,
        point_ids,
        camera_ids,
        free_camera_idx,
        single_ray=single_ray,
        weak_image=np.flatnonzero(weak_image),
    )
    if options.datum in ("free", "inner"):
        iid = image_ids[0]
        result.fixed_image_ids.add(iid)
        result.datum_point = minimal_datum(problem, result.pose_block(iid), result.cam_from_world(iid).inverse().t,
                                           {p: result.point_block(p) for p in point_ids})
    elif options.datum == "none":
        pass  # gauge left to Levenberg–Marquardt's damping (BAL comparison); no statistics
    elif options.datum != "control":
        raise ValueError(f"unknown datum {options.datum!r}")
    elif not control_ids and not n_fixed_control:
        raise ValueError("datum by control points requested but no control point is observed")
    return result


def remove_measurements(ba: BAProblem, data: FieldData, obs_indices, demoted: list[int], datum: str) -> bool:
    """Take measurements (indices into ``data.observations``) and the priors of ``demoted`` control points out
    of a built problem in place, so that the next adjustment starts from the current solution without a
    rebuild. Done only where a rebuild (:func:`build_problem` with the same mask, ``data`` with the points
    demoted) would give the same problem: datum ``control``, some control prior left, every tie point still
    seen twice and every image still measured three times; otherwise nothing is changed and False returned.
    Only the Ceres problem and the bookkeeping change (the pycolmap reconstruction holds no tracks: it only owns
    the parameter blocks)."""
    if datum != "control":
        return False
    obs = data.observations
    drop = np.isin(ba.obs_index, np.asarray(list(obs_indices), dtype=np.int64))
    gone = set(demoted)
    keep_ctrl = [k for k, pid in enumerate(ba.control_ids) if pid not in gone]
    if not keep_ctrl:
        return False
    kept = ba.obs_index[~drop]
    pid_k, iid_k = obs.point_id[kept], obs.image_id[kept]
    priors = {p.point_id for p in data.points if p.role == ROLE_CONTROL}
    ids_p, n_p = np.unique(pid_k, return_counts=True)
    n_of = dict(zip(ids_p.tolist(), n_p.tolist(), strict=True))
    if any(n_of.get(p, 0) < (1 if p in priors else 2) for p in ba.point_ids):
        return False
    ids_i, n_i = np.unique(iid_k, return_counts=True)
    if len(ids_i) != len(ba.image_ids) or n_i.min() < 3:
        return False
    for j in np.flatnonzero(drop):
        ba.problem.remove_residual_block(ba.obs_blocks[j])
    for k, pid in enumerate(ba.control_ids):
        if pid in gone:
            ba.problem.remove_residual_block(ba.control_blocks[k])
    ba.obs_blocks = [b for b, d in zip(ba.obs_blocks, drop, strict=True) if not d]
    ba.obs_index = kept
    ba.control_blocks = [ba.control_blocks[k] for k in keep_ctrl]
    ba.control_ids = [ba.control_ids[k] for k in keep_ctrl]
    ba.stats = None
    return True


def solve(ba: BAProblem, options: AdjustOptions, warm: bool = False) -> pyceres.SolverSummary:
    """Run Ceres (Levenberg–Marquardt, pycolmap's choice of linear solver) to convergence; ``warm``: from the
    solution of the same problem before a few measurements were removed (Gauss–Newton-like first steps)."""
    return core_solve(ba.pose_problem, options.solve_options(warm))


def ba_solver_options(ba: BAProblem, options: AdjustOptions) -> pyceres.SolverOptions:
    return solver_options(ba.pose_problem, options.solve_options())


def block_stats(ba: BAProblem, eliminate: str = "auto", chunk: int = 4096,
                label: Callable[[str, int], str] | None = None) -> BlockStats:
    """The core's statistics (:func:`mmsba.adjust.stats.block_stats`) of a field adjustment: points, poses
    and free intrinsics, eliminating points or poses ("auto": the cheaper); the large dense products on every
    core (nothing else runs meanwhile)."""
    return deferred_block_stats(ba, eliminate, chunk, label, blas_threads=os.cpu_count() or 1)()


def deferred_block_stats(ba: BAProblem, eliminate: str = "auto", chunk: int = 4096,
                         label: Callable[[str, int], str] | None = None,
                         blas_threads: int = 1) -> Callable[[], BlockStats]:
    """:func:`block_stats` in two steps: the Jacobian is evaluated now, at the current values; the returned
    function computes the rest from it without touching the problem (on another thread while Ceres solves, say:
    then on one BLAS thread, the default)."""
    label = label or (lambda kind, key: f"{kind} {key}")
    blocks, rblocks = ba.stat_blocks(), ba.residual_blocks()
    jac = whitened_jacobian(ba.problem, blocks, rblocks, threads=os.cpu_count() or 1)  # C++ costs only
    return lambda: core_block_stats(ba.problem, blocks, rblocks, eliminate, chunk, label,
                                    lambda kind, key, off: _component(ba, kind, key, off, label),
                                    "field adjustment", jacobian=jac, blas_threads=blas_threads)


# ---------------------------------------------------------------------------------------------
# Results


@dataclass
class AdjustmentResult:
    """Outcome of one adjustment. Covariances are scaled by σ0² (as Australis reports them).

    eop: image id → [X, Y, Z (m), omega, phi, kappa (rad)], eop_cov the 6×6 covariance in those units.
    cameras: camera id → adjusted pycolmap.Camera; camera_cov: camera id → (free indices, covariance).
    points: point id → adjusted xyz (m); point_cov: point id → 3×3 (m²).
    residuals_px: (M, 2) reprojection residuals (predicted − measured, px) of the used observations,
    w: (M, 2) w-test statistics, redundancy: (M, 2) redundancy numbers; obs_index links them to
    FieldData.observations.
    """

    sigma0: float
    redundancy_total: float
    n_obs_rows: int
    n_unknowns: int
    iterations: int
    time_s: float
    final_cost: float
    termination: str
    eop: dict[int, np.ndarray]
    eop_cov: dict[int, np.ndarray]
    cam_from_world: dict[int, Rigid3]
    cameras: dict[int, pycolmap.Camera]
    camera_cov: dict[int, tuple[list[int], np.ndarray]]
    points: dict[int, np.ndarray]
    point_cov: dict[int, np.ndarray]
    obs_index: np.ndarray
    residuals_px: np.ndarray
    w: np.ndarray
    redundancy: np.ndarray
    control_ids: list[int]
    control_residuals: np.ndarray  # (K, 3) adjusted − surveyed, m
    control_w: np.ndarray
    fixed_image_ids: set[int]
    datum: str
    single_ray: np.ndarray  # observation indices left out: their point had a single ray
    weak_image: np.ndarray  # observation indices left out: their image had fewer than 3 measurements

    def eop_sigma(self, image_id: int) -> np.ndarray:
        return np.sqrt(np.diag(self.eop_cov[image_id]))

    def camera_sigma(self, camera_id: int) -> np.ndarray:
        """Per-parameter sigma (same order as params; 0 for fixed parameters)."""
        idx, cov = self.camera_cov[camera_id]
        s = np.zeros(len(self.cameras[camera_id].params))
        s[idx] = np.sqrt(np.diag(cov))
        return s

    def camera_correlation(self, camera_id: int) -> np.ndarray:
        _, cov = self.camera_cov[camera_id]
        d = np.sqrt(np.diag(cov))
        return cov / np.outer(d, d)


def _point_cov_xyz(ba: BAProblem, stats: BlockStats, pid: int) -> np.ndarray:
    """3×3 point covariance (m², unit variance); held coordinates get zero variance."""
    c = stats.cov("point", pid)
    if c is None:
        return np.zeros((3, 3))
    if c.shape == (3, 3):
        return c
    axis = ba.datum_point[1] if ba.datum_point else 2
    free = [a for a in range(3) if a != axis]
    out = np.zeros((3, 3))
    out[np.ix_(free, free)] = c
    return out


def _component(ba: BAProblem, kind: str, key: int, off: int, label: Callable[[str, int], str]) -> str:
    """One column of the normal equations, named: its block and the component."""
    if kind == "pose":
        return f"{label(kind, key)} ({('rotation x', 'rotation y', 'rotation z', 'tx', 'ty', 'tz')[off]})"
    if kind == "camera":
        names = [n.strip() for n in ba.reconstruction.cameras[key].params_info.split(",")]
        free = ba.free_camera_idx[key]
        return f"{label(kind, key)} ({names[free[off]] if off < len(free) else off})"
    return f"{label(kind, key)} ({'ENU'[off] if off < 3 else off})"


def labeller(data: FieldData) -> Callable[[str, int], str]:
    """Names of parameter blocks for messages: the project's image, camera and point ids when known."""
    names = data.meta.get("names", {})
    imap = data.image_map()

    def label(kind: str, key: int) -> str:
        if kind == "pose":
            return f"the pose of image {imap[key].name if key in imap and imap[key].name else key}"
        if kind == "camera":
            return f"the intrinsics of camera {names.get('camera', {}).get(key, key)}"
        return f"point {names.get('point', {}).get(key, key)}"

    return label


def collect_result(
    ba: BAProblem,
    summary: pyceres.SolverSummary,
    data: FieldData,
    time_s: float,
    datum: str,
    start_xyz: dict[int, np.ndarray] | None = None,
    covariances: bool = True,
    hat_from: tuple[BlockStats, np.ndarray] | tuple[BlockStats, np.ndarray, np.ndarray] | None = None,
    stats: BlockStats | None = None,
) -> AdjustmentResult:
    """σ0, covariances (scaled by σ0²), residuals and w-tests of a solved problem.

    For ``datum == "inner"`` the minimal-datum solution and its covariances are transformed to the
    inner constraints of the object points relative to their start values ``start_xyz``.
    ``covariances=False`` (not for the inner datum, whose solution needs them) leaves ``eop_cov``,
    ``camera_cov`` and ``point_cov`` empty (w-tests and redundancy numbers only, e.g. a snooping round that
    flags); :func:`add_covariances` fills them later from the statistics kept on ``ba``.
    ``hat_from=(stats, keep)``: the redundancy numbers come from the statistics of this problem before some rows
    were removed (``keep``: bool over that problem's rows) by :func:`mmsba.adjust.stats.downdated_hat`, at that
    linearisation, instead of a new statistics step (a snooping round that flags; no covariances then);
    ``(stats, keep, h)``: that downdate already computed (e.g. on a second thread while Ceres solved).
    ``stats``: this problem's statistics computed at other values (its start values: a snooping round whose
    statistics were computed while Ceres solved); kept on ``ba`` like a statistics step's. No covariances then.
    """
    from threadpoolctl import threadpool_limits

    if (hat_from is not None or stats is not None) and (covariances or datum == "inner"):
        raise ValueError("collect_result: covariances need a statistics step at the solution")
    with threadpool_limits(limits=1, user_api="blas"):  # mid-sized products: threads cost more than they give
        return _collect_result(ba, summary, data, time_s, datum, start_xyz, covariances or datum == "inner",
                               hat_from, stats)


def _collect_result(ba, summary, data, time_s, datum, start_xyz, covariances, hat_from, stats) -> AdjustmentResult:
    if hat_from is None:
        stats = stats if stats is not None else block_stats(ba, label=labeller(data))
        ba.stats = stats
        h, n_unknowns = stats.h, stats.n_unknowns
    else:
        h = hat_from[2] if len(hat_from) > 2 else downdated_hat(*hat_from[:2])
        n_unknowns = hat_from[0].n_unknowns
        ba.stats = None
    e = ba.whitened_residuals()
    n_rows = len(e)
    if len(h) != n_rows:
        raise ValueError(f"collect_result: {len(h)} redundancy numbers for {n_rows} residual rows")
    sigma0, redundancy_total = sigma0_of(e, n_unknowns)  # control or minimal datum: full rank
    w, r = w_tests(e, h)
    M = len(ba.obs_blocks)
    sig = data.observations.sigma[ba.obs_index]
    res_px = e[: 2 * M].reshape(M, 2) * sig[:, None]

    pose_params = {iid: np.array(ba.pose_block(iid)) for iid in ba.image_ids}
    points = {pid: np.array(ba.point_block(pid)) for pid in ba.point_ids}
    pose_tcov = point_tcov = None
    if datum == "inner":
        pstats = stats if stats.eliminated == "points" else block_stats(ba, "points", label=labeller(data))
        pose_params, points, pose_tcov, point_tcov = to_inner_constraints(
            pstats, ba.point_ids, ba.datum_point, pose_params, points, start_xyz or {}
        )
    eops, Rs = eops_of_pose_params(np.array([pose_params[iid] for iid in ba.image_ids]).reshape(-1, 7))
    eop = {iid: eops[k] for k, iid in enumerate(ba.image_ids)}
    cfw = {iid: Rigid3(Rs[k], pose_params[iid][4:]) for k, iid in enumerate(ba.image_ids)}
    cameras = {cid: copy_camera(ba.reconstruction.cameras[cid]) for cid in ba.camera_ids}
    pmap = data.point_map()
    ctrl_res = np.array([points[p] - pmap[p].xyz for p in ba.control_ids]).reshape(-1, 3)
    res = AdjustmentResult(
        sigma0=sigma0,
        redundancy_total=float(redundancy_total),
        n_obs_rows=n_rows,
        n_unknowns=n_unknowns,
        iterations=summary.num_successful_steps + summary.num_unsuccessful_steps,
        time_s=time_s,
        final_cost=summary.final_cost,
        termination=str(summary.termination_type),
        eop=eop,
        eop_cov={},
        cam_from_world=cfw,
        cameras=cameras,
        camera_cov={},
        points=points,
        point_cov={},
        obs_index=ba.obs_index.copy(),
        residuals_px=res_px,
        w=w[: 2 * M].reshape(M, 2),
        redundancy=r[: 2 * M].reshape(M, 2),
        control_ids=list(ba.control_ids),
        control_residuals=ctrl_res,
        control_w=w[2 * M :].reshape(-1, 3),
        fixed_image_ids=set() if datum == "inner" else set(ba.fixed_image_ids),
        datum=datum,
        single_ray=ba.single_ray.copy(),
        weak_image=ba.weak_image.copy(),
    )
    if covariances:
        _fill_covariances(res, ba, stats, pose_params, pose_tcov, point_tcov)
    return res


def add_covariances(res: AdjustmentResult, ba: BAProblem) -> AdjustmentResult:
    """Fill the covariances of a result collected with ``covariances=False`` (control or minimal datum)
    from the statistics kept on ``ba`` (the problem the result came from, not changed since)."""
    if res.eop_cov or ba.stats is None or res.datum == "inner":
        return res
    from threadpoolctl import threadpool_limits

    pose_params = {iid: np.array(ba.pose_block(iid)) for iid in ba.image_ids}
    with threadpool_limits(limits=1, user_api="blas"):
        _fill_covariances(res, ba, ba.stats, pose_params, None, None)
    return res


def _fill_covariances(res: AdjustmentResult, ba: BAProblem, stats: BlockStats, pose_params: dict,
                      pose_tcov: dict | None, point_tcov: dict | None) -> None:
    """EOP, camera and point covariances (scaled by σ0²) from the tangent-space statistics."""
    if pose_tcov is None:
        pose_tcov = {iid: c for iid in ba.image_ids if (c := stats.cov("pose", iid)) is not None}
    if point_tcov is None:
        point_tcov = {pid: _point_cov_xyz(ba, stats, pid) for pid in ba.point_ids}
    s2 = res.sigma0**2
    ids = [iid for iid in ba.image_ids if iid in pose_tcov]
    if ids:
        Je = eop_jacobians(np.array([pose_params[iid] for iid in ids]))
        C = s2 * Je @ np.array([pose_tcov[iid] for iid in ids]) @ np.swapaxes(Je, 1, 2)
        res.eop_cov.update(zip(ids, C, strict=True))
    res.eop_cov.update({iid: np.zeros((6, 6)) for iid in ba.image_ids if iid not in pose_tcov})
    for cid in ba.camera_ids:
        c = stats.cov("camera", cid)
        res.camera_cov[cid] = (ba.free_camera_idx[cid], s2 * c) if c is not None else ([], np.zeros((0, 0)))
    res.point_cov.update({pid: s2 * point_tcov[pid] for pid in ba.point_ids})


def adjust(
    data: FieldData,
    cam_from_world: dict[int, Rigid3],
    point_xyz: dict[int, np.ndarray],
    options: AdjustOptions | None = None,
    obs_mask: np.ndarray | None = None,
    covariances: bool = True,
) -> tuple[AdjustmentResult, BAProblem]:
    """Build, solve and evaluate one weighted adjustment from the given start values
    (``covariances=False``: see :func:`collect_result`)."""
    options = options or AdjustOptions()
    t0 = time.perf_counter()
    ba = build_problem(data, cam_from_world, point_xyz, options, obs_mask)
    summary = solve(ba, options)
    t1 = time.perf_counter()
    return collect_result(ba, summary, data, t1 - t0, options.datum, point_xyz, covariances), ba


def solve_only(
    data: FieldData,
    cam_from_world: dict[int, Rigid3],
    point_xyz: dict[int, np.ndarray],
    options: AdjustOptions | None = None,
) -> tuple[BAProblem, pyceres.SolverSummary, float]:
    """Build and solve without statistics (any datum, incl. ``"none"``); returns the seconds taken."""
    options = options or AdjustOptions()
    t0 = time.perf_counter()
    ba = build_problem(data, cam_from_world, point_xyz, options)
    summary = solve(ba, options)
    return ba, summary, time.perf_counter() - t0
