"""EXIF and ground-control readers of `mmsba images-to-project` (mmsba.images.exif, mmsba.images.gcp)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from mmsba.geometry.frames import MappingFrame
from mmsba.images.exif import read_exif
from mmsba.images.gcp import read_gcp_json, read_gcp_list
from mmsba.io.errors import InputError


def _jpeg(path, exif_tags=None, gps=None, sub=None, size=(640, 480)):
    im = Image.new("RGB", size, (128, 90, 40))
    ex = Image.Exif()
    for k, v in (exif_tags or {}).items():
        ex[k] = v
    if sub:
        ex.get_ifd(0x8769).update(sub)
    if gps:
        ex.get_ifd(0x8825).update(gps)
    im.save(path, exif=ex)
    return path


def test_exif_focal_gps_time_signs(tmp_path):
    p = _jpeg(tmp_path / "a.jpg", sub={0xA405: 28, 0x920A: 4.0, 0x9003: "2024:05:26 10:16:30", 0x9291: "25"},
              gps={1: "S", 2: (33.0, 52.0, 4.5), 3: "W", 4: (151.0, 12.0, 36.0), 5: b"\x01", 6: 12.5, 31: 3.2})
    e = read_exif(p)
    assert (e.width, e.height) == (640, 480)
    assert e.focal_px == pytest.approx(28 / 36 * 640)
    assert e.lat_deg == pytest.approx(-(33 + 52 / 60 + 4.5 / 3600))
    assert e.lon_deg == pytest.approx(-(151 + 12 / 60 + 36 / 3600))
    assert e.alt_m == pytest.approx(-12.5)  # altitude ref 1: below sea level
    assert e.gps_sigma_h_m == pytest.approx(3.2) and e.gps_sigma_source == "GPSHPositioningError"
    q = _jpeg(tmp_path / "b.jpg", sub={0x9003: "2024:05:26 10:16:31"})
    assert read_exif(q).time_s - e.time_s == pytest.approx(0.75)


def test_exif_focal_from_focal_plane_resolution_and_none(tmp_path):
    # 4.3 mm at 1000 pixels per cm (unit 3) = 430 px
    p = _jpeg(tmp_path / "c.jpg", sub={0x920A: 4.3, 0xA20E: 1000.0, 0xA210: 3}, gps={11: 7.0, 2: (1.0, 0.0, 0.0),
                                                                                 4: (2.0, 0.0, 0.0)})
    e = read_exif(p)
    assert e.focal_px == pytest.approx(430.0)
    assert e.gps_sigma_h_m == 7.0 and "DOP" in e.gps_sigma_source
    assert (e.lat_deg, e.lon_deg) == (1.0, 2.0)
    n = read_exif(_jpeg(tmp_path / "d.jpg"))
    assert n.focal_px is None and not n.has_gps and n.time_s is None
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    with pytest.raises(InputError, match="bad.jpg"):
        read_exif(tmp_path / "bad.jpg")


def test_gcp_list_wgs84_points_by_coordinates_and_pixel_origin(tmp_path):
    f = tmp_path / "gcp_list.txt"
    f.write_text("WGS84\n13.40 52.51 12.0 100.0 200.0 a.jpg\n13.40 52.51 12.0 300.5 10.0 b.jpg\n"
                 "13.41 52.52 9.0 5.0 6.0 a.jpg\n")
    g = read_gcp_list(f)
    assert g.ids == ["gcp1", "gcp2"] and g.point_ids == ["gcp1", "gcp1", "gcp2"]
    np.testing.assert_allclose(g.lla[0], [52.51, 13.40, 12.0])  # lon lat order in the file
    np.testing.assert_allclose(g.xy[0], [100.5, 200.5])  # OpenCV origin → COLMAP's
    frame = MappingFrame(52.51, 13.40, 12.0)
    cp = g.control_points(frame, (0.01, 0.01, 0.02), check={"gcp2"})
    np.testing.assert_allclose(cp.xyz[0], 0.0, atol=1e-6)
    assert cp.role == ["control", "check"] and cp.sigma[1, 2] == 0.02
    assert cp.xyz[1, 1] == pytest.approx(1113.2, abs=1.0)  # 0.01° of latitude north


def test_gcp_list_projected_crs_and_names(tmp_path):
    import pyproj

    lat, lon, h = 52.5192, 13.4005, 40.0
    e, n = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True).transform(lon, lat)
    f = tmp_path / "gcp_list.txt"
    f.write_text(f"EPSG:32633\n{e} {n} {h} 10 20 x.jpg P1 extra\n{e} {n} {h} 30 40 y.jpg P1\n")
    g = read_gcp_list(f)
    assert g.ids == ["P1"]
    np.testing.assert_allclose(g.lla[0, :2], [lat, lon], atol=1e-9)
    f.write_text("+proj=utm +zone=33 +datum=WGS84\n" + f"{e} {n} {h} 10 20 x.jpg P1\n")
    np.testing.assert_allclose(read_gcp_list(f).lla[0, :2], [lat, lon], atol=1e-9)


@pytest.mark.parametrize("text, match", [
    ("", "empty file"),
    ("NOTACRS\n1 2 3 4 5 a.jpg\n", "not a CRS"),
    ("WGS84\n1 2 3 4 a.jpg\n", "line 2"),
    ("WGS84\n1 2 x 4 5 a.jpg\n", "non-number"),
    ("WGS84\n1 2 3 4 5 a.jpg P\n1 2 4 4 5 b.jpg P\n", "two different coordinates"),
    ("WGS84\n1 2 3 4 5 a.jpg P\n1 2 3 6 7 a.jpg P\n", "measured twice"),
    ("WGS84\n", "no measurements"),
    ("WGS84\n52.5 130.0 3 4 5 a.jpg\n", "valid latitudes"),
])
def test_gcp_list_bad_input_names_the_line(tmp_path, text, match):
    f = tmp_path / "gcp_list.txt"
    f.write_text(text)
    with pytest.raises(InputError, match=match):
        read_gcp_list(f)


def test_gcp_json_normalized_to_pixels(tmp_path):
    f = tmp_path / "ground_control_points.json"
    f.write_text('{"points": [{"id": "7", "position": {"latitude": 52.5, "longitude": 13.4, "altitude": 30.0},'
                 ' "observations": [{"shot_id": "a.jpg", "projection": [0.1, -0.05]}]}]}')
    g = read_gcp_json(f, {"a.jpg": (4000, 3000)})
    np.testing.assert_allclose(g.lla[0], [52.5, 13.4, 30.0], atol=1e-9)
    np.testing.assert_allclose(g.xy[0], [0.1 * 4000 + 2000, -0.05 * 4000 + 1500])
    with pytest.raises(InputError, match="not in the image folder"):
        read_gcp_json(f, {"b.jpg": (10, 10)})
