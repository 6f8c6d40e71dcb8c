"""The feedback chain on a simulated survey: images -> `resect` -> pose updates -> navigation of the same
mission (tactical INS, pure inertial through a 1-min indoor outage, no ZUPT/NHC), smoothed errors against
the truth. Shows what the control-survey errors shared by neighbouring poses do to the filter's honesty
when stated as independent, and that the default inflation (per control point, x the poses using it)
is not overconfident.

    PYTHONPATH=. python tests/test_feedback_chain.py SEED     # prints the figures of docs/feedback.md
"""

import sys

import numpy as np
import pytest

from mmsba.io.poses import pose_table
from mmsba.nav.config import NavConfig
from mmsba.nav.measurements import pose_updates_from_table
from mmsba.nav.simulated import ANTENNA_LEVER_ARM, navigate_mission
from mmsba.resection import ResectOptions, resect_project
from mmsba.sim.scenario import SimOptions, run_simulation


def feedback_chain(seed: int) -> dict:
    from tests.test_resection import _calibration

    sim = run_simulation(SimOptions(scenario="survey", seed=seed, indoor_minutes=1.0, exact_cameras=True))
    frame = sim.project.field.frame
    cal = _calibration(sim, np.random.default_rng(100 + seed))
    cfg = NavConfig(imu_grade="tactical", lever_arm_antenna_m=ANTENNA_LEVER_ARM, nhc=False, zupt=False)
    t0, t1 = sim.mission.outages[0]
    out = {}
    for mode in ("none", "independent", "inflate"):
        ups = None
        if mode != "none":
            res = resect_project(sim.project, cal, None, ResectOptions(shared_control=mode))
            ups = pose_updates_from_table(pose_table(res.poses, frame))
        nav = navigate_mission(sim.mission, frame, grade="tactical", seed=seed, config=cfg, pose_updates=ups)
        e = nav.smoothed_errors.window(t0, t1)
        z = np.c_[e.pos / e.sigma_pos, e.att / e.sigma_att][::50]  # every 5 s
        out[mode] = {"nees_per_axis_enu_rph": np.mean(z**2, 0).tolist(),
                     "horizontal_max_m": float(np.linalg.norm(e.pos[:, :2], axis=1).max()),
                     "updates": nav.result.stats.n_pose, "gated": nav.result.stats.n_pose_rejected}
    return out


@pytest.mark.slow
def test_feedback_chain_cuts_the_outage_error_and_inflation_keeps_it_honest():
    r = feedback_chain(0)
    print(r)
    assert r["none"]["horizontal_max_m"] > 10 * r["inflate"]["horizontal_max_m"]
    ind, inf = (np.mean(r[k]["nees_per_axis_enu_rph"]) for k in ("independent", "inflate"))
    assert ind > 1.5 * inf
    assert inf < 1.3


if __name__ == "__main__":
    print(feedback_chain(int(sys.argv[1]) if len(sys.argv) > 1 else 0))
