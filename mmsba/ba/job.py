"""The `field-ba` job: a project folder in, the adjustment's output folder out (used by the CLI and
the demo)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from mmsba.ba.adjust import AdjustOptions, IntrinsicsGroups
from mmsba.ba.degenerate import DegenerateAdjustmentError, cameras_without_images
from mmsba.ba.pipeline import FieldBAOptions, run_field_ba
from mmsba.ba.project import field_data_from_project
from mmsba.ba.report import write_field_ba
from mmsba.io.errors import InputError
from mmsba.io.project import load_project
from mmsba.io.run_folder import staged_run_folder
from mmsba.provenance import record_run

GROUPS = ("focal", "principal_point", "radial", "decentering")


def field_ba_job(project_dir: str | Path, out: str | Path, fixed_groups: set[str] | None = None,
                 datum: str = "control", snooping: bool = True, alpha: float = 0.001,
                 australis: str | Path | None = None, pixel_size_mm: float = 0.00345, threads: int | None = None,
                 progress: Callable[[str], None] | None = None, log: Callable[[str], None] | None = None,
                 robust_start: bool = True) -> dict:
    """Adjust a project's calibration field and write eop.csv, cameras.json, reports and summary into the
    run folder ``out`` (whole or not at all, checked before the adjustment: :mod:`mmsba.io.run_folder`);
    returns the summary. ``fixed_groups``: self-calibration groups held at their values; ``robust_start``: the
    snooping starts with a robust adjustment that removes gross blunders at once (:mod:`mmsba.ba.snooping`)."""
    with staged_run_folder(out, inputs=[project_dir, australis]) as tmp:
        return _field_ba(project_dir, tmp, fixed_groups, datum, snooping, alpha, australis, pixel_size_mm,
                         threads, progress, log, robust_start)


def _field_ba(project_dir, out: Path, fixed_groups, datum, snooping, alpha, australis, pixel_size_mm, threads,
              progress, log, robust_start) -> dict:
    fixed = set(fixed_groups or ())
    bad = fixed - set(GROUPS)
    if bad:
        raise ValueError(f"unknown intrinsic group(s): {', '.join(sorted(bad))}")
    groups = IntrinsicsGroups(**{g: g not in fixed for g in GROUPS})
    proj = load_project(project_dir)
    data, ids, start = field_data_from_project(proj)
    if australis is not None:
        from mmsba.ba.australis import camera_from_australis, read_australis

        for name, a in read_australis(australis).items():
            if name not in ids.camera:
                raise InputError(australis, f"camera '{name}' is not in the project's cameras.json", column=name)
            cam, fit = camera_from_australis(a, "FULL_OPENCV", ids.camera[name])
            data.cameras[ids.camera[name]] = cam
            if log:
                log(f"{name}: Australis → FULL_OPENCV, largest fit residual {fit:.3f} px")
    opts = FieldBAOptions(adjust=AdjustOptions(intrinsics=groups, datum=datum, num_threads=threads, progress=progress),
                          snooping=snooping, robust_start=robust_start, alpha=alpha)
    fb = run_field_ba(data, opts, start_poses=start)
    files = data.meta.get("files", {})
    blind = cameras_without_images(data, set(fb.result.eop), fb.resection.failed)
    if blind:
        inv_cam = {v: k for k, v in ids.camera.items()}
        raise DegenerateAdjustmentError(
            "camera(s) without an adjusted image, so without intrinsics in cameras.json: "
            + "; ".join(f"{inv_cam[c]}: {why}" for c, why in blind.items())
            + f". Nothing written; check their images' control points ("
            f"{files.get('control_points', 'control_points.csv')}) and the intrinsics ("
            f"{files.get('cameras', 'cameras.json')})")
    if log and fb.start_poses_not_used:
        k, v = next(iter(fb.start_poses_not_used.items()))
        log(f"warning: {len(fb.start_poses_not_used)} start pose(s) of {files.get('eop', 'eop.csv')} "
            f"put their control points more than {opts.resection_max_error_px:g} px from the measurements "
            f"(e.g. {k}: {v:.0f} px RMS); their resection was used instead")
    if log and fb.counts["images_adjusted"] < fb.counts["images"] / 2:
        log(f"warning: only {fb.counts['images_adjusted']} of {fb.counts['images']} images adjusted (why the others "
            "not: summary.json, resection_failed and counts)")
    summary = write_field_ba(out, data, fb, ids, pixel_size_mm=pixel_size_mm)
    record_run(out, "field-ba", {"project": str(project_dir), "datum": datum, "fix": sorted(fixed),
                                 "snooping": snooping, "robust_start": robust_start, "alpha": alpha,
                                 "australis": str(australis)})
    return summary
