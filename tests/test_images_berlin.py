"""Real photos end to end (`mmsba images-to-project` → `mmsba block-ba`): OpenSfM's Berlin example
(3 iPhone images, EXIF focal and GPS, 10 surveyed ground control points in gcp_list.txt)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

BERLIN = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opensfm_berlin"  # ../shared/data

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not BERLIN.is_dir(), reason="../shared/data/opensfm_berlin is not on this machine")]


def test_berlin_photos_to_an_adjusted_block(tmp_path):
    from mmsba.block.adjust import BlockOptions
    from mmsba.block.run import run_block_ba
    from mmsba.images.project import ImagesOptions, images_to_project
    from mmsba.images.sfm import SfmOptions

    opts = ImagesOptions(gcp=BERLIN / "gcp_list.txt", gcp_pixel_sigma_px=3.0, check=("gcp3",),
                         sfm=SfmOptions(max_image_size=1000, mask_dir=BERLIN / "masks"))
    project, s = images_to_project(BERLIN / "images", tmp_path / "p", opts, say=lambda m: None)
    assert s["registered"] == 3 and s["tie_points"] > 200
    assert s["alignment"]["from"] == "control points" and s["alignment"]["rms_residual_m"] < 2.0
    for f in ("project.toml", "cameras.json", "images.csv", "observations.csv", "control_points.csv", "eop.csv",
              "position_priors.csv", "images_to_project.json", "images_to_project.md", "run.json"):
        assert (tmp_path / "p" / f).is_file(), f
    assert len(project.position_priors.image_ids) == 3  # EXIF GPS
    res, summary = run_block_ba(tmp_path / "p", None, None, tmp_path / "b",
                                BlockOptions(refine_intrinsics=("focal", "radial"), max_rounds=200))
    cr = json.loads((tmp_path / "b" / "summary.json").read_text())["control_residuals"]
    d = np.column_stack([cr["dE"], cr["dN"], cr["dU"]])
    assert len(d) >= 7 and np.sqrt(np.mean(d**2)) < 0.10  # the control fits its 2 cm survey within decimetres
    # the held-out point within half a metre of its survey (benchmarks/images_berlin.py: 0.09 m; OpenSfM's own
    # model of these images: 0.21 m RMS after a similarity)
    rows = (tmp_path / "b" / "check_points.csv").read_text().splitlines()
    head = rows[0].split(",")
    (row,) = [dict(zip(head, r.split(","), strict=True)) for r in rows[1:] if r.startswith("gcp3,")]
    assert np.linalg.norm([float(row[c]) for c in ("dE", "dN", "dU")]) < 0.5
    assert (tmp_path / "b" / "camera_precision.json").is_file()
    f = res.state["cameras"]["cam1"].params[0]
    assert 0.8 * s["exif"][0]["focal_px"] < f < 1.2 * s["exif"][0]["focal_px"]
