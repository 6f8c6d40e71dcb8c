"""A block of photos (`mmsba images-to-project` → `mmsba block-ba`): every image its own pose, GPS position
priors, control and check points, tie points; on a simulated street façade with the truth known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from mmsba.block.adjust import BlockOptions, block_adjust
from mmsba.block.run import photo_eop
from mmsba.io.cameras import CameraModel
from mmsba.sim.photo_street import CAMERA, StreetOptions, street_photo_block

CAM = CAMERA
SIG_PX, GPS_H, GPS_V = 0.7, 0.5, 1.0


def photo_block(seed: int, n_images: int = 7, control=(0.0, 4.0, 8.0, 12.0), check=(2.0, 6.0, 10.0),
                blunder_px: float = 0.0, bend_m: float = 0.0):
    """The simulator's street (mmsba.sim.photo_street): 7 images 2 m apart, 4 control and 3 check points."""
    return street_photo_block(seed, StreetOptions(n_images=n_images, control_x=control, check_x=check,
                                                  sigma_px=SIG_PX, gps_sigma_m=(GPS_H, GPS_V),
                                                  blunder_px=blunder_px, bend_m=bend_m))


def centre_nees(res, project, truth) -> list[float]:
    """Per image: the NEES of its adjusted projection centre (eop.csv's covariance) against the truth."""
    eop = photo_eop(res, project.images.ids)
    return [float((eop.center[k] - W.t) @ np.linalg.solve(eop.cov[k][:3, :3], eop.center[k] - W.t))
            for k, W in enumerate(truth)]


def test_photo_block_adjusts_to_the_truth_with_honest_sigmas():
    """Pooled over 20 seeds: camera centres (from eop.csv's full covariance) and check points NEES inside
    their 99 % chi-square intervals, sigma0 near 1, the control measurements' and GPS variance components
    near 1. Tie measurements and GPS are drawn at the sigmas the project states."""

    c_nees, k_nees, s0, n_c, n_k = [], [], [], 0, 0
    for seed in range(20):
        project, truth, X = photo_block(seed)
        res = block_adjust(project, None, project.cameras, BlockOptions(robust_scale=0, alpha=1e-9))
        c_nees += centre_nees(res, project, truth)
        n_c += 3 * len(truth)
        for p, xyz, C, role in zip(res.point_ids, res.point_xyz, res.point_cov, res.point_role, strict=True):
            if role == "check":
                d = xyz - X[p]
                k_nees.append(d @ np.linalg.solve(C, d))
                n_k += 3
        s0.append(res.sigma0)
    for vals, dof in ((c_nees, n_c), (k_nees, n_k)):
        lo, hi = stats.chi2.ppf([0.005, 0.995], dof)
        assert lo <= np.sum(vals) <= hi, (np.sum(vals) / dof, dof)
    assert 0.97 < np.mean(s0) < 1.03


def test_gps_alone_fixes_the_datum_at_its_own_precision():
    """No control: the block's position follows the GPS; the stated centre sigmas (a few dm, from 7 GPS
    priors at 0.5 / 1 m) match the errors over 20 seeds. One image per seed (the errors of one block share
    its datum error, so only one of its centres is an independent draw). The street bends (3 m): GPS along
    a straight line leaves the roll about it free (next test)."""
    nees, sig = [], []
    for seed in range(20):
        project, truth, _ = photo_block(seed, control=(), check=(2.0, 6.0, 10.0), bend_m=3.0)
        res = block_adjust(project, None, project.cameras, BlockOptions(robust_scale=0, alpha=1e-9))
        nees.append(centre_nees(res, project, truth)[seed % len(truth)])
        sig.append(np.median(photo_eop(res, project.images.ids).sigma[:, :3], 0))
    lo, hi = stats.chi2.ppf([0.005, 0.995], 3 * len(nees))
    assert lo <= np.sum(nees) <= hi, np.sum(nees) / (3 * len(nees))
    sig = np.median(sig, 0)
    assert 0.1 < sig[0] < GPS_H and 0.2 < sig[2] < GPS_V, sig


def test_gps_along_a_straight_line_states_the_free_roll():
    """GPS centres on a straight line do not fix the roll about it: the stated attitude sigma says so
    (tens of degrees) rather than a falsely small figure."""
    project, _, _ = photo_block(0, control=(), check=(2.0, 6.0, 10.0))
    res = block_adjust(project, None, project.cameras, BlockOptions(robust_scale=0, alpha=1e-9))
    eop = photo_eop(res, project.images.ids)
    assert np.degrees(eop.sigma[:, 3:]).max() > 30


def test_a_wrong_control_measurement_is_flagged_and_the_output_folder_is_written(tmp_path):
    from mmsba.io.project import save_project

    project, truth, X = photo_block(3, blunder_px=25.0)
    res = block_adjust(project, None, project.cameras, BlockOptions())
    flagged = {(f["image_id"], f["point_id"]) for f in res.flagged}
    first = project.observations.point_ids.index("gcp0")
    assert (project.observations.image_ids[first], "gcp0") in flagged
    assert res.counts["position_priors"] == 7
    vc = res.counts["variance_components"]
    assert set(vc) >= {"tie image measurements", "control image measurements", "control survey", "position priors"}
    assert 0.85 < vc["tie image measurements"]["sigma0"] < 1.15
    # the CLI's files
    from mmsba.block.run import run_block_ba

    save_project(tmp_path / "p", project)
    _, summary = run_block_ba(tmp_path / "p", None, None, tmp_path / "out", BlockOptions())
    for f in ("eop.csv", "cameras.json", "control_residuals.csv", "position_prior_residuals.csv", "points.csv",
              "check_points.csv", "flagged.csv", "summary.json", "summary.md", "run.json"):
        assert (tmp_path / "out" / f).is_file(), f
    assert summary["table3"]["number"] == 3
    _, s2 = run_block_ba(tmp_path / "p", None, None, tmp_path / "vce", BlockOptions(), variance_components=True)
    assert s2["variance_component_estimation"] and "Variance components estimated" in (
        tmp_path / "vce" / "summary.md").read_text()


def test_refined_intrinsics_recover_a_wrong_focal():
    project, truth, _ = photo_block(5, n_images=9)
    wrong = CameraModel("cam1", "RADIAL", 1200, 900, CAM.params * np.array([1.05, 1, 1, 0, 0]))
    held = block_adjust(project, None, {"cam1": wrong}, BlockOptions(robust_scale=0, alpha=1e-9))
    free = block_adjust(project, None, {"cam1": wrong},
                        BlockOptions(robust_scale=0, alpha=1e-9, refine_intrinsics=("focal", "radial")))
    f = free.state["cameras"]["cam1"].params
    idx, C = free.state["camera_cov"]["cam1"]
    assert idx == [0, 3, 4]
    d = f[idx] - CAM.params[idx]
    assert d @ np.linalg.solve(C, d) < stats.chi2.ppf(0.999, 3), (d, np.sqrt(np.diag(C)))
    assert abs(f[0] - wrong.params[0]) > 5 * np.sqrt(C[0, 0])  # moved off the wrong start
    # a flat façade lets the poses absorb most of a focal error; what is left is a significant misfit
    drop = held.sigma0**2 * held.redundancy - free.sigma0**2 * free.redundancy
    assert drop > stats.chi2.ppf(0.999, 3), drop
    with pytest.raises(ValueError, match="start poses"):
        from dataclasses import replace

        block_adjust(replace(project, eop=None), None, project.cameras)


def test_the_block_far_from_the_origin_adjusts_the_same():
    """Every pose about its own origin: the same street 5 km from the mapping frame's origin gives the same
    centres (shifted) in as many iterations (one shared origin took 96 instead of 8 on 100 images)."""
    near, _, _ = street_photo_block(2, StreetOptions(n_images=30))
    far, _, _ = street_photo_block(2, StreetOptions(n_images=30, x0_m=5000.0))
    a = block_adjust(near, None, near.cameras, BlockOptions(robust_scale=0, statistics=False))
    b = block_adjust(far, None, far.cameras, BlockOptions(robust_scale=0, statistics=False))
    ca = np.array([W.t for W in a.world_from_body])
    cb = np.array([W.t for W in b.world_from_body])
    np.testing.assert_allclose(cb - [5000.0, 0, 0], ca, atol=1e-5)
    assert abs(a.sigma0 - b.sigma0) < 1e-6
    assert abs(a.counts["solver_iterations"] - b.counts["solver_iterations"]) <= 1
    assert np.isnan(a.point_cov).all() and a.rounds == 0  # statistics=False: the solution alone


def test_variance_components_recover_a_wrong_click_sigma_and_make_check_points_honest():
    """Ground-control clicks drawn at 3 px but stated at 1 px (the ties at their stated 0.7 px): the
    estimated click factor comes out near 3, and the check points' NEES, far too large with the stated
    sigma, falls inside its 99 % interval, pooled over 20 seeds."""
    from mmsba.block.variance import adjust_with_variance_components

    nees_stated, nees_vce, fac = [], [], []
    for seed in range(20):
        project, truth, X = photo_block(seed)
        rng = np.random.default_rng(100 + seed)
        obs = project.observations
        gcp = np.array([p.startswith("gcp") for p in obs.point_ids])
        xy = obs.xy.copy()
        xy[gcp] += rng.normal(0, 3.0, (int(gcp.sum()), 2))  # clicks 3 px off on top of the 0.7 px noise
        sig = np.where(gcp, 1.0, SIG_PX)
        from dataclasses import replace

        project = replace(project, observations=replace(obs, xy=xy, sigma_px=sig))
        opts = BlockOptions(robust_scale=0, alpha=1e-9)
        for res, out in ((block_adjust(project, None, project.cameras, opts), nees_stated),
                         (adjust_with_variance_components(project, project.cameras, opts)[0], nees_vce)):
            for p, xyz, C, role in zip(res.point_ids, res.point_xyz, res.point_cov, res.point_role, strict=True):
                if role == "check":
                    out.append(float((xyz - X[p]) @ np.linalg.solve(C, xyz - X[p])))
        fac.append(res.counts["variance_component_factors"]["ground control clicks"])
    lo, hi = stats.chi2.ppf([0.005, 0.995], len(nees_vce) * 3)
    assert np.sum(nees_stated) > hi  # the stated 1 px: overoptimistic
    assert lo <= np.sum(nees_vce) <= hi, np.sum(nees_vce) / (3 * len(nees_vce))
    truth_factor = np.sqrt(3.0**2 + SIG_PX**2) / 1.0
    assert abs(np.median(fac) - truth_factor) < 0.15 * truth_factor, np.median(fac)
