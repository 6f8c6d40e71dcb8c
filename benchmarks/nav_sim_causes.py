"""Causes of the simulated outage's NEES (docs/nav.md, "Honest sigmas in the simulated outage"): the cart
mission of nav_sim_outage.py with error sources of the *simulated* IMU switched off (``--truth-zero``,
ImuGrade fields set to 0 in add_imu_errors only: the filter keeps the full grade) and filter overrides
(``--cfg``, NavConfig fields as a Python dict literal). Per seed and pooled: position NEES/3 and the mean
(error/sigma)^2 E, N, U over the outage, forward and smoothed; attitude NEES/3; ``--timeline``: seed 0's
errors and sigmas every 30 s.

    PYTHONPATH=. python benchmarks/nav_sim_causes.py --grade mems --seeds 6 \
        --cfg "dict(alignment='motion', align_motion_speed_mps=1.0)" [--truth-zero gyro_bias_gm,accel_bias_gm]
"""

from __future__ import annotations

import argparse
import ast
import dataclasses

import numpy as np

from mmsba.nav.config import NavConfig
from mmsba.nav.evaluate import errors_against_truth
from mmsba.nav.pipeline import run_navigation
from mmsba.sim.gnss import nav_mission, simulate_gnss
from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

LEVER = (0.1, 0.2, -0.8)


def _cfg_overrides(text: str) -> dict:
    if not text:
        return {}
    node = ast.parse(text, mode="eval").body
    if not (isinstance(node, ast.Call) and getattr(node.func, "id", "") == "dict" and not node.args):
        raise SystemExit("--cfg must be dict(key=value, ...)")
    return {kw.arg: ast.literal_eval(kw.value) for kw in node.keywords}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grade", default="mems", choices=sorted(IMU_GRADES))
    ap.add_argument("--truth-zero", default="", help="comma-separated ImuGrade fields set to 0 in the simulation")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--cfg", default="", help="NavConfig overrides, e.g. \"dict(zupt_sigma_mps=0.001)\"")
    ap.add_argument("--timeline", action="store_true")
    a = ap.parse_args(argv)
    m = nav_mission(outage_minutes=10.0, open_seconds=120.0)
    t0, t1 = m.outages[0]
    imu0 = simulate_ideal_imu(m.traj, m.frame, 200.0)
    truth = dataclasses.replace(IMU_GRADES[a.grade], **{k: 0.0 for k in a.truth_zero.split(",") if k})
    cfg = NavConfig(**({"imu_grade": a.grade, "lever_arm_antenna_m": LEVER, "nhc_sigma_mps": (0.01, 0.03)}
                       | _cfg_overrides(a.cfg)))
    out = {k: [] for k in ("f", "s", "fz", "sz", "fa", "sa")}
    for seed in range(a.seed0, a.seed0 + a.seeds):
        imu, _ = add_imu_errors(imu0, truth, seed=10 + seed)
        gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, outages=m.outages, seed=20 + seed)
        res = run_navigation(imu, gnss, cfg, static_windows=m.stops, detect_stops=False)
        for p, sol in (("f", res.forward), ("s", res.smoothed)):
            e = errors_against_truth(sol, m.traj, m.frame).window(t0, t1)
            out[p].append(e.nees_pos.mean() / 3)
            out[p + "z"].append(np.mean((e.pos / e.sigma_pos) ** 2, 0))
            out[p + "a"].append(e.nees_att.mean() / 3)
            if a.timeline and seed == a.seed0:
                print(f"{'forward' if p == 'f' else 'smoothed'}: min | error E, N, U (cm) | sigma (cm) | "
                      "error roll, pitch, heading (deg) | sigma (deg)")
                for mk in np.arange(0, 10.5, 0.5) * 60:
                    j = int(np.argmin(np.abs(e.t - (t0 + mk))))
                    print(f"{mk / 60:5.1f} {np.round(e.pos[j] * 100, 1)} {np.round(e.sigma_pos[j] * 100, 1)} "
                          f"{np.round(np.degrees(e.att[j]), 4)} {np.round(np.degrees(e.sigma_att[j]), 4)}")
        print(f"seed {seed}: NEES/3 pos forward {out['f'][-1]:.2f} smoothed {out['s'][-1]:.2f}; (error/sigma)^2 "
              f"forward {np.round(out['fz'][-1], 2)} smoothed {np.round(out['sz'][-1], 2)}; att NEES/3 forward "
              f"{out['fa'][-1]:.2f} smoothed {out['sa'][-1]:.2f}", flush=True)
    print(f"{a.grade}, truth without [{a.truth_zero}], cfg [{a.cfg}], seeds {a.seed0}-{a.seed0 + a.seeds - 1}: "
          f"NEES/3 pos forward {np.mean(out['f']):.2f} smoothed {np.mean(out['s']):.2f}; (error/sigma)^2 E, N, U "
          f"forward {np.round(np.mean(out['fz'], 0), 2)} smoothed {np.round(np.mean(out['sz'], 0), 2)}; att "
          f"forward {np.mean(out['fa']):.2f} smoothed {np.mean(out['sa']):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
