"""Forward/backward separation (:mod:`mmsba.nav.separation`): on a consistent run (tactical IMU, 1-min
outage, the filter's model) the 3-dof NIS averages about 3 and nothing is flagged; a 10 cm antenna
lever-arm error or GNSS sigmas stated 5× too small are flagged on a large share of the epochs."""

import dataclasses

import numpy as np
import pytest

from mmsba.nav.config import NavConfig
from mmsba.nav.pipeline import run_navigation
from mmsba.nav.separation import forward_backward_separation


@pytest.fixture(scope="module")
def mission():
    from mmsba.sim.gnss import nav_mission, simulate_gnss
    from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

    m = nav_mission(outage_minutes=1.0, open_seconds=30.0)
    imu, _ = add_imu_errors(simulate_ideal_imu(m.traj, m.frame, 100.0), IMU_GRADES["tactical"], seed=1)
    gnss, _ = simulate_gnss(m.traj, m.frame, (0.1, 0.2, -0.8), sigma_enu=(0.02, 0.02, 0.04), outages=m.outages,
                            seed=51)
    return imu, gnss


def _sep(mission, **kw):
    imu, gnss = mission
    cfg = NavConfig(imu_grade="tactical", lever_arm_antenna_m=(0.1, 0.2, -0.8), align_static_s=50.0, nhc=False,
                    zupt=False)
    res = run_navigation(imu, gnss, dataclasses.replace(cfg, **kw), detect_stops=False)
    return forward_backward_separation(res.forward, res.smoothed)


def test_a_consistent_run_separates_like_chi2_with_3_dof_and_is_not_flagged(mission):
    s = _sep(mission)
    assert 2.0 < np.mean(s.nis) < 4.5  # correlated epochs: a band, not a χ² interval (measured 3.15)
    assert s.summary()["above_gate_fraction"] < 0.005 and s.summary()["flagged"] == []
    # the separation grows through the outage and its sigma with it
    k = int(np.argmax(np.hypot(s.d_enu[:, 0], s.d_enu[:, 1])))
    assert np.hypot(*s.d_enu[k, :2]) > 1.0 and np.all(np.abs(s.d_enu[k] / s.sigma_enu[k]) < 4.0)


@pytest.mark.parametrize("kw", [{"lever_arm_antenna_m": (0.2, 0.2, -0.8)}, {"gnss_sigma_scale": 0.2}])
def test_a_wrong_model_is_flagged(mission, kw):
    s = _sep(mission, **kw)
    summ = s.summary()
    assert summ["above_gate_fraction"] > 0.05 and summ["flagged"]
    assert np.mean(s.nis) > 6.0
