"""What made an output folder: command, options, seed, versions, time (``run.json``)."""

from __future__ import annotations

import datetime as _dt
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from mmsba.io.atomic import json_setting, write_json

PACKAGES = ("mmsba", "numpy", "scipy", "pycolmap", "pyceres", "opencv-contrib-python-headless", "pymap3d",
            "pyproj", "plyfile", "open3d-cpu", "open3d")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for p in PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            continue
    return out


def record_run(folder: str | Path, command: str, options: dict[str, Any], **extra: Any) -> Path:
    """Write ``folder/run.json`` describing how the folder was made."""
    return record_file(Path(folder) / "run.json", command, options, **extra)


def record_file(path: str | Path, command: str, options: dict[str, Any], **extra: Any) -> Path:
    """Write the provenance record (command, argv, options, versions, platform, UTC time, ``extra``) to
    ``path`` (JSON, atomically): ``run.json`` of a run folder, or the sidecar of a single output file."""
    path = Path(path)
    write_json(path, {
        "command": command,
        "argv": sys.argv,
        "options": {k: json_setting(v) for k, v in options.items()},
        "versions": versions(),
        "platform": platform.platform(),
        "utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        **extra,
    })
    return path
