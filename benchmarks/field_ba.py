"""Benchmark: our field bundle adjustment on the default simulated calibration field, and on BAL
Ladybug 49-7776 beside a plain pycolmap bundle adjustment of the same problem (target ≤ 1.2×).

Run: PYTHONPATH=. python benchmarks/field_ba.py [--repeats 3]
Times are wall-clock medians; BAL times include building the Ceres problem for both.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

BAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bal" / "problem-49-7776-pre.txt"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    from mmsba.ba.adjust import AdjustOptions, IntrinsicsGroups, solve_only
    from mmsba.ba.bal import plain_pycolmap_ba, read_bal, to_reconstruction
    from mmsba.ba.pipeline import run_field_ba
    from mmsba.ba.project import field_data_from_project
    from mmsba.sim.scenario import SimOptions, run_simulation

    sim = run_simulation(SimOptions(seed=args.seed, blunder_fraction=0.01))
    data, _, _ = field_data_from_project(sim.project)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        fb = run_field_ba(data)
        times.append(time.perf_counter() - t0)
    c = fb.counts
    print(
        f"calibration field (seed {args.seed}, 1 % blunders): {c['images_adjusted']} images, "
        f"{c['observations_used']} measurements, {fb.snooping.rounds} snooping rounds, sigma0 {fb.result.sigma0:.3f}"
        f"\n  ours (resection + adjustment + snooping + covariances + check points): "
        f"{statistics.median(times):.2f} s (median of {args.repeats})"
    )

    if not BAL.is_file():
        print(f"BAL problem not found at {BAL}: skipped")
        return
    bal = read_bal(BAL)
    opts = AdjustOptions(
        intrinsics=IntrinsicsGroups(principal_point=False), datum="none", tolerance=None, num_threads=None
    )
    ours, plain = [], []
    for _ in range(args.repeats):
        _, summary, dt = solve_only(bal.data, bal.cam_from_world, bal.points, opts)
        ours.append((dt, summary.final_cost, summary.num_successful_steps + summary.num_unsuccessful_steps))
        rec = to_reconstruction(bal)
        plain.append(plain_pycolmap_ba(rec))
    to = statistics.median(t for t, _, _ in ours)
    tp = statistics.median(t for _, t, _ in plain)
    print(
        f"BAL 49-7776: {len(bal.data.observations)} observations ({len(bal.behind_camera)} behind the camera, kept; "
        f"pycolmap's cost gives them zero residual)"
    )
    print(f"  ours  : {to:.2f} s, final cost {ours[-1][1]:.6e}, {ours[-1][2]} iterations")
    print(f"  plain : {tp:.2f} s, final cost {plain[-1][0]:.6e}, {plain[-1][2]} iterations")
    print(
        f"  ratio ours/plain: {to / tp:.2f} (target ≤ 1.2); cost difference "
        f"{abs(ours[-1][1] - plain[-1][0]) / plain[-1][0]:.2e}"
    )


if __name__ == "__main__":
    main()
