"""The `boresight` job: read a project and its EOPs, calibrate, write calibration.json and reports."""

from __future__ import annotations

from pathlib import Path

from mmsba.calibration.one_step import OneStepOptions, one_step
from mmsba.calibration.plausibility import DEFAULT_MAX_RATIO, spread_verdicts
from mmsba.calibration.report import write_report
from mmsba.calibration.two_step import TwoStepOptions, two_step
from mmsba.io.calibration import write_calibration
from mmsba.io.cameras import read_cameras, write_cameras
from mmsba.io.eop import read_eop
from mmsba.io.errors import InputError
from mmsba.io.project import load_project
from mmsba.provenance import record_run
from mmsba.trajectory import Trajectory


def run_boresight(project_dir: str | Path, out: str | Path, eop_path: str | Path | None = None,
                  distance_m: float = 20.0, method: str = "two-step", pose: str = "prior",
                  cameras_path: str | Path | None = None, max_spread_ratio: float = DEFAULT_MAX_RATIO,
                  log=None, **options) -> dict:
    """Calibrate a project folder; returns the summary written to out/summary.json.

    ``method="two-step"``: the paper's Eq. (2)/(3) from the EOPs. ``method="one-step"``: the rig bundle
    adjustment, started from the two-step result, with both set side by side in the report; it starts
    from the intrinsics of ``cameras_path`` (e.g. the field adjustment's cameras.json), else the
    project's, self-calibrates them with the rig and writes them to out/cameras.json.

    A camera whose per-image estimates disagree more than ``max_spread_ratio`` times their sigmas is
    refused (:mod:`mmsba.calibration.plausibility`; nothing written); a failed chi-square test of the
    spread below that is a warning, passed to ``log`` and written in the report.
    """
    if method not in ("two-step", "one-step"):
        raise ValueError(f"unknown method '{method}' (two-step | one-step)")
    project = load_project(project_dir)
    if project.trajectory is None:
        raise InputError(Path(project_dir) / "project.toml", "the project names no trajectory file",
                         column="files.trajectory")
    eop = read_eop(eop_path) if eop_path is not None else project.eop
    if eop is None:
        raise InputError(Path(project_dir) / "project.toml",
                         "no EOPs: run `mmsba field-ba` first or pass --eop", column="files.eop")
    eop_file = Path(eop_path) if eop_path is not None else Path(project_dir) / project.meta["files"]["eop"]
    if not len(eop):
        raise InputError(eop_file, "no EOP rows: the calibration needs the adjusted poses of the images")
    unknown = [i for i in eop.image_ids if i not in set(project.images.ids)]
    if unknown:
        raise InputError(eop_path or project_dir, f"{len(unknown)} EOP image(s) not in images.csv, "
                         f"e.g. '{unknown[0]}'", column="image_id")
    opts = TwoStepOptions(**{k: v for k, v in options.items() if v is not None})
    traj = Trajectory(project.trajectory, project.field.frame, max_gap_s=opts.max_gap_s)
    common = _principal_point_common(eop_file.parent / "camera_precision.json")
    cal, results = two_step(eop, project.images, traj, opts=opts, common_rotation_cov=common)
    warnings = spread_verdicts(results, max_spread_ratio, str(eop_file))
    for w in warnings:
        if log:
            log(f"warning: spread test failed: {w}")
    out = Path(out)
    if method == "two-step":
        write_calibration(out / "calibration.json", cal)
        summary = write_report(out, results, distance_m, warnings=warnings)
    else:
        cameras_file = Path(cameras_path) if cameras_path is not None else (
            Path(project_dir) / project.meta["files"]["cameras"])
        cameras = read_cameras(cameras_path) if cameras_path is not None else project.cameras
        one = one_step(cameras, project.images, project.observations, project.sigma_px(),
                       project.control_points, traj, {c: k.body_from_cam for c, k in cal.cameras.items()},
                       OneStepOptions(pose=pose, tau_pos_s=opts.tau_pos_s, tau_att_s=opts.tau_att_s,
                                      max_gap_s=opts.max_gap_s, max_sigma0=max_spread_ratio),
                       sources={"cameras": str(cameras_file), "eop": str(eop_file)})
        write_calibration(out / "calibration.json", one.calibration)
        write_cameras(out / "cameras.json", one.cameras)
        write_calibration(out / "calibration_two_step.json", cal)
        summary = write_report(out, results, distance_m, one_step=one, warnings=warnings)
    record_run(out, "boresight", {"project": str(project_dir), "eop": str(eop_path), "method": method,
                                  "cameras": str(cameras_path),
                                  "pose": pose, "distance_m": distance_m, "max_spread_ratio": max_spread_ratio,
                                  **options})
    return summary


def _principal_point_common(path: Path) -> dict | None:
    """Per camera, the rotation covariance of its principal-point uncertainty, from the field
    adjustment's camera_precision.json (beside its eop.csv), or None when there is none."""
    import json

    import numpy as np

    from mmsba.calibration.two_step import principal_point_rotation_cov

    if not path.is_file():
        import warnings

        warnings.warn(f"no {path}: the boresight sigmas leave out the principal-point uncertainty", stacklevel=2)
        return None
    out = {}
    for cid, d in json.loads(path.read_text()).items():
        p = d["parameters"]
        if not {"cx", "cy"} <= set(p):
            continue
        order = d.get("correlation_order", [])
        rho = 0.0
        if "cx" in order and "cy" in order:
            rho = d["correlation"][order.index("cx")][order.index("cy")]
        sx, sy = p["cx"]["sigma"], p["cy"]["sigma"]

        def value(name: str, d=d, p=p):
            return p[name]["value"] if name in p else d.get("fixed", {}).get(name)

        fx = value("fx") if value("fx") is not None else value("f")
        fy = value("fy") if value("fy") is not None else value("f")
        cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
        out[cid] = principal_point_rotation_cov(fx, fy, cov)
    return out
