"""Shared helpers of the command modules: error handling and console output."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer
from rich.console import Console
from rich.markup import escape

from mmsba.io.errors import InputError

console = Console(stderr=True)

EXIT_INTERRUPTED = 130  # as a shell reports a process ended by Ctrl-C (128 + SIGINT)


def _with_notes(message: str, e: BaseException) -> str:
    """The message and the exception's notes (e.g. what happened to the output folder) on one line."""
    notes = [n for n in getattr(e, "__notes__", ()) if n]
    return "; ".join([message, *notes]) if message else "; ".join(notes)


def os_error_message(e: OSError) -> str:
    """An OSError as "what: path" (e.g. "Permission denied: out/run.json"), naming both paths of a rename."""
    what = e.strerror or type(e).__name__
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    return f"{what}: {' → '.join(paths)}" if paths else str(e) or what


@contextlib.contextmanager
def fail_cleanly() -> Iterator[None]:
    """Turn bad input, failed runs, system errors and Ctrl-C into a one-line message (no traceback) and a
    non-zero exit: 2 for bad input (and an unusable --out), 1 for a failed run or a system error
    (permission, disk full), 130 for Ctrl-C. The message says what became of the output."""
    try:
        yield
    except (typer.Exit, typer.Abort):  # click's are RuntimeErrors: let them through
        raise
    except InputError as e:
        console.print(f"[bold red]error:[/] {escape(_with_notes(str(e), e))}", soft_wrap=True)
        raise typer.Exit(2) from None
    except (ValueError, RuntimeError) as e:
        console.print(f"[bold red]error:[/] {escape(_with_notes(str(e), e))}", soft_wrap=True)
        raise typer.Exit(1) from None
    except OSError as e:
        console.print(f"[bold red]error:[/] {escape(_with_notes(os_error_message(e), e))}", soft_wrap=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt as e:
        console.print(f"[bold red]interrupted[/] (Ctrl-C): {escape(_with_notes('', e) or 'stopped')}",
                      soft_wrap=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
