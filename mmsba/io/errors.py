"""The one error type for bad input files, and the text/TOML/JSON loaders that raise it."""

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


def read_text(path: str | Path, missing: str = "file not found", bom: bool = False) -> str:
    """A text file decoded as UTF-8 (``bom``: a leading byte-order mark is dropped); bytes that are not
    UTF-8 become an InputError naming the line."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, missing)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(path, f"cannot read: {e.strerror or e}") from None
    try:
        return data.decode("utf-8-sig" if bom else "utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise InputError(path, f"not UTF-8 text: byte 0x{data[e.start]:02x} at offset {e.start} "
                         "(save the file as UTF-8)", line) from None


def load_toml(path: str | Path) -> dict:
    """Parse a TOML file; a syntax error becomes an InputError with its line."""
    import re
    import tomllib

    path = Path(path)
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise InputError(path, f"not valid TOML: {e}", int(m.group(1)) if m else None) from None


def toml_key_line(text: str, key: str) -> int | None:
    """The line (1-based) where ``key = ...`` is first set in TOML ``text``, or None."""
    import re

    m = re.search(rf"^[ \t]*\"?{re.escape(key)}\"?[ \t]*=", text, re.MULTILINE)
    return None if m is None else text.count("\n", 0, m.start()) + 1


def json_key_line(text: str, key: str, start: int = 0) -> int | None:
    """The line (1-based) of the first ``"key":`` at or after ``start`` in JSON ``text``, or None."""
    import re

    m = re.compile(rf"\"{re.escape(key)}\"\s*:").search(text, start)
    return None if m is None else text.count("\n", 0, m.start()) + 1


class _DuplicateKeyError(Exception):
    def __init__(self, key: str, pos: int):
        self.key, self.pos = key, pos


def _object_keys_at_top(text: str, start: int, end: int) -> list[tuple[str, int]]:
    """The (key, offset) pairs of the JSON object spanning text[start:end] (its own keys, not nested)."""
    import json

    out, depth, i = [], 0, start
    while i < end:
        c = text[i]
        if c == '"':
            s, j = json.decoder.scanstring(text, i + 1)
            k = j
            while k < end and text[k] in " \t\r\n":
                k += 1
            if depth == 1 and k < end and text[k] == ":":
                out.append((s, i))
            i = j
            continue
        if c in "{[":
            depth += 1
        elif c in "}]":
            depth -= 1
        i += 1
    return out


def _parse_object_unique(s_and_end, strict, scan_once, object_hook, object_pairs_hook, memo=None, **kw):
    import json

    s, start = s_and_end
    pairs, end = json.decoder.JSONObject(s_and_end, strict, scan_once, None, lambda p: p, memo, **kw)
    seen = set()
    for k, _ in pairs:
        if k in seen:
            pos = [p for key, p in _object_keys_at_top(s, start - 1, end) if key == k]
            raise _DuplicateKeyError(k, pos[1] if len(pos) > 1 else start)
        seen.add(k)
    return dict(pairs), end


def load_npz(path: str | Path, required: tuple[str, ...], fmt: str) -> dict:
    """The arrays of a NumPy ``.npz`` file as a dict (no pickles); a missing or unreadable file, a missing
    array of ``required`` or a ``format`` array other than ``fmt`` become an InputError naming the array."""
    import zipfile

    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise InputError(path, f"not a readable .npz file ({e})") from None
    for k in ("format", *required):
        if k not in arrays:
            raise InputError(path, f"missing array '{k}'", column=k)
    if str(arrays["format"]) != fmt:
        raise InputError(path, f"format '{arrays['format']}' is not '{fmt}'", column="format")
    return arrays


def load_json(path: str | Path, missing: str = "file not found"):
    """Parse a JSON file; a missing file, bytes that are not UTF-8, a syntax error or a key given twice
    in one object become an InputError with the line."""
    return parse_json(read_text(path, missing), path)


def parse_json(text: str, path: str | Path):
    """Parse JSON ``text`` read from ``path`` (named in errors), refusing a key given twice in one object."""
    import json
    import json.scanner

    decoder = json.JSONDecoder()
    decoder.parse_object = _parse_object_unique
    decoder.scan_once = json.scanner.py_make_scanner(decoder)
    try:
        return decoder.decode(text)
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON: {e.msg}", e.lineno) from None
    except _DuplicateKeyError as e:
        raise InputError(path, f"key '{e.key}' given twice in one object (a second entry would silently "
                         "replace the first)", text.count("\n", 0, e.pos) + 1, e.key) from None
    except RecursionError:
        raise InputError(path, "not valid JSON: nested too deeply") from None
