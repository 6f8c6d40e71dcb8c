"""`mmsba dg`: direct georeferencing of a project's measured points, written as a run folder.

Outputs (``out/``)::

    points.csv        every measured point: mapping-frame E, N, U and projected-CRS easting, northing,
                      height, sigmas and covariance (m), rays, angle, object distance, chi-square, flag
    rays.csv          per measurement: scale s of Eq. (1) (m), range (m), residuals (px)
    checkpoints.csv   per check point: DG - surveyed dE, dN, dH, 2D, 3D (m), object distance, rays, NEES
    table3.md/.csv    the paper's Table 3 for the check points
    dg.json           summary: inputs, options, counts, Table 3, NEES, CRS, the PLY origin
    trajectory.csv    body positions (E, N, U, m) every 0.5 s; images.csv: projection centres
    points.ply, trajectory.ply, cameras.ply   (plyfile; coordinates minus ``ply_origin``)
    run.json          provenance and the manifest of the files written (mmsba.io.run_folder)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from mmsba.georef.camera_proj import Projector
from mmsba.georef.ground import GroundPlane, intersect_ground
from mmsba.georef.intersect import Intersection, IntersectOptions, intersect_points
from mmsba.georef.poses import ImagePoses, image_poses
from mmsba.io.atomic import finite_or_none, json_setting, write_json, write_text
from mmsba.io.calibration import SystemCalibration, read_calibration
from mmsba.io.cameras import CameraModel, read_cameras
from mmsba.io.csvtable import write_csv
from mmsba.io.errors import InputError
from mmsba.io.project import Project, load_project, with_trajectory
from mmsba.report.accuracy import (
    CheckPointErrors,
    check_point_errors,
    nees_summary,
    predicted_calibration_sigma,
    table3,
    table3_csv_columns,
    table3_markdown,
)
from mmsba.trajectory import Trajectory


@dataclass
class DGOptions:
    """Options of a DG run: intersection options, check-point roles, an optional ground surface for
    single-ray points (height U in m, or None), whether to write PLYs, and ``pass_gap_s``: when set,
    a point's rays are split into passes at exposure-time gaps longer than this (s) and only the pass
    with the most rays is used (an operator measures a point in the images of one pass); the other
    rays are counted per point, not used. ``max_range_m``: rays longer than this (m, from a first
    intersection) are left out too, keeping at least the two nearest; counted the same way."""

    intersect: IntersectOptions
    check_roles: tuple[str, ...] = ("check",)
    ground_height_m: float | None = None
    ground_sigma_m: float = 0.0
    write_ply: bool = True
    pass_gap_s: float | None = None  # use only each point's best pass (rays split at time gaps above this)
    max_range_m: float | None = None  # use only rays shorter than this (m); the two nearest at least
    #: use the trajectory's error chain (trajectory_cov.npz) when present; False forces the tau fallback
    use_trajectory_chain: bool = True


@dataclass
class DGResult:
    project: Project
    poses: ImagePoses
    points: Intersection
    checks: CheckPointErrors
    summary: dict


def georeference(project: Project, calibration_path: str | Path | SystemCalibration,
                 cameras_path: str | Path | dict[str, CameraModel] | None = None,
                 options: DGOptions | None = None) -> DGResult:
    """Georeference every measured point of ``project`` (in memory; see :func:`run_dg` for files).

    ``calibration_path``: calibration.json or a SystemCalibration; ``cameras_path``: cameras.json, a dict
    of CameraModel, or None for the project's intrinsics.
    """
    opt = options or DGOptions(IntersectOptions())
    if project.trajectory is None:
        raise InputError(Path(project.folder or ".") / "project.toml", "the project names no trajectory file: "
                         "direct georeferencing needs one", column="files.trajectory")
    cal = (calibration_path if isinstance(calibration_path, SystemCalibration)
           else read_calibration(calibration_path))
    if cameras_path is None:
        cameras = project.cameras
    elif isinstance(cameras_path, dict):
        cameras = cameras_path
    else:
        cameras = read_cameras(cameras_path)
    missing = sorted(set(project.images.camera_ids) - set(cameras))
    if missing:
        raise InputError(cameras_path if isinstance(cameras_path, (str, Path)) else "cameras",
                         f"no intrinsics for camera(s) {', '.join(missing)} of images.csv")
    _check_calibration_cameras(project, cal, calibration_path)
    traj = Trajectory(project.trajectory, project.field.frame)
    used = sorted(set(project.observations.image_ids))
    img_idx = project.images.index()
    from mmsba.io.images import Images

    sel = [img_idx[i] for i in used]
    images = Images(used, [project.images.camera_ids[i] for i in sel], project.images.time[sel])
    chain = project.trajectory_cov if opt.use_trajectory_chain else None
    poses = image_poses(images, traj, cal, chain, project.exposure_time_sigma_s)
    proj = Projector(cameras)
    obs = project.observations
    dropped: dict[str, int] = {}
    if opt.pass_gap_s is not None:
        keep, dropped = best_pass(obs.point_ids, project.images.time[[img_idx[i] for i in obs.image_ids]],
                                  opt.pass_gap_s)
        project = replace(project, observations=obs.subset(keep))
        obs = project.observations
    res = intersect_points(poses, proj, obs.image_ids, obs.point_ids, obs.xy, project.sigma_px(), opt.intersect)
    if opt.max_range_m is not None:
        keep = np.zeros(len(obs), bool)
        for k in range(len(res.point_ids)):
            rows = np.flatnonzero(res.ray_point == k)
            rng = np.where(np.isfinite(res.ray_range[rows]), res.ray_range[rows], np.inf)
            near = rows[rng <= opt.max_range_m]
            if len(near) < 2:
                near = rows[np.argsort(rng)[:2]]
            keep[res.ray_obs[near]] = True
            if len(near) < len(rows):
                p = res.point_ids[k]
                dropped[p] = dropped.get(p, 0) + int(len(rows) - len(near))
        project = replace(project, observations=obs.subset(keep))
        obs = project.observations
        res = intersect_points(poses, proj, obs.image_ids, obs.point_ids, obs.xy, project.sigma_px(), opt.intersect)
    n_ground = 0
    if opt.ground_height_m is not None:
        plane = GroundPlane.height(opt.ground_height_m, opt.ground_sigma_m)
        sig = project.sigma_px()
        for k in np.flatnonzero(res.n_rays == 1):
            o = int(np.flatnonzero(res.ray_point == k)[0])
            g = intersect_ground(poses, proj, obs.image_ids[o], obs.xy[o], float(sig[o]), plane,
                                 opt.intersect.propagate_trajectory, opt.intersect.propagate_calibration,
                                 opt.intersect.tau_pos_s, opt.intersect.tau_att_s)
            res.xyz[k], res.cov[k], res.cov_image[k] = g.xyz, g.cov, g.cov_image
            res.object_distance[k] = res.min_range[k] = g.range_m
            res.ray_s[o], res.ray_range[o] = g.s, g.range_m
            res.ray_residual[o] = 0.0
            res.flag[k] = g.flag
            res.method[k] = f"ground U = {opt.ground_height_m:g} m"
            n_ground += 1
    checks = check_point_errors(res.point_ids, res.xyz, res.cov, res.object_distance, res.n_rays, res.flag,
                                project.control_points, opt.check_roles)
    ok = np.array([not f for f in checks.flag], bool)
    t3 = table3(checks.subset(ok))
    t3_all = table3(checks)
    summary = {
        "project": str(project.folder) if project.folder else project.name,
        "calibration": str(calibration_path) if not isinstance(calibration_path, SystemCalibration) else "(in memory)",
        "cameras": str(cameras_path) if isinstance(cameras_path, (str, Path)) else (
            "project cameras.json" if cameras_path is None else "(in memory)"),
        "calibration_method": cal.method,
        "calibration_cameras_unused": sorted(set(cal.cameras) - set(project.images.camera_ids)),
        "options": {**{k: json_setting(v) for k, v in asdict(opt.intersect).items()},
                    "check_roles": list(opt.check_roles),
                    "ground_height_m": opt.ground_height_m, "ground_sigma_m": opt.ground_sigma_m,
                    "pass_gap_s": opt.pass_gap_s, "max_range_m": opt.max_range_m,
                    "use_trajectory_chain": opt.use_trajectory_chain},
        "rays_in_other_passes": dropped,
        "counts": {"images": len(poses), "exposures": len(poses.exposure_time), "measurements": len(obs),
                   "points": len(res.point_ids), "intersected": int(np.isfinite(res.xyz).all(1).sum()),
                   "single_ray": int(np.sum(res.n_rays == 1)), "ground": n_ground,
                   "flagged": int(sum(bool(f) for f in res.flag)), "check_points": len(checks),
                   "check_points_flagged": int((~ok).sum())},
        "trajectory_correlation": {
            "source": poses.traj_correlation if poses.traj_sigma is not None else "none (no sigmas)",
            "chain": None if chain is None else (chain.source or "trajectory_cov.npz"),
            "chain_epochs": None if chain is None else len(chain),
            "tau_pos_s": None if chain is not None else opt.intersect.tau_pos_s,
            "tau_att_s": None if chain is not None else opt.intersect.tau_att_s,
            "exposure_time_sigma_s": project.exposure_time_sigma_s},
        "error_model": {"trajectory_sigmas": poses.traj_sigma is not None,
                        "calibration_covariances": sorted(c for c, v in poses.cal_cov.items() if v is not None),
                        # calibration.json's camera–IMU time offset: its sigma, one error of all exposures
                        "time_offset_sigma_s": poses.time_offset_sigma_s or None,
                        "image_sigma_px_median": float(np.median(project.sigma_px())) if len(obs) else None},
        "table3": t3, "table3_including_flagged": t3_all,
        "nees": nees_summary(checks.subset(ok)),
        # None (null): no usable check point, so nothing to average
        "object_distance_m": {"mean": finite_or_none(_nanstat(np.mean, checks.object_distance)),
                              "median": finite_or_none(_nanstat(np.median, checks.object_distance))},
        "predicted_rms_3d_m": finite_or_none(np.sqrt(np.mean(np.sum(checks.sigma_dg[ok] ** 2, axis=1))))
        if ok.any() else None,
        "predicted_rms_3d_with_survey_m": finite_or_none(np.sqrt(np.mean(np.sum(
            checks.sigma_dg[ok] ** 2 + checks.sigma_survey[ok] ** 2, axis=1)))) if ok.any() else None,
        "frame": {"mapping": "local ENU at the field origin", "origin_lat_lon_h": [
            project.field.frame.lat0_deg, project.field.frame.lon0_deg, project.field.frame.h0_m],
                  "crs_epsg": project.field.crs_epsg},
        "predicted_calibration": predicted_calibration_sigma(
            cal, sorted(d for d in {3.0, 5.0, 7.0, 10.0, 15.0, 20.0,
                                    round(_nanstat(np.median, checks.object_distance), 1)} if np.isfinite(d))),
        "calibration_sigma": {c: (None if v.sigma is None else
                                  {"lever_arm_m": v.sigma[:3].tolist(),
                                   "boresight_deg": np.degrees(v.sigma[3:]).tolist(),
                                   "boresight_cam_deg": np.degrees(v.rotation_sigma_cam).tolist(),
                                   "near_gimbal_lock": v.near_gimbal_lock})
                              for c, v in cal.cameras.items()},
    }
    return DGResult(project, poses, res, checks, summary)


def _check_calibration_cameras(project: Project, cal: SystemCalibration, source) -> None:
    """Every camera whose images measured points must have a calibration (else DG cannot place its rays)."""
    idx = project.images.index()
    used: dict[str, int] = {}
    for img in set(project.observations.image_ids):
        c = project.images.camera_ids[idx[img]]
        used[c] = used.get(c, 0) + 1
    missing = sorted(set(used) - set(cal.cameras))
    if missing:
        held = ", ".join(cal.cameras) or "none"
        raise InputError(source if isinstance(source, (str, Path)) else "calibration",
                         f"no lever arm/boresight for camera(s) {', '.join(f'{c} ({used[c]} images)' for c in missing)}"
                         f" that measured points; the file calibrates {held}: calibrate every camera or leave "
                         "those images out", column="cameras")


def best_pass(point_ids: list[str], times: np.ndarray, gap_s: float) -> tuple[np.ndarray, dict[str, int]]:
    """Mask of the measurements in each point's pass with the most rays (passes split where the
    exposure times (s) of a point's rays jump by more than ``gap_s``), and the rays left out per point."""
    keep = np.zeros(len(point_ids), bool)
    dropped: dict[str, int] = {}
    by_point: dict[str, list[int]] = {}
    for k, p in enumerate(point_ids):
        by_point.setdefault(p, []).append(k)
    for p, rows in by_point.items():
        rows_a = np.array(rows)[np.argsort(times[rows], kind="stable")]
        cuts = np.flatnonzero(np.diff(times[rows_a]) > gap_s) + 1
        passes = np.split(rows_a, cuts)
        best = max(passes, key=len)
        keep[best] = True
        if len(best) < len(rows_a):
            dropped[p] = int(len(rows_a) - len(best))
    return keep, dropped


def _nanstat(f, v) -> float:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(f(v)) if v.size else float("nan")


def write_dg(result: DGResult, out: str | Path, write_ply: bool = True) -> Path:
    """Write a DG result as the run folder described in the module docstring."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res, project = result.points, result.project
    role = {p: r for p, r in zip(project.control_points.ids, project.control_points.role, strict=True)}
    cov = res.cov
    cols: dict = {"point_id": res.point_ids, "role": [role.get(p, "poi") for p in res.point_ids],
                  "method": res.method, "n_rays": res.n_rays,
                  "E": res.xyz[:, 0], "N": res.xyz[:, 1], "U": res.xyz[:, 2]}
    epsg = project.field.crs_epsg
    if epsg is not None:
        from mmsba.geometry.frames import ProjectedCRS

        crs = ProjectedCRS(epsg)
        xyh = np.full_like(res.xyz, np.nan)
        ok = np.isfinite(res.xyz).all(1)
        if ok.any():
            xyh[ok] = crs.projected_from_enu(project.field.frame, res.xyz[ok])
        sig_crs = np.full_like(res.xyz, np.nan)
        if ok.any():  # covariance through the numerical Jacobian of ENU -> projected (convergence, scale)
            J = np.empty((int(ok.sum()), 3, 3))
            for k in range(3):
                d = np.zeros(3)
                d[k] = 0.5
                J[:, :, k] = (crs.projected_from_enu(project.field.frame, res.xyz[ok] + d)
                              - crs.projected_from_enu(project.field.frame, res.xyz[ok] - d))
            with np.errstate(invalid="ignore"):
                sig_crs[ok] = np.sqrt(np.einsum("pii->pi", J @ res.cov[ok] @ np.swapaxes(J, 1, 2)))
        cols |= {"easting": xyh[:, 0], "northing": xyh[:, 1], "height": xyh[:, 2],
                 "sigma_easting": sig_crs[:, 0], "sigma_northing": sig_crs[:, 1], "sigma_height": sig_crs[:, 2]}
        result.summary["frame"]["crs_name"] = crs.name
    s = res.sigma
    with np.errstate(invalid="ignore"):  # a degenerate (flagged) point may have no valid variance
        si = np.sqrt(np.einsum("pii->pi", res.cov_image))
    cols |= {"sigma_E": s[:, 0], "sigma_N": s[:, 1], "sigma_U": s[:, 2],
             "sigma_E_image": si[:, 0], "sigma_N_image": si[:, 1], "sigma_U_image": si[:, 2],
             "cov_EE": cov[:, 0, 0], "cov_EN": cov[:, 0, 1], "cov_EU": cov[:, 0, 2],
             "cov_NN": cov[:, 1, 1], "cov_NU": cov[:, 1, 2], "cov_UU": cov[:, 2, 2],
             "object_distance_m": res.object_distance, "min_range_m": res.min_range,
             "intersection_angle_deg": res.angle_deg, "chi2": res.chi2, "chi2_dof": res.dof,
             "chi2_limit": res.chi2_limit, "flag": res.flag}
    write_csv(out / "points.csv", cols)
    obs = project.observations
    ri = res.ray_obs
    write_csv(out / "rays.csv", {
        "image_id": [obs.image_ids[i] for i in ri], "point_id": [obs.point_ids[i] for i in ri],
        "camera_id": [result.poses.camera_ids[i] for i in res.ray_image],
        "time": result.poses.exposure_time[result.poses.exposure[res.ray_image]],
        "s_m": res.ray_s, "range_m": res.ray_range,
        "residual_x_px": res.ray_residual[:, 0], "residual_y_px": res.ray_residual[:, 1]})
    c = result.checks
    write_csv(out / "checkpoints.csv", {
        "point_id": c.ids, "dE": c.d[:, 0], "dN": c.d[:, 1], "dH": c.d[:, 2], "d2D": c.d2, "d3D": c.d3,
        "object_distance_m": c.object_distance, "n_rays": c.n_rays,
        "sigma_E": c.sigma_dg[:, 0], "sigma_N": c.sigma_dg[:, 1], "sigma_U": c.sigma_dg[:, 2],
        "sigma_3d_with_survey": np.sqrt(np.sum(c.sigma_dg**2 + c.sigma_survey**2, axis=1)),
        "nees": c.nees, "flag": c.flag})
    t3 = result.summary["table3"]
    write_csv(out / "table3.csv", table3_csv_columns(t3))
    write_text(out / "table3.md", table3_markdown(t3, f"DG accuracy of the check points ({project.name})"))
    # trajectory and camera positions for plots and PLY
    traj = Trajectory(project.trajectory, project.field.frame)
    tt = np.arange(traj.t_start, traj.t_end, 0.5)
    track = traj._pos(tt)
    write_csv(out / "trajectory.csv", {"time": tt, "E": track[:, 0], "N": track[:, 1], "U": track[:, 2]})
    P = result.poses
    write_csv(out / "images.csv", {"image_id": P.image_ids, "camera_id": P.camera_ids,
                                   "time": P.exposure_time[P.exposure],
                                   "E": P.center[:, 0], "N": P.center[:, 1], "U": P.center[:, 2]})
    origin = np.round(np.nanmean(track, axis=0), 0)
    result.summary["ply_origin_enu_m"] = origin.tolist()
    if write_ply:
        check_ids = set(c.ids)
        colors = np.array([(0.9, 0.1, 0.1) if f else ((0.1, 0.65, 0.2) if p in check_ids else (0.15, 0.35, 0.85))
                           for p, f in zip(res.point_ids, res.flag, strict=True)]).reshape(-1, 3)
        from mmsba.report.ply import write_plys

        result.summary["ply"] = write_plys(out, res.xyz, colors, track, P.center, origin)
    write_json(out / "dg.json", result.summary)
    return out


def run_dg(project_dir: str | Path, calibration_path: str | Path, out: str | Path,
           cameras_path: str | Path | None = None, options: DGOptions | None = None,
           command: str = "dg", trajectory_path: str | Path | None = None) -> DGResult:
    """Load a project, georeference it (with ``trajectory_path`` instead of the project's trajectory,
    when given) and write the run folder ``out`` with provenance (whole or not at all:
    :mod:`mmsba.io.run_folder`). A run in which nothing could be measured is refused, not written."""
    from mmsba.georef.nothing_measured import refuse_if_nothing_measured
    from mmsba.io.run_folder import public_paths, staged_run_folder
    from mmsba.provenance import record_run

    opt = options or DGOptions(IntersectOptions())
    with staged_run_folder(out, inputs=[project_dir, calibration_path, cameras_path, trajectory_path]) as tmp:
        project = load_project(project_dir)
        if trajectory_path is not None:
            project = with_trajectory(project, trajectory_path)
        result = georeference(project, calibration_path, cameras_path, opt)
        result.summary["trajectory"] = str(trajectory_path) if trajectory_path else "project trajectory"
        refuse_if_nothing_measured(result, project_dir)
        write_dg(result, tmp, opt.write_ply)
        record_run(tmp, command, {"project": str(project_dir), "calibration": str(calibration_path),
                                  "cameras": str(cameras_path) if cameras_path else None,
                                  "trajectory": str(trajectory_path) if trajectory_path else None,
                                  **result.summary["options"]})
        result.summary = public_paths(result.summary)  # the PLY paths as they are after the rename
    return result
