"""``mmsba nav``: raw IMU + GNSS to a smoothed trajectory.csv with sigmas (parsing only; the work is
:func:`mmsba.nav.pipeline.navigate_files`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli.common import fail_cleanly

ImuOpt = Annotated[Path, typer.Option("--imu", exists=True, dir_okay=False,
                                      help="IMU CSV: GPS-time CSV (gps_sow_s header) or raw CSV + .tag")]
GnssOpt = Annotated[Path, typer.Option("--gnss", exists=True, dir_okay=False, help="RTKLIB .pos solution")]
ConfigOpt = Annotated[Path | None, typer.Option("--config", exists=True, dir_okay=False,
                                                help="TOML navigation config (mmsba.nav.config.NavConfig)")]
OutOpt = Annotated[Path, typer.Option("--out", help="output trajectory.csv")]
PosesOpt = Annotated[Path | None, typer.Option("--pose-updates", exists=True, dir_okay=False,
                                               help="poses.csv of `mmsba resect`: body pose updates (6x6 cov)")]
ImagesOpt = Annotated[Path | None, typer.Option(
    "--image-updates", exists=True, dir_okay=False,
    help="observations.csv of a project: every control-point measurement a 2-D image update (tight feedback); "
         "needs --calibration")]
CalOpt = Annotated[Path | None, typer.Option("--calibration", exists=True, dir_okay=False,
                                             help="calibration.json (lever arms, boresights) for --image-updates")]
CamsOpt = Annotated[Path | None, typer.Option("--cameras", exists=True, dir_okay=False,
                                              help="cameras.json for --image-updates (default: the project's)")]
ProjOpt = Annotated[Path | None, typer.Option("--project", exists=True, file_okay=False,
                                              help="project folder of --image-updates (its images.csv, "
                                                   "control_points.csv, field.toml; default: the folder of "
                                                   "observations.csv)")]


def register(app: typer.Typer) -> None:
    """Add the ``nav`` command to ``app``."""

    @app.command("nav")
    def nav(imu: ImuOpt, gnss: GnssOpt, config: ConfigOpt = None,
            out: OutOpt = Path("trajectory.csv"), pose_updates: PosesOpt = None, image_updates: ImagesOpt = None,
            calibration: CalOpt = None, cameras: CamsOpt = None, project: ProjOpt = None) -> None:
        """Strapdown INS + loosely coupled EKF + RTS smoother.

        Writes OUT (smoothed, with sigmas), OUT_forward.csv and a JSON summary OUT.json. With
        --pose-updates, the resected body poses enter the filter as innovation-gated position + attitude
        updates at their exposure times (counts and rejections in OUT.json). With --image-updates
        (tight feedback), every control-point measurement of the project is a 2-D collinearity update through
        the intrinsics, boresight and lever arm, gated one by one (counts and rejections in OUT.json).

        Example (the real drive; raw IMU CSV with its .tag beside it):

        \b
        mmsba nav --imu ../shared/data/rtklibexplorer_drive_0708/imu_1934.csv \\
                  --gnss ../shared/data/rtklibexplorer_drive_0708/gnss_1934_sf.pos \\
                  --config benchmarks/configs/rtklibexplorer_drive_0708.toml --out trajectory.csv

        Tight feedback on a simulated survey:

        \b
        mmsba nav --imu sim/project/imu.csv --gnss sim/project/gnss.pos --config sim/project/nav.toml \\
                  --image-updates sim/project/observations.csv --calibration sim/truth/calibration.json \\
                  --cameras sim/truth/cameras.json --out trajectory.csv
        """
        from rich.console import Console
        from rich.markup import escape
        from rich.progress import Progress

        from mmsba.nav.config import NavConfig
        from mmsba.nav.image_updates import ImageUpdateFiles
        from mmsba.nav.pipeline import navigate_files

        console = Console(stderr=True)
        if image_updates is not None and calibration is None:
            raise typer.BadParameter("--image-updates needs the lever arms and boresights: give --calibration",
                                     param_hint="--calibration")
        images = None if image_updates is None else ImageUpdateFiles(image_updates, calibration, cameras, project)
        with fail_cleanly():
            cfg = NavConfig.from_toml(config) if config else NavConfig()
            with Progress(console=console, transient=True) as bar:
                tasks: dict[str, int] = {}

                def progress(stage: str, frac: float) -> None:
                    if stage not in tasks:
                        tasks[stage] = bar.add_task(stage, total=1.0)
                    bar.update(tasks[stage], completed=frac)

                summary = navigate_files(imu, gnss, cfg, out, progress, config or "navigation config",
                                         pose_updates=pose_updates, image_updates=images)
        for w in summary["input_warnings"]:
            console.print(f"[yellow]warning:[/yellow] {escape(w)}")
        console.print(f"wrote {summary['trajectory']} ({summary['epochs']} epochs, "
                      f"{summary['gnss_updates']} GNSS updates, {summary['wall_time_s']:.1f} s)")
        sep = summary["qc"]["separation"]
        if "error" not in sep:
            console.print(f"forward/backward separation: horizontal max {sep['horizontal_max_m']:.3f} m, NIS mean "
                          f"{sep['nis_mean']:.2f} (≈ 3 when consistent), {len(sep['flagged'])} interval(s) "
                          f"flagged; QC page {Path(out).with_name(Path(out).stem + '_qc.html')}")
        if image_updates is not None:
            console.print(f"image updates: {summary['image_updates']} applied, {summary['image_updates_rejected']} "
                          f"rejected by the gate (listed in {Path(out).with_suffix('.json')})")
