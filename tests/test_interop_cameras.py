"""Calibrations and orientations in and out: Metashape XML and reference CSV, Australis text; each
conversion checked by projecting rays over the whole image with both models."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from mmsba.ba.australis import AustralisCamera
from mmsba.geometry.rotations import opk_to_matrix
from mmsba.interop.australis_text import read_australis_text, write_australis_text
from mmsba.interop.camfit import image_grid, max_difference_px, rays_over_image
from mmsba.interop.convert import (
    australis_difference_px,
    australis_from_camera_checked,
    camera_from_australis_checked,
)
from mmsba.interop.metashape import (
    MetashapeCalibration,
    camera_from_metashape,
    metashape_from_camera,
    read_calibration_xml,
    read_reference_csv,
    write_calibration_xml,
    write_reference_csv,
)
from mmsba.io.cameras import CameraModel, read_cameras, write_cameras
from mmsba.io.eop import EOPTable, read_eop, write_eop
from mmsba.io.errors import InputError

runner = CliRunner()
W, H = 2448, 2048
#: a Metashape calibration with every term OpenCV can carry (values of a typical adjusted frame camera)
MS = MetashapeCalibration(W, H, f=1270.5, cx=6.2, cy=-5.1, b1=-1.5, k1=-0.11, k2=0.045, k3=-0.008,
                          p1=2.5e-4, p2=-3.5e-4)

# Metashape's own export layout (a <calibration> saved from Tools > Camera Calibration)
METASHAPE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<calibration>
  <projection>frame</projection>
  <width>3840</width>
  <height>2160</height>
  <f>7617.05664</f>
  <k1>0.052014</k1>
  <k2>0.689641</k2>
  <k3>-3.7671</k3>
  <p1>-0.00148237</p1>
  <p2>-0.0018401</p2>
  <date>2022-08-05T18:27:17Z</date>
</calibration>
"""


def _rays(w: int = W, h: int = H, f: float = 1270.0, n: int = 41) -> np.ndarray:
    uv = image_grid(w, h, n)
    return np.column_stack([(uv[:, 0] - w / 2) / f, (uv[:, 1] - h / 2) / f, np.ones(len(uv))])


def test_metashape_to_colmap_is_exact_and_p1_p2_are_swapped():
    cam, px = camera_from_metashape(MS)
    assert px == 0.0 and cam.model == "FULL_OPENCV"
    rays = _rays()
    d = max_difference_px(MS.project, cam.project, rays)
    assert d < 1e-9
    # the swap matters: OpenCV's p1, p2 taken as Metashape's in the same order miss by far more than 0.01 px
    wrong = CameraModel("w", "FULL_OPENCV", W, H, cam.params.copy())
    wrong.params[6], wrong.params[7] = MS.p1, MS.p2
    assert max_difference_px(MS.project, wrong.project, rays) > 0.5
    # fx = f + b1, fy = f; cx, cy measured from the image centre
    assert np.allclose(cam.params[:4], [MS.f + MS.b1, MS.f, W / 2 + MS.cx, H / 2 + MS.cy])
    back, px = metashape_from_camera(cam)
    assert px == 0.0
    np.testing.assert_allclose(back.vector(), MS.vector(), rtol=0, atol=1e-9)


def test_metashape_xml_round_trip_and_its_own_layout(tmp_path):
    write_calibration_xml(tmp_path / "c.xml", MS)
    np.testing.assert_array_equal(read_calibration_xml(tmp_path / "c.xml").vector(), MS.vector())
    (tmp_path / "ms.xml").write_text(METASHAPE_XML)
    m = read_calibration_xml(tmp_path / "ms.xml")
    assert (m.width, m.height, m.f, m.cx, m.b1, m.p2) == (3840, 2160, 7617.05664, 0.0, 0.0, -0.0018401)
    cam, px = camera_from_metashape(m)
    assert px == 0.0 and max_difference_px(m.project, cam.project, _rays(3840, 2160, 7617.0)) < 1e-9
    (tmp_path / "bad.xml").write_text(METASHAPE_XML.replace("<k2>0.689641</k2>", "<k2>zero</k2>"))
    with pytest.raises(InputError, match=r"bad\.xml, line 8, column 'k2'"):
        read_calibration_xml(tmp_path / "bad.xml")


def test_metashape_skew_and_k4_are_fitted_or_refused():
    small = MetashapeCalibration(**{**MS.__dict__, "b2": 0.01, "k4": 1e-4})
    cam, px = camera_from_metashape(small)
    assert 0 < px <= 0.01
    assert max_difference_px(small.project, cam.project, rays_over_image(cam, 57)) <= 0.01
    # 1 px of skew: ~0.4 px at the corners, and no COLMAP model has it
    with pytest.raises(InputError, match=r"no skew \(b2\)"):
        camera_from_metashape(MetashapeCalibration(**{**MS.__dict__, "b2": 1.0}))


def test_reference_csv_round_trip_and_the_omega_phi_kappa_convention(tmp_path):
    rng = np.random.default_rng(3)
    n = 5
    eop = EOPTable([f"IMG_{k:03d}.JPG" for k in range(n)], rng.normal(0, 50, (n, 3)),
                   rng.uniform(-1.2, 1.2, (n, 3)), np.column_stack([np.full((n, 3), 0.05),
                                                                     np.full((n, 3), np.radians(0.1))]))
    write_reference_csv(tmp_path / "ref.csv", eop)
    back = read_reference_csv(tmp_path / "ref.csv")
    assert back.image_ids == eop.image_ids
    np.testing.assert_allclose(back.center, eop.center, atol=1e-9)
    np.testing.assert_allclose(back.opk, eop.opk, atol=1e-12)
    np.testing.assert_allclose(back.sigma, eop.sigma, atol=1e-15)
    # classical photogrammetric angles (image frame x right, y up, z back): 0, 0, 0 looks straight down
    # with the image top to the north (+Y); mmsba's world_from_cam = Rx Ry Rz diag(1, -1, -1)
    nadir = EOPTable(["a"], np.zeros((1, 3)), np.zeros((1, 3))).world_from_cam(0).R
    assert np.allclose(nadir @ [0, 0, 1], [0, 0, -1]) and np.allclose(nadir @ [0, -1, 0], [0, 1, 0])
    assert np.allclose(opk_to_matrix(0.1, 0.2, 0.3), opk_to_matrix(0.1, 0, 0) @ opk_to_matrix(0, 0.2, 0)
                       @ opk_to_matrix(0, 0, 0.3))
    # Metashape's own export (yaw-pitch-roll header is refused; OPK with its column names accepted)
    (tmp_path / "ms.csv").write_text("# Cameras (3)\n# Coordinate system: Local Coordinates (m)\n"
                                     "#Label,X/Easting,Y/Northing,Z/Altitude,Omega,Phi,Kappa\n"
                                     "DSC01.JPG,10.5,20.25,3.0,1.0,2.0,-90.0\nDSC02.JPG,11,20,3,0,0,0\n")
    e = read_reference_csv(tmp_path / "ms.csv")
    assert e.image_ids == ["DSC01.JPG", "DSC02.JPG"] and np.allclose(np.degrees(e.opk[0]), [1, 2, -90])
    (tmp_path / "ypr.csv").write_text("#Label,X,Y,Z,Yaw,Pitch,Roll\nA,1,2,3,0,0,0\n")
    with pytest.raises(InputError, match="omega, phi, kappa"):
        read_reference_csv(tmp_path / "ypr.csv")
    (tmp_path / "nan.csv").write_text("#Label,X,Y,Z,Omega,Phi,Kappa\nA,1,2,3,0,x,0\n")
    with pytest.raises(InputError, match=r"nan\.csv, line 2, column 'phi'"):
        read_reference_csv(tmp_path / "nan.csv")
    # through the command line: eop.csv → Metashape CSV → eop.csv
    write_eop(tmp_path / "eop.csv", eop)
    r = runner.invoke(app, ["convert", str(tmp_path / "eop.csv"), "--to", "metashape-csv", "--out",
                            str(tmp_path / "m.csv")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["convert", str(tmp_path / "m.csv"), "--to", "eop", "--out", str(tmp_path / "e2.csv")])
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(read_eop(tmp_path / "e2.csv").opk, eop.opk, atol=1e-12)


# Australis' own "Camera Parameters" results layout (initial, total adjustment, final, initial and final
# standard error), as Australis prints it
AUSTRALIS_REPORT = """Australis Bundle Adjustment Results: Camera Parameters
Adjustment: Free-Network
Results for Camera 1 WASP-LT Camera 3
Lens Sensor Size Pixel Size (mm)
H 648 0.007
V 494 0.007
Camera Initial Total Final Initial Final
Variable Value Adjustment Value Std. Error Std. Error
C 8.0000 0.30937 8.3094 1.0e+003 6.782e-003 (mm)
XP 0.0000 -0.02804 -0.0280 1.0e+003 6.879e-003 (mm)
YP 0.0000 0.02142 0.0214 1.0e+003 7.204e-003 (mm)
K1 0.00000e+000 1.674e-003 1.67381e-003 1.0e+003 1.238e-004
K2 0.00000e+000 -7.808e-006 -7.80809e-006 1.0e+003 3.066e-005
K3 0.00000e+000 -1.229e-006 -1.22907e-006 1.0e+003 2.327e-006
P1 0.00000e+000 1.752e-005 1.75249e-005 1.0e+003 3.496e-005
P2 0.00000e+000 -8.641e-006 -8.64105e-006 1.0e+003 3.400e-005
B1 0.00000e+000 -4.343e-004 -4.34298e-004 1.0e+003 1.100e-004
B2 0.00000e+000 1.797e-005 1.79692e-005 1.0e+003 1.101e-004
"""


def test_australis_text_reads_its_own_report_and_round_trips(tmp_path):
    (tmp_path / "aus.txt").write_text(AUSTRALIS_REPORT)
    cams = read_australis_text(tmp_path / "aus.txt")
    a = cams["WASP-LT Camera 3"]
    assert (a.width, a.height, a.pixel_size_mm) == (648, 494, 0.007)
    assert (a.c, a.xp, a.K1, a.B2) == (8.3094, -0.0280, 1.67381e-3, 1.79692e-5)
    write_australis_text(tmp_path / "out.txt", cams)
    back = read_australis_text(tmp_path / "out.txt")["WASP-LT Camera 3"]
    np.testing.assert_array_equal(back.vector(), a.vector())
    (tmp_path / "bad.txt").write_text(AUSTRALIS_REPORT.replace("V 494 0.007", "V 494 0.0071"))
    with pytest.raises(InputError, match=r"bad\.txt, line 6.*not square"):
        read_australis_text(tmp_path / "bad.txt")


def test_australis_to_colmap_difference_over_the_whole_image():
    """Australis corrects measured coordinates (mm, y up) and has affinity B1 and shear B2; FULL_OPENCV
    distorts ideal ones. Mild distortion and affinity convert within 0.01 px over the whole image; a
    shear B2 = 5e-5 (0.06 px at the edge of a 7 mm-high sensor, no COLMAP counterpart) does not, and is
    refused (benchmarks/interop_camera_fits.py tabulates both)."""
    a = AustralisCamera(c=4.38, xp=0.02, yp=-0.015, K1=1.2e-3, K2=-2e-6, P1=5e-6, P2=-4e-6, B1=-4e-4,
                        pixel_size_mm=0.00345, width=W, height=H)
    cam, px = camera_from_australis_checked(a, "c", 0.01, "test")
    assert px <= 0.01 and np.isclose(australis_difference_px(a, cam), px)
    # the principal point: XP, YP in mm from the image centre with y up → COLMAP pixels
    assert np.isclose(cam.params[2], W / 2 + a.xp / a.pixel_size_mm, atol=0.5)
    assert np.isclose(cam.params[3], H / 2 - a.yp / a.pixel_size_mm, atol=0.5)
    # and back: Australis fitted to the COLMAP camera
    a2, px2 = australis_from_camera_checked(cam, a.pixel_size_mm, 0.01)
    assert px2 <= 0.01 and np.isclose(a2.B1, a.B1, atol=2e-5) and np.isclose(a2.K1, a.K1, rtol=0.02)
    sheared = AustralisCamera(**{**a.__dict__, "B2": 5e-5})
    with pytest.raises(InputError, match="B2"):
        camera_from_australis_checked(sheared, "c", 0.01, "test")


def test_cli_cameras_to_metashape_to_australis_and_back(tmp_path):
    cam, _ = camera_from_metashape(MS, "cam1")
    write_cameras(tmp_path / "cameras.json", {"cam1": cam})
    r = runner.invoke(app, ["convert", str(tmp_path / "cameras.json"), "--to", "metashape-xml", "--out",
                            str(tmp_path / "c.xml")])
    assert r.exit_code == 0 and "exact" in r.output, r.output
    r = runner.invoke(app, ["convert", str(tmp_path / "c.xml"), "--to", "cameras", "--camera", "cam1", "--out",
                            str(tmp_path / "back.json")])
    assert r.exit_code == 0, r.output
    np.testing.assert_allclose(read_cameras(tmp_path / "back.json")["cam1"].params, cam.params, atol=1e-9)
    rec = json.loads((tmp_path / "back.convert.json").read_text())  # what made back.json, beside it
    assert rec["command"] == "convert" and rec["options"]["from"] == "metashape-xml"
    assert rec["options"]["to"] == "cameras" and rec["options"]["camera"] == "cam1" and "numpy" in rec["versions"]
    assert rec["written"] == [str(tmp_path / "back.json")] and rec["fit_px"] == {"cam1": 0.0}
    r = runner.invoke(app, ["convert", str(tmp_path / "cameras.json"), "--to", "australis", "--out",
                            str(tmp_path / "a.txt")])
    assert r.exit_code == 2 and "--pixel-size-mm" in r.output
    r = runner.invoke(app, ["convert", str(tmp_path / "cameras.json"), "--to", "australis", "--pixel-size-mm",
                            "0.00345", "--max-fit-px", "5", "--out", str(tmp_path / "a.txt")])
    assert r.exit_code == 0 and "fitted" in r.output, r.output
    (tmp_path / "bad.xml").write_text("<calibration><width>10</width>")
    r = runner.invoke(app, ["convert", str(tmp_path / "bad.xml"), "--to", "cameras", "--out", str(tmp_path / "x.json")])
    assert r.exit_code == 2 and "bad.xml" in r.output and "line 1" in r.output


def test_metashape_skew_survives_directly_into_australis(tmp_path):
    """Both Metashape (b1, b2) and Australis (B1, B2) have affinity and shear: converted directly, a 1 px
    skew is carried within 0.01 px over the whole image, where any pycolmap camera misses by 0.8 px."""
    m = MetashapeCalibration(W, H, f=1270.5, cx=6.2, cy=-5.1, b1=-1.5, b2=1.0, k1=-0.003)
    write_calibration_xml(tmp_path / "skew.xml", m)
    r = runner.invoke(app, ["convert", str(tmp_path / "skew.xml"), "--to", "cameras", "--out",
                            str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "b2" in r.output
    r = runner.invoke(app, ["convert", str(tmp_path / "skew.xml"), "--to", "australis", "--pixel-size-mm", "0.00345",
                            "--out", str(tmp_path / "a.txt")])
    assert r.exit_code == 0 and "fitted" in r.output, r.output
    a = read_australis_text(tmp_path / "a.txt")["skew"]
    uv = image_grid(W, H, 57)
    from mmsba.interop.convert import australis_rays

    assert np.max(np.linalg.norm(m.project(australis_rays(a, uv)) - uv, axis=1)) <= 0.01
    assert np.isclose(a.B2, m.b2 / m.f, rtol=0.05)  # the shear, as a ratio of the focal length


# Calibrations written by Metashape, as found in public repositories (a drone camera with b2 and k4; a
# video camera with 4 px of skew); the second in Metashape's multi-line layout, the first on few lines
REAL_XML = {
    "drone": """<?xml version="1.0" encoding="UTF-8"?>
<calibration><projection>frame</projection><width>5280</width><height>3956</height>
<f>3714.6286388642334</f><cx>-10.866768367239905</cx><cy>-48.478210074502343</cy>
<b1>-0.0065770074701711739</b1><b2>-0.31007555530655018</b2>
<k1>-0.088278358429855347</k1><k2>-0.098274437413037097</k2><k3>0.15525328696222979</k3><k4>-0.098221189761332775</k4>
<p1>-0.00015959778710177182</p1><p2>-0.00019798670409981826</p2></calibration>""",
    "video": """<?xml version="1.0" encoding="UTF-8"?>
<calibration>
  <projection>frame</projection>
  <width>1920</width>
  <height>1080</height>
  <f>1430.15016509976</f>
  <cx>-24.1342060175983</cx>
  <cy>17.5452248329602</cy>
  <b2>-4.25145544487403</b2>
  <k1>-0.118322055927498</k1>
  <k2>0.293632083518507</k2>
  <p1>0.000330080086304322</p1>
  <p2>0.00182154893322038</p2>
  <date>2017-11-14T23:30:12Z</date>
</calibration>""",
}


@pytest.mark.parametrize("name", sorted(REAL_XML))
def test_real_metashape_calibrations(tmp_path, name):
    """Real adjusted calibrations carry b2 and k4 (Agisoft: b1, b2 of a few units are normal): no pycolmap
    model reproduces them within 0.01 px, and the conversion says so; without those terms the rest maps
    exactly."""
    from mmsba.interop.camfit import rays_covering_image

    (tmp_path / "c.xml").write_text(REAL_XML[name])
    m = read_calibration_xml(tmp_path / "c.xml")
    assert m.b2 != 0.0
    with pytest.raises(InputError, match="skew"):
        camera_from_metashape(m, path=tmp_path / "c.xml")
    rest = MetashapeCalibration(**{**m.__dict__, "b2": 0.0, "k4": 0.0})
    cam, px = camera_from_metashape(rest)
    rays = rays_covering_image(rest.project, m.width, m.height, m.f, m.width / 2 + m.cx, m.height / 2 + m.cy, n=57)
    assert px == 0.0 and len(rays) > 500 and max_difference_px(rest.project, cam.project, rays) < 1e-9


def test_legacy_photoscan_calibration_is_refused(tmp_path):
    (tmp_path / "old.xml").write_text('<?xml version="1.0" encoding="UTF-8"?>\n<calibration>\n'
                                      "  <projection>frame</projection>\n  <width>8176</width>\n"
                                      "  <height>6132</height>\n  <fx>4587.2</fx>\n  <fy>4586.1</fy>\n"
                                      "  <cx>4053.9</cx>\n  <cy>2980.1</cy>\n  <skew>2.2</skew>\n</calibration>\n")
    with pytest.raises(InputError, match=r"old\.xml, line 6, column 'fx': a legacy"):
        read_calibration_xml(tmp_path / "old.xml")


def test_field_ba_australis_json_to_australis_text_is_exact(tmp_path):
    from mmsba.ba.australis import write_australis

    a = AustralisCamera(c=4.38, xp=0.02, yp=-0.015, K1=1.2e-3, K2=-2e-6, B1=-4e-4, B2=1e-5, pixel_size_mm=0.00345,
                        width=W, height=H)
    write_australis(tmp_path / "cameras_australis.json", {"cam1": a}, {"cam1": 0.004})
    r = runner.invoke(app, ["convert", str(tmp_path / "cameras_australis.json"), "--to", "australis", "--out",
                            str(tmp_path / "a.txt")])
    assert r.exit_code == 0 and "exact" in r.output, r.output
    np.testing.assert_array_equal(read_australis_text(tmp_path / "a.txt")["cam1"].vector(), a.vector())
