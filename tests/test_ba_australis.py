"""Australis ⇄ FULL_OPENCV: round trips and the direction of each term."""

from __future__ import annotations

import numpy as np
import pycolmap

from mmsba.ba.australis import (
    AustralisCamera,
    australis_from_camera,
    camera_from_australis,
    ideal_from_measured,
    pixels_to_mm,
)
from mmsba.ba.synthetic import TRUE_PARAMS

PS = 0.00345  # mm, Ladybug5 pixel


def _cam(scale: float = 1.0):
    p = TRUE_PARAMS.copy()
    p[4:9] *= scale
    return pycolmap.Camera(model="FULL_OPENCV", width=2448, height=2048, params=p, camera_id=1)


def test_strong_distortion_fit_residual_is_reported():
    """k1 = -0.12 at a normalised corner radius of 1.25: Australis' polynomial in measured coordinates
    cannot invert it exactly; the fit residual says by how much."""
    _, res = australis_from_camera(_cam(), PS)
    assert 0.1 < res < 3.0


def test_round_trip_full_opencv():
    cam = _cam(scale=0.2)
    a, res_a = australis_from_camera(cam, PS)
    assert res_a < 0.05  # px: the models differ only by measured↔ideal inversion
    assert np.isclose(a.c, 1270.0 * PS, rtol=2e-3)
    assert np.isclose(a.xp, (1230.0 - 1224) * PS, atol=2 * PS) and np.isclose(a.yp, -(1018.0 - 1024) * PS, atol=2 * PS)
    assert a.K1 > 0  # OpenCV barrel (k1 < 0) is corrected outward
    back, res_b = camera_from_australis(a)
    assert res_b < 0.05
    uv = np.array([[100.0, 100.0], [1224, 1024], [2300, 1900], [300, 1800]])
    rays = np.asarray(cam.cam_from_img(uv))
    np.testing.assert_allclose(np.asarray(back.img_from_cam(np.column_stack([rays, np.ones(4)]))), uv, atol=0.1)


def test_australis_conventions():
    """y up, origin at the image centre; the principal point maps to the ray (0, 0)."""
    a = AustralisCamera(c=4.4, xp=0.01, yp=-0.02, pixel_size_mm=PS, width=2448, height=2048)
    xy = pixels_to_mm(np.array([[1224.0, 0.0]]), 2448, 2048, PS)
    assert xy[0, 1] > 0  # top of the image is +y
    pp = np.array([[a.xp, a.yp]])
    np.testing.assert_allclose(ideal_from_measured(a.vector(), pp), 0.0, atol=1e-15)
    cam, res = camera_from_australis(a)
    assert res < 1e-6
    assert np.isclose(cam.principal_point_x, 1224 + 0.01 / PS) and np.isclose(cam.principal_point_y, 1024 + 0.02 / PS)


def test_shear_is_reported_as_fit_residual():
    a = AustralisCamera(c=4.4, xp=0.0, yp=0.0, B2=1e-3, pixel_size_mm=PS, width=2448, height=2048)
    _, res = camera_from_australis(a)
    assert res > 0.3  # B2 shears by ~1e-3 × 1000 px: not representable in OpenCV models


def test_read_write_round_trip(tmp_path):
    from mmsba.ba.australis import read_australis, write_australis

    a, fit = australis_from_camera(_cam(scale=0.2), PS)
    write_australis(tmp_path / "aus.json", {"cam1": a}, {"cam1": fit})
    b = read_australis(tmp_path / "aus.json")["cam1"]
    np.testing.assert_array_equal(a.vector(), b.vector())
    assert (b.width, b.height, b.pixel_size_mm) == (2448, 2048, PS)
