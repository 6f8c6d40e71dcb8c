"""Shared helpers of the command modules: error handling and console output."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer
from rich.console import Console
from rich.markup import escape

from mmsba.io.errors import InputError

console = Console(stderr=True)


@contextlib.contextmanager
def fail_cleanly() -> Iterator[None]:
    """Turn bad input and failed runs into a one-line message and exit code 1 (2 for bad input)."""
    try:
        yield
    except InputError as e:
        console.print(f"[bold red]error:[/] {escape(str(e))}")  # messages hold [tables], [0][1]: not markup
        raise typer.Exit(2) from None
    except (ValueError, RuntimeError, FileNotFoundError) as e:
        console.print(f"[bold red]error:[/] {escape(str(e))}")
        raise typer.Exit(1) from None
