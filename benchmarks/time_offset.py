"""Camera–IMU time offset on the simulated kinematic calibration mission (issue 18).

Per seed: ``mmsba simulate --scenario calibration --mission kinematic --trigger-delay-ms D`` (in process,
true intrinsics, start values 5 cm / 0.5° off the truth, no field adjustment), then the one-step rig
adjustment three ways: no delay (offset not estimated), delay with the offset estimated, delay without it.
Prints the recovered offset with its sigma and, per camera, the lever-arm errors (body x = along track)
against the forward speed × delay the lever x absorbs when the offset is ignored; then the static stations
with the offset asked for ("auto": reported unobservable).

    PYTHONPATH=$PWD python benchmarks/time_offset.py --seeds 0-19 [--delay-ms 3] [--static] \
        [--results time_offset.jsonl] [--only-done] [--offset-only]
    PYTHONPATH=$PWD python benchmarks/time_offset.py --checks 0     # noise-free; POS values the truth

With ``--results`` every seed's figures are appended to a JSON-lines file as it finishes, and seeds
already there (same delay) are not run again: an interrupted pool goes on where it stopped.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy import stats

from mmsba.calibration.one_step import OneStepOptions, one_step
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import exp_so3
from mmsba.sim.field import ORIGIN
from mmsba.sim.missions import kinematic_calibration_mission
from mmsba.sim.scenario import SimOptions, run_simulation
from mmsba.trajectory import Trajectory


def seeds_of(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def calibrate(sim, mode: str, fixed_truth: bool = False):
    """One-step with the project's trajectory as prior (its error chain), or held fixed at the truth."""
    p = sim.project
    rot = exp_so3(np.radians([0.5, -0.3, 0.2]))
    start = {c: Rigid3(rot @ b.R, b.t + 0.05) for c, b in sim.rig.body_from_cam.items()}
    if fixed_truth:
        return one_step(p.cameras, p.images, p.observations, p.sigma_px(), p.control_points,
                        Trajectory(sim.true_trajectory, ORIGIN), start, OneStepOptions(pose="fixed"))
    return one_step(p.cameras, p.images, p.observations, p.sigma_px(), p.control_points,
                    Trajectory(p.trajectory, ORIGIN), start,
                    OneStepOptions(time_offset=mode, exposure_time_sigma_s=p.exposure_time_sigma_s),
                    chain=p.trajectory_cov)


def lever_errors(sim, r) -> np.ndarray:
    """(cameras, 3) lever-arm error (m, body FRD) and (cameras, 3) its sigma."""
    cams = sorted(r.calibration.cameras)
    e = np.array([r.calibration.cameras[c].lever_arm - sim.rig.body_from_cam[c].t for c in cams])
    s = np.array([r.calibration.cameras[c].sigma[:3] for c in cams])
    return e, s


def moving(sim) -> tuple[np.ndarray, np.ndarray]:
    """Mask of the exposures taken while the cart moves (body-x speed > 0.05 m/s) and every exposure's
    body-x (forward) speed, m/s: the along-track shift a delay makes per second."""
    tr = sim.mission.trajectory
    t = sim.mission.exposure_times
    v_body = np.einsum("kji,kj->ki", tr.world_from_body(t), tr.velocity(t))
    return v_body[:, 0] > 0.05, v_body[:, 0]


def jitter_mean(seed: int, jitter_s: float = SimOptions.trigger_jitter_s) -> float:
    """Mean trigger jitter (s; recorded − true exposure time, the delay aside) of the seed's exposures that
    move or turn (> 0.05 m/s or > 1°/s), the ones that carry the offset: the draw of
    mmsba.sim.scenario.run_simulation (``default_rng(seed + 53)``), checked against the simulation in
    :func:`run_seed`. A positive mean pulls the estimate below the delay by up to as much."""
    m = kinematic_calibration_mission(seed=seed)
    t, tr = m.exposure_times, m.trajectory
    v = np.einsum("kji,kj->ki", tr.world_from_body(t), tr.velocity(t))
    used = (np.linalg.norm(v, axis=1) > 0.05) | (np.linalg.norm(tr.angular_rate_body(t), axis=1) > np.radians(1))
    return float(np.random.default_rng(seed + 53).normal(0.0, jitter_s, len(t))[used].mean())


def run_seed(seed: int, delay: float, offset_only: bool = False, have: dict | None = None) -> dict:
    """The five one-step runs of one seed (``offset_only``: only the delayed mission with the offset
    estimated; ``have``: the seed's offset-only record, whose estimate is kept); lever errors (cameras, 3)
    in m, body FRD."""
    t0 = time.perf_counter()
    simd = run_simulation(SimOptions("calibration", seed=seed, exact_cameras=True, mission="kinematic",
                                     trigger_delay_s=delay))
    re = calibrate(simd, "estimate") if have is None else None
    m = simd.mission
    jm = jitter_mean(seed)
    t_rec = np.unique(simd.project.images.time)
    v = np.einsum("kji,kj->ki", m.trajectory.world_from_body(m.exposure_times), m.trajectory.velocity(m.exposure_times))
    used = ((np.linalg.norm(v, axis=1) > 0.05)
            | (np.linalg.norm(m.trajectory.angular_rate_body(m.exposure_times), axis=1) > np.radians(1)))
    # 1 µs: GPS seconds near 1.4e9 resolve 0.24 µs
    assert abs((t_rec - m.exposure_times + delay)[used].mean() - jm) < 1e-6, "jitter_mean: not the simulator's draw"
    runs = [("estimated", simd, re)] if re is not None else []
    if not offset_only:
        sim0 = run_simulation(SimOptions("calibration", seed=seed, exact_cameras=True, mission="kinematic"))
        runs += [("no_delay", sim0, calibrate(sim0, "off")), ("not_estimated", simd, calibrate(simd, "off")),
                 ("fixed_no_delay", sim0, calibrate(sim0, "off", True)),
                 ("fixed_delay", simd, calibrate(simd, "off", True))]
    mv, vx = moving(simd)
    est = ({"offset_s": re.time_offset_s, "offset_sigma_s": re.time_offset_sigma_s,
            "z": (re.time_offset_s - delay) / re.time_offset_sigma_s, "sigma0": re.sigma0} if re is not None else
           {k: have[k] for k in ("offset_s", "offset_sigma_s", "z", "sigma0")})
    errs = {k: lever_errors(sm, r)[0].tolist() for k, sm, r in runs}
    if re is None:
        errs["estimated"] = have["lever_error_m"]["estimated"]
    return {"seed": seed, "delay_s": delay, "exposures": len(simd.mission.exposure_times), **est,
            "speed_all_mps": float(vx.mean()), "speed_moving_mps": float(vx[mv].mean()),
            "moving": int(mv.sum()), "jitter_mean_s": jm, "lever_error_m": errs,
            "offset_only": offset_only, "time_s": time.perf_counter() - t0 + (have or {}).get("time_s", 0.0)}


FULL = ("no_delay", "estimated", "not_estimated", "fixed_no_delay", "fixed_delay")


def is_full(r: dict) -> bool:
    return all(k in r["lever_error_m"] for k in FULL)


def row(r: dict) -> str:
    e = {k: np.asarray(v) for k, v in r["lever_error_m"].items()}
    if not is_full(r):
        e |= {k: np.full_like(e["estimated"], np.nan) for k in FULL if k not in e}

    def yz(a):
        return np.sqrt(np.mean(a[:, 1:] ** 2)) * 1e3

    return (f"| {r['seed']} | {r['exposures']} | {r['offset_s'] * 1e3:.3f} ± {r['offset_sigma_s'] * 1e3:.3f} | "
            f"{r['z']:+.2f} | {r.get('jitter_mean_s', jitter_mean(r['seed'])) * 1e3:+.3f} | "
            f"{r['speed_moving_mps']:.3f} | {r['speed_moving_mps'] * r['delay_s'] * 1e3:.2f} | "
            + " | ".join(f"{e[k][:, 0].mean() * 1e3:+.2f}" for k in ("no_delay", "estimated", "not_estimated"))
            + f" | {yz(e['no_delay']):.2f} / {yz(e['estimated']):.2f} / {yz(e['not_estimated']):.2f} | "
            f"{e['fixed_no_delay'][:, 0].mean() * 1e3:+.2f} / {e['fixed_delay'][:, 0].mean() * 1e3:+.2f} | "
            f"{r['time_s']:.0f} |")


HEADER = ("| seed | exposures | offset (ms) ± sigma | z | mean jitter of the moving or turning exposures (ms) | "
          "mean forward speed of the moving exposures (m/s) | "
          "speed × delay (mm) | lever x error, no delay (mm) | delay, estimated (mm) | delay, not estimated (mm) | "
          "lever y, z RMS error no delay / estimated / not (mm) | true trajectory held fixed: lever x error, "
          "no delay / delay (mm) | s |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def summary(results: list[dict]) -> str:
    n = len(results)
    z = np.array([r["z"] for r in results])
    sig = np.array([r["offset_sigma_s"] for r in results])
    off = np.array([r["offset_s"] for r in results])
    delay = results[0]["delay_s"]
    lo, hi = stats.chi2.ppf([0.025, 0.975], n)
    ss = float(np.sum(z**2))
    inside = int(np.sum(np.abs(z) < 3))
    blo = stats.beta.ppf(0.025, inside, n - inside + 1) if inside > 0 else 0.0
    bhi = stats.beta.ppf(0.975, inside + 1, n - inside) if inside < n else 1.0
    full = [r for r in results if is_full(r)]
    e = {k: np.concatenate([np.asarray(r["lever_error_m"][k]) for r in full]) for k in FULL} if full else {}

    def rms(k):
        return ", ".join(f"{v:.2f}" for v in np.sqrt((e[k] ** 2).mean(0)) * 1e3)

    shift = np.array([np.mean(np.asarray(r["lever_error_m"]["not_estimated"])[:, 0]
                              - np.asarray(r["lever_error_m"]["no_delay"])[:, 0]) for r in full])
    fixed = np.array([np.mean(np.asarray(r["lever_error_m"]["fixed_delay"])[:, 0]
                              - np.asarray(r["lever_error_m"]["fixed_no_delay"])[:, 0]) for r in full])
    vd = np.array([r["speed_moving_mps"] for r in full]) * delay
    out = [
        f"\noffset over {n} seeds: mean {off.mean() * 1e3:.3f} ms (true {delay * 1e3:g}; standard error "
        f"{off.std(ddof=1) / np.sqrt(n) * 1e3:.3f} ms), sigma {sig.min() * 1e3:.3f}–{sig.max() * 1e3:.3f} ms "
        f"(mean {sig.mean() * 1e3:.3f}); z mean {z.mean():+.2f} (±{1 / np.sqrt(n):.2f} if the sigma is honest), "
        f"RMS z {np.sqrt(ss / n):.2f} (95 % chi-square interval of the true RMS z "
        f"{np.sqrt(ss / hi):.2f}–{np.sqrt(ss / lo):.2f}); |z| < 3 in {inside} of {n} "
        f"(95 % binomial {blo:.2f}–{bhi:.2f}); sigma <= 0.5 ms in {int(np.sum(sig <= 5e-4))} of {n}",
    ]
    # the trigger jitter the seeds drew: the estimate's error against the mean jitter of the exposures that carry
    # the offset (jitter_mean); the intercept is what is left when the seeds' jitter averages to zero
    jm = np.array([r.get("jitter_mean_s", jitter_mean(r["seed"])) for r in results])
    dev = off - delay
    slope, icept = np.polyfit(jm, dev, 1)
    res = dev - (slope * jm + icept)
    se = (np.sqrt(np.sum(res**2) / (n - 2) * (1 / n + jm.mean() ** 2 / np.sum((jm - jm.mean()) ** 2))) if n > 2
          else np.nan)
    out += [f"trigger jitter drawn by the seeds, mean over the moving or turning exposures: {jm.mean() * 1e3:+.3f} ms "
            f"(±{jm.std(ddof=1) / np.sqrt(n) * 1e3:.3f}); estimate − delay = {slope:+.2f} × mean jitter "
            f"{icept * 1e3:+.3f} ms (± {se * 1e3:.3f} ms: the estimator's own bias at zero mean jitter), "
            f"correlation {np.corrcoef(jm, dev)[0, 1]:.2f}"]
    if not full:
        return "\n".join(out + ["lever arms: no seed with all five runs (--offset-only)"])
    out += [
        f"lever arms over the {len(full)} seeds with all five runs ({', '.join(str(r['seed']) for r in full)}):",
        "lever x, y, z RMS error over seeds × cameras (mm): "
        f"no delay {rms('no_delay')}; delay estimated {rms('estimated')}; not estimated {rms('not_estimated')}",
        f"not estimated, filter-made trajectory as prior: lever x shift (not estimated − no delay) "
        f"{shift.mean() * 1e3:+.2f} mm mean over seeds (seed range {shift.min() * 1e3:+.2f} to "
        f"{shift.max() * 1e3:+.2f})",
        f"not estimated, true trajectory held fixed: lever x shift (delay − no delay) {fixed.mean() * 1e3:+.2f} mm "
        f"(seed range {fixed.min() * 1e3:+.2f} to {fixed.max() * 1e3:+.2f}); mean speed of the moving exposures × "
        f"delay {vd.mean() * 1e3:.2f} mm",
        f"time per seed {np.mean([r['time_s'] for r in results]):.0f} s",
    ]
    return "\n".join(out)


def checks(seed: int, delay: float) -> None:
    """Where an offset error could come from, on one seed: (1) noise-free (image points, surveyed coordinates,
    POS values and exposure times the truth, every stated sigma kept): what is left is the model's own error
    (first order nav(t) + ṗ δ, the ±20 ms central-difference rate on curves and turns, how the simulator
    applies the delay against how the estimator reads it); (2) the POS values replaced by the truth (its
    sigmas and error chain kept), image noise and trigger jitter as drawn: the navigation's errors (the
    smoother's lag among them) taken out."""
    from dataclasses import replace

    sim = run_simulation(SimOptions("calibration", seed=seed, exact_cameras=True, mission="kinematic",
                                    trigger_delay_s=delay, noise_free=True))
    r = calibrate(sim, "estimate")
    print(f"seed {seed} noise-free: offset {r.time_offset_s * 1e3:.4f} ms (delay {delay * 1e3:g} ms)", flush=True)
    sim = run_simulation(SimOptions("calibration", seed=seed, exact_cameras=True, mission="kinematic",
                                    trigger_delay_s=delay))
    p, tr = sim.project, sim.true_trajectory
    pos = replace(p.trajectory, lat_deg=tr.lat_deg.copy(), lon_deg=tr.lon_deg.copy(), h=tr.h.copy(), rpy=tr.rpy.copy())
    tc = p.trajectory_cov
    tt = np.clip(tc.t, pos.time[0], pos.time[-1])
    sim.project = replace(p, trajectory=pos,
                          trajectory_cov=replace(tc, r_ecef=ORIGIN.ecef_from_enu(Trajectory(pos, ORIGIN)._pos(tt))))
    r = calibrate(sim, "estimate")
    print(f"seed {seed} POS values the truth: offset {r.time_offset_s * 1e3:.3f} ± "
          f"{r.time_offset_sigma_s * 1e3:.3f} ms "
          f"(z {(r.time_offset_s - delay) / r.time_offset_sigma_s:+.2f}); mean jitter of the moving or turning "
          f"exposures {jitter_mean(seed) * 1e3:+.3f} ms", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--delay-ms", type=float, default=3.0)
    ap.add_argument("--static", action="store_true", help="also the static stations (offset asked for: auto)")
    ap.add_argument("--results", type=Path, default=None,
                    help="JSON lines file: per-seed results appended as they finish; seeds already in it are not rerun")
    ap.add_argument("--only-done", action="store_true", help="summarize the seeds already in --results, run none")
    ap.add_argument("--offset-only", action="store_true",
                    help="per seed only the delayed mission with the offset estimated (no lever-arm comparison); "
                         "a later run without it completes those seeds")
    ap.add_argument("--checks", type=int, default=None, metavar="SEED",
                    help="only the checks of where an offset error comes from, on SEED (noise-free; POS the truth)")
    a = ap.parse_args()
    delay = a.delay_ms * 1e-3
    if a.checks is not None:
        checks(a.checks, delay)
        return
    done = {}
    if a.results and a.results.is_file():
        for n, line in enumerate(a.results.read_text().splitlines(), 1):
            if line.strip():
                try:
                    r = json.loads(line)
                except json.JSONDecodeError as err:
                    raise SystemExit(f"{a.results}:{n}: not a JSON line ({err})") from None
                if abs(r["delay_s"] - delay) < 1e-12 and (r["seed"] not in done or is_full(r)):
                    done[r["seed"]] = r  # a seed's full record supersedes its offset-only one
    print(HEADER)
    results = []
    for seed in seeds_of(a.seeds):
        if seed in done and (is_full(done[seed]) or a.offset_only or a.only_done):
            r = done[seed]
        elif a.only_done:
            continue
        else:
            r = run_seed(seed, delay, a.offset_only, done.get(seed))
            if a.results:
                with open(a.results, "a") as f:
                    f.write(json.dumps(r) + "\n")
        results.append(r)
        print(row(r), flush=True)
    if results:
        print(summary(results))
    if a.static:
        sim = run_simulation(SimOptions("calibration", seed=0, exact_cameras=True, trigger_delay_s=delay))
        r = calibrate(sim, "auto")
        print(f"\nstatic stations (seed 0, {len(sim.mission.exposure_times)} exposures), auto: offset "
              f"{r.time_offset_s}; {r.time_offset_note}")


if __name__ == "__main__":
    main()
