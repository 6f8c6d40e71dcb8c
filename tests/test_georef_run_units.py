"""`mmsba dg`'s run folder on a tiny simulated survey (a 20 m street, POS from the error model, under a
second to simulate): every file's columns against the in-memory result and independent recomputations,
the summary's counts and settings, the pass / range / ground options and the refusals. Fast enough for
the mutation run (benchmarks/mutation.py)."""

import csv
import json

import numpy as np
import pytest

from mmsba.geometry.frames import ProjectedCRS
from mmsba.georef.intersect import IntersectOptions
from mmsba.georef.run import DGOptions, georeference, run_dg
from mmsba.georef.stand_in import stand_in_calibration
from mmsba.io.calibration import CameraCalibration, SystemCalibration, write_calibration
from mmsba.io.errors import InputError
from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    sim = run_simulation(SimOptions("survey", 0, indoor_minutes=0.0, pos_source="error-model",
                                    exact_cameras=True, mission_options={"street_length": 20.0}))
    root = tmp_path_factory.mktemp("tiny")
    project_dir, _ = write_simulation(sim, root / "sim")
    truth = SystemCalibration({c: CameraCalibration(p) for c, p in sim.rig.body_from_cam.items()}, "truth")
    cal = stand_in_calibration(truth, 0.003, 0.01, seed=2)
    cal_path = root / "calibration.json"
    write_calibration(cal_path, cal)
    return sim, project_dir, cal, cal_path, root


class CsvBack:
    """A CSV file's columns as read back (strings; numbers with empty cells as NaN)."""

    def __init__(self, path, *required):
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        self.cols = {k: [r[k] for r in rows] for k in (rows[0] if rows else [])}
        assert all(c in self.cols for c in required), (path, required, list(self.cols))

    def strings(self, c):
        return self.cols[c]

    def number(self, c):
        return np.array([float(v) if v not in ("", "nan", "NaN") else np.nan for v in self.cols[c]])


def test_run_folder_files_match_the_result(tiny):
    sim, project_dir, cal, cal_path, root = tiny
    out = root / "dg"
    res = run_dg(project_dir, cal_path, out)
    pts = res.points
    files = sorted(p.name for p in out.iterdir())
    for f in ("points.csv", "rays.csv", "checkpoints.csv", "table3.csv", "table3.md", "dg.json", "trajectory.csv",
              "images.csv", "run.json"):
        assert f in files
    p = CsvBack(out / "points.csv", "point_id", "role", "method", "n_rays", "E", "N", "U")
    assert p.strings("point_id") == pts.point_ids
    role = dict(zip(sim.project.control_points.ids, sim.project.control_points.role, strict=True))
    assert p.strings("role") == [role.get(q, "poi") for q in pts.point_ids]
    ok = np.isfinite(pts.xyz).all(1)
    assert ok.sum() >= 5
    for k, c in enumerate("ENU"):
        np.testing.assert_allclose(p.number(c)[ok], pts.xyz[ok, k], rtol=1e-9)
        np.testing.assert_allclose(p.number(f"sigma_{c}")[ok], pts.sigma[ok, k], rtol=1e-6)
        np.testing.assert_allclose(p.number(f"sigma_{c}_image")[ok], np.sqrt(pts.cov_image[ok, k, k]), rtol=1e-6)
    for a, b in ("EE", "EN", "EU", "NN", "NU", "UU"):
        i, j = "ENU".index(a), "ENU".index(b)
        np.testing.assert_allclose(p.number(f"cov_{a}{b}")[ok], pts.cov[ok, i, j], rtol=1e-6, atol=1e-15)
    np.testing.assert_array_equal(p.number("n_rays"), pts.n_rays)
    np.testing.assert_allclose(p.number("object_distance_m")[ok], pts.object_distance[ok], rtol=1e-9)
    np.testing.assert_allclose(p.number("min_range_m")[ok], pts.min_range[ok], rtol=1e-9)
    np.testing.assert_allclose(p.number("intersection_angle_deg")[ok], pts.angle_deg[ok], rtol=1e-9)
    np.testing.assert_allclose(p.number("chi2")[ok], pts.chi2[ok], rtol=1e-6)
    np.testing.assert_allclose(p.number("chi2_dof")[ok], pts.dof[ok])
    np.testing.assert_allclose(p.number("chi2_limit")[ok], pts.chi2_limit[ok], rtol=1e-9)
    assert p.strings("flag") == pts.flag
    # the projected CRS: coordinates by pyproj, sigmas through the map's (nearly conformal) Jacobian
    epsg = sim.project.field.crs_epsg
    assert epsg is not None
    crs = ProjectedCRS(epsg)
    xyh = crs.projected_from_enu(sim.project.field.frame, pts.xyz[ok])
    for k, c in enumerate(("easting", "northing", "height")):
        np.testing.assert_allclose(p.number(c)[ok], xyh[:, k], rtol=1e-12, atol=1e-6)
    h2 = p.number("sigma_easting")[ok] ** 2 + p.number("sigma_northing")[ok] ** 2
    np.testing.assert_allclose(h2, pts.sigma[ok, 0] ** 2 + pts.sigma[ok, 1] ** 2, rtol=3e-3)
    assert not np.allclose(p.number("sigma_easting")[ok], p.number("sigma_northing")[ok])
    np.testing.assert_allclose(p.number("sigma_height")[ok], pts.sigma[ok, 2], rtol=1e-6)
    # rays
    r = CsvBack(out / "rays.csv", "image_id", "point_id", "camera_id", "time", "s_m", "range_m", "residual_x_px",
             "residual_y_px")
    obs = res.project.observations
    assert r.strings("image_id") == [obs.image_ids[i] for i in pts.ray_obs]
    assert r.strings("point_id") == [obs.point_ids[i] for i in pts.ray_obs]
    assert r.strings("camera_id") == [res.poses.camera_ids[i] for i in pts.ray_image]
    img_t = dict(zip(sim.project.images.ids, sim.project.images.time, strict=True))
    np.testing.assert_allclose(r.number("time"), [img_t[i] for i in r.strings("image_id")], atol=1e-6)
    fin = np.isfinite(pts.ray_s)
    np.testing.assert_allclose(r.number("s_m")[fin], pts.ray_s[fin], rtol=1e-9)
    np.testing.assert_allclose(r.number("range_m")[fin], pts.ray_range[fin], rtol=1e-9)
    np.testing.assert_allclose(r.number("residual_x_px")[fin], pts.ray_residual[fin, 0], atol=1e-9)
    np.testing.assert_allclose(r.number("residual_y_px")[fin], pts.ray_residual[fin, 1], atol=1e-9)
    # check points against the simulator's truth
    c = CsvBack(out / "checkpoints.csv", "point_id", "dE", "dN", "dH", "d2D", "d3D", "nees", "sigma_3d_with_survey")
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    idx = pts.index()
    ids = c.strings("point_id")
    assert ids and all(role[q] == "check" for q in ids)
    d = np.array([pts.xyz[idx[q]] - truth[q] for q in ids])
    surveyed = dict(zip(sim.project.control_points.ids, sim.project.control_points.xyz, strict=True))
    d_surv = np.array([pts.xyz[idx[q]] - surveyed[q] for q in ids])
    np.testing.assert_allclose(np.column_stack([c.number("dE"), c.number("dN"), c.number("dH")]), d_surv, atol=1e-9)
    assert not np.allclose(d, d_surv)  # against the surveyed coordinates (as a user has them), not the truth
    np.testing.assert_allclose(c.number("d2D"), np.hypot(d_surv[:, 0], d_surv[:, 1]), atol=1e-9)
    np.testing.assert_allclose(c.number("d3D"), np.linalg.norm(d_surv, axis=1), atol=1e-9)
    assert np.all(c.number("sigma_3d_with_survey") > np.sqrt(np.trace(pts.cov[[idx[q] for q in ids]], axis1=1,
                                                                      axis2=2)))
    # trajectory every 0.5 s, the projection centres of the images used
    t = CsvBack(out / "trajectory.csv", "time", "E", "N", "U")
    assert np.allclose(np.diff(t.number("time")), 0.5)
    im = CsvBack(out / "images.csv", "image_id", "camera_id", "time", "E", "N", "U")
    assert im.strings("image_id") == res.poses.image_ids
    np.testing.assert_allclose(im.number("E"), res.poses.center[:, 0], rtol=1e-12)
    # the summary
    s = json.loads((out / "dg.json").read_text())
    n = s["counts"]
    assert n["images"] == len(res.poses) and n["exposures"] == len(res.poses.exposure_time)
    assert n["measurements"] == len(obs) and n["points"] == len(pts.point_ids)
    assert n["intersected"] == int(ok.sum()) and n["single_ray"] == int(np.sum(pts.n_rays == 1))
    assert n["flagged"] == sum(bool(f) for f in pts.flag) and n["check_points"] == len(ids) and n["ground"] == 0
    assert s["calibration"] == str(cal_path) and s["cameras"] == "project cameras.json"
    assert s["calibration_method"] == "stand-in" and s["trajectory"] == "project trajectory"
    assert s["options"]["tau_pos_s"] == 30.0 and s["options"]["check_roles"] == ["check"]
    tc = s["trajectory_correlation"]
    assert tc["source"] == "gauss-markov" and tc["chain"] is None and tc["tau_att_s"] == 60.0
    assert s["error_model"]["trajectory_sigmas"] is True
    assert s["error_model"]["calibration_covariances"] == sorted(cal.cameras)
    assert s["frame"]["crs_epsg"] == epsg and s["frame"]["crs_name"] == crs.name
    assert s["frame"]["origin_lat_lon_h"][0] == sim.project.field.frame.lat0_deg
    assert len(s["ply_origin_enu_m"]) == 3
    sig = s["calibration_sigma"][sorted(cal.cameras)[0]]
    assert sig["lever_arm_m"] == pytest.approx([0.003] * 3) and sig["boresight_deg"] == pytest.approx([0.01] * 3)
    pred = s["predicted_rms_3d_m"]
    sd = np.array([pts.sigma[idx[q]] for q in ids if not pts.flag[idx[q]]])
    assert pred == pytest.approx(np.sqrt(np.mean(np.sum(sd**2, axis=1))), rel=1e-6)
    assert s["predicted_rms_3d_with_survey_m"] > pred
    assert s["object_distance_m"]["median"] == pytest.approx(np.median([pts.object_distance[idx[q]] for q in ids]))
    assert n["check_points_flagged"] == sum(bool(pts.flag[idx[q]]) for q in ids)
    assert s["trajectory_correlation"]["exposure_time_sigma_s"] == sim.project.exposure_time_sigma_s
    assert s["error_model"]["image_sigma_px_median"] == pytest.approx(float(np.median(res.project.sigma_px())))
    assert s["options"]["ground_sigma_m"] == 0.0 and s["options"]["ground_height_m"] is None
    assert s["project"] == str(res.project.folder)
    cp = CsvBack(out / "checkpoints.csv", "n_rays", "sigma_E", "sigma_N", "sigma_U", "object_distance_m", "flag")
    np.testing.assert_array_equal(cp.number("n_rays"), [pts.n_rays[idx[q]] for q in ids])
    for k, a in enumerate("ENU"):
        np.testing.assert_allclose(cp.number(f"sigma_{a}"), [pts.sigma[idx[q], k] for q in ids], rtol=1e-6)
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "dg" and run["options"]["calibration"] == str(cal_path)
    assert run["options"]["cameras"] is None and run["options"]["trajectory"] is None
    # another trajectory file for the same project (e.g. the feedback's): used, and named
    from mmsba.io.trajectory import write_trajectory

    alt = root / "alt_trajectory.csv"
    tab = sim.project.trajectory
    shifted = type(tab)(tab.time, tab.lat_deg + 1e-6, tab.lon_deg, tab.h, tab.rpy, tab.sigma_enu, tab.sigma_rpy)
    write_trajectory(alt, shifted)
    r2 = run_dg(project_dir, cal_path, root / "dg_alt", trajectory_path=alt)
    assert r2.summary["trajectory"] == str(alt)
    assert json.loads((root / "dg_alt" / "run.json").read_text())["options"]["trajectory"] == str(alt)
    dn = r2.points.xyz[ok, 1] - pts.xyz[ok, 1]
    np.testing.assert_allclose(dn, np.median(dn), atol=2e-3)
    assert 0.09 < np.median(dn) < 0.13  # 1e-6 degree of latitude: 0.11 m north


def test_options_passes_ranges_and_ground(tiny):
    sim, project_dir, cal, cal_path, root = tiny
    from dataclasses import replace

    from mmsba.io.project import load_project

    project = load_project(project_dir)
    base = georeference(project, cal)
    assert base.summary["calibration"] == "(in memory)" and base.summary["rays_in_other_passes"] == {}
    mem = georeference(project, SystemCalibration({c: CameraCalibration(k.body_from_cam) for c, k in
                                                   cal.cameras.items()}, "no sigmas"), dict(project.cameras))
    assert mem.summary["cameras"] == "(in memory)"
    assert all(v is None for v in mem.summary["calibration_sigma"].values())
    assert mem.summary["error_model"]["calibration_covariances"] == []
    far = georeference(project, cal, options=DGOptions(IntersectOptions(), max_range_m=4.0))
    dropped = far.summary["rays_in_other_passes"]
    assert dropped and sum(dropped.values()) == len(base.project.observations) - len(far.project.observations)
    idx = far.points.index()
    for q in dropped:
        k = idx[q]
        rows = far.points.ray_range[far.points.ray_point == k]
        assert len(rows) >= 2 and (np.all(rows <= 4.0) or len(rows) == 2)
    # a pass split at 1 s keeps each point's longest run of exposures
    passes = georeference(project, cal, options=DGOptions(IntersectOptions(), pass_gap_s=1.0))
    assert passes.summary["options"]["pass_gap_s"] == 1.0
    assert sum(passes.summary["rays_in_other_passes"].values()) == len(base.project.observations) - len(
        passes.project.observations)
    # single rays on a ground surface: one point left with one measurement, the surface at its height
    obs = project.observations
    q = obs.point_ids[0]
    rows = [i for i, x in enumerate(obs.point_ids) if x == q]
    keep = np.ones(len(obs), bool)
    keep[rows[1:]] = False
    one = replace(project, observations=obs.subset(keep))
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))[q]
    opt = DGOptions(IntersectOptions(), ground_height_m=float(truth[2]), ground_sigma_m=0.02)
    g = georeference(one, cal, options=opt)
    assert g.summary["counts"]["ground"] == 1 and g.summary["counts"]["single_ray"] == 1
    k = g.points.index()[q]
    assert g.points.method[k] == f"ground U = {truth[2]:g} m" and g.points.flag[k] == ""
    assert g.points.xyz[k, 2] == pytest.approx(truth[2])
    e = g.points.xyz[k] - truth
    assert e @ np.linalg.pinv(g.points.cov[k]) @ e < 20.0
    assert g.points.cov[k, 2, 2] == pytest.approx(0.02**2, rel=0.2)
    o = int(np.flatnonzero(g.points.ray_point == k)[0])
    assert g.points.ray_residual[o].tolist() == [0.0, 0.0] and g.points.object_distance[k] == g.points.min_range[k]
    assert g.points.ray_range[o] == pytest.approx(np.linalg.norm(g.points.xyz[k] - g.poses.center[
        g.points.ray_image[o]]))
    plain = georeference(one, cal)
    assert plain.points.flag[k] == "single ray" and plain.summary["counts"]["ground"] == 0
    # no propagation of trajectory and calibration errors: image-only covariances
    img = georeference(project, cal, options=DGOptions(IntersectOptions(False, False)))
    ok = np.isfinite(img.points.xyz).all(1)
    np.testing.assert_allclose(img.points.cov[ok], img.points.cov_image[ok])
    assert np.all(np.trace(base.points.cov[ok], axis1=1, axis2=2) > np.trace(img.points.cov[ok], axis1=1, axis2=2))


def test_refusals_name_the_file_and_camera(tiny):
    sim, project_dir, cal, cal_path, root = tiny
    from dataclasses import replace

    from mmsba.io.project import load_project

    project = load_project(project_dir)
    some = sorted(cal.cameras)
    partial = SystemCalibration({c: cal.cameras[c] for c in some[:2]}, "partial")
    used = sorted({project.images.camera_ids[project.images.index()[i]] for i in project.observations.image_ids})
    missing = [c for c in used if c not in some[:2]]
    with pytest.raises(InputError, match=f"no lever arm/boresight for camera.s. {missing[0]} "):
        georeference(project, partial)
    with pytest.raises(InputError, match=f"the file calibrates {some[0]}, {some[1]}: calibrate every camera"):
        georeference(project, partial)
    cams = {c: m for c, m in project.cameras.items() if c != used[0]}
    with pytest.raises(InputError, match=f"no intrinsics for camera.s. {used[0]} of images.csv"):
        georeference(project, cal, cams)
    with pytest.raises(InputError, match="the project names no trajectory file"):
        georeference(replace(project, trajectory=None), cal)
