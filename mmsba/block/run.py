"""`mmsba block-ba`: a project folder in, a run folder out (poses, points, check points, flagged
measurements, summary.json / summary.md, run.json)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from mmsba.adjust.tangent import body_pose_error_jacobian
from mmsba.block.adjust import BlockOptions, BlockResult, block_adjust
from mmsba.block.correction import corrected_trajectory
from mmsba.io.atomic import write_json, write_text
from mmsba.io.calibration import read_calibration
from mmsba.io.cameras import read_cameras
from mmsba.io.csvtable import write_csv
from mmsba.io.project import load_project
from mmsba.io.run_folder import staged_run_folder
from mmsba.io.trajectory import TrajectoryTable, write_trajectory
from mmsba.provenance import record_run
from mmsba.report.accuracy import check_point_errors, nees_summary, table3, table3_markdown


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


def run_block_ba(project_dir: str | Path, calibration_path: str | Path, cameras_path: str | Path, out: str | Path,
                 options: BlockOptions | None = None, progress=None) -> tuple[BlockResult, dict]:
    """Adjust the block and write the run folder ``out`` (whole or not at all)."""
    opts = options or BlockOptions()
    project = load_project(project_dir)
    cal = read_calibration(calibration_path)
    cams = read_cameras(cameras_path)
    res = block_adjust(project, cal, cams, opts, progress)
    frame = project.field.frame
    with staged_run_folder(out, inputs=[project_dir]) as tmp:
        tmp = Path(tmp)
        pos = np.array([p.t for p in res.world_from_body])
        R = np.array([p.R for p in res.world_from_body])
        geo = frame.geodetic_from_enu(pos)
        rpy = frame.rpy_from_world_rotation(geo[:, 0], geo[:, 1], R)
        sig = pose_parameter_sigmas(res)
        write_trajectory(tmp / "exposure_poses.csv", TrajectoryTable(res.state["times"], geo[:, 0], geo[:, 1],
                                                                     geo[:, 2], rpy, sig[:, :3], sig[:, 3:]))
        corrected, delta, _ = corrected_trajectory(res)
        write_trajectory(tmp / "trajectory.csv", corrected)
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
        summary = {"sigma0": res.sigma0, "redundancy": res.redundancy, "snooping_rounds": res.rounds,
                   "counts": res.counts, "seconds": res.seconds, "table3": t3, "nees": nees_summary(err),
                   "knot_spacing_s": opts.knot_spacing_s, "knots": len(res.knot_times),
                   "options": asdict(opts), "covariances": "a-priori variance factor (sigma0 not applied)",
                   "trajectory_correction": {
                       "epochs": len(corrected), "max_position_correction_m": float(np.abs(delta[:, :3]).max()),
                       "median_sigma_E_N_U_m": np.median(np.column_stack([corrected.sigma_enu]), axis=0).tolist()},
                   "median_pose_sigma": {"E_N_U_m": np.median(sig[:, :3], axis=0).tolist(),
                                         "roll_pitch_heading_deg": np.degrees(np.median(sig[:, 3:], axis=0)).tolist()}}
        write_json(tmp / "summary.json", summary)
        md = ["# Block bundle adjustment", "",
              f"{res.counts['exposures']} exposures, {res.counts['tie_points']} tie points, "
              f"{res.counts['control_points']} control points, {res.counts['check_points']} check points (free); "
              f"{res.counts['measurements_used']} measurements used, {res.counts['measurements_flagged']} flagged "
              f"in {res.rounds} rounds; sigma0 {res.sigma0:.3f} (redundancy {res.redundancy}); "
              f"{len(res.knot_times)} knots of the trajectory prior ({opts.knot_spacing_s:g} s).", "",
              table3_markdown(t3, "Check points (adjusted − surveyed)"),
              f"Mean NEES/3 of the check points: {summary['nees']['mean_nees']}", ""]
        write_text(tmp / "summary.md", "\n".join(md))
        record_run(tmp, "block-ba", {"project": str(project_dir), "calibration": str(calibration_path),
                                     "cameras": str(cameras_path)} | asdict(opts))
    return res, summary
