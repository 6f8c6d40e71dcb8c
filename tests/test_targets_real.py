"""Real images through `mmsba measure` + `mmsba field-ba`: the OpenCV chessboard set and the
PhotonVision ChArUco photos against OpenCV's own calibration; and the pixel-centre guard (our
marker centres against OpenCV's ChArUco corners on the same photos)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

# ../shared/data from the project root (MMSBA_SHARED_DATA overrides it, e.g. from a git worktree)
SHARED = Path(os.environ.get("MMSBA_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
CHESS = SHARED / "opencv_chessboard_left"
CHARUCO = SHARED / "photonvision_charuco_lifecam"


def _field(tmp: Path, targets: str) -> Path:
    f = tmp / "field.toml"
    f.write_text(f'name = "board"\n[origin]\nlat = 0.0\nlon = 0.0\nh = 0.0\n[targets]\n{targets}\n')
    return f


def _cameras(tmp: Path, w: int, h: int) -> Path:
    p = tmp / "cameras.json"
    p.write_text(json.dumps({"cam": {"model": "FULL_OPENCV", "width": w, "height": h,
                                     "params": [float(w), float(w), w / 2, h / 2] + [0.0] * 8}}))
    return p


def _measure_and_adjust(tmp: Path, images: Path, field: Path, cameras: Path) -> tuple[float, dict, list]:
    """RMS reprojection error (px, per point as OpenCV's) of measure → field-ba, the summary, the project."""
    from mmsba.ba.job import field_ba_job
    from mmsba.io.project import load_project
    from mmsba.targets.measure import measure_folder

    measure_folder(images, field, cameras, tmp / "proj")
    s = field_ba_job(tmp / "proj", tmp / "ba", snooping=False)
    n = s["counts"]["observations_used"]
    return float(np.sqrt(s["sigma0"] ** 2 * s["redundancy"] / n)), s, load_project(tmp / "proj")


def _board_views(proj, spec):
    """Per image: board points (N, 3) float32 and OpenCV-convention corners (N, 2) float32."""
    ids, xyz = spec.board_points()
    index = {p: i for i, p in enumerate(ids)}
    o = proj.observations
    obj, img = [], []
    for iid in proj.images.ids:
        sel = [k for k, s in enumerate(o.image_ids) if s == iid]
        obj.append(xyz[[index[o.point_ids[k]] for k in sel]].astype(np.float32))
        img.append((o.xy[sel] - 0.5).astype(np.float32))
    return obj, img


@pytest.mark.skipif(not CHESS.is_dir(), reason=f"chessboard images not found at {CHESS}")
def test_chessboard_through_measure_matches_cv2(tmp_path):
    import cv2

    from mmsba.targets.definition import read_targets

    field = _field(tmp_path, 'type = "chessboard"\npattern = [9, 6]\nsquare_m = 0.02')
    rms, s, proj = _measure_and_adjust(tmp_path, CHESS, field, _cameras(tmp_path, 640, 480))
    assert len(proj.images) == 13 and len(proj.observations) == 13 * 54
    obj, img = _board_views(proj, read_targets(field))
    cv_rms = cv2.calibrateCameraExtended(obj, img, (640, 480), None, None)[0]
    assert abs(cv_rms - 0.408695) < 1e-5  # today's figure (tests/test_ba_chessboard.py)
    assert abs(rms - cv_rms) < 1e-3 * cv_rms


@pytest.mark.skipif(not CHARUCO.is_dir(), reason=f"ChArUco photos not found at {CHARUCO}")
@pytest.mark.parametrize("subset,legacy,n_views,n_corners", [("lifecam_1280_new_pattern", "false", 16, 749),
                                                             ("lifecam_1280_old_pattern", "true", 13, 584)])
def test_charuco_photos_calibrated_beside_opencv(tmp_path, subset, legacy, n_views, n_corners):
    import cv2

    from mmsba.targets.definition import read_targets

    field = _field(tmp_path, f'type = "charuco"\ndictionary = "DICT_4X4_1000"\npattern = [8, 8]\n'
                             f'square_m = 0.0254\nmarker_size_m = 0.01905\nlegacy_pattern = {legacy}')
    rms, s, proj = _measure_and_adjust(tmp_path, CHARUCO / subset, field, _cameras(tmp_path, 1280, 720))
    assert len(proj.images) == n_views and len(proj.observations) == n_corners
    obj, img = _board_views(proj, read_targets(field))
    cv_rms = cv2.calibrateCamera(obj, img, (1280, 720), None, None)[0]  # OpenCV on the same corners
    assert abs(rms - cv_rms) < 2e-3 * cv_rms


@pytest.mark.skipif(not CHARUCO.is_dir(), reason=f"ChArUco photos not found at {CHARUCO}")
def test_pixel_centre_convention_on_real_photos():
    """Our marker centres vs the diagonals of OpenCV's ChArUco corners (an independent detector).
    A pixel-convention error d in our code gives offset c + d on a photo and -c + d on the photo
    turned by 180 degrees (c: whatever the print and the lens put between the two): d = mean / 2."""
    import cv2

    from mmsba.targets.boards import charuco_marker_centre_offsets
    from mmsba.targets.definition import TargetSpec

    spec = TargetSpec("charuco", "DICT_4X4_1000", 0.01905, pattern=(8, 8), square_m=0.0254)
    d = []
    for f in sorted((CHARUCO / "lifecam_1280_new_pattern").glob("*.jpg"))[:2]:
        g = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        a = charuco_marker_centre_offsets(g, spec)
        b = charuco_marker_centre_offsets(np.ascontiguousarray(cv2.rotate(g, cv2.ROTATE_180)), spec)
        assert len(a) >= 9 and len(a) == len(b)
        d.append((a.mean(0) + b.mean(0)) / 2)
    np.testing.assert_allclose(np.mean(d, axis=0), 0.0, atol=0.01)
    # the old-pattern print: the two detectors agree without turning
    old = TargetSpec("charuco", "DICT_4X4_1000", 0.01905, pattern=(8, 8), square_m=0.0254, legacy_pattern=True)
    off = np.vstack([charuco_marker_centre_offsets(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), old)
                     for f in sorted((CHARUCO / "lifecam_1280_old_pattern").glob("*.jpg"))[:5]])
    assert len(off) > 70
    np.testing.assert_allclose(off.mean(0), 0.0, atol=4 * off.std(0).max() / np.sqrt(len(off)) + 0.01)
