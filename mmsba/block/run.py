"""`mmsba block-ba`: a project folder in, a run folder out (poses, points, check points, flagged
measurements, summary.json / summary.md, run.json)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from mmsba.adjust.tangent import body_pose_error_jacobian, eop_jacobians
from mmsba.ba.report import camera_precision
from mmsba.block.adjust import BlockOptions, BlockResult, block_adjust
from mmsba.block.correction import corrected_trajectory
from mmsba.io.atomic import write_json, write_text
from mmsba.io.calibration import SystemCalibration, read_calibration, write_calibration
from mmsba.io.cameras import read_cameras, write_cameras
from mmsba.io.csvtable import write_csv
from mmsba.io.eop import EOPTable, write_eop
from mmsba.io.project import load_project
from mmsba.io.run_folder import staged_run_folder
from mmsba.io.trajectory import TrajectoryTable, write_trajectory
from mmsba.provenance import record_run
from mmsba.report.accuracy import (
    check_point_errors,
    joint_check_markdown,
    joint_check_test,
    nees_summary,
    table3,
    table3_markdown,
)


def pose_parameter_sigmas(result: BlockResult) -> np.ndarray:
    """(K, 6) sigmas of the adjusted exposures' E, N, U (m), roll, pitch, heading (rad): the pose blocks'
    tangent covariances through the Jacobian of the trajectory parameters."""
    st = result.state
    stats, blocks, nav = st["stats"], st["pose_blocks"], st["nav"]
    out = np.empty((len(blocks), 6))
    for k, b in enumerate(blocks):
        D = body_pose_error_jacobian(np.asarray(b), nav[k][2])
        C = D @ stats.cov("pose", k) @ D.T
        out[k] = np.sqrt(np.clip(np.diag(C), 0.0, None))
    return out


def photo_eop(result: BlockResult, image_ids: list[str]) -> EOPTable:
    """Adjusted EOPs (world_from_cam, OPK) of a photo block with their full 6×6 covariances (m, rad): the
    pose blocks are the cameras' own (body = camera)."""
    st = result.state
    P = np.array([np.asarray(st["pose_blocks"][k]) for k in st["image_exposure"]])
    J = eop_jacobians(P)
    cov = np.array([J[n] @ st["stats"].cov("pose", k) @ J[n].T for n, k in enumerate(st["image_exposure"])])
    return EOPTable.from_poses(image_ids, [result.world_from_body[k] for k in st["image_exposure"]],
                               cov=0.5 * (cov + np.swapaxes(cov, 1, 2)))


def control_residuals(result: BlockResult, project) -> dict:
    """Per control point: adjusted − surveyed (m), the adjusted sigmas, and the RMS image residual (px) of its
    measurements; the table `control_residuals.csv` holds."""
    cp = project.control_points
    idx = {p: i for i, p in enumerate(result.point_ids)}
    obs, rpx = project.observations, result.state["residual_px"]
    rows = {"point_id": [], "dE": [], "dN": [], "dU": [], "sigma_E": [], "sigma_N": [], "sigma_U": [], "images": [],
            "image_rms_px": []}
    for j, p in enumerate(cp.ids):
        if cp.role[j] != "control" or p not in idx:
            continue
        i = idx[p]
        m = np.array([q == p for q in obs.point_ids]) & np.isfinite(rpx[:, 0])
        rows["point_id"].append(p)
        for a, c in enumerate("ENU"):
            rows[f"d{c}"].append(float(result.point_xyz[i, a] - cp.xyz[j, a]))
            rows[f"sigma_{c}"].append(float(np.sqrt(result.point_cov[i, a, a])))
        rows["images"].append(int(m.sum()))
        rows["image_rms_px"].append(float(np.sqrt(np.mean(np.sum(rpx[m] ** 2, 1)))) if m.any() else float("nan"))
    return rows


def calibration_changes(prior: SystemCalibration, refined: SystemCalibration) -> dict:
    """Per refined camera: lever arm (m) and its change, the boresight's change as a small rotation about the
    camera's own axes (deg), with the prior's and the refined sigmas (lever m; rotation about the camera's
    axes deg: no gimbal lock)."""
    from mmsba.geometry.rotations import log_so3

    out = {}
    for c in refined.meta.get("refined_cameras", []):
        a, b = prior.cameras[c], refined.cameras[c]
        dth = log_so3(a.body_from_cam.R.T @ b.body_from_cam.R)  # camera frame
        out[c] = {"lever_arm_m": b.lever_arm.tolist(), "lever_change_m": (b.lever_arm - a.lever_arm).tolist(),
                  "lever_sigma_prior_m": a.sigma[:3].tolist(), "lever_sigma_m": b.sigma[:3].tolist(),
                  "boresight_change_cam_deg": np.degrees(dth).tolist(),
                  "boresight_sigma_prior_cam_deg": np.degrees(a.rotation_sigma_cam).tolist(),
                  "boresight_sigma_cam_deg": np.degrees(b.rotation_sigma_cam).tolist()}
    return out


def _details_markdown(res: BlockResult, extra: dict, photo: bool) -> list[str]:
    """summary.md's variance components, refined intrinsics, GPS residuals and flagged measurements."""
    from scipy import stats

    md = ["## Variance components (σ0 per group of observations)", "",
          "A group's σ0 well away from 1 (outside its 99 % interval) says its stated sigma is that factor off.",
          "", "| group | rows | redundancy | σ0 | 99 % interval |", "|---|---|---|---|---|"]
    for name, v in res.counts.get("variance_components", {}).items():
        r = v["redundancy"]
        lo, hi = (np.sqrt(stats.chi2.ppf([0.005, 0.995], r) / r) if r >= 1 else (np.nan, np.nan))
        flag = " **off**" if r >= 1 and not lo <= v["sigma0"] <= hi else ""
        band = f"{lo:.2f}–{hi:.2f}" if r >= 1 else "— (redundancy < 1)"
        md.append(f"| {name} | {v['rows']} | {r:.1f} | {v['sigma0']:.2f}{flag} | {band} |")
    md.append("")
    vce = extra.get("variance_component_estimation")
    if vce:
        fac = res.counts.get("variance_component_factors", {})
        md += [f"Variance components estimated ({len(vce)} adjustments"
               + ("" if res.counts.get("variance_components_converged", True) else ", **not converged**")
               + "): every sigma of a group is the stated one × its factor, and the covariances above use them.",
               "", "| group | factor |", "|---|---|"]
        md += [f"| {k} | {v:.3f} |" for k, v in fac.items()] + [""]
    if extra.get("calibration"):
        md += ["## Lever arms and boresights refined (calibration.json: prior, cross covariances kept)", "",
               "Change = refined − prior; the boresight's as a small rotation about the camera's own x, y, z axes. "
               "σ: prior → refined.", "",
               "| camera | lever arm change x, y, z (mm) | σ (mm) | boresight change x, y, z (°) | σ (°) |",
               "|---|---|---|---|---|"]
        for c, v in extra["calibration"].items():
            dl, dr = np.array(v["lever_change_m"]) * 1e3, v["boresight_change_cam_deg"]
            sl0, sl = np.array(v["lever_sigma_prior_m"]) * 1e3, np.array(v["lever_sigma_m"]) * 1e3
            sr0, sr = v["boresight_sigma_prior_cam_deg"], v["boresight_sigma_cam_deg"]
            md.append(f"| {c} | {dl[0]:+.1f}, {dl[1]:+.1f}, {dl[2]:+.1f} | "
                      + ", ".join(f"{x:.1f}→{y:.1f}" for x, y in zip(sl0, sl, strict=True))
                      + f" | {dr[0]:+.4f}, {dr[1]:+.4f}, {dr[2]:+.4f} | "
                      + ", ".join(f"{x:.4f}→{y:.4f}" for x, y in zip(sr0, sr, strict=True)) + " |")
        md.append("")
    elif extra.get("calibration_held_with_covariance"):
        md += ["**The lever arms and boresights were held (calibration.json) although it states their "
               "covariances: that uncertainty is in none of the sigmas here. `--refine-calibration` takes it in "
               "(and refines them).**", ""]
    for cam, prec in extra.get("camera_precision", {}).items():
        md += [f"## Refined intrinsics of {cam} (a-priori sigmas)", "", "| parameter | value | σ |", "|---|---|---|"]
        md += [f"| {k} | {v['value']:.6g} | {v['sigma']:.3g} |" for k, v in prec["parameters"].items()]
        md.append("")
    if photo and "position_priors_rms_m" in extra:
        e, n, u = extra["position_priors_rms_m"]
        md += [f"GPS position priors, adjusted − GPS RMS: E {e:.3f}, N {n:.3f}, U {u:.3f} m "
               "(position_prior_residuals.csv).", ""]
    fl = res.flagged
    if fl:
        by = {}
        for f in fl:
            by[(f["role"], f["reason"])] = by.get((f["role"], f["reason"]), 0) + 1
        md += [f"## Flagged measurements: {len(fl)} (flagged.csv)", "",
               "; ".join(f"{n} {role} ({why})" for (role, why), n in sorted(by.items())), "",
               "| round | image | point | role | w | reason |", "|---|---|---|---|---|---|"]
        for f in sorted(fl, key=lambda f: -(f["w"] if np.isfinite(f["w"]) else 0))[:20]:
            md.append(f"| {f['round']} | {f['image_id']} | {f['point_id']} | {f['role']} | {f['w']:.1f} | "
                      f"{f['reason']} |")
        if len(fl) > 20:
            md.append(f"| … | {len(fl) - 20} more in flagged.csv | | | | |")
        md.append("")
    md += [f"**{w}**" for w in block_warnings(res)] + ([""] if block_warnings(res) else [])
    return md


#: more flagged measurements than this fraction is more than blunders explain
SUSPECT_FLAGGED_FRACTION = 0.05


def block_warnings(res: BlockResult) -> list[str]:
    """What a user must read before trusting the block: snooping out of rounds, a flagged share beyond what
    blunders explain (a start too far off: parts of the block may sit in a wrong solution)."""
    out = []
    if res.counts.get("snooping_rounds_exhausted"):
        out.append(f"Data snooping stopped at --max-rounds ({res.rounds}) with measurements still above the "
                   "critical value: raise --max-rounds.")
    n, f = res.counts.get("measurements", 0), res.counts.get("measurements_flagged", 0)
    if n and f > SUSPECT_FLAGGED_FRACTION * n:
        out.append(f"{100 * f / n:.0f} % of the measurements were flagged, more than blunders explain: the start "
                   "values were probably too far off (few control points or passes) and parts of the block may "
                   "sit in a wrong solution; check the control residuals and the check points before use.")
    return out


def run_block_ba(project_dir: str | Path, calibration_path: str | Path | None, cameras_path: str | Path | None,
                 out: str | Path, options: BlockOptions | None = None, progress=None,
                 variance_components: bool = False) -> tuple[BlockResult, dict]:
    """Adjust the block and write the run folder ``out`` (whole or not at all). A photo block (no trajectory:
    images-to-project) needs neither calibration nor cameras (the project's cameras.json).
    ``variance_components``: re-weight the photo block's groups until their σ0 are 1
    (:mod:`mmsba.block.variance`); the estimated sigmas are reported."""
    opts = options or BlockOptions()
    project = load_project(project_dir)
    photo = project.trajectory is None and project.trajectory_cov is None
    if calibration_path is None and not photo:
        raise ValueError("block BA: a project with a trajectory needs --calibration (lever arms and boresights)")
    cal = read_calibration(calibration_path) if calibration_path is not None else None
    cams = read_cameras(cameras_path) if cameras_path is not None else project.cameras
    vce = None
    if variance_components:
        from mmsba.block.variance import adjust_with_variance_components

        if not photo:
            raise ValueError("block BA: --variance-components is implemented for a block of photos only")
        res, project, vce = adjust_with_variance_components(project, cams, opts, progress=progress)
    else:
        res = block_adjust(project, cal, cams, opts, progress)
    frame = project.field.frame
    with staged_run_folder(out, inputs=[project_dir]) as tmp:
        tmp = Path(tmp)
        extra: dict = {} if vce is None else {"variance_component_estimation": vce}
        if photo:
            eop = photo_eop(res, project.images.ids)
            write_eop(tmp / "eop.csv", eop)
            write_cameras(tmp / "cameras.json", res.state["cameras"])
            if res.state["camera_cov"]:
                cm = res.state["cameras"]
                prec = {c: camera_precision(cm[c].param_names, cm[c].params, *ic)
                        for c, ic in res.state["camera_cov"].items()}
                write_json(tmp / "camera_precision.json", prec)
                extra["camera_precision"] = prec
            cr = control_residuals(res, project)
            write_csv(tmp / "control_residuals.csv", cr)
            extra["control_residuals"] = cr
            extra["median_eop_sigma"] = {"X_Y_Z_m": np.median(eop.sigma[:, :3], axis=0).tolist(),
                                         "omega_phi_kappa_deg": np.degrees(np.median(eop.sigma[:, 3:], 0)).tolist()}
            pp = project.position_priors
            if pp is not None:
                ei = eop.index()
                d = np.array([eop.center[ei[i]] for i in pp.image_ids]) - pp.xyz
                write_csv(tmp / "position_prior_residuals.csv",
                          {"image_id": pp.image_ids, "dE": d[:, 0], "dN": d[:, 1], "dU": d[:, 2],
                           "sigma_E": pp.sigma[:, 0], "sigma_N": pp.sigma[:, 1], "sigma_U": pp.sigma[:, 2]})
                extra["position_priors_rms_m"] = np.sqrt(np.mean(d**2, axis=0)).tolist()
        else:
            pos = np.array([p.t for p in res.world_from_body])
            R = np.array([p.R for p in res.world_from_body])
            geo = frame.geodetic_from_enu(pos)
            rpy = frame.rpy_from_world_rotation(geo[:, 0], geo[:, 1], R)
            sig = pose_parameter_sigmas(res)
            write_trajectory(tmp / "exposure_poses.csv", TrajectoryTable(res.state["times"], geo[:, 0], geo[:, 1],
                                                                         geo[:, 2], rpy, sig[:, :3], sig[:, 3:]))
            corrected, delta, _ = corrected_trajectory(res)
            write_trajectory(tmp / "trajectory.csv", corrected)
            extra["knot_spacing_s"] = opts.knot_spacing_s
            extra["knots"] = len(res.knot_times)
            extra["trajectory_correction"] = {
                "epochs": len(corrected), "max_position_correction_m": float(np.abs(delta[:, :3]).max()),
                "median_sigma_E_N_U_m": np.median(np.column_stack([corrected.sigma_enu]), axis=0).tolist()}
            extra["median_pose_sigma"] = {"E_N_U_m": np.median(sig[:, :3], axis=0).tolist(),
                                          "roll_pitch_heading_deg": np.degrees(np.median(sig[:, 3:], axis=0)).tolist()}
            refined = res.state.get("calibration")
            if refined is not None:
                write_calibration(tmp / "calibration.json", refined)
                extra["calibration"] = calibration_changes(cal, refined)
            elif any(c.covariance is not None for c in cal.cameras.values()):
                extra["calibration_held_with_covariance"] = True
        ps = np.sqrt(np.einsum("nii->ni", res.point_cov))
        write_csv(tmp / "points.csv", {"point_id": res.point_ids, "role": res.point_role, "E": res.point_xyz[:, 0],
                                       "N": res.point_xyz[:, 1], "U": res.point_xyz[:, 2], "sigma_E": ps[:, 0],
                                       "sigma_N": ps[:, 1], "sigma_U": ps[:, 2]})
        fl = res.flagged
        write_csv(tmp / "flagged.csv", {"round": [f["round"] for f in fl], "image_id": [f["image_id"] for f in fl],
                                        "point_id": [f["point_id"] for f in fl], "role": [f["role"] for f in fl],
                                        "w": [f["w"] for f in fl], "reason": [f["reason"] for f in fl]})
        n_rays = np.zeros(len(res.point_ids))
        err = check_point_errors(res.point_ids, res.point_xyz, res.point_cov, np.full(len(res.point_ids), np.nan),
                                 n_rays, [""] * len(res.point_ids), project.control_points)
        t3 = table3(err)
        write_csv(tmp / "check_points.csv", {"point_id": err.ids, "dE": err.d[:, 0], "dN": err.d[:, 1],
                                             "dU": err.d[:, 2], "nees_3": err.nees})
        joint = None
        if len(err) and "stats" in res.state:  # the check points against their joint covariance (+ survey)
            joint = joint_check_test(err.d, res.joint_point_covariance(err.ids), err.sigma_survey)
            joint.pop("eigenvalues")
        rpx = res.state["residual_px"]
        used = np.isfinite(rpx[:, 0])
        summary = {"block": "photos (position priors)" if photo else "rig with the trajectory's error chain",
                   "sigma0": res.sigma0, "redundancy": res.redundancy, "snooping_rounds": res.rounds,
                   "counts": res.counts, "seconds": res.seconds, "table3": t3, "nees": nees_summary(err),
                   "check_points_joint": joint,
                   "image_residual_rms_px": float(np.sqrt(np.mean(np.sum(rpx[used] ** 2, 1)))) if used.any() else None,
                   "options": asdict(opts), "covariances": "a-priori variance factor (sigma0 not applied)",
                   "warnings": block_warnings(res)} | extra
        write_json(tmp / "summary.json", summary)
        what = (f"{len(project.images)} images" if photo else f"{res.counts['exposures']} exposures")
        md = ["# Block bundle adjustment", "",
              f"{what}, {res.counts['tie_points']} tie points, "
              f"{res.counts['control_points']} control points, {res.counts['check_points']} check points (free); "
              f"{res.counts['measurements_used']} measurements used, {res.counts['measurements_flagged']} flagged "
              f"in {res.rounds} rounds; sigma0 {res.sigma0:.3f} (redundancy {res.redundancy})"
              + ("" if photo else f"; {len(res.knot_times)} knots of the trajectory prior ({opts.knot_spacing_s:g} s)")
              + ".", ""]
        if photo:
            md += [f"Position priors (GPS): {res.counts['position_priors']}; image residual RMS "
                   f"{summary['image_residual_rms_px']:.2f} px.", ""]
            if extra["control_residuals"]["point_id"]:
                md += ["## Control points (adjusted − surveyed)", "",
                       "| point | dE (m) | dN (m) | dU (m) | σE | σN | σU | images | image RMS (px) |",
                       "|---|---|---|---|---|---|---|---|---|"]
                c = extra["control_residuals"]
                for k, p in enumerate(c["point_id"]):
                    md.append(f"| {p} | {c['dE'][k]:+.3f} | {c['dN'][k]:+.3f} | {c['dU'][k]:+.3f} | "
                              f"{c['sigma_E'][k]:.3f} | {c['sigma_N'][k]:.3f} | {c['sigma_U'][k]:.3f} | "
                              f"{c['images'][k]} | {c['image_rms_px'][k]:.2f} |")
                md.append("")
        nees = summary["nees"]["mean_nees"]
        md += [table3_markdown(t3, "Check points (adjusted − surveyed)"),
               f"Mean NEES/3 of the check points: {nees:.2f}" if nees is not None else "", ""]
        md += joint_check_markdown(joint)
        md += _details_markdown(res, extra, photo)
        write_text(tmp / "summary.md", "\n".join(md))
        record_run(tmp, "block-ba", {"project": str(project_dir), "calibration": str(calibration_path),
                                     "cameras": str(cameras_path)} | asdict(opts))
    return res, summary
