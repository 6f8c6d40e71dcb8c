"""`mmsba field-ba`: calibration-field bundle adjustment of a project folder."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command("field-ba")
    def field_ba(
        project: Path = typer.Argument(..., help="project folder (project.toml, cameras.json, images.csv, ...)"),
        out: Path = typer.Option(..., help="output folder"),
        datum: str = typer.Option(
            "control",
            help="control (weighted control points) | free (minimal datum) | inner (free network, inner constraints)",
        ),
        fix: str = typer.Option(
            "", help="comma list of intrinsic groups held fixed: focal,principal_point,radial,decentering"
        ),
        no_snooping: bool = typer.Option(False, help="no blunder detection"),
        no_robust_start: bool = typer.Option(
            False, help="snooping without the robust start (Cauchy loss) that removes gross blunders at once"),
        alpha: float = typer.Option(0.001, help="significance level of the w-test (3.29 for 0.001)"),
        pixel_size_mm: float = typer.Option(0.00345, help="pixel size for the Australis parameters (mm)"),
        threads: int = typer.Option(None, help="Ceres threads (default: pycolmap's choice, every core)"),
        australis: Path = typer.Option(
            None,
            help="start intrinsics from Australis parameters (JSON as written "
            "to cameras_australis.json), converted to FULL_OPENCV",
        ),
    ) -> None:
        """Adjust a calibration field: resection start values, weighted bundle adjustment with
        self-calibration and data snooping, check points; writes eop.csv, cameras.json, reports.

        Example: mmsba field-ba sim1/project --out sim1/ba
        """
        from mmsba.ba.job import field_ba_job

        with fail_cleanly():
            with console.status("field bundle adjustment") as status:
                summary = field_ba_job(
                    project, out, {g.strip() for g in fix.split(",") if g.strip()}, datum=datum,
                    snooping=not no_snooping, robust_start=not no_robust_start, alpha=alpha, australis=australis,
                    pixel_size_mm=pixel_size_mm,
                    threads=threads, progress=lambda msg: status.update(f"field bundle adjustment: {msg}"),
                    log=console.print)
            c = summary["counts"]
            console.print(
                f"sigma0 {summary['sigma0']:.3f}; {c['images_adjusted']}/{c['images']} images, "
                f"{c['observations_used']} measurements used, {c['observations_flagged']} flagged "
                f"(+{c['check_point_rays_flagged']} check-point rays) → {out}"
            )
