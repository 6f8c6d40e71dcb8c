"""Benchmark: the marker measurement's own (method) error, which the edge fit's scatter does not state.

Run: PYTHONPATH=. python benchmarks/targets_method.py [--noise 0]

Markers of 0.5 m on a wall at 4, 6, 8 and 11 m (tests/test_targets.py's scene: 640 x 512 FULL_OPENCV
camera, three headings, three seeds), rendered without occluders at blur 0.6 px and ``--noise`` DN
(0: only the 8-bit quantisation), measured with the *true* camera. Per size bin: the RMS error per
axis against the projected truth, the fit's stated part (sqrt(trace / 2) of the covariance without
the method term) and the error beyond it, sqrt(RMS^2 - fit^2): what the method term must state.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

BINS = [(15, 22), (22, 28), (28, 35), (35, 45), (45, 60), (60, 80)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise", type=float, default=0.0, help="sensor noise (DN)")
    args = ap.parse_args()
    from test_targets import camera, looking_north, spec_for, wall_scene

    from mmsba.sim.render import RenderOptions, render_image
    from mmsba.targets.markers import measure_markers, method_sigma_px

    cam = camera()
    res = []
    for dist in [4.0, 6.0, 8.0, 11.0]:
        for seed in range(3):
            scene = wall_scene(distance=dist, seed=seed)
            spec = spec_for(scene, 0.5)
            for k, yaw in enumerate([-12.0, 0.0, 15.0]):
                img, rows = render_image(cam, looking_north(yaw_deg=yaw), scene, spec,
                                         RenderOptions(occlusion_fraction=0.0, noise_dn=args.noise),
                                         np.random.default_rng([seed, k, int(dist)]))
                meas, _ = measure_markers(img, cam, spec)
                for r in rows:
                    m = meas.get(r["point_id"])
                    if m is None or not r["fully_visible"]:
                        continue
                    fit = m.cov - method_sigma_px(m.size_px) ** 2 * np.eye(2)
                    res.append((m.size_px, *(m.xy - [r["x"], r["y"]]), np.trace(fit) / 2,
                                method_sigma_px(m.size_px)))
    res = np.array(res)
    print(f"blur 0.6 px, noise {args.noise:g} DN, true camera; {len(res)} markers\n")
    print("| size px | markers | mean size px | RMS per axis px | fit's stated sigma px | beyond the fit px "
          "| method term px |")
    print("|" + "---|" * 7)
    for lo, hi in BINS:
        s = (res[:, 0] >= lo) & (res[:, 0] < hi)
        if s.sum() < 5:
            continue
        rms = np.sqrt(np.mean(res[s, 1:3] ** 2))
        fit = np.sqrt(np.mean(res[s, 3]))
        print(f"| {lo}-{hi} | {int(s.sum())} | {np.mean(res[s, 0]):.0f} | {rms:.4f} | {fit:.4f} "
              f"| {np.sqrt(max(rms**2 - fit**2, 0.0)):.4f} | {np.mean(res[s, 4]):.4f} |")


if __name__ == "__main__":
    main()
