"""`mmsba resect`: body poses with full covariances from the images that see control points (parsing only;
the work is :func:`mmsba.resection.run.run_resect`)."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command()
    def resect(
        project: Path = typer.Argument(..., help="project folder (control_points.csv, observations, trajectory.csv)"),
        calibration: Path = typer.Option(..., help="calibration.json: lever arms and boresights with covariances"),
        out: Path = typer.Option(Path("poses.csv"), help="output poses.csv (rejections, JSON and Markdown beside it)"),
        cameras: Path = typer.Option(None, help="cameras.json with the intrinsics to use (default: the project's)"),
        alpha: float = typer.Option(0.001, help="false-alarm rate of every chi-square test"),
        min_redundancy: int = typer.Option(2, help="least redundancy 2N-6 of an accepted resection (0 allows P3P)"),
        per_image: bool = typer.Option(False, help="resect each image alone instead of the whole rig exposure"),
        prediction_test: bool = typer.Option(True, help="reject poses that disagree with the trajectory's"),
        max_sigma_pos: float = typer.Option(2.0, help="reject poses with a position sigma above this (m)"),
        max_sigma_att: float = typer.Option(2.0, help="reject poses with an attitude sigma above this (deg)"),
        shared_control: str = typer.Option("exact", help="errors shared by many poses (control survey, "
                                                         "calibration): 'exact' (poses_shared.npz beside "
                                                         "poses.csv, carried by mmsba nav), 'inflate' (each "
                                                         "point's part x n) or 'independent'"),
    ) -> None:
        """Resect every rig exposure that sees >= 3 control points (generalized camera through the lever
        arms and boresights) into an IMU body pose with its 6x6 covariance (image noise, control survey
        and calibration propagated), rejecting bad resections with the reason.

        Example: mmsba resect sim/project --calibration calibration.json --cameras cameras.json --out poses.csv
        """
        from mmsba.resection.run import ResectOptions, run_resect

        with fail_cleanly():
            opt = ResectOptions(alpha=alpha, min_redundancy=min_redundancy, per_image=per_image,
                                prediction_test=prediction_test, max_sigma_pos_m=max_sigma_pos,
                                max_sigma_att_deg=max_sigma_att, shared_control=shared_control)
            with console.status("resecting"):
                r = run_resect(project, calibration, cameras, out, opt)
            c = r.counts
            console.print(f"{c['resected']} poses → {out}; {c['rejected']} rejected {c['rejected_by_reason']}, "
                          f"{c['measurements_dropped']} measurements dropped (see {out.stem}_rejections.csv)")
