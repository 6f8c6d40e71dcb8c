"""The simulator: the truth every later stage is checked against."""

import numpy as np
import pytest

from mmsba.geometry.rigid import Rigid3
from mmsba.io.cameras import read_cameras
from mmsba.io.control_points import read_control_points
from mmsba.io.csvtable import read_csv
from mmsba.io.project import load_project
from mmsba.io.trajectory import read_trajectory
from mmsba.sim.checks import reprojection_residuals
from mmsba.sim.field import ORIGIN, calibration_field, make_calibration_field
from mmsba.sim.missions import calibration_mission, survey_mission
from mmsba.sim.pos_error import PosErrorModel, pos_trajectory
from mmsba.sim.rig import ladybug_rig
from mmsba.sim.scenario import SimOptions, run_simulation, simulate, write_simulation


@pytest.fixture(scope="module")
def calib(tmp_path_factory):
    out = tmp_path_factory.mktemp("calib")
    sim, proj, truth = simulate("calibration", 5, out, blunder_fraction=0.01)
    return sim, proj, truth


def test_reprojection_from_written_files_matches_noise(calib):
    sim, proj, truth = calib
    bl = read_csv(truth / "blunders.csv", ["image_id", "point_id", "dx", "dy"])
    res = reprojection_residuals(proj, truth)
    obs = load_project(proj).observations
    is_bl = np.isin(
        np.char.add(np.asarray(obs.image_ids), np.asarray(obs.point_ids)),
        np.char.add(np.asarray(bl.rows["image_id"]), np.asarray(bl.rows["point_id"])),
    )
    clean = res[~is_bl]
    n = clean.size
    rms = np.sqrt(np.mean(clean**2))
    # RMS of n N(0, s^2) values has relative standard deviation 1/sqrt(2n): allow 4 of them
    assert abs(rms / 0.5 - 1) < 4 / np.sqrt(2 * n), rms
    # the blunders are exactly the recorded offsets on top of the noise
    offsets = np.column_stack([bl.number("dx"), bl.number("dy")])
    assert len(offsets) == round(0.01 * len(obs))
    mag = np.linalg.norm(offsets, axis=1)
    assert mag.min() >= 3 and mag.max() <= 20
    assert np.sqrt(np.mean((res[is_bl] - 0) ** 2)) > 3


def test_measurements_are_visible_and_inside(calib):
    sim, proj, truth = calib
    p = load_project(proj)
    cams = read_cameras(truth / "cameras.json")
    size = np.array([cams["cam1"].width, cams["cam1"].height])
    assert ((p.observations.xy >= 0) & (p.observations.xy <= size)).all()
    per_image = np.unique(p.observations.image_ids, return_counts=True)[1]
    assert np.median(per_image) >= 15  # a calibration image sees many targets
    # every camera, the up-looking one included, has measurements
    cam_of = dict(zip(p.images.ids, p.images.camera_ids, strict=True))
    assert {cam_of[i] for i in p.observations.image_ids} == {f"cam{k}" for k in range(1, 7)}


def test_blunders_stay_inside_their_images():
    # seed 2 put a 3–20 px blunder of a target near the border off the image (its project was then refused)
    sim = run_simulation(SimOptions(scenario="calibration", seed=2, blunder_fraction=0.01))
    obs, images, cams = sim.project.observations, sim.project.images, sim.project.cameras
    cam_of = dict(zip(images.ids, images.camera_ids, strict=True))
    size = np.array([[cams[cam_of[i]].width, cams[cam_of[i]].height] for i in obs.image_ids], dtype=float)
    bl = np.any(sim.blunder != 0, axis=1)
    assert bl.sum() == round(0.01 * len(bl))
    assert ((obs.xy >= 0) & (obs.xy <= size)).all()
    assert np.linalg.norm(sim.blunder[bl], axis=1).min() >= 3.0


def test_field_shipped_matches_generator_and_spec():
    shipped, gen = calibration_field(), make_calibration_field()
    assert shipped.listed.ids == gen.listed.ids
    np.testing.assert_allclose(shipped.listed.xyz, gen.listed.xyz, atol=1e-9)
    np.testing.assert_allclose(shipped.scene.xyz, gen.scene.xyz, atol=1e-9)
    roles = np.array(shipped.listed.role)
    assert (roles == "control").sum() >= 100 and (roles == "check").sum() >= 20
    ext = shipped.scene.xyz.max(0) - shipped.scene.xyz.min(0)
    assert ext[0] == pytest.approx(40, abs=1.5) and ext[1] == pytest.approx(30, abs=1.5)
    # listed coordinates differ from the truth by the stated 2 cm survey noise (chi-square, 3 dof/point)
    z = (shipped.listed.xyz - shipped.scene.xyz) / shipped.listed.sigma
    n = z.size
    assert abs(np.mean(z**2) - 1) < 4 * np.sqrt(2 / n)


def test_same_seed_same_files(tmp_path):
    # a short open-sky survey: raw IMU/GNSS, the navigation filter and the measurements, all seeded
    kw = dict(indoor_minutes=0.0, exposure_interval_s=4.0)
    a = run_simulation(SimOptions("survey", seed=11, **kw))
    b = run_simulation(SimOptions("survey", seed=11, **kw))
    c = run_simulation(SimOptions("survey", seed=12, **kw))
    write_simulation(a, tmp_path / "a")
    write_simulation(b, tmp_path / "b")
    for name in ("observations.csv", "trajectory.csv", "cameras.json", "images.csv", "imu.csv", "gnss.pos",
                 "nav.toml", "trajectory_cov.npz"):
        assert (tmp_path / "a/project" / name).read_bytes() == (tmp_path / "b/project" / name).read_bytes()
    assert not np.array_equal(a.project.observations.xy[:10], c.project.observations.xy[:10])


def test_rig_geometry_and_directions():
    rig = ladybug_rig()
    fwd = {c: p.R @ [0, 0, 1] for c, p in rig.body_from_cam.items()}
    # cam1 looks forward, cam2 72 deg to the right, cam6 up (body -z), all within the mounting tilt
    assert np.degrees(np.arccos(fwd["cam1"] @ [1, 0, 0])) < 2.5
    az2 = np.degrees(np.arctan2(fwd["cam2"][1], fwd["cam2"][0]))
    assert az2 == pytest.approx(72, abs=2.5)
    assert fwd["cam6"] @ [0, 0, -1] > np.cos(np.radians(2.5))
    for c in ("cam1", "cam2", "cam3", "cam4", "cam5"):
        assert abs(fwd[c][2]) < np.sin(np.radians(2.5))  # horizontal
        assert rig.body_from_cam[c].t[2] == pytest.approx(-0.95, abs=0.01)  # 0.95 m above the IMU
        assert np.linalg.det(rig.body_from_cam[c].R) == pytest.approx(1.0)
    # heading 90 deg (east): cam1 looks east in the mapping frame; the up camera sees the sky
    m = calibration_mission()
    t = m.exposure_times[1]  # second heading of the first station: 90 deg
    Rwb = m.trajectory.world_from_body(t)
    wfc1 = Rigid3(Rwb, m.trajectory.position(t)) * rig.body_from_cam["cam1"]
    assert (wfc1.R @ [0, 0, 1])[0] > 0.99
    wfc6 = Rigid3(Rwb, m.trajectory.position(t)) * rig.body_from_cam["cam6"]
    assert (wfc6.R @ [0, 0, 1])[2] > 0.99


def test_trajectory_is_smooth_and_consistent():
    m = survey_mission(indoor_minutes=2.0)
    tr = m.trajectory
    t = np.arange(tr.t_start + 1, tr.t_end - 1, 0.01)
    v, a = tr.velocity(t), tr.acceleration(t)
    dv = np.diff(tr.position(t), axis=0) / 0.01
    np.testing.assert_allclose(dv, (v[1:] + v[:-1]) / 2, atol=2e-4)
    assert np.abs(np.diff(v, axis=0)).max() < 0.01 * 5  # no velocity jumps at 100 Hz
    assert np.linalg.norm(v[:, :2], axis=1).max() < 1.2  # a cart at walking speed
    assert np.abs(a).max() < 3.0
    from mmsba.geometry.rotations import log_so3

    R = tr.world_from_body(t)
    w_num = log_so3(np.swapaxes(R[:-1], -1, -2) @ R[1:]) / 0.01
    w = tr.angular_rate_body(t)
    np.testing.assert_allclose(w_num, (w[1:] + w[:-1]) / 2, atol=2e-3)


def test_survey_route_and_outage():
    m = survey_mission()
    ((t0, t1),) = m.outages
    assert t1 - t0 == pytest.approx(600.0, abs=1.0)
    p_in = m.trajectory.position(np.linspace(t0 + 30, t1 - 30, 200))
    assert (p_in[:, 0] > -1).all()  # inside the building (east of the door)
    p_start, p_end = m.trajectory.position([m.trajectory.t_start, m.trajectory.t_end])
    np.testing.assert_allclose(p_start, p_end, atol=0.05)  # back to the start point
    assert m.trajectory.t_start < t0 - 100 and t1 + 100 < m.trajectory.t_end
    roles = np.array(m.scene.role)
    assert (roles == "control").sum() >= 40 and (roles == "check").sum() >= 20


def test_survey_corner_control_layout():
    g, c = survey_mission(seed=3), survey_mission(seed=3, control_layout="indoor-corners")
    roles = np.array(c.scene.role)
    ctrl = c.scene.xyz[roles == "control"]
    assert len(ctrl) == 4
    # one near each outer corner of the 60 m x 40 m indoor loop (corridor half-width 6 m), on a wall
    corners = np.array([[-6.0, -6.0], [66.0, -6.0], [66.0, 46.0], [-6.0, 46.0]])
    d = np.linalg.norm(ctrl[:, None, :2] - corners[None], axis=2)
    assert sorted(d.argmin(axis=1)) == [0, 1, 2, 3] and d.min(axis=1).max() < 2.5, d
    assert ((ctrl[:, 2] > 1.0) & (ctrl[:, 2] < 3.0)).all()
    gr = np.array(g.scene.role)
    np.testing.assert_array_equal(c.scene.xyz[roles == "check"], g.scene.xyz[gr == "check"])  # same checks
    with pytest.raises(ValueError, match="control_layout"):
        survey_mission(control_layout="corner")


def test_survey_object_distances_are_about_seven_metres():
    sim = run_simulation(SimOptions("survey", seed=2, indoor_minutes=0.0))
    obs = sim.project.observations
    centers = {i: p.t for i, p in zip(sim.project.images.ids, sim.true_world_from_cam, strict=True)}
    idx = sim.truth_points.index()
    d = np.array(
        [
            np.linalg.norm(sim.truth_points.xyz[idx[p]] - centers[i])
            for i, p in zip(obs.image_ids, obs.point_ids, strict=True)
        ]
    )
    assert 5 < np.median(d) < 10, np.median(d)
    assert sim.mission.outages == []


def test_pos_error_sigmas_are_honest():
    """Errors divided by the stated sigmas are N(0, 1): checked on samples far apart in time
    (several correlation lengths) over several seeds, in open sky and inside an outage."""
    m = survey_mission(indoor_minutes=10.0)
    ((o0, o1),) = m.outages
    model = PosErrorModel()
    t_open = np.concatenate(
        [
            np.arange(m.trajectory.t_start, o0, 4 * model.tau_att),
            np.arange(o1 + 5, m.trajectory.t_end, 4 * model.tau_att),
        ]
    )
    t_mid = (o0 + o1) / 2
    times = np.sort(np.append(t_open, t_mid))
    mid = np.searchsorted(times, t_mid)
    z_open, z_mid = [], []
    for seed in range(40):
        tab, _, err = pos_trajectory(m.trajectory, ORIGIN, outages=m.outages, seed=seed, times=times)
        z = err / np.hstack([tab.sigma_enu, tab.sigma_rpy])
        z_open.append(np.delete(z, mid, axis=0))
        z_mid.append(z[mid])
    z_open, z_mid = np.vstack(z_open), np.vstack(z_mid)
    for z in (z_open, z_mid):
        n = len(z)
        # mean of z^2 has standard deviation sqrt(2/n) for independent samples
        assert np.all(np.abs(np.mean(z**2, axis=0) - 1) < 4 * np.sqrt(2 / n)), np.mean(z**2, axis=0)
    # the outage error is metres at its middle, and the stated sigma says so
    assert 3.0 < tab.sigma_enu[mid, 0] < 7.0


def test_pos_trajectory_file_has_sigmas(calib):
    sim, proj, truth = calib
    tr = read_trajectory(proj / "trajectory.csv")
    assert tr.sigma_enu is not None and np.all(tr.sigma_enu > 0)
    true = read_trajectory(truth / "trajectory.csv")
    np.testing.assert_array_equal(tr.time, true.time)
    cp = read_control_points(truth / "control_points.csv")
    assert len(cp) == len(sim.project.control_points)
