"""Board targets: chessboard corners (OpenCV findChessboardCorners + cornerSubPix, as in
mmsba.ba.chessboard) and ChArUco corners (cv2.aruco.CharucoDetector). Point ids are the field's
``point_prefix`` + the corner number (from 1, OpenCV's order); pixels in COLMAP's convention
(OpenCV's corners + 0.5).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.targets.definition import TargetSpec


def charuco_board(spec: TargetSpec):
    import cv2

    board = cv2.aruco.CharucoBoard(tuple(spec.pattern), spec.square_m, spec.marker_size_m, spec.cv_dictionary())
    board.setLegacyPattern(spec.legacy_pattern)
    return board


def charuco_points(spec: TargetSpec) -> tuple[list[str], np.ndarray]:
    """ChArUco corner ids and board-frame coordinates (N, 3) m, in OpenCV's corner order."""
    xyz = np.asarray(charuco_board(spec).getChessboardCorners(), float).reshape(-1, 3)
    return [f"{spec.point_prefix}{i + 1:03d}" for i in range(len(xyz))], xyz


def detect_chessboard(path: Path, spec: TargetSpec) -> tuple[list[str], np.ndarray]:
    """Point ids and corners (N, 2) px of a chessboard image; empty when the board is not found."""
    from mmsba.ba.chessboard import detect_corners

    used, corners, _ = detect_corners([path], tuple(spec.pattern))
    if not used:
        return [], np.empty((0, 2))
    c = corners[0] + 0.5
    return [f"{spec.point_prefix}{i + 1:03d}" for i in range(len(c))], c


def detect_charuco(gray: np.ndarray, spec: TargetSpec, detector=None) -> tuple[list[str], np.ndarray, dict]:
    """ChArUco corner ids and positions (N, 2) px; and the board's marker detections (OpenCV's
    corners and ids, for the marker-centre check)."""
    import cv2

    detector = detector or cv2.aruco.CharucoDetector(charuco_board(spec))
    cc, cids, mc, mids = detector.detectBoard(gray)
    markers = {"corners": mc if mc is not None else (), "ids": mids.ravel() if mids is not None else np.empty(0, int)}
    if cids is None or len(cids) == 0:
        return [], np.empty((0, 2)), markers
    ids = [f"{spec.point_prefix}{int(i) + 1:03d}" for i in cids.ravel()]
    return ids, cc.reshape(-1, 2).astype(float) + 0.5, markers


def charuco_marker_centre_offsets(gray: np.ndarray, spec: TargetSpec) -> np.ndarray:
    """Pixel-convention guard on a real ChArUco photo: for each marker whose square has four detected
    ChArUco corners, our marker centre (edge fit, mmsba.targets.markers) minus the intersection of
    the square's diagonals from OpenCV's corners (cornerSubPix on the chessboard saddles, an
    independent detector). Returns (K, 2) px; a pixel-centre error would show as a common offset.
    No lens model: both centres are taken in the image (the square is small)."""
    from mmsba.io.cameras import CameraModel
    from mmsba.targets.markers import IdealPixels, _diagonal_centre, measure_marker

    board = charuco_board(spec)
    ids, xy, markers = detect_charuco(gray, spec)
    if not ids:
        return np.empty((0, 2))
    corner_xy = {int(p[len(spec.point_prefix):]) - 1: q for p, q in zip(ids, xy, strict=True)}
    chess = np.asarray(board.getChessboardCorners(), float).reshape(-1, 3)[:, :2]
    obj = [np.asarray(o, float).reshape(4, 3)[:, :2] for o in board.getObjPoints()]
    board_ids = list(np.asarray(board.getIds()).ravel())
    h, w = gray.shape
    pinhole = IdealPixels(CameraModel("img", "PINHOLE", w, h, np.array([w, w, w / 2, h / 2], float)))
    image = gray.astype(np.float32)
    n_cells = spec.cv_dictionary().markerSize + 2
    half = spec.square_m / 2
    out = []
    for c, mid in zip(markers["corners"], markers["ids"], strict=True):
        if int(mid) not in board_ids:
            continue
        centre = obj[board_ids.index(int(mid))].mean(0)
        square = centre + half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])  # board frame
        k = [int(np.argmin(np.linalg.norm(chess - s, axis=1))) for s in square]
        if any(np.linalg.norm(chess[k[i]] - square[i]) > 1e-6 or k[i] not in corner_xy for i in range(4)):
            continue
        ref = _diagonal_centre(np.array([corner_xy[i] for i in k]))
        m, _ = measure_marker(image, pinhole, np.asarray(c).reshape(4, 2), n_cells, "centre")
        if m is not None:
            out.append(m.xy - ref)
    return np.array(out).reshape(-1, 2)
