"""Coded targets on rendered images: the renderer checked on its own (a disc's centroid), then the
marker measurement against the projected truth, and the field.toml definition and `measure` folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mmsba.geometry.rigid import Rigid3
from mmsba.io.cameras import CameraModel
from mmsba.io.errors import InputError
from mmsba.sim.render import RenderOptions, jittered_samples, plane_coordinates, render_image
from mmsba.sim.world import Scene, Wall
from mmsba.targets.definition import TargetSpec, read_targets

W, H = 640, 512
PARAMS = np.array([520.0, 520.5, 321.3, 254.8, -0.12, 0.03, 2e-4, -1e-4, -0.004, 0, 0, 0])


def camera() -> CameraModel:
    return CameraModel("camA", "FULL_OPENCV", W, H, PARAMS.copy())


def looking_north(eye=(0.0, 0.0, 1.5), yaw_deg: float = 0.0) -> Rigid3:
    """world_from_cam of a camera at ``eye`` looking north (turned by yaw, deg, about up)."""
    y = np.radians(yaw_deg)
    fwd = np.array([np.sin(y), np.cos(y), 0.0])
    right = np.array([np.cos(y), -np.sin(y), 0.0])
    return Rigid3(np.column_stack([right, [0.0, 0.0, -1.0], fwd]), np.asarray(eye, float))


def wall_scene(n: int = 12, distance: float = 8.0, seed: int = 0) -> Scene:
    """A wall facing south at N = distance with n targets spread over the view."""
    rng = np.random.default_rng(seed)
    wall = Wall(np.array([20.0, distance]), np.array([-20.0, distance]), 10.0, True)
    s = Scene([wall])
    gx, gy = np.meshgrid(np.linspace(-4.2, 4.2, 4), np.linspace(0.2, 2.8, 3))
    xyz = np.column_stack([gx.ravel()[:n] + rng.uniform(-0.2, 0.2, n), np.full(n, distance),
                           gy.ravel()[:n] + rng.uniform(-0.1, 0.1, n)])
    s.add([f"T{i:02d}" for i in range(n)], xyz, np.tile(wall.normal, (n, 1)), "control", 0)
    return s


def spec_for(scene: Scene, size: float = 0.5) -> TargetSpec:
    return TargetSpec("aruco", "DICT_APRILTAG_36h11", size, "centre", {p: 3 * i + 1 for i, p in enumerate(scene.ids)})


def test_renderer_disc_centroid_is_the_projected_centre():
    """Independent of the marker code: a small frontal disc rendered through the inverse camera model
    has its intensity centroid (pixel centres at i + 0.5) at the projected centre."""
    import pycolmap  # noqa: F401

    cam = camera()
    pose = looking_north()
    rng = np.random.default_rng(1)
    for target_px in [(321.3, 254.8), (330.37, 250.61), (300.81, 270.24)]:
        # the disc centre on the plane N = 5 m seen at target_px
        ray = cam.unproject(np.array([target_px]))[0]
        P = pose.t + 5.0 / (pose.R @ ray)[1] * (pose.R @ ray)
        right, down = np.array([1.0, 0, 0]), np.array([0, 0, -1.0])
        x0, y0 = int(target_px[0]) - 12, int(target_px[1]) - 12
        py, px = np.mgrid[y0 : y0 + 24, x0 : x0 + 24]
        sx, sy = jittered_samples(px.ravel(), py.ravel(), 16, rng)
        a, b, front = plane_coordinates(cam.to_pycolmap(), pose, sx, sy, P, right, down)
        img = ((a**2 + b**2 < 0.05**2) & front).mean(axis=1).reshape(24, 24)
        cx = np.sum(img * (px + 0.5)) / img.sum()
        cy = np.sum(img * (py + 0.5)) / img.sum()
        truth = cam.project(pose.inverse().apply(P[None]))[0]
        np.testing.assert_allclose(truth, target_px, atol=1e-6)
        # disc ~10 px across, 16 x 16 jittered samples: centroid noise ~0.003 px (1 sigma); no skew (frontal)
        np.testing.assert_allclose([cx, cy], truth, atol=0.01)


@pytest.mark.parametrize("seed", [0, 1])
def test_markers_measured_against_projected_truth(seed):
    from mmsba.targets.markers import measure_markers

    cam = camera()
    scene = wall_scene(seed=seed)
    spec = spec_for(scene)
    errs, nerr, found, visible = [], [], 0, 0
    for k, yaw in enumerate([-12.0, 0.0, 15.0]):
        img, rows = render_image(cam, looking_north(yaw_deg=yaw), scene, spec, RenderOptions(occlusion_fraction=0.0),
                                 np.random.default_rng([seed, k]))
        meas, counts = measure_markers(img, cam, spec)
        assert not counts.unknown_ids  # no wrong ids
        truth = {r["point_id"]: r for r in rows}
        assert set(meas) <= set(truth)
        for r in rows:
            if r["fully_visible"] and r["min_side_px"] >= 25:
                visible += 1
                if r["point_id"] in meas:
                    found += 1
                    m = meas[r["point_id"]]
                    assert m.marker_id == spec.markers[r["point_id"]]
                    e = m.xy - [r["x"], r["y"]]
                    errs.append(e)
                    nerr.append(np.linalg.solve(np.linalg.cholesky(m.cov), e))
    assert visible >= 20 and found == visible
    errs, nerr = np.array(errs), np.array(nerr)
    rms = np.sqrt(np.mean(np.sum(errs**2, axis=1)))
    assert rms < 0.1
    assert np.all(np.abs(errs.mean(0)) < 4 * errs.std(0) / np.sqrt(len(errs)) + 0.005)  # no bias
    # the stated covariances: normalised errors of unit variance (chi2 interval for ~2 x 60 values, 99 %)
    assert 0.55 < np.mean(nerr**2) < 1.8


def test_diagonal_centre_not_corner_mean():
    """On a marker seen at a slant the mean of the four corners misses the perspective centre by
    more than the measurement's precision; the diagonals' intersection does not."""
    from mmsba.targets.markers import measure_markers

    cam = camera()
    scene = Scene([Wall(np.array([6.0, 1.0]), np.array([6.0, 9.0]), 5.0, False)])
    scene.add(["S1"], [[6.0, 3.0, 1.5]], [[-1.0, 0.0, 0.0]], "control", 0)  # facing west, seen obliquely
    spec = TargetSpec("aruco", "DICT_APRILTAG_36h11", 0.6, "centre", {"S1": 7})
    pose = looking_north(eye=(0.0, 0.0, 1.5), yaw_deg=55.0)
    img, rows = render_image(cam, pose, scene, spec, RenderOptions(occlusion_fraction=0.0), np.random.default_rng(3))
    meas, _ = measure_markers(img, cam, spec)
    m, truth = meas["S1"], np.array([rows[0]["x"], rows[0]["y"]])
    assert np.linalg.norm(m.xy - truth) < 0.1
    assert np.linalg.norm(m.corners.mean(0) - truth) > 0.3


def test_targets_round_trip_and_errors(tmp_path):
    from mmsba.geometry.frames import MappingFrame
    from mmsba.io.control_points import Field, read_field, write_field

    spec = spec_for(wall_scene())
    f = tmp_path / "field.toml"
    write_field(f, Field("w", MappingFrame(23.0, 120.0, 10.0), None, "", spec.to_toml()))
    back = read_targets(f)
    assert back.markers == spec.markers and back.dictionary == spec.dictionary and back.marker_size_m == 0.5
    assert read_field(f).targets["type"] == "aruco"
    text = f.read_text()
    f.write_text(text.replace("DICT_APRILTAG_36h11", "DICT_NOPE"))
    with pytest.raises(InputError, match="targets.dictionary"):
        read_targets(f)
    f.write_text(text.replace("T01 = 4", "T01 = 1"))
    with pytest.raises(InputError, match="marker 1 given to both"):
        read_targets(f)


def test_measure_folder_rig_naming_unknown_ids_and_report(tmp_path):
    import cv2

    from mmsba.geometry.frames import MappingFrame
    from mmsba.io.cameras import write_cameras
    from mmsba.io.control_points import ControlPoints, Field, write_control_points, write_field
    from mmsba.io.project import load_project
    from mmsba.targets.measure import measure_folder

    scene = wall_scene()
    spec = spec_for(scene)
    cams = {"camA": camera(), "camB": CameraModel("camB", "FULL_OPENCV", W, H,
                                                  np.r_[np.asarray(PARAMS[:4]) * 1.01, PARAMS[4:]])}
    imgdir = tmp_path / "images"
    imgdir.mkdir()
    poses = {"camA": looking_north(yaw_deg=-5.0), "camB": looking_north(yaw_deg=8.0)}
    truth = {}
    for cid, pose in poses.items():
        img, rows = render_image(cams[cid], pose, scene, spec, RenderOptions(occlusion_fraction=0.0),
                                 np.random.default_rng(len(cid)))
        cv2.imwrite(str(imgdir / f"ex0001_{cid}.png"), img)
        truth[cid] = {r["point_id"]: r for r in rows if r["fully_visible"]}
    (imgdir / "notes.txt").write_text("not an image")
    cv2.imwrite(str(imgdir / "stray_camZ.png"), np.zeros((H, W), np.uint8))  # no such camera
    # the field lists all markers but one (T03): its id is then unknown
    field_spec = TargetSpec(**{**spec.__dict__, "markers": {p: m for p, m in spec.markers.items() if p != "T03"}})
    write_field(tmp_path / "field.toml", Field("w", MappingFrame(23.0, 120.0, 10.0), None, "", field_spec.to_toml()))
    write_control_points(tmp_path / "control_points.csv", ControlPoints(
        list(scene.ids), scene.xyz, np.full(scene.xyz.shape, 0.01), list(scene.role)))
    write_cameras(tmp_path / "cameras.json", cams)
    s = measure_folder(imgdir, tmp_path / "field.toml", tmp_path / "cameras.json", tmp_path / "proj")
    assert s["images"]["files"] == 3 and s["images"]["measured"] == 2
    assert s["images"]["skipped"] == {"no camera": ["stray_camZ"]}
    seen_t03 = sum("T03" in truth[c] for c in truth)
    assert s["unknown_ids"] == ({str(spec.markers["T03"]): seen_t03} if seen_t03 else {})
    proj = load_project(tmp_path / "proj")
    assert set(proj.images.camera_ids) == {"camA", "camB"}
    assert "T03" not in proj.observations.point_ids
    for i, (iid, pid) in enumerate(zip(proj.observations.image_ids, proj.observations.point_ids, strict=True)):
        r = truth[iid.rsplit("_", 1)[1]][pid]
        assert np.linalg.norm(proj.observations.xy[i] - [r["x"], r["y"]]) < 0.3
    assert np.all(proj.observations.sigma_px > 0) and np.all(proj.observations.sigma_px < 0.2)
    rep = json.loads((tmp_path / "proj" / "measure_report.json").read_text())
    assert rep["counts"]["measured"] == len(proj.observations)
    assert (tmp_path / "proj" / "measure_report.md").read_text().startswith("# Target measurement")


def test_measure_cli_bad_field_is_input_error(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    (tmp_path / "images").mkdir()
    (tmp_path / "field.toml").write_text('name = "x"\n[origin]\nlat = 0.0\nlon = 0.0\nh = 0.0\n')
    (tmp_path / "cameras.json").write_text(json.dumps({"c": {"model": "PINHOLE", "width": 10, "height": 10,
                                                             "params": [10.0, 10.0, 5.0, 5.0]}}))
    r = CliRunner().invoke(app, ["measure", str(tmp_path / "images"), "--field", str(tmp_path / "field.toml"),
                                 "--cameras", str(tmp_path / "cameras.json"), "--out", str(tmp_path / "p")])
    assert r.exit_code == 2 and "no 'targets' table" in r.output
    assert not (tmp_path / "p").exists()


@pytest.mark.slow
def test_simulate_render_then_measure_cli(tmp_path):
    """The chain from the command line: one exposure (six full-size images) rendered and measured."""
    from typer.testing import CliRunner

    from cli.main import app
    from mmsba.io.csvtable import read_csv
    from mmsba.io.project import load_project

    runner = CliRunner()
    sim = tmp_path / "sim"
    r = runner.invoke(app, ["simulate", "--scenario", "calibration", "--render", "--max-exposures", "1",
                            "--out", str(sim)])
    assert r.exit_code == 0, r.output
    assert len(list((sim / "project" / "images").glob("*.png"))) == 6
    p = sim / "project"
    r = runner.invoke(app, ["measure", str(p / "images"), "--field", str(p / "field.toml"), "--cameras",
                            str(p / "cameras.json"), "--images", str(p / "images.csv"), "--out", str(tmp_path / "m")])
    assert r.exit_code == 0, r.output
    proj = load_project(tmp_path / "m")
    assert len(proj.images) == 6 and len(proj.observations) > 100
    t = read_csv(sim / "truth" / "rendered_targets.csv", ["image_id", "point_id", "x", "y", "min_side_px",
                                                           "fully_visible"])
    truth = {(a, b): i for i, (a, b) in enumerate(zip(t.text("image_id"), t.text("point_id"), strict=True))}
    xy, big = t.numbers(["x", "y"]), (t.number("min_side_px") >= 30) & np.array(
        [v == "True" for v in t.text("fully_visible")])
    o = proj.observations
    k = [truth[(a, b)] for a, b in zip(o.image_ids, o.point_ids, strict=True)]  # no wrong ids: all in the truth
    found = np.zeros(len(xy), bool)
    found[k] = True
    assert found[big].mean() >= 0.98
    sel = big[k]
    assert np.sqrt(np.mean(np.sum((o.xy[sel] - xy[k][sel]) ** 2, axis=1))) < 0.1
    run = json.loads((tmp_path / "m" / "run.json").read_text())
    assert run["command"] == "measure"
