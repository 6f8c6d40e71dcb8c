"""Blunder detection on a seeded scene with 1 % of the measurements turned into 3–20 px blunders."""

from __future__ import annotations

import numpy as np

from mmsba.ba.adjust import adjust
from mmsba.ba.checkpoints import evaluate_check_points
from mmsba.ba.resection import resect_images, start_points
from mmsba.ba.snooping import critical_value, data_snooping
from mmsba.ba.synthetic import make_scene
from mmsba.geometry.rigid import eop_from_world_from_cam


def test_critical_value():
    assert abs(critical_value(0.001) - 3.2905) < 1e-3


def test_blunders_flagged_and_eops_unaffected():
    sc = make_scene(seed=2, blunder_fraction=0.01)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    res, _, sn = data_snooping(sc.data, rep.cam_from_world, pts)
    chk = evaluate_check_points(sc.data, res)
    flagged = np.zeros(len(sc.data.observations), dtype=bool)
    flagged[[f.obs_index for f in sn.flagged if f.kind == "image"]] = True
    flagged[[j for j, _ in chk.flagged_obs]] = True
    big = sc.blunder_mask & (sc.blunder_size > 3.0)
    assert big.sum() > 50
    assert flagged[big].mean() >= 0.95
    assert flagged[~sc.blunder_mask].mean() <= 0.01
    assert abs(res.sigma0 - 1.0) < 0.1
    # EOPs as accurate as without blunders: compare normalised errors with a clean run on the same noise.
    clean_mask = ~sc.blunder_mask
    res0, _ = adjust(sc.data, rep.cam_from_world, pts, obs_mask=clean_mask)

    def nse(r):
        out = []
        for iid, T in sc.true_cam_from_world.items():
            c, opk = eop_from_world_from_cam(T.inverse())
            d = r.eop[iid] - np.r_[c, opk]
            out.append(d**2 / np.diag(r.eop_cov[iid]))
        return np.mean(out, axis=0)

    assert np.all(nse(res) < 1.5 * nse(res0) + 0.2), (nse(res), nse(res0))
    shift = [(res.eop[i] - res0.eop[i]) / np.sqrt(np.diag(res0.eop_cov[i])) for i in res0.eop]
    assert np.mean(np.square(shift)) < 0.1  # far below the EOPs' own noise (1)


def test_check_point_statistics():
    sc = make_scene(seed=8, n_stations=5)
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    res, _ = adjust(sc.data, rep.cam_from_world, pts)
    chk = evaluate_check_points(sc.data, res)
    assert len(chk.points) >= 10
    st = chk.statistics()
    assert set(st) == {"E", "N", "U", "2D", "3D"}
    # Differences are consistent with the intersection covariance plus the 2 mm survey noise.
    z2 = [p.diff @ np.linalg.solve(p.cov * res.sigma0**2 + np.eye(3) * 0.002**2, p.diff) for p in chk.points]
    assert np.mean(z2) < 3 * 2.0  # χ²₃ has mean 3; loose because EOP errors are shared


def test_control_point_blunder_is_demoted():
    sc = make_scene(seed=11, n_stations=5)
    pm = sc.data.point_map()
    obs_count = np.bincount(sc.data.observations.point_id)
    ctrl = [p for p in sc.data.points if p.role == "control"]
    bad = max(ctrl, key=lambda p: obs_count[p.point_id])
    pm[bad.point_id].xyz = pm[bad.point_id].xyz + np.array([0.0, 0.0, 0.03])  # 15 sigma in U
    rep = resect_images(sc.data)
    pts, _ = start_points(sc.data, rep.cam_from_world)
    res, _, sn = data_snooping(sc.data, rep.cam_from_world, pts)
    assert sn.demoted_control == [bad.point_id]
    f = [f for f in sn.flagged if f.kind == "control"][0]
    assert f.w > critical_value(0.001) and abs(f.residual[2]) > 0.01
    assert bad.point_id in res.points and bad.point_id not in res.control_ids  # kept as a tie point


def _snoop(data, robust):
    rep = resect_images(data)
    pts, _ = start_points(data, rep.cam_from_world)
    return data_snooping(data, rep.cam_from_world, pts, robust=robust)


def test_robust_start_removes_only_blunders_and_saves_rounds():
    sc = make_scene(seed=2, blunder_fraction=0.03)
    res, _, sn = _snoop(sc.data, robust=True)
    res0, _, sn0 = _snoop(sc.data, robust=False)
    gross = [f.obs_index for f in sn.flagged if f.round == 0]
    assert sn.robust_start and not sn0.robust_start
    # Bonferroni over 2 × (measurements) coordinates at α = 0.001; σ̂ from the median |e| (≈ 1 when σ is right)
    g_all = critical_value(0.001 / (2 * len(sc.data.observations)))  # check points' rays are not in it
    assert g_all - 0.2 < sn.gross_threshold <= g_all
    assert 0.8 < sn.robust_sigma < 1.1
    assert len(gross) > 0.5 * sc.blunder_mask.sum()
    assert sc.blunder_mask[gross].all()  # no good measurement among them (with plain least squares there would be)
    assert all(np.isnan(f.redundancy).all() and f.w > sn.gross_threshold for f in sn.flagged if f.round == 0)
    assert sn.rounds < sn0.rounds
    assert not sn.readmitted
    # A good measurement wrongly removed at the start is taken back at the least-squares solution; a blunder is not.
    from mmsba.ba.snooping import Flagged, SnoopingReport, readmit

    good = int(res.obs_index[np.argmin(np.abs(res.w).max(axis=1))])
    fake = SnoopingReport(0.001, critical_value(0.001), 0)
    fake.flagged = [Flagged("image", 0, good, 0, 0, 9.0, (9.0, 0.0), (np.nan, np.nan), (4.5, 0.0))] + [
        f for f in sn.flagged if f.round == 0]
    assert readmit(sc.data, res, fake, critical_value(0.001)) == [good]
    assert [f.obs_index for f in fake.readmitted] == [good] and len(fake.flagged) == len(gross)
    # the same blunders found, and the same adjustment where the same measurements are left
    found = {f.obs_index for f in sn.flagged if f.kind == "image"}
    found0 = {f.obs_index for f in sn0.flagged if f.kind == "image"}
    bl = set(np.flatnonzero(sc.blunder_mask & (sc.blunder_size > 3.0)).tolist())
    assert len(found & bl) >= len(found0 & bl) - 1
    assert len(found ^ found0) <= 0.05 * len(found0)
    assert abs(res.sigma0 - res0.sigma0) < 0.01


def test_robust_start_is_a_no_op_without_blunders_and_follows_a_wrong_sigma():
    sc = make_scene(seed=3)
    res, _, sn = _snoop(sc.data, robust=True)
    res0, _, sn0 = _snoop(sc.data, robust=False)
    assert not [f for f in sn.flagged if f.round == 0]
    assert [(f.obs_index, f.round) for f in sn.flagged] == [(f.obs_index, f.round) for f in sn0.flagged]
    assert abs(res.sigma0 - res0.sigma0) < 1e-6
    for iid in res0.eop:
        assert np.all(np.abs(res.eop[iid] - res0.eop[iid]) < 1e-4 * np.sqrt(np.diag(res0.eop_cov[iid])))
    # σ stated 3× too large: σ̂ follows it and the blunders are still removed at the start
    bad = make_scene(seed=2, blunder_fraction=0.03)
    obs = bad.data.observations
    from dataclasses import replace

    wrong = replace(bad.data, observations=replace(obs, sigma=obs.sigma * 3.0))
    _, _, snw = _snoop(wrong, robust=True)
    _, _, snr = _snoop(bad.data, robust=True)
    assert abs(snw.robust_sigma * 3.0 / snr.robust_sigma - 1) < 0.05
    gw = {f.obs_index for f in snw.flagged if f.round == 0}
    gr = {f.obs_index for f in snr.flagged if f.round == 0}
    assert len(gw ^ gr) <= 0.05 * len(gr)
