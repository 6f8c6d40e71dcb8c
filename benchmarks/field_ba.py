"""Benchmark: `mmsba field-ba` (mmsba.ba.job.field_ba_job) on the default simulated calibration field, with a
table of where its CPU time goes; and BAL Ladybug 49-7776 beside a plain pycolmap bundle adjustment of the
same problem (target ≤ 1.2×).

Run: PYTHONPATH=. python benchmarks/field_ba.py [--repeats 3] [--seed 0] [--blunders 0.0] [--no-bal]
The stage table gives wall seconds of one run without a profiler (the stages wrapped in timers) beside CPU
seconds of one run under cProfile.
The field is `mmsba simulate --scenario calibration --seed SEED [--blunders F]`. The machine is shared: the
figures that count are CPU seconds (time.process_time, medians); the stage table comes from one extra run
under cProfile with a CPU-time clock (its overhead inflates the Python-heavy stages a little). BAL times are
wall-clock medians and include building the Ceres problem for both. Issue 10's BAL comparison (mmsba's default
solver options against plain pycolmap with Ceres' default tolerances, median of 5) is benchmarks/bal_tolerances.py.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import importlib
import pstats
import statistics
import tempfile
import threading
import time
from pathlib import Path

BAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bal" / "problem-49-7776-pre.txt"

#: stages of the table: label → function names (cProfile keys: module file suffix, function name)
STAGES = {
    "read project": [("mmsba/io/project.py", "load_project")],
    "resection (start poses)": [("mmsba/ba/resection.py", "resect_images")],
    "build Ceres problem": [("mmsba/ba/adjust.py", "build_problem")],
    "Ceres solve": [("~", "<built-in method pyceres.solve>")],
    "statistics (hat diagonal, Schur inverse)": [("mmsba/adjust/stats.py", "block_stats")],
    "statistics downdate (snooping rounds)": [("mmsba/adjust/stats.py", "downdated_hat")],
    "covariances (EOP, points, cameras)": [("mmsba/ba/adjust.py", "add_covariances")],
    "check points": [("mmsba/ba/checkpoints.py", "evaluate_check_points")],
    "write reports": [("mmsba/ba/report.py", "write_field_ba")],
}


#: the same stages timed on the wall clock without a profiler: label → the (module, name) bindings through which
#: the field BA calls the function (its own module first); none of them runs inside another on the same thread.
#: Some run on a second thread beside a Ceres solve (mmsba.ba.snooping): those are counted apart.
WALL_STAGES = {
    "read project": [("mmsba.io.project", "load_project"), ("mmsba.ba.job", "load_project")],
    "resection (start poses)": [("mmsba.ba.resection", "resect_images"), ("mmsba.ba.pipeline", "resect_images")],
    "build Ceres problem": [("mmsba.ba.adjust", "build_problem"), ("mmsba.ba.snooping", "build_problem")],
    "Ceres solve": [("mmsba.adjust.solve", "solve"), ("mmsba.ba.adjust", "core_solve")],
    "statistics (hat diagonal, Schur inverse)": [("mmsba.adjust.stats", "block_stats"),
                                                 ("mmsba.ba.adjust", "core_block_stats")],
    "statistics downdate (snooping rounds)": [("mmsba.adjust.stats", "downdated_hat"),
                                              ("mmsba.ba.adjust", "downdated_hat"),
                                              ("mmsba.ba.snooping", "downdated_hat")],
    "covariances (EOP, points, cameras)": [("mmsba.ba.adjust", "add_covariances"),
                                           ("mmsba.ba.snooping", "add_covariances")],
    "check points": [("mmsba.ba.checkpoints", "evaluate_check_points"),
                     ("mmsba.ba.pipeline", "evaluate_check_points")],
    "write reports": [("mmsba.ba.report", "write_field_ba"), ("mmsba.ba.job", "write_field_ba")],
}


@contextlib.contextmanager
def wall_clock_stages():
    """Time WALL_STAGES (time.perf_counter) while inside; yields label → [calls, seconds on the calling (main)
    thread, seconds on other threads (beside a solve)]."""
    times = {label: [0, 0.0, 0.0] for label in WALL_STAGES}
    undo = []

    def timed(label, f):
        @functools.wraps(f)
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                times[label][0] += 1
                times[label][1 if threading.current_thread() is threading.main_thread() else 2] += (
                    time.perf_counter() - t0)
        return g

    for label, bindings in WALL_STAGES.items():
        mod, name = bindings[0]
        g = timed(label, getattr(importlib.import_module(mod), name))
        for mod, attr in bindings:
            t = importlib.import_module(mod)
            undo.append((t, attr, getattr(t, attr)))
            setattr(t, attr, g)
    try:
        yield times
    finally:
        for t, attr, f in reversed(undo):
            setattr(t, attr, f)


def stage_table(prof: cProfile.Profile) -> list[tuple[str, int, float]]:
    """(stage, calls, cumulative CPU s) per stage, then the total."""
    st = pstats.Stats(prof).stats  # (file, line, name) -> (cc, nc, tt, ct, callers)
    rows = []
    for label, keys in STAGES.items():
        calls, ct = 0, 0.0
        for (f, _, name), (_, nc, _, c, _) in st.items():
            if any(f.endswith(suffix) and name == fn for suffix, fn in keys):
                calls, ct = calls + nc, ct + c
        rows.append((label, calls, ct))
    total = sum(tt for (_, _, tt, _, _) in st.values())
    rows.append(("other", 0, total - sum(r[2] for r in rows)))
    rows.append(("total", 0, total))
    return rows


def field_benchmark(seed: int, blunders: float, repeats: int) -> None:
    from mmsba.ba.job import field_ba_job
    from mmsba.sim.scenario import simulate

    with tempfile.TemporaryDirectory() as tmp:
        _, project, _ = simulate("calibration", seed, Path(tmp) / "sim", blunder_fraction=blunders)
        cpu, wall = [], []
        for k in range(repeats):
            c0, w0 = time.process_time(), time.perf_counter()
            summary = field_ba_job(project, Path(tmp) / f"out{k}")
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - w0)
        with wall_clock_stages() as wall_stages:
            w0 = time.perf_counter()
            field_ba_job(project, Path(tmp) / "out-timed")
            wall_total = time.perf_counter() - w0
        prof = cProfile.Profile(time.process_time)
        prof.enable()
        field_ba_job(project, Path(tmp) / "out-profiled")
        prof.disable()
    c = summary["counts"]
    print(f"calibration field (seed {seed}, blunders {blunders:g}): {c['images_adjusted']} images, "
          f"{c['observations_used']} measurements, {summary['snooping_rounds']} snooping rounds, "
          f"{c['observations_flagged']} flagged, sigma0 {summary['sigma0']:.4f}")
    print(f"field_ba_job: CPU {statistics.median(cpu):.2f} s, wall {statistics.median(wall):.2f} s "
          f"(medians of {repeats}; wall depends on the machine's load)\n")
    rows = stage_table(prof)
    print("| stage | calls | wall s (one run, no profiler; main thread) | wall s beside a Ceres solve (2nd thread) "
          "| CPU s (one run under cProfile) |")
    print("|---|---:|---:|---:|---:|")
    wall_of = {k: v[1] for k, v in wall_stages.items()}
    beside = {k: v[2] for k, v in wall_stages.items()}
    calls_of = {k: v[0] for k, v in wall_stages.items()}
    wall_of["other"] = wall_total - sum(wall_of.values())
    wall_of["total"] = wall_total
    for label, calls, ct in rows:
        b = beside.get(label, 0.0)
        print(f"| {label} | {calls_of.get(label, calls) or ''} | {wall_of[label]:.2f} | {f'{b:.2f}' if b else ''} "
              f"| {ct:.2f} |")
    solve = next(ct for label, _, ct in rows if label == "Ceres solve")
    wsolve = wall_stages["Ceres solve"][1]
    print(f"\ntotal / Ceres solve: wall {wall_total / wsolve:.1f}×, CPU under cProfile {rows[-1][2] / solve:.1f}× "
          "(issue 10's target: ≤ 2×; the profiler inflates the Python stages)\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--blunders", type=float, default=0.0, help="fraction of blunders (simulate --blunders)")
    ap.add_argument("--no-bal", action="store_true", help="skip the BAL comparison")
    args = ap.parse_args()

    from mmsba.ba.adjust import AdjustOptions, IntrinsicsGroups, solve_only
    from mmsba.ba.bal import plain_pycolmap_ba, read_bal, to_reconstruction

    field_benchmark(args.seed, args.blunders, args.repeats)
    if args.no_bal:
        return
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
