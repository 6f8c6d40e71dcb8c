"""The fast statistics path of the field adjustment against the slow definitions it replaced.

- block_stats (vectorized hat diagonal, batched covariances of the eliminated blocks) against the dense
  J (JᵀJ)⁻¹ Jᵀ of the whitened Jacobian;
- the analytic EOP Jacobian against central differences through the pose manifold;
- data snooping with in-place removal, warm start and covariances once at the end against the old path
  (rebuild every round, covariances every round).
"""

from __future__ import annotations

import importlib

import numpy as np
import pyceres
import pytest

from mmsba.adjust.tangent import quat_left_plus
from mmsba.ba.adjust import (
    AdjustOptions,
    adjust,
    block_stats,
    eop_jacobian,
    eop_of_pose_params,
)
from mmsba.ba.resection import resect_images, start_points
from mmsba.ba.snooping import data_snooping
from mmsba.ba.synthetic import make_scene

snooping_module = importlib.import_module("mmsba.ba.snooping")


def _numerical_eop_jacobian(params: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """Central differences of eop_of_pose_params along the pose block's Ceres tangent (the old code)."""
    J = np.zeros((6, 6))
    for k in range(6):
        cols = []
        for sgn in (1.0, -1.0):
            d = np.zeros(6)
            d[k] = sgn * step
            p = params.copy()
            p[:4] = quat_left_plus(params[:4], d[:3])
            p[4:] = params[4:] + d[3:]
            cols.append(eop_of_pose_params(p))
        diff = cols[0] - cols[1]
        diff[3:] = (diff[3:] + np.pi) % (2 * np.pi) - np.pi
        J[:, k] = diff / (2 * step)
    return J


def test_analytic_eop_jacobian_matches_central_differences():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    for k in range(20):
        q = Rotation.random(random_state=k).as_quat()
        p = np.r_[q * rng.uniform(0.5, 2.0), rng.normal(scale=20.0, size=3)]  # unnormalised quaternions too
        Ja, Jn = eop_jacobian(p), _numerical_eop_jacobian(p)
        assert np.abs(Ja - Jn).max() < 1e-6 * max(1.0, np.abs(Jn).max()), (k, Ja - Jn)


def _dense_jacobian(problem: pyceres.Problem, blocks: list, residual_blocks: list) -> np.ndarray:
    """The whitened Jacobian of ``residual_blocks`` over ``blocks`` (tangent columns), dense."""
    eo = pyceres.EvaluateOptions()
    eo.set_parameter_blocks(blocks)
    eo.set_residual_blocks(residual_blocks)
    crs = problem.evaluate_jacobian(eo)
    r, c, v = crs.to_tuple()
    J = np.zeros((crs.num_rows, crs.num_cols))
    np.add.at(J, (np.asarray(r), np.asarray(c)), np.asarray(v))
    return J


@pytest.fixture(scope="module")
def small_problem():
    sc = make_scene(seed=3, n_stations=4, n_points=120, n_control=25, n_check=5)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    _, ba = adjust(sc.data, rep.cam_from_world, pts)
    return ba


@pytest.mark.parametrize("eliminate", ["points", "poses"])
def test_block_stats_equal_dense_normal_equations(small_problem, eliminate):
    ba = small_problem
    st = block_stats(ba, eliminate)
    keys = [("point", p) for p in ba.point_ids] + [("pose", i) for i in ba.image_ids]
    keys += [("camera", c) for c in ba.camera_ids if ba.free_camera_idx[c]]
    blocks = [ba.point_block(k) if kind == "point" else ba.pose_block(k) if kind == "pose" else ba.camera_block(k)
              for kind, k in keys]
    J = _dense_jacobian(ba.problem, blocks, ba.residual_blocks())
    Q = np.linalg.inv(J.T @ J)
    h = np.einsum("ij,jk,ik->i", J, Q, J)
    np.testing.assert_allclose(st.h, h, atol=1e-9)
    off = 0
    for (kind, key), b in zip(keys, blocks, strict=True):
        n = ba.problem.parameter_block_tangent_size(b)
        ref = Q[off : off + n, off : off + n]
        np.testing.assert_allclose(st.cov(kind, key), ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
        off += n


#: both paths converged far below the tolerances compared (the defaults stop at 1e-6 relative cost change)
TIGHT = AdjustOptions(tolerance=1e-13)


def _old_path_snooping(monkeypatch, data, poses, pts):
    """data_snooping as before: a rebuild every round, covariances every round."""
    real_adjust = snooping_module.adjust
    monkeypatch.setattr(snooping_module, "remove_measurements", lambda *a, **k: False)
    monkeypatch.setattr(snooping_module, "add_covariances", lambda res, ba: res)
    monkeypatch.setattr(snooping_module, "adjust", lambda *a, covariances=True, **k: real_adjust(*a, **k))
    return data_snooping(data, poses, pts, TIGHT)


def test_snooping_fast_path_equals_rebuild_path(monkeypatch):
    sc = make_scene(seed=2, n_stations=5, n_points=200, n_control=30, n_check=5, blunder_fraction=0.01)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    calls = []
    real_remove = snooping_module.remove_measurements

    def counting_remove(*a, **k):
        calls.append(real_remove(*a, **k))
        return calls[-1]

    with monkeypatch.context() as m:
        m.setattr(snooping_module, "remove_measurements", counting_remove)
        new, _, sn_new = data_snooping(sc.data, rep.cam_from_world, pts, TIGHT)
    assert sn_new.rounds >= 2 and any(calls)  # the in-place path was taken
    with monkeypatch.context() as m:
        old, _, sn_old = _old_path_snooping(m, sc.data, rep.cam_from_world, pts)
    assert [(f.kind, f.round, f.obs_index, f.point_id) for f in sn_new.flagged] == [
        (f.kind, f.round, f.obs_index, f.point_id) for f in sn_old.flagged
    ]
    assert sn_new.rounds == sn_old.rounds
    assert abs(new.sigma0 - old.sigma0) < 1e-9
    np.testing.assert_array_equal(new.obs_index, old.obs_index)
    for iid in old.eop:
        s = np.sqrt(np.diag(old.eop_cov[iid]))
        assert np.all(np.abs(new.eop[iid] - old.eop[iid]) < 1e-3 * s)
        np.testing.assert_allclose(new.eop_cov[iid], old.eop_cov[iid], rtol=1e-5, atol=1e-6 * s.max() ** 2)
    for pid in old.points:
        s = np.sqrt(np.diag(old.point_cov[pid]))
        assert np.all(np.abs(new.points[pid] - old.points[pid]) <= 1e-3 * s + 1e-12)
        np.testing.assert_allclose(new.point_cov[pid], old.point_cov[pid], rtol=1e-5, atol=1e-6 * s.max() ** 2)
    for cid in old.camera_cov:
        ref = old.camera_cov[cid][1]
        np.testing.assert_allclose(new.camera_cov[cid][1], ref, rtol=1e-5, atol=1e-6 * np.abs(np.diag(ref)).max())
    np.testing.assert_allclose(new.w, old.w, atol=1e-6)


def test_removal_refused_where_a_rebuild_would_differ():
    """A tie point left with one ray, or an image with fewer than three measurements: rebuild instead."""
    from mmsba.ba.adjust import remove_measurements

    sc = make_scene(seed=5, n_stations=3, n_points=60, n_control=20, n_check=0)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    _, ba = adjust(sc.data, rep.cam_from_world, pts, AdjustOptions())
    obs = sc.data.observations
    ctrl = set(ba.control_ids)
    tie = next(p for p in ba.point_ids if p not in ctrl)
    rays = [int(k) for k in ba.obs_index if obs.point_id[k] == tie]
    n_blocks = ba.problem.num_residual_blocks()
    assert not remove_measurements(ba, sc.data, rays[: len(rays) - 1], [], "control")
    assert not remove_measurements(ba, sc.data, rays[:1], [], "free")
    assert ba.problem.num_residual_blocks() == n_blocks  # nothing changed
    assert remove_measurements(ba, sc.data, rays[:1], [], "control") == (len(rays) > 2)


@pytest.mark.parametrize("repeat", [1, 20])
def test_row_quadratic_forms_grouped_and_gathered(repeat):
    """diag(J Q Jᵀ): rows sharing their columns (grouped path, repeat 20) and all distinct (gathered path)."""
    import scipy.sparse as sp

    from mmsba.adjust.stats import _row_quadratic_forms

    rng = np.random.default_rng(7)
    n_pat, width, m = 40, 5, 60
    cols = np.array([np.sort(rng.choice(m, width, replace=False)) for _ in range(n_pat)])
    cols = np.repeat(cols, repeat, axis=0)
    rows = np.repeat(np.arange(len(cols)), width)
    J = sp.csr_matrix((rng.normal(size=cols.size), (rows, cols.ravel())), shape=(len(cols), m))
    G = rng.normal(size=(m, m))
    Q = G @ G.T
    ref = np.einsum("ij,jk,ik->i", J.toarray(), Q, J.toarray())
    np.testing.assert_allclose(_row_quadratic_forms(J, Q, chunk=64), ref, rtol=1e-12)


@pytest.mark.parametrize("eliminate", ["points", "poses"])
def test_downdated_hat_equals_statistics_without_the_rows(small_problem, eliminate):
    """Woodbury downdate of the hat diagonal (measurements and a control prior taken out) against a statistics
    step over the remaining residual blocks at the same linearisation."""
    from mmsba.adjust.stats import block_stats as core_block_stats
    from mmsba.adjust.stats import downdated_hat

    ba = small_problem
    full = core_block_stats(ba.problem, ba.stat_blocks(), ba.residual_blocks(), eliminate)
    rng = np.random.default_rng(4)
    n_obs, n_ctrl = len(ba.obs_blocks), len(ba.control_blocks)
    drop_obs = rng.choice(n_obs, 12, replace=False)
    drop_ctrl = [1]
    keep_obs = np.ones(n_obs, bool)
    keep_obs[drop_obs] = False
    keep_ctrl = np.ones(n_ctrl, bool)
    keep_ctrl[drop_ctrl] = False
    blocks = [b for b, k in zip(ba.obs_blocks, keep_obs, strict=True) if k]
    blocks += [b for b, k in zip(ba.control_blocks, keep_ctrl, strict=True) if k]
    ref = core_block_stats(ba.problem, ba.stat_blocks(), blocks, eliminate).h
    keep = np.r_[np.repeat(keep_obs, 2), np.repeat(keep_ctrl, 3)]
    h = downdated_hat(full, keep)
    assert np.abs(full.h[keep] - ref).max() > 1e-4  # the removal changes the hat diagonal measurably
    np.testing.assert_allclose(h, ref, atol=1e-10)


@pytest.mark.parametrize("eliminate", ["points", "poses"])
def test_joint_covariance_of_eliminated_blocks_equals_dense_inverse(small_problem, eliminate):
    """BlockStats.joint_eliminated (diagonal A⁻¹ plus Y Qkk Yᵀ between every pair) against the dense
    (JᵀJ)⁻¹ of the whitened Jacobian, cross blocks included."""
    from mmsba.adjust.stats import block_stats as core_block_stats

    ba = small_problem
    st = core_block_stats(ba.problem, ba.stat_blocks(), ba.residual_blocks(), eliminate)
    blocks = ba.stat_blocks()
    J = _dense_jacobian(ba.problem, [b for _, _, b in blocks], ba.residual_blocks())
    Q = np.linalg.inv(J.T @ J)
    sizes = [ba.problem.parameter_block_tangent_size(b) for _, _, b in blocks]
    start = np.concatenate([[0], np.cumsum(sizes)])
    kind = "point" if eliminate == "points" else "pose"
    picked = [i for i, (k, _, _) in enumerate(blocks) if k == kind][::3][:8]
    cols = np.concatenate([np.arange(start[i], start[i + 1]) for i in picked])
    ref = Q[np.ix_(cols, cols)]
    got = st.joint_eliminated([(blocks[i][0], blocks[i][1]) for i in picked])
    off = np.abs(ref - np.kron(np.eye(len(picked)), np.ones((sizes[picked[0]],) * 2)) * ref).max()
    assert off > 1e-3 * np.abs(ref).max()  # the cross blocks are not negligible here
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


def test_robust_start_hands_over_the_problem_a_rebuild_would_give(monkeypatch):
    """The least-squares problem built beside the robust solve, given the robust values and without the gross
    measurements, is the problem built afresh from that solution (same rows, same residuals)."""
    from mmsba.ba.adjust import build_problem
    from mmsba.ba.snooping import SnoopingReport, robust_start

    sc = make_scene(seed=4, n_stations=4, n_points=150, n_control=25, n_check=5, blunder_fraction=0.03)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    mask = np.ones(len(sc.data.observations), dtype=bool)
    report = SnoopingReport(0.001, 3.29, 0, obs_mask=mask)
    removed = []
    real_remove = snooping_module.remove_measurements

    def recording_remove(*a, **k):
        removed.append(real_remove(*a, **k))
        return removed[-1]

    monkeypatch.setattr(snooping_module, "remove_measurements", recording_remove)
    ls, cur, cfw, cpts = robust_start(sc.data, rep.cam_from_world, pts, AdjustOptions(), 0.001, mask, report)
    assert removed == [True]  # handed over by removal, not rebuilt
    assert (~mask).sum() >= 3  # gross measurements were removed
    ref = build_problem(cur, cfw, cpts, AdjustOptions(), obs_mask=mask)
    np.testing.assert_array_equal(ls.obs_index, ref.obs_index)
    assert ls.control_ids == ref.control_ids
    for count in ("num_residual_blocks", "num_residuals", "num_parameter_blocks", "num_parameters"):
        assert getattr(ls.problem, count)() == getattr(ref.problem, count)(), count
    e, e_ref = ls.whitened_residuals(), ref.whitened_residuals()
    assert np.abs(e - e_ref).max() < 1e-9 * max(1.0, np.abs(e_ref).max())
    # the same problem: one solve from there reaches the same cost
    from mmsba.ba.adjust import solve

    c, c_ref = solve(ls, AdjustOptions()).final_cost, solve(ref, AdjustOptions()).final_cost
    assert abs(c - c_ref) <= 1e-9 * c_ref


def test_resection_on_threads_equals_one_thread():
    sc = make_scene(seed=6, n_stations=4, n_points=100, n_control=25, n_check=0, blunder_fraction=0.02)
    one, two = resect_images(sc.data, threads=1), resect_images(sc.data, threads=2)
    assert one.failed == two.failed and one.inliers == two.inliers
    assert set(one.cam_from_world) == set(two.cam_from_world)
    for iid, T in one.cam_from_world.items():
        np.testing.assert_array_equal(T.R, two.cam_from_world[iid].R)
        np.testing.assert_array_equal(T.t, two.cam_from_world[iid].t)


def test_statistics_from_a_jacobian_taken_before_the_values_moved(small_problem):
    """deferred_block_stats evaluates the Jacobian at once: moving the values afterwards (as Ceres does while the
    rest is computed) does not change the statistics it returns."""
    from mmsba.ba.adjust import deferred_block_stats

    ba = small_problem
    ref = block_stats(ba)
    later = deferred_block_stats(ba)
    saved = {pid: np.array(ba.point_block(pid)) for pid in ba.point_ids}
    for pid in ba.point_ids:
        ba.point_block(pid)[:] += 0.5
    try:
        moved = later()
        assert np.abs(block_stats(ba).h - ref.h).max() > 1e-6  # the values did move the statistics
    finally:
        for pid, x in saved.items():
            ba.point_block(pid)[:] = x
    np.testing.assert_allclose(moved.h, ref.h, rtol=0, atol=1e-12)
    np.testing.assert_allclose(moved.Qkk, ref.Qkk, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("max_rounds", [1, 2])
def test_snooping_that_runs_out_of_rounds_still_ends_with_covariances_at_its_solution(max_rounds):
    """Out of rounds (possibly on a round whose statistics were approximate, or that took measurements back):
    the covariances come from a statistics step at the final solution."""
    from mmsba.ba.adjust import add_covariances, collect_result, solve

    sc = make_scene(seed=2, n_stations=5, n_points=200, n_control=30, n_check=5, blunder_fraction=0.01)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    res, ba, sn = data_snooping(sc.data, rep.cam_from_world, pts, TIGHT, max_rounds=max_rounds)
    assert sn.rounds == max_rounds and res.eop_cov
    summary = solve(ba, TIGHT, warm=True)  # already converged: the same solution
    ref = add_covariances(collect_result(ba, summary, sc.data, 0.0, "control", pts, covariances=False), ba)
    for iid in ref.eop_cov:
        np.testing.assert_allclose(res.eop_cov[iid], ref.eop_cov[iid], rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="at least one round"):
        data_snooping(sc.data, rep.cam_from_world, pts, TIGHT, max_rounds=0)
