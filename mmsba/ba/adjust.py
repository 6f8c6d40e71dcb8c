"""Weighted bundle adjustment on Ceres through pycolmap and pyceres.

The Ceres problem is created by pycolmap (which gives the 7-number pose blocks their quaternion ×
Euclidean manifold), then every residual is ours and C++:

- image measurements: ``pycolmap.cost_functions.ReprojErrorCost(model, sigma² I, xy)`` (whitened, px/σ),
- control points: ``pyceres.factors.NormalPrior(xyz, diag(σ²))`` on the point block (mapping frame, m),
- camera intrinsics: per-group free/fixed through a ``pyceres.SubsetManifold`` on the camera block.

Pose tangent space (found by differentiation against Ceres' Jacobian): ``cam_from_world`` rotation
is updated as ``q ← [sin|δ| δ/|δ|, cos|δ|] ⊗ q``, i.e. a rotation vector of ``2δ`` left-multiplied
(camera frame), and the translation by ``t ← t + δt``.

Precision follows Australis: all covariances are σ0² (JᵀJ)⁻¹ of the whitened Jacobian, computed by a
Schur complement (points eliminated) so that it scales to tens of thousands of observations.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pyceres
import pycolmap
import pycolmap.cost_functions  # noqa: F401  (loads the C++ cost functions)
import scipy.sparse as sp

from mmsba.ba.problem import ROLE_CHECK, ROLE_CONTROL, FieldData, copy_camera
from mmsba.geometry.rigid import Rigid3, eop_from_world_from_cam

# Parameter-group indices per camera model (pycolmap parameter order).
_GROUPS: dict[str, dict[str, list[int]]] = {
    "SIMPLE_PINHOLE": {"focal": [0], "principal_point": [1, 2], "radial": [], "decentering": []},
    "PINHOLE": {"focal": [0, 1], "principal_point": [2, 3], "radial": [], "decentering": []},
    "SIMPLE_RADIAL": {"focal": [0], "principal_point": [1, 2], "radial": [3], "decentering": []},
    "RADIAL": {"focal": [0], "principal_point": [1, 2], "radial": [3, 4], "decentering": []},
    "OPENCV": {"focal": [0, 1], "principal_point": [2, 3], "radial": [4, 5], "decentering": [6, 7]},
    # k4..k6 (indices 9-11) are never estimated: they stay at their value (normally 0).
    "FULL_OPENCV": {"focal": [0, 1], "principal_point": [2, 3], "radial": [4, 5, 8], "decentering": [6, 7]},
}


@dataclass
class IntrinsicsGroups:
    """Which self-calibration groups of a camera are free (True) or held at their value."""

    focal: bool = True
    principal_point: bool = True
    radial: bool = True
    decentering: bool = True

    @staticmethod
    def fixed() -> IntrinsicsGroups:
        return IntrinsicsGroups(False, False, False, False)

    def free_indices(self, model_name: str) -> list[int]:
        """Indices into the camera's params that are estimated."""
        if model_name not in _GROUPS:
            raise ValueError(f"self-calibration groups not defined for camera model {model_name}")
        g = _GROUPS[model_name]
        idx: list[int] = []
        for name in ("focal", "principal_point", "radial", "decentering"):
            if getattr(self, name):
                idx += g[name]
        return sorted(idx)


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
    tolerance: float | None = 1e-10  # function/gradient/parameter tolerance; None: pycolmap's defaults
    num_threads: int | None = 1  # None: pycolmap's choice
    progress: Callable[[str], None] | None = None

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

    def pose_block(self, image_id: int) -> np.ndarray:
        return self.reconstruction.frames[image_id].rig_from_world.params

    def point_block(self, point_id: int) -> np.ndarray:
        return self.reconstruction.points3D[point_id].xyz

    def camera_block(self, camera_id: int) -> np.ndarray:
        return self.reconstruction.cameras[camera_id].params

    def residual_blocks(self) -> list:
        return self.obs_blocks + self.control_blocks

    def whitened_residuals(self) -> np.ndarray:
        """Whitened residuals (unit-less), reprojection rows first (2 each) then control (3 each)."""
        return np.asarray(self.problem.evaluate_residuals(self.residual_blocks()), dtype=float)

    def cam_from_world(self, image_id: int) -> Rigid3:
        return Rigid3.from_pycolmap(self.reconstruction.frames[image_id].rig_from_world)


def build_problem(
    data: FieldData,
    cam_from_world: dict[int, Rigid3],
    point_xyz: dict[int, np.ndarray],
    options: AdjustOptions,
    obs_mask: np.ndarray | None = None,
) -> BAProblem:
    """Build the weighted problem for the images in ``cam_from_world`` and points in ``point_xyz``.

    Observations of check points, of images or points without start values and those masked out
    (``obs_mask`` False) are left out. Start values: cam_from_world, points in the mapping frame (m).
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

    # Per image: its measurements (in obs_index order) and one dummy keypoint at the end.
    per_image: dict[int, list[int]] = {i: [] for i in image_ids}
    for k in obs_index:
        per_image[int(obs.image_id[k])].append(int(k))
    local_idx = np.full(len(obs), -1, dtype=np.int64)
    for iid in image_ids:
        ks = per_image[iid]
        local_idx[ks] = np.arange(len(ks))
        kp = np.vstack([obs.xy[ks], [[1.0, 1.0]]])
        img = pycolmap.Image(name=imap[iid].name or str(iid), keypoints=kp, camera_id=imap[iid].camera_id, image_id=iid)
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
    # A dummy point seen once by every image makes pycolmap give each pose block its manifold.
    track = pycolmap.Track()
    for iid in image_ids:
        track.add_element(iid, len(per_image[iid]))
    dummy = rec.add_point3D(np.zeros(3), track)

    ba_options = pycolmap.BundleAdjustmentOptions()
    ba_options.refine_focal_length = False
    ba_options.refine_principal_point = False
    ba_options.refine_extra_params = False
    ba_options.print_summary = False
    config = pycolmap.BundleAdjustmentConfig()
    for iid in image_ids:
        config.add_image(iid)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(ba_options, config, rec)
    problem = adjuster.problem
    problem.remove_parameter_block(rec.points3D[dummy].xyz)
    rec.delete_point3D(dummy)

    pt_view = {pid: rec.points3D[pid].xyz for pid in point_ids}
    pose_view = {iid: rec.frames[iid].rig_from_world.params for iid in image_ids}
    cam_of = {iid: rec.cameras[imap[iid].camera_id] for iid in image_ids}
    cam_view = {iid: c.params for iid, c in cam_of.items()}
    model_of = {iid: c.model for iid, c in cam_of.items()}
    eye2 = np.eye(2)
    reproj = pycolmap.cost_functions.ReprojErrorCost
    add = problem.add_residual_block
    obs_blocks = []
    for k, iid, pid, xy, s in zip(
        obs_index.tolist(),
        obs.image_id[obs_index].tolist(),
        obs.point_id[obs_index].tolist(),
        obs.xy[obs_index],
        obs.sigma[obs_index].tolist(),
        strict=True,
    ):
        rec.add_observation(pid, pycolmap.TrackElement(iid, int(local_idx[k])))
        cost = reproj(model_of[iid], xy) if s == 1.0 else reproj(model_of[iid], eye2 * (s * s), xy)
        obs_blocks.append(add(cost, None, [pt_view[pid], pose_view[iid], cam_view[iid]]))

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
        cov = np.diag(np.maximum(sig, 1e-9) ** 2)
        control_blocks.append(
            problem.add_residual_block(
                pyceres.factors.NormalPrior(np.asarray(spec.xyz, dtype=float), cov),
                None,
                [rec.points3D[pid].xyz],
            )
        )
        control_ids.append(pid)

    free_camera_idx: dict[int, list[int]] = {}
    for cid in camera_ids:
        cam = rec.cameras[cid]
        free = options.groups(cid).free_indices(cam.model_name)
        free_camera_idx[cid] = free
        if free:
            n = len(cam.params)
            problem.set_parameter_block_variable(cam.params)
            const = sorted(set(range(n)) - set(free))
            if const:
                problem.set_manifold(cam.params, pyceres.SubsetManifold(n, const))

    result = BAProblem(
        rec,
        problem,
        config,
        ba_options,
        adjuster,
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
        _minimal_datum(result)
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
    Only the Ceres problem and the bookkeeping change: the pycolmap reconstruction's tracks keep the removed
    observations (nothing reads them after the build)."""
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


def _minimal_datum(ba: BAProblem) -> None:
    """Fix the first image's pose (6 dof) and one coordinate of the farthest point (scale)."""
    iid = ba.image_ids[0]
    ba.problem.set_parameter_block_constant(ba.pose_block(iid))
    ba.fixed_image_ids.add(iid)
    centre = ba.cam_from_world(iid).inverse().t
    xyz = np.array([ba.point_block(p) for p in ba.point_ids])
    far = int(np.argmax(np.linalg.norm(xyz - centre, axis=1)))
    axis = int(np.argmax(np.abs(xyz[far] - centre)))
    pid = ba.point_ids[far]
    ba.problem.set_manifold(ba.point_block(pid), pyceres.SubsetManifold(3, [axis]))
    ba.datum_point = (pid, axis)


def solve(ba: BAProblem, options: AdjustOptions) -> pyceres.SolverSummary:
    """Run Ceres (Levenberg–Marquardt, pycolmap's choice of linear solver) to convergence."""
    so = ba_solver_options(ba, options)
    summary = pyceres.SolverSummary()
    pyceres.solve(so, ba.problem, summary)
    return summary


def ba_solver_options(ba: BAProblem, options: AdjustOptions) -> pyceres.SolverOptions:
    so = ba.ba_options.ceres.create_solver_options(ba.config, ba.problem)
    so.max_num_iterations = options.max_iterations
    if options.tolerance is not None:
        so.function_tolerance = options.tolerance
        so.gradient_tolerance = options.tolerance
        so.parameter_tolerance = options.tolerance
    if options.num_threads is not None:
        so.num_threads = options.num_threads
    so.minimizer_progress_to_stdout = False
    return so


# ---------------------------------------------------------------------------------------------
# Normal-equation statistics by Schur complement


@dataclass
class NormalStats:
    """Inverse normal matrix pieces of the whitened problem (unit a-priori variance).

    Camera-side parameters (poses then free intrinsics) have the dense inverse ``Qcc``; each point p
    has ``Ainv[p]`` and ``Y[p] = A_p⁻¹ B_p``; its covariance is ``Ainv[p] + Y[p] Qcc Y[p]ᵀ``.
    ``h`` is the diagonal of the hat matrix J N⁻¹ Jᵀ per residual row (redundancy r = 1 − h).
    """

    Qcc: np.ndarray
    Ainv: np.ndarray
    Y: np.ndarray
    h: np.ndarray
    pose_cols: dict[int, slice]
    camera_cols: dict[int, slice]
    point_pad: dict[int, int]
    n_rows: int
    n_unknowns: int
    support: list[np.ndarray]  # per point: camera-side columns its Y row block can be non-zero in

    def point_cov(self, point_id: int) -> np.ndarray:
        p = self.point_pad[point_id]
        s = self.support[p]
        Ys = self.Y[p][:, s]
        return self.Ainv[p] + Ys @ self.Qcc[np.ix_(s, s)] @ Ys.T


def normal_stats(ba: BAProblem, chunk: int = 4096) -> NormalStats:
    """Hat-matrix diagonal and inverse normal matrix by eliminating the 3D points (Schur)."""
    prob = ba.problem
    pblocks = [ba.point_block(p) for p in ba.point_ids]
    cblocks, pose_cols, camera_cols = [], {}, {}
    off = 0
    for iid in ba.image_ids:
        if iid in ba.fixed_image_ids:
            continue
        cblocks.append(ba.pose_block(iid))
        pose_cols[iid] = slice(off, off + 6)
        off += 6
    for cid in ba.camera_ids:
        if ba.free_camera_idx[cid]:
            blk = ba.camera_block(cid)
            n = prob.parameter_block_tangent_size(blk)
            cblocks.append(blk)
            camera_cols[cid] = slice(off, off + n)
            off += n
    m = off
    p_sizes = [prob.parameter_block_tangent_size(b) if not prob.is_parameter_block_constant(b) else 0 for b in pblocks]
    var_p = [i for i, s in enumerate(p_sizes) if s > 0]
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks([pblocks[i] for i in var_p] + cblocks)
    eo.set_residual_blocks(ba.residual_blocks())
    crs = prob.evaluate_jacobian(eo)
    rows, cols, vals = crs.to_tuple()
    rows, cols, vals = np.asarray(rows), np.asarray(cols), np.asarray(vals)
    n_rows = crs.num_rows
    npts = len(ba.point_ids)
    # Point columns -> padded 3-per-point layout.
    pad_of_col = []
    for i in var_p:
        if p_sizes[i] == 3:
            pad_of_col += [3 * i, 3 * i + 1, 3 * i + 2]
        else:  # minimal-datum point: one axis held by a SubsetManifold
            axis = ba.datum_point[1] if ba.datum_point else 2
            pad_of_col += [3 * i + a for a in range(3) if a != axis]
    pad_of_col = np.asarray(pad_of_col, dtype=np.int64)
    npc = len(pad_of_col)
    is_p = cols < npc
    Jp = sp.csr_matrix((vals[is_p], (rows[is_p], pad_of_col[cols[is_p]])), shape=(n_rows, 3 * npts))
    Jc = sp.csr_matrix((vals[~is_p], (rows[~is_p], cols[~is_p] - npc)), shape=(n_rows, m))
    # Block-diagonal A (3x3 per point), padded unused axes get 1 on the diagonal.
    A = (Jp.T @ Jp).tocoo()
    keep = A.row // 3 == A.col // 3
    Ab = np.zeros((npts, 3, 3))
    np.add.at(Ab, (A.row[keep] // 3, A.row[keep] % 3, A.col[keep] % 3), A.data[keep])
    used = np.zeros(3 * npts, dtype=bool)
    used[pad_of_col] = True
    unused = np.flatnonzero(~used)
    Ab[unused // 3, unused % 3, unused % 3] = 1.0
    Ainv = np.linalg.inv(Ab)
    Ainv[unused // 3, unused % 3, :] = 0.0  # held coordinates (constant points, minimal datum): zero variance
    Ainv[unused // 3, :, unused % 3] = 0.0
    B = np.asarray((Jp.T @ Jc).todense()).reshape(npts, 3, m)
    B[unused // 3, unused % 3, :] = 0.0
    Y = np.einsum("pij,pjm->pim", Ainv, B)
    C = np.asarray((Jc.T @ Jc).todense())
    S = C - B.reshape(-1, m).T @ Y.reshape(-1, m)
    S = 0.5 * (S + S.T)
    Qcc = np.linalg.inv(S) if m else np.zeros((0, 0))
    # Hat diagonal per row: Jp A⁻¹ Jpᵀ + g Qcc gᵀ with g = Jp Y − Jc.
    row_pt = np.full(n_rows, -1, dtype=np.int64)
    Jp_coo = Jp.tocoo()
    row_pt[Jp_coo.row] = Jp_coo.col // 3
    Jp3 = np.zeros((n_rows, 3))
    Jp3[Jp_coo.row, Jp_coo.col % 3] = Jp_coo.data
    h = np.einsum("ri,rij,rj->r", Jp3, Ainv[np.maximum(row_pt, 0)], Jp3)
    # Per point only the camera-side columns it touches (its images and their cameras) are non-zero
    # in g: work on that support, so the cost is Σ_p rows_p·|supp_p|² instead of rows·m².
    Jc_csr = Jc.tocsr()
    order = np.argsort(row_pt, kind="stable")
    bounds = np.searchsorted(row_pt[order], np.arange(-1, npts + 1))
    free_rows = order[bounds[0] : bounds[1]]  # rows that touch no variable point
    for s0 in range(0, len(free_rows), chunk):
        rr = free_rows[s0 : s0 + chunk]
        g = Jc_csr[rr].toarray()
        h[rr] += np.sum((g @ Qcc) * g, axis=1)
    support: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * npts
    for p in range(npts):
        rr = order[bounds[p + 1] : bounds[p + 2]]
        if len(rr) == 0:
            continue
        Jr = Jc_csr[rr]
        supp = np.union1d(np.flatnonzero(np.any(B[p] != 0, axis=0)), np.unique(Jr.indices))
        support[p] = supp
        g = Jp3[rr] @ Y[p][:, supp] - Jr[:, supp].toarray()
        h[rr] += np.sum((g @ Qcc[np.ix_(supp, supp)]) * g, axis=1)
    n_unknowns = npc + m
    return NormalStats(
        Qcc,
        Ainv,
        Y,
        h,
        pose_cols,
        camera_cols,
        {pid: i for i, pid in enumerate(ba.point_ids)},
        n_rows,
        n_unknowns,
        support,
    )


@dataclass
class BlockStats:
    """Hat-matrix diagonal and covariance blocks (tangent space, unit a-priori variance) from a Schur
    complement that eliminates either the points or the poses (each residual row touches at most
    one block of the eliminated kind), whichever leaves the smaller reduced system.

    An eliminated block e has the covariance ``Ainv[e] + P[e]`` with ``P[e] = Y_e Qkk Y_eᵀ``
    (``Y_e = A_e⁻¹ B_e``); kept blocks are slices of ``Qkk``."""

    h: np.ndarray
    n_unknowns: int
    eliminated: str
    Qkk: np.ndarray
    kept: dict[tuple[str, int], slice]
    elim: dict[tuple[str, int], int]
    elim_size: dict[tuple[str, int], int]
    Ainv: np.ndarray
    P: np.ndarray

    def cov(self, kind: str, key: int) -> np.ndarray | None:
        """Covariance of block (kind in point/pose/camera, id); None for blocks held constant."""
        if (kind, key) in self.kept:
            sl = self.kept[(kind, key)]
            return self.Qkk[sl, sl]
        if (kind, key) in self.elim:
            e = self.elim[(kind, key)]
            n = self.elim_size[(kind, key)]
            return (self.Ainv[e] + self.P[e])[:n, :n]
        return None


def block_stats(ba: BAProblem, eliminate: str = "auto", chunk: int = 4096,
                label: Callable[[str, int], str] | None = None) -> BlockStats:
    """Like :func:`normal_stats` but eliminating points or poses ("auto": the cheaper).

    Singular or numerically singular normal equations are refused
    (:class:`mmsba.ba.degenerate.DegenerateAdjustmentError`), naming the blocks by ``label(kind, id)``."""
    from mmsba.ba.degenerate import check_blocks, conditioned_inverse

    label = label or (lambda kind, key: f"{kind} {key}")
    prob = ba.problem
    blocks: list[tuple[str, int, np.ndarray]] = []
    for pid in ba.point_ids:
        b = ba.point_block(pid)
        if not prob.is_parameter_block_constant(b):
            blocks.append(("point", pid, b))
    for iid in ba.image_ids:
        if iid not in ba.fixed_image_ids:
            blocks.append(("pose", iid, ba.pose_block(iid)))
    for cid in ba.camera_ids:
        if ba.free_camera_idx[cid]:
            blocks.append(("camera", cid, ba.camera_block(cid)))
    sizes = [prob.parameter_block_tangent_size(b) for _, _, b in blocks]
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    n_cols = int(starts[-1])
    dim_pts = sum(s for (k, _, _), s in zip(blocks, sizes, strict=True) if k == "point")
    dim_pose = sum(s for (k, _, _), s in zip(blocks, sizes, strict=True) if k == "pose")
    if eliminate == "auto":
        eliminate = "points" if n_cols - dim_pts <= n_cols - dim_pose else "poses"
    ekind = "point" if eliminate == "points" else "pose"
    kmax = 3 if ekind == "point" else 6
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks([b for _, _, b in blocks])
    eo.set_residual_blocks(ba.residual_blocks())
    crs = prob.evaluate_jacobian(eo)
    rows, cols, vals = (np.asarray(x) for x in crs.to_tuple())
    n_rows = crs.num_rows
    col_block = np.repeat(np.arange(len(blocks)), sizes)
    col_off = np.arange(n_cols) - starts[col_block]
    is_e_block = np.array([k == ekind for k, _, _ in blocks], dtype=bool)
    e_index = np.cumsum(is_e_block) - 1  # block -> eliminated index
    kept_cols = np.flatnonzero(~is_e_block[col_block])
    k_of_col = np.full(n_cols, -1, dtype=np.int64)
    k_of_col[kept_cols] = np.arange(len(kept_cols))
    nK = len(kept_cols)
    nE = int(is_e_block.sum())
    in_e = is_e_block[col_block[cols]]
    # Eliminated part: per row its block and (padded) values.
    row_e = np.full(n_rows, -1, dtype=np.int64)
    row_e[rows[in_e]] = e_index[col_block[cols[in_e]]]
    JE = np.zeros((n_rows, kmax))
    JE[rows[in_e], col_off[cols[in_e]]] = vals[in_e]
    JK = sp.csr_matrix((vals[~in_e], (rows[~in_e], k_of_col[cols[~in_e]])), shape=(n_rows, nK))
    has_e = row_e >= 0
    A = np.zeros((nE, kmax, kmax))
    np.add.at(A, row_e[has_e], JE[has_e, :, None] * JE[has_e, None, :])
    e_sizes = np.array([s for (k, _, _), s in zip(blocks, sizes, strict=True) if k == ekind], dtype=np.int64)
    pad = np.arange(kmax)[None, :] >= e_sizes[:, None]  # (nE, kmax) padded axes
    A[pad, :] = 0.0
    A[:, :, :][np.broadcast_to(pad[:, :, None], A.shape) & np.broadcast_to(pad[:, None, :], A.shape)] = 0.0
    ii, jj = np.nonzero(pad)
    A[ii, jj, jj] = 1.0
    check_blocks(A, [label(k, key) for k, key, _ in blocks if k == ekind], "field adjustment")
    Ainv = np.linalg.inv(A) if nE else A
    Ainv[ii, jj, :] = 0.0
    Ainv[ii, :, jj] = 0.0
    JEbig = sp.csr_matrix(
        (
            JE[has_e].ravel(),
            (np.repeat(np.flatnonzero(has_e), kmax), (row_e[has_e][:, None] * kmax + np.arange(kmax)).ravel()),
        ),
        shape=(n_rows, nE * kmax),
    )
    B = np.asarray((JEbig.T @ JK).todense()).reshape(nE, kmax, nK)
    Y = np.einsum("eij,ejm->eim", Ainv, B)
    S = np.asarray((JK.T @ JK).todense()) - B.reshape(-1, nK).T @ Y.reshape(-1, nK)
    S = 0.5 * (S + S.T)
    col_labels = [_component(ba, blocks[col_block[j]][0], blocks[col_block[j]][1], int(col_off[j]), label)
                  for j in kept_cols]
    Qkk = conditioned_inverse(S, col_labels, "field adjustment")
    # Hat diagonal per row r (eliminated block e): J_E A⁻¹ J_Eᵀ + g Qkk gᵀ with g = J_E Y_e − J_K, expanded as
    # J_E P_e J_Eᵀ − 2 J_E Z_e J_Kᵀ + J_K Qkk J_Kᵀ (Z_e = Y_e Qkk): one BLAS product for Z, then per row only
    # the few non-zeros of J_E (≤ 6) and J_K (its point or pose and its camera).
    Z = (Y.reshape(-1, nK) @ Qkk).reshape(nE, kmax, nK)
    P = np.einsum("eim,ejm->eij", Z, Y)
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    e_of = np.maximum(row_e, 0)
    h = np.einsum("ri,rij,rj->r", JE, Ainv[e_of] + P[e_of], JE)
    JK.sort_indices()
    row_of_nz = np.repeat(np.arange(n_rows), np.diff(JK.indptr))
    t2 = np.einsum("ni,ni->n", JE[row_of_nz], Z[e_of[row_of_nz], :, JK.indices])
    h -= 2.0 * np.bincount(row_of_nz, weights=JK.data * t2, minlength=n_rows)
    h += _row_quadratic_forms(JK, Qkk, chunk)
    kept, elim, elim_size = {}, {}, {}
    for b, ((kind, key, _), size) in enumerate(zip(blocks, sizes, strict=True)):
        if is_e_block[b]:
            elim[(kind, key)] = int(e_index[b])
            elim_size[(kind, key)] = size
        else:
            k0 = int(k_of_col[starts[b]])
            kept[(kind, key)] = slice(k0, k0 + size)
    return BlockStats(h, n_cols, eliminate, Qkk, kept, elim, elim_size, Ainv, P)


def _row_quadratic_forms(J: sp.csr_matrix, Q: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """diag(J Q Jᵀ) of a sparse J with few non-zeros per row (rows padded to the largest count)."""
    n = J.shape[0]
    out = np.zeros(n)
    nnz = np.diff(J.indptr)
    L = int(nnz.max()) if n else 0
    if L == 0:
        return out
    pos = np.arange(J.nnz) - np.repeat(J.indptr[:-1], nnz)  # position of each non-zero within its row
    rows = np.repeat(np.arange(n), nnz)
    C = np.zeros((n, L), dtype=np.int64)
    V = np.zeros((n, L))
    C[rows, pos] = J.indices
    V[rows, pos] = J.data
    for s0 in range(0, n, chunk):
        c, v = C[s0 : s0 + chunk], V[s0 : s0 + chunk]
        out[s0 : s0 + chunk] = np.einsum("ra,rab,rb->r", v, Q[c[:, :, None], c[:, None, :]], v)
    return out


# ---------------------------------------------------------------------------------------------
# Conversions of covariances to the reported quantities


def _quat_left_plus(q: np.ndarray, d: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(d)
    dq = np.r_[np.sinc(n / np.pi) * d, np.cos(n)]  # [sin|d| d/|d|, cos|d|]
    ax, ay, az, aw = dq
    bx, by, bz, bw = q
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion [qx, qy, qz, qw] (normalised first)."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def eop_of_pose_params(params: np.ndarray) -> np.ndarray:
    """Pose block [qx qy qz qw tx ty tz] of cam_from_world to EOP [X Y Z (m) omega phi kappa (rad)]."""
    R_cw = _quat_matrix(np.asarray(params[:4], dtype=float))
    c, opk = eop_from_world_from_cam(Rigid3(R_cw.T, -R_cw.T @ np.asarray(params[4:], dtype=float)))
    return np.r_[c, opk]


def eop_jacobian(params: np.ndarray) -> np.ndarray:
    """6×6 Jacobian of the EOP [X Y Z omega phi kappa] w.r.t. the pose block's Ceres tangent [δ, δt].

    With R = R_cam_from_world, t its translation and the tangent q ← exp(2δ) ⊗ q, t ← t + δt: the centre
    C = −Rᵀt moves by −2Rᵀ[t]× δ − Rᵀ δt; world_from_photo M = Rᵀ F (F = CAM_FROM_PHOTO) becomes
    M exp(−2Fδ), and a right rotation θ of M = Rx(ω) Ry(φ) Rz(κ) changes the angles by H⁻¹θ with
    H = [Rz(κ)ᵀ Ry(φ)ᵀ x̂, Rz(κ)ᵀ ŷ, ẑ] (singular at φ = ±90°, as the angles are)."""
    from mmsba.geometry.rotations import CAM_FROM_PHOTO, rot_y, rot_z, skew

    params = np.asarray(params, dtype=float)
    R = _quat_matrix(params[:4])
    _, phi, kappa = eop_of_pose_params(params)[3:]
    Rz_t = rot_z(kappa).T
    H = np.column_stack([Rz_t @ rot_y(phi).T[:, 0], Rz_t[:, 1], [0.0, 0.0, 1.0]])
    J = np.zeros((6, 6))
    J[:3, :3] = -2.0 * R.T @ skew(params[4:])
    J[:3, 3:] = -R.T
    J[3:, :3] = np.linalg.solve(H, -2.0 * CAM_FROM_PHOTO)
    return J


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


def _labeller(data: FieldData) -> Callable[[str, int], str]:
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
) -> AdjustmentResult:
    """σ0, covariances (scaled by σ0²), residuals and w-tests of a solved problem.

    For ``datum == "inner"`` the minimal-datum solution and its covariances are transformed to the
    inner constraints of the object points relative to their start values ``start_xyz``.
    ``covariances=False`` (not for the inner datum, whose solution needs them) leaves ``eop_cov``,
    ``camera_cov`` and ``point_cov`` empty (w-tests and redundancy numbers only, e.g. a snooping round that
    flags); :func:`add_covariances` fills them later from the statistics kept on ``ba``.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # mid-sized products: threads cost more than they give
        return _collect_result(ba, summary, data, time_s, datum, start_xyz, covariances or datum == "inner")


def _collect_result(ba, summary, data, time_s, datum, start_xyz, covariances) -> AdjustmentResult:
    stats = block_stats(ba, label=_labeller(data))
    ba.stats = stats
    e = ba.whitened_residuals()
    n_rows = len(e)
    redundancy_total = n_rows - stats.n_unknowns  # control or minimal datum: full rank
    sigma0 = float(np.sqrt(e @ e / redundancy_total)) if redundancy_total > 0 else float("nan")
    r = np.clip(1.0 - stats.h, 1e-12, None)
    w = e / np.sqrt(r)
    M = len(ba.obs_blocks)
    sig = data.observations.sigma[ba.obs_index]
    res_px = e[: 2 * M].reshape(M, 2) * sig[:, None]

    pose_params = {iid: np.array(ba.pose_block(iid)) for iid in ba.image_ids}
    points = {pid: np.array(ba.point_block(pid)) for pid in ba.point_ids}
    pose_tcov = point_tcov = None
    if datum == "inner":
        pose_tcov = {iid: c for iid in ba.image_ids if (c := stats.cov("pose", iid)) is not None}
        point_tcov = {pid: _point_cov_xyz(ba, stats, pid) for pid in ba.point_ids}
        pose_params, points, pose_tcov, point_tcov = _to_inner_constraints(
            ba, normal_stats(ba), pose_params, points, start_xyz or {}
        )
    eop, cfw = {}, {}
    for iid in ba.image_ids:
        params = pose_params[iid]
        eop[iid] = eop_of_pose_params(params)
        cfw[iid] = Rigid3.from_quat_xyzw(params[:4], params[4:])
    cameras = {cid: copy_camera(ba.reconstruction.cameras[cid]) for cid in ba.camera_ids}
    pmap = data.point_map()
    ctrl_res = np.array([points[p] - pmap[p].xyz for p in ba.control_ids]).reshape(-1, 3)
    res = AdjustmentResult(
        sigma0=sigma0,
        redundancy_total=float(redundancy_total),
        n_obs_rows=n_rows,
        n_unknowns=stats.n_unknowns,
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
    for iid in ba.image_ids:
        if iid in pose_tcov:
            Je = eop_jacobian(pose_params[iid])
            res.eop_cov[iid] = s2 * Je @ pose_tcov[iid] @ Je.T
        else:
            res.eop_cov[iid] = np.zeros((6, 6))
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


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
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


def _to_inner_constraints(ba: BAProblem, stats: NormalStats, pose_params: dict, points: dict, start: dict):
    """S-transformation of a minimal-datum solution to inner constraints over the object points.

    Covariances (tangent space, unit variance): Q' = S Q Sᵀ with S = I − E (EᵀWE)⁻¹ EᵀW, E the
    7 similarity directions (translation, rotation, scale) and W selecting the points. For a pose
    (cam_from_world R, t; tangent δ = half rotation vector, left) E = [[0, −R/2, 0], [−R, 0, t]]; for
    a point X, E = [I, −[X]×, X]. The coordinates are then moved by the similarity that fits the
    adjusted points to their start values (the linearised inner constraints).
    """
    from mmsba.geometry.rotations import skew

    pids = ba.point_ids
    npts = len(pids)
    # 1. Move the coordinates: the similarity fitting the adjusted points to their start values.
    Xa = np.array([points[p] for p in pids])
    X0 = np.array([start.get(p, points[p]) for p in pids])
    s, R, t = _umeyama(Xa, X0)
    pts = {p: s * R @ points[p] + t for p in pids}
    poses = {}
    for iid, p in pose_params.items():
        w = Rigid3.from_quat_xyzw(p[:4], p[4:]).inverse()  # world_from_cam
        c = Rigid3(R @ w.R, s * R @ w.t + t).inverse()
        poses[iid] = np.r_[c.quat_xyzw, c.t]
    # 2. The minimal-datum covariance in the moved frame: points dX' = sR dX, pose δt' = s δt.
    m = stats.Qcc.shape[0]
    dc = np.ones(m)
    for sl in stats.pose_cols.values():
        dc[sl.start + 3 : sl.stop] = s
    Qcc = stats.Qcc * np.outer(dc, dc)
    Ainv = s * s * np.einsum("ij,pjk,lk->pil", R, stats.Ainv, R)
    Y = s * np.einsum("ij,pjm->pim", R, stats.Y) / dc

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
        if iid in stats.pose_cols:
            sl = stats.pose_cols[iid]
            Q_b, U_b = Qcc[sl, sl], Uc[sl]
        else:  # the image held by the minimal datum
            Q_b, U_b = np.zeros((6, 6)), np.zeros((6, 7))
        pose_cov[iid] = transformed(E_b, Q_b, U_b)
    point_cov = {pid: transformed(Ep[k], qpp(k), QppE[k]) for k, pid in enumerate(pids)}
    return poses, pts, pose_cov, point_cov
