"""The `boresight` job: read a project and its EOPs, calibrate, write calibration.json and reports."""

from __future__ import annotations

from pathlib import Path

from mmsba.calibration.report import write_report
from mmsba.calibration.two_step import TwoStepOptions, two_step
from mmsba.io.calibration import write_calibration
from mmsba.io.eop import read_eop
from mmsba.io.errors import InputError
from mmsba.io.project import load_project
from mmsba.provenance import record_run
from mmsba.trajectory import Trajectory


def run_boresight(project_dir: str | Path, out: str | Path, eop_path: str | Path | None = None,
                  distance_m: float = 20.0, **options) -> dict:
    """Two-step calibration of a project folder; returns the summary written to out/summary.json."""
    project = load_project(project_dir)
    if project.trajectory is None:
        raise InputError(Path(project_dir) / "project.toml", "the project names no trajectory file",
                         column="files.trajectory")
    eop = read_eop(eop_path) if eop_path is not None else project.eop
    if eop is None:
        raise InputError(Path(project_dir) / "project.toml",
                         "no EOPs: run `mmsba field-ba` first or pass --eop", column="files.eop")
    unknown = [i for i in eop.image_ids if i not in set(project.images.ids)]
    if unknown:
        raise InputError(eop_path or project_dir, f"{len(unknown)} EOP image(s) not in images.csv, "
                         f"e.g. '{unknown[0]}'", column="image_id")
    opts = TwoStepOptions(**{k: v for k, v in options.items() if v is not None})
    traj = Trajectory(project.trajectory, project.field.frame, max_gap_s=opts.max_gap_s)
    cal, results = two_step(eop, project.images, traj, opts=opts)
    out = Path(out)
    write_calibration(out / "calibration.json", cal)
    summary = write_report(out, results, distance_m)
    record_run(out, "boresight", {"project": str(project_dir), "eop": str(eop_path), "method": "two-step",
                                  "distance_m": distance_m, **options})
    return summary
