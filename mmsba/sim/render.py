"""Rendered images of a simulated field: coded markers on their walls seen through the true camera
model (with distortion), then optical blur, uneven light, partial occlusion and sensor noise.

Each output pixel is the mean of ``supersample``² jittered samples (one uniformly placed in each cell
of a regular sub-grid, so the mean is an unbiased estimate of the pixel's area integral); each sample
is undistorted to a ray through the inverse camera model (pycolmap ``cam_from_img``), intersected with
the marker's plane and looked up in the marker bitmap. Pixel convention: COLMAP's (docs/conventions.md),
pixel (col i, row j) covers [i, i+1) x [j, j+1) and its centre is (i + 0.5, j + 0.5).

A marker of side ``marker_size_m`` sits on a white panel with a quiet zone of one cell; for a facade
target the bitmap's right is the viewer's right and its top is up; a ground target's top is north.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.io.cameras import CameraModel
from mmsba.sim.world import Scene
from mmsba.targets.definition import TargetSpec

REFLECTANCE_WHITE, REFLECTANCE_BLACK = 0.85, 0.06
#: truth of each drawn marker: surveyed point's projection x, y (px), mean and shortest projected side (px)
TRUTH_COLUMNS = ("image_id", "point_id", "marker_id", "x", "y", "size_px", "min_side_px", "fully_visible", "cut",
                 "occluded")


@dataclass
class RenderOptions:
    """Image formation; blur and noise in output pixels and 8-bit grey levels (DN)."""

    blur_px: float = 0.6  # Gaussian optical blur sigma
    noise_dn: float = 2.0  # Gaussian sensor noise sigma (added after blur, per pixel)
    light_gradient: float = 0.3  # illumination falls by up to this fraction across the image
    vignetting: float = 0.25  # illumination falls by this fraction at the image corners
    exposure_dn: float = 240.0  # grey level of a white target under full light
    occlusion_fraction: float = 0.03  # fraction of markers crossed by a dark bar (a pole, a branch)
    supersample: int = 4  # jittered samples per pixel side
    max_range_m: float = 60.0
    max_incidence_deg: float = 80.0
    max_normalized_radius: float = 1.6  # keeps rays inside the distortion model's monotonic range
    quiet_zone_cells: float = 1.0
    png_compression: int = 1


def default_targets(scene: Scene, dictionary: str = "DICT_APRILTAG_36h11", marker_size_m: float = 0.5,
                    point: str = "centre") -> TargetSpec:
    """The default field's markers: point i of the scene carries marker id i."""
    import cv2

    n_ids = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).bytesList.shape[0]
    if len(scene.ids) > n_ids:
        raise ValueError(f"{len(scene.ids)} targets but {dictionary} has only {n_ids} markers")
    return TargetSpec("aruco", dictionary, marker_size_m, point, {p: i for i, p in enumerate(scene.ids)})


def marker_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (mapping frame) of the bitmap's right and down on a target facing ``normal``."""
    n = normal / np.linalg.norm(normal)
    if abs(n[2]) > 0.9:  # ground: top to the north, right to the east
        return np.array([1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
    right = np.cross(-n, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return right, np.array([0.0, 0.0, -1.0])


def _top_left(point: np.ndarray, right: np.ndarray, down: np.ndarray, side: float, where: str) -> np.ndarray:
    offs = {"centre": (0.5, 0.5), "corner0": (0, 0), "corner1": (1, 0), "corner2": (1, 1), "corner3": (0, 1)}[where]
    return point - side * (offs[0] * right + offs[1] * down)


class MarkerBitmaps:
    """Marker bitmaps (cells, 0 black / 1 white, with the black border) of one dictionary."""

    def __init__(self, spec: TargetSpec):
        import cv2

        self.dictionary = spec.cv_dictionary()
        self.cells = self.dictionary.markerSize + 2
        self._cache: dict[int, np.ndarray] = {}
        self._cv2 = cv2

    def __call__(self, marker_id: int) -> np.ndarray:
        if marker_id not in self._cache:
            img = self._cv2.aruco.generateImageMarker(self.dictionary, marker_id, self.cells, borderBits=1)
            self._cache[marker_id] = (img > 127).astype(np.float32)
        return self._cache[marker_id]


def _background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A facade-like grey with low-frequency texture (reflectance)."""
    import cv2

    coarse = rng.uniform(0.25, 0.45, (max(2, h // 64), max(2, w // 64))).astype(np.float32)
    return cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)


def _illumination(rng: np.random.Generator, h: int, w: int, opts: RenderOptions) -> np.ndarray:
    xn = ((np.arange(w, dtype=np.float32) + 0.5) / w - 0.5)[None, :]
    yn = ((np.arange(h, dtype=np.float32) + 0.5) / h - 0.5)[:, None]
    ang = rng.uniform(0, 2 * np.pi)
    lin = 1.0 - opts.light_gradient * (0.5 + xn * np.float32(np.cos(ang)) + yn * np.float32(np.sin(ang)))
    vig = 1.0 - opts.vignetting * (xn**2 + yn**2) / 0.5
    return (lin * vig).astype(np.float32)


def plane_coordinates(cam_pc, world_from_cam: Rigid3, sx: np.ndarray, sy: np.ndarray, origin: np.ndarray,
                      right: np.ndarray, down: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coordinates (a along ``right``, b along ``down``, m from ``origin``) on the plane through ``origin``
    of the image positions (sx, sy) (px, COLMAP origin, any shape), and a mask of the positions whose
    ray meets the plane in front of the camera: the inverse camera model (undistort, ray, plane)."""
    shape = sx.shape
    uv = np.asarray(cam_pc.cam_from_img(np.column_stack([sx.ravel(), sy.ravel()]).astype(float)))
    rays = np.column_stack([uv, np.ones(len(uv))]) @ world_from_cam.R.T
    n = np.cross(right, down)
    C = world_from_cam.t
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = ((origin - C) @ n) / (rays @ n)
    X = C + lam[:, None] * rays - origin
    return (X @ right).reshape(shape), (X @ down).reshape(shape), (lam > 0).reshape(shape)


def jittered_samples(px: np.ndarray, py: np.ndarray, s: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``s``² stratified jittered sample positions (K, s*s) in each pixel (px, py) (integer corners)."""
    sub = np.arange(s) / s
    gx, gy = (g.ravel() for g in np.meshgrid(sub, sub))
    k = len(px)
    sx = px[:, None] + gx[None, :] + rng.uniform(0, 1.0 / s, (k, s * s))
    sy = py[:, None] + gy[None, :] + rng.uniform(0, 1.0 / s, (k, s * s))
    return sx, sy


def _panel_value(a, b, front, bitmap, cell: float, side: float, q: float) -> np.ndarray:
    """Reflectance at panel coordinates (m); NaN off the panel."""
    n = bitmap.shape[0]
    in_panel = front & (a >= -q) & (a < side + q) & (b >= -q) & (b < side + q)
    in_marker = (a >= 0) & (a < side) & (b >= 0) & (b < side)
    with np.errstate(invalid="ignore"):
        ia = np.clip(np.nan_to_num(a / cell).astype(int), 0, n - 1)
        ib = np.clip(np.nan_to_num(b / cell).astype(int), 0, n - 1)
    val = np.where(in_marker, np.where(bitmap[ib, ia] > 0.5, REFLECTANCE_WHITE, REFLECTANCE_BLACK), REFLECTANCE_WHITE)
    return np.where(in_panel, val, np.nan)


def render_panel(cam_pc, world_from_cam: Rigid3, box: tuple[int, int, int, int], tl: np.ndarray, right: np.ndarray,
                 down: np.ndarray, bitmap: np.ndarray, side: float, q: float, s: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Panel coverage (H, W) and mean reflectance over the covered part of each pixel of ``box``.

    Pixels whose four corners fall in the same cell (or all off the panel) are uniform when a cell is
    at least two pixels across; every other pixel is the mean of ``s``² jittered samples."""
    x0, y0, x1, y1 = box
    cell = side / bitmap.shape[0]
    gx, gy = np.meshgrid(np.arange(x0, x1 + 1, dtype=float), np.arange(y0, y1 + 1, dtype=float))
    a, b, front = plane_coordinates(cam_pc, world_from_cam, gx, gy, tl, right, down)
    v = _panel_value(a, b, front, bitmap, cell, side, q)
    key = np.where(np.isnan(v), -1.0, v)
    c00, c01, c10, c11 = key[:-1, :-1], key[:-1, 1:], key[1:, :-1], key[1:, 1:]
    uniform = (c00 == c01) & (c00 == c10) & (c00 == c11)
    step = np.hypot(np.diff(a, axis=1), np.diff(b, axis=1))
    if not np.all(np.isfinite(step)) or np.nanmax(step) > cell / 2:
        uniform[:] = False
    cov = np.where(uniform, (c00 >= 0).astype(float), 0.0)
    mean = np.where(uniform & (c00 >= 0), c00, 0.0)
    iy, ix = np.nonzero(~uniform)
    if iy.size:
        sx, sy = jittered_samples(ix + x0, iy + y0, s, rng)
        sa, sb, sf = plane_coordinates(cam_pc, world_from_cam, sx, sy, tl, right, down)
        sv = _panel_value(sa, sb, sf, bitmap, cell, side, q)
        inside = ~np.isnan(sv)
        cov[iy, ix] = inside.mean(axis=1)
        mean[iy, ix] = np.where(inside.any(axis=1), np.nansum(sv, axis=1) / np.maximum(inside.sum(axis=1), 1), 0.0)
    return cov, mean


def render_image(camera: CameraModel, world_from_cam: Rigid3, scene: Scene, spec: TargetSpec, opts: RenderOptions,
                 rng: np.random.Generator, bitmaps: MarkerBitmaps | None = None) -> tuple[np.ndarray, list[dict]]:
    """One 8-bit grey image (H, W) and the truth of every marker drawn in it (rows of TRUTH_COLUMNS
    without image_id); ``x, y`` is the exact projection of the surveyed point (px, COLMAP origin)."""
    import cv2

    bitmaps = bitmaps or MarkerBitmaps(spec)
    W, H = camera.width, camera.height
    cam_pc = camera.to_pycolmap()
    cam_from_world = world_from_cam.inverse()
    C = world_from_cam.t
    side = spec.marker_size_m
    cell = side / bitmaps.cells
    q = opts.quiet_zone_cells * cell
    refl = _background(rng, H, W)
    owner = np.full((H, W), -2, np.int32)
    m2p = spec.markers
    hidden = scene.occluded(C)
    order = np.argsort(-np.linalg.norm(scene.xyz - C, axis=1))  # painter's algorithm: far first
    drawn = []
    for j in order:
        pid = scene.ids[j]
        if pid not in m2p or hidden[j]:
            continue
        P, n = scene.xyz[j], scene.normal[j]
        view = C - P
        dist = np.linalg.norm(view)
        if dist > opts.max_range_m or dist < 1.0 or view @ n / dist < np.cos(np.radians(opts.max_incidence_deg)):
            continue
        right, down = marker_axes(n)
        tl = _top_left(P, right, down, side, spec.point)
        # panel outline (quiet zone included), densely, to bound it through the distortion
        t = np.linspace(-q, side + q, 9)
        edge = np.vstack([np.column_stack([t, np.full(9, -q)]), np.column_stack([t, np.full(9, side + q)]),
                          np.column_stack([np.full(9, -q), t]), np.column_stack([np.full(9, side + q), t])])
        outline = tl + edge[:, :1] * right + edge[:, 1:] * down
        Xc = cam_from_world.apply(outline)
        if np.any(Xc[:, 2] < 0.05) or np.any(np.hypot(Xc[:, 0], Xc[:, 1]) > opts.max_normalized_radius * Xc[:, 2]):
            continue
        xy = camera.project(Xc)
        x0, y0 = np.floor(xy.min(0)).astype(int) - 1
        x1, y1 = np.ceil(xy.max(0)).astype(int) + 2
        cut = x0 < 0 or y0 < 0 or x1 > W or y1 > H
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 <= x0 or y1 <= y0:
            continue
        cov, panel_mean = render_panel(cam_pc, world_from_cam, (x0, y0, x1, y1), tl, right, down,
                                       bitmaps(m2p[pid]), side, q, opts.supersample, rng)
        patch = refl[y0:y1, x0:x1]
        refl[y0:y1, x0:x1] = (cov * panel_mean + (1 - cov) * patch).astype(np.float32)
        own = owner[y0:y1, x0:x1]
        own[cov > 0] = j
        corners = tl + np.array([[0, 0], [side, 0], [side, side], [0, side]]) @ np.vstack([right, down])
        cxy = camera.project(cam_from_world.apply(corners))
        sides = np.linalg.norm(cxy - np.roll(cxy, -1, axis=0), axis=1)
        size_px, min_side = float(np.mean(sides)), float(np.min(sides))
        truth_xy = camera.project(cam_from_world.apply(P[None]))[0]
        occluded = False
        if rng.uniform() < opts.occlusion_fraction:  # a dark bar across part of the marker
            centre = cxy.mean(0)
            ang = rng.uniform(0, np.pi)
            d = np.array([np.cos(ang), np.sin(ang)])
            nrm = np.array([-d[1], d[0]])
            off = centre + nrm * rng.uniform(-0.3, 0.3) * size_px
            half_w, half_l = 0.08 * size_px + 1.0, 0.6 * size_px
            poly = np.array([off - d * half_l - nrm * half_w, off + d * half_l - nrm * half_w,
                             off + d * half_l + nrm * half_w, off - d * half_l + nrm * half_w])
            mask = np.zeros((H, W), np.uint8)
            cv2.fillConvexPoly(mask, np.round(poly - 0.5).astype(np.int32), 1)  # OpenCV integer pixel centres
            refl[mask > 0] = 0.15
            owner[mask > 0] = -1
            occluded = True
        drawn.append({"j": int(j), "point_id": pid, "marker_id": m2p[pid], "x": float(truth_xy[0]),
                      "y": float(truth_xy[1]), "size_px": size_px, "min_side_px": min_side,
                      "cut": bool(cut), "occluded": occluded,
                      "box": (x0, y0, x1, y1), "mask": cov > 0})
    img = refl * _illumination(rng, H, W, opts) * (opts.exposure_dn / REFLECTANCE_WHITE)
    if opts.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), opts.blur_px, borderType=cv2.BORDER_REFLECT)
    img = img + rng.normal(0, opts.noise_dn, img.shape).astype(np.float32)
    out = np.clip(np.round(img), 0, 255).astype(np.uint8)
    rows = []
    for d in drawn:
        x0, y0, x1, y1 = d.pop("box")
        j, mask = d.pop("j"), d.pop("mask")
        own = owner[y0:y1, x0:x1]
        d["occluded"] = bool(d["occluded"] or np.any(mask & (own != j)))
        d["fully_visible"] = bool(not d["cut"] and not d["occluded"])
        rows.append(d)
    return out, rows


def _render_one(args) -> tuple[str, list[dict]]:
    camera, pose, scene, spec, opts, seed, path = args
    import cv2

    img, rows = render_image(camera, pose, scene, spec, opts, np.random.default_rng(seed))
    ok = cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, opts.png_compression])
    if not ok:
        raise RuntimeError(f"could not write {path}")
    return path.stem, rows


def render_images(items: list[tuple[str, CameraModel, Rigid3]], scene: Scene, spec: TargetSpec, opts: RenderOptions,
                  folder: str | Path, seed: int = 0, jobs: int = 1, progress=None) -> list[dict]:
    """Render (image_id, camera, world_from_cam) items to ``folder/<image_id>.png``; returns the truth
    rows (TRUTH_COLUMNS). ``jobs`` > 1 renders in worker processes; ``progress(done, total)``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    args = [(cam, pose, scene, spec, opts, [seed, k], folder / f"{iid}.png")
            for k, (iid, cam, pose) in enumerate(items)]
    rows: list[dict] = []

    def collect(result, done):
        iid, r = result
        rows.extend({"image_id": iid, **x} for x in r)
        if progress:
            progress(done, len(args))

    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs) as ex:
            for k, res in enumerate(ex.map(_render_one, args), 1):
                collect(res, k)
    else:
        for k, a in enumerate(args, 1):
            collect(_render_one(a), k)
    return rows


def render_options_dict(opts: RenderOptions) -> dict:
    return asdict(opts)


def scene_of(sim) -> Scene:
    """The scene a simulation's targets are on (the calibration field or the survey route)."""
    if sim.mission.scene is not None:
        return sim.mission.scene
    from mmsba.sim.field import calibration_field

    return calibration_field().scene


def add_marker_targets(sim, marker_size_m: float = 0.5, dictionary: str = "DICT_APRILTAG_36h11") -> TargetSpec:
    """Give the simulation's field its markers (point i = marker i); recorded in the project's field.toml."""
    spec = default_targets(scene_of(sim), dictionary, marker_size_m)
    sim.project.field.targets = spec.to_toml()
    return spec


def render_simulation(sim, out: str | Path, spec: TargetSpec, opts: RenderOptions | None = None,
                      max_exposures: int | None = None, jobs: int = 1, progress=None) -> dict:
    """Render the images of a written simulation into ``out/project/images/`` (true cameras and poses)
    and the markers' truth into ``out/truth/rendered_targets.csv``; returns counts."""
    from mmsba.io.atomic import write_json
    from mmsba.io.csvtable import write_csv

    opts = opts or RenderOptions()
    out = Path(out)
    imgs = sim.project.images
    n_cams = len(sim.rig.camera_ids)
    n = len(imgs) if max_exposures is None else min(len(imgs), max_exposures * n_cams)
    items = [(imgs.ids[i], sim.rig.cameras[imgs.camera_ids[i]], sim.true_world_from_cam[i]) for i in range(n)]
    rows = render_images(items, scene_of(sim), spec, opts, out / "project" / "images", seed=sim.options.seed,
                         jobs=jobs, progress=progress)
    write_csv(out / "truth" / "rendered_targets.csv", {c: [r[c] for r in rows] for c in TRUTH_COLUMNS})
    summary = {"images": n, "markers_drawn": len(rows), "fully_visible": sum(r["fully_visible"] for r in rows),
               "cut": sum(r["cut"] for r in rows), "occluded": sum(r["occluded"] for r in rows),
               "options": render_options_dict(opts), "marker_size_m": spec.marker_size_m,
               "dictionary": spec.dictionary}
    write_json(out / "truth" / "render.json", summary)
    return summary


def simulate_rendered(scenario: str, seed: int, out: str | Path, marker_size_m: float = 0.5,
                      opts: RenderOptions | None = None, max_exposures: int | None = None, jobs: int = 1,
                      progress=None, **options) -> tuple:
    """:func:`mmsba.sim.scenario.simulate` with the field's markers and the rendered images, written as
    one run folder (whole or not at all); returns (simulation, project folder, truth folder, counts)."""
    from mmsba.io.run_folder import staged_run_folder
    from mmsba.provenance import record_run
    from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation

    out = Path(out)
    opts = opts or RenderOptions()
    with staged_run_folder(out) as tmp:
        sim = run_simulation(SimOptions(scenario=scenario, seed=seed, **options))
        spec = add_marker_targets(sim, marker_size_m)
        proj, truth = write_simulation(sim, tmp)
        rs = render_simulation(sim, tmp, spec, opts, max_exposures, jobs, progress)
        record_run(tmp, "simulate", {"scenario": scenario, "seed": seed, **options, "render": True,
                                     "max_exposures": max_exposures, "marker_size_m": marker_size_m,
                                     "blur_px": opts.blur_px, "image_noise_dn": opts.noise_dn})
    return sim, out / proj.relative_to(tmp), out / truth.relative_to(tmp), rs
