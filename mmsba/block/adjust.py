"""Full-block bundle adjustment with the navigation solution as a prior (issue 14), on the adjustment core.

Unknowns: the body (IMU) pose of every rig exposure (``rig_from_world`` of a pycolmap frame whose rig's
reference sensor is the IMU), every tie, control and check point, and the full navigation error state on
the knots of :mod:`mmsba.block.prior`. Held: lever arms and boresights (calibration.json, ``sensor_from_rig``)
and the intrinsics (cameras.json). Observations: every image measurement (pycolmap's C++
``RigReprojErrorCost``, whitened by its sigma), the control points' surveyed coordinates with their sigmas
(``NormalPrior``), and the trajectory through the smoother's error chain (exact, sparse: knot factors).
Check points enter as free points: their surveyed coordinates never do, and the adjusted coordinates
with their covariances are compared with them afterwards (Table 3 layout).

Blunders: a robust start (Cauchy loss on the tie and check measurements, scale ``robust_scale`` sigmas),
then the least-squares solution and Baarda data snooping with the field BA's rule
(:func:`mmsba.ba.snooping.select_blunders`: per round the largest w of both its point and its image),
w from the core's redundancy numbers (:func:`mmsba.adjust.stats.block_stats`, points eliminated).

Covariances are at the a-priori variance factor (every input states its sigma); σ0 is reported beside.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pyceres
import pycolmap

from mmsba.adjust import residuals
from mmsba.adjust.blocks import IntrinsicsGroups, hold_camera_params, image_with_spare_keypoint, pose_problem
from mmsba.adjust.degenerate import DegenerateAdjustmentError
from mmsba.adjust.solve import WARM_TRUST_REGION_RADIUS, SolveOptions, solve
from mmsba.adjust.stats import block_stats, w_tests
from mmsba.adjust.stats import sigma0 as sigma0_of
from mmsba.adjust.tangent import calibration_tangent_jacobian
from mmsba.ba.snooping import critical_value, select_blunders
from mmsba.block.calibration_prior import CalibrationPriorCost, tangent_covariance
from mmsba.block.prior import ChainFactorCost, KnotChain, knot_chain
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import ENU_FROM_NED, exp_so3, log_so3
from mmsba.georef.poses import _parameter_transform, _time_jacobian
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.cameras import CameraModel
from mmsba.io.project import Project
from mmsba.trajectory import Trajectory


@dataclass
class BlockOptions:
    #: seconds between knots of the chain prior (cost only: the prior is exact for any spacing)
    knot_spacing_s: float = 20.0
    #: Cauchy loss scale (in sigmas) of the robust start on tie and check measurements; 0: no robust start
    robust_scale: float = 3.0
    #: false-alarm rate of the w-test (two-sided)
    alpha: float = 0.001
    max_rounds: int = 30
    max_iterations: int = 100
    #: points with fewer rays than this are left out (counted)
    min_rays: int = 2
    #: tie and check points whose rays (from the navigation poses) meet at less than this angle are left out
    #: (counted): rays from one place (the cart standing) do not determine a depth
    min_parallax_deg: float = 2.0
    #: a tie or check point's rays more than this apart in time (s) belong to different passes (a loop driven
    #: again, a street driven back): the point starts from its best pass alone, and the other passes' rays
    #: (loop closures, metres apart in the navigation poses of an outage) join after the first solution
    pass_gap_s: float = 20.0
    #: intrinsics to refine (names of the pycolmap model's parameters or groups, as `mmsba field-ba`):
    #: empty holds cameras.json
    refine_intrinsics: tuple[str, ...] = ()
    #: refine the lever arms and boresights with calibration.json (its covariances, and cross covariances
    #: between cameras) as their prior, so that its uncertainty reaches every result; False holds them (their
    #: uncertainty then reaches nothing: the stated sigmas are too small by the calibration's share)
    refine_calibration: bool = False
    #: False: the solution alone (robust start and least squares), no covariances, no data snooping (NaN
    #: covariances, rounds 0): for blocks whose dense pose covariance (6 × images unknowns) would not fit
    statistics: bool = True
    #: up to this many images the normal equations are solved by sparse Cholesky of the Schur complement
    #: (SPARSE_SCHUR), beyond by conjugate gradients (ITERATIVE_SCHUR). pycolmap's 1000 suits compact
    #: blocks; a street's Schur complement is banded, and conjugate gradients along it slow down with its
    #: length (3000 simulated street images: 89 s iterative)
    direct_solver_max_images: int = 100_000


@dataclass
class BlockResult:
    """Adjusted body poses (exposure times, world_from_body), their 6×6 covariances over the tangent
    [δp, ε] of :func:`body_pose_covariances`, points, check points, flagged measurements, counts."""

    times: np.ndarray
    world_from_body: list[Rigid3]
    point_ids: list[str]
    point_xyz: np.ndarray
    point_cov: np.ndarray
    point_role: list[str]
    sigma0: float
    redundancy: int
    rounds: int
    flagged: list[dict] = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    knot_times: np.ndarray | None = None
    #: state of the problem after the last round, for the trajectory correction (mmsba.block.correction)
    state: dict = field(default_factory=dict)

    def joint_point_covariance(self, ids: list[str]) -> np.ndarray:
        """Joint covariance (3n × 3n, m², a-priori variance factor) of adjusted points ``ids``: the
        correlations through the poses and knots they share, which the per-point 3 × 3 blocks leave out."""
        stats, blk = self.state["stats"], self.state["point_block"]
        return stats.joint_eliminated([("point", blk[p]) for p in ids])


def start_poses(project: Project, calibration: SystemCalibration, cameras: dict[str, CameraModel],
                times: np.ndarray, nav_pose) -> tuple[list[Rigid3], int]:
    """Start values of the exposures' body poses: the navigation poses corrected by the offsets (position,
    and attitude as a rotation vector) of the exposures that ``mmsba resect`` resects on control points,
    interpolated linearly in time between them (held beyond the first and last). In a long GNSS outage the
    navigation poses are metres off, and control points seen from there do not reproject into the images at
    all. Returns the poses and the number of resected exposures."""
    from mmsba.resection.run import ResectOptions, resect_project

    res = resect_project(project, calibration, cameras, ResectOptions())
    K = len(times)
    start = [nav_pose.rigid(k) for k in range(K)]
    if not res.poses:
        return start, 0
    rt = np.array([pe.time for pe in res.poses])
    order = np.argsort(rt)
    rt = rt[order]
    nav_at = project_trajectory_poses(project, rt)
    dp = np.array([res.poses[j].world_from_body.t for j in order]) - nav_at.position
    da = np.array([log_so3(res.poses[j].world_from_body.R @ nav_at.world_from_body[i].T)
                   for i, j in enumerate(order)])
    t = times + calibration.time_offset_s
    dpi = np.column_stack([np.interp(t, rt, dp[:, c]) for c in range(3)])
    dai = np.column_stack([np.interp(t, rt, da[:, c]) for c in range(3)])
    out = [Rigid3(exp_so3(dai[k]) @ nav_pose.world_from_body[k], nav_pose.position[k] + dpi[k]) for k in range(K)]
    return out, len(rt)


def control_pass_offsets(project: Project, cameras: dict[str, CameraModel], start: list[Rigid3],
                         body_from_cam: dict[str, Rigid3], times: np.ndarray, exp_of_image: list[int],
                         gap_s: float, min_parallax_deg: float) -> tuple[list[list[int]], np.ndarray]:
    """Position offsets of the start poses from the control points: each pass of a control point (its rays
    closer than ``gap_s`` apart in time) with rays from two exposures meeting at ``min_parallax_deg`` or
    more is triangulated from the start poses, and surveyed − triangulated is the offset at the pass's mean
    time (the poses' position error there, to first order). For control too sparse for resection (single
    points at corners); where exposures were resected the offsets are small. Returns (per pass the
    exposures of its rays, in time order; offsets (n, 3) m)."""
    obs, cp, images = project.observations, project.control_points, project.images
    ctrl = {p: j for j, (p, r) in enumerate(zip(cp.ids, cp.role, strict=True)) if r == "control"}
    img_index = {im: n for n, im in enumerate(images.ids)}
    rows_of: dict[str, list[int]] = {}
    for i, p in enumerate(obs.point_ids):
        if p in ctrl:
            rows_of.setdefault(p, []).append(i)
    out_t, out_d = [], []
    for p, rows in rows_of.items():
        rows = np.asarray(rows)
        n = np.array([img_index[obs.image_ids[i]] for i in rows])
        k = np.array(exp_of_image)[n]
        order = np.argsort(times[k], kind="stable")
        for part in np.split(order, np.flatnonzero(np.diff(times[k][order]) > gap_s) + 1):
            if len(set(k[part])) < 2:
                continue
            cs, ds = [], []
            for i, nn, kk in zip(rows[part], n[part], k[part], strict=True):
                W = start[kk] * body_from_cam[images.camera_ids[nn]]
                d = W.R @ cameras[images.camera_ids[nn]].unproject(obs.xy[i][None])[0]
                cs.append(W.t)
                ds.append(d / np.linalg.norm(d))
            cs, ds = np.array(cs), np.array(ds)
            if _parallax_deg(ds) < min_parallax_deg:
                continue
            X = _triangulate(cs, ds)
            if np.any(np.einsum("ij,ij->i", X - cs, ds) <= 0):
                continue
            out_t.append(sorted(set(int(x) for x in k[part])))
            out_d.append(cp.xyz[ctrl[p]] - X)
    o = np.argsort([times[ks[0]] for ks in out_t])
    return [out_t[j] for j in o], np.asarray(out_d).reshape(-1, 3)[o]


#: start values: σ (m) of a control pass's position offset, as a prior on the exposures of the pass
START_OFFSET_SIGMA_M = 0.5
#: start values: most rounds of (control passes triangulated → chain start poses)
START_ITERATIONS = 6


def _chain_start(pp, pose_blocks: list, start: list[Rigid3], passes: list[list[int]],
                 d_off: np.ndarray) -> list[Rigid3]:
    """Start poses that follow the control passes' position offsets (:func:`control_pass_offsets`) through
    the trajectory's own error chain: the chain factors (already in ``pp.problem``) and a position prior per
    pass on each exposure that sees it (σ :data:`START_OFFSET_SIGMA_M`: over a pass of seconds the
    navigation's error hardly changes), solved over the poses and knots alone
    (a linear problem), the priors then removed. Between passes the navigation error follows its error
    dynamics, not a line: in a 10-minute outage it swings by metres between corners a minute apart."""
    problem = pp.problem
    tmp = []
    for ks, d in zip(passes, d_off, strict=True):
        for k in ks:
            cost = pycolmap.cost_functions.AbsolutePosePositionPriorCost(np.eye(3) * START_OFFSET_SIGMA_M**2,
                                                                         start[k].t + d)
            tmp.append(problem.add_residual_block(cost, None, [pose_blocks[k]]))
    solve(pp, SolveOptions(max_iterations=200, num_threads=1))
    for b in tmp:
        problem.remove_residual_block(b)
    return [_body_from_world(b, None).inverse() for b in pose_blocks]


def project_trajectory_poses(project: Project, times: np.ndarray):
    """The project trajectory's poses at ``times``."""
    return Trajectory(project.trajectory, project.field.frame).interpolate(times)


def _best_pass(rows: np.ndarray, row_time: np.ndarray, gap_s: float) -> np.ndarray:
    """The rows of the pass with the most rays (rays closer than ``gap_s`` in time chain into one pass)."""
    t = row_time[rows]
    order = np.argsort(t, kind="stable")
    cut = np.flatnonzero(np.diff(t[order]) > gap_s) + 1
    passes = np.split(rows[order], cut)
    return max(passes, key=len)


def _parallax_deg(dirs: np.ndarray) -> float:
    """Largest angle between two of the unit directions (deg)."""
    c = np.clip(dirs @ dirs.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


def _triangulate(centres: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to rays (centres, unit directions)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(centres, dirs, strict=True):
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    return np.linalg.solve(A, b)


def _variance_components(e: np.ndarray, h: np.ndarray, meas_roles: list[str], n_control: int,
                         priors: list[tuple[str, int]]) -> dict:
    """σ0 of each observation group, √(Σ e² / Σ r) over its whitened residuals e and redundancy numbers
    r = 1 − h (Förstner's estimate at the a-priori weights): tie / control / check image measurements, the
    control survey, and the prior. A group's value far from 1 says which input sigma is wrong."""
    r = np.clip(1.0 - np.asarray(h, float), 0.0, None)
    e = np.asarray(e, float)
    nm = 2 * len(meas_roles)
    groups = {f"{role} image measurements": np.repeat(np.array(meas_roles) == role, 2)
              for role in ("tie", "control", "check")}
    out = {}
    for name, m in groups.items():
        sel = np.zeros(len(e), bool)
        sel[:nm] = m
        if sel.any():
            out[name] = {"rows": int(sel.sum()), "redundancy": float(r[sel].sum()),
                         "sigma0": float(np.sqrt(np.sum(e[sel] ** 2) / max(r[sel].sum(), 1e-12)))}
    lo = nm
    for name, rows in [("control survey", 3 * n_control), *priors]:  # after the measurements, in row order
        hi = lo + rows
        if hi > lo:
            out[name] = {"rows": hi - lo, "redundancy": float(r[lo:hi].sum()),
                         "sigma0": float(np.sqrt(np.sum(e[lo:hi] ** 2) / max(r[lo:hi].sum(), 1e-12)))}
        lo = hi
    return out


def _local_pose_rigs(rec: pycolmap.Reconstruction, world_from_cam: list[Rigid3], origin: np.ndarray,
                     camera_numbers: list[int]) -> dict[int, pycolmap.Frame]:
    """A photo block's pose blocks, each about its own origin: image k gets rig k, whose frame's
    rig_from_world block holds the estimated cam_from_local and whose camera sensor holds local_from_world
    (a shift by −origin[k], held). The reprojection cost gets them in the order cam_from_world =
    cam_from_local ∘ local_from_world. Poses about one far origin (cam_from_world) tie a rotation to a
    centre shift of |centre| × angle: on a long street (or in a mapping frame far away) Levenberg–Marquardt
    then damps the rotation at fixed centre and needs ever more iterations (simulated street, 100 images
    5 km from the origin: 96 instead of 8; 1000 images: 45 instead of 7)."""
    frames = {}
    for k, (W, c0, cam) in enumerate(zip(world_from_cam, origin, camera_numbers, strict=True)):
        rig = pycolmap.Rig(rig_id=k + 1)
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.IMU, k + 1))
        rig.add_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cam), Rigid3(np.eye(3), -c0).to_pycolmap())
        rec.add_rig(rig)
        frames[k + 1] = pycolmap.Frame(frame_id=k + 1, rig_id=k + 1,
                                       rig_from_world=Rigid3(W.R, W.t - c0).inverse().to_pycolmap())
    return frames


def _body_from_world(block: np.ndarray, origin: np.ndarray | None) -> Rigid3:
    """A pose block [qx, qy, qz, qw, t] as body_from_world: the block itself, or (photo blocks)
    cam_from_local composed with the shift of its local origin."""
    b = Rigid3.from_quat_xyzw(block[:4], block[4:])
    return b if origin is None else b * Rigid3(np.eye(3), -np.asarray(origin))


def _refined_calibration(calibration: SystemCalibration | None, refined: list[str], sensor_block: dict,
                         stats) -> SystemCalibration | None:
    """The refined lever arms and boresights with their covariances (a-priori variance factor) and the
    cross covariances between cameras, in calibration.json's numbers; the held cameras as given."""
    if not refined:
        return None
    cfb = {c: Rigid3.from_quat_xyzw(sensor_block[c][:4], sensor_block[c][4:]) for c in refined}
    J = {c: calibration_tangent_jacobian(cfb[c]) for c in refined}
    cams = dict(calibration.cameras)
    for c in refined:
        C = J[c] @ stats.cov("sensor", c) @ J[c].T
        cams[c] = CameraCalibration(cfb[c].inverse(), 0.5 * (C + C.T))
    cross = {k: v for k, v in calibration.cross.items() if k[0] not in refined and k[1] not in refined}
    for i, a in enumerate(refined):
        for b in refined[i + 1:]:
            cross[(a, b)] = J[a] @ stats.cross(("sensor", a), ("sensor", b)) @ J[b].T
    meta = dict(calibration.meta) | {"refined_by": "block-ba", "prior": calibration.method or "calibration.json",
                                     "refined_cameras": list(refined)}
    return SystemCalibration(cams, "block-ba", meta, cross)


def _solution_only(problem, pp, rec, point_block, point_ids, role_of, meas_rows, meas_block, control_block,
                   prior_blocks, pose_blocks, camera_blocks, times, counts, secs, tic, photo, exp_of_image,
                   knot_blocks, kc, origin, sensor_blocks) -> BlockResult:
    """The result of a solve without statistics: σ0 from the residuals and the unknowns' count, covariances NaN."""
    live = [p for p in point_ids if problem.has_parameter_block(rec.point3D(point_block[p]).xyz)]
    blocks = ([rec.point3D(point_block[p]).xyz for p in live] + pose_blocks + knot_blocks
              + [rec.camera(k).params for _, k in camera_blocks] + sensor_blocks)
    n_unknowns = sum(problem.parameter_block_tangent_size(b) for b in blocks
                     if not problem.is_parameter_block_constant(b))
    res_blocks = [meas_block[int(i)] for i in meas_rows] + list(control_block.values()) + prior_blocks
    e = np.asarray(problem.evaluate_residuals(res_blocks), dtype=float)
    s0, dof = sigma0_of(e, n_unknowns)
    counts["measurements_used"] = len(meas_rows)
    counts["measurements_flagged"] = 0
    counts["statistics"] = False
    secs["total"] = time.perf_counter() - tic
    xyz = np.array([rec.point3D(point_block[p]).xyz for p in live]).reshape(-1, 3)
    wfb = [_body_from_world(b, None if origin is None else origin[k]).inverse() for k, b in enumerate(pose_blocks)]
    state = {"photo": photo, "image_exposure": exp_of_image, "pose_blocks": pose_blocks, "problem": problem}
    return BlockResult(times, wfb, live, xyz, np.full((len(live), 3, 3), np.nan), [role_of.get(p, "tie") for p in live],
                       s0, dof, 0, [], counts, secs, None if photo else kc.knot_times, state)


def block_adjust(project: Project, calibration: SystemCalibration, cameras: dict[str, CameraModel],
                 opts: BlockOptions | None = None, progress=None) -> BlockResult:
    """Adjust the whole block of ``project`` (trajectory + error chain, images, measurements, control)."""
    opts = opts or BlockOptions()
    say = progress or (lambda msg: None)
    tic = time.perf_counter()
    secs: dict[str, float] = {}
    photo = project.trajectory_cov is None and project.trajectory is None
    if photo:  # a photo block: every image its own exposure, start poses from eop.csv, position priors
        if project.eop is None:
            raise ValueError("block BA: the project needs a trajectory with its error chain (trajectory_cov.npz), "
                             "or, for a block of photos, start poses (eop.csv) and position priors or control")
        if calibration is not None or opts.refine_calibration:
            raise ValueError("block BA: a block of photos (no trajectory) adjusts every image's own pose: "
                             "a calibration (lever arms, boresights) does not apply")
        missing_eop = sorted(set(project.images.ids) - set(project.eop.image_ids))
        if missing_eop:
            raise ValueError(f"block BA: eop.csv has no start pose for image(s) {', '.join(missing_eop[:5])}")
    elif project.trajectory is None or project.trajectory_cov is None:
        raise ValueError("block BA: the project needs a trajectory with its error chain (trajectory_cov.npz)")
    no_intr = sorted({c for c in project.images.camera_ids if c not in cameras})
    if no_intr:
        raise ValueError(f"block BA: cameras.json has no intrinsics for camera(s) {', '.join(no_intr)}")
    images = project.images
    if photo:
        times = np.arange(len(images), dtype=float)  # exposure k = image k (no clock needed)
        exp_of_image = list(range(len(images)))
        nav = M = jit = kc = traj = chain = None
        d = 0.0
        secs["prior"] = 0.0
    else:
        chain = project.trajectory_cov
        if chain.shared is not None:
            raise ValueError("block BA: the trajectory's error chain carries shared errors (a trajectory with "
                             "control-point feedback): adjust the trajectory without feedback")
        traj = Trajectory(project.trajectory, project.field.frame)
        frame = traj.frame
        missing = sorted({c for c in project.images.camera_ids if c not in calibration.cameras})
        if missing:
            raise ValueError("block BA: calibration.json has no lever arm/boresight for camera(s) "
                             f"{', '.join(missing)}")
        d = calibration.time_offset_s
        times = np.unique(images.time)
        exp_of_time = {t: k for k, t in enumerate(times)}
        exp_of_image = [exp_of_time[t] for t in images.time]
        first_img = {}
        for img, t in zip(images.ids, images.time, strict=True):
            first_img.setdefault(t, img)
        pose = traj.interpolate(times + d, [first_img[t] for t in times])
        geo = frame.geodetic_from_enu(pose.position)
        world_from_ned = frame.world_from_local_enu(geo[:, 0], geo[:, 1]) @ ENU_FROM_NED
        nav = [(pose.position[k], pose.rpy[k], world_from_ned[k]) for k in range(len(times))]
        # M_k: trajectory parameters (E, N, U, roll, pitch, heading) → chain pose error [dr, psi] (ECEF)
        T = _parameter_transform(traj, pose.position, pose.rpy)
        Rew = frame.ecef_from_world
        M = np.zeros((len(times), 6, 6))
        Tinv = np.linalg.inv(T)
        M[:, :3] = Rew @ Tinv[:, :3]
        M[:, 3:] = Rew @ Tinv[:, 3:]
        jit = None
        if project.exposure_time_sigma_s > 0:
            rates = _time_jacobian(traj, times + d)  # d(E, N, U, r, p, h)/dt
            v = np.einsum("kij,kj->ki", M, rates)  # chain-coordinate rate
            jit = project.exposure_time_sigma_s ** 2 * np.einsum("ki,kj->kij", v, v)
        kc: KnotChain = knot_chain(chain, times + d, opts.knot_spacing_s, jit)
        secs["prior"] = time.perf_counter() - tic
        say(f"chain prior: {len(kc.knot_epochs)} knots, {len(kc.factors)} factors over {len(times)} exposures")

    # --- reconstruction: one rig (IMU reference), a frame per exposure
    rec = pycolmap.Reconstruction()
    cam_ids = sorted({c for c in images.camera_ids})
    cnum = {c: k for k, c in enumerate(cam_ids, 1)}
    for c, k in cnum.items():
        rec.add_camera(cameras[c].to_pycolmap(k))
    t_start = time.perf_counter()
    if photo:  # each image its own exposure: the body is the camera
        body_from_cam = {c: Rigid3(np.eye(3), np.zeros(3)) for c in cam_ids}
        eidx = project.eop.index()
        start = [project.eop.world_from_cam(eidx[img]) for img in images.ids]
        n_resected = 0
        origin = np.array([W.t for W in start])  # each pose's own local origin (its start centre)
        frames = _local_pose_rigs(rec, start, origin, [cnum[c] for c in images.camera_ids])
    else:
        origin = None
        rig = pycolmap.Rig(rig_id=1)
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.IMU, 1))
        body_from_cam = {c: calibration.cameras[c].body_from_cam for c in cam_ids}
        for c, k in cnum.items():
            rig.add_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, k),
                           body_from_cam[c].inverse().to_pycolmap())
        rec.add_rig(rig)
        start, n_resected = start_poses(project, calibration, cameras, times, pose)
        t_off, d_off = control_pass_offsets(project, cameras, start, body_from_cam, times, exp_of_image,
                                            opts.pass_gap_s, opts.min_parallax_deg)
        counts_start = {"control_passes_for_start": len(t_off)}
        frames = {k + 1: pycolmap.Frame(frame_id=k + 1, rig_id=1, rig_from_world=start[k].inverse().to_pycolmap())
                  for k in range(len(times))}
    secs["start_poses"] = time.perf_counter() - t_start
    obs = project.observations
    sig = np.where(np.isfinite(obs.sigma_px), obs.sigma_px, project.observation_sigma_px)
    cp = project.control_points
    role_of = {p: r for p, r in zip(cp.ids, cp.role, strict=True)}
    cp_index = {p: i for i, p in enumerate(cp.ids)}
    img_index = {im: i for i, im in enumerate(images.ids)}
    # rays per point from the navigation poses (start values)
    by_point: dict[str, list[int]] = {}
    for i, p in enumerate(obs.point_ids):
        by_point.setdefault(p, []).append(i)
    counts = {"exposures": len(times), "images": len(images), "measurements": len(obs),
              "exposures_resected_for_start": n_resected} | ({} if photo else counts_start)
    n_img = {p: len({obs.image_ids[i] for i in rows}) for p, rows in by_point.items()}
    keep_pt = {p for p, c in n_img.items() if c >= opts.min_rays or role_of.get(p) == "control"}
    counts["points_left_out_few_rays"] = len(by_point) - len(keep_pt)
    rows_used = np.array([obs.point_ids[i] in keep_pt for i in range(len(obs))])
    by_img: dict[str, list[int]] = {}
    for i in np.flatnonzero(rows_used):
        by_img.setdefault(obs.image_ids[i], []).append(int(i))
    img_list = []
    kp_of_row = {}
    for n, (img, cid) in enumerate(zip(images.ids, images.camera_ids, strict=True), 1):
        rows = by_img.get(img, [])
        im = image_with_spare_keypoint(img, obs.xy[rows] if rows else np.zeros((0, 2)), cnum[cid], n)
        im.frame_id = exp_of_image[n - 1] + 1
        frames[im.frame_id].add_data_id(im.data_id)
        img_list.append(im)
        for kk, i in enumerate(rows):
            kp_of_row[i] = (n, kk)
    for f in frames.values():
        rec.add_frame(f)
    for im in img_list:
        rec.add_image(im)
    pp = pose_problem(rec, [im.image_id for im in img_list], refine_rig_from_world=True,
                      refine_sensor_from_rig=bool(opts.refine_calibration and not photo))  # its manifold
    pp.ba_options.ceres.max_num_images_direct_sparse_cpu_solver = opts.direct_solver_max_images
    problem = pp.problem
    pose_blocks = [rec.frame(f).rig_from_world.params for f in range(1, len(times) + 1)]
    knot_blocks = [] if photo else [np.zeros(kc.n) for _ in kc.knot_epochs]
    prior_blocks = []
    for f in ([] if photo else kc.factors):  # the trajectory prior: the chain's factors
        blocks, navs, Ms = [], [], []
        for kind, idx in f.pieces:
            if kind == "pose":
                blocks.append(pose_blocks[idx])
                navs.append(nav[idx])
                Ms.append(M[idx])
            else:
                blocks.append(knot_blocks[idx])
        prior_blocks.append(problem.add_residual_block(ChainFactorCost(f, navs, np.array(Ms), kc.n), None, blocks))
    if not photo and len(t_off):  # the control passes, through the chain: a few times (new passes join)
        for it in range(START_ITERATIONS):
            start = _chain_start(pp, pose_blocks, start, t_off, d_off)  # (the live frame blocks moved)
            t_off, d_off = control_pass_offsets(project, cameras, start, body_from_cam, times, exp_of_image,
                                                opts.pass_gap_s, opts.min_parallax_deg)
            worst = float(np.abs(d_off).max()) if len(d_off) else 0.0
            say(f"start poses from {len(t_off)} control passes ({it + 1}): largest offset left {worst:.2f} m")
            if worst < START_OFFSET_SIGMA_M:
                break
        counts_start["control_passes_for_start"] = len(t_off)
    world_from_cam = {}
    for n, cid in enumerate(images.camera_ids, 1):
        world_from_cam[n] = start[exp_of_image[n - 1]] * body_from_cam[cid]
    # every measurement's unit ray in the world and its camera centre, from the start poses
    row_img = np.array([img_index[im] for im in obs.image_ids], dtype=int)
    R_wc = np.array([world_from_cam[n].R for n in range(1, len(images) + 1)])
    centre_w = np.array([world_from_cam[n].t for n in range(1, len(images) + 1)])
    ray_w = np.zeros((len(obs), 3))
    cam_of_row = np.array(images.camera_ids, dtype=object)[row_img] if len(obs) else np.zeros(0, dtype=object)
    for c in cam_ids:
        rows_c = np.flatnonzero(cam_of_row == c)
        if len(rows_c):
            ray_w[rows_c] = np.einsum("kij,kj->ki", R_wc[row_img[rows_c]], cameras[c].unproject(obs.xy[rows_c]))
    ray_w /= np.linalg.norm(ray_w, axis=1, keepdims=True)
    point_block, point_ids, point_role = {}, [], []
    counts["points_left_out_parallax"] = 0
    deferred: set[int] = set()  # rays of a point's other passes: added after the first solution
    row_time = times[np.array(exp_of_image, dtype=int)[row_img]] if len(obs) else np.zeros(0)
    for p in sorted(keep_pt):
        rows = by_point[p]
        if role_of.get(p) == "control":
            X0 = cp.xyz[cp_index[p]]
        else:
            first = _best_pass(np.asarray(rows), row_time, opts.pass_gap_s)
            cs, ds = centre_w[row_img[first]], ray_w[first]
            if len(set(row_img[first])) < 2 or _parallax_deg(ds) < opts.min_parallax_deg:
                first = np.asarray(rows)  # one pass does not fix it: start from all its rays
                cs, ds = centre_w[row_img[first]], ray_w[first]
            X0 = _triangulate(cs, ds) if _parallax_deg(ds) >= opts.min_parallax_deg else None
            if X0 is None or np.any(np.einsum("ij,ij->i", X0 - cs, ds) <= 0):
                counts["points_left_out_parallax"] += 1
                for i in rows:
                    rows_used[i] = False
                continue
        if role_of.get(p) != "control":
            deferred |= set(int(i) for i in rows) - set(int(i) for i in first)
        track = pycolmap.Track([pycolmap.TrackElement(*kp_of_row[i]) for i in rows])
        point_block[p] = rec.add_point3D(X0, track)
        point_ids.append(p)
        point_role.append(role_of.get(p, "tie"))
    counts["tie_points"] = sum(r == "tie" for r in point_role)
    counts["control_points"] = sum(r == "control" for r in point_role)
    counts["check_points"] = sum(r == "check" for r in point_role)
    if photo:  # per image its local_from_world (held): _local_pose_rigs
        shift_blocks = [rec.rig(k + 1).non_ref_sensors[pycolmap.sensor_t(pycolmap.SensorType.CAMERA,
                                                                          cnum[images.camera_ids[k]])].params
                        for k in range(len(times))]
        sensor_block = {}
    else:
        live_rig = rec.rig(1)
        sensor_block = {c: live_rig.non_ref_sensors[pycolmap.sensor_t(pycolmap.SensorType.CAMERA, k)].params
                        for c, k in cnum.items()}
    # --- residuals
    meas_rows = np.flatnonzero(rows_used)
    meas_block: dict[int, object] = {}

    cov2 = sig[:, None, None] ** 2 * np.eye(2)
    # per image (1-based): camera model, the two pose blocks of the cost (cam_from_rig, rig_from_world), intrinsics
    img_cost = {}
    for n in range(1, len(images) + 1):
        image = rec.image(n)
        cam = rec.camera(image.camera_id)
        pair = ([pose_blocks[n - 1], shift_blocks[n - 1]] if photo else
                [sensor_block[cam_ids[image.camera_id - 1]], rec.frame(image.frame_id).rig_from_world.params])
        img_cost[n] = (cam.model, pair, cam.params)
    xyz_of = {p: rec.point3D(point_block[p]).xyz for p in point_ids}

    def add_meas(i: int, robust: bool):
        model, pair, cparams = img_cost[kp_of_row[i][0]]
        cost = pycolmap.cost_functions.RigReprojErrorCost(model, cov2[i], obs.xy[i])
        loss = pyceres.CauchyLoss(opts.robust_scale) if robust else None
        meas_block[i] = problem.add_residual_block(cost, loss, [xyz_of[obs.point_ids[i]], *pair, cparams])

    deferred &= {int(i) for i in meas_rows}
    counts["loop_closure_rays_deferred"] = len(deferred)
    robust_rows = [int(i) for i in meas_rows if opts.robust_scale > 0 and int(i) not in deferred
                   and role_of.get(obs.point_ids[i]) != "control"]
    robust_set = set(robust_rows)
    for i in meas_rows:  # the rows without a robust loss first, the robust ones last (see the switch below)
        if int(i) not in robust_set and int(i) not in deferred:
            add_meas(int(i), False)
    control_block = {}
    for p in point_ids:
        if role_of.get(p) == "control":
            j = cp_index[p]
            control_block[p] = residuals.point_prior(problem, cp.xyz[j], cp.sigma[j], rec.point3D(point_block[p]).xyz)
    counts["position_priors"] = 0
    if photo and project.position_priors is not None:  # the images' GPS: priors on the projection centres
        pp_rows = project.position_priors
        img_no = {im: n for n, im in enumerate(images.ids, 1)}
        for img, xyz, sg in zip(pp_rows.image_ids, pp_rows.xyz, pp_rows.sigma, strict=True):
            n = img_no[img]
            cost = pycolmap.cost_functions.AbsolutePosePositionPriorCost(np.diag(sg**2), xyz - origin[n - 1])
            prior_blocks.append(problem.add_residual_block(cost, None, [pose_blocks[exp_of_image[n - 1]]]))
        counts["position_priors"] = len(prior_blocks)
    cal_blocks = []

    def add_calibration_prior():
        """calibration.json (with its covariances) as the prior of the refined lever arms and boresights: added
        while its blocks are free (pyceres crashes evaluating a Python cost whose blocks are all held)."""
        cal_blocks[:] = [problem.add_residual_block(CalibrationPriorCost(cal0, cal_cov), None,
                                                    [sensor_block[c] for c in refined_cams])]
    for i in robust_rows:
        add_meas(i, True)
    refined_cams = ([c for c in cam_ids if problem.has_parameter_block(sensor_block[c])]
                    if opts.refine_calibration else [])
    cal_cov = tangent_covariance(calibration, refined_cams) if refined_cams else None
    cal0 = [body_from_cam[c].inverse() for c in refined_cams]
    for blk in (list(sensor_block.values()) + (shift_blocks if photo else [])):  # held: lever arms and
        # boresights (calibration.json; the refined ones after the knots' start values); a photo block's origins
        if problem.has_parameter_block(blk):
            problem.set_parameter_block_constant(blk)
    free_intr = IntrinsicsGroups.of(opts.refine_intrinsics) if opts.refine_intrinsics else IntrinsicsGroups.fixed()
    camera_blocks = []
    for c, k in cnum.items():  # intrinsics held (cameras.json) or the named ones refined
        if problem.has_parameter_block(rec.camera(k).params):
            free = free_intr.free_indices(rec.camera(k).model.name)
            hold_camera_params(problem, rec.camera(k).params, free)
            if free:
                camera_blocks.append((c, k))
    secs["build"] = time.perf_counter() - tic - secs["prior"] - secs["start_poses"]
    so = SolveOptions(max_iterations=opts.max_iterations, num_threads=1)
    t0 = time.perf_counter()
    # knot states consistent with the start poses: the prior alone, poses and points held (a linear problem)
    if knot_blocks:
        held = [b for b in pose_blocks] + [rec.point3D(point_block[p]).xyz for p in point_ids]
        for b in held:
            problem.set_parameter_block_constant(b)
        solve(pp, SolveOptions(max_iterations=10, num_threads=1,
                               initial_trust_region_radius=WARM_TRUST_REGION_RADIUS))
        for b in held:
            problem.set_parameter_block_variable(b)
    for c in refined_cams:
        problem.set_parameter_block_variable(sensor_block[c])
    if refined_cams:
        add_calibration_prior()
    summary = solve(pp, so)
    say(f"robust start: cost {summary.initial_cost:.4g} → {summary.final_cost:.4g} "
        f"({summary.num_successful_steps + summary.num_unsuccessful_steps} iterations)")
    iters = summary.num_successful_steps + summary.num_unsuccessful_steps
    if deferred:  # the loop closures, now that each pass sits near its place (at the end: robust rows)
        for b in cal_blocks:  # stays the last block (the robust rows' removal below needs them contiguous)
            problem.remove_residual_block(b)
        for i in sorted(deferred):
            add_meas(i, opts.robust_scale > 0)
            if opts.robust_scale > 0:
                robust_rows.append(i)
        if refined_cams:
            add_calibration_prior()
        summary = solve(pp, so)
        say(f"robust start with {len(deferred)} loop-closure rays: cost {summary.initial_cost:.4g} → "
            f"{summary.final_cost:.4g} ({summary.num_successful_steps + summary.num_unsuccessful_steps} iterations)")
        iters += summary.num_successful_steps + summary.num_unsuccessful_steps
    if robust_rows:
        # Ceres (no fast removal) finds a residual block by a linear search from the front and fills its
        # slot with the last block: the robust rows, added last, removed first, last, last-but-one, ... are
        # each found in the same slot (a quadratic search otherwise: 37 s of 3000 images' 62 s solve)
        for b in cal_blocks:  # the last block, out of the way of the robust rows' removal (re-added below)
            problem.remove_residual_block(b)
        for i in [robust_rows[0]] + robust_rows[:0:-1]:
            problem.remove_residual_block(meas_block[i])
        for i in robust_rows:
            add_meas(i, False)
        if refined_cams:
            add_calibration_prior()
        summary = solve(pp, so)
        iters += summary.num_successful_steps + summary.num_unsuccessful_steps
    counts["solver_iterations"] = iters  # robust start + least squares (snooping rounds not counted)
    secs["solve"] = time.perf_counter() - t0
    k_crit = critical_value(opts.alpha)
    active = {int(i) for i in meas_rows}
    flagged: list[dict] = []
    point_rays = {p: {obs.image_ids[i] for i in by_point[p] if int(i) in active} for p in point_ids}
    stat_time = 0.0
    rnd = 0
    cam_from_body = {c: b.inverse() for c, b in body_from_cam.items()}

    def body_from_world(k: int) -> Rigid3:
        return _body_from_world(pose_blocks[k], None if origin is None else origin[k])

    def drop_ray(i: int, why: str, rnd: int, w: float):
        problem.remove_residual_block(meas_block[i])
        active.discard(i)
        p = obs.point_ids[i]
        point_rays[p].discard(obs.image_ids[i])
        flagged.append({"round": rnd, "image_id": obs.image_ids[i], "point_id": p, "role": role_of.get(p, "tie"),
                        "w": w, "reason": why, "row": int(i)})
        if len(point_rays[p]) < opts.min_rays and role_of.get(p) != "control":
            drop_point(p, f"its point has fewer than {opts.min_rays} rays left", rnd)

    def drop_point(p: str, why: str, rnd: int):
        """A tie or check point out of the adjustment, its remaining rays listed (flagged) with ``why``."""
        for i2 in [int(i2) for i2 in by_point[p] if int(i2) in active]:
            problem.remove_residual_block(meas_block[i2])
            active.discard(i2)
            point_rays[p].discard(obs.image_ids[i2])
            flagged.append({"round": rnd, "image_id": obs.image_ids[i2], "point_id": p,
                            "role": role_of.get(p, "tie"), "w": float("nan"), "reason": why, "row": i2})
        problem.remove_parameter_block(rec.point3D(point_block[p]).xyz)

    pid_of_block = {b: p for p, b in point_block.items()}

    def settled_statistics(rnd: int):
        """:func:`statistics` of the current solution after dropping the rays the solution puts behind their
        camera and the tie/check points their remaining rays no longer determine (singular blocks: rays from
        one place after the others were flagged), each followed by a new solve."""
        for _ in range(10):
            nb = behind(rnd)
            if nb:
                say(f"round {rnd}: {nb} rays behind their camera dropped")
                solve(pp, SolveOptions(max_iterations=opts.max_iterations, num_threads=1))
                continue
            try:
                return statistics(sorted(active))
            except DegenerateAdjustmentError as err:
                pts = [pid_of_block[key] for kind, key in getattr(err, "blocks", []) if kind == "point"]
                pts = [p for p in pts if role_of.get(p) != "control"]
                if not pts:
                    raise
                say(f"round {rnd}: {len(pts)} points no longer determined dropped")
                for p in pts:
                    drop_point(p, "its rays left do not determine its point (singular)", rnd)
                solve(pp, SolveOptions(max_iterations=opts.max_iterations, num_threads=1))
        return statistics(sorted(active))

    def behind(rnd: int) -> int:
        """Rays whose point the solution put behind the camera (pycolmap's cost is flat there): dropped."""
        act = sorted(active)
        if not act:
            return 0
        bfw = [body_from_world(k) for k in range(len(pose_blocks))]
        cfb = cam_from_body | {c: Rigid3.from_quat_xyzw(sensor_block[c][:4], sensor_block[c][4:]) for c in refined_cams}
        cfw = [cfb[images.camera_ids[n - 1]] * bfw[exp_of_image[n - 1]] for n in range(1, len(images) + 1)]
        n_of = np.array([kp_of_row[i][0] - 1 for i in act])
        R, t = np.array([c.R[2] for c in cfw]), np.array([c.t[2] for c in cfw])  # each camera's depth row
        X = np.array([rec.point3D(point_block[obs.point_ids[i]]).xyz for i in act])
        depth = np.einsum("ij,ij->i", R[n_of], X) + t[n_of]
        bad = [act[j] for j in np.flatnonzero(depth <= 0.05)]
        for i in bad:
            if i in active:
                drop_ray(i, "behind the camera", rnd, float("nan"))
        return len(bad)

    def statistics(mrows: list[int]):
        """Whitened residuals (measurement rows first), σ0, redundancy and the core's statistics."""
        live = [p for p in point_ids if problem.has_parameter_block(rec.point3D(point_block[p]).xyz)]
        blocks_s = ([("point", point_block[p], rec.point3D(point_block[p]).xyz) for p in live]
                    + [("pose", k, b) for k, b in enumerate(pose_blocks)]
                    + [("knot", j, b) for j, b in enumerate(knot_blocks)]
                    + [("camera", c, rec.camera(k).params) for c, k in camera_blocks]
                    + [("sensor", c, sensor_block[c]) for c in refined_cams])
        res_blocks = [meas_block[i] for i in mrows] + list(control_block.values()) + prior_blocks + cal_blocks
        n_unknowns = sum(problem.parameter_block_tangent_size(b) for _, _, b in blocks_s)
        e = np.asarray(problem.evaluate_residuals(res_blocks), dtype=float)
        s0, dof = sigma0_of(e, n_unknowns)
        return e, s0, dof, block_stats(problem, blocks_s, res_blocks, "points", what="block adjustment")

    if not opts.statistics:
        return _solution_only(problem, pp, rec, point_block, point_ids, role_of, meas_rows, meas_block,
                              control_block, prior_blocks + cal_blocks, pose_blocks, camera_blocks, times, counts,
                              secs, tic, photo, exp_of_image, knot_blocks, kc, origin,
                              [sensor_block[c] for c in refined_cams])
    for rnd in range(1, opts.max_rounds + 1):
        t1 = time.perf_counter()
        e, s0, dof, stats = settled_statistics(rnd)
        mrows = sorted(active)
        stat_time += time.perf_counter() - t1
        nm = 2 * len(mrows)
        w, r = w_tests(e[:nm], stats.h[:nm])
        w = w.reshape(-1, 2)
        wmax = np.abs(w).max(axis=1)
        say(f"round {rnd}: sigma0 {s0:.3f}, max |w| {wmax.max() if len(wmax) else 0:.2f}")
        cand = np.flatnonzero(wmax > k_crit)
        if cand.size == 0:
            break
        pid = np.array([obs.point_ids[i] for i in mrows])
        iid = np.array([obs.image_ids[i] for i in mrows])
        chosen = select_blunders(wmax, pid, iid, k_crit)
        for j in chosen:
            drop_ray(mrows[j], "w-test", rnd, float(wmax[j]))
        t2 = time.perf_counter()
        solve(pp, SolveOptions(max_iterations=opts.max_iterations, num_threads=1,
                               initial_trust_region_radius=WARM_TRUST_REGION_RADIUS))
        secs["solve"] += time.perf_counter() - t2
    else:  # rounds exhausted: the statistics of the last solution
        e, s0, dof, stats = settled_statistics(opts.max_rounds + 1)
        counts["snooping_rounds_exhausted"] = True
    counts["variance_components"] = _variance_components(
        e, stats.h, [role_of.get(obs.point_ids[i], "tie") for i in sorted(active)], len(control_block),
        [("position priors" if photo else "trajectory prior",
          len(e) - 2 * len(active) - 3 * len(control_block) - 6 * len(refined_cams)),
         ("calibration prior", 6 * len(refined_cams))])
    secs["statistics"] = stat_time
    live_pts = [p for p in point_ids if problem.has_parameter_block(rec.point3D(point_block[p]).xyz)]
    xyz = np.array([rec.point3D(point_block[p]).xyz for p in live_pts])
    pcov = np.array([stats.cov("point", point_block[p]) for p in live_pts])
    camera_cov = {c: (free_intr.free_indices(rec.camera(k).model.name), stats.cov("camera", c))
                  for c, k in camera_blocks}  # (indices into params, a-priori covariance), units of params
    wfb = [body_from_world(k).inverse() for k in range(len(pose_blocks))]
    counts["measurements_used"] = len(active)
    counts["measurements_flagged"] = len(flagged)
    counts["knots"] = 0 if photo else len(kc.knot_epochs)
    counts["calibration_refined_cameras"] = len(refined_cams)
    act = sorted(active)
    residual_px = np.full((len(obs), 2), np.nan)  # image residuals (px) of the measurements used
    if act:
        ev = np.asarray(problem.evaluate_residuals([meas_block[i] for i in act]), float).reshape(-1, 2)
        residual_px[act] = ev * sig[act, None]
    secs["total"] = time.perf_counter() - tic
    state = {"stats": stats, "pose_blocks": pose_blocks, "knot_blocks": knot_blocks, "chain": kc, "nav": nav,
             "M": M, "times": times + d, "trajectory": traj,
             "chain_cov": chain, "jitter": jit, "photo": photo, "image_exposure": exp_of_image,
             "cameras": {c: CameraModel(c, cameras[c].model, cameras[c].width, cameras[c].height,
                                        np.array(rec.camera(k).params)) for c, k in cnum.items()},
             "camera_blocks": camera_blocks, "camera_cov": camera_cov, "prior_blocks": prior_blocks, "problem": problem,
             "control_blocks": control_block, "residual_px": residual_px, "point_block": point_block,
             "reconstruction": rec,
             "calibration": _refined_calibration(calibration, refined_cams, sensor_block, stats)}
    return BlockResult(times, wfb, live_pts, xyz, pcov, [role_of.get(p, "tie") for p in live_pts], s0, dof, rnd,
                       flagged, counts, secs, None if photo else kc.knot_times, state)
