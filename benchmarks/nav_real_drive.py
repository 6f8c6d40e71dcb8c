"""Real drive (../shared/data/rtklibexplorer_drive_0708): cut GNSS in windows of 30 s and 60 s, run the
forward filter and the smoother, and compare with the held-back RTK fixes (max and RMS per window).

    PYTHONPATH=. python benchmarks/nav_real_drive.py [--data DIR] [--out DIR]

Prints a table and saves ``nav_real_drive.png`` and ``nav_real_drive.json`` in --out.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from mmsba.nav.config import NavConfig
from mmsba.nav.evaluate import held_back_errors
from mmsba.nav.output import write_json_summary
from mmsba.nav.pipeline import load_imu, run_navigation
from mmsba.nav.readers import read_rtklib_pos

HERE = Path(__file__).resolve().parent
DEFAULT_DATA = HERE.parent.parent / "shared" / "data" / "rtklibexplorer_drive_0708"
#: outage windows, seconds after the IMU start: (start, length); all while driving
WINDOWS = [(70, 30), (150, 60), (250, 30), (320, 60), (420, 30), (470, 60)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    ap.add_argument("--shift", type=float, default=0.0, help="shift all windows by this many seconds")
    ap.add_argument("--config", type=Path, default=HERE / "configs" / "rtklibexplorer_drive_0708.toml")
    a = ap.parse_args(argv)
    if not (a.data / "imu_1934.csv.tag").exists():
        print(f"real drive data not found in {a.data}", file=sys.stderr)
        return 2
    cfg = NavConfig.from_toml(a.config)
    # the raw CSV + its .tag (tag-span clock scale): GNSS NIS 2.4, vs 5.0 with imu_1934_gpst.csv
    imu = load_imu(a.data / "imu_1934.csv", cfg)
    pos = read_rtklib_pos(a.data / "gnss_1934_sf.pos")
    fixes = pos.fixes.select(pos.fixes.q == 1)
    windows = [(imu.t[0] + s + a.shift, imu.t[0] + s + a.shift + d) for s, d in WINDOWS]
    t = time.perf_counter()
    full = run_navigation(imu, pos.fixes, cfg)
    cut = run_navigation(imu, pos.fixes, dataclasses.replace(cfg, gnss_outages=windows))
    wall = time.perf_counter() - t
    rows, curves = held_back_errors(cut.forward, cut.smoothed, fixes, cfg.lever_arm_antenna_m, windows)
    ref, _ = held_back_errors(full.forward, full.smoothed, fixes, cfg.lever_arm_antenna_m, windows)
    print(f"two runs (all GNSS / GNSS cut) in {wall:.1f} s; mean GNSS NIS (3 expected) all: "
          f"{full.stats.gnss_nis_mean:.1f}, cut: {cut.stats.gnss_nis_mean:.1f}")
    print("window (s after start)  len   fixes | forward h max  h RMS  3D max | smoothed h max  h RMS  3D max"
          " | with GNSS: smoothed h RMS")
    for (s, d), r, rr in zip(WINDOWS, rows, ref, strict=True):
        print(f"{s:6.0f}-{s + d:<6.0f}          {d:4.0f} {r.n:6d}  | {r.fwd_h_max:10.3f} {r.fwd_h_rms:6.3f}"
              f" {r.fwd_3d_max:7.3f} | {r.smo_h_max:13.3f} {r.smo_h_rms:6.3f} {r.smo_3d_max:7.3f} |"
              f" {rr.smo_h_rms:8.3f}")
    a.out.mkdir(parents=True, exist_ok=True)
    write_json_summary(a.out / "nav_real_drive.json", {
        "windows_s_after_start": WINDOWS, "rows": [dataclasses.asdict(r) for r in rows],
        "with_gnss_rows": [dataclasses.asdict(r) for r in ref], "wall_s": wall,
        "nis_all": full.stats.gnss_nis_mean, "nis_cut": cut.stats.gnss_nis_mean})
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return 0
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharey=False)
    for ax, (s, d), c in zip(axes.ravel(), WINDOWS, curves, strict=False):
        tt = c["t"] - imu.t[0]
        ax.plot(tt, np.linalg.norm(c["fwd"][:, :2], axis=1), label="forward")
        ax.plot(tt, np.linalg.norm(c["smo"][:, :2], axis=1), label="smoothed")
        ax.set_title(f"{d} s outage at {s} s")
        ax.set_xlabel("s after start")
        ax.set_ylabel("horizontal error vs RTK (m)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(a.out / "nav_real_drive.png", dpi=110)
    print(f"plot: {a.out / 'nav_real_drive.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
