"""The one error type for bad input files."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad input: names the file and, where known, the line (1-based) and column or field."""

    def __init__(self, path: str | Path, message: str, line: int | None = None, column: str | None = None):
        self.path = str(path)
        self.line = line
        self.column = column
        self.reason = message
        where = self.path
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column '{column}'"
        super().__init__(f"{where}: {message}")


def load_toml(path: str | Path) -> dict:
    """Parse a TOML file; a syntax error becomes an InputError with its line."""
    import re
    import tomllib

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise InputError(path, f"not valid TOML: {e}", int(m.group(1)) if m else None) from None


def load_json(path: str | Path, missing: str = "file not found"):
    """Parse a JSON file; a missing file or a syntax error becomes an InputError (with its line)."""
    import json

    path = Path(path)
    if not path.is_file():
        raise InputError(path, missing)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON: {e.msg}", e.lineno) from None
