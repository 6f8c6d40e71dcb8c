"""`mmsba measure`: a folder of images of a target field → a project folder (images.csv,
observations.csv with each point's covariance, and the field's files), plus a report of everything
left out (unknown marker ids, undecoded candidates, border cuts, failed fits, images without a
camera or of the wrong size).

Image ids are the file names without extension. The camera of an image comes from an images.csv
(``--images``, which also gives the exposure time), else from the name's last ``_`` part when it is a
camera id of cameras.json (the rig's naming ``cal0001_cam3``), else from the only camera there is.
Without an images.csv the exposure times are unknown and written empty (NaN).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mmsba.io.cameras import CameraModel, read_cameras
from mmsba.io.control_points import ControlPoints, read_control_points, read_field
from mmsba.io.errors import InputError
from mmsba.targets.definition import TargetSpec, read_targets

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm")
BOARD_POINT_SIGMA_M = 1e-6  # board corners are held (as good as) fixed: the board is the datum


@dataclass
class ImageResult:
    """Measurements of one image: point ids, xy (K, 2) px, covariances (K, 2, 2) px² (NaN for board
    corners: no fit sigma, the project default applies) and the counts."""

    image_id: str
    point_ids: list[str] = field(default_factory=list)
    xy: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    cov: np.ndarray = field(default_factory=lambda: np.empty((0, 2, 2)))
    counts: dict = field(default_factory=dict)
    error: str = ""


def camera_of(image_id: str, cameras: dict[str, CameraModel]) -> str | None:
    """The rig's naming: the last ``_`` part of the id when it is a camera id; the only camera otherwise."""
    tail = image_id.rsplit("_", 1)[-1]
    if tail in cameras:
        return tail
    return next(iter(cameras)) if len(cameras) == 1 else None


def read_camera_precision(path: str | Path,
                          cameras: dict[str, CameraModel]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The camera parameters' covariance per camera from a camera_precision.json (what ``mmsba field-ba``
    writes; for factory cameras written by hand): ``{camera_id: {"parameters": {name: {"sigma": s, ...}},
    "correlation_order": [names], "correlation": [[...]]}}``, names of ``CameraModel.param_names``, sigmas
    in the parameters' units (px, unitless). Without "correlation" the parameters are independent.
    Returns {camera_id: (parameter indices, covariance)}; cameras not in the file have none."""
    from mmsba.io.errors import json_key_line, parse_json, read_text

    path = Path(path)
    text = read_text(path)
    data = parse_json(text, path)
    if not isinstance(data, dict):
        raise InputError(path, "expected an object of camera_id: {parameters, correlation_order, correlation}", 1)
    out = {}
    for cid, d in data.items():
        line = json_key_line(text, cid)
        if cid not in cameras:
            raise InputError(path, f"camera '{cid}' is not in cameras.json", line, cid)
        if not isinstance(d, dict) or not isinstance(d.get("parameters"), dict):
            raise InputError(path, f"camera '{cid}' has no 'parameters' object", line, "parameters")
        names = cameras[cid].param_names
        order = d.get("correlation_order", list(d["parameters"]))
        if not isinstance(order, list) or set(order) != set(d["parameters"]):
            raise InputError(path, f"camera '{cid}': correlation_order must list the parameters", line,
                             "correlation_order")
        sig = []
        for name in order:
            if name not in names:
                raise InputError(path, f"camera '{cid}': '{name}' is not a parameter of {cameras[cid].model} "
                                 f"({', '.join(names)})", line, name)
            v = d["parameters"][name]
            s = v.get("sigma") if isinstance(v, dict) else None
            if not isinstance(s, (int, float)) or isinstance(s, bool) or not np.isfinite(s) or s < 0:
                raise InputError(path, f"camera '{cid}': parameter '{name}' needs a finite sigma >= 0", line, name)
            sig.append(float(s))
        sig = np.array(sig)
        R = np.eye(len(order))
        if d.get("correlation") not in (None, []):
            R = np.asarray(d["correlation"], float)
            if R.shape != (len(order), len(order)) or not np.allclose(R, R.T, atol=1e-9):
                raise InputError(path, f"camera '{cid}': correlation must be a symmetric "
                                 f"{len(order)} x {len(order)} matrix", line, "correlation")
            if np.linalg.eigvalsh(R).min() < -1e-6:
                raise InputError(path, f"camera '{cid}': correlation is not positive semi-definite", line,
                                 "correlation")
        out[cid] = (np.array([names.index(n) for n in order]), R * np.outer(sig, sig))
    return out


def measure_image(path: Path, camera: CameraModel, spec: TargetSpec,
                  camera_cov: tuple[np.ndarray, np.ndarray] | None = None) -> ImageResult:
    """Detect and measure the field's targets in one image file (``camera_cov``: the camera parameters'
    covariance, ``read_camera_precision``; added to the points' covariances)."""
    import cv2

    res = ImageResult(path.stem)
    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if gray is None:
        res.error = "unreadable"
        return res
    if gray.shape != (camera.height, camera.width):
        res.error = f"size {gray.shape[1]}x{gray.shape[0]} is not the camera's {camera.width}x{camera.height}"
        return res
    if spec.type == "aruco":
        from mmsba.targets.markers import measure_markers

        meas, counts = measure_markers(gray, camera, spec, camera_cov=camera_cov)
        res.point_ids = list(meas)
        res.xy = np.array([m.xy for m in meas.values()]).reshape(-1, 2)
        res.cov = np.array([m.cov for m in meas.values()]).reshape(-1, 2, 2)
        res.counts = asdict(counts)
        return res
    if spec.type == "chessboard":
        from mmsba.targets.boards import detect_chessboard

        ids, xy = detect_chessboard(path, spec)
        res.counts = {"boards_found": int(bool(ids)), "corners": len(ids)}
    else:
        from mmsba.targets.boards import detect_charuco

        ids, xy, markers = detect_charuco(gray, spec)
        res.counts = {"boards_found": int(bool(ids)), "corners": len(ids), "markers": len(markers["ids"])}
    res.point_ids, res.xy = ids, xy
    res.cov = np.full((len(ids), 2, 2), np.nan)
    return res


def _measure_args(args) -> ImageResult:
    return measure_image(*args)


def list_images(image_dir: Path) -> list[Path]:
    if not image_dir.is_dir():
        raise InputError(image_dir, "not a folder of images")
    paths = sorted(p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputError(image_dir, f"no images ({', '.join(IMAGE_SUFFIXES)})")
    return paths


def _control_points(spec: TargetSpec, field_path: Path, control_points: Path | None) -> ControlPoints:
    if spec.type == "aruco":
        path = control_points or field_path.parent / "control_points.csv"
        return read_control_points(path)  # markers of unsurveyed points become tie points
    ids, xyz = spec.board_points()
    return ControlPoints(ids, xyz, np.full(xyz.shape, BOARD_POINT_SIGMA_M), ["control"] * len(ids))


def measure_folder(image_dir: str | Path, field_path: str | Path, cameras_path: str | Path, out: str | Path,
                   images_csv: str | Path | None = None, control_points: str | Path | None = None,
                   trajectory: str | Path | None = None, sigma_px: float = 1.0, jobs: int = 1,
                   progress=None, camera_precision: str | Path | None = None) -> dict:
    """Measure every image of ``image_dir`` and write the project folder ``out``; returns the summary
    (also written as measure_report.json and .md). ``progress(done, total)`` after each image.
    ``camera_precision``: the cameras' parameter covariance (``read_camera_precision``); without it the
    stated covariances hold for the camera model as given (its error is in none of them)."""
    from mmsba.io.images import Images, Observations, read_images
    from mmsba.io.project import Project, save_project
    from mmsba.io.trajectory import read_trajectory

    image_dir, field_path, out = Path(image_dir), Path(field_path), Path(out)
    spec = read_targets(field_path)
    fld = read_field(field_path)
    cameras = read_cameras(cameras_path)
    cam_cov = read_camera_precision(camera_precision, cameras) if camera_precision else {}
    cp = _control_points(spec, field_path, Path(control_points) if control_points else None)
    paths = list_images(image_dir)
    listed = read_images(images_csv) if images_csv else None
    listed_idx = listed.index() if listed else {}
    skipped: dict[str, list[str]] = {"no camera": [], "not in images.csv": [], "unknown camera": []}
    work, cams, times = [], [], []
    for p in paths:
        iid = p.stem
        if listed is not None:
            if iid not in listed_idx:
                skipped["not in images.csv"].append(iid)
                continue
            cid, t = listed.camera_ids[listed_idx[iid]], float(listed.time[listed_idx[iid]])
            if cid not in cameras:
                skipped["unknown camera"].append(iid)
                continue
        else:
            cid, t = camera_of(iid, cameras), float("nan")  # unknown: written empty
            if cid is None:
                skipped["no camera"].append(iid)
                continue
        work.append((p, cameras[cid], spec, cam_cov.get(cid)))
        cams.append(cid)
        times.append(t)
    results: list[ImageResult] = []
    if jobs > 1 and len(work) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs) as ex:
            for k, r in enumerate(ex.map(_measure_args, work, chunksize=1), 1):
                results.append(r)
                if progress:
                    progress(k, len(work))
    else:
        for k, a in enumerate(work, 1):
            results.append(measure_image(*a))
            if progress:
                progress(k, len(work))
    failed = {r.image_id: r.error for r in results if r.error}
    ok = [(r, c, t) for r, c, t in zip(results, cams, times, strict=True) if not r.error]
    images = Images([r.image_id for r, _, _ in ok], [c for _, c, _ in ok], np.array([t for _, _, t in ok], float))
    im_ids = [r.image_id for r, _, _ in ok for _ in r.point_ids]
    pt_ids = [p for r, _, _ in ok for p in r.point_ids]
    xy = np.vstack([r.xy for r, _, _ in ok]) if ok else np.empty((0, 2))
    cov = np.concatenate([r.cov for r, _, _ in ok]) if ok else np.empty((0, 2, 2))
    sig = np.sqrt((cov[:, 0, 0] + cov[:, 1, 1]) / 2) if len(cov) else np.empty(0)
    obs = Observations(im_ids, pt_ids, xy, sig)
    traj = read_trajectory(trajectory) if trajectory else None
    project = Project(name=f"measured-{image_dir.name}", field=fld, control_points=cp,
                      cameras={c: cameras[c] for c in sorted(set(images.camera_ids))} or cameras,
                      images=images, observations=obs, trajectory=traj, observation_sigma_px=sigma_px)
    save_project(out, project)
    _write_observations_with_covariance(out / "observations.csv", obs, cov)
    summary = _summary(spec, paths, results, skipped, failed, obs, images_csv is not None)
    used = sorted(set(cams))
    summary["camera_model_error"] = (
        {"from": str(camera_precision), "cameras": [c for c in used if c in cam_cov],
         "cameras_without": [c for c in used if c not in cam_cov]} if camera_precision else
        "not in the covariances: no camera precision given (--camera-precision); the stated covariances "
        "assume the camera model is exact")
    from mmsba.io.atomic import write_json, write_text

    write_json(out / "measure_report.json", summary)
    write_text(out / "measure_report.md", report_markdown(summary))
    return summary


def _write_observations_with_covariance(path: Path, obs, cov: np.ndarray) -> None:
    """observations.csv with the full 2 x 2 covariance beside sigma_px (extra columns; px²)."""
    from mmsba.io.csvtable import write_csv

    cols = {"image_id": obs.image_ids, "point_id": obs.point_ids, "x": obs.xy[:, 0], "y": obs.xy[:, 1]}
    if np.isfinite(obs.sigma_px).any():
        cols |= {"sigma_px": obs.sigma_px, "cov_xx": cov[:, 0, 0], "cov_xy": cov[:, 0, 1], "cov_yy": cov[:, 1, 1]}
    write_csv(path, cols)


def _summary(spec: TargetSpec, paths, results: list[ImageResult], skipped, failed, obs, have_times: bool) -> dict:
    tot: Counter = Counter()
    fit_failed: Counter = Counter()
    unknown: Counter = Counter()
    for r in results:
        for k, v in r.counts.items():
            if k == "unknown_ids":
                unknown.update(v)
                tot["unknown_ids"] += len(v)
            elif k == "fit_failed":
                fit_failed.update(v)
                tot["fit_failed"] += sum(v.values())
            else:
                tot[k] += int(v)
    per_image = [len(r.point_ids) for r in results if not r.error]
    sig = obs.sigma_px[np.isfinite(obs.sigma_px)]
    return {
        "targets": spec.type,
        "images": {"files": len(paths), "measured": len(per_image), "failed": failed,
                   "skipped": {k: v for k, v in skipped.items() if v}},
        "observations": len(obs),
        "points_measured": len(set(obs.point_ids)),
        "per_image": {"min": min(per_image, default=0), "median": float(np.median(per_image)) if per_image else 0,
                      "max": max(per_image, default=0)},
        "counts": dict(tot),
        "fit_failed": dict(fit_failed),
        "unknown_ids": {str(k): v for k, v in sorted(unknown.items())},
        "sigma_px": ({"median": float(np.median(sig)), "p90": float(np.percentile(sig, 90))} if sig.size
                     else "none from the fit: the project default applies"),
        "times": "from images.csv" if have_times else "unknown: written empty",
    }


def report_markdown(s: dict) -> str:
    c = s["counts"]
    lines = [f"# Target measurement ({s['targets']})", "",
             f"- images: {s['images']['measured']} measured of {s['images']['files']} files"
             + (f"; failed: {len(s['images']['failed'])}" if s["images"]["failed"] else "")
             + "".join(f"; {k}: {len(v)}" for k, v in s["images"]["skipped"].items()),
             f"- observations: {s['observations']} of {s['points_measured']} points "
             f"(per image min {s['per_image']['min']}, median {s['per_image']['median']:g}, "
             f"max {s['per_image']['max']})",
             f"- exposure times: {s['times']}"]
    cme = s.get("camera_model_error")
    if isinstance(cme, dict):
        lines.append(f"- camera model error: in the covariances, from {cme['from']} "
                     f"({len(cme['cameras'])} cameras"
                     + (f"; none for {', '.join(cme['cameras_without'])}" if cme["cameras_without"] else "") + ")")
    elif cme:
        lines.append(f"- camera model error: {cme}")
    if isinstance(s["sigma_px"], dict):
        sp = s["sigma_px"]
        lines.append(f"- measured sigma: median {sp['median']:.3f} px, 90 % below {sp['p90']:.3f} px")
    lines += ["", "| count | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in c.items()]
    if s["fit_failed"]:
        lines += ["", "Markers detected but not measured:", ""] + [f"- {k}: {v}" for k, v in s["fit_failed"].items()]
    if s["unknown_ids"]:
        lines += ["", "Marker ids not in the field (id: times seen): "
                  + ", ".join(f"{k}: {v}" for k, v in s["unknown_ids"].items())]
    for k, v in s["images"]["failed"].items():
        lines.append(f"- image {k}: {v}")
    return "\n".join(lines) + "\n"
