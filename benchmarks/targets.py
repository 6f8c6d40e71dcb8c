"""Benchmark: coded-target measurement on rendered images of the default calibration field, against
the projected truth, for several blur / noise levels and marker sizes.

Run: PYTHONPATH=. python benchmarks/targets.py [--exposures 0,41] [--seed 0]
Each condition renders all six cameras of the given exposures (full 2448 x 2048 images, true cameras
and poses) and measures them with the project's nominal cameras, as `mmsba measure` does. "Fully
visible" = panel inside the image, nothing drawn over it; size = the marker's shortest projected
side. Normalised = RMS over both axes of the error whitened by each point's stated covariance.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

CONDITIONS = [  # (label, blur px, noise DN, marker m)
    ("mild (default)", 0.6, 2.0, 0.5),
    ("blur 1.2 px", 1.2, 2.0, 0.5),
    ("blur 2.0 px", 2.0, 2.0, 0.5),
    ("noise 6 DN", 0.6, 6.0, 0.5),
    ("blur 1.2 px, noise 6 DN", 1.2, 6.0, 0.5),
    ("markers 0.3 m", 0.6, 2.0, 0.3),
]
BINS = [(30.0, np.inf), (20.0, 30.0), (12.0, 20.0)]


def run_condition(sim, exposures, blur, noise, size_m, seed):
    from mmsba.sim.render import MarkerBitmaps, RenderOptions, default_targets, render_image, scene_of
    from mmsba.targets.markers import measure_markers

    scene = scene_of(sim)
    spec = default_targets(scene, marker_size_m=size_m)
    bitmaps = MarkerBitmaps(spec)
    opts = RenderOptions(blur_px=blur, noise_dn=noise)
    imgs = sim.project.images
    n_cams = len(sim.rig.camera_ids)
    rec = []  # (min_side, fully_visible, found, wrong, err x, err y, nx, ny, sigma)
    wrong = 0
    for e in exposures:
        for i in range(e * n_cams, (e + 1) * n_cams):
            cid = imgs.camera_ids[i]
            img, rows = render_image(sim.rig.cameras[cid], sim.true_world_from_cam[i], scene, spec, opts,
                                     np.random.default_rng([seed, i]), bitmaps)
            meas, counts = measure_markers(img, sim.project.cameras[cid], spec)
            truth = {r["point_id"]: r for r in rows}
            wrong += sum(p not in truth for p in meas) + len(counts.unknown_ids)
            for pid, r in truth.items():
                m = meas.get(pid)
                if m is None:
                    rec.append((r["min_side_px"], r["fully_visible"], False, np.nan, np.nan, np.nan, np.nan, np.nan))
                    continue
                err = m.xy - [r["x"], r["y"]]
                ne = np.linalg.solve(np.linalg.cholesky(m.cov), err)
                rec.append((r["min_side_px"], r["fully_visible"], True, *err, *ne, m.sigma_px))
    return np.array(rec, float), wrong


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--exposures", default="0,41", help="exposure indices of the calibration mission")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from mmsba.sim.scenario import SimOptions, run_simulation

    sim = run_simulation(SimOptions(seed=args.seed))
    exposures = [int(x) for x in args.exposures.split(",")]
    print(f"calibration field, seed {args.seed}, exposures {exposures} (x 6 cameras, 2448 x 2048)\n")
    head = "| condition | size px | fully visible | found | wrong ids | RMS px | normalised | median sigma px |"
    print(head)
    print("|" + "---|" * 8)
    for label, blur, noise, size_m in CONDITIONS:
        t0 = time.perf_counter()
        rec, wrong = run_condition(sim, exposures, blur, noise, size_m, args.seed)
        for k, (lo, hi) in enumerate(BINS):
            sel = (rec[:, 0] >= lo) & (rec[:, 0] < hi) & (rec[:, 1] > 0)
            got = sel & (rec[:, 2] > 0)
            n, f = int(sel.sum()), int(got.sum())
            rms = np.sqrt(np.mean(np.sum(rec[got, 3:5] ** 2, axis=1))) if f else np.nan
            nrm = np.sqrt(np.mean(rec[got, 5:7] ** 2)) if f else np.nan
            med = np.median(rec[got, 7]) if f else np.nan
            size = f">= {lo:g}" if hi == np.inf else f"{lo:g}-{hi:g}"
            pct = f"{f}/{n} ({100 * f / n:.1f} %)" if n else "0/0"
            print(f"| {label if k == 0 else ''} | {size} | {n} | {pct} | {wrong if k == 0 else ''} | {rms:.3f} "
                  f"| {nrm:.2f} | {med:.3f} |")
        print(f"<!-- {label}: {time.perf_counter() - t0:.0f} s -->")


if __name__ == "__main__":
    main()
