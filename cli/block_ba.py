"""`mmsba block-ba`: full-block bundle adjustment with the navigation solution as a prior (parsing only; the
work is :func:`mmsba.block.run.run_block_ba`)."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command("block-ba")
    def block_ba(
        project: Path = typer.Argument(..., help="project folder (trajectory.csv + trajectory_cov.npz, images, "
                                                 "observations with tie points, control_points.csv; or a photo "
                                                 "block from images-to-project: eop.csv + position_priors.csv)"),
        calibration: Path | None = typer.Option(None, help="calibration.json: lever arms and boresights (held, or "
                                                           "refined: --refine-calibration); needed with a "
                                                           "trajectory"),
        cameras: Path | None = typer.Option(None, help="cameras.json: intrinsics (default: the project's)"),
        out: Path = typer.Option(..., help="output run folder"),
        knot_spacing: float = typer.Option(20.0, help="seconds between the trajectory prior's knots (cost only: "
                                                      "the prior is the error chain's exact distribution)"),
        alpha: float = typer.Option(0.001, help="false-alarm rate of the w-test (data snooping)"),
        robust_scale: float = typer.Option(3.0, help="Cauchy scale (sigmas) of the robust start; 0: none"),
        min_parallax: float = typer.Option(2.0, help="leave out tie/check points whose rays meet at less (deg)"),
        max_rounds: int = typer.Option(30, help="most data-snooping rounds (summary.json says when they ran out)"),
        refine_intrinsics: str = typer.Option("", help="comma-separated intrinsics groups to refine: focal, "
                                                       "principal_point, radial, decentering (default: held)"),
        refine_calibration: bool = typer.Option(False, "--refine-calibration",
                                                help="refine the lever arms and boresights with calibration.json "
                                                     "(its covariances) as their prior: its uncertainty then "
                                                     "reaches every sigma; writes the refined calibration.json"),
        variance_components: bool = typer.Option(False, "--variance-components",
                                                 help="photo block: re-weight each group (tie clicks, GCP clicks, "
                                                      "control survey, GPS) until its sigma0 is 1"),
    ) -> None:
        """Adjust the whole block: the body pose of every exposure and every tie, control and check point,
        with the image measurements, the control points' survey and the trajectory's error chain as a
        prior (sparse, exact); tie-point blunders found by a robust start and data snooping; check points
        compared with their surveyed coordinates (Table 3).

        Example: mmsba block-ba sim/project --calibration calibration.json --cameras cameras.json --out block

        With the calibration's uncertainty (and the lever arms and boresights refined in the block):
        mmsba block-ba sim/project --calibration boresight/calibration.json --refine-calibration --out block

        A photo block (`mmsba images-to-project`: every image its own pose, EXIF GPS as position priors):
        mmsba block-ba project --refine-intrinsics focal,radial --variance-components --out block
        """
        from mmsba.adjust.blocks import GROUP_NAMES
        from mmsba.block.adjust import BlockOptions
        from mmsba.block.run import run_block_ba

        with fail_cleanly():
            groups = tuple(g.strip() for g in refine_intrinsics.split(",") if g.strip())
            bad = sorted(set(groups) - set(GROUP_NAMES))
            if bad:
                raise ValueError(f"--refine-intrinsics: unknown group(s) {', '.join(bad)}; known: "
                                 f"{', '.join(GROUP_NAMES)}")
            opts = BlockOptions(knot_spacing_s=knot_spacing, robust_scale=robust_scale, alpha=alpha,
                                min_parallax_deg=min_parallax, refine_intrinsics=groups,
                                max_rounds=max_rounds, refine_calibration=refine_calibration)
            with console.status("adjusting the block") as status:
                res, summary = run_block_ba(project, calibration, cameras, out, opts,
                                            progress=lambda m: status.update(f"adjusting the block: {m}"),
                                            variance_components=variance_components)
            t = summary["table3"]
            rms = t["rows"]["RMS"]["3D"] if t["number"] else None
            nees = summary["nees"]["mean_nees"]
            console.print(f"block BA → {out}: sigma0 {res.sigma0:.3f}, {res.counts['measurements_flagged']} "
                          f"measurements flagged, check points {t['number']}, 3D RMS "
                          f"{'—' if rms is None else f'{rms:.3f} m'}, mean NEES/3 "
                          f"{'—' if nees is None else f'{nees:.2f}'}")
            for w in summary["warnings"]:
                console.print(f"warning: {w} (summary.md)")
