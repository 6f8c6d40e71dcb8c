"""Ground control lists of OpenDroneMap and OpenSfM: ``gcp_list.txt`` (both tools' text format) and
OpenSfM's ``ground_control_points.json`` (:func:`mmsba.interop.opensfm.read_gcp_json`).

gcp_list.txt: the first line is the CRS of the coordinates (``WGS84``: longitude, latitude, altitude;
``EPSG:n`` or a PROJ string: easting, northing, height), then one measurement per line,
``x y z px py image_name [gcp_name [extra ...]]``, pixels with the centre of the top-left pixel at (0, 0)
(OpenCV's origin, which ODM and OpenSfM use; COLMAP's, used inside mmsba, is half a pixel further: +0.5).
A point is the set of lines with the same ``gcp_name`` or, without names (OpenSfM's example), with the same
coordinates. Heights are taken as ellipsoidal (the file does not say; a geoid needs a grid not shipped here).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.geometry.frames import MappingFrame
from mmsba.io.control_points import ControlPoints
from mmsba.io.errors import InputError, read_text


@dataclass
class GroundControl:
    """Surveyed points (geodetic lat, lon deg, h m) and their image measurements (COLMAP pixels)."""

    ids: list[str]
    lla: np.ndarray  # (N, 3)
    image_names: list[str]
    point_ids: list[str]
    xy: np.ndarray  # (M, 2) px, COLMAP origin
    crs: str = "WGS84"

    def control_points(self, frame: MappingFrame, sigma_m, role: str = "control",
                       check: set[str] | None = None) -> ControlPoints:
        """The points in ``frame`` (ENU m) with per-axis sigmas ``sigma_m`` (3,); ids in ``check`` as check
        points."""
        check = check or set()
        xyz = frame.enu_from_geodetic(self.lla[:, 0], self.lla[:, 1], self.lla[:, 2]).reshape(-1, 3)
        roles = ["check" if p in check else role for p in self.ids]
        return ControlPoints(list(self.ids), xyz, np.tile(np.asarray(sigma_m, float), (len(self.ids), 1)), roles)


def _transformer(crs_text: str, path: Path):
    import pyproj

    text = crs_text.strip()
    if text.upper() in ("WGS84", "WGS 84", "EPSG:4326"):
        return None
    try:
        crs = pyproj.CRS.from_user_input(text)
    except pyproj.exceptions.CRSError as err:
        raise InputError(path, f"first line '{text}' is not a CRS pyproj knows ({err})", 1, "crs") from None
    return pyproj.Transformer.from_crs(crs, "EPSG:4979", always_xy=True)


def read_gcp_list(path: str | Path) -> GroundControl:
    """gcp_list.txt (OpenDroneMap / OpenSfM) → :class:`GroundControl` (module docstring)."""
    path = Path(path)
    lines = read_text(path).splitlines()
    if not lines or not lines[0].strip():
        raise InputError(path, "empty file (the first line must name the CRS)", 1, "crs")
    tr = _transformer(lines[0], path)
    key_of: dict[object, str] = {}
    coords: dict[str, tuple[float, float, float]] = {}
    names, pids, xy = [], [], []
    for ln, raw in enumerate(lines[1:], 2):
        s = raw.split("#", 1)[0].strip()
        if not s:
            continue
        f = s.split()
        if len(f) < 6:
            raise InputError(path, f"expected 'x y z px py image [name]', got {len(f)} field(s)", ln)
        try:
            x, y, z, px, py = (float(v) for v in f[:5])
        except ValueError:
            raise InputError(path, f"non-number among '{' '.join(f[:5])}'", ln) from None
        if not np.all(np.isfinite([x, y, z, px, py])) or px < 0 or py < 0:
            raise InputError(path, "coordinates must be finite and pixels non-negative", ln)
        key = f[6] if len(f) > 6 else (f[0], f[1], f[2])
        if key not in key_of:
            pid = f[6] if len(f) > 6 else f"gcp{len(key_of) + 1}"
            key_of[key] = pid
            coords[pid] = (x, y, z)
        pid = key_of[key]
        if coords[pid] != (x, y, z):
            raise InputError(path, f"point '{pid}' given with two different coordinates", ln)
        if any(n == f[5] and p == pid for n, p in zip(names, pids, strict=True)):
            raise InputError(path, f"point '{pid}' measured twice in image '{f[5]}'", ln, "image_name")
        names.append(f[5])
        pids.append(pid)
        xy.append((px + 0.5, py + 0.5))
    if not names:
        raise InputError(path, "no measurements after the CRS line", 2)
    ids = list(coords)
    c = np.array([coords[p] for p in ids], float)
    if tr is None:
        lla = np.column_stack([c[:, 1], c[:, 0], c[:, 2]])
    else:
        lon, lat, h = tr.transform(c[:, 0], c[:, 1], c[:, 2])
        lla = np.column_stack([lat, lon, h])
    if np.any(np.abs(lla[:, 0]) > 90) or not np.all(np.isfinite(lla)):
        raise InputError(path, "coordinates do not convert to valid latitudes (longitude and latitude swapped, "
                         "or the wrong CRS on the first line?)", 1, "crs")
    return GroundControl(ids, lla, names, pids, np.array(xy, float), lines[0].strip())


def read_gcp_json(path: str | Path, sizes: dict[str, tuple[int, int]]) -> GroundControl:
    """OpenSfM ground_control_points.json → :class:`GroundControl`; ``sizes`` (image → width, height)
    turn its normalized measurements into pixels. Measurements of images not in ``sizes`` are an error."""
    from mmsba.interop.opensfm import pixels_from_normalized
    from mmsba.interop.opensfm import read_gcp_json as read_json

    path = Path(path)
    lat0 = MappingFrame(0.0, 0.0, 0.0)
    cp, meas, _skipped = read_json(path, lat0, (1.0, 1.0, 1.0))
    lla = lat0.geodetic_from_enu(cp.xyz).reshape(-1, 3)
    names, pids, xy = [], [], []
    for pid, sid, xyn in meas:
        if sid not in sizes:
            raise InputError(path, f"point '{pid}': measured in image '{sid}', which is not in the image folder",
                             None, "shot_id")
        names.append(sid)
        pids.append(pid)
        xy.append(pixels_from_normalized(xyn, *sizes[sid])[0])
    return GroundControl(list(cp.ids), lla, names, pids, np.array(xy, float).reshape(-1, 2), "WGS84")


def read_ground_control(path: str | Path, sizes: dict[str, tuple[int, int]]) -> GroundControl:
    """gcp_list.txt or ground_control_points.json, by the file's ending."""
    return read_gcp_json(path, sizes) if str(path).lower().endswith(".json") else read_gcp_list(path)
