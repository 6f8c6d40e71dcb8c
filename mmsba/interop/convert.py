"""``mmsba convert``: one entry point over the interop formats (the command line is cli/convert.py).

A format has a kind (trajectory, cameras, orientations, model, control); a file converts to a format of
its own kind, and a model also to cameras or orientations. The input format is taken from ``from_format``
or guessed from the file (extension, then content).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.io.errors import InputError


@dataclass(frozen=True)
class Format:
    kind: str
    reads: bool
    writes: bool
    description: str


FORMATS: dict[str, Format] = {
    "trajectory": Format("trajectory", True, True, "mmsba trajectory.csv (GPS s, lat, lon, h, roll, pitch, heading)"),
    "sbet": Format("trajectory", True, True, "Applanix SBET .out (+ SMRMSG sigmas: --smrmsg; needs --gps-week)"),
    "text": Format("trajectory", True, False, "text export (Inertial Explorer, …) through --columns"),
    "cameras": Format("cameras", True, True, "mmsba cameras.json (pycolmap models)"),
    "metashape-xml": Format("cameras", True, True, "Metashape camera calibration XML (frame camera)"),
    "australis": Format("cameras", True, True, "Australis camera parameter text (C, XP, YP, K1–K3, P1, P2, B1, B2)"),
    "australis-json": Format("cameras", True, False, "cameras_australis.json of mmsba field-ba (Australis, mm)"),
    "eop": Format("orientations", True, True, "mmsba eop.csv (X, Y, Z, omega, phi, kappa)"),
    "metashape-csv": Format("orientations", True, True, "Metashape reference CSV (Label, X, Y, Z, Omega, Phi, Kappa)"),
    "opensfm": Format("model", True, True, "OpenSfM reconstruction.json (+ tracks.csv: --tracks)"),
    "colmap": Format("model", True, True, "COLMAP model folder (text or binary)"),
    "bal": Format("model", True, False, "Bundle Adjustment in the Large problem (.txt)"),
    "opensfm-gcp": Format("control", True, False, "OpenSfM ground_control_points.json (needs --origin or --reference)"),
    "control-points": Format("control", False, True, "mmsba control_points.csv (+ observations beside)"),
}


@dataclass
class ConvertOptions:
    from_format: str | None = None
    gps_week: int | None = None
    smrmsg: Path | None = None
    columns: str | None = None
    time_scale: str = "gps"
    angle_unit: str = "deg"
    sigma_angle_unit: str | None = None
    latlon_unit: str = "deg"
    leap_seconds: int = 18
    skip_rows: int = 0
    tracks: Path | None = None
    camera: str | None = None
    pixel_size_mm: float | None = None
    max_fit_px: float = 0.01
    origin: tuple[float, float, float] | None = None
    reference: Path | None = None
    gcp_sigma_m: tuple[float, float, float] | None = None
    binary: bool = False


@dataclass
class ConvertReport:
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    fit_px: dict[str, float] = field(default_factory=dict)


def guess_format(path: Path) -> str:
    """The input format from the extension and the first bytes; an InputError when it cannot tell."""
    if path.is_dir():
        return "colmap"
    if not path.is_file():
        raise InputError(path, "file not found")
    ext = path.suffix.lower()
    if ext in (".out", ".sbet"):
        return "sbet"
    if ext == ".xml":
        return "metashape-xml"
    head = path.read_bytes()[:4096].decode("utf-8", "replace")
    if ext == ".json":
        s = head.lstrip()
        if s.startswith("["):
            return "opensfm"
        if re.match(r'\{\s*"points"\s*:\s*\[', s):
            return "opensfm-gcp"
        if re.search(r'"pixel_size_mm"\s*:', s) and re.search(r'"xp"\s*:', s):
            return "australis-json"
        return "cameras"
    if "Results for Camera" in head:
        return "australis"
    first = next((ln for ln in head.splitlines() if ln.strip()), "")
    if re.fullmatch(r"\s*\d+\s+\d+\s+\d+\s*", first):
        return "bal"
    if ext == ".csv":
        if re.search(r"#\s*Label", head, re.IGNORECASE):
            return "metashape-csv"
        cols = [c.strip() for c in first.split(",")]
        if "lat" in cols and "heading" in cols:
            return "trajectory"
        if "image_id" in cols and "omega" in cols:
            return "eop"
    raise InputError(path, "cannot tell the format from the name or content: give --from "
                     f"({', '.join(n for n, f in FORMATS.items() if f.reads)})")


class OptionError(ValueError):
    """A missing or unusable command-line option (the command line exits with 2, as for bad input)."""


def _need(value, option: str, fmt: str):
    if value is None:
        raise OptionError(f"{option} is needed for {fmt}")
    return value


# ----------------------------------------------------------------------------- readers by kind
def _read_trajectory(path: Path, fmt: str, o: ConvertOptions):
    from mmsba.interop.sbet import read_sbet
    from mmsba.interop.text_trajectory import read_text_trajectory
    from mmsba.io.trajectory import read_trajectory

    if fmt == "trajectory":
        return read_trajectory(path)
    if fmt == "sbet":
        return read_sbet(path, _need(o.gps_week, "--gps-week", "an SBET (it stores seconds of the week)"), o.smrmsg)
    return read_text_trajectory(path, _need(o.columns, "--columns", "a text trajectory"), o.time_scale,
                                o.angle_unit, o.sigma_angle_unit, o.latlon_unit, o.gps_week, o.leap_seconds,
                                o.skip_rows)


def _read_model(path: Path, fmt: str, o: ConvertOptions):
    """→ (pycolmap reconstruction, ColmapIds or None, OpenSfM reference_lla or None)."""
    from mmsba.interop import opensfm
    from mmsba.io import colmap

    if fmt == "opensfm":
        rec = opensfm.read_reconstruction(path, tracks=_need(o.tracks, "--tracks", "an OpenSfM reconstruction"))
        cr, ids = opensfm.to_colmap(rec)
        return cr, ids, rec.reference_lla
    if fmt == "colmap":
        import pycolmap

        try:
            cr = pycolmap.Reconstruction(str(path))
        except Exception as e:  # pycolmap raises its own types for unreadable models
            raise InputError(path, f"not a readable COLMAP model: {e}") from None
        ids = None
        if (path / colmap.IDS_FILE).is_file():
            from mmsba.io.errors import load_json

            d = load_json(path / colmap.IDS_FILE)
            ids = colmap.ColmapIds(d["camera"], d["image"], d["point"])
        return cr, ids, None
    from mmsba.ba.bal import read_bal, to_reconstruction

    check_bal(path)
    return to_reconstruction(read_bal(path)), None, None


def check_bal(path: Path) -> None:
    """A BAL text problem's counts and numbers, each error naming the line (mmsba.ba.bal reads it after)."""
    from mmsba.io.errors import read_text

    text = read_text(path)
    toks: list[tuple[str, int]] = [(t, ln) for ln, line in enumerate(text.splitlines(), start=1) for t in line.split()]
    if len(toks) < 3:
        raise InputError(path, "a BAL problem starts with: cameras points observations", 1)
    try:
        n_cam, n_pt, n_obs = (int(toks[i][0]) for i in range(3))
    except ValueError:
        raise InputError(path, "the first line must be three integers: cameras points observations", 1) from None
    need = 3 + 4 * n_obs + 9 * n_cam + 3 * n_pt
    if len(toks) < need:
        raise InputError(path, f"{len(toks)} numbers; {n_cam} cameras, {n_pt} points and {n_obs} observations need "
                         f"{need}", toks[-1][1])
    for k in range(3, need):
        t, ln = toks[k]
        try:
            v = float(t)
        except ValueError:
            raise InputError(path, f"'{t}' is not a number", ln) from None
        if not np.isfinite(v):
            raise InputError(path, f"'{t}' is not finite", ln)
        if k < 3 + 4 * n_obs and (k - 3) % 4 < 2:
            i = (k - 3) % 4
            if v != int(v) or not 0 <= v < (n_cam if i == 0 else n_pt):
                raise InputError(path, f"{'camera' if i == 0 else 'point'} index {t} out of range", ln,
                                 "camera_index" if i == 0 else "point_index")


def _read_cameras(path: Path, fmt: str, o: ConvertOptions, rep: ConvertReport):
    """→ dict of CameraModel (pycolmap models), fit residuals in rep.fit_px."""
    from mmsba.interop import metashape
    from mmsba.io.cameras import read_cameras

    if fmt == "cameras":
        return read_cameras(path)
    if fmt == "metashape-xml":
        m = metashape.read_calibration_xml(path)
        cid = o.camera or path.stem
        cam, px = metashape.camera_from_metashape(m, cid, o.max_fit_px, path)
        rep.fit_px[cid] = px
        return {cid: cam}
    if fmt in ("australis", "australis-json"):
        from mmsba.ba.australis import read_australis
        from mmsba.interop.australis_text import read_australis_text

        out = {}
        for cid, a in (read_australis_text(path) if fmt == "australis" else read_australis(path)).items():
            cam, px = camera_from_australis_checked(a, cid, o.max_fit_px, path)
            out[cid] = cam
            rep.fit_px[cid] = px
        return out
    if fmt == "opensfm":  # no measurements needed for the cameras alone
        from mmsba.interop.opensfm import read_reconstruction

        return read_reconstruction(path).cameras
    if fmt in FORMATS and FORMATS[fmt].kind == "model":
        from mmsba.io.colmap import from_reconstruction

        cr, ids, _ = _read_model(path, fmt, o)
        return from_reconstruction(cr, ids)[0]
    raise ValueError(f"{fmt} holds no cameras")


def camera_from_australis_checked(a, cid: str, max_fit_px: float, path: Path):
    """Australis → FULL_OPENCV (all 12 parameters fitted over the whole image); the largest difference (px)
    is measured on a fresh grid over the whole image; beyond ``max_fit_px`` an InputError."""
    from mmsba.interop.camfit import fit_parameters, image_grid, project_full_opencv
    from mmsba.io.cameras import CameraModel

    uv = image_grid(a.width, a.height, 41)
    rays = australis_rays(a, uv)
    p0 = np.zeros(12)
    s = a.pixel_size_mm
    p0[:4] = [a.c / s * (1 - a.B1), a.c / s, a.width / 2 + a.xp / s, a.height / 2 - a.yp / s]
    p, _ = fit_parameters(lambda q, r: project_full_opencv(q, r, a.width, a.height), p0, rays, uv)
    cam = CameraModel(cid, "FULL_OPENCV", a.width, a.height, p)
    px = australis_difference_px(a, cam)
    if px > max_fit_px:
        raise InputError(path, f"camera '{cid}': FULL_OPENCV reproduces these Australis parameters only to "
                         f"{px:.4g} px over the image (limit {max_fit_px} px; raise it with --max-fit-px): B2 "
                         "(shear) has no COLMAP counterpart and strong distortion does not invert exactly", column=cid)
    return cam, px


def australis_rays(a, uv: np.ndarray) -> np.ndarray:
    """Camera-frame rays (z = 1, y down) of measured COLMAP pixels ``uv`` through Australis parameters."""
    from mmsba.ba.australis import ideal_from_measured, pixels_to_mm

    ideal = ideal_from_measured(a.vector(), pixels_to_mm(uv, a.width, a.height, a.pixel_size_mm))
    return np.column_stack([ideal[:, 0] / a.c, -ideal[:, 1] / a.c, np.ones(len(uv))])


def australis_difference_px(a, cam, n: int = 57) -> float:
    """Largest |cam.project(ray) − uv| over a grid of pixels uv covering the whole image, the ray being
    Australis' for uv: the two models' difference in pixels."""
    from mmsba.interop.camfit import image_grid

    uv = image_grid(a.width, a.height, n)
    return float(np.max(np.linalg.norm(cam.project(australis_rays(a, uv)) - uv, axis=1)))


def australis_from_camera_checked(cam, pixel_size_mm: float, max_fit_px: float):
    """pycolmap camera → Australis (:func:`australis_fit` to its own projections)."""
    return australis_fit(cam.project, cam, pixel_size_mm, max_fit_px)


def australis_fit(project, start, pixel_size_mm: float, max_fit_px: float):
    """Australis parameters reproducing ``project`` (camera-frame rays → COLMAP pixels) over the whole image:
    :func:`mmsba.ba.australis.australis_from_camera` of the pycolmap camera ``start`` as the first guess,
    then least squares on the difference itself over the whole image (corners included). Returns the
    parameters and the largest difference (px); beyond ``max_fit_px`` a ValueError."""
    from scipy.optimize import least_squares

    from mmsba.ba.australis import AustralisCamera, australis_from_camera
    from mmsba.interop.camfit import image_grid

    a0, _ = australis_from_camera(start.to_pycolmap(), pixel_size_mm, n_grid=41)
    uv = image_grid(start.width, start.height, 41)

    def make(v):
        return AustralisCamera.from_vector(v, pixel_size_mm, start.width, start.height)

    def resid(v):
        return (project(australis_rays(make(v), uv)) - uv).ravel()

    scale = np.array([1, 1, 1, 1e-3, 1e-6, 1e-9, 1e-4, 1e-4, 1e-4, 1e-4])
    sol = least_squares(resid, a0.vector(), x_scale=scale, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    a = make(sol.x)
    fine = image_grid(start.width, start.height, 57)
    px = float(np.max(np.linalg.norm(project(australis_rays(a, fine)) - fine, axis=1)))
    if px > max_fit_px:
        raise ValueError(f"camera '{start.camera_id}': Australis' model reproduces it only to {px:.4g} px over the "
                         f"image (limit {max_fit_px} px; raise it with --max-fit-px)")
    return a, px


def _read_orientations(path: Path, fmt: str, o: ConvertOptions):
    from mmsba.interop.metashape import read_reference_csv
    from mmsba.io.eop import read_eop

    if fmt == "eop":
        return read_eop(path)
    if fmt == "metashape-csv":
        return read_reference_csv(path)
    if fmt == "opensfm":
        from mmsba.interop.opensfm import read_reconstruction

        return read_reconstruction(path).eop()
    from mmsba.io.colmap import from_reconstruction

    cr, ids, _ = _read_model(path, fmt, o)
    return from_reconstruction(cr, ids)[3]


# ----------------------------------------------------------------------------- the conversion
def convert(inp: str | Path, to: str, out: str | Path, o: ConvertOptions | None = None) -> ConvertReport:
    """Convert ``inp`` to format ``to`` at ``out``; returns what was written and any fit residuals."""
    o = o or ConvertOptions()
    inp, out = Path(inp), Path(out)
    fmt = o.from_format or guess_format(inp)
    if fmt not in FORMATS or not FORMATS[fmt].reads:
        raise OptionError(f"cannot read '{fmt}'; readable: {', '.join(n for n, f in FORMATS.items() if f.reads)}")
    if to not in FORMATS or not FORMATS[to].writes:
        raise OptionError(f"cannot write '{to}'; writable: {', '.join(n for n, f in FORMATS.items() if f.writes)}")
    kin, kout = FORMATS[fmt].kind, FORMATS[to].kind
    if kin != kout and not (kin == "model" and kout in ("cameras", "orientations")):
        raise OptionError(f"{fmt} ({kin}) cannot become {to} ({kout})")
    rep = ConvertReport()
    if kout == "trajectory":
        _write_trajectory(_read_trajectory(inp, fmt, o), to, out, rep)
    elif kout == "cameras" and fmt == "metashape-xml" and to == "australis":
        _metashape_to_australis(inp, out, o, rep)
    elif fmt == "australis-json" and to == "australis":  # the same parameters: exact
        from mmsba.ba.australis import read_australis
        from mmsba.interop.australis_text import write_australis_text

        cams = read_australis(inp)
        write_australis_text(out, cams)
        rep.fit_px |= dict.fromkeys(cams, 0.0)
        rep.written.append(out)
    elif kout == "cameras":
        _write_cameras(_read_cameras(inp, fmt, o, rep), to, out, o, rep)
    elif kout == "orientations":
        from mmsba.interop.metashape import write_reference_csv
        from mmsba.io.eop import write_eop

        (write_eop if to == "eop" else write_reference_csv)(out, _read_orientations(inp, fmt, o))
        rep.written.append(out)
    elif kout == "model":
        _write_model(inp, fmt, to, out, o, rep)
    else:
        _write_control(inp, out, o, rep)
    _record(inp, fmt, to, out, o, rep)
    return rep


def provenance_path(out: Path) -> Path:
    """Where :func:`convert` records what made ``out``: ``OUT/convert.json`` for a folder (a COLMAP
    model), else ``<out>.convert.json`` beside the file (``trajectory.csv`` → ``trajectory.convert.json``)."""
    out = Path(out)
    return out / "convert.json" if out.is_dir() else out.with_name(out.stem + ".convert.json")


def _record(inp: Path, fmt: str, to: str, out: Path, o: ConvertOptions, rep: ConvertReport) -> None:
    from dataclasses import asdict

    from mmsba.provenance import record_file

    record_file(provenance_path(out), "convert",
                {"input": str(inp), "from": fmt, "to": to, "out": str(out), **asdict(o)},
                written=[str(p) for p in rep.written], notes=rep.notes, fit_px=rep.fit_px)


def _write_trajectory(tr, to: str, out: Path, rep: ConvertReport) -> None:
    from mmsba.interop.sbet import gps_week_of, write_sbet, write_smrmsg
    from mmsba.io.trajectory import write_trajectory

    if to == "trajectory":
        write_trajectory(out, tr)
        rep.written.append(out)
        return
    write_sbet(out, tr)
    rep.written.append(out)
    if tr.sigma_enu is not None:
        name = re.sub("sbet", "smrmsg", out.name, flags=re.IGNORECASE)
        sm = out.with_name(name if name != out.name else f"{out.stem}_smrmsg{out.suffix or '.out'}")
        write_smrmsg(sm, tr)
        rep.written.append(sm)
    rep.notes.append(f"SBET times are seconds of the week: read back with --gps-week {gps_week_of(tr)}")


def _write_cameras(cams: dict, to: str, out: Path, o: ConvertOptions, rep: ConvertReport) -> None:
    from mmsba.interop import metashape
    from mmsba.interop.australis_text import write_australis_text
    from mmsba.io.cameras import write_cameras

    if to == "cameras":
        write_cameras(out, cams)
    elif to == "metashape-xml":
        if len(cams) > 1 and o.camera is None:
            raise OptionError(f"a Metashape calibration holds one camera: choose with --camera ({', '.join(cams)})")
        cid = o.camera or next(iter(cams))
        if cid not in cams:
            raise OptionError(f"--camera {cid}: not among {', '.join(cams)}")
        m, px = metashape.metashape_from_camera(cams[cid], o.max_fit_px)
        rep.fit_px[cid] = max(px, rep.fit_px.get(cid, 0.0))
        metashape.write_calibration_xml(out, m)
    else:
        s = _need(o.pixel_size_mm, "--pixel-size-mm", "Australis (its parameters are in mm)")
        aus = {}
        for cid, c in cams.items():
            aus[cid], px = australis_from_camera_checked(c, s, o.max_fit_px)
            rep.fit_px[cid] = max(px, rep.fit_px.get(cid, 0.0))
        write_australis_text(out, aus)
    rep.written.append(out)


def _metashape_to_australis(inp: Path, out: Path, o: ConvertOptions, rep: ConvertReport) -> None:
    """Metashape → Australis directly: both models have an affinity and a shear term (b1, b2 and B1, B2),
    which a pycolmap camera in between would lose."""
    from mmsba.interop import metashape
    from mmsba.interop.australis_text import write_australis_text

    m = metashape.read_calibration_xml(inp)
    cid = o.camera or inp.stem
    start, _ = metashape.camera_from_metashape(metashape.MetashapeCalibration(
        **{**m.__dict__, "b2": 0.0, "k4": 0.0}), cid)
    s = _need(o.pixel_size_mm, "--pixel-size-mm", "Australis (its parameters are in mm)")
    a, px = australis_fit(m.project, start, s, o.max_fit_px)
    rep.fit_px[cid] = px
    write_australis_text(out, {cid: a})
    rep.written.append(out)


def _write_model(inp: Path, fmt: str, to: str, out: Path, o: ConvertOptions, rep: ConvertReport) -> None:
    from mmsba.interop import opensfm
    from mmsba.io import colmap

    cr, ids, lla = _read_model(inp, fmt, o)
    if to == "colmap":
        if ids is None:
            ids = colmap.ColmapIds({str(c): c for c in cr.cameras}, {im.name: i for i, im in cr.images.items()},
                                   {str(p): p for p in cr.points3D})
        colmap.write_model(out, cr, ids, text=not o.binary)
        if lla is not None:
            from mmsba.io.atomic import write_json

            write_json(out / "reference_lla.json", lla)
        rep.written.append(out)
        return
    if lla is None and (inp / "reference_lla.json").is_file():
        lla = json.loads((inp / "reference_lla.json").read_text())
    rec = opensfm.from_colmap(cr, ids, lla)
    opensfm.write_reconstruction(out, rec)
    tracks = out.with_name("tracks.csv")
    opensfm.write_tracks(tracks, rec)
    rep.written += [out, tracks]


def _write_control(inp: Path, out: Path, o: ConvertOptions, rep: ConvertReport) -> None:
    from mmsba.geometry.frames import MappingFrame
    from mmsba.interop import opensfm
    from mmsba.io.control_points import write_control_points
    from mmsba.io.csvtable import write_csv

    rec = None
    if o.reference is not None:
        rec = opensfm.read_reconstruction(o.reference)
    if o.origin is not None:
        frame = MappingFrame(*o.origin)
    elif rec is not None and rec.frame() is not None:
        frame = rec.frame()
    else:
        raise OptionError("--origin LAT,LON,H (or --reference reconstruction.json with reference_lla) is needed: "
                         "control_points.csv is in a local ENU frame")
    sigma = _need(o.gcp_sigma_m, "--gcp-sigma E,N,U", "ground_control_points.json (it has no accuracies)")
    cp, meas, skipped = opensfm.read_gcp_json(inp, frame, sigma, rec)
    if skipped:
        rep.notes.append(f"{len(skipped)} point(s) without a position skipped: {', '.join(skipped)}")
    write_control_points(out, cp)
    obs = out.with_name(out.stem + "_observations.csv")
    unit = "px" if rec is not None else "normalized"
    write_csv(obs, {"image_id": [m[1] for m in meas], "point_id": [m[0] for m in meas],
                    "x": np.array([m[2][0] for m in meas]), "y": np.array([m[2][1] for m in meas])})
    rep.written += [out, obs]
    rep.notes.append(f"measurements in {unit} coordinates" + ("" if rec is not None else
                     " (give --reference reconstruction.json for COLMAP pixels)"))
    rep.notes.append(f"mapping frame origin: lat {frame.lat0_deg}, lon {frame.lon0_deg}, h {frame.h0_m}")
