"""`mmsba dg`: direct georeferencing of a project's measured points and check-point accuracy."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command()
    def dg(
        project: Path = typer.Argument(..., help="project folder (project.toml, trajectory.csv, observations)"),
        calibration: Path = typer.Option(..., help="calibration.json: lever arms and boresights with covariances"),
        out: Path = typer.Option(..., help="output run folder"),
        cameras: Path = typer.Option(None, help="cameras.json with the intrinsics to use (default: the project's)"),
        propagate_trajectory: bool = typer.Option(True, help="add the trajectory sigmas to the point covariances"),
        propagate_calibration: bool = typer.Option(True, help="add the calibration covariances"),
        trajectory: Path = typer.Option(None, help="trajectory.csv to use instead of the project's (e.g. the "
                                                   "feedback-corrected one); its <stem>_cov.npz is used if present"),
        chain: bool = typer.Option(True, help="use the trajectory's error chain (trajectory_cov.npz) for the "
                                              "correlation between exposures; --no-chain forces the tau fallback"),
        tau_pos: float = typer.Option(30.0, help="fallback without an error chain: correlation time (s) of "
                                                 "trajectory position errors; inf = fully"),
        tau_att: float = typer.Option(60.0, help="fallback: correlation time (s) of trajectory attitude errors"),
        alpha: float = typer.Option(0.001, help="false-alarm rate of the per-point chi-square test"),
        min_angle: float = typer.Option(2.0, help="flag points whose largest intersection angle (deg) is below"),
        check_roles: str = typer.Option("check", help="roles of control_points.csv used as check points, "
                                                      "comma separated (e.g. check,control)"),
        ground_height: float = typer.Option(None, help="intersect single-ray points with the plane U = this (m)"),
        ground_sigma: float = typer.Option(0.0, help="sigma (m) of that ground height"),
        pass_gap: float = typer.Option(None, help="use each point's best pass only: split its rays where the "
                                                  "exposure times jump by more than this (s)"),
        max_range: float = typer.Option(None, help="use only rays shorter than this (m), the two nearest at least"),
        ply: bool = typer.Option(True, help="write points/trajectory/cameras PLY files"),
    ) -> None:
        """Georeference every measured point by Eq. (1) and multi-image intersection, with covariances,
        and compare the check points with their surveyed coordinates (Table 3).

        The correlation of the trajectory errors between exposures comes from the navigation smoother's
        error chain (trajectory_cov.npz beside trajectory.csv) when there is one, else from --tau-pos /
        --tau-att; dg.json says which ("trajectory_correlation").

        Example: mmsba dg sim/project --calibration calibration.json --out dg-run
        """
        from rich.markdown import Markdown

        from mmsba.georef.intersect import IntersectOptions
        from mmsba.georef.run import DGOptions, run_dg
        from mmsba.report.accuracy import table3_markdown

        with fail_cleanly():
            roles = tuple(r.strip() for r in check_roles.split(",") if r.strip())
            opts = DGOptions(IntersectOptions(propagate_trajectory, propagate_calibration, tau_pos, tau_att, alpha,
                                              min_angle), roles, ground_height, ground_sigma, ply, pass_gap, max_range,
                             use_trajectory_chain=chain)
            with console.status("georeferencing"):
                r = run_dg(project, calibration, out, cameras, opts, trajectory_path=trajectory)
            console.print(Markdown(table3_markdown(r.summary["table3"])))
            c, n = r.summary["counts"], r.summary["nees"]
            console.print(f"{c['intersected']} of {c['points']} points georeferenced, {c['flagged']} flagged; "
                          f"check-point mean NEES {n['mean_nees']:.2f} → {out}/ (points.csv, checkpoints.csv, "
                          f"table3.md, dg.json, run.json)")
