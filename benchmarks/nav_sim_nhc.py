"""Why the simulated cart's aided outage sigmas are conservative: the NHC sigma against the truth's
bounded sway. Per seed: the cart mission of nav_sim_outage.py (10-min outage, ZUPT at the stops + NHC),
the outage's pooled NEES/3 of position (forward, smoothed) and the mean (error/σ)² per axis E, N, U;
for the first seed the forward errors and sigmas per minute; and the truth's NHC violation (body
lateral and vertical velocity: RMS, as 10-s means, integrated).

    PYTHONPATH=. python benchmarks/nav_sim_nhc.py [--grade navigation] [--nhc 0.003 0.003] [--seeds 2]

``--seeds 0``: only the truth's violation (also by |yaw rate|: lateral on the straights vs in turns).
"""

from __future__ import annotations

import argparse

import numpy as np

from mmsba.nav.config import NavConfig
from mmsba.nav.evaluate import errors_against_truth
from mmsba.nav.pipeline import run_navigation
from mmsba.sim.gnss import nav_mission, simulate_gnss
from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

LEVER = (0.1, 0.2, -0.8)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grade", default="navigation", choices=sorted(IMU_GRADES))
    ap.add_argument("--nhc", type=float, nargs=2, default=(0.01, 0.03), help="NHC sigmas y, z (m/s)")
    ap.add_argument("--seeds", type=int, default=2)
    a = ap.parse_args(argv)
    m = nav_mission(outage_minutes=10.0, open_seconds=120.0)
    t0, t1 = m.outages[0]
    t = np.arange(t0, t1, 0.1)
    v = m.traj.velocity(t)
    vb = np.einsum("nji,nj->ni", m.traj.world_from_body(t), v)
    mov = np.linalg.norm(v, axis=1) > 0.05
    k = np.ones(100) / 100
    lo = [np.convolve(vb[:, i], k, "same") for i in (1, 2)]
    disp = np.cumsum(vb[:, 1:] * 0.1, 0)
    print(f"truth NHC violation (body y, z) in the outage: RMS {np.sqrt((vb[mov, 1:] ** 2).mean(0)) * 1e3} mm/s; "
          f"10-s means RMS {[float(np.sqrt((x[mov] ** 2).mean()) * 1e3) for x in lo]} mm/s; integrated RMS "
          f"{np.sqrt((disp ** 2).mean(0)) * 1e3} mm")
    wz = np.abs(m.traj.angular_rate_body(t)[:, 2])
    for lo, hi in ((0.0, 0.01), (0.01, 0.05), (0.05, 0.2), (0.2, 0.5), (0.5, np.inf)):
        sel = mov & (wz >= lo) & (wz < hi)
        print(f"  moving, |yaw rate| {lo}-{hi} rad/s ({sel.sum()} epochs): body y RMS "
              f"{np.sqrt((vb[sel, 1] ** 2).mean()) * 1e3:.2f} mm/s (mean {vb[sel, 1].mean() * 1e3:.2f}), "
              f"body z RMS {np.sqrt((vb[sel, 2] ** 2).mean()) * 1e3:.2f} mm/s")
    if a.seeds == 0:
        return 0
    imu0 = simulate_ideal_imu(m.traj, m.frame, 200.0)
    cfg = NavConfig(imu_grade=a.grade, lever_arm_antenna_m=LEVER, nhc_sigma_mps=tuple(a.nhc))
    acc = {"f": [], "s": [], "fz": [], "sz": []}
    for seed in range(a.seeds):
        imu, _ = add_imu_errors(imu0, IMU_GRADES[a.grade], seed=10 + seed)
        gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, outages=m.outages, seed=20 + seed)
        res = run_navigation(imu, gnss, cfg, static_windows=m.stops, detect_stops=False)
        for p, sol in (("f", res.forward), ("s", res.smoothed)):
            e = errors_against_truth(sol, m.traj, m.frame).window(t0, t1)
            acc[p].append(e.nees_pos.mean() / 3)
            acc[p + "z"].append(np.mean((e.pos / e.sigma_pos) ** 2, 0))
            if seed == 0 and p == "f":
                print("min into outage | forward error E, N, U (cm) | forward sigma E, N, U (cm)")
                for mk in np.arange(0, 11) * 60.0:
                    j = int(np.argmin(np.abs(e.t - (t0 + mk))))
                    print(f"{mk / 60:6.0f}          | {np.round(e.pos[j] * 100, 2)} |"
                          f" {np.round(e.sigma_pos[j] * 100, 2)}")
    print(f"{a.grade}, NHC {a.nhc} m/s, {a.seeds} seeds: NEES/3 position forward {np.mean(acc['f']):.2f}, smoothed "
          f"{np.mean(acc['s']):.2f}; mean (error/sigma)^2 E, N, U forward {np.round(np.mean(acc['fz'], 0), 2)}, "
          f"smoothed {np.round(np.mean(acc['sz'], 0), 2)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
