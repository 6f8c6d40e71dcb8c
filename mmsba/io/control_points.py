"""Control and check points (`control_points.csv`) and the field description (`field.toml`).

control_points.csv: ``point_id,E,N,U,sigma_E,sigma_N,sigma_U,role``; metres in the mapping frame
(local ENU at the field's origin); role is ``control`` or ``check``.
field.toml: ``name``, ``[origin] lat, lon, h`` (degrees, ellipsoidal metres) and optionally
``crs_epsg``, the projected CRS the surveyed coordinates came from, and ``[targets]``, what the
targets look like (kept as parsed here; validated by mmsba.targets.definition).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.geometry.frames import MappingFrame
from mmsba.io.atomic import write_text
from mmsba.io.csvtable import read_csv, write_csv
from mmsba.io.errors import InputError, load_toml

ROLES = ("control", "check")
COLUMNS = ["point_id", "E", "N", "U", "sigma_E", "sigma_N", "sigma_U", "role"]


@dataclass
class ControlPoints:
    """Surveyed points: ids, coordinates (N, 3) and per-axis sigmas (N, 3) in the mapping frame (m)."""

    ids: list[str]
    xyz: np.ndarray
    sigma: np.ndarray
    role: list[str]
    lines: list[int] | None = None  # file line of each point, for messages

    def __len__(self) -> int:
        return len(self.ids)

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.ids)}

    def mask(self, role: str) -> np.ndarray:
        return np.array([r == role for r in self.role], dtype=bool)

    def subset(self, mask) -> ControlPoints:
        idx = np.flatnonzero(mask)
        return ControlPoints([self.ids[i] for i in idx], self.xyz[idx], self.sigma[idx],
                             [self.role[i] for i in idx], None if self.lines is None else [self.lines[i] for i in idx])


@dataclass
class Field:
    """A control field: name, mapping-frame origin, and the projected CRS of the survey (or None)."""

    name: str
    frame: MappingFrame
    crs_epsg: int | None = None
    description: str = ""
    targets: dict | None = None  # the [targets] table as parsed (mmsba.targets.definition reads it)


def read_control_points(path: str | Path) -> ControlPoints:
    t = read_csv(path, COLUMNS)
    return ControlPoints(
        ids=t.ids("point_id"),
        xyz=t.numbers(["E", "N", "U"]),
        sigma=t.numbers(["sigma_E", "sigma_N", "sigma_U"], positive=True),
        role=t.text("role", ROLES),
        lines=t.lines,
    )


def write_control_points(path: str | Path, cp: ControlPoints) -> None:
    write_csv(path, {
        "point_id": cp.ids,
        "E": cp.xyz[:, 0], "N": cp.xyz[:, 1], "U": cp.xyz[:, 2],
        "sigma_E": cp.sigma[:, 0], "sigma_N": cp.sigma[:, 1], "sigma_U": cp.sigma[:, 2],
        "role": cp.role,
    })


def read_field(path: str | Path) -> Field:
    """Read field.toml; a missing or mistyped value, a non-finite or out-of-range origin, or an EPSG code
    that is not a projected CRS is an InputError naming the file, the line and the key."""
    import math

    from mmsba.io.errors import read_text, toml_key_line

    path = Path(path)
    data = load_toml(path)
    text = read_text(path)
    origin = data.get("origin")
    if not isinstance(origin, dict):
        raise InputError(path, "missing [origin] table with lat, lon, h", toml_key_line(text, "origin"),
                         column="origin")
    limits = {"lat": (-90.0, 90.0), "lon": (-180.0, 360.0), "h": (-1000.0, 10000.0)}  # on the Earth's surface
    vals = {}
    for key, (lo, hi) in limits.items():
        v = origin.get(key)
        line = toml_key_line(text, key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise InputError(path, f"origin.{key} must be a finite number, got {v!r}", line, f"origin.{key}")
        if not lo <= v <= hi:
            raise InputError(path, f"origin.{key} {v} outside [{lo:g}, {hi:g}]", line, f"origin.{key}")
        vals[key] = float(v)
    epsg = data.get("crs_epsg")
    if epsg is not None:
        line = toml_key_line(text, "crs_epsg")
        if not isinstance(epsg, int) or isinstance(epsg, bool):
            raise InputError(path, f"crs_epsg must be an integer EPSG code, got {epsg!r}", line, "crs_epsg")
        from pyproj import CRS
        from pyproj.exceptions import CRSError

        try:
            crs = CRS.from_epsg(epsg)
        except CRSError:
            raise InputError(path, f"EPSG:{epsg} is not a known CRS", line, "crs_epsg") from None
        if not crs.is_projected:
            raise InputError(path, f"EPSG:{epsg} ({crs.name}) is not a projected CRS", line, "crs_epsg")
    name = data.get("name", path.parent.name)
    if not isinstance(name, str):
        raise InputError(path, f"name must be a string, got {name!r}", toml_key_line(text, "name"), "name")
    targets = data.get("targets")
    return Field(name, MappingFrame(vals["lat"], vals["lon"], vals["h"]), epsg, str(data.get("description", "")),
                 targets if isinstance(targets, dict) else None)


def write_field(path: str | Path, field: Field) -> None:
    import tomli_w

    data: dict = {"name": field.name}
    if field.description:
        data["description"] = field.description
    if field.crs_epsg is not None:
        data["crs_epsg"] = field.crs_epsg
    data["origin"] = {"lat": field.frame.lat0_deg, "lon": field.frame.lon0_deg, "h": field.frame.h0_m}
    if field.targets:
        data["targets"] = field.targets
    write_text(path, "# mmsba control field: mapping frame = local ENU at origin (deg, deg, m)\n"
               + tomli_w.dumps(data))
