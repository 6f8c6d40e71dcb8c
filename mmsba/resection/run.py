"""Control-point feedback, the resection side: IMU (body) poses with 6x6 covariances from the images that
see control points (the paper's Section 4, Figure 14).

Per rig exposure (images with one exposure time) the body pose ``world_from_body`` is estimated as a
generalized camera (:mod:`mmsba.resection.model`): every control-point measurement of every camera of
the exposure enters through that camera's ``body_from_cam`` (lever arm and boresight), so images with
1–2 control points help too; ``per_image=True`` resects each image alone instead. Check points are
never used. Start values: the pose predicted by the project's trajectory and, for every image with >= 4
control points, pycolmap's LO-RANSAC P3P (every P3P solution, OpenCV, for an image with exactly 3) turned
into a body pose (``world_from_body = world_from_cam *
cam_from_body``); each is refined by generalized least squares and the lowest chi-square wins, ties
(the P3P ambiguity of 3 points) going to the solution nearest the prediction. The other starts are
skipped when the fit from the prediction (always the first start) has converged with redundancy >= 1 and
>= ``min_redundancy`` and passes the chi-square and the prediction tests (both at ``alpha``): the other
starts exist to escape a wrong prediction, and a pose that fits the measurements and agrees with the
prediction settles the ambiguity (``all_starts=True`` refines every start anyway).

Tests (false-alarm rate ``alpha``), in this order; the first failure rejects the exposure:
redundancy (2N - 6 >= ``min_redundancy``); iterative data snooping (the measurement with the largest
normalised residual is dropped while the chi-square of the residuals fails and redundancy remains);
the global chi-square; collinear control points; weak geometry (sigmas or the condition of the pose
covariance's correlation matrix); disagreement with the predicted pose beyond what both covariances
allow (chi-square, 6 dof).

Afterwards, with ``shared_control='inflate'`` (default), each pose's control-survey covariance is
inflated point by point by the number of accepted poses using that point (see docs/feedback.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mmsba.ba.resection import p3p_solutions, ransac_cam_from_world, spread_ratio
from mmsba.geometry.rigid import Rigid3
from mmsba.georef.camera_proj import Projector
from mmsba.georef.poses import SAME_EXPOSURE_S, _attitude_jacobian, _time_jacobian
from mmsba.io.calibration import SystemCalibration, read_calibration
from mmsba.io.cameras import CameraModel, read_cameras
from mmsba.io.project import Project, load_project, with_trajectory
from mmsba.resection.model import ExposureData, ExposureModel, PoseFit, fit_pose, pose_difference
from mmsba.stats import chi2_quantile
from mmsba.trajectory import Trajectory

#: the start of every exposure rejection reason (the JSON summary counts by these)
#: how errors shared by many poses are handled (ResectOptions.shared_control)
SHARED_MODES = ("exact", "inflate", "independent")
REASONS = ("no converged pose", "redundancy", "chi2", "control points nearly collinear", "weak geometry",
           "disagrees with the predicted pose")


@dataclass
class ResectOptions:
    """Options of the resection; ``alpha`` is the false-alarm rate of every chi-square test."""

    alpha: float = 0.001
    min_redundancy: int = 2
    min_spread_ratio: float = 0.1
    max_sigma_pos_m: float = 2.0
    max_sigma_att_deg: float = 2.0
    max_condition: float = 1e6
    prediction_test: bool = True
    per_image: bool = False
    control_covariance: bool = True
    calibration_covariance: bool = True
    #: errors shared by many poses (a control point's survey error, the calibration): "exact" writes each
    #: pose's own covariance and, beside poses.csv, the poses' sensitivities to those errors
    #: (``<stem>_shared.npz``, :mod:`mmsba.io.poses`) for the filter to carry them
    #: (:mod:`mmsba.nav.shared_errors`); "inflate" multiplies a point's part of each pose's control
    #: covariance by the n accepted poses using it (n updates fused as independent then carry it once,
    #: an upper bound); "independent" leaves it (honest per pose, overconfident after fusion)
    shared_control: str = "exact"
    ransac_max_error_px: float = 12.0
    #: refine from every start even when the predicted start's fit passes the tests (see ``_Resector.settled``)
    all_starts: bool = False
    seed: int = 0


@dataclass
class PoseEstimate:
    """One resected body pose: mapping-frame ``world_from_body``, ``cov`` (6, 6) over [dp, eps] in
    mapping-frame axes (see :mod:`mmsba.resection.model`) and its parts by error source."""

    exposure_id: str
    time: float
    image_ids: list[str]
    camera_ids: list[str]
    world_from_body: Rigid3
    cov: np.ndarray
    cov_parts: dict[str, np.ndarray]
    n_points: int
    n_measurements: int
    redundancy: int
    chi2: float
    prediction_d2: float
    #: the most accepted poses sharing one of this pose's control points (1 = none)
    control_sharing: int = 1
    #: the control part of the covariance by control point id (before any inflation)
    control_by_point: dict = field(default_factory=dict)
    #: sensitivities of the pose error (estimate ⊖ truth, mapping frame) to the survey error (listed −
    #: true, m) of each control point id (6, 3), and to the calibration errors (used − true) of
    #: ``calibration_cameras`` (6, 6C, calibration.json's parameter order per camera); see PoseFit
    control_sens: dict = field(default_factory=dict)
    calibration_sens: np.ndarray | None = None
    calibration_cameras: list[str] = field(default_factory=list)


@dataclass
class Rejection:
    """A rejected exposure (``kind='exposure'``) or a measurement dropped by data snooping
    (``kind='measurement'``, with its image and point)."""

    exposure_id: str
    time: float
    kind: str
    reason: str
    image_ids: list[str]
    point_id: str = ""


@dataclass
class ResectionResult:
    poses: list[PoseEstimate]
    rejections: list[Rejection]
    counts: dict = field(default_factory=dict)


def _groups(project: Project, per_image: bool) -> list[tuple[str, float, list[int]]]:
    """(exposure id, time, image indices) in time order; one group per image when ``per_image``."""
    t = project.images.time
    order = np.argsort(t, kind="stable")
    groups: list[tuple[str, float, list[int]]] = []
    for i in order:
        if per_image or not groups or t[i] - groups[-1][1] > SAME_EXPOSURE_S:
            groups.append(("", float(t[i]), []))
        groups[-1][2].append(int(i))
    return [(project.images.ids[g[0]] if per_image else f"E{k:05d}", tm, g) for k, (_, tm, g) in enumerate(groups)]


def _cal_covariance(cal: SystemCalibration, cams: list[str]) -> np.ndarray | None:
    """Joint calibration covariance (6C, 6C) of ``cams`` with cross terms; None if any is unknown."""
    if any(cal.cameras[c].covariance is None for c in cams):
        return None
    C = np.zeros((6 * len(cams), 6 * len(cams)))
    for i, a in enumerate(cams):
        C[6 * i:6 * i + 6, 6 * i:6 * i + 6] = cal.cameras[a].covariance
        for j in range(i + 1, len(cams)):
            x = cal.cross_covariance(a, cams[j])
            if x is not None:
                C[6 * i:6 * i + 6, 6 * j:6 * j + 6] = x
                C[6 * j:6 * j + 6, 6 * i:6 * i + 6] = x.T
    return C


def predicted_pose(traj: Trajectory, time: float, name: str, time_offset_sigma_s: float = 0.0
                   ) -> tuple[Rigid3, np.ndarray | None]:
    """Trajectory pose at ``time`` and its covariance over [dp, eps] (mapping frame) from the sigmas
    (components taken as uncorrelated), or None when the trajectory has no sigmas; with the calibration's
    camera–IMU time-offset sigma σ_d the covariance gains σ_d² ṗ ṗᵀ (ṗ the pose's rate at ``time``)."""
    return predicted_poses(traj, np.array([time]), [name], time_offset_sigma_s)[0]


def predicted_poses(traj: Trajectory, times: np.ndarray, names: list[str], time_offset_sigma_s: float = 0.0
                    ) -> list[tuple[Rigid3, np.ndarray | None]]:
    """:func:`predicted_pose` at every time of ``times`` at once (``names``: the image ids errors name)."""
    s = traj.interpolate(times, names)
    if s.sigma is None:
        return [(s.rigid(i), None) for i in range(len(times))]
    J = np.zeros((len(times), 6, 6))
    J[:, :3, :3] = np.eye(3)
    J[:, 3:] = _attitude_jacobian(traj, s.position, s.rpy)  # eps / (E, N, U, roll, pitch, heading)
    var = s.sigma[:, :, None] ** 2 * np.eye(6)
    if time_offset_sigma_s > 0:  # the exposure's time is stamped time + d, d known to σ_d: pose ± ṗ σ_d
        rate = _time_jacobian(traj, np.asarray(times, float))
        var = var + time_offset_sigma_s**2 * rate[:, :, None] * rate[:, None, :]
    cov = J @ var @ np.swapaxes(J, 1, 2)
    return [(s.rigid(i), cov[i]) for i in range(len(times))]


class _Resector:
    def __init__(self, project: Project, cal: SystemCalibration, cameras: dict[str, CameraModel],
                 opt: ResectOptions):
        self.p, self.cal, self.opt = project, cal, opt
        self.proj = Projector(cameras)
        self.pycams = {c: m.to_pycolmap() for c, m in cameras.items()}
        cp = project.control_points
        self.cp_index = {pid: i for i, pid in enumerate(cp.ids) if cp.role[i] == "control"}
        obs = project.observations
        self.obs_by_image: dict[str, list[int]] = {}
        for k, (im, pid) in enumerate(zip(obs.image_ids, obs.point_ids, strict=True)):
            if pid in self.cp_index:
                self.obs_by_image.setdefault(im, []).append(k)
        self.sigma_px = project.sigma_px()
        self.traj = Trajectory(project.trajectory, project.field.frame)
        self.image_index = project.images.index()
        self.cal_J: dict[str, np.ndarray] = {}  # calibration Jacobians per camera, shared by the exposures
        self.predicted: dict[str, tuple[Rigid3, np.ndarray | None]] = {}  # by exposure id, from predict()

    def predict(self, groups: list[tuple[str, float, list[int]]]) -> None:
        """The predicted poses of ``groups`` (exposure id, time, images) at once, for :meth:`exposure`."""
        if groups:
            names = [self.p.images.ids[imgs[0]] for _, _, imgs in groups]
            preds = predicted_poses(self.traj, np.array([t for _, t, _ in groups]), names,
                                    self.cal.time_offset_sigma_s or 0.0)
            self.predicted.update({eid: pr for (eid, _, _), pr in zip(groups, preds, strict=True)})

    def data(self, images: list[int]) -> tuple[ExposureData, list[str], list[str]]:
        p, obs = self.p, self.p.observations
        rows = [k for i in images for k in self.obs_by_image.get(p.images.ids[i], [])]
        pids = sorted({obs.point_ids[k] for k in rows})
        pidx = {q: j for j, q in enumerate(pids)}
        cpi = [self.cp_index[q] for q in pids]
        X = p.control_points.xyz[cpi]
        sig = p.control_points.sigma[cpi] if self.opt.control_covariance else np.zeros((len(cpi), 3))
        cams = sorted({p.images.camera_ids[i] for i in images})
        cam_of = {p.images.ids[i]: p.images.camera_ids[i] for i in images}
        cal_cov = _cal_covariance(self.cal, cams) if self.opt.calibration_covariance else None
        d = ExposureData(np.array([cam_of[obs.image_ids[k]] for k in rows], dtype=object),
                         obs.xy[rows].reshape(-1, 2), self.sigma_px[rows],
                         np.array([pidx[obs.point_ids[k]] for k in rows], int),
                         X.reshape(-1, 3), sig[:, :, None] ** 2 * np.eye(3), cams,
                         {c: self.cal.cameras[c].body_from_cam for c in cams}, cal_cov, pids)
        return d, [obs.image_ids[k] for k in rows], [obs.point_ids[k] for k in rows]

    def starts(self, d: ExposureData, predicted: Rigid3) -> list[Rigid3]:
        out = [predicted]
        for c in d.cameras:
            sel = d.camera_ids == c
            if sel.sum() < 3:
                continue
            if sel.sum() == 3:  # every P3P solution: the predicted pose picks among them
                sols = p3p_solutions(d.xy[sel], d.X[d.point[sel]], self.pycams[c])
            else:
                ans = ransac_cam_from_world(d.xy[sel], d.X[d.point[sel]], self.pycams[c],
                                            self.opt.ransac_max_error_px, self.opt.seed)
                sols = [] if ans is None else [ans[0]]
            out += [s.inverse() * d.body_from_cam[c].inverse() for s in sols]
        return out

    def settled(self, f: PoseFit, pred: Rigid3, pred_cov) -> bool:
        """The fit from the predicted start needs no other start: converged, redundancy >= max(1,
        ``min_redundancy``), chi-square and prediction tests passed (the prediction test enabled and the
        prediction with a covariance)."""
        opt = self.opt
        return (f.converged and bool(np.all(np.isfinite(f.cov))) and opt.prediction_test and pred_cov is not None
                and f.redundancy >= max(1, opt.min_redundancy)
                and f.chi2 <= chi2_quantile(1 - opt.alpha, f.redundancy)
                and self.prediction_d2(f, pred, pred_cov) <= chi2_quantile(1 - opt.alpha, 6))

    def best_fit(self, model: ExposureModel, starts: list[Rigid3], pred: Rigid3, pred_cov,
                 more: Callable[[], list[Rigid3]] | None = None) -> PoseFit | None:
        """The lowest chi-square fit over ``starts`` and ``more()`` (ties within 0.5 to the one nearest the
        prediction); when the first start's fit is :meth:`settled` (and not ``all_starts``) it is taken
        without refining (or computing) the others."""
        first = fit_pose(model, starts[0])
        if not self.opt.all_starts and self.settled(first, pred, pred_cov):
            return first
        rest = list(starts[1:]) + (more() if more is not None else [])
        fits = [f for f in [first] + [fit_pose(model, s) for s in rest] if f.converged and np.all(np.isfinite(f.cov))]
        if not fits:
            return None
        best = min(f.chi2 for f in fits)
        ties = [f for f in fits if f.chi2 <= best + 0.5]
        return min(ties, key=lambda f: self.prediction_d2(f, pred, pred_cov, fallback=True))

    @staticmethod
    def prediction_d2(f: PoseFit, pred: Rigid3, pred_cov, fallback: bool = False) -> float:
        d = pose_difference(f.world_from_body, pred)
        C = f.cov + (pred_cov if pred_cov is not None else 0.0)
        try:
            return float(d @ np.linalg.solve(C, d))
        except np.linalg.LinAlgError:
            return float(d @ d) if fallback else np.inf

    def exposure(self, eid: str, time: float, images: list[int]) -> tuple[PoseEstimate | None, list[Rejection]]:
        opt, p = self.opt, self.p
        d, im_of, pt_of = self.data(images)
        names = sorted(set(im_of))
        rej: list[Rejection] = []
        pred, pred_cov = (self.predicted[eid] if eid in self.predicted else
                          predicted_pose(self.traj, time, names[0], self.cal.time_offset_sigma_s or 0.0))
        if (ratio := spread_ratio(d.X)) < opt.min_spread_ratio:
            return None, [Rejection(eid, time, "exposure", f"control points nearly collinear (spread ratio "
                                    f"{ratio:.3f})", names)]
        model = ExposureModel(d, self.proj, self.cal_J)
        fit = self.best_fit(model, [pred], pred, pred_cov, more=lambda: self.starts(d, pred)[1:])
        if fit is None:
            return None, [Rejection(eid, time, "exposure", "no converged pose", names)]
        keep = np.ones(len(d), bool)
        while fit.redundancy > 0 and fit.chi2 > chi2_quantile(1 - opt.alpha, fit.redundancy):
            if fit.redundancy - 2 < opt.min_redundancy:
                break
            worst = int(np.nanargmax(fit.w_test))
            idx = np.flatnonzero(keep)[worst]
            res_sig = np.hypot(*fit.residual_px[2 * worst:2 * worst + 2])
            rej.append(Rejection(eid, time, "measurement", f"data snooping: normalised residual "
                                 f"{fit.w_test[worst]:.1f} (chi2 2 dof), residual {res_sig:.1f} sigma",
                                 [im_of[idx]], pt_of[idx]))
            keep[idx] = False
            model = ExposureModel(d.subset(keep), self.proj, self.cal_J)
            refit = fit_pose(model, fit.world_from_body)
            if not (refit.converged and np.all(np.isfinite(refit.cov))):
                return None, rej + [Rejection(eid, time, "exposure", "no converged pose after data snooping", names)]
            fit = refit
        used = model.d
        n_pts = len(np.unique(used.point))
        reason = None
        sig = np.sqrt(np.diag(fit.cov))
        d2 = self.prediction_d2(fit, pred, pred_cov)
        if fit.redundancy < opt.min_redundancy:
            reason = f"redundancy {fit.redundancy} < {opt.min_redundancy} ({n_pts} control points)"
        elif fit.redundancy > 0 and fit.chi2 > chi2_quantile(1 - opt.alpha, fit.redundancy):
            reason = f"chi2 {fit.chi2:.1f} > {chi2_quantile(1 - opt.alpha, fit.redundancy):.1f} ({fit.redundancy} dof)"
        elif (ratio := spread_ratio(used.X[np.unique(used.point)])) < opt.min_spread_ratio:
            reason = f"control points nearly collinear (spread ratio {ratio:.3f})"
        elif sig[:3].max() > opt.max_sigma_pos_m or np.degrees(sig[3:].max()) > opt.max_sigma_att_deg:
            reason = (f"weak geometry: sigma position {sig[:3].max():.3f} m, "
                      f"attitude {np.degrees(sig[3:].max()):.3f} deg")
        else:
            corr = fit.cov / np.outer(sig, sig)
            cond = float(np.linalg.cond(corr))
            if cond > opt.max_condition:
                reason = f"weak geometry: condition of the pose correlation {cond:.2e}"
            elif opt.prediction_test and pred_cov is not None and d2 > chi2_quantile(1 - opt.alpha, 6):
                reason = (f"disagrees with the predicted pose: chi2 {d2:.1f} > "
                          f"{chi2_quantile(1 - opt.alpha, 6):.1f} (6 dof)")
        if reason is not None:
            return None, rej + [Rejection(eid, time, "exposure", reason, names)]
        cams = sorted({p.images.camera_ids[self.image_index[n]] for n in names})
        by_point = {used.point_ids[q]: c for q, c in fit.control_by_point.items()}
        G = {used.point_ids[q]: g for q, g in fit.control_sens.items()}
        return PoseEstimate(eid, time, names, cams, fit.world_from_body, fit.cov, fit.cov_parts, n_pts, len(used),
                            fit.redundancy, fit.chi2, d2, 1, by_point, G, fit.calibration_sens,
                            list(used.cameras) if fit.calibration_sens is not None else []), rej


def _share_control(poses: list[PoseEstimate], inflate: bool) -> None:
    """Per control point, the number n of accepted poses using it; with ``inflate`` each pose's
    covariance gets ``(n - 1)`` times that point's part of its control covariance added, so that n
    updates fused as independent carry the point's survey error once."""
    users: dict[str, int] = {}
    for pe in poses:
        for q in pe.control_by_point:
            users[q] = users.get(q, 0) + 1
    for pe in poses:
        pe.control_sharing = max((users[q] for q in pe.control_by_point), default=1)
        if inflate:
            for q, c in pe.control_by_point.items():
                pe.cov = pe.cov + (users[q] - 1) * c


def resect_project(project: Project, calibration: SystemCalibration | str | Path,
                   cameras: dict[str, CameraModel] | str | Path | None = None,
                   options: ResectOptions | None = None) -> ResectionResult:
    """Resect every exposure (or image, ``per_image``) that sees >= 3 distinct control points; with the
    calibration's time offset d the predicted poses and poses.csv times are at (images.csv time + d)."""
    opt = options or ResectOptions()
    if opt.shared_control not in SHARED_MODES:
        raise ValueError(f"shared_control must be one of {', '.join(SHARED_MODES)}, not {opt.shared_control!r}")
    if project.trajectory is None:
        raise ValueError(f"project {project.folder} has no trajectory.csv: the resection needs the predicted pose")
    cal = calibration if isinstance(calibration, SystemCalibration) else read_calibration(calibration)
    cams = project.cameras if cameras is None else cameras if isinstance(cameras, dict) else read_cameras(cameras)
    used = set(project.images.camera_ids)
    missing = sorted((used - set(cams)) | (used - set(cal.cameras)))
    if missing:
        raise ValueError(f"no intrinsics or calibration for camera(s) {', '.join(missing)}")
    r = _Resector(project, cal, cams, opt)
    poses, rejections = [], []
    few, todo = 0, []
    obs = project.observations
    dt = cal.time_offset_s  # calibration.json's camera–IMU time offset: exposures at stamped time + dt
    for eid, t, imgs in _groups(project, opt.per_image):
        t += dt
        n = len({obs.point_ids[k] for i in imgs for k in r.obs_by_image.get(project.images.ids[i], [])})
        if n < 3:
            few += n > 0
        else:
            todo.append((eid, t, imgs))
    r.predict(todo)
    for eid, t, imgs in todo:
        pe, rj = r.exposure(eid, t, imgs)
        rejections += rj
        if pe is not None:
            poses.append(pe)
    if opt.shared_control not in SHARED_MODES:
        raise ValueError(f"shared_control must be one of {', '.join(SHARED_MODES)}, not {opt.shared_control!r}")
    _share_control(poses, opt.shared_control == "inflate")
    counts = {"exposures_with_1_2_control_points": few, "resected": len(poses),
              "rejected": sum(1 for x in rejections if x.kind == "exposure"),
              "measurements_dropped": sum(1 for x in rejections if x.kind == "measurement"),
              "control_sharing_median": float(np.median([p.control_sharing for p in poses])) if poses else None,
              "shared_control": opt.shared_control}
    reasons: dict[str, int] = {}
    for x in rejections:
        if x.kind == "exposure":
            key = next((k for k in REASONS if x.reason.startswith(k)), "other")
            reasons[key] = reasons.get(key, 0) + 1
    counts["rejected_by_reason"] = reasons
    return ResectionResult(poses, rejections, counts)


def run_resect(project_dir: str | Path | Project, calibration_path: str | Path | SystemCalibration,
               cameras_path: str | Path | dict[str, CameraModel] | None, out_path: str | Path,
               options: ResectOptions | None = None, trajectory: str | Path | None = None) -> ResectionResult:
    """Files in, ``poses.csv`` + ``<stem>_rejections.csv`` + ``<stem>.json`` + ``<stem>.md`` + run.json out.
    ``project_dir`` may be a loaded project; ``trajectory``: another trajectory.csv (with its error chain
    beside it) to predict the poses from, instead of the project's."""
    from mmsba.io.atomic import write_json, write_text
    from mmsba.io.csvtable import write_csv
    from mmsba.io.poses import pose_table, write_poses
    from mmsba.io.poses_shared import shared_errors, write_poses_shared
    from mmsba.io.poses_shared import sidecar_path as poses_sidecar
    from mmsba.provenance import record_run

    opt = options or ResectOptions()
    project = project_dir if isinstance(project_dir, Project) else load_project(project_dir)
    if trajectory is not None:
        project = with_trajectory(project, trajectory)
    project_dir = project.folder if isinstance(project_dir, Project) else project_dir
    res = resect_project(project, calibration_path, cameras_path, opt)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_poses(out_path, pose_table(res.poses, project.field.frame))
    shared_path = poses_sidecar(out_path)
    if opt.shared_control == "exact":
        cal = (calibration_path if isinstance(calibration_path, SystemCalibration)
               else read_calibration(calibration_path))
        write_poses_shared(shared_path, shared_errors(res.poses, project.field.frame, project.control_points, cal))
    elif shared_path.exists():  # a stale sidecar would be read with these poses
        shared_path.unlink()
    rj = res.rejections
    rej_path = out_path.with_name(out_path.stem + "_rejections.csv")
    write_csv(rej_path, {"exposure_id": [x.exposure_id for x in rj], "time": [x.time for x in rj],
                         "kind": [x.kind for x in rj], "image_ids": [";".join(x.image_ids) for x in rj],
                         "point_id": [x.point_id for x in rj], "reason": [x.reason for x in rj]})
    sig = np.array([np.sqrt(np.diag(p.cov)) for p in res.poses]).reshape(-1, 6)
    summary = {"project": str(project_dir), "calibration": str(calibration_path),
               "cameras": str(cameras_path) if cameras_path else None, "poses": str(out_path),
               "shared_errors": str(shared_path) if opt.shared_control == "exact" else None,
               "rejections": str(rej_path), "options": asdict(opt), "counts": res.counts,
               "median_sigma_enu_m": np.median(sig[:, :3], 0).tolist() if len(sig) else None,
               "median_sigma_att_deg": np.degrees(np.median(sig[:, 3:], 0)).tolist() if len(sig) else None}
    write_json(out_path.with_suffix(".json"), summary)
    c = res.counts
    write_text(out_path.with_suffix(".md"), "\n".join([
        f"# Resection of {project.name}", "",
        f"- resected: {c['resected']}, rejected: {c['rejected']} ({c['rejected_by_reason']}), "
        f"measurements dropped by data snooping: {c['measurements_dropped']}",
        f"- exposures with only 1–2 distinct control points (not resected): {c['exposures_with_1_2_control_points']}",
        f"- median sigmas E, N, U (m): {summary['median_sigma_enu_m']}; "
        f"attitude (deg): {summary['median_sigma_att_deg']}",
        ""]))
    record_run(out_path.parent, "resect", {"project": str(project_dir), "calibration": str(calibration_path),
                                           "cameras": str(cameras_path) if cameras_path else None,
                                           "out": str(out_path), **asdict(opt)})
    return res
