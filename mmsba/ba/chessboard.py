"""A planar chessboard as a calibration field: corners detected with OpenCV, the board as control.

World frame = board frame (x along the rows of corners, y along the columns, z = 0 on the board;
metres). OpenCV's pixel origin is the top-left pixel's centre at (0, 0); COLMAP's at (0.5, 0.5):
corners are shifted by +0.5 px on reading.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pycolmap

from mmsba.ba.problem import ROLE_CONTROL, FieldData, ImageSpec, Observations, PointSpec


def detect_corners(
    paths: list[Path], pattern: tuple[int, int] = (9, 6)
) -> tuple[list[Path], list[np.ndarray], tuple[int, int]]:
    """OpenCV corners (findChessboardCorners + cornerSubPix 11×11), OpenCV pixel convention."""
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    used, corners, size = [], [], (0, 0)
    for p in paths:
        g = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if g is None:
            continue
        size = (g.shape[1], g.shape[0])
        ok, c = cv2.findChessboardCorners(g, pattern)
        if not ok:
            continue
        corners.append(cv2.cornerSubPix(g, c, (11, 11), (-1, -1), crit).reshape(-1, 2).astype(float))
        used.append(p)
    return used, corners, size


def board_points(pattern: tuple[int, int] = (9, 6), square_m: float = 0.02) -> np.ndarray:
    """Corner coordinates on the board (m), in OpenCV's corner order."""
    obj = np.zeros((pattern[0] * pattern[1], 3))
    obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * square_m
    return obj


def chessboard_field(
    corners: list[np.ndarray],
    size: tuple[int, int],
    pattern: tuple[int, int] = (9, 6),
    square_m: float = 0.02,
    sigma_px: float = 1.0,
) -> FieldData:
    """FieldData: one FULL_OPENCV camera (start f = width, centred, no distortion), fixed board points."""
    W, H = size
    obj = board_points(pattern, square_m)
    cam = pycolmap.Camera(
        model="FULL_OPENCV", width=W, height=H, params=np.r_[float(W), float(W), W / 2, H / 2, np.zeros(8)], camera_id=1
    )
    points = [PointSpec(i + 1, ROLE_CONTROL, obj[i], np.zeros(3)) for i in range(len(obj))]
    ii, pp, xy = [], [], []
    for k, c in enumerate(corners):
        ii += [k + 1] * len(c)
        pp += list(range(1, len(c) + 1))
        xy.append(c + 0.5)
    images = [ImageSpec(k + 1, 1, f"board{k:02d}") for k in range(len(corners))]
    return FieldData({1: cam}, images, points, Observations(ii, pp, np.vstack(xy), sigma_px))
