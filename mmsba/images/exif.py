"""What a photo's EXIF says about its camera, position and time (Pillow's EXIF reader).

Focal length in pixels: ``FocalLengthIn35mmFilm`` gives ``f_px = f35 / 36 · max(width, height)`` (the 35 mm
frame is 36 mm wide); else ``FocalLength`` (mm) with ``FocalPlaneXResolution`` (pixels per unit of
``FocalPlaneResolutionUnit``); else none (the caller falls back to a default and says so). GPS: latitude and
longitude in degrees (signed by their Ref tags), altitude in metres as written (EXIF: above sea level; not
converted to ellipsoidal heights), and a horizontal 1-sigma from ``GPSHPositioningError`` (m) or, failing that,
``GPSDOP`` read as metres (OpenSfM's convention). Time: ``DateTimeOriginal`` (+ ``SubsecTimeOriginal``) as
seconds since 1970 in the camera's clock (no time zone: only differences between images are used).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from mmsba.io.errors import InputError

_EXIF_IFD, _GPS_IFD = 0x8769, 0x8825
# EXIF tag numbers (CIPA DC-008)
_ORIENTATION, _DATETIME = 0x0112, 0x0132
_FOCAL, _FOCAL35, _FP_XRES, _FP_UNIT = 0x920A, 0xA405, 0xA20E, 0xA210
_DT_ORIG, _SUBSEC_ORIG = 0x9003, 0x9291
_GPS_LAT_REF, _GPS_LAT, _GPS_LON_REF, _GPS_LON = 1, 2, 3, 4
_GPS_ALT_REF, _GPS_ALT, _GPS_DOP, _GPS_HERR = 5, 6, 11, 31
_MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}  # inch, cm, mm, µm


@dataclass
class PhotoExif:
    """One image's EXIF facts (None where absent). Pixels, degrees, metres, seconds."""

    name: str
    width: int
    height: int
    focal_px: float | None
    focal_source: str
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None
    gps_sigma_h_m: float | None = None
    gps_sigma_source: str = ""
    time_s: float | None = None
    orientation: int = 1

    @property
    def has_gps(self) -> bool:
        return self.lat_deg is not None and self.lon_deg is not None


def _float(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if math.isfinite(f) else None


def _dms(v) -> float | None:
    try:
        d, m, s = (float(x) for x in v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return d + m / 60.0 + s / 3600.0


def _time(text, subsec) -> float | None:
    if not isinstance(text, str):
        return None
    try:
        t = datetime.strptime(text.strip(), "%Y:%m:%d %H:%M:%S").replace(tzinfo=UTC).timestamp()
    except ValueError:
        return None
    if isinstance(subsec, str) and subsec.strip().isdigit():
        t += float("0." + subsec.strip())
    return t


def read_exif(path: str | Path) -> PhotoExif:
    """EXIF of one image file (JPEG, TIFF, PNG, ...); an unreadable image is an InputError."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as im:
            width, height = im.size
            ex = im.getexif()
    except (OSError, UnidentifiedImageError) as err:
        raise InputError(path, f"not a readable image ({err})") from None
    sub = ex.get_ifd(_EXIF_IFD)
    gps = ex.get_ifd(_GPS_IFD)
    focal_px, source = None, "none in EXIF"
    f35 = _float(sub.get(_FOCAL35))
    f_mm = _float(sub.get(_FOCAL))
    if f35 and f35 > 0:
        focal_px, source = f35 / 36.0 * max(width, height), f"FocalLengthIn35mmFilm {f35:g} mm"
    elif f_mm and f_mm > 0 and _float(sub.get(_FP_XRES)):
        per_mm = _float(sub.get(_FP_XRES)) / _MM_PER_UNIT.get(int(sub.get(_FP_UNIT, 2)), 25.4)
        focal_px, source = f_mm * per_mm, f"FocalLength {f_mm:g} mm × FocalPlaneXResolution"
    out = PhotoExif(path.name, int(width), int(height), focal_px, source,
                    orientation=int(ex.get(_ORIENTATION, 1) or 1),
                    time_s=_time(sub.get(_DT_ORIG, ex.get(_DATETIME)), sub.get(_SUBSEC_ORIG)))
    lat, lon = _dms(gps.get(_GPS_LAT)), _dms(gps.get(_GPS_LON))
    if lat is not None and lon is not None and abs(lat) <= 90 and abs(lon) <= 180:
        out.lat_deg = -lat if str(gps.get(_GPS_LAT_REF, "N")).upper().startswith("S") else lat
        out.lon_deg = -lon if str(gps.get(_GPS_LON_REF, "E")).upper().startswith("W") else lon
        alt = _float(gps.get(_GPS_ALT))
        if alt is not None:
            ref = gps.get(_GPS_ALT_REF, 0)
            below = ref in (1, b"\x01") or (isinstance(ref, bytes) and ref[:1] == b"\x01")
            out.alt_m = -alt if below else alt
        herr, dop = _float(gps.get(_GPS_HERR)), _float(gps.get(_GPS_DOP))
        if herr and herr > 0:
            out.gps_sigma_h_m, out.gps_sigma_source = herr, "GPSHPositioningError"
        elif dop and dop > 0:
            out.gps_sigma_h_m, out.gps_sigma_source = dop, "GPSDOP read as metres"
    return out
