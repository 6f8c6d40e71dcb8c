"""The camera term of a marker's covariance: the camera model's error across a large marker, through
the measured point's Jacobian with respect to the camera parameters (edge points fixed in the image),
checked against measuring the same image with cameras drawn about the true one; and the
camera_precision.json reader `mmsba measure --camera-precision` uses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mmsba.io.cameras import CameraModel
from mmsba.io.errors import InputError
from mmsba.sim.render import RenderOptions, render_image
from mmsba.sim.world import Scene, Wall
from mmsba.targets.definition import TargetSpec

W, H = 640, 512
PARAMS = np.array([520.0, 520.5, 321.3, 254.8, -0.12, 0.03, 2e-4, -1e-4, -0.004, 0, 0, 0])
# camera sigmas (px; unitless), larger than the simulator's factory sigmas so that the camera part
# dominates the edge noise (0.03 px) of the single marker
SIG = np.array([2.0, 2.0, 8.0, 8.0, 0.03, 0.01, 1e-3, 1e-3, 3e-3])


def _cam(params) -> CameraModel:
    return CameraModel("camA", "FULL_OPENCV", W, H, np.asarray(params, float))


def _corner_marker():
    """One 0.5 m marker 2.2 m in front, seen near the top-left image corner (≈ 120 px across)."""
    from tests.test_targets import looking_north

    d = 2.2
    s = Scene([Wall(np.array([20.0, d]), np.array([-20.0, d]), 10.0, True)])
    s.add(["T0"], [[-0.42 * d, d, 1.5 + 0.3 * d]], [[0.0, -1.0, 0.0]], "control", 0)
    spec = TargetSpec("aruco", "DICT_APRILTAG_36h11", 0.5, "centre", {"T0": 5})
    img, rows = render_image(_cam(PARAMS), looking_north(), s, spec, RenderOptions(occlusion_fraction=0.0),
                             np.random.default_rng(7))
    return img, rows[0], spec


def test_camera_term_states_the_camera_models_error():
    """Measure one image with 20 cameras drawn from N(true, Σ): the measured point moves by the camera
    Jacobian times the draw, and the stated covariance with the camera term whitens the errors against
    the truth (NEES/2 within the 99 % χ²(40)/40 interval: 0.88 here), without it it does not (18)."""
    from scipy.stats import chi2

    from mmsba.targets.markers import IdealPixels, detector_for, measure_marker

    img, truth, spec = _corner_marker()
    assert truth["fully_visible"] and truth["min_side_px"] > 100
    corners, ids, _ = detector_for(spec, (W, H)).detectMarkers(img)
    assert list(ids.ravel()) == [5]
    n_cells = spec.cv_dictionary().markerSize + 2
    t = np.array([truth["x"], truth["y"]])
    idx, cov_cam = np.arange(9), np.diag(SIG**2)
    rng = np.random.default_rng(3)
    im = img.astype(np.float32)
    base = measure_marker(im, IdealPixels(_cam(PARAMS)), corners[0], n_cells, "centre")[0]  # without the term
    d2_with, d2_without = [], []
    for _ in range(20):
        p = PARAMS.copy()
        p[:9] += rng.normal(0, SIG)
        m = measure_marker(im, IdealPixels(_cam(p)), corners[0], n_cells, "centre", (idx, cov_cam))[0]
        e = m.xy - t
        d2_with.append(e @ np.linalg.solve(m.cov, e))
        d2_without.append(e @ np.linalg.solve(base.cov, e))  # the edge part hardly depends on the camera
    lo, hi = chi2.ppf([0.005, 0.995], 40) / 40
    assert lo < np.mean(d2_with) / 2 < hi
    assert np.mean(d2_without) / 2 > 3 * hi  # the camera model's error is stated by nothing without it


def test_camera_jacobian_linear_and_affine_free():
    """The Jacobian predicts the move of the measured point under a camera change (same image), and a
    pinhole's focal lengths and principal point do not enter at all (an affine error cancels)."""
    from mmsba.targets.markers import IdealPixels, camera_jacobian, measure_markers

    img, truth, spec = _corner_marker()
    idx = np.arange(9)
    delta = np.random.default_rng(5).normal(0, SIG)
    p = PARAMS.copy()
    p[:9] += delta
    q0 = measure_markers(img, _cam(PARAMS), spec)[0]["T0"]
    q1 = measure_markers(img, _cam(p), spec)[0]["T0"]
    # the Jacobian at fixed edge points: the edge points of the measurement (refit lines at PARAMS)
    ideal = IdealPixels(_cam(PARAMS))
    pts = [ideal.to_image(ideal.to_ideal(q0.corners[k])[0] + np.linspace(0.15, 0.85, 30)[:, None]
                          * (ideal.to_ideal(q0.corners[(k + 1) % 4])[0] - ideal.to_ideal(q0.corners[k])[0]))
           for k in range(4)]
    J = camera_jacobian(ideal, pts, idx, "centre")
    move = q1.xy - q0.xy
    assert np.linalg.norm(J @ delta) > 0.05  # the case is not trivial
    assert np.linalg.norm(move - J @ delta) < 0.2 * np.linalg.norm(J @ delta) + 0.01
    pin = IdealPixels(CameraModel("p", "PINHOLE", W, H, np.array([520.0, 521.0, 321.3, 254.8])))
    assert np.abs(camera_jacobian(pin, pts, np.arange(4), "centre")).max() < 1e-6


def test_read_camera_precision(tmp_path):
    from mmsba.targets.measure import read_camera_precision

    cams = {"camA": _cam(PARAMS)}
    f = tmp_path / "camera_precision.json"
    prec = {"camA": {"parameters": {"fx": {"value": 520.0, "sigma": 2.0}, "k1": {"value": -0.12, "sigma": 0.01}},
                     "fixed": {}, "correlation_order": ["fx", "k1"], "correlation": [[1.0, 0.5], [0.5, 1.0]]}}
    f.write_text(json.dumps(prec))
    idx, cov = read_camera_precision(f, cams)["camA"]
    assert list(idx) == [0, 4]
    np.testing.assert_allclose(cov, [[4.0, 0.01], [0.01, 1e-4]])
    del prec["camA"]["correlation"], prec["camA"]["correlation_order"]  # factory sigmas by hand
    f.write_text(json.dumps(prec))
    np.testing.assert_allclose(read_camera_precision(f, cams)["camA"][1], np.diag([4.0, 1e-4]))
    prec["camA"]["parameters"]["k9"] = {"sigma": 1.0}
    f.write_text(json.dumps(prec))
    with pytest.raises(InputError, match="k9"):
        read_camera_precision(f, cams)
    f.write_text(json.dumps({"camZ": prec["camA"]}))
    with pytest.raises(InputError, match="camZ"):
        read_camera_precision(f, cams)


def test_measure_folder_states_the_camera_term(tmp_path):
    """`measure` with and without --camera-precision: the report says which, and the covariance of a
    large marker near the corner grows by the camera term."""
    import cv2

    from mmsba.geometry.frames import MappingFrame
    from mmsba.io.cameras import write_cameras
    from mmsba.io.control_points import ControlPoints, Field, write_control_points, write_field
    from mmsba.io.project import load_project
    from mmsba.targets.measure import measure_folder

    img, _, spec = _corner_marker()
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "ex1_camA.png"), img)
    write_field(tmp_path / "field.toml", Field("w", MappingFrame(23.0, 120.0, 10.0), None, "", spec.to_toml()))
    write_control_points(tmp_path / "control_points.csv",
                         ControlPoints(["T0"], np.zeros((1, 3)), np.full((1, 3), 0.01), ["control"]))
    write_cameras(tmp_path / "cameras.json", {"camA": _cam(PARAMS)})
    names = _cam(PARAMS).param_names[:9]
    (tmp_path / "prec.json").write_text(json.dumps(
        {"camA": {"parameters": {n: {"sigma": float(s)} for n, s in zip(names, SIG, strict=True)}}}))
    args = (tmp_path / "images", tmp_path / "field.toml", tmp_path / "cameras.json")
    s0 = measure_folder(*args, tmp_path / "p0")
    s1 = measure_folder(*args, tmp_path / "p1", camera_precision=tmp_path / "prec.json")
    assert s0["camera_model_error"].startswith("not in the covariances")
    assert s1["camera_model_error"]["cameras"] == ["camA"]
    assert "camera model error: not in the covariances" in (tmp_path / "p0" / "measure_report.md").read_text()
    assert "camera model error: in the covariances" in (tmp_path / "p1" / "measure_report.md").read_text()
    o0, o1 = (load_project(tmp_path / p).observations for p in ("p0", "p1"))
    assert o0.point_ids == o1.point_ids == ["T0"]
    np.testing.assert_allclose(o1.xy, o0.xy)  # the term changes the covariance only
    assert o1.sigma_px[0] > 1.5 * o0.sigma_px[0]
