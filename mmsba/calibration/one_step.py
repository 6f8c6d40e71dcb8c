"""One-step lever-arm/boresight calibration: a rig bundle adjustment on the adjustment core (:mod:`mmsba.adjust`).

Each exposure is a pycolmap frame of one rig whose reference sensor is the IMU: ``rig_from_world`` =
body_from_world(t), every camera a non-reference sensor with ``sensor_from_rig`` = cam_from_body, the
unknown. The INS/GNSS poses enter as priors (or are held fixed); the control points are weighted 3D
observations (per-axis sigma); image measurements are weighted by their sigma; check points never
enter. Per-measurement costs are pycolmap's C++ ``RigReprojErrorCost``. The trajectory prior
(:class:`mmsba.adjust.residuals.PoseErrorPrior`, analytic Jacobians): with the navigation smoother's error
chain (``trajectory_cov.npz``), the exact joint prior of all exposures' pose errors, whitened by the
Cholesky factor of their joint covariance (:func:`mmsba.georef.poses.chain_parameter_covariance`; one
block over all exposure poses); without a chain, a first-order Gauss–Markov chain over consecutive
exposures (``tau_pos_s`` / ``tau_att_s``, the fallback), one block per exposure.

Camera–IMU time offset (``time_offset``, one per rig, as Kalibr's camera–IMU ``timeshift``): the pose of
an exposure stamped t is the trajectory at t + δ; δ (s) is one more unknown of the pose prior, which
compares each exposure pose with ``nav(t) + ṗ(t) δ`` (ṗ the rate of E, N, U, roll, pitch, heading of the
interpolated trajectory, :func:`mmsba.georef.poses._time_jacobian`; first order about the stamped time,
the neglected ½ a δ² is < 0.05 mm for |δ| < 10 ms at 1 m/s²). δ is observable only while the rig moves,
mostly while it turns: "estimate" refuses a δ whose σ exceeds ``max_time_offset_sigma_s`` (or whose
normal equations are singular), "auto" then holds δ at 0 and records it as unobservable, "off" (the
default) does not estimate it. The trigger jitter (``exposure_time_sigma_s``) adds σ_t² ṗ ṗᵀ per
exposure to the pose prior (independent between exposures).

Returns every camera's body_from_cam with its covariance (σ0²-scaled, as Australis reports), from the
core's statistics step (points eliminated).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pycolmap

from mmsba.adjust import residuals
from mmsba.adjust.blocks import IntrinsicsGroups, hold_camera_params, image_with_spare_keypoint, pose_problem
from mmsba.adjust.degenerate import DegenerateAdjustmentError
from mmsba.adjust.residuals import PoseErrorPrior, whitening
from mmsba.adjust.solve import SolveOptions, solve
from mmsba.adjust.stats import block_stats
from mmsba.adjust.stats import sigma0 as sigma0_of
from mmsba.adjust.tangent import calibration_tangent_jacobian
from mmsba.calibration.plausibility import sigma0_verdict
from mmsba.calibration.two_step import SOURCE_CHAIN, SOURCE_GAUSS_MARKOV
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import ENU_FROM_NED
from mmsba.georef.poses import _time_jacobian, chain_parameter_covariance
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.cameras import CameraModel
from mmsba.io.control_points import ControlPoints
from mmsba.io.images import Images, Observations
from mmsba.io.trajectory_cov import TrajectoryCovariance
from mmsba.trajectory import Trajectory

#: half-step (s) of the central difference of the interpolated trajectory that gives its rate ṗ
RATE_STEP_S = 0.02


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
    #: camera–IMU time offset of the rig: "off" (not estimated), "estimate" (refused when unobservable) or
    #: "auto" (estimated when observable, else held at 0 and flagged)
    time_offset: str = "off"
    #: the time offset counts as unobservable when its sigma exceeds this (s)
    max_time_offset_sigma_s: float = 0.002
    #: 1-sigma trigger jitter of the exposure times (s), added to the pose prior through the trajectory's rate
    exposure_time_sigma_s: float = 0.0
    #: covariances at the a-priori variance factor 1 instead of σ0² (planning on noise-free measurements,
    #: mmsba.plan, where σ0 is 0)
    a_priori: bool = False


TIME_OFFSET_MODES = ("off", "estimate", "auto")


class UnobservableTimeOffsetError(ValueError):
    """The data do not determine the camera–IMU time offset (the rig hardly moved or turned)."""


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
    #: the time offset δ (s) and its sigma (s), None when not estimated; why it was not, when asked
    time_offset_s: float | None = None
    time_offset_sigma_s: float | None = None
    time_offset_note: str = ""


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
    if opts.time_offset not in TIME_OFFSET_MODES:
        raise ValueError(f"one-step: time_offset must be one of {', '.join(TIME_OFFSET_MODES)}, "
                         f"not {opts.time_offset!r}")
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
        im = image_with_spare_keypoint(img, observations.xy[keep], cnum[cid], n)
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
    pp = pose_problem(rec, [im.image_id for im in img_list], refine_rig_from_world=opts.pose == "prior",
                      refine_sensor_from_rig=True)
    problem = pp.problem
    point_of = {}
    for pid, el in tracks.items():
        point_of[pid] = rec.add_point3D(control.xyz[cpi[pid]],
                                        pycolmap.Track([pycolmap.TrackElement(n, k) for n, k in el]))
    live_rig = rec.rig(1)
    sensor_block = {cid: live_rig.non_ref_sensors[pycolmap.sensor_t(pycolmap.SensorType.CAMERA, k)].params
                    for cid, k in cnum.items()}
    res_blocks = []
    for im in img_list:
        image = rec.image(im.image_id)
        cam = rec.camera(image.camera_id)
        cid = cam_ids[image.camera_id - 1]
        frame = rec.frame(image.frame_id)
        for k, p2 in enumerate(image.points2D):
            if not p2.has_point3D():
                continue
            res_blocks.append(residuals.rig_reprojection(
                problem, cam.model, p2.xy, float(img_sigma[im.image_id][k]), rec.point3D(p2.point3D_id).xyz,
                sensor_block[cid], frame.rig_from_world.params, cam.params))
    free_idx = {}
    groups = IntrinsicsGroups.of(opts.self_calibration)
    for cid, k in cnum.items():
        cam = rec.camera(k)
        free_idx[cid] = groups.free_indices(cam.model_name) if opts.self_calibration else []
        hold_camera_params(problem, cam.params, free_idx[cid])
    for pid, p3 in point_of.items():
        i = cpi[pid]
        res_blocks.append(residuals.point_prior(problem, control.xyz[i], control.sigma[i], rec.point3D(p3).xyz))
    source = "fixed"
    est_offset = opts.time_offset != "off"
    if est_offset and opts.pose != "prior":
        raise ValueError("one-step: the time offset enters through the pose priors: use pose='prior'")
    offset = np.zeros(1)  # the time offset δ (s): pose of an exposure = trajectory at (stamped time + δ)
    rates = _time_jacobian(traj, times, RATE_STEP_S) if est_offset or opts.exposure_time_sigma_s > 0 else None
    pose_blocks = [rec.frame(f).rig_from_world.params for f in range(1, len(times) + 1)]
    if opts.pose == "prior":
        geo = traj.frame.geodetic_from_enu(pose.position)
        M = traj.frame.world_from_local_enu(geo[:, 0], geo[:, 1]) @ ENU_FROM_NED
        nav = [(pose.position[k], pose.rpy[k], M[k]) for k in range(len(times))]
    if opts.pose == "prior" and chain is not None:
        source = SOURCE_CHAIN
        cov = chain_parameter_covariance(chain, traj, times, pose.position, pose.rpy)
        if opts.exposure_time_sigma_s > 0:
            for k in range(len(times)):
                cov[6 * k:6 * k + 6, 6 * k:6 * k + 6] += opts.exposure_time_sigma_s**2 * np.outer(rates[k], rates[k])
        W = whitening(cov, "one-step: the trajectory error chain's joint covariance of the exposures is not "
                           "positive definite (two exposures at one time?)")
        res_blocks.append(problem.add_residual_block(
            PoseErrorPrior(nav, W, rates if est_offset else None), None,
            pose_blocks + ([offset] if est_offset else [])))
    elif opts.pose == "prior":
        source = SOURCE_GAUSS_MARKOV
        sig = pose.sigma
        if opts.exposure_time_sigma_s > 0:  # the jitter on the diagonal only (the chain has no cross terms)
            sig = np.sqrt(sig**2 + (opts.exposure_time_sigma_s * rates) ** 2)
        for W, blocks in _gauss_markov_whitening(times, sig, opts):
            res_blocks.append(problem.add_residual_block(
                PoseErrorPrior([nav[j] for j in blocks], W, rates[blocks] if est_offset else None), None,
                [pose_blocks[j] for j in blocks] + ([offset] if est_offset else [])))
    else:
        for blk in pose_blocks:
            problem.set_parameter_block_constant(blk)
    for blk in sensor_block.values():
        problem.set_parameter_block_variable(blk)  # pycolmap holds sensor_from_rig of an IMU-referenced rig fixed
    label = {("sensor", k): f"the lever arm/boresight of camera {cid}" for cid, k in cnum.items()}
    label |= {("camera", k): f"the intrinsics of camera {cid}" for cid, k in cnum.items()}
    label |= {("offset", 1): "the camera-IMU time offset"}

    def adjust(with_offset: bool):
        summary = solve(pp, SolveOptions(max_iterations=opts.max_iterations, tolerance=None, num_threads=None))
        stat_blocks = [("point", p3, rec.point3D(p3).xyz) for p3 in point_of.values()]
        if opts.pose == "prior":
            stat_blocks += [("pose", f, b) for f, b in enumerate(pose_blocks, 1)]
        stat_blocks += [("sensor", cnum[cid], b) for cid, b in sensor_block.items()]
        stat_blocks += [("camera", cnum[cid], rec.camera(cnum[cid]).params) for cid in cam_ids if free_idx[cid]]
        if with_offset:
            stat_blocks += [("offset", 1, offset)]
        n_unknowns = sum(problem.parameter_block_tangent_size(b) for _, _, b in stat_blocks)
        e = np.asarray(problem.evaluate_residuals(res_blocks), dtype=float)
        sigma0, dof = sigma0_of(e, n_unknowns)
        if dof <= 0:
            raise ValueError(f"one-step: {problem.num_residuals()} residuals for more unknowns: no redundancy")
        sigma0_verdict(sigma0, dof, opts.max_sigma0, sources["cameras"], sources["eop"])
        try:
            stats = block_stats(problem, stat_blocks, res_blocks, "points",
                                label=lambda kind, key: label.get((kind, key), f"{kind} {key}"),
                                what="one-step rig adjustment")
        except DegenerateAdjustmentError as err:
            raise ValueError(
                f"one-step: the rig adjustment's normal equations are rank deficient (sigma0 {sigma0:.3g}, Ceres "
                f"{summary.termination_type}): some of the {len(cam_ids)} cameras' lever arms, boresights or "
                f"intrinsics are not determined by the data. Check the intrinsics ({sources['cameras']}: do they "
                f"project the control points into the images?) and the EOPs ({sources['eop']}). {err}") from None
        return summary, sigma0, stats

    offset_s = offset_sigma = None
    note = ""
    if est_offset:
        try:
            summary, sigma0, stats = adjust(True)
            offset_sigma = float(np.sqrt(stats.cov("offset", 1)[0, 0]) * sigma0)
            why = (f"its sigma {offset_sigma * 1e3:.3g} ms exceeds {opts.max_time_offset_sigma_s * 1e3:g} ms"
                   if offset_sigma > opts.max_time_offset_sigma_s else "")
        except ValueError as err:
            why = f"the adjustment with it failed ({err})"
        if why:
            note = (f"the camera-IMU time offset is not observable from these exposures: {why} (it needs the rig "
                    f"to move, and mostly to turn, while exposing: a kinematic calibration mission)")
            if opts.time_offset == "estimate":
                raise UnobservableTimeOffsetError(f"one-step: {note}")
            offset[0] = 0.0
            problem.set_parameter_block_constant(offset)
            offset_sigma = None
            summary, sigma0, stats = adjust(False)
        else:
            offset_s = float(offset[0])
    else:
        summary, sigma0, stats = adjust(False)
    cals, to_cal = {}, {}
    s2 = 1.0 if opts.a_priori else sigma0**2
    for cid, blk in sensor_block.items():
        C_tan = stats.cov("sensor", cnum[cid]) * s2
        cfb = Rigid3.from_quat_xyzw(blk[:4], blk[4:])
        to_cal[cid] = calibration_tangent_jacobian(cfb)
        cals[cid] = CameraCalibration(cfb.inverse(), to_cal[cid] @ C_tan @ to_cal[cid].T)
    ids = list(sensor_block)
    cross = {}
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            C_ab = stats.cross(("sensor", cnum[a]), ("sensor", cnum[b])) * s2
            cross[(a, b)] = to_cal[a] @ C_ab @ to_cal[b].T
    counts["control_points"] = len(point_of)
    adjusted = {cid: CameraModel(cid, cameras[cid].model, cameras[cid].width, cameras[cid].height,
                                 np.array(rec.camera(k).params)) for cid, k in cnum.items()}
    meta = {"options": opts.__dict__, "trajectory_errors": {"source": source} | (
        {"chain": chain.source or "trajectory_cov.npz"} if source == SOURCE_CHAIN else {})}
    if est_offset:
        meta["time_offset"] = ({"value_s": offset_s, "sigma_s": offset_sigma, "estimated": True} if note == ""
                               else {"value_s": 0.0, "sigma_s": None, "estimated": False, "unobservable": note})
    return OneStepResult(SystemCalibration(cals, "one-step", meta, cross), sigma0,
                         summary.num_successful_steps + summary.num_unsuccessful_steps,
                         time.perf_counter() - t_start, counts, summary.final_cost, adjusted, source, offset_s,
                         offset_sigma, note)


def _gauss_markov_whitening(times: np.ndarray, sigma: np.ndarray, opts: OneStepOptions):
    """The first-order Gauss–Markov chain of the exposures' pose errors e_k (sigma_k per component,
    correlation phi = exp(−dt/tau) between consecutive exposures) as whitened residuals in z = e / sigma:
    z_0, then (z_k − phi z_{k−1}) / √(1 − phi²). Yields (W, exposure indices) per residual block."""
    yield np.diag(1.0 / sigma[0]), [0]
    dt = np.diff(times)
    phi = np.column_stack([np.exp(-dt / opts.tau_pos_s)[:, None].repeat(3, 1),
                           np.exp(-dt / opts.tau_att_s)[:, None].repeat(3, 1)])
    for k in range(1, len(times)):
        s = np.sqrt(1 - phi[k - 1] ** 2)
        yield np.hstack([np.diag(-phi[k - 1] / (sigma[k - 1] * s)), np.diag(1.0 / (sigma[k] * s))]), [k - 1, k]


