"""Reading and writing the project's CSV tables: a header line, then one record a line.

Extra columns are allowed and kept; blank lines are ignored. Every error names the file, the line
and the column.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.io.atomic import atomic_open
from mmsba.io.errors import InputError, read_text


@dataclass
class CsvTable:
    """Columns of a CSV file as lists of strings, with the file line number of every record."""

    path: Path
    header: list[str]
    rows: dict[str, list[str]]
    lines: list[int]
    extra: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.lines)

    def has(self, column: str) -> bool:
        return column in self.rows

    def text(self, column: str, allowed: Sequence[str] | None = None) -> list[str]:
        """A column of non-empty strings (optionally from a fixed vocabulary)."""
        values = self.rows[column]
        for v, line in zip(values, self.lines, strict=True):
            if v == "":
                raise InputError(self.path, "empty value", line, column)
            if allowed is not None and v not in allowed:
                raise InputError(self.path, f"'{v}' is not one of {', '.join(allowed)}", line, column)
        return values

    def ids(self, column: str) -> list[str]:
        """A column of unique, non-empty identifiers."""
        values = self.text(column)
        seen: dict[str, int] = {}
        for v, line in zip(values, self.lines, strict=True):
            if v in seen:
                raise InputError(self.path, f"duplicate id '{v}' (first on line {seen[v]})", line, column)
            seen[v] = line
        return values

    def number(self, column: str, positive: bool = False, default: float | None = None,
               nonnegative: bool = False) -> np.ndarray:
        """A column of finite numbers; empty cells take ``default`` when one is given."""
        values = self.rows.get(column)
        if values is None:
            if default is None:
                raise InputError(self.path, "missing column", None, column)
            return np.full(len(self), default)
        try:  # numpy's parser for the whole column; the loop below finds and names what it refuses
            fast = np.asarray(values, dtype=float)
        except ValueError:
            fast = None
        if (fast is not None and np.isfinite(fast).all() and not (positive and (fast <= 0).any())
                and not (nonnegative and (fast < 0).any())):
            return fast
        out = np.empty(len(values))
        for i, (v, line) in enumerate(zip(values, self.lines, strict=True)):
            if v == "" and default is not None:
                out[i] = default
                continue
            try:
                x = float(v)
            except ValueError:
                raise InputError(self.path, f"'{v}' is not a number", line, column) from None
            if not math.isfinite(x):
                raise InputError(self.path, f"'{v}' is not a finite number", line, column)
            if positive and x <= 0:
                raise InputError(self.path, f"{v} must be positive", line, column)
            if nonnegative and x < 0:
                raise InputError(self.path, f"{v} must not be negative", line, column)
            out[i] = x
        return out

    def numbers(self, columns: Sequence[str], positive: bool = False, nonnegative: bool = False) -> np.ndarray:
        return np.stack([self.number(c, positive, nonnegative=nonnegative) for c in columns], axis=-1) if len(
            self) else np.empty((0, len(columns)))

    def line_of(self, index: int) -> int:
        return self.lines[index]


def read_csv(path: str | Path, required: Sequence[str], optional: Sequence[str] = (), min_rows: int = 0) -> CsvTable:
    """Read a CSV table (UTF-8) whose header holds at least ``required`` and that has at least
    ``min_rows`` records.

    Raises :class:`InputError` for a missing file, bytes that are not UTF-8, a broken CSV record, missing
    columns, a record with the wrong number of fields, or too few records.
    """
    path = Path(path)
    text = read_text(path, bom=True)
    if '"' not in text and "\r" not in text and "\0" not in text:
        header, header_line, cols, lines = _split_plain(path, text)
    else:
        header, header_line, cols, lines = _split_csv(path, text)
    if header is None:
        raise InputError(path, "empty file: no header line")
    dup = {c for c in header if header.count(c) > 1}
    if dup:
        raise InputError(path, f"duplicate column(s) {', '.join(sorted(dup))} in the header", header_line)
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} in the header", header_line)
    if len(lines) < min_rows:
        raise InputError(path, f"{len(lines)} record(s) below the header; at least {min_rows} needed",
                         header_line)
    known = set(required) | set(optional)
    return CsvTable(path, header, cols, lines, [c for c in header if c not in known])


def _split_plain(path: Path, text: str) -> tuple[list[str] | None, int, dict[str, list[str]], list[int]]:
    """A table without quotes or carriage returns (what mmsba and most tools write): split on newlines and
    commas in bulk, the same records as the csv module gives (ten times faster on large tables)."""
    all_lines = text.split("\n")
    used = [i for i, line in enumerate(all_lines) if line.strip(" \t,")]
    if not used:
        return None, 1, {}, []
    header = [c.strip() for c in all_lines[used[0]].split(",")]
    body = [all_lines[i] for i in used[1:]]
    n = len(header)
    counts = [line.count(",") for line in body]
    if any(c != n - 1 for c in counts):
        k = next(k for k, c in enumerate(counts) if c != n - 1)
        raise InputError(path, f"{counts[k] + 1} fields, the header has {n}", used[k + 1] + 1)
    cells = ",".join(body).split(",") if body else []
    if " " in text or "\t" in text:
        cells = [c.strip() for c in cells]
    cols = {c: cells[i::n] for i, c in enumerate(header)}
    return header, used[0] + 1, cols, [i + 1 for i in used[1:]]


def _split_csv(path: Path, text: str) -> tuple[list[str] | None, int, dict[str, list[str]], list[int]]:
    """Any CSV (quoted fields, CRLF line ends) through the csv module."""
    import io

    reader = csv.reader(io.StringIO(text, newline=""))
    header = None
    header_line = 1
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        for record in reader:
            if not record or all(c.strip() == "" for c in record):
                continue
            if header is None:
                header = [c.strip() for c in record]
                header_line = reader.line_num
                continue
            if len(record) != len(header):
                raise InputError(path, f"{len(record)} fields, the header has {len(header)}", reader.line_num)
            rows.append([c.strip() for c in record])
            lines.append(reader.line_num)
    except csv.Error as e:
        raise InputError(path, f"not a readable CSV record: {e}", reader.line_num + 1) from None
    if header is None:
        return None, 1, {}, []
    return header, header_line, {c: [r[i] for r in rows] for i, c in enumerate(header)}, lines


def _column_text(values: Sequence) -> list[str]:
    """Cells of one column: floats at full (round-trip) precision, non-finite floats empty."""
    arr = np.asarray(values)
    if arr.dtype.kind == "f":
        out = [repr(v) for v in arr.tolist()]
        bad = ~np.isfinite(arr)
        for i in np.flatnonzero(bad):
            out[i] = ""
        return out
    if arr.dtype.kind in "iub":
        return [str(v) for v in arr.tolist()]
    return [v if isinstance(v, str) else str(v) for v in values]


def write_csv(path: str | Path, columns: dict[str, Sequence]) -> None:
    """Write columns (equal length, written in dict order) atomically; floats at full precision."""
    names = list(columns)
    n = {len(v) for v in columns.values()}
    if len(n) > 1:
        raise ValueError(f"columns of unequal length for {path}: {n}")
    cells = [_column_text(columns[c]) for c in names]
    with atomic_open(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        w.writerows(zip(*cells, strict=True))
