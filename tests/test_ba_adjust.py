"""Weighted adjustment on seeded synthetic calibration scenes: consistency of σ0 and covariances."""

from __future__ import annotations

import numpy as np
import pyceres
import pytest

from mmsba.adjust.tangent import quat_left_plus
from mmsba.ba.adjust import (
    AdjustOptions,
    IntrinsicsGroups,
    adjust,
    block_stats,
    eop_jacobian,
    eop_of_pose_params,
)
from mmsba.ba.resection import resect_images, start_points
from mmsba.ba.synthetic import make_scene
from mmsba.geometry.rigid import eop_from_world_from_cam


def _run(seed: int, **kw):
    sc = make_scene(seed=seed, **kw)
    rep = resect_images(sc.data)
    assert not rep.failed
    pts, missing = start_points(sc.data, rep.cam_from_world)
    assert not missing
    res, ba = adjust(sc.data, rep.cam_from_world, pts)
    return sc, res, ba


def _true_eop(sc, iid):
    c, opk = eop_from_world_from_cam(sc.true_cam_from_world[iid].inverse())
    return np.r_[c, opk]


def test_sigma0_and_camera_within_stated_sigmas():
    sc, res, _ = _run(seed=1)
    # σ0² ~ χ²_f / f: 5 standard deviations of sqrt(2/f).
    assert abs(res.sigma0**2 - 1.0) < 5 * np.sqrt(2.0 / res.redundancy_total)
    assert abs(res.sigma0 - 1.0) < 0.1
    cam = res.cameras[1].params
    s = res.camera_sigma(1)
    free = s > 0
    assert free.sum() == 9  # fx fy cx cy k1 k2 p1 p2 k3; k4..k6 held
    z = (cam[free] - sc.true_camera.params[free]) / s[free]
    assert np.all(np.abs(z) < 3.0), z
    np.testing.assert_array_equal(cam[9:], 0.0)
    corr = res.camera_correlation(1)
    np.testing.assert_allclose(np.diag(corr), 1.0)


def test_redundancy_numbers_sum_to_degrees_of_freedom():
    _, res, ba = _run(seed=3, n_stations=4, n_points=120, n_control=25, n_check=5)
    stats = block_stats(ba, "points")
    assert np.isclose(np.sum(1.0 - stats.h), res.redundancy_total, rtol=1e-6)
    assert np.all((stats.h > -1e-9) & (stats.h < 1 + 1e-9))


def test_schur_covariance_matches_ceres_covariance():
    _, res, ba = _run(seed=4, n_stations=3, n_points=80, n_control=30, n_check=0)
    stats = block_stats(ba, "points")
    cov = pyceres.Covariance(pyceres.CovarianceOptions())
    iid = ba.image_ids[1]
    pose, cam = ba.pose_block(iid), ba.camera_block(1)
    pid = ba.point_ids[0]
    assert cov.compute([(pose, pose), (cam, cam), (ba.point_block(pid), ba.point_block(pid))], ba.problem)
    np.testing.assert_allclose(
        stats.cov("pose", iid),
        cov.get_covariance_block_tangent_space(pose, pose, ba.problem),
        rtol=1e-5,
        atol=1e-14,
    )
    np.testing.assert_allclose(
        stats.cov("camera", 1), cov.get_covariance_block_tangent_space(cam, cam, ba.problem), rtol=1e-5, atol=1e-14
    )
    pb = ba.point_block(pid)
    np.testing.assert_allclose(stats.cov("point", pid), cov.get_covariance_block(pb, pb), rtol=1e-5, atol=1e-14)


def test_pose_tangent_convention_matches_ceres_jacobian():
    """The plus operation used for EOP Jacobians is the one of pycolmap's pose manifold."""

    _, res, ba = _run(seed=5, n_stations=3, n_points=60, n_control=30, n_check=0)
    iid = ba.image_ids[0]
    pose = ba.pose_block(iid)
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks([pose])
    eo.set_residual_blocks(ba.obs_blocks)
    r, c, v = ba.problem.evaluate_jacobian(eo).to_tuple()
    J = np.zeros((2 * len(ba.obs_blocks), 6))
    np.add.at(J, (np.asarray(r), np.asarray(c)), np.asarray(v))
    p0 = np.array(pose)
    e0 = np.asarray(ba.problem.evaluate_residuals(ba.obs_blocks))
    h = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        pose[:4] = quat_left_plus(p0[:4], d)
        num = (np.asarray(ba.problem.evaluate_residuals(ba.obs_blocks)) - e0) / h
        pose[:] = p0
        assert np.abs(num - J[:, k]).max() < 1e-4 * np.abs(J[:, k]).max()
    Je = eop_jacobian(p0)
    np.testing.assert_allclose(Je[:3, 3:], -ba.cam_from_world(iid).R.T, atol=1e-6)
    np.testing.assert_allclose(eop_of_pose_params(p0), res.eop[iid])


@pytest.mark.slow
def test_eop_nees_monte_carlo():
    """Mean normalized squared EOP error per component over images and 8 noise realisations in [0.5, 2]."""
    nse = []
    for seed in range(10, 18):
        sc, res, _ = _run(seed=seed)
        for iid in res.eop:
            d = res.eop[iid] - _true_eop(sc, iid)
            d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi
            nse.append(d**2 / np.diag(res.eop_cov[iid]))
    m = np.mean(nse, axis=0)
    assert np.all((m > 0.5) & (m < 2.0)), m


def test_fixed_groups_stay_fixed():
    sc = make_scene(seed=6, n_stations=4, n_points=120, n_control=30, n_check=0, start_params=None)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    opts = AdjustOptions(intrinsics=IntrinsicsGroups(focal=True, principal_point=False, radial=True, decentering=False))
    res, _ = adjust(sc.data, rep.cam_from_world, pts, opts)
    start = sc.data.cameras[1].params
    np.testing.assert_array_equal(res.cameras[1].params[[2, 3, 6, 7, 9, 10, 11]], start[[2, 3, 6, 7, 9, 10, 11]])
    assert np.all(res.camera_sigma(1)[[0, 1, 4, 5, 8]] > 0)


def test_free_network_minimal_datum():
    sc = make_scene(seed=7, n_stations=4, n_points=150, n_control=30, n_check=0)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    opts = AdjustOptions(datum="free", intrinsics=IntrinsicsGroups.fixed())
    sc.data.cameras[1].params[:] = sc.true_camera.params
    res, ba = adjust(sc.data, rep.cam_from_world, pts, opts)
    assert abs(res.sigma0 - 1.0) < 5 * np.sqrt(2.0 / res.redundancy_total) + 0.05
    assert ba.fixed_image_ids and ba.datum_point is not None
    assert np.all(res.eop_cov[ba.image_ids[0]] == 0)


def test_inner_constraints_match_bordered_normal_equations():
    """Free network with inner constraints over the points: covariances equal the top-left block of
    the bordered normal matrix [[N, WE], [EᵀW, 0]]⁻¹ built densely from the datum-free Jacobian."""
    from mmsba.ba.adjust import build_problem
    from mmsba.geometry.rotations import skew

    sc = make_scene(seed=9, n_stations=3, n_points=50, n_control=0, n_check=0)
    sc.data.cameras[1].params[:] = sc.true_camera.params
    poses = dict(sc.true_cam_from_world)
    pts0 = {p: x + 0.01 for p, x in sc.true_points.items()}
    opts = AdjustOptions(datum="inner", intrinsics=IntrinsicsGroups.fixed())
    res, _ = adjust(sc.data, poses, pts0, opts)
    # The solution satisfies the linearised inner constraints w.r.t. the start values.
    pids = sorted(res.points)
    dX = np.array([res.points[p] - pts0[p] for p in pids])
    X0 = np.array([pts0[p] for p in pids])
    assert np.abs(dX.sum(axis=0)).max() < 1e-6
    assert np.abs(np.cross(X0, dX).sum(axis=0)).max() < 1e-5
    # Dense reference at the adjusted values, no datum at all.
    ba = build_problem(
        sc.data, res.cam_from_world, res.points, AdjustOptions(datum="none", intrinsics=IntrinsicsGroups.fixed())
    )
    pblocks = [ba.point_block(p) for p in ba.point_ids]
    cblocks = [ba.pose_block(i) for i in ba.image_ids]
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks(pblocks + cblocks)
    eo.set_residual_blocks(ba.obs_blocks)
    crs = ba.problem.evaluate_jacobian(eo)
    r, c, v = crs.to_tuple()
    J = np.zeros((crs.num_rows, crs.num_cols))
    np.add.at(J, (np.asarray(r), np.asarray(c)), np.asarray(v))
    n3 = 3 * len(pblocks)
    E = np.zeros((crs.num_cols, 7))
    for k, p in enumerate(ba.point_ids):
        X = res.points[p]
        E[3 * k : 3 * k + 3] = np.hstack([np.eye(3), -skew(X), X[:, None]])
    W = np.zeros(crs.num_cols)
    W[:n3] = 1.0
    N = J.T @ J
    Bord = np.block([[N, (W[:, None] * E)], [(W[:, None] * E).T, np.zeros((7, 7))]])
    Q = np.linalg.inv(Bord)[: crs.num_cols, : crs.num_cols] * res.sigma0**2
    k = 5
    np.testing.assert_allclose(
        res.point_cov[ba.point_ids[k]], Q[3 * k : 3 * k + 3, 3 * k : 3 * k + 3], rtol=1e-4, atol=1e-12
    )
    iid = ba.image_ids[0]  # the image held fixed by the minimal datum gets its inner-datum covariance
    sl = slice(n3, n3 + 6)
    Je = eop_jacobian(np.array(ba.pose_block(iid)))
    np.testing.assert_allclose(res.eop_cov[iid], Je @ Q[sl, sl] @ Je.T, rtol=1e-4, atol=1e-14)


def test_left_out_measurements_are_counted():
    """A tie point with a single ray and an image with two measurements are left out, not dropped silently."""
    from mmsba.ba.pipeline import run_field_ba
    from mmsba.ba.problem import Observations

    sc = make_scene(seed=12, n_stations=4, n_points=150, n_control=40, n_check=5)
    d = sc.data
    obs = d.observations
    tie = next(p.point_id for p in d.points if p.role == "tie")
    keep = (obs.point_id != tie) | (np.cumsum(obs.point_id == tie) == 1)  # one ray left of that tie point
    two = np.flatnonzero(obs.image_id == 2)[:2]
    keep &= (obs.image_id != 2) | np.isin(np.arange(len(obs)), two)
    d.observations = Observations(obs.image_id[keep], obs.point_id[keep], obs.xy[keep], obs.sigma[keep])
    start = {2: sc.true_cam_from_world[2]}  # a start value alone does not orient an image
    fb = run_field_ba(d, start_poses=start)
    c = fb.counts
    assert c["observations_accounted"] == c["observations"] and c["observations_other"] == 0
    assert c["observations_in_images_with_fewer_than_3"] + c["observations_in_unoriented_images"] >= 1
    assert c["observations_point_without_start"] + c["observations_single_ray"] >= 1
    assert tie in fb.points_without_start
    assert 2 not in fb.result.eop


@pytest.mark.parametrize("datum", ["control", "free"])
def test_pose_and_point_elimination_agree(datum):

    sc = make_scene(seed=3, n_stations=4, n_points=120, n_control=25, n_check=5)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    _, ba = adjust(sc.data, rep.cam_from_world, pts, AdjustOptions(datum=datum))
    a, b = block_stats(ba, "points"), block_stats(ba, "poses")
    np.testing.assert_allclose(a.h, b.h, atol=1e-10)
    assert a.n_unknowns == b.n_unknowns
    for kind, key in [
        ("pose", ba.image_ids[1]),
        ("camera", 1),
        ("point", ba.point_ids[0]),
        ("point", ba.datum_point[0] if ba.datum_point else ba.point_ids[1]),
    ]:
        ca, cb = a.cov(kind, key), b.cov(kind, key)
        np.testing.assert_allclose(ca, cb, rtol=1e-8, atol=1e-12 * np.abs(ca).max())
