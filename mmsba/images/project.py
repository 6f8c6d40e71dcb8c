"""`mmsba images-to-project`: a folder of photos (+ ground control) → a project folder for `mmsba block-ba`.

Steps: EXIF of every image (focal length, GPS, time: :mod:`mmsba.images.exif`); SIFT, exhaustive matching
and incremental mapping with pycolmap (:mod:`mmsba.images.sfm`); the model taken to the mapping frame by a
similarity (pycolmap ``estimate_sim3d``) from the ground control points triangulated in it (>= 3 points
seen in >= 2 images), else from the EXIF GPS positions of the images (>= 3 images, not on one line);
written as a project: ``cameras.json`` (the mapper's refined RADIAL camera), ``images.csv`` (EXIF time or
empty), ``observations.csv`` (every track of >= 2 images as a tie point ``t<N>``, and the control
measurements), ``control_points.csv``, ``position_priors.csv`` (EXIF GPS with its sigmas), ``eop.csv`` (the
aligned model's poses: start values of the block BA), ``field.toml`` (local ENU at the control's or GPS's
centroid), and ``images_to_project.json`` (counts, the alignment's residuals, what was left out and why).

Mapping frame heights: control heights as the file gives them (taken as ellipsoidal); EXIF GPS altitudes as
written (above sea level by the EXIF standard) with a vertical sigma of ``gps_vertical_factor`` × the
horizontal one: phones' altitudes are their weakest coordinate.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.frames import MappingFrame
from mmsba.geometry.rigid import Rigid3
from mmsba.images.exif import PhotoExif, read_exif
from mmsba.images.gcp import GroundControl, read_ground_control
from mmsba.images.sfm import SfmOptions, image_rays, reconstruct, triangulate_rays
from mmsba.io.cameras import CameraModel
from mmsba.io.control_points import ControlPoints, Field
from mmsba.io.eop import EOPTable
from mmsba.io.images import Images, Observations
from mmsba.io.position_priors import PositionPriors
from mmsba.io.project import Project

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclass
class ImagesOptions:
    gcp: Path | None = None
    #: control points' survey sigma, horizontal and vertical (m): the GCP files carry none
    gcp_sigma_m: tuple[float, float] = (0.02, 0.02)
    #: ids of ground control points to keep as check points (their coordinates never enter the adjustment)
    check: tuple[str, ...] = ()
    #: sigma of the control points' image measurements (px, by hand) and of the tie points (px, SIFT)
    gcp_pixel_sigma_px: float = 1.0
    tie_sigma_px: float = 1.0
    #: GPS horizontal sigma (m) where EXIF states none; vertical sigma = factor × horizontal
    gps_sigma_default_m: float = 5.0
    gps_vertical_factor: float = 3.0
    use_gps: bool = True
    sfm: SfmOptions = field(default_factory=SfmOptions)


def list_images(image_dir: Path) -> list[Path]:
    files = sorted(p for p in Path(image_dir).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise FileNotFoundError(f"{image_dir}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def _gcp_in_model(rec, gc: GroundControl) -> dict[str, np.ndarray]:
    """Control points triangulated in the model from their measurements in >= 2 registered images."""
    out = {}
    for pid in gc.ids:
        cs, ds = [], []
        for name, p, xy in zip(gc.image_names, gc.point_ids, gc.xy, strict=True):
            if p != pid:
                continue
            r = image_rays(rec, name, xy)
            if r is not None:
                cs.append(r[0])
                ds.append(r[1][0])
        if len(cs) >= 2:
            out[pid] = triangulate_rays(np.array(cs), np.array(ds))
    return out


def _similarity(src: np.ndarray, tgt: np.ndarray, what: str):
    import pycolmap

    if len(src) < 3:
        raise ValueError(f"cannot georeference the model: {what} gives {len(src)} point(s), 3 are needed")
    c = src - src.mean(0)
    if np.linalg.svd(c, compute_uv=False)[1] < 1e-6 * max(np.abs(c).max(), 1e-12):
        raise ValueError(f"cannot georeference the model: the {len(src)} points of {what} lie on one line")
    sim = pycolmap.estimate_sim3d(src, tgt)
    if sim is None:
        raise ValueError(f"cannot georeference the model from {what}: pycolmap's estimate_sim3d failed")
    return sim


def build_project(image_dir: str | Path, opts: ImagesOptions | None = None,
                  say: Callable[[str], None] = print) -> tuple[Project, dict]:
    """The project of the images in ``image_dir`` (module docstring), in memory, with a summary dict."""
    opts = opts or ImagesOptions()
    image_dir = Path(image_dir)
    tic = time.perf_counter()
    files = list_images(image_dir)
    exifs: list[PhotoExif] = [read_exif(p) for p in files]
    by_name = {e.name: e for e in exifs}
    summary: dict = {"images": len(exifs), "exif": [asdict(e) for e in exifs]}
    rotated = [e.name for e in exifs if e.orientation not in (0, 1)]
    if rotated:
        summary["warnings"] = [f"EXIF orientation other than 1 in {', '.join(rotated)}: pixels are used as "
                               "stored, not rotated"]
    gc = read_ground_control(opts.gcp, {e.name: (e.width, e.height) for e in exifs}) if opts.gcp else None
    if gc is not None:
        unknown = sorted(set(gc.image_names) - set(by_name))
        if unknown:
            raise ValueError(f"{opts.gcp}: measurements in image(s) not in {image_dir}: {', '.join(unknown)}")
        missing = sorted(set(opts.check) - set(gc.ids))
        if missing:
            raise ValueError(f"--check names point(s) not in {opts.gcp}: {', '.join(missing)}")
    with tempfile.TemporaryDirectory(prefix="mmsba-sfm-") as work:
        rec, secs = reconstruct(image_dir, exifs, Path(work), opts.sfm, say)
    registered = {img.name for img in rec.images.values() if img.has_pose}
    summary["registered"] = len(registered)
    summary["not_registered"] = sorted(set(by_name) - registered)
    # the mapping frame: local ENU at the centroid of the control, else of the GPS
    gps = [e for e in exifs if e.has_gps and e.name in registered]
    if gc is not None and len(gc.ids):
        lat, lon, h = gc.lla.mean(0)
    elif gps:
        lat, lon, h = (float(np.mean([getattr(e, k) or 0.0 for e in gps])) for k in ("lat_deg", "lon_deg", "alt_m"))
    else:
        raise ValueError("no ground control (--gcp) and no EXIF GPS: nothing places the model on the Earth")
    frame = MappingFrame(float(lat), float(lon), float(h))
    gps_enu = {e.name: frame.enu_from_geodetic(e.lat_deg, e.lon_deg, e.alt_m or 0.0) for e in gps}
    in_model = _gcp_in_model(rec, gc) if gc is not None else {}
    ctrl = [p for p in in_model if p not in set(opts.check)]
    if gc is not None and len(ctrl) >= 3:
        cp_all = gc.control_points(frame, (1, 1, 1))
        idx = cp_all.index()
        src = np.array([in_model[p] for p in ctrl])
        tgt = np.array([cp_all.xyz[idx[p]] for p in ctrl])
        sim = _similarity(src, tgt, f"{len(ctrl)} control points")
        how = "control points"
    else:
        names = sorted(gps_enu)
        src = np.array([np.asarray(rec.find_image_with_name(n).projection_center()) for n in names]).reshape(-1, 3)
        tgt = np.array([gps_enu[n] for n in names]).reshape(-1, 3)
        sim = _similarity(src, tgt, f"EXIF GPS of {len(names)} images")
        how = "EXIF GPS"
    rec.transform(sim)
    fit = np.array([np.asarray(sim.scale * (sim.rotation.matrix() @ s) + sim.translation) for s in src]) - tgt
    summary["alignment"] = {"from": how, "points": len(src), "scale": float(sim.scale),
                            "rms_residual_m": float(np.sqrt(np.mean(np.sum(fit**2, 1))))}
    say(f"model aligned to {how} ({len(src)} points): RMS residual {summary['alignment']['rms_residual_m']:.3f} m")
    # cameras, images, start poses
    cams: dict[str, CameraModel] = {}
    cam_name = {}
    for k, c in enumerate(sorted(rec.cameras), 1):
        cam = rec.cameras[c]
        cam_name[c] = f"cam{k}"
        cams[f"cam{k}"] = CameraModel(f"cam{k}", cam.model.name, int(cam.width), int(cam.height),
                                      np.asarray(cam.params, float))
    regs = sorted((img for img in rec.images.values() if img.has_pose), key=lambda im: im.name)
    names = [im.name for im in regs]
    times = np.array([by_name[n].time_s if by_name[n].time_s is not None else np.nan for n in names], float)
    images = Images(names, [cam_name[im.camera_id] for im in regs], times)
    wfc = []
    for im in regs:
        c = im.cam_from_world().inverse()
        wfc.append(Rigid3(np.asarray(c.rotation.matrix()), np.asarray(c.translation, float)))
    eop = EOPTable.from_poses(names, wfc)
    # observations: tracks of >= 2 images, then the control measurements of registered images
    img_ids, pt_ids, xy, sig = [], [], [], []
    name_of = {im.image_id: im.name for im in regs}
    n_tie = n_dup = 0
    for pid, p in rec.points3D.items():
        best: dict[int, tuple[float, np.ndarray]] = {}  # a merged track may see one image twice: keep the
        for el in p.track.elements:                     # measurement nearest the point's projection
            if el.image_id not in name_of:
                continue
            img = rec.image(el.image_id)
            q = np.asarray(img.points2D[el.point2D_idx].xy, float)
            proj = img.project_point(p.xyz)
            e = float(np.linalg.norm(q - np.asarray(proj))) if proj is not None else np.inf
            if el.image_id in best:
                n_dup += 1
                if e >= best[el.image_id][0]:
                    continue
            best[el.image_id] = (e, q)
        if len(best) < 2:
            continue
        n_tie += 1
        for iid, (_, q) in best.items():
            img_ids.append(name_of[iid])
            pt_ids.append(f"t{pid}")
            xy.append(q)
            sig.append(opts.tie_sigma_px)
    summary["track_measurements_dropped_same_image_twice"] = n_dup
    gcp_left = 0
    if gc is not None:
        for name, p, q in zip(gc.image_names, gc.point_ids, gc.xy, strict=True):
            if name not in registered:
                gcp_left += 1
                continue
            img_ids.append(name)
            pt_ids.append(p)
            xy.append(q)
            sig.append(opts.gcp_pixel_sigma_px)
    obs = Observations(img_ids, pt_ids, np.array(xy, float).reshape(-1, 2), np.array(sig, float))
    gcp_ids = set(gc.ids) if gc is not None else set()
    summary.update(tie_points=n_tie, tie_measurements=int(sum(p not in gcp_ids for p in pt_ids)),
                   control_measurements_in_unregistered_images=gcp_left)
    sh, sv = opts.gcp_sigma_m
    cp = (gc.control_points(frame, (sh, sh, sv), check=set(opts.check)) if gc is not None
          else ControlPoints([], np.zeros((0, 3)), np.zeros((0, 3)), []))
    priors = None
    if opts.use_gps and gps:
        pn = [n for n in names if n in gps_enu]
        s_h = np.array([by_name[n].gps_sigma_h_m or opts.gps_sigma_default_m for n in pn])
        priors = PositionPriors(pn, np.array([gps_enu[n] for n in pn]).reshape(-1, 3),
                                np.column_stack([s_h, s_h, opts.gps_vertical_factor * s_h]))
        summary["gps_priors"] = len(pn)
    summary["seconds"] = secs | {"total": time.perf_counter() - tic}
    fld = Field(image_dir.name, frame, None, f"made by mmsba images-to-project from {image_dir}")
    project = Project(name=image_dir.name, field=fld, control_points=cp, cameras=cams, images=images,
                      observations=obs, eop=eop, observation_sigma_px=opts.tie_sigma_px, position_priors=priors)
    return project, summary


def summary_markdown(project: Project, summary: dict, image_dir: str | Path) -> str:
    """images_to_project.md: what was read, registered, aligned and written (the numbers of the JSON)."""
    a = summary["alignment"]
    cp = project.control_points
    lines = [f"# images-to-project: {image_dir}", "",
             f"- images: {summary['images']}, registered {summary['registered']}"
             + (f"; not registered (left out): {', '.join(summary['not_registered'])}"
                if summary["not_registered"] else ""),
             f"- tie points: {summary['tie_points']} ({summary['tie_measurements']} measurements; "
             f"{summary['track_measurements_dropped_same_image_twice']} track measurements dropped: the same "
             "image twice in a track)",
             f"- ground control: {sum(r == 'control' for r in cp.role)} control, "
             f"{sum(r == 'check' for r in cp.role)} check points; measurements in unregistered images left "
             f"out: {summary['control_measurements_in_unregistered_images']}",
             f"- GPS position priors: {summary.get('gps_priors', 0)}",
             f"- model aligned to {a['from']} ({a['points']} points): scale {a['scale']:.5g}, RMS residual "
             f"{a['rms_residual_m']:.3f} m",
             f"- mapping frame: local ENU at lat {project.field.frame.lat0_deg:.7f}°, "
             f"lon {project.field.frame.lon0_deg:.7f}°, h {project.field.frame.h0_m:.3f} m (ellipsoidal)",
             f"- time: {summary['seconds']['total']:.1f} s", ""]
    lines += [f"- warning: {w}" for w in summary.get("warnings", [])]
    lines += ["| camera | model | width | height | params |", "|---|---|---|---|---|"]
    lines += [f"| {c.camera_id} | {c.model} | {c.width} | {c.height} | "
              f"{', '.join(f'{v:.6g}' for v in c.params)} |" for c in project.cameras.values()]
    return "\n".join(lines) + "\n"


def images_to_project(image_dir: str | Path, out: str | Path, opts: ImagesOptions | None = None,
                      say: Callable[[str], None] = print) -> tuple[Project, dict]:
    """Build the project of ``image_dir`` and write it to ``out`` (whole or not at all), with
    ``images_to_project.json`` and ``run.json`` beside the project files."""
    from mmsba.io.atomic import write_json, write_text
    from mmsba.io.project import save_project
    from mmsba.io.run_folder import staged_run_folder
    from mmsba.provenance import record_run

    opts = opts or ImagesOptions()
    project, summary = build_project(image_dir, opts, say)
    with staged_run_folder(out, inputs=[image_dir, opts.gcp]) as tmp:
        save_project(tmp, project)
        write_json(Path(tmp) / "images_to_project.json", summary)
        write_text(Path(tmp) / "images_to_project.md", summary_markdown(project, summary, image_dir))
        o = asdict(opts)
        record_run(tmp, "images-to-project", {"image_dir": str(image_dir)} | {k: (str(v) if isinstance(v, Path) else v)
                                                                               for k, v in o.items() if k != "sfm"}
                   | {"sfm": {k: str(v) if isinstance(v, Path) else v for k, v in o["sfm"].items()}})
    return project, summary
