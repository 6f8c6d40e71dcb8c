"""BAL import: the same cost as BAL's model, and the same optimum as a plain pycolmap BA."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mmsba.ba.adjust import AdjustOptions, IntrinsicsGroups, build_problem, solve_only
from mmsba.ba.bal import bal_cost, plain_pycolmap_ba, read_bal, to_reconstruction

BAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bal"  # ../shared/data
needs_bal = pytest.mark.skipif(not BAL.is_dir(), reason=f"BAL data not found at {BAL}")
BAL_OPTIONS = AdjustOptions(
    intrinsics=IntrinsicsGroups(principal_point=False), datum="none", tolerance=None, num_threads=None
)


@needs_bal
def test_small_bal_cost_matches_bal_model():
    b = read_bal(BAL / "dubrovnik-3-7-pre.txt")
    assert len(b.data.observations) == 19 and len(b.behind_camera) == 0
    ba = build_problem(b.data, b.cam_from_world, b.points, BAL_OPTIONS)
    e = ba.whitened_residuals()
    assert np.isclose(0.5 * e @ e, bal_cost(b), rtol=1e-9)


@needs_bal
@pytest.mark.slow
def test_ladybug_49_same_final_cost_as_plain_pycolmap():
    b = read_bal(BAL / "problem-49-7776-pre.txt")
    assert len(b.data.observations) == 31843
    assert len(b.behind_camera) == 31  # counted and kept, not dropped
    assert np.isclose(bal_cost(b), 8.509125e05, rtol=1e-6)
    ba, summary, _ = solve_only(b.data, b.cam_from_world, b.points, BAL_OPTIONS)
    assert len(ba.obs_blocks) == 31843
    plain_cost, _, _ = plain_pycolmap_ba(to_reconstruction(b))
    assert abs(summary.final_cost - plain_cost) <= 1e-3 * plain_cost
