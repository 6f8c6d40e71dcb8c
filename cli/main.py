"""Entry point of the `mmsba` console script; each command lives in its own module."""

from __future__ import annotations

import typer

from cli import (
    block_ba,
    boresight,
    convert,
    demo,
    dg,
    feedback,
    field_ba,
    images_to_project,
    measure,
    nav,
    plan,
    report,
    resect,
    simulate,
)

app = typer.Typer(
    name="mmsba",
    help="Bundle adjustment, calibration and direct georeferencing for land mobile mapping systems.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for module in (simulate, measure, field_ba, boresight, nav, dg, resect, feedback, block_ba, images_to_project, report,
               demo, convert, plan):
    module.register(app)

if __name__ == "__main__":
    app()
