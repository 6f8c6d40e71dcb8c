"""One-step lever-arm/boresight calibration: a rig bundle adjustment.

Each exposure is a pycolmap frame of one rig whose reference sensor is the IMU: ``rig_from_world`` =
body_from_world(t), every camera a non-reference sensor with ``sensor_from_rig`` = cam_from_body, the
unknown. The INS/GNSS poses enter as priors (or are held fixed); the control points are weighted 3D
observations (per-axis sigma); image measurements are weighted by their sigma; check points never
enter. Per-measurement costs are pycolmap's C++ ``RigReprojErrorCost``. The trajectory prior: with the
navigation smoother's error chain (``trajectory_cov.npz``), the exact joint prior of all exposures'
pose errors, whitened by the Cholesky factor of their joint covariance
(:func:`mmsba.georef.poses.chain_parameter_covariance`; one Python cost block over all exposure poses,
:class:`_PoseJointPrior`); without a chain, a first-order Gauss–Markov chain over consecutive exposures
(``tau_pos_s`` / ``tau_att_s``, the fallback), one Python cost block per exposure.

Returns every camera's body_from_cam with its covariance (σ0²-scaled, as Australis reports).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pyceres
import pycolmap
import pycolmap.cost_functions  # noqa: F401  (registers the C++ cost functions)

from mmsba.ba.adjust import IntrinsicsGroups
from mmsba.calibration.plausibility import sigma0_verdict
from mmsba.calibration.two_step import SOURCE_CHAIN, SOURCE_GAUSS_MARKOV
from mmsba.geometry.rigid import Rigid3, calibration_from_body_from_cam
from mmsba.geometry.rotations import ENU_FROM_NED, exp_so3, matrix_to_rpy, quat_xyzw_to_matrix
from mmsba.georef.poses import chain_parameter_covariance
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.cameras import CameraModel
from mmsba.io.control_points import ControlPoints
from mmsba.io.images import Images, Observations
from mmsba.io.trajectory_cov import TrajectoryCovariance
from mmsba.trajectory import Trajectory


@dataclass
class OneStepOptions:
    pose: str = "prior"  # "prior": INS/GNSS poses weighted by their sigmas; "fixed": held constant
    #: self-calibration groups estimated with the rig (focal, principal_point, radial, decentering); the
    #: principal point and the boresight are nearly interchangeable, so estimating both is what keeps the
    #: boresight sigma honest
    self_calibration: tuple = ("focal", "principal_point", "radial", "decentering")
    tau_pos_s: float = 30.0
    tau_att_s: float = 60.0
    max_gap_s: float = 1.0
    max_iterations: int = 100
    #: refuse (ImplausibleCalibrationError) when the residuals are more than this many times their sigmas
    max_sigma0: float = 10.0


@dataclass
class OneStepResult:
    calibration: SystemCalibration
    sigma0: float
    iterations: int
    seconds: float
    counts: dict = field(default_factory=dict)
    final_cost: float = 0.0
    cameras: dict = field(default_factory=dict)  # camera id → CameraModel with the adjusted intrinsics
    #: where the pose priors' correlation came from: "smoother chain", "gauss-markov" or "fixed"
    trajectory_errors: str = ""


def _body_pose(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rig_from_world block [qx, qy, qz, qw, tx, ty, tz] → (R_world_from_body, body position)."""
    R_bw = quat_xyzw_to_matrix(params[:4] / np.linalg.norm(params[:4]))
    return R_bw.T, -R_bw.T @ params[4:]


class _PoseErrorChain(pyceres.CostFunction):
    """Whitened Gauss–Markov residual of the body-pose errors z_k = e_k / sigma_k, e = (position − INS
    position in E, N, U; roll, pitch, heading − INS) of one exposure (first) or two consecutive ones:
    r = (z_k − phi z_{k−1}) / sqrt(1 − phi²)."""

    def __init__(self, ins: list, phi: np.ndarray | None):
        pyceres.CostFunction.__init__(self)
        self.ins = ins  # per block: (position, rpy, world_from_ned rotation, sigma (6,))
        self.phi = phi
        self.set_num_residuals(6)
        self.set_parameter_block_sizes([7] * len(ins))

    def _z(self, params: np.ndarray, k: int) -> np.ndarray:
        return _pose_error(params, self.ins[k]) / self.ins[k][3]

    def _r(self, blocks: list[np.ndarray]) -> np.ndarray:
        if len(blocks) == 1:
            return self._z(blocks[0], 0)
        return (self._z(blocks[1], 1) - self.phi * self._z(blocks[0], 0)) / np.sqrt(1 - self.phi**2)

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802  (pyceres API)
        blocks = [np.array(p, dtype=float) for p in parameters]
        residuals[:] = self._r(blocks)
        if jacobians is not None:
            for b in range(len(blocks)):
                if jacobians[b] is None:
                    continue
                J = np.empty((6, 7))
                for j in range(7):
                    h = 1e-7 if j < 4 else 1e-5
                    bp = [x.copy() for x in blocks]
                    bm = [x.copy() for x in blocks]
                    bp[b][j] += h
                    bm[b][j] -= h
                    J[:, j] = (self._r(bp) - self._r(bm)) / (2 * h)
                jacobians[b][:] = J.ravel()
        return True


def _pose_error(params: np.ndarray, ins: tuple) -> np.ndarray:
    """Body-pose error (position − INS position in E, N, U m; roll, pitch, heading − INS rad) of one
    rig_from_world block; ``ins`` = (position, rpy, world_from_ned rotation, ...)."""
    pos0, rpy0, M = ins[:3]
    R_wb, p = _body_pose(params)
    d_rpy = matrix_to_rpy(M.T @ R_wb) - rpy0
    return np.concatenate([p - pos0, (d_rpy + np.pi) % (2 * np.pi) - np.pi])


class _PoseJointPrior(pyceres.CostFunction):
    """Exact joint prior of the K exposures' body-pose errors e (6K, see :func:`_pose_error`) with
    covariance C = L Lᵀ (from the trajectory's error chain): r = L⁻¹ e, one block over all K poses.
    Jacobians: L⁻¹ times the per-pose 6×7 derivative (central differences)."""

    def __init__(self, ins: list, cov: np.ndarray):
        pyceres.CostFunction.__init__(self)
        self.ins = ins
        self.W = _whitening(cov)
        self.set_num_residuals(6 * len(ins))
        self.set_parameter_block_sizes([7] * len(ins))

    def Evaluate(self, parameters, residuals, jacobians):  # noqa: N802  (pyceres API)
        blocks = [np.array(p, dtype=float) for p in parameters]
        e = np.concatenate([_pose_error(b, ins) for b, ins in zip(blocks, self.ins, strict=True)])
        residuals[:] = self.W @ e
        if jacobians is not None:
            for b, x in enumerate(blocks):
                if jacobians[b] is None:
                    continue
                D = np.empty((6, 7))
                for j in range(7):
                    h = 1e-7 if j < 4 else 1e-5
                    xp, xm = x.copy(), x.copy()
                    xp[j] += h
                    xm[j] -= h
                    D[:, j] = (_pose_error(xp, self.ins[b]) - _pose_error(xm, self.ins[b])) / (2 * h)
                jacobians[b][:] = (self.W[:, 6 * b:6 * b + 6] @ D).ravel()
        return True


def _whitening(cov: np.ndarray) -> np.ndarray:
    """L⁻¹ for C = L Lᵀ (lower-triangular Cholesky factor), so that L⁻¹ e has unit covariance."""
    from scipy.linalg import cholesky, solve_triangular

    try:
        L = cholesky(cov, lower=True)
    except np.linalg.LinAlgError:
        raise ValueError("one-step: the trajectory error chain's joint covariance of the exposures is not positive "
                         "definite (two exposures at one time?)") from None
    return solve_triangular(L, np.eye(len(cov)), lower=True)


def one_step(cameras: dict[str, CameraModel], images: Images, observations: Observations, sigma_px: np.ndarray,
             control: ControlPoints, traj: Trajectory, initial: dict[str, Rigid3],
             opts: OneStepOptions | None = None, sources: dict[str, str] | None = None,
             chain: TrajectoryCovariance | None = None) -> OneStepResult:
    """Rig bundle adjustment for body_from_cam of every camera in ``initial`` (the start values).

    ``chain``: the trajectory's error chain (``project.trajectory_cov``): the pose priors are then its
    exact joint prior over all exposures; without it, the Gauss–Markov fallback of ``opts``.

    ``sources``: the file names the intrinsics ("cameras") and EOPs ("eop") came from, for messages.
    Degenerate input is refused with the reason (ImplausibleCalibrationError / ValueError): a camera without
    control-point measurements, residuals beyond ``opts.max_sigma0`` times their sigmas, or normal
    equations Ceres cannot invert."""
    opts = opts or OneStepOptions()
    t_start = time.perf_counter()
    rec = pycolmap.Reconstruction()
    cam_ids = [c for c in cameras if c in initial]
    cnum = {cid: k for k, cid in enumerate(cam_ids, 1)}
    for cid, k in cnum.items():
        rec.add_camera(cameras[cid].to_pycolmap(k))
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.IMU, 1))
    for cid, k in cnum.items():
        rig.add_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, k), initial[cid].inverse().to_pycolmap())
    rec.add_rig(rig)
    use = np.array([c in cnum for c in images.camera_ids])
    times = np.unique(images.time[use])
    img_of_time = {}
    for img, t in zip(np.asarray(images.ids)[use], images.time[use], strict=True):
        img_of_time.setdefault(t, []).append(img)
    pose = traj.interpolate(times, [img_of_time[t][0] for t in times])
    if opts.pose == "prior" and chain is None and pose.sigma is None:
        raise ValueError("the trajectory has no sigmas: use pose='fixed' or a trajectory with sigma columns")
    fidx = {t: f for f, t in enumerate(times, 1)}
    frames = {f: pycolmap.Frame(frame_id=f, rig_id=1, rig_from_world=pose.rigid(f - 1).inverse().to_pycolmap())
              for f in fidx.values()}
    by_img: dict[str, list[int]] = {}
    for i, im in enumerate(observations.image_ids):
        by_img.setdefault(im, []).append(i)
    cpi = {p: i for i, (p, r) in enumerate(zip(control.ids, control.role, strict=True)) if r == "control"}
    counts = {"images": 0, "exposures": len(times), "measurements_used": 0, "measurements_not_control": 0,
              "measurements_other_cameras": 0}
    tracks: dict[str, list] = {}
    img_list, img_sigma = [], {}
    for n, (img, cid, t) in enumerate(zip(images.ids, images.camera_ids, images.time, strict=True), 1):
        rows = by_img.get(img, [])
        if cid not in cnum:
            counts["measurements_other_cameras"] += len(rows)
            continue
        keep = [i for i in rows if observations.point_ids[i] in cpi]
        counts["measurements_not_control"] += len(rows) - len(keep)
        counts["measurements_used"] += len(keep)
        # one extra keypoint per image for a dummy point that makes pycolmap create every pose block
        kp = np.vstack([observations.xy[keep].reshape(-1, 2), [[1.0, 1.0]]])
        im = pycolmap.Image(name=img, keypoints=kp, camera_id=cnum[cid], image_id=n)
        im.frame_id = fidx[t]
        frames[fidx[t]].add_data_id(im.data_id)
        img_list.append(im)
        img_sigma[n] = sigma_px[keep]
        for k, i in enumerate(keep):
            tracks.setdefault(observations.point_ids[i], []).append((n, k))
        counts["images"] += 1
    sources = {"cameras": "cameras.json", "eop": "eop.csv", **(sources or {})}
    blind = [cid for cid in cam_ids if not any(observations.point_ids[i] in cpi for img, c in
                                               zip(images.ids, images.camera_ids, strict=True) if c == cid
                                               for i in by_img.get(img, []))]
    if blind:
        raise ValueError(f"one-step: camera(s) {', '.join(blind)} have no measurement of a control point: their "
                         "lever arm and boresight are not determined by the rig adjustment")
    for f in frames.values():
        rec.add_frame(f)
    for im in img_list:
        rec.add_image(im)
    dummy = rec.add_point3D(np.zeros(3), pycolmap.Track(
        [pycolmap.TrackElement(im.image_id, im.num_points2D() - 1) for im in img_list]))

    ba_opts = pycolmap.BundleAdjustmentOptions()
    ba_opts.refine_focal_length = ba_opts.refine_principal_point = ba_opts.refine_extra_params = False
    ba_opts.refine_sensor_from_rig = True
    ba_opts.refine_rig_from_world = opts.pose == "prior"
    ba_opts.print_summary = False
    ba_opts.ceres.solver_options.max_num_iterations = opts.max_iterations
    cfg = pycolmap.BundleAdjustmentConfig()
    for im in img_list:
        cfg.add_image(im.image_id)
    ba = pycolmap.create_default_ceres_bundle_adjuster(ba_opts, cfg, rec)
    problem = ba.problem
    problem.remove_parameter_block(rec.point3D(dummy).xyz)
    rec.delete_point3D(dummy)
    point_of = {}
    for pid, el in tracks.items():
        point_of[pid] = rec.add_point3D(control.xyz[cpi[pid]],
                                        pycolmap.Track([pycolmap.TrackElement(n, k) for n, k in el]))
    live_rig = rec.rig(1)
    sensor_block = {cid: live_rig.non_ref_sensors[pycolmap.sensor_t(pycolmap.SensorType.CAMERA, k)].params
                    for cid, k in cnum.items()}
    for im in img_list:
        image = rec.image(im.image_id)
        cam = rec.camera(image.camera_id)
        cid = cam_ids[image.camera_id - 1]
        frame = rec.frame(image.frame_id)
        for k, p2 in enumerate(image.points2D):
            if not p2.has_point3D():
                continue
            s = float(img_sigma[im.image_id][k])
            cost = pycolmap.cost_functions.RigReprojErrorCost(cam.model, np.eye(2) * s * s, p2.xy)
            problem.add_residual_block(cost, None, [rec.point3D(p2.point3D_id).xyz, sensor_block[cid],
                                                    frame.rig_from_world.params, cam.params])
    free_idx = {}
    for cid, k in cnum.items():
        cam = rec.camera(k)
        groups = IntrinsicsGroups(*(g in opts.self_calibration for g in
                                    ("focal", "principal_point", "radial", "decentering")))
        free = groups.free_indices(cam.model_name) if opts.self_calibration else []
        free_idx[cid] = free
        if not free:
            problem.set_parameter_block_constant(cam.params)
            continue
        problem.set_parameter_block_variable(cam.params)
        held = sorted(set(range(len(cam.params))) - set(free))
        if held:
            problem.set_manifold(cam.params, pyceres.SubsetManifold(len(cam.params), held))
    for pid, p3 in point_of.items():
        i = cpi[pid]
        problem.add_residual_block(pyceres.factors.NormalPrior(control.xyz[i].copy(), np.diag(control.sigma[i] ** 2)),
                                   None, [rec.point3D(p3).xyz])
    source = "fixed"
    if opts.pose == "prior":
        geo = traj.frame.geodetic_from_enu(pose.position)
        M = traj.frame.world_from_local_enu(geo[:, 0], geo[:, 1]) @ ENU_FROM_NED
        blocks = [rec.frame(f).rig_from_world.params for f in range(1, len(times) + 1)]
    if opts.pose == "prior" and chain is not None:
        source = SOURCE_CHAIN
        cov = chain_parameter_covariance(chain, traj, times, pose.position, pose.rpy)
        ins = [(pose.position[k], pose.rpy[k], M[k]) for k in range(len(times))]
        problem.add_residual_block(_PoseJointPrior(ins, cov), None, blocks)
    elif opts.pose == "prior":
        source = SOURCE_GAUSS_MARKOV
        ins = [(pose.position[k], pose.rpy[k], M[k], pose.sigma[k]) for k in range(len(times))]
        dt = np.diff(times)
        phi = np.column_stack([np.exp(-dt / opts.tau_pos_s)[:, None].repeat(3, 1),
                               np.exp(-dt / opts.tau_att_s)[:, None].repeat(3, 1)])
        problem.add_residual_block(_PoseErrorChain([ins[0]], None), None, [blocks[0]])
        for k in range(1, len(times)):
            problem.add_residual_block(_PoseErrorChain([ins[k - 1], ins[k]], phi[k - 1]), None,
                                       [blocks[k - 1], blocks[k]])
    else:
        for f in range(1, len(times) + 1):
            problem.set_parameter_block_constant(rec.frame(f).rig_from_world.params)
    for blk in sensor_block.values():
        problem.set_parameter_block_variable(blk)  # pycolmap holds sensor_from_rig of an IMU-referenced rig fixed
    summary = pyceres.SolverSummary()
    solver = ba_opts.ceres.create_solver_options(cfg, problem)
    solver.minimizer_progress_to_stdout = False
    pyceres.solve(solver, problem, summary)
    dof = problem.num_residuals() - _num_unknowns(sensor_block, len(times), opts, point_of) - sum(
        len(v) for v in free_idx.values())
    if dof <= 0:
        raise ValueError(f"one-step: {problem.num_residuals()} residuals for more unknowns: no redundancy")
    sigma0 = float(np.sqrt(2 * summary.final_cost / dof))
    sigma0_verdict(sigma0, dof, opts.max_sigma0, sources["cameras"], sources["eop"])
    cov_opts = pyceres.CovarianceOptions()
    covariance = pyceres.Covariance(cov_opts)
    blocks = list(sensor_block.values())
    pairs = [(blocks[i], blocks[j]) for i in range(len(blocks)) for j in range(i, len(blocks))]
    if not covariance.compute(pairs, problem):
        raise ValueError(
            f"one-step: the rig adjustment's normal equations are rank deficient (sigma0 {sigma0:.3g}, Ceres "
            f"{summary.termination_type}): some of the {len(cam_ids)} cameras' lever arms, boresights or "
            f"intrinsics are not determined by the data. Check the intrinsics ({sources['cameras']}: do they "
            f"project the control points into the images?) and the EOPs ({sources['eop']})")
    cals, to_cal = {}, {}
    for cid, blk in sensor_block.items():
        C_tan = np.asarray(covariance.get_covariance_block_tangent_space(blk, blk, problem)) * sigma0**2
        cfb = Rigid3.from_quat_xyzw(blk[:4], blk[4:])
        to_cal[cid] = _tangent_to_calibration(cfb)
        cals[cid] = CameraCalibration(cfb.inverse(), to_cal[cid] @ C_tan @ to_cal[cid].T)
    ids = list(sensor_block)
    cross = {}
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            C_ab = np.asarray(covariance.get_covariance_block_tangent_space(sensor_block[a], sensor_block[b],
                                                                            problem)) * sigma0**2
            cross[(a, b)] = to_cal[a] @ C_ab @ to_cal[b].T
    counts["control_points"] = len(point_of)
    adjusted = {cid: CameraModel(cid, cameras[cid].model, cameras[cid].width, cameras[cid].height,
                                 np.array(rec.camera(k).params)) for cid, k in cnum.items()}
    meta = {"options": opts.__dict__, "trajectory_errors": {"source": source} | (
        {"chain": chain.source or "trajectory_cov.npz"} if source == SOURCE_CHAIN else {})}
    return OneStepResult(SystemCalibration(cals, "one-step", meta, cross), sigma0,
                         summary.num_successful_steps + summary.num_unsuccessful_steps,
                         time.perf_counter() - t_start, counts, summary.final_cost, adjusted, source)


def _num_unknowns(sensor_block, n_frames: int, opts: OneStepOptions, point_of) -> int:
    n = 6 * len(sensor_block) + 3 * len(point_of)
    if opts.pose == "prior":
        n += 6 * n_frames
    return n


def _tangent_to_calibration(cam_from_body: Rigid3) -> np.ndarray:
    """Jacobian of (lever arm, body_from_photo omega, phi, kappa) wrt the tangent of the
    cam_from_body pose block: rotation q ← exp(2δ) q (left, camera frame), translation t ← t + δt."""
    def f(x):
        R = exp_so3(2 * x[:3]) @ cam_from_body.R
        lever, opk = calibration_from_body_from_cam(Rigid3(R, cam_from_body.t + x[3:]).inverse())
        return np.concatenate([lever, opk])

    J = np.empty((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = 1e-7
        J[:, j] = (f(d) - f(-d)) / 2e-7
    return J
