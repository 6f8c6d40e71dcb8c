"""The engine on the simulator's default calibration field (Ladybug rig, FULL_OPENCV cameras)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import chi2

from mmsba.ba.pipeline import FieldBAOptions, run_field_ba
from mmsba.ba.project import field_data_from_project
from mmsba.geometry.rigid import eop_from_world_from_cam
from mmsba.sim.scenario import SimOptions, run_simulation


def _eop_nse(sim, ids, res):
    out = []
    for k, s in enumerate(sim.project.images.ids):
        iid = ids.image[s]
        if iid in res.eop:
            c, opk = eop_from_world_from_cam(sim.true_world_from_cam[k])
            d = res.eop[iid] - np.r_[c, opk]
            d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi
            out.append(d**2 / np.diag(res.eop_cov[iid]))
    return np.array(out)


@pytest.mark.slow
def test_calibration_field_precision_is_honest():
    """Mean normalised squared EOP error per component in [0.5, 2] over 4 seeds; σ0 within 10 %;
    on the default run (seed 0) every free camera parameter within 3 stated sigmas of the truth; over
    all seeds (216 parameter errors) none beyond 4 sigma and their mean squared z in the chi-square
    99.8 % band."""
    nse, zc = [], []
    for seed in range(4):
        sim = run_simulation(SimOptions(seed=seed))
        data, ids, _ = field_data_from_project(sim.project)
        fb = run_field_ba(data, FieldBAOptions(snooping=False))
        res = fb.result
        assert abs(res.sigma0 - 1.0) < 0.1
        assert fb.counts["observations_accounted"] == fb.counts["observations"]
        assert fb.counts["observations_other"] == 0
        nse.append(_eop_nse(sim, ids, res))
        for name, cam in sim.rig.cameras.items():
            cid = ids.camera[name]
            if cid not in res.cameras:  # the zenith camera sees no control point: reported, not adjusted
                assert all(data.image_map()[i].camera_id == cid for i in fb.resection.failed)
                continue
            s = res.camera_sigma(cid)
            free = s > 0
            z = (res.cameras[cid].params[free] - cam.params[free]) / s[free]
            zc.extend(z)
            assert np.all(np.abs(z) < (3.0 if seed == 0 else 4.0)), (seed, name, z)
    lo, hi = chi2.ppf([0.001, 0.999], len(zc)) / len(zc)
    assert lo < np.mean(np.square(zc)) < hi
    m = np.vstack(nse).mean(axis=0)
    assert np.all((m > 0.5) & (m < 2.0)), m


@pytest.mark.slow
def test_calibration_field_blunders():
    sim = run_simulation(SimOptions(seed=5, blunder_fraction=0.01))
    data, ids, _ = field_data_from_project(sim.project)
    fb = run_field_ba(data)
    size = np.linalg.norm(sim.blunder, axis=1)
    blunder = size > 0
    flagged = np.zeros(len(blunder), dtype=bool)
    flagged[[f.obs_index for f in fb.snooping.flagged if f.kind == "image"]] = True
    flagged[[j for j, _ in fb.check_points.flagged_obs]] = True
    oriented = np.array([int(i) in fb.result.cam_from_world for i in data.observations.image_id])
    big = blunder & (size > 3.0) & oriented  # blunders in images without a start value cannot be tested
    assert big.sum() >= 30
    assert flagged[big].mean() >= 0.95
    assert flagged[~blunder].mean() <= 0.01
    assert abs(fb.result.sigma0 - 1.0) < 0.1
    # EOPs as accurate as without blunders: the same adjustment on the clean measurements only.
    clean = run_field_ba(
        data.__class__(data.cameras, data.images, data.points, data.observations.subset(~blunder)),
        FieldBAOptions(snooping=False),
    )
    m_bl = _eop_nse(sim, ids, fb.result).mean(axis=0)
    m_cl = _eop_nse(sim, ids, clean.result).mean(axis=0)
    assert np.all(m_bl < 1.25 * m_cl + 0.1), (m_bl, m_cl)


@pytest.mark.slow
def test_field_ba_command(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    runner = CliRunner()
    r = runner.invoke(
        app,
        ["simulate", "--scenario", "calibration", "--seed", "3", "--blunders", "0.01", "--out", str(tmp_path / "sim")],
    )
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["field-ba", str(tmp_path / "sim" / "project"), "--out", str(tmp_path / "ba")])
    assert r.exit_code == 0, r.output
    for f in (
        "eop.csv",
        "cameras.json",
        "cameras_australis.json",
        "camera_precision.json",
        "points.csv",
        "residuals_images.csv",
        "residuals_points.csv",
        "flagged.csv",
        "check_points.csv",
        "summary.md",
        "summary.json",
    ):
        assert (tmp_path / "ba" / f).is_file(), f
    s = json.loads((tmp_path / "ba" / "summary.json").read_text())
    assert s["counts"]["observations_accounted"] == s["counts"]["observations"]
    assert abs(s["sigma0"] - 1) < 0.1 and s["counts"]["observations_flagged"] > 0
    from mmsba.io.cameras import read_cameras
    from mmsba.io.eop import read_eop

    eop = read_eop(tmp_path / "ba" / "eop.csv")
    assert len(eop) == s["counts"]["images_adjusted"] and eop.cov is not None
    # the joint covariance between images: its per-image blocks are eop.csv's (checked on reading)
    from mmsba.io.eop_cov import check_against_eop, read_eop_cov

    assert s["eop_joint_covariance"] == "eop_cov.npz"
    check_against_eop(read_eop_cov(tmp_path / "ba" / "eop_cov.npz"), eop, "eop.csv", "eop_cov.npz")
    assert len(read_cameras(tmp_path / "ba" / "cameras.json")) == s["counts"]["cameras_adjusted"]
