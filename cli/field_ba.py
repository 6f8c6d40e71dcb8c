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
        alpha: float = typer.Option(0.001, help="significance level of the w-test (3.29 for 0.001)"),
        pixel_size_mm: float = typer.Option(0.00345, help="pixel size for the Australis parameters (mm)"),
        threads: int = typer.Option(1, help="Ceres threads"),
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
        from mmsba.ba.adjust import AdjustOptions, IntrinsicsGroups
        from mmsba.ba.pipeline import FieldBAOptions, run_field_ba
        from mmsba.ba.project import field_data_from_project
        from mmsba.ba.report import write_field_ba
        from mmsba.io.project import load_project
        from mmsba.provenance import record_run

        with fail_cleanly():
            fixed = {g.strip() for g in fix.split(",") if g.strip()}
            bad = fixed - {"focal", "principal_point", "radial", "decentering"}
            if bad:
                raise ValueError(f"unknown intrinsic group(s): {', '.join(sorted(bad))}")
            groups = IntrinsicsGroups(
                **{g: g not in fixed for g in ("focal", "principal_point", "radial", "decentering")}
            )
            proj = load_project(project)
            data, ids, start = field_data_from_project(proj)
            if australis is not None:
                from mmsba.ba.australis import camera_from_australis, read_australis

                for name, a in read_australis(australis).items():
                    if name not in ids.camera:
                        raise ValueError(f"{australis}: camera '{name}' is not in the project")
                    cam, fit = camera_from_australis(a, "FULL_OPENCV", ids.camera[name])
                    data.cameras[ids.camera[name]] = cam
                    console.print(f"{name}: Australis → FULL_OPENCV, largest fit residual {fit:.3f} px")
            with console.status("field bundle adjustment") as status:
                opts = FieldBAOptions(
                    adjust=AdjustOptions(
                        intrinsics=groups,
                        datum=datum,
                        num_threads=threads,
                        progress=lambda msg: status.update(f"field bundle adjustment: {msg}"),
                    ),
                    snooping=not no_snooping,
                    alpha=alpha,
                )
                fb = run_field_ba(data, opts, start_poses=start)
                summary = write_field_ba(out, data, fb, ids, pixel_size_mm=pixel_size_mm)
            record_run(
                out,
                "field-ba",
                {
                    "project": str(project),
                    "datum": datum,
                    "fix": sorted(fixed),
                    "snooping": not no_snooping,
                    "alpha": alpha,
                },
            )
            c = summary["counts"]
            console.print(
                f"sigma0 {summary['sigma0']:.3f}; {c['images_adjusted']}/{c['images']} images, "
                f"{c['observations_used']} measurements used, {c['observations_flagged']} flagged "
                f"(+{c['check_point_rays_flagged']} check-point rays) → {out}"
            )
