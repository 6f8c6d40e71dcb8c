"""Trajectory interpolation at exposure times against the simulator's exact spline."""

import numpy as np
import pytest

from mmsba.geometry.rotations import angle_between
from mmsba.sim.field import ORIGIN
from mmsba.sim.missions import survey_mission
from mmsba.sim.pos_error import sample_truth
from mmsba.trajectory import Trajectory, TrajectoryError


@pytest.fixture(scope="module")
def mission():
    return survey_mission(indoor_minutes=0.0)


def test_interpolation_matches_truth(mission):
    tr = mission.trajectory
    tab = sample_truth(tr, ORIGIN, np.arange(tr.t_start, tr.t_end, 0.02))  # 50 Hz, as the POS files
    traj = Trajectory(tab, ORIGIN)
    t = np.sort(np.random.default_rng(0).uniform(tr.t_start, tab.time[-1], 500))
    s = traj.interpolate(t)
    # cubic spline on 50 Hz samples of a cart's motion: far below a millimetre
    assert np.abs(s.position - tr.position(t)).max() < 1e-4
    # slerp between samples dt apart errs by at most (w_max dt)^2 / 8 rad
    w_max = np.abs(tr.angular_rate_body(np.arange(tr.t_start, tr.t_end, 0.01))).max()
    bound = (w_max * 0.02) ** 2 / 8
    assert angle_between(s.world_from_body, tr.world_from_body(t)).max() < bound
    # linear interpolation would be worse on the position: the spline is not linear
    lin = np.column_stack([np.interp(t, traj.time, traj.position[:, j]) for j in range(3)])
    assert np.abs(lin - tr.position(t)).max() > 10 * np.abs(s.position - tr.position(t)).max()


def test_out_of_span_and_gap_name_the_image(mission):
    tr = mission.trajectory
    times = np.concatenate([np.arange(tr.t_start, tr.t_start + 50, 0.02), np.arange(tr.t_start + 55, tr.t_end, 0.02)])
    traj = Trajectory(sample_truth(tr, ORIGIN, times), ORIGIN, max_gap_s=1.0)
    with pytest.raises(TrajectoryError, match="'img7'.*outside"):
        traj.interpolate([tr.t_start + 1, tr.t_end + 5], ["img6", "img7"])
    with pytest.raises(TrajectoryError, match="'img9'.*gap of 5.0"):
        traj.interpolate([tr.t_start + 1, tr.t_start + 52], ["img8", "img9"])
    Trajectory(traj.table, ORIGIN, max_gap_s=10).interpolate([tr.t_start + 52])  # a longer limit accepts it
    with pytest.raises(TrajectoryError, match="'img3' has no exposure time"):  # unknown (empty) times
        traj.interpolate([tr.t_start + 1, np.nan], ["img2", "img3"])
