"""The ``[targets]`` table of field.toml: what the field's targets look like and which surveyed point
each one is.

Marker fields (ArUco / AprilTag from opencv-contrib)::

    [targets]
    type = "aruco"                    # aruco (AprilTag dictionaries included) | chessboard | charuco
    dictionary = "DICT_APRILTAG_36h11"
    marker_size_m = 0.5               # side of the black outer square
    point = "centre"                  # centre | corner0 | corner1 | corner2 | corner3 (OpenCV's corner order:
                                      # top-left, top-right, bottom-right, bottom-left of the marker bitmap)
    [targets.markers]                 # surveyed point id = marker id
    P001 = 0
    P002 = 1

Boards (the board frame is the mapping frame; points are generated, ids ``<prefix><n>`` from 1 in
OpenCV's corner order)::

    [targets]
    type = "chessboard"               # or "charuco"
    pattern = [9, 6]                  # inner corners (chessboard) / squares (charuco) along x, y
    square_m = 0.02
    marker_size_m = 0.015             # charuco only
    dictionary = "DICT_4X4_1000"      # charuco only
    legacy_pattern = false            # charuco only: OpenCV's pre-4.6 layout
    point_prefix = "B"
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.io.errors import InputError, load_toml

TYPES = ("aruco", "chessboard", "charuco")
POINTS = ("centre", "corner0", "corner1", "corner2", "corner3")


@dataclass
class TargetSpec:
    """A field's target definition (metres); ``markers`` maps point id → marker id (aruco)."""

    type: str = "aruco"
    dictionary: str = "DICT_APRILTAG_36h11"
    marker_size_m: float = 0.5
    point: str = "centre"
    markers: dict[str, int] = field(default_factory=dict)
    pattern: tuple[int, int] = (9, 6)
    square_m: float = 0.02
    legacy_pattern: bool = False
    point_prefix: str = "B"

    def marker_to_point(self) -> dict[int, str]:
        return {m: p for p, m in self.markers.items()}

    def cv_dictionary(self):
        import cv2

        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def to_toml(self) -> dict:
        d: dict = {"type": self.type}
        if self.type in ("aruco", "charuco"):
            d |= {"dictionary": self.dictionary, "marker_size_m": self.marker_size_m}
        if self.type == "aruco":
            d |= {"point": self.point, "markers": dict(self.markers)}
        else:
            d |= {"pattern": list(self.pattern), "square_m": self.square_m, "point_prefix": self.point_prefix}
            if self.type == "charuco":
                d["legacy_pattern"] = self.legacy_pattern
        return d

    def board_points(self) -> tuple[list[str], np.ndarray]:
        """Board targets: point ids and coordinates (N, 3) in the board frame (m), OpenCV's corner order."""
        nx, ny = self.pattern
        if self.type == "charuco":
            from mmsba.targets.boards import charuco_points

            return charuco_points(self)
        if self.type == "chessboard":
            xy = np.mgrid[0:nx, 0:ny].T.reshape(-1, 2) * self.square_m
        else:
            raise ValueError("board_points: not a board target definition")
        ids = [f"{self.point_prefix}{i + 1:03d}" for i in range(len(xy))]
        return ids, np.column_stack([xy, np.zeros(len(xy))])


def _number(path: Path, t: dict, key: str, default: float) -> float:
    v = t.get(key, default)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not np.isfinite(v) or v <= 0:
        raise InputError(path, f"targets.{key} must be a positive number, got {v!r}", column=f"targets.{key}")
    return float(v)


def targets_from_table(path: str | Path, t: dict) -> TargetSpec:
    """Validate a ``[targets]`` table (as parsed from ``path``)."""
    import cv2

    path = Path(path)
    kind = t.get("type", "aruco")
    if kind not in TYPES:
        raise InputError(path, f"targets.type must be one of {', '.join(TYPES)}, got {kind!r}", column="targets.type")
    spec = TargetSpec(type=kind)
    if kind in ("aruco", "charuco"):
        spec.dictionary = str(t.get("dictionary", "DICT_APRILTAG_36h11" if kind == "aruco" else "DICT_4X4_1000"))
        if not spec.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, spec.dictionary):
            raise InputError(path, f"targets.dictionary '{spec.dictionary}' is not an OpenCV aruco dictionary",
                             column="targets.dictionary")
        spec.marker_size_m = _number(path, t, "marker_size_m", 0.5)
    if kind == "aruco":
        spec.point = str(t.get("point", "centre"))
        if spec.point not in POINTS:
            raise InputError(path, f"targets.point must be one of {', '.join(POINTS)}", column="targets.point")
        markers = t.get("markers")
        if not isinstance(markers, dict) or not markers:
            raise InputError(path, "targets.markers must be a table of point_id = marker id", column="targets.markers")
        n_ids = spec.cv_dictionary().bytesList.shape[0]
        seen: dict[int, str] = {}
        for pid, m in markers.items():
            if not isinstance(m, int) or isinstance(m, bool) or not 0 <= m < n_ids:
                raise InputError(path, f"targets.markers.{pid}: marker id must be an integer in 0..{n_ids - 1}",
                                 column=f"targets.markers.{pid}")
            if m in seen:
                raise InputError(path, f"targets.markers: marker {m} given to both {seen[m]} and {pid}",
                                 column=f"targets.markers.{pid}")
            seen[m] = pid
        spec.markers = {str(p): int(m) for p, m in markers.items()}
    else:
        pat = t.get("pattern", [9, 6])
        if (not isinstance(pat, list) or len(pat) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in pat)):
            raise InputError(path, "targets.pattern must be two integers >= 2", column="targets.pattern")
        spec.pattern = (pat[0], pat[1])
        spec.square_m = _number(path, t, "square_m", 0.02)
        spec.point_prefix = str(t.get("point_prefix", "B"))
        spec.legacy_pattern = bool(t.get("legacy_pattern", False))
        if kind == "charuco" and spec.marker_size_m >= spec.square_m:
            raise InputError(path, "targets.marker_size_m must be smaller than targets.square_m",
                             column="targets.marker_size_m")
    return spec


def read_targets(path: str | Path) -> TargetSpec:
    """The ``[targets]`` table of a field.toml; InputError naming the file and field when absent or bad."""
    path = Path(path)
    data = load_toml(path)
    t = data.get("targets")
    if not isinstance(t, dict):
        raise InputError(path, "no 'targets' table: the field does not say what its targets look like",
                         column="targets")
    return targets_from_table(path, t)
