"""Readers and writers: round trips, and bad input that names the file, line and column."""

from pathlib import Path

import numpy as np
import pytest

from mmsba.geometry.frames import MappingFrame
from mmsba.io import InputError
from mmsba.io.cameras import CameraModel, read_cameras, write_cameras
from mmsba.io.control_points import (
    ControlPoints,
    Field,
    read_control_points,
    read_field,
    write_control_points,
    write_field,
)
from mmsba.io.eop import EOPTable, read_eop, write_eop
from mmsba.io.images import (
    Images,
    Observations,
    read_images,
    read_observations,
    write_images,
    write_observations,
)
from mmsba.io.project import load_project, save_project
from mmsba.io.trajectory import TrajectoryTable, read_trajectory, write_trajectory


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def expect(func, path, line=None, column=None, match=None):
    with pytest.raises(InputError) as e:
        func(path)
    err = e.value
    assert Path(err.path).name == Path(path).name
    assert str(path.name) in str(err)
    if line is not None:
        assert err.line == line, str(err)
        assert f"line {line}" in str(err)
    if column is not None:
        assert err.column == column, str(err)
    if match is not None:
        assert match in str(err), str(err)
    return err


CP = "point_id,E,N,U,sigma_E,sigma_N,sigma_U,role\n"


def test_control_points_round_trip_and_extra_columns(tmp_path):
    cp = ControlPoints(
        ["A", "B"], np.array([[1.0, 2.0, 3.0], [-1.5, 0.25, 1e-9]]), np.full((2, 3), 0.02), ["control", "check"]
    )
    write_control_points(tmp_path / "cp.csv", cp)
    back = read_control_points(tmp_path / "cp.csv")
    assert back.ids == cp.ids and back.role == cp.role
    np.testing.assert_array_equal(back.xyz, cp.xyz)
    p = write(tmp_path, "x.csv", "note,point_id,E,N,U,sigma_E,sigma_N,sigma_U,role\nhi,A,1,2,3,0.1,0.1,0.1,check\n\n")
    assert read_control_points(p).ids == ["A"]


@pytest.mark.parametrize(
    "body, line, column, match",
    [
        ("A,1,2,3,0.02,0.02,0.02,control\nB,1,x,3,0.02,0.02,0.02,control\n", 3, "N", "not a number"),
        ("A,1,2,3,0.02,0.02,0.02,control\nA,1,2,3,0.02,0.02,0.02,check\n", 3, "point_id", "duplicate id"),
        ("A,1,2,3,0.02,0.02,0.02,tie\n", 2, "role", "not one of"),
        ("A,1,2,3,0.02,-1,0.02,control\n", 2, "sigma_N", "positive"),
        ("A,1,2,3,0.02,0.02,control\n", 2, None, "fields"),
        ("A,1,2,nan,0.02,0.02,0.02,control\n", 2, "U", "finite"),
    ],
)
def test_control_points_bad_input(tmp_path, body, line, column, match):
    expect(read_control_points, write(tmp_path, "control_points.csv", CP + body), line, column, match)


def test_missing_column_and_file(tmp_path):
    p = write(tmp_path, "control_points.csv", "point_id,E,N,sigma_E,sigma_N,sigma_U,role\n")
    expect(read_control_points, p, 1, None, "missing column(s) U")
    expect(read_control_points, tmp_path / "nope.csv", None, None, "file not found")
    expect(read_control_points, write(tmp_path, "empty.csv", "\n\n"), None, None, "empty file")


def test_field_round_trip_and_bad(tmp_path):
    f = Field("yard", MappingFrame(22.9, 120.2, 31.5), 3826, "test")
    write_field(tmp_path / "field.toml", f)
    back = read_field(tmp_path / "field.toml")
    assert back == f
    expect(
        read_field, write(tmp_path, "f1.toml", 'name = "a"\n[origin]\nlat = 1\nlon = "x"\nh = 0\n'), column="origin.lon"
    )
    expect(read_field, write(tmp_path, "f2.toml", 'name = "a"\n[origin\n'), line=2)
    expect(read_field, write(tmp_path, "f3.toml", 'name = "a"\n'), column="origin")


def test_images_and_observations(tmp_path):
    im = Images(["i1", "i2"], ["c1", "c1"], np.array([1e9 + 0.125, 1e9 + 2.5]))
    write_images(tmp_path / "images.csv", im)
    back = read_images(tmp_path / "images.csv")
    assert back.ids == im.ids and np.array_equal(back.time, im.time)
    obs = Observations(["i1", "i2"], ["A", "A"], np.array([[10.5, 20.25], [1.0, 2.0]]), np.array([np.nan, 0.3]))
    write_observations(tmp_path / "observations.csv", obs)
    o2 = read_observations(tmp_path / "observations.csv")
    np.testing.assert_array_equal(o2.xy, obs.xy)
    assert np.isnan(o2.sigma_px[0]) and o2.sigma_px[1] == 0.3
    expect(read_images, write(tmp_path, "images.csv", "image_id,camera_id,time\ni1,c1,1\ni1,c1,2\n"), 3, "image_id")
    # an empty time is an unknown one (still photos): NaN, and two such images of one camera are no clash
    unknown = read_images(write(tmp_path, "images.csv", "image_id,camera_id,time\ni1,c1,\ni2,c1,\n"))
    assert np.isnan(unknown.time).all()
    expect(read_images, write(tmp_path, "images.csv", "image_id,camera_id,time\ni1,c1,x\n"), 2, "time")
    expect(
        read_observations,
        write(tmp_path, "observations.csv", "image_id,point_id,x,y\ni1,A,1,2\ni1,A,3,4\n"),
        3,
        "point_id",
        "measured twice",
    )
    expect(
        read_observations,
        write(tmp_path, "observations.csv", "image_id,point_id,x,y,sigma_px\ni1,A,1,2,0\n"),
        2,
        "sigma_px",
        "positive",
    )


def test_cameras(tmp_path):
    cams = {"cam1": CameraModel("cam1", "FULL_OPENCV", 2448, 2048, np.arange(12) * 0.1 + 1)}
    write_cameras(tmp_path / "cameras.json", cams)
    back = read_cameras(tmp_path / "cameras.json")
    np.testing.assert_array_equal(back["cam1"].params, cams["cam1"].params)
    assert back["cam1"].param_names[:4] == ["fx", "fy", "cx", "cy"]
    expect(
        read_cameras, write(tmp_path, "cameras.json", '{\n "a": {"model": "PINHOLE",\n "width": 10}\n}'), 2, "height"
    )
    expect(
        read_cameras,
        write(tmp_path, "cameras.json", '{"a": {"model": "NOPE", "width": 10, "height": 10, "params": []}}'),
        1,
        "model",
    )
    expect(
        read_cameras,
        write(tmp_path, "cameras.json", '{"a": {"model": "PINHOLE", "width": 10, "height": 10, "params": [1, 2]}}'),
        1,
        "params",
        "4 numbers",
    )
    expect(read_cameras, write(tmp_path, "cameras.json", '{"a": \n {"model": }'), 2, None, "not valid JSON")


def test_camera_projection_round_trip():
    cam = CameraModel(
        "c", "FULL_OPENCV", 2448, 2048, np.array([1270, 1271, 1220, 1030, -0.12, 0.03, 1e-4, -2e-4, -0.004, 0, 0, 0.0])
    )
    X = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 5.0], [-0.7, 0.5, 1.0]])
    xy = cam.project(X)
    np.testing.assert_allclose(cam.unproject(xy), X / X[:, 2:], atol=1e-9)
    np.testing.assert_allclose(xy[1], [1220, 1030], atol=1e-9)  # principal point in COLMAP pixel coordinates
    assert np.isnan(cam.project([[0, 0, -1.0]])).all()


def test_trajectory_round_trip_and_bad(tmp_path):
    tr = TrajectoryTable(
        np.array([1.0, 1.02]),
        np.array([22.9, 22.90001]),
        np.array([120.2, 120.2]),
        np.array([30.0, 30.1]),
        np.radians([[1, 2, 3], [1, 2, 359]]),
        np.full((2, 3), 0.02),
        np.radians(np.full((2, 3), 0.01)),
    )
    write_trajectory(tmp_path / "trajectory.csv", tr)
    back = read_trajectory(tmp_path / "trajectory.csv")
    np.testing.assert_allclose(back.rpy, tr.rpy, atol=1e-15)
    np.testing.assert_allclose(back.sigma_rpy, tr.sigma_rpy, atol=1e-15)
    head = "time,lat,lon,h,roll,pitch,heading\n"
    expect(read_trajectory, write(tmp_path, "trajectory.csv", head + "1,0,0,0,0,0,0\n1,0,0,0,0,0,0\n"), 3, "time")
    expect(read_trajectory, write(tmp_path, "trajectory.csv", head + "1,91,0,0,0,0,0\n"), 2, "lat")
    expect(
        read_trajectory,
        write(tmp_path, "trajectory.csv", head.strip() + ",sigma_E\n1,0,0,0,0,0,0,0.1\n"),
        1,
        None,
        "come as a set",
    )


def test_eop_round_trip_and_bad(tmp_path):
    e = EOPTable(
        ["a", "b"],
        np.array([[1.0, 2, 3], [4, 5, 6]]),
        np.radians([[10, -20, 30], [0, 89, -179]]),
        np.array([[0.01] * 3 + [1e-4] * 3] * 2),
    )
    write_eop(tmp_path / "eop.csv", e)
    back = read_eop(tmp_path / "eop.csv")
    np.testing.assert_allclose(back.opk, e.opk, atol=1e-15)
    np.testing.assert_allclose(back.sigma, e.sigma, atol=1e-15)
    expect(read_eop, write(tmp_path, "eop.csv", "image_id,X,Y,Z,omega,phi\na,1,2,3,4,5\n"), 1, None, "kappa")


def test_writers_leave_nothing_half_written(tmp_path):
    cp = ControlPoints(["A"], np.zeros((1, 3)), np.ones((1, 3)), ["control"])
    write_control_points(tmp_path / "cp.csv", cp)
    before = (tmp_path / "cp.csv").read_text()
    bad = ControlPoints(["A", "B"], np.zeros((1, 3)), np.ones((2, 3)), ["control", "check"])  # inconsistent
    with pytest.raises((IndexError, ValueError)):
        write_control_points(tmp_path / "cp.csv", bad)
    assert (tmp_path / "cp.csv").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cp.csv"]


def test_project_cross_references(tmp_path):
    from mmsba.sim.scenario import SimOptions, run_simulation

    sim = run_simulation(SimOptions("calibration", seed=3))
    folder = save_project(tmp_path / "p", sim.project)
    p = load_project(folder)
    assert len(p.images) == len(sim.project.images) and len(p.observations) == len(sim.project.observations)
    assert p.tie_point_ids() == []
    np.testing.assert_allclose(p.sigma_px(), 0.5)
    # an image of an unknown camera, and a measurement of an unknown image
    lines = (folder / "images.csv").read_text().splitlines()
    lines[5] = lines[5].replace(",cam", ",camX")
    (folder / "images.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        load_project(folder)
    assert e.value.line == 6 and e.value.column == "camera_id" and "images.csv" in str(e.value)
    assert "unknown camera 'camX" in str(e.value)
    (folder / "images.csv").write_text("\n".join(lines).replace(",camX", ",cam") + "\n")
    obs = (folder / "observations.csv").read_text().splitlines()
    obs[3] = "nosuchimage," + obs[3].split(",", 1)[1]
    (folder / "observations.csv").write_text("\n".join(obs) + "\n")
    with pytest.raises(InputError) as e:
        load_project(folder)
    assert e.value.line == 4 and e.value.column == "image_id" and "observations.csv" in str(e.value)


def test_eop_sigmas_may_be_zero_for_a_datum_image_but_not_negative(tmp_path):
    head = "image_id,X,Y,Z,omega,phi,kappa,sigma_X,sigma_Y,sigma_Z,sigma_omega,sigma_phi,sigma_kappa\n"
    p = write(tmp_path, "eop.csv", head + "a,1,2,3,4,5,6,0,0,0,0,0,0\nb,1,2,3,4,5,6,0.1,0.1,0.1,0.1,0.1,0.1\n")
    assert np.all(read_eop(p).sigma[0] == 0)
    expect(read_eop, write(tmp_path, "eop.csv", head + "a,1,2,3,4,5,6,0,-1,0,0,0,0\n"), 2, "sigma_Y", "negative")


def test_calibration_json_round_trip_with_cross_covariances(tmp_path):
    from mmsba.geometry.rigid import body_from_cam_from_calibration
    from mmsba.io.calibration import CameraCalibration, SystemCalibration, read_calibration, write_calibration

    cov = np.diag([1e-4, 2e-4, 3e-4, 1e-8, 2e-8, 3e-8])
    cams = {c: CameraCalibration(body_from_cam_from_calibration([0.1, k, -0.9], 0.1, -0.2, k), cov)
            for k, c in enumerate(("a", "b"))}
    cross = {("a", "b"): cov * 0.5 + np.eye(6) * 1e-12}
    write_calibration(tmp_path / "calibration.json", SystemCalibration(cams, "two-step", {}, cross))
    back = read_calibration(tmp_path / "calibration.json")
    np.testing.assert_allclose(back.cross_covariance("b", "a"), cross[("a", "b")].T)
    np.testing.assert_allclose(back.cameras["b"].covariance, cov)
    np.testing.assert_allclose(back.cameras["b"].boresight_opk, [0.1, -0.2, 1.0], atol=1e-12)


def test_plain_csv_split_equals_the_csv_module(tmp_path):
    """The bulk split of unquoted tables gives the csv module's records, line numbers and errors."""
    from mmsba.io.csvtable import _split_csv, _split_plain
    from mmsba.io.errors import InputError

    rng = np.random.default_rng(3)
    alphabet = ["a", "1", ".5", " ", "\t", ",", "\n", "-2e3", "x_y"]
    for k in range(300):
        text = "".join(rng.choice(alphabet, size=rng.integers(0, 60)))
        outs = []
        for split in (_split_plain, _split_csv):
            try:
                outs.append(split(tmp_path / "t.csv", text))
            except InputError as e:
                outs.append(("error", str(e)))
        assert outs[0] == outs[1], (k, repr(text), outs)
