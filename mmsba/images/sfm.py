"""Features, matches and a first reconstruction of a set of photos with pycolmap (SIFT, exhaustive matching,
incremental mapping), the start of `mmsba images-to-project`.

The focal length comes from EXIF (:mod:`mmsba.images.exif`; pycolmap's own reader guesses it for phones
without a sensor-database entry, and its mapper then registers few images: docs/library-facts.md); one
camera (pycolmap ``RADIAL``: f, cx, cy, k1, k2) per group of images with the same size and EXIF focal
length, refined by the mapper (focal and distortion; principal point held at the centre). The model is in
an arbitrary similarity frame: :func:`align_to_control` takes it to the mapping frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.images.exif import PhotoExif

log = logging.getLogger(__name__)

#: COLMAP's default focal length factor when EXIF has none (f = 1.2 · max(width, height))
DEFAULT_FOCAL_FACTOR = 1.2


@dataclass
class SfmOptions:
    max_image_size: int = 3200
    max_num_features: int = 8192
    #: folder of masks named IMAGE.png (COLMAP's convention; white = use)
    mask_dir: Path | None = None
    num_threads: int = -1


def camera_groups(exifs: list[PhotoExif]) -> dict[tuple[int, int, float], list[str]]:
    """Images grouped by (width, height, focal px); an image without an EXIF focal gets COLMAP's default."""
    groups: dict[tuple[int, int, float], list[str]] = {}
    for e in exifs:
        f = e.focal_px if e.focal_px else DEFAULT_FOCAL_FACTOR * max(e.width, e.height)
        groups.setdefault((e.width, e.height, round(float(f), 3)), []).append(e.name)
    return groups


def reconstruct(image_dir: Path, exifs: list[PhotoExif], work: Path, opts: SfmOptions | None = None,
                say: Callable[[str], None] = print):
    """SIFT features, exhaustive matching and incremental mapping of the images of ``exifs`` in ``image_dir``
    (scratch files in ``work``). Returns the largest reconstruction (pycolmap.Reconstruction) and timings."""
    import pycolmap

    opts = opts or SfmOptions()
    pycolmap.logging.minloglevel = 2  # COLMAP's INFO lines would bury our progress: warnings and errors only
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    if db.exists():
        db.unlink()
    secs = {}
    t0 = time.perf_counter()
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = opts.num_threads
    ext.max_image_size = opts.max_image_size
    ext.sift.max_num_features = opts.max_num_features
    for (w, h, f), names in camera_groups(exifs).items():
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "RADIAL"
        reader.camera_params = f"{f},{w / 2},{h / 2},0,0"
        if opts.mask_dir is not None:
            reader.mask_path = str(opts.mask_dir)
        say(f"features: {len(names)} image(s) of {w}×{h} px, f {f:.1f} px")
        pycolmap.extract_features(db, image_dir, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu)
    secs["features"] = time.perf_counter() - t0
    say("matching (exhaustive)")
    t1 = time.perf_counter()
    mo = pycolmap.FeatureMatchingOptions()
    mo.num_threads = opts.num_threads
    pycolmap.match_exhaustive(db, matching_options=mo, device=pycolmap.Device.cpu)
    secs["matching"] = time.perf_counter() - t1
    say("incremental mapping")
    t2 = time.perf_counter()
    mp = pycolmap.IncrementalPipelineOptions()
    mp.num_threads = opts.num_threads
    recs = pycolmap.incremental_mapping(db, image_dir, work / "sparse", mp)
    secs["mapping"] = time.perf_counter() - t2
    if not recs:
        raise RuntimeError(f"pycolmap registered no image pair of the {len(exifs)} images in {image_dir} "
                           "(too few matches: overlap, texture, or masks?)")
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    return best, secs


def triangulate_rays(centres: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Least-squares point nearest to rays (centres (n, 3), directions (n, 3))."""
    d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(P.sum(0), np.einsum("nij,nj->i", P, centres))


def image_rays(rec, name: str, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Centre and world-frame ray directions of pixels ``xy`` (COLMAP px) in the registered image ``name``."""
    img = rec.find_image_with_name(name)
    if img is None or not img.has_pose:
        return None
    cam = rec.camera(img.camera_id)
    uv = np.asarray(cam.cam_from_img(np.asarray(xy, float).reshape(-1, 2)))
    wfc = img.cam_from_world().inverse()
    R = wfc.rotation.matrix()
    d = np.hstack([uv, np.ones((len(uv), 1))]) @ R.T
    return np.asarray(wfc.translation, float), d
