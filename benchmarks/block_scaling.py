"""Block BA time to convergence against the number of images (issue 14): simulated photo blocks along a
street (mmsba.sim.photo_street: every image its own pose, GPS priors at 0.5 / 1 m, control every 50 m,
~190 measurements per image), solved by `mmsba.block.adjust.block_adjust` with a robust start then least
squares, without the statistics step (``BlockOptions(statistics=False)``: the dense pose covariance of
10,000 images would be 60,000² numbers).

Run: PYTHONPATH=$PWD python benchmarks/block_scaling.py [--images 100 300 1000 3000 10000] [--seed 0]
     [--plot docs/block_scaling.png] [--json out.json] [--replot out.json]

Prints per size: measurements, build time (Python: triangulation, residual blocks), the solve to
convergence (Ceres: robust start, the switch of its rows to least squares, least squares), iterations,
σ0, the camera centres' RMS error against the truth, and the fitted exponent b of time ∝ images^b over
the sweep (b <= 1: no faster than linear).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from mmsba.block.adjust import BlockOptions, block_adjust
from mmsba.sim.photo_street import StreetOptions, control_every, street_photo_block


def run(n: int, seed: int) -> dict:
    length = (n - 1) * 2.0
    control, check = control_every(length, 50.0)
    o = StreetOptions(n_images=n, control_x=control, check_x=check, wiggle_m=3.0)
    t0 = time.perf_counter()
    project, truth, _ = street_photo_block(seed, o)
    t_sim = time.perf_counter() - t0
    res = block_adjust(project, None, project.cameras, BlockOptions(statistics=False))
    c = np.array([W.t for W in res.world_from_body]) - np.array([W.t for W in truth])
    return {"images": n, "measurements": len(project.observations), "points": len(res.point_ids),
            "simulate_s": t_sim, "build_s": res.seconds["build"], "solve_s": res.seconds["solve"],
            "total_s": res.seconds["total"], "iterations": res.counts.get("solver_iterations"),
            "sigma0": res.sigma0, "centre_rms_m": float(np.sqrt(np.mean(np.sum(c**2, 1))))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--images", type=int, nargs="+", default=[100, 300, 1000, 3000, 10000])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--replot", type=Path, help="table and plot of an earlier --json, nothing re-run")
    a = ap.parse_args()
    rows = []
    print("| images | measurements | build (s) | solve to convergence (s) | iterations | total (s) | sigma0 "
          "| centre RMS (m) |")
    print("|---|---|---|---|---|---|---|---|")
    for n in ([] if a.replot else a.images):
        rows.append(run(n, a.seed))
    if a.replot:
        rows = json.loads(a.replot.read_text())["rows"]
    for r in rows:
        n = r["images"]
        print(f"| {n} | {r['measurements']} | {r['build_s']:.1f} | {r['solve_s']:.1f} | {r['iterations']} | "
              f"{r['total_s']:.1f} | {r['sigma0']:.3f} | {r['centre_rms_m']:.3f} |", flush=True)
    n = np.array([r["images"] for r in rows], float)
    fits = {}
    for key in ("solve_s", "total_s"):
        t = np.array([r[key] for r in rows])
        fits[key] = float(np.polyfit(np.log(n), np.log(t), 1)[0]) if len(rows) > 1 else float("nan")
    print(f"\ntime ∝ images^b: solve b = {fits['solve_s']:.2f}, end to end b = {fits['total_s']:.2f} "
          f"(over {int(n.min())}–{int(n.max())} images)")
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for key, label in (("solve_s", "solve to convergence"), ("total_s", "end to end (build + solve)")):
            ax.loglog(n, [r[key] for r in rows], "o-", label=f"{label} (b = {fits[key]:.2f})")
        ax.loglog(n, rows[0]["total_s"] * n / n[0], "k:", label="linear")
        ax.set_xlabel("images")
        ax.set_ylabel("seconds")
        ax.set_title("block BA, simulated photo street\n(benchmarks/block_scaling.py, 1 thread)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)
    if a.json and not a.replot:
        a.json.write_text(json.dumps({"rows": rows, "exponent": fits, "seed": a.seed}, indent=1))


if __name__ == "__main__":
    main()
