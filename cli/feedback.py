"""`mmsba feedback`: the GNSS-outage workflow with control-point feedback (parsing only; the work is
:func:`mmsba.pipelines.feedback.run_feedback`)."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command()
    def feedback(
        project: Path = typer.Argument(..., help="project folder whose project.toml names imu, gnss (and nav_config)"),
        calibration: Path = typer.Option(..., help="calibration.json: lever arms and boresights with covariances"),
        out: Path = typer.Option(..., help="output folder"),
        cameras: Path = typer.Option(None, help="cameras.json with the intrinsics to use (default: the project's)"),
        baselines: str = typer.Option("without,zupt-nhc", help="rows without feedback, comma separated: without "
                                                               "(pure INS smoothing, Table 4), zupt-nhc"),
        sweep: str = typer.Option("", help="control-point density sweep: spacings in metres, e.g. 10,20,50; "
                                           "'sparse' adds a network where no exposure sees more than 2 control points"),
        mode: str = typer.Option("loose", help="loose: resected exposures as pose updates (the paper); tight: every "
                                               "control-point measurement a 2-D image update of the filter"),
        open_sky: Path = typer.Option(None, help="DG run folder of an open-sky survey, for the with / open-sky ratio"),
        alpha: float = typer.Option(0.001, help="false-alarm rate of the resection's statistical tests"),
        per_image: bool = typer.Option(False, help="resect single images (the paper) instead of whole rig "
                                                   "exposures"),
        max_range: float = typer.Option(9.0, help="DG: use only rays shorter than this (m), the two nearest at least"),
        pass_gap: float = typer.Option(20.0, help="DG: use each point's best pass (rays split at gaps above this, s)"),
        workers: int = typer.Option(2, min=1, help="processes: 2 georeferences the rows without feedback beside "
                                    "the feedback loop, 1 does it in turn (same results)"),
    ) -> None:
        """Navigation without feedback → DG; resection on control points → navigation with the poses as
        updates → DG; the report with the paper's Tables 4, 5 and 6 side by side.

        Writes OUT/without/, OUT/zupt-nhc/, OUT/with/ (DG run folders), OUT/poses.csv, OUT/trajectory.csv
        (the corrected trajectory and its error chain), OUT/report/feedback.html, OUT/feedback.json.

        Example: mmsba feedback sim-survey/project --calibration calib/calibration.json \\
                 --cameras calib/cameras.json --sweep 10,20,50 --out feedback
        (tight: ... --mode tight --sweep 20,50,sparse --out feedback-tight)
        """
        from dataclasses import replace

        from mmsba.pipelines.feedback import MODES, FeedbackOptions, parse_spacings, run_feedback

        if mode not in MODES:
            raise typer.BadParameter(f"choose from {', '.join(MODES)}, not {mode!r}", param_hint="--mode")
        with fail_cleanly():
            tokens = [x.strip() for x in sweep.split(",") if x.strip()]
            opt = FeedbackOptions(baselines=tuple(b.strip() for b in baselines.split(",") if b.strip()),
                                  sweep_spacings_m=parse_spacings(",".join(x for x in tokens if x != "sparse")),
                                  sweep_sparse="sparse" in tokens, open_sky=open_sky, workers=workers, mode=mode)
            opt.resect = replace(opt.resect, alpha=alpha, per_image=per_image)
            opt.dg = replace(opt.dg, max_range_m=max_range, pass_gap_s=pass_gap)
            r = run_feedback(project, calibration, cameras, out, opt, log=lambda m: console.log(m))
            s = r.summary
            for row in s["rows"].values():
                rms = row["table3"]["rows"]["RMS"]
                console.print(f"{row['label']}: {row['table3']['number']} check points, 3D RMS {rms['3D']:.3f} m, "
                              f"mean NEES {row['nees']['mean_nees']:.2f}")
            console.print(f"report: {out}/report/feedback.html; summary: {out}/feedback.json")
