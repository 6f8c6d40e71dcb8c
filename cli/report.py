"""`mmsba report`: the check-point accuracy report (Markdown, CSV, JSON, HTML) of a DG run."""

from __future__ import annotations

from pathlib import Path

import typer

from cli.common import console, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command()
    def report(
        run_dir: Path = typer.Argument(..., help="a run folder written by `mmsba dg`"),
        out: Path = typer.Option(..., help="output folder for report.md/.html/.json and the tables"),
        compare: Path = typer.Option(None, help="reference run (e.g. without control-point feedback) for the "
                                                "side-by-side tables and Table 6"),
        render: bool = typer.Option(True, help="render a 3D overview offscreen (open3d) when possible"),
        label: str = typer.Option(None, help="name of this run in the report (default: folder name)"),
        compare_label: str = typer.Option(None, help="name of the reference run"),
    ) -> None:
        """Write the accuracy report of a DG run: Table 3, per-check-point errors, predicted against
        measured accuracy, plots, and with --compare the paper's Table 6.

        Example: mmsba report dg-run --compare dg-run-without-feedback --out report
        """
        from mmsba.report.build import build_report

        with fail_cleanly():
            with console.status("writing the report"):
                r = build_report(run_dir, out, compare, render, label, compare_label)
            t, n = r["table3"], r["counts"]
            if not t["number"]:
                why = "none in the run" if not n["check_points"] else f"all {n['check_points']} flagged"
                console.print(f"[yellow]warning:[/] no check points ({why}): the report has no measured accuracy")
            else:
                pred = r["predicted_rms_3d_m"]
                console.print(f"check points: {t['number']}, RMS 3D {t['rows']['RMS']['3D']:.3f} m (predicted "
                              f"{'—' if pred is None else f'{pred:.3f}'} m), mean NEES {r['nees']['mean_nees']:.2f}")
            if not r["overview_rendered"]:
                console.print(f"3D overview skipped: {r['overview_note']}", markup=False, soft_wrap=True)
            console.print(f"report in {out}/report.html (and report.md, report.json, table3.csv)")
