"""Simulated cart survey with a 10-minute GNSS outage: forward and smoothed position and attitude
errors against the truth through the outage (table + plot), normalised errors / NEES, and the
simulator's POS error model (mmsba.sim.pos_error) against what this filter delivers.

    PYTHONPATH=. python benchmarks/nav_sim_outage.py [--grade navigation] [--seeds 20] [--out DIR]

Two aiding set-ups are run on the same data: "cart" (ZUPT/ZARU at the stops + NHC, the default) and
"ins-only" (no ZUPT/NHC: the free inertial coast of the paper's Fig. 1).

Filter set-up for the simulated cart (docs/nav.md, "Simulated outage: honest sigmas"): ZUPT sigma
``--zupt-sigma`` 1 mm/s (the cart at rest does not move; the library default 5 mm/s is for a vehicle
idling with its engine running); alignment ``static`` (gyrocompassing) for the navigation and tactical
grades, ``motion`` (heading from the GNSS track) for MEMS, whose 100 deg/h gyro bias is 7x the earth
rate's horizontal component here (a gyrocompass heading sigma of ~400 deg). Pooled NEES/3 = the mean
over seeds of each seed's mean position NEES/3 over the outage; [chi2 90 %] = the interval an honest
filter's pooled value falls in if each seed gave one independent 3-dof sample (its errors are
correlated through the outage, so this is the widest fair interval); [boot 90 %] = bootstrap over seeds.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from mmsba.nav.config import NavConfig
from mmsba.nav.evaluate import errors_against_truth
from mmsba.nav.output import write_json_summary
from mmsba.nav.pipeline import run_navigation
from mmsba.sim.gnss import nav_mission, simulate_gnss
from mmsba.sim.imu import IMU_GRADES, add_imu_errors, simulate_ideal_imu

LEVER = (0.1, 0.2, -0.8)


def pos_model_peaks():
    """Peak outage sigmas of the simulator's POS error model for a 10-minute outage (E, N, U m; roll,
    pitch, heading deg); falls back to its documented defaults when the module is not on this branch."""
    try:
        from mmsba.sim.pos_error import PosErrorModel

        m = PosErrorModel()
        return np.array(m.outage_peak_pos), np.degrees(m.outage_peak_att)
    except ImportError:
        return np.array([5.0, 5.0, 1.5]), np.array([0.02, 0.02, 0.1])


def pooled_interval(per_seed) -> str:
    """Pooled NEES/3 over seeds with the chi-square 90 % interval of an honest filter (one 3-dof sample
    per seed) and a bootstrap 90 % interval over the seeds."""
    from mmsba.stats import chi2_quantile

    x = np.asarray(per_seed, float)
    dof = 3 * len(x)
    lo, hi = chi2_quantile(0.05, dof) / dof, chi2_quantile(0.95, dof) / dof
    bs = np.random.default_rng(0).choice(x, (2000, len(x))).mean(1)
    return (f"{x.mean():.2f} [chi2 90 % {lo:.2f}, {hi:.2f}] [boot 90 % {np.quantile(bs, 0.05):.2f}, "
            f"{np.quantile(bs, 0.95):.2f}]")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grade", default="navigation", choices=sorted(IMU_GRADES))
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--zupt-sigma", type=float, default=0.001, help="ZUPT sigma (m/s)")
    ap.add_argument("--alignment", choices=("static", "motion"), default=None,
                    help="default: motion for mems, static otherwise")
    ap.add_argument("--setups", nargs="+", default=["cart", "ins-only"], choices=("cart", "ins-only"))
    ap.add_argument("--nhc", type=float, nargs=2, default=NavConfig.nhc_sigma_mps,
                    help="NHC sigmas y, z (m/s); default the library's (0.02, 0.03)")
    ap.add_argument("--nhc-gate", type=float, default=9.21, help="NHC chi-square gate (0: none)")
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    a = ap.parse_args(argv)
    m = nav_mission(outage_minutes=10.0, open_seconds=120.0)
    t0, t1 = m.outages[0]
    imu0 = simulate_ideal_imu(m.traj, m.frame, 200.0)
    align = a.alignment or ("motion" if a.grade == "mems" else "static")
    base = NavConfig(imu_grade=a.grade, lever_arm_antenna_m=LEVER, nhc_sigma_mps=tuple(a.nhc),
                     nhc_gate_chi2=a.nhc_gate, zupt_sigma_mps=a.zupt_sigma, alignment=align,
                     align_motion_speed_mps=1.0)
    setups = {"cart": (base, m.stops), "ins-only": (dataclasses.replace(base, nhc=False), [])}
    setups = {k: v for k, v in setups.items() if k in a.setups}
    print(f"{a.grade}: alignment {align}, ZUPT sigma {a.zupt_sigma} m/s, NHC {a.nhc} m/s, {a.seeds} seeds")
    marks = np.arange(0, 11) * 60.0
    results, curves = {}, {}
    for name, (cfg, stops) in setups.items():
        acc = {k: [] for k in ("f_pos", "s_pos", "f_att", "s_att", "f_zp", "s_zp", "f_za", "s_za",
                               "f_nees_p", "s_nees_p", "f_nees_a", "s_nees_a", "s_sig_p", "s_sig_a")}
        for seed in range(a.seeds):
            imu, _ = add_imu_errors(imu0, IMU_GRADES[a.grade], seed=10 + seed)
            gnss, _ = simulate_gnss(m.traj, m.frame, LEVER, outages=m.outages, seed=20 + seed)
            # ZUPT/ZARU only where the mission stops; in "ins-only" also none inside the outage
            st = stops if stops else [w for w in m.stops if w[1] < t0 or w[0] > t1]
            res = run_navigation(imu, gnss, cfg, static_windows=st, detect_stops=False)
            ef = errors_against_truth(res.forward, m.traj, m.frame).window(t0, t1)
            es = errors_against_truth(res.smoothed, m.traj, m.frame).window(t0, t1)
            for p, e in (("f", ef), ("s", es)):
                acc[p + "_pos"].append(e.pos)
                acc[p + "_att"].append(e.att)
                acc[p + "_zp"].append(e.pos / e.sigma_pos)
                acc[p + "_za"].append(e.att / e.sigma_att)
                acc[p + "_nees_p"].append(e.nees_pos.mean() / 3)
                acc[p + "_nees_a"].append(e.nees_att.mean() / 3)
            acc["s_sig_p"].append(es.sigma_pos)
            acc["s_sig_a"].append(es.sigma_att)
            if seed == 0:
                curves[name] = (ef, es)
        results[name] = acc
        print(f"\n=== {a.grade} grade, {name}: 10-min outage ({t1 - t0:.0f} s), {a.seeds} seeds ===")
        ef, es = curves[name]
        print("min into outage | forward E, N, U (m)      heading (deg) | smoothed E, N, U (m)     "
              "heading (deg) | smoothed sigma E, N, U (m)")
        for mk in marks:
            k = int(np.argmin(np.abs(ef.t - (t0 + mk))))
            print(f"{mk / 60:6.0f}          | {ef.pos[k, 0]:7.3f} {ef.pos[k, 1]:7.3f} {ef.pos[k, 2]:7.3f}"
                  f"   {np.degrees(ef.att[k, 2]):8.4f}     | {es.pos[k, 0]:7.3f} {es.pos[k, 1]:7.3f}"
                  f" {es.pos[k, 2]:7.3f}  {np.degrees(es.att[k, 2]):8.4f}     | "
                  f"{es.sigma_pos[k, 0]:6.3f} {es.sigma_pos[k, 1]:6.3f} {es.sigma_pos[k, 2]:6.3f}")
        for p, lab in (("f", "forward "), ("s", "smoothed")):
            P = np.vstack(acc[p + "_pos"])
            A = np.degrees(np.vstack(acc[p + "_att"]))
            hz = np.linalg.norm(P[:, :2], axis=1)
            zp = np.sqrt(np.mean(np.vstack(acc[p + "_zp"]) ** 2, axis=0))
            za = np.sqrt(np.mean(np.vstack(acc[p + "_za"]) ** 2, axis=0))
            print(f"{lab}: horizontal max {hz.max():.3f} m RMS {np.sqrt(np.mean(hz**2)):.3f} m; U max "
                  f"{np.abs(P[:, 2]).max():.3f} m; roll/pitch/heading max {np.abs(A).max(0).round(4)} deg, "
                  f"RMS {np.sqrt(np.mean(A**2, 0)).round(4)} deg")
            print(f"          RMS normalised error pos E,N,U {zp.round(2)} att r,p,h {za.round(2)}; "
                  f"NEES/3 pos {np.mean(acc[p + '_nees_p']):.2f} att {np.mean(acc[p + '_nees_a']):.2f}")
            mz2 = np.mean([np.mean(z**2, 0) for z in acc[p + "_zp"]], 0)
            print(f"          pooled NEES/3 pos {pooled_interval(acc[p + '_nees_p'])}; att "
                  f"{pooled_interval(acc[p + '_nees_a'])}; mean (error/sigma)^2 E, N, U {mz2.round(2)}")
        sp = np.vstack(acc["s_sig_p"]).max(0)
        sa = np.degrees(np.vstack(acc["s_sig_a"]).max(0))
        pk_p, pk_a = pos_model_peaks()
        print(f"POS error model (mmsba.sim.pos_error) peak sigmas at a 10-min outage: pos {pk_p} m, att "
              f"{pk_a} deg; this filter's smoothed peak sigmas: pos {sp.round(3)} m, att {sa.round(4)} deg")
    a.out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for name, acc in results.items():
        summary[name] = {k: float(np.mean(v)) for k, v in acc.items() if k.endswith(("nees_p", "nees_a"))}
        for p in ("f", "s"):
            P = np.vstack(acc[p + "_pos"])
            hz = np.linalg.norm(P[:, :2], axis=1)
            summary[name][p + "_h_max_m"] = float(hz.max())
            summary[name][p + "_h_rms_m"] = float(np.sqrt(np.mean(hz**2)))
    write_json_summary(a.out / f"nav_sim_outage_{a.grade}.json", summary)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return 0
    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    for col, name in enumerate(curves):
        ef, es = curves[name]
        tm = (ef.t - t0) / 60
        ax = axes[0, col]
        for e, lab, c in ((ef, "forward", "C0"), (es, "smoothed", "C1")):
            ax.plot(tm, np.linalg.norm(e.pos[:, :2], axis=1), c, label=f"{lab} |horizontal error|")
            ax.plot(tm, np.linalg.norm(e.sigma_pos[:, :2], axis=1), c + "--", label=f"{lab} horizontal sigma")
        ax.set_title(f"{a.grade}, {name}: position")
        ax.set_xlabel("minutes into the outage")
        ax.set_ylabel("m")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax = axes[1, col]
        for e, lab, c in ((ef, "forward", "C0"), (es, "smoothed", "C1")):
            ax.plot(tm, np.degrees(e.att[:, 2]), c, label=f"{lab} heading error")
            ax.plot(tm, 2 * np.degrees(e.sigma_att[:, 2]), c + "--", label=f"{lab} 2 sigma")
            ax.plot(tm, -2 * np.degrees(e.sigma_att[:, 2]), c + "--")
        ax.set_xlabel("minutes into the outage")
        ax.set_ylabel("deg")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = a.out / f"nav_sim_outage_{a.grade}.png"
    fig.savefig(path, dpi=110)
    print(f"\nplot: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
