"""Natural tie points of the survey simulator (mmsba.sim.ties, SimOptions.tie_points)."""

import numpy as np
import pytest

from mmsba.io.csvtable import read_csv
from mmsba.io.project import load_project
from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation
from mmsba.sim.ties import TieOptions, tie_options

FAST = {"scenario": "survey", "seed": 3, "indoor_minutes": 1.0, "pos_source": "error-model"}


@pytest.fixture(scope="module")
def pair():
    plain = run_simulation(SimOptions(**FAST))
    ties = run_simulation(SimOptions(**FAST, tie_points={"wrong_match_fraction": 0.02}))
    return plain, ties


def _is_tie(sim):
    return np.array([p not in set(sim.project.control_points.ids) for p in sim.project.observations.point_ids])


def test_ties_leave_everything_else_as_it_was(pair):
    plain, ties = pair
    a, b = plain.project.observations, ties.project.observations
    n = len(a)
    assert b.image_ids[:n] == a.image_ids and b.point_ids[:n] == a.point_ids
    np.testing.assert_array_equal(b.xy[:n], a.xy)
    np.testing.assert_array_equal(ties.project.control_points.xyz, plain.project.control_points.xyz)
    np.testing.assert_array_equal(ties.project.trajectory.lat_deg, plain.project.trajectory.lat_deg)
    assert plain.tie_points is None and not _is_tie(plain).any()


def test_tie_measurements_are_true_projections_plus_stated_noise(pair):
    _, sim = pair
    obs = sim.project.observations
    tie = _is_tie(sim)
    at = {p: i for i, p in enumerate(sim.tie_points.ids)}
    img = {im: i for i, im in enumerate(sim.project.images.ids)}
    rows = np.flatnonzero(tie)
    assert len(rows) > 2000
    pred = np.empty((len(rows), 2))
    for k, i in enumerate(rows):
        j = img[obs.image_ids[i]]
        cam = sim.rig.cameras[sim.project.images.camera_ids[j]]
        X = sim.true_world_from_cam[j].inverse().apply(sim.tie_points.xyz[at[obs.point_ids[i]]][None])
        pred[k] = cam.project(X)[0]
    r = obs.xy[rows] - pred - sim.blunder[rows]
    sigma = obs.sigma_px[rows]
    np.testing.assert_allclose(sigma, TieOptions().noise_px)
    chi = np.sum((r / sigma[:, None]) ** 2, axis=1)  # chi-square, 2 dof each
    # mean of 2-dof chi-squares: 2 ± 2/sqrt(N) (sd of one is 2)
    assert abs(chi.mean() - 2.0) < 5 * 2.0 / np.sqrt(len(chi)), chi.mean()
    bl = np.linalg.norm(sim.blunder[rows], axis=1)
    n_bl = int((bl > 0).sum())
    assert abs(n_bl - 0.02 * len(rows)) <= 0.02 * len(rows) * 0.2  # a few flipped inside, none dropped silently
    assert np.all((bl[bl > 0] >= 5.0 - 1e-9) & (bl[bl > 0] <= 40.0 + 1e-9))


def test_tracks_have_realistic_lengths(pair):
    _, sim = pair
    obs = sim.project.observations
    tie = _is_tie(sim)
    ids, n_img = np.unique(np.array(obs.point_ids)[tie], return_counts=True)
    assert n_img.min() >= TieOptions().min_track_images
    exposure_of = {im: t for im, t in zip(sim.project.images.ids, sim.project.images.time, strict=True)}
    spans = {}
    for im, p in zip(np.array(obs.image_ids)[tie], np.array(obs.point_ids)[tie], strict=True):
        spans.setdefault(p, []).append(exposure_of[im])
    span_exp = np.array([np.round((max(v) - min(v)) / 2.0) + 1 for v in spans.values()])  # exposures every 2 s
    assert span_exp.max() <= TieOptions().max_track_exposures + 1e-6
    assert 4 <= np.median(n_img) <= 20, np.median(n_img)
    # a feature seen on two passes is two tie points with one true position
    assert len(np.unique(sim.tie_points.xyz, axis=0)) < len(sim.tie_points.ids)


def test_written_project_reads_and_truth_has_tie_points(pair, tmp_path):
    _, sim = pair
    proj, truth = write_simulation(sim, tmp_path)
    p = load_project(proj)
    assert len(p.observations) == len(sim.project.observations)
    t = read_csv(truth / "tie_points.csv", ["point_id", "E", "N", "U", "role"])
    assert len(t) == len(sim.tie_points.ids)
    assert not set(sim.tie_points.ids) & set(p.control_points.ids)


def test_tie_options_are_checked():
    assert tie_options(None) is None and tie_options(False) is None
    assert tie_options(True) == TieOptions()
    with pytest.raises(ValueError, match="unknown option"):
        tie_options({"density": 1.0})
    with pytest.raises(ValueError, match="survey scenario"):
        run_simulation(SimOptions("calibration", tie_points=True))
