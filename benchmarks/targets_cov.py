"""Benchmark: is the marker measurement's stated covariance honest? Pooled over independent renders.

Run: PYTHONPATH=. python benchmarks/targets_cov.py [--seeds 20] [--cameras 6] [--cache DIR] [--true-cameras]
     [--camera-term] [--cameras-json FIELD_BA/cameras.json --camera-precision FIELD_BA/camera_precision.json]

Seed s (0 .. seeds-1) renders `--cameras` images of one exposure of the default calibration mission
(the exposure drawn from s; full 2448 x 2048 images, true cameras and poses, the mild default
condition: blur 0.6 px, noise 2 DN) with the renderer's noise, blur, jitter, light and occluders drawn
from its own seed, and measures them with the project's nominal cameras, as `mmsba measure` does.
Per size bin (shortest projected side; fully visible markers only) it prints:

- NEES / 2: the mean of e' C^-1 e / 2 (e: error against the exact projection, C: the stated 2 x 2
  covariance), 1 when the covariance is honest; its 95 % interval under that hypothesis from
  chi2(2N) / 2N, and the 95 % interval of the pooled value from a bootstrap over seeds (markers of
  one render share blur, light and the mission's geometry, so they need not be independent);
- per axis: mean of the whitened error squared along x and y separately;
- coverage of the 95 % ellipse (e' C^-1 e <= chi2_2(0.95) = 5.99) with its Clopper-Pearson 95 %
  interval (binomial);
- RMS error and the median stated sigma (px).
`--cache DIR` keeps the rendered images (npz) so that a second run only measures.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

BINS = [(30.0, np.inf), (20.0, 30.0), (12.0, 20.0), (30.0, 60.0), (60.0, 100.0), (100.0, np.inf)]
N_EXPOSURES = 96


def renders(sim, seeds: int, n_cameras: int, cache: Path | None):
    """Yield (seed, image index, image, truth rows) for every render."""
    from mmsba.sim.render import MarkerBitmaps, RenderOptions, default_targets, render_image, scene_of

    scene = scene_of(sim)
    spec = default_targets(scene)
    bitmaps = MarkerBitmaps(spec)
    n_cams = len(sim.rig.camera_ids)
    for s in range(seeds):
        rng = np.random.default_rng([15, s])
        e = int(rng.integers(N_EXPOSURES))
        cams = np.sort(rng.choice(n_cams, size=min(n_cameras, n_cams), replace=False))
        for c in cams:
            i = e * n_cams + int(c)
            f = None if cache is None else cache / f"s{s:02d}_i{i:03d}.npz"
            if f is not None and f.exists():
                z = np.load(f, allow_pickle=True)
                yield s, i, z["img"], list(z["rows"])
                continue
            cid = sim.project.images.camera_ids[i]
            img, rows = render_image(sim.rig.cameras[cid], sim.true_world_from_cam[i], scene, spec, RenderOptions(),
                                     np.random.default_rng([1000 + s, i]), bitmaps)
            if f is not None:
                f.parent.mkdir(parents=True, exist_ok=True)
                np.savez(f, img=img, rows=np.array(rows, dtype=object))
            yield s, i, img, rows


def collect(sim, seeds: int, n_cameras: int, cache: Path | None, true_cameras: bool = False,
            camera_term: bool = False, cameras_json: Path | None = None,
            camera_precision: Path | None = None) -> np.ndarray:
    """Rows (seed, min side px, fully visible, found, ex, ey, cxx, cxy, cyy, measured size px, edge
    scatter px) per drawn marker."""
    from mmsba.sim.render import default_targets, scene_of
    from mmsba.sim.rig import nominal_camera_cov
    from mmsba.targets.markers import measure_markers

    spec = default_targets(scene_of(sim))
    cams = sim.rig.cameras if true_cameras else sim.project.cameras
    if cameras_json is not None:
        from mmsba.io.cameras import read_cameras

        cams = read_cameras(cameras_json)
    cam_cov = {c: nominal_camera_cov() for c in cams} if camera_term else {}
    if camera_precision is not None:
        from mmsba.targets.measure import read_camera_precision

        cam_cov = read_camera_precision(camera_precision, cams)
    rec = []
    for s, i, img, rows in renders(sim, seeds, n_cameras, cache):
        cid = sim.project.images.camera_ids[i]
        meas, _ = measure_markers(img, cams[cid], spec, camera_cov=cam_cov.get(cid))
        for r in rows:
            m = meas.get(r["point_id"])
            if m is None:
                rec.append((s, r["min_side_px"], r["fully_visible"], 0, *[np.nan] * 7))
                continue
            e = m.xy - [r["x"], r["y"]]
            rec.append((s, r["min_side_px"], r["fully_visible"], 1, *e, m.cov[0, 0], m.cov[0, 1], m.cov[1, 1],
                        m.size_px, m.edge_sigma_px))
    return np.array(rec, float)


def stats(rec: np.ndarray, boot: int = 2000) -> dict:
    from scipy.stats import beta, chi2

    e = rec[:, 4:6]
    C = np.stack([np.stack([rec[:, 6], rec[:, 7]], -1), np.stack([rec[:, 7], rec[:, 8]], -1)], -2)
    d2 = np.einsum("ki,kij,kj->k", e, np.linalg.inv(C), e)
    n = len(d2)
    nees = d2.mean() / 2
    lo, hi = chi2.ppf([0.025, 0.975], 2 * n) / (2 * n)
    seeds = rec[:, 0].astype(int)
    per = [d2[seeds == s] for s in np.unique(seeds)]
    rng = np.random.default_rng(0)
    bs = [np.concatenate([per[j] for j in rng.integers(len(per), size=len(per))]).mean() / 2 for _ in range(boot)]
    inside = int(np.sum(d2 <= chi2.ppf(0.95, 2)))
    cp = (beta.ppf(0.025, inside, n - inside + 1) if inside else 0.0,
          beta.ppf(0.975, inside + 1, n - inside) if inside < n else 1.0)
    return {"n": n, "nees": nees, "chi2": (lo, hi), "boot": tuple(np.percentile(bs, [2.5, 97.5])),
            "x": np.mean(e[:, 0] ** 2 / C[:, 0, 0]), "y": np.mean(e[:, 1] ** 2 / C[:, 1, 1]),
            "cover": inside / n, "cp": cp, "rms": np.sqrt(np.mean(np.sum(e**2, 1))),
            "sigma": np.median(np.sqrt((C[:, 0, 0] + C[:, 1, 1]) / 2))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--cameras", type=int, default=6, help="images (cameras) of the seed's exposure")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--true-cameras", action="store_true",
                    help="measure with the true cameras (default: the project's nominal ones, as `mmsba measure`)")
    ap.add_argument("--camera-term", action="store_true",
                    help="add the camera term: the nominal cameras' factory sigmas (mmsba.sim.rig.nominal_camera_cov) "
                    "through the measured point's camera Jacobian")
    ap.add_argument("--cameras-json", type=Path, default=None,
                    help="measure with these cameras (e.g. a field adjustment's cameras.json: the second pass)")
    ap.add_argument("--camera-precision", type=Path, default=None,
                    help="the camera term from this camera_precision.json (e.g. the field adjustment's)")
    ap.add_argument("--save", type=Path, default=None, help="write the per-marker rows (npy)")
    args = ap.parse_args()
    from mmsba.sim.scenario import SimOptions, run_simulation

    t0 = time.perf_counter()
    sim = run_simulation(SimOptions(seed=0))
    rec = collect(sim, args.seeds, args.cameras, args.cache, args.true_cameras, args.camera_term, args.cameras_json,
                  args.camera_precision)
    if args.save:
        np.save(args.save, rec)
    print(f"calibration mission, {args.seeds} seeds x {args.cameras} images (one exposure per seed), mild default "
          f"(blur 0.6 px, noise 2 DN), fully visible markers, measured with the "
          f"{args.cameras_json or ('true' if args.true_cameras else 'nominal')} cameras"
          f"{' with the camera term (factory sigmas)' if args.camera_term else ''}"
          f"{f' with the camera term from {args.camera_precision}' if args.camera_precision else ''}; "
          f"{time.perf_counter() - t0:.0f} s\n")
    print("| size px | markers | found | NEES/2 | chi2 95 % if honest | seed bootstrap 95 % | x, y | "
          "95 % ellipse coverage | binomial 95 % | RMS px | median sigma px |")
    print("|" + "---|" * 11)
    for lo, hi in BINS:
        sel = (rec[:, 1] >= lo) & (rec[:, 1] < hi) & (rec[:, 2] > 0)
        got = sel & (rec[:, 3] > 0)
        size = f">= {lo:g}" if hi == np.inf else f"{lo:g}-{hi:g}"
        if not got.any():
            print(f"| {size} | {int(sel.sum())} | 0 |" + " |" * 8)
            continue
        st = stats(rec[got])
        print(f"| {size} | {int(sel.sum())} | {st['n']} | {st['nees']:.3f} | {st['chi2'][0]:.3f}-{st['chi2'][1]:.3f} "
              f"| {st['boot'][0]:.3f}-{st['boot'][1]:.3f} | {st['x']:.2f}, {st['y']:.2f} | {100 * st['cover']:.1f} % "
              f"| {100 * st['cp'][0]:.1f}-{100 * st['cp'][1]:.1f} % | {st['rms']:.3f} | {st['sigma']:.3f} |")


if __name__ == "__main__":
    main()
