"""`mmsba measure`: coded-target / board measurement of a folder of images into a project folder."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command()
    def measure(
        image_dir: Path = typer.Argument(..., help="folder of images (png, jpg, tif, ...); image id = file name stem"),
        field: Path = typer.Option(..., help="field.toml with a [targets] table (docs/targets.md)"),
        cameras: Path = typer.Option(..., help="cameras.json (the camera model used to undistort the edges)"),
        out: Path = typer.Option(..., help="project folder to write"),
        images: Path = typer.Option(None, help="images.csv giving each image's camera and time (optional)"),
        control_points: Path = typer.Option(None, help="control_points.csv (default: beside field.toml; boards: "
                                            "generated from the board)"),
        trajectory: Path = typer.Option(None, help="trajectory.csv to copy into the project (optional)"),
        sigma_px: float = typer.Option(1.0, help="sigma (px) of measurements without a fit sigma (board corners)"),
        jobs: int = typer.Option(1, help="worker processes over images"),
        camera_precision: Path = typer.Option(None, help="the cameras' parameter covariance (camera_precision.json "
                                              "of `mmsba field-ba`, or factory sigmas in that format): its "
                                              "effect is added to each point's covariance (docs/targets.md)"),
    ) -> None:
        """Detect, identify and measure the field's targets (ArUco/AprilTag marker centres or corners,
        chessboard or ChArUco corners) in every image; writes a project folder (images.csv,
        observations.csv with covariances, field, control points, cameras) and measure_report.json/.md.

        Example: mmsba measure sim/project/images --field sim/project/field.toml
        --cameras sim/project/cameras.json --images sim/project/images.csv --out measured
        """
        from rich.progress import Progress

        from mmsba.provenance import record_run
        from mmsba.targets.measure import measure_folder

        with fail_cleanly():
            with Progress(console=console, transient=True) as bar:
                task = bar.add_task("measuring images", total=None)
                summary = measure_folder(image_dir, field, cameras, out, images_csv=images,
                                         control_points=control_points, trajectory=trajectory, sigma_px=sigma_px,
                                         jobs=jobs, progress=lambda k, n: bar.update(task, completed=k, total=n),
                                         camera_precision=camera_precision)
            record_run(out, "measure", {"image_dir": str(image_dir), "field": str(field), "cameras": str(cameras),
                                        "images": str(images), "control_points": str(control_points),
                                        "trajectory": str(trajectory), "sigma_px": sigma_px, "jobs": jobs,
                                        "camera_precision": str(camera_precision)})
            i = summary["images"]
            console.print(f"{i['measured']}/{i['files']} images, {summary['observations']} measurements of "
                          f"{summary['points_measured']} points → {out} (report: measure_report.md)")
            if summary["images"]["measured"] == 0:
                raise typer.Exit(1)
