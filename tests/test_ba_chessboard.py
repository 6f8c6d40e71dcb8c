"""Real images: the OpenCV chessboard set self-calibrated by our adjustment vs cv2.calibrateCamera."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mmsba.ba.adjust import AdjustOptions, adjust
from mmsba.ba.chessboard import board_points, chessboard_field, detect_corners
from mmsba.ba.resection import resect_images

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opencv_chessboard_left"  # ../shared/data


@pytest.mark.skipif(not DATA.is_dir(), reason=f"chessboard images not found at {DATA}")
def test_chessboard_matches_cv2_calibrate_camera():
    used, corners, size = detect_corners(sorted(DATA.glob("*.jpg")))
    assert len(used) == 13
    obj = board_points().astype(np.float32)
    rms, K, dist, _, _, std_intr, _, _ = cv2.calibrateCameraExtended(
        [obj] * len(corners), [c.astype(np.float32) for c in corners], size, None, None
    )
    cv = np.r_[K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, dist.ravel()[:5]]  # COLMAP pixel origin
    cv_sigma = std_intr.ravel()[:9]
    cv_order = [0, 1, 2, 3, 4, 5, 6, 7, 8]  # fx fy cx cy k1 k2 p1 p2 k3 in both

    data = chessboard_field(corners, size)
    rep = resect_images(data, max_error_px=40.0)
    assert not rep.failed
    res, _ = adjust(data, rep.cam_from_world, {p.point_id: p.xyz for p in data.points}, AdjustOptions())
    ours = res.cameras[1].params[:9]
    ours_sigma = res.camera_sigma(1)[:9]
    our_rms = np.sqrt(np.sum(res.residuals_px**2) / len(res.residuals_px))
    assert abs(our_rms - rms) < 1e-3 * rms
    np.testing.assert_array_less(np.abs(ours - cv[cv_order]), cv_sigma)  # within their standard deviations
    np.testing.assert_allclose(ours_sigma, cv_sigma, rtol=0.02)
