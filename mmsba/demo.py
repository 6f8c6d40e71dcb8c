"""The demo pipeline: every stage that exists so far, on simulated data, into one output folder.

Stages: simulate the calibration-field mission and the survey mission (10-minute indoor GNSS
outage), then check both against their truth (re-projection of every measurement from the written
files; POS errors against the stated sigmas). Later stages append themselves to ``STAGES``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_json, write_text
from mmsba.provenance import record_run


@dataclass
class DemoContext:
    out: Path
    seed: int
    results: dict


def _simulate(ctx: DemoContext, scenario: str, **opts) -> None:
    from mmsba.sim.scenario import simulate

    sim, proj, truth = simulate(scenario, ctx.seed, ctx.out / scenario, **opts)
    ctx.results[scenario] = {"project": str(proj), "truth": str(truth), "images": len(sim.project.images),
                             "measurements": len(sim.project.observations),
                             "points": len(sim.project.control_points),
                             "outages_s": [o[1] - o[0] for o in sim.mission.outages]}


def _check(ctx: DemoContext, scenario: str) -> None:
    from mmsba.io.trajectory import read_trajectory
    from mmsba.sim.checks import reprojection_residuals

    r = ctx.results[scenario]
    res = reprojection_residuals(r["project"], r["truth"])
    pos = read_trajectory(Path(r["project"]) / "trajectory.csv")
    from mmsba.io.csvtable import read_csv

    err = read_csv(Path(r["truth"]) / "pos_errors.csv", ["dE", "dN", "dU"]).numbers(["dE", "dN", "dU"])
    z = err / pos.sigma_enu
    r["reprojection_rms_px"] = float(np.sqrt(np.mean(res**2)))
    r["pos_error_rms_m"] = np.sqrt(np.mean(err**2, axis=0)).tolist()
    r["pos_error_max_m"] = np.abs(err).max(axis=0).tolist()
    r["pos_normalized_rms"] = np.sqrt(np.mean(z**2, axis=0)).tolist()


STAGES: list[tuple[str, Callable[[DemoContext], None]]] = [
    ("simulate calibration mission", lambda c: _simulate(c, "calibration")),
    ("check calibration data against truth", lambda c: _check(c, "calibration")),
    ("simulate survey mission (10 min indoors)", lambda c: _simulate(c, "survey")),
    ("check survey data against truth", lambda c: _check(c, "survey")),
]


def summary_markdown(results: dict) -> str:
    lines = ["# mmsba demo", "", "| data set | images | measurements | points | re-projection RMS (px) | "
             "POS error RMS E/N/U (m) | POS error / stated sigma (RMS) |", "|---|---|---|---|---|---|---|"]
    for name in ("calibration", "survey"):
        r = results.get(name)
        if not r or "reprojection_rms_px" not in r:
            continue
        lines.append(f"| {name} | {r['images']} | {r['measurements']} | {r['points']} | "
                     f"{r['reprojection_rms_px']:.3f} | {' / '.join(f'{v:.3f}' for v in r['pos_error_rms_m'])} | "
                     f"{' / '.join(f'{v:.2f}' for v in r['pos_normalized_rms'])} |")
    return "\n".join(lines) + "\n"


def run_demo(out: str | Path, seed: int = 0, on_stage: Callable[[int, int, str], None] | None = None) -> dict:
    """Run every stage into ``out``; ``on_stage(i, n, name)`` is called before each stage."""
    ctx = DemoContext(Path(out), seed, {})
    ctx.out.mkdir(parents=True, exist_ok=True)
    for i, (name, stage) in enumerate(STAGES):
        if on_stage:
            on_stage(i, len(STAGES), name)
        stage(ctx)
    write_json(ctx.out / "summary.json", ctx.results)
    write_text(ctx.out / "summary.md", summary_markdown(ctx.results))
    record_run(ctx.out, "demo", {"seed": seed})
    return ctx.results
