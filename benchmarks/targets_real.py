"""Benchmark: real images through `mmsba measure` + `mmsba field-ba` beside OpenCV's own calibration
of the same images (OpenCV chessboard set; PhotonVision ChArUco photos with cv2.aruco.CharucoDetector
+ cv2.calibrateCamera), and the pixel-centre guard on the ChArUco photos.

Run: PYTHONPATH=. python benchmarks/targets_real.py [--data ../shared/data] [--work /tmp/targets_real]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

BOARDS = [
    ("opencv_chessboard_left", 'type = "chessboard"\npattern = [9, 6]\nsquare_m = 0.02', (640, 480)),
    ("photonvision_charuco_lifecam/lifecam_1280_new_pattern",
     'type = "charuco"\ndictionary = "DICT_4X4_1000"\npattern = [8, 8]\nsquare_m = 0.0254\n'
     'marker_size_m = 0.01905\nlegacy_pattern = false', (1280, 720)),
    ("photonvision_charuco_lifecam/lifecam_1280_old_pattern",
     'type = "charuco"\ndictionary = "DICT_4X4_1000"\npattern = [8, 8]\nsquare_m = 0.0254\n'
     'marker_size_m = 0.01905\nlegacy_pattern = true', (1280, 720)),
]


def opencv_calibration(folder: Path, spec, size) -> tuple[float, np.ndarray, int]:
    """OpenCV's own detector and calibration of the same images: RMS, [fx fy cx cy] (OpenCV origin)."""
    import cv2

    from mmsba.ba.chessboard import board_points, detect_corners
    from mmsba.targets.boards import charuco_board

    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".png"))
    if spec.type == "chessboard":
        _, corners, _ = detect_corners(paths, tuple(spec.pattern))
        obj = [board_points(tuple(spec.pattern), spec.square_m).astype(np.float32)] * len(corners)
        img = [c.astype(np.float32) for c in corners]
    else:
        board = charuco_board(spec)
        det = cv2.aruco.CharucoDetector(board)
        obj, img = [], []
        for p in paths:
            cc, ids, _, _ = det.detectBoard(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
            if ids is not None and len(ids) >= 6:
                o, i = board.matchImagePoints(cc, ids)
                obj.append(o)
                img.append(i)
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    return rms, np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), sum(len(i) for i in img)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data")
    ap.add_argument("--work", type=Path, default=Path("/tmp/targets_real"))
    args = ap.parse_args()
    from mmsba.ba.job import field_ba_job
    from mmsba.targets.definition import read_targets
    from mmsba.targets.measure import measure_folder

    print("| images | views | corners | ours: RMS px | OpenCV: RMS px | ours fx, fy, cx, cy | OpenCV fx, fy, cx, cy |")
    print("|---|---|---|---|---|---|---|")
    for sub, targets, (w, h) in BOARDS:
        folder = args.data / sub
        if not folder.is_dir():
            print(f"| {sub} | not found | | | | | |")
            continue
        work = args.work / sub.replace("/", "_")
        work.mkdir(parents=True, exist_ok=True)
        origin = 'name = "board"\n[origin]\nlat = 0.0\nlon = 0.0\nh = 0.0\n'
        (work / "field.toml").write_text(f"{origin}[targets]\n{targets}\n")
        start = [float(w), float(w), w / 2, h / 2] + [0.0] * 8  # f = width, centred, no distortion
        (work / "cameras.json").write_text(json.dumps({"cam": {"model": "FULL_OPENCV", "width": w, "height": h,
                                                               "params": start}}))
        m = measure_folder(folder, work / "field.toml", work / "cameras.json", work / "project")
        s = field_ba_job(work / "project", work / "ba", snooping=False)
        n = s["counts"]["observations_used"]
        rms = np.sqrt(s["sigma0"] ** 2 * s["redundancy"] / n)
        cam = json.loads((work / "ba" / "cameras.json").read_text())["cam"]["params"][:4]
        cv_rms, cv_k, cv_n = opencv_calibration(folder, read_targets(work / "field.toml"), (w, h))
        ours = f"{cam[0]:.2f}, {cam[1]:.2f}, {cam[2] - 0.5:.2f}, {cam[3] - 0.5:.2f}"
        theirs = ", ".join(f"{v:.2f}" for v in cv_k)
        print(f"| {sub} | {m['images']['measured']} | {n} ({cv_n}) | {rms:.4f} | {cv_rms:.4f} | {ours} | {theirs} |")
    guard(args.data / "photonvision_charuco_lifecam")


def guard(folder: Path) -> None:
    import cv2

    from mmsba.targets.boards import charuco_marker_centre_offsets
    from mmsba.targets.definition import TargetSpec

    print("\n| photos | markers | mean offset (ours - OpenCV diagonals) px | same, photos turned 180 deg | "
          "convention error d = (a + b) / 2 px | RMS offset px |")
    print("|---|---|---|---|---|---|")
    for sub, legacy in (("lifecam_1280_new_pattern", False), ("lifecam_1280_old_pattern", True)):
        spec = TargetSpec("charuco", "DICT_4X4_1000", 0.01905, pattern=(8, 8), square_m=0.0254, legacy_pattern=legacy)
        a, b = [], []
        for f in sorted((folder / sub).glob("*.jpg")):
            g = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
            a.append(charuco_marker_centre_offsets(g, spec))
            b.append(charuco_marker_centre_offsets(np.ascontiguousarray(cv2.rotate(g, cv2.ROTATE_180)), spec))
        a, b = np.vstack(a), np.vstack(b)
        fmt = lambda v: f"{v[0]:+.3f}, {v[1]:+.3f}"  # noqa: E731
        print(f"| {sub} | {len(a)} | {fmt(a.mean(0))} | {fmt(b.mean(0))} | {fmt((a.mean(0) + b.mean(0)) / 2)} "
              f"| {np.sqrt(np.mean(np.sum(a**2, 1))):.3f} |")


if __name__ == "__main__":
    main()
