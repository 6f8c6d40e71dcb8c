"""Real drive (../shared/data/rtklibexplorer_drive_0708): pose fixes every 10 s inside the GNSS-cut
windows cut the max horizontal error >= 5x on epochs >= 5 s from a fix, with honest sigmas. Skipped
when the data are absent."""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
CANDIDATES = [ROOT.parent / "shared" / "data" / "rtklibexplorer_drive_0708",
              ROOT.parent.parent / "shared" / "data" / "rtklibexplorer_drive_0708"]
DATA = next((p for p in CANDIDATES if (p / "imu_1934.csv.tag").exists()), None)


@pytest.mark.slow
@pytest.mark.skipif(DATA is None, reason="../shared/data/rtklibexplorer_drive_0708 not present")
def test_pose_fixes_cut_the_real_drive_outage_error_five_fold():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from nav_real_drive import HERE, WINDOWS, pose_fix_benchmark

    from mmsba.nav.config import NavConfig
    from mmsba.nav.pipeline import load_imu
    from mmsba.nav.readers import read_rtklib_pos

    cfg = NavConfig.from_toml(HERE / "configs" / "rtklibexplorer_drive_0708_feedback.toml")
    imu = load_imu(DATA / "imu_1934.csv", cfg)
    pos = read_rtklib_pos(DATA / "gnss_1934_sf.pos")
    windows = [(imu.t[0] + s, imu.t[0] + s + d) for s, d in WINDOWS]
    r = pose_fix_benchmark(imu, pos, cfg, windows, seed=1)
    print(r)
    assert r["ratio_max_horizontal"] >= 5, r
    assert r["pose_rejected"] <= 2
    # NEES per horizontal axis over ~260 correlated epochs: overconfidence (the harmful side) fails
    # above 2, a covariance inflated > 3x fails below 0.33
    nees = np.asarray(r["with"]["nees_E_N"])
    assert 0.33 < nees.mean() < 2.0, nees
