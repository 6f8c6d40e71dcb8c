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
