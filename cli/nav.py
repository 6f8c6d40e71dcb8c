"""``mmsba nav``: raw IMU + GNSS to a smoothed trajectory.csv with sigmas (parsing only; the work is
:func:`mmsba.nav.pipeline.navigate_files`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

ImuOpt = Annotated[Path, typer.Option("--imu", exists=True, dir_okay=False,
                                      help="IMU CSV: GPS-time CSV (gps_sow_s header) or raw CSV + .tag")]
GnssOpt = Annotated[Path, typer.Option("--gnss", exists=True, dir_okay=False, help="RTKLIB .pos solution")]
ConfigOpt = Annotated[Path | None, typer.Option("--config", exists=True, dir_okay=False,
                                                help="TOML navigation config (mmsba.nav.config.NavConfig)")]
OutOpt = Annotated[Path, typer.Option("--out", help="output trajectory.csv")]
PosesOpt = Annotated[Path | None, typer.Option("--pose-updates", exists=True, dir_okay=False,
                                               help="poses.csv of `mmsba resect`: body pose updates (6x6 cov)")]


def register(app: typer.Typer) -> None:
    """Add the ``nav`` command to ``app``."""

    @app.command("nav")
    def nav(imu: ImuOpt, gnss: GnssOpt, config: ConfigOpt = None,
            out: OutOpt = Path("trajectory.csv"), pose_updates: PosesOpt = None) -> None:
        """Strapdown INS + loosely coupled EKF + RTS smoother.

        Writes OUT (smoothed, with sigmas), OUT_forward.csv and a JSON summary OUT.json. With
        --pose-updates, the resected body poses enter the filter as innovation-gated position + attitude
        updates at their exposure times (counts and rejections in OUT.json).

        Example (the real drive; raw IMU CSV with its .tag beside it):

        \b
        mmsba nav --imu ../shared/data/rtklibexplorer_drive_0708/imu_1934.csv \\
                  --gnss ../shared/data/rtklibexplorer_drive_0708/gnss_1934_sf.pos \\
                  --config benchmarks/configs/rtklibexplorer_drive_0708.toml --out trajectory.csv
        """
        from rich.console import Console
        from rich.progress import Progress

        from mmsba.io.errors import InputError
        from mmsba.nav.config import NavConfig
        from mmsba.nav.pipeline import navigate_files

        console = Console(stderr=True)
        try:
            cfg = NavConfig.from_toml(config) if config else NavConfig()
            with Progress(console=console, transient=True) as bar:
                tasks: dict[str, int] = {}

                def progress(stage: str, frac: float) -> None:
                    if stage not in tasks:
                        tasks[stage] = bar.add_task(stage, total=1.0)
                    bar.update(tasks[stage], completed=frac)

                summary = navigate_files(imu, gnss, cfg, out, progress, pose_updates)
        except InputError as e:
            console.print(f"[red]mmsba nav failed:[/red] {e}")
            raise typer.Exit(code=2) from None
        except (ValueError, OSError) as e:
            console.print(f"[red]mmsba nav failed:[/red] {e}")
            raise typer.Exit(code=1) from None
        console.print(f"wrote {summary['trajectory']} ({summary['epochs']} epochs, "
                      f"{summary['gnss_updates']} GNSS updates, {summary['wall_time_s']:.1f} s)")
