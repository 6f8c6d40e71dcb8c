"""COLMAP model folders: a simulated project with its true EOPs round-trips through pycolmap."""

import numpy as np

from mmsba.io.colmap import read_model, to_reconstruction, write_model
from mmsba.io.eop import EOPTable
from mmsba.sim.scenario import SimOptions, run_simulation


def test_reconstruction_round_trip(tmp_path):
    sim = run_simulation(SimOptions("calibration", seed=1, exact_cameras=True))
    p = sim.project
    eop = EOPTable.from_poses(p.images.ids, sim.true_world_from_cam)
    keep = eop.image_ids[5:]  # five images without EOP must be skipped and counted
    eop5 = EOPTable(keep, eop.center[5:], eop.opk[5:])
    xyz = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    del xyz[sim.truth_points.ids[0]]  # a point without coordinates
    rec, ids = to_reconstruction(p.cameras, p.images, p.observations, eop5, xyz)
    n_skip_img = sum(o in set(eop.image_ids[:5]) for o in p.observations.image_ids)
    n_skip_pt = sum(
        1
        for i, q in zip(p.observations.image_ids, p.observations.point_ids, strict=True)
        if q == sim.truth_points.ids[0] and i in set(keep)
    )
    assert ids.skipped_images == eop.image_ids[:5]
    assert ids.skipped_observations == n_skip_img + n_skip_pt
    assert rec.num_reg_images() == len(keep)
    # COLMAP's own reprojection error of the true geometry is the simulated noise
    assert abs(rec.compute_mean_reprojection_error() - 0.5 * np.sqrt(np.pi / 2)) < 0.03
    cams, images, obs, eop2, pts = read_model(write_model(tmp_path / "model", rec, ids))
    assert set(cams) == set(p.cameras) and images.ids == keep
    np.testing.assert_allclose(eop2.center, eop5.center, atol=1e-9)
    np.testing.assert_allclose(eop2.opk, eop5.opk, atol=1e-9)
    assert len(obs) == len(p.observations) - ids.skipped_observations
    assert set(pts) == set(xyz) & set(obs.point_ids)
    np.testing.assert_allclose(cams["cam3"].params, p.cameras["cam3"].params)
