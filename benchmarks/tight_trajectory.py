"""Tight feedback's trajectory through the outage, per seed and control network (docs/nav.md, "Re-acquisition
after long gaps"): the survey scenario (tactical, control groups every ~10 m, thinned), a stand-in calibration
(2 mm / 0.02°) and the true intrinsics, navigation with every control-point measurement as an image update
(``mmsba nav --image-updates``), and the smoothed (and forward) trajectory against the truth inside the GNSS
outage: 3D RMS, max, NEES per E/N/U axis; measurements applied / rejected, exposures re-linearised and
exposures rejected because no linearisation was found.

    PYTHONPATH=. python benchmarks/tight_trajectory.py --seeds 0-5 --networks 10,20,50,100,sparse
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pymap3d

from mmsba.georef.stand_in import write_stand_in_calibration
from mmsba.io.project import load_project
from mmsba.nav.image_updates import build_image_updates
from mmsba.nav.pipeline import navigate_files
from mmsba.pipelines.feedback import nav_config, raw_nav_files, sparse_control, thin_control
from mmsba.sim.scenario import simulate


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def outage_errors(traj_csv: Path, truth_csv: Path, window: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """ENU errors (m) and their stated sigmas of trajectory.csv against the true trajectory inside ``window``."""
    a = np.loadtxt(traj_csv, delimiter=",", skiprows=1)
    b = np.loadtxt(truth_csv, delimiter=",", skiprows=1)
    a = a[(a[:, 0] > window[0]) & (a[:, 0] < window[1])]
    lat, lon, h = (np.interp(a[:, 0], b[:, 0], b[:, j]) for j in (1, 2, 3))
    e = np.column_stack(pymap3d.geodetic2enu(a[:, 1], a[:, 2], a[:, 3], lat, lon, h))
    return e, a[:, 7:10]


def run(seed: int, networks: list[str], grade: str, minutes: float, work: Path) -> list[dict]:
    _, proj, truth = simulate("survey", seed, work / "sim", indoor_minutes=minutes, sensors={"imu_grade": grade},
                              control_spacing_m=10.0)
    cal = write_stand_in_calibration(truth / "calibration.json", work / "calibration.json", sigma_lever_m=0.002,
                                     sigma_boresight_deg=0.02, seed=10 + seed)
    p0 = load_project(proj)
    imu, gnss = raw_nav_files(p0)
    (o0, o1), = json.loads((truth / "scenario.json").read_text())["gnss_outages"]
    rows = []
    for net in networks:
        cps = sparse_control(p0) if net == "sparse" else thin_control(p0.control_points, float(net))
        p = replace(p0, control_points=cps)
        u = build_image_updates(p, cal, truth / "cameras.json")
        out = work / f"nav-{net}"
        out.mkdir()
        t0 = time.perf_counter()
        s = navigate_files(imu, gnss, nav_config(p), out / "trajectory.csv", image_updates=u, chain_rate_hz=None)
        row = {"seed": seed, "network": net, "given": s["image_updates_given"], "applied": s["image_updates"],
               "rejected": s["image_updates_rejected"], "refits": len(s["image_refits"]),
               "refits_failed": len(s["image_refits_failed"]), "time_s": time.perf_counter() - t0}
        for kind, f in (("smoothed", "trajectory.csv"), ("forward", "trajectory_forward.csv")):
            e, sig = outage_errors(out / f, truth / "trajectory.csv", (o0, o1))
            row[kind] = {"rms3d": float(np.sqrt(np.mean(np.sum(e**2, 1)))), "max": float(np.abs(e).max()),
                         "nees_axis": np.mean((e / sig) ** 2, axis=0).tolist()}
        rows.append(row)
        sm = row["smoothed"]
        print(f"seed {seed} {net:>6}: RMS {sm['rms3d']:.3f} m, max {sm['max']:.3f}, NEES E/N/U "
              f"{'/'.join(f'{v:.2f}' for v in sm['nees_axis'])}; applied {row['applied']}/{row['given']}, "
              f"re-linearised {row['refits']}, exposures rejected {row['refits_failed']}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0-5", help="e.g. 0-5 or 1,3,7")
    ap.add_argument("--networks", default="10,20,50,100,sparse")
    ap.add_argument("--grade", default="tactical", choices=("navigation", "tactical", "mems"))
    ap.add_argument("--indoor-minutes", type=float, default=1.0)
    args = ap.parse_args()
    nets = args.networks.split(",")
    rows = []
    for seed in _seeds(args.seeds):
        with tempfile.TemporaryDirectory() as tmp:
            rows += run(seed, nets, args.grade, args.indoor_minutes, Path(tmp))
    print("\n| network | seeds | outage 3D RMS per seed (m) | mean NEES E/N/U (smoothed) | forward mean NEES E/N/U |"
          " exposures rejected |")
    print("|---|---|---|---|---|---|")
    for net in nets:
        r = [x for x in rows if x["network"] == net]
        rms = "/".join(f"{x['smoothed']['rms3d']:.3f}" for x in r)
        ne = np.mean([x["smoothed"]["nees_axis"] for x in r], axis=0)
        nf = np.mean([x["forward"]["nees_axis"] for x in r], axis=0)
        print(f"| {net} | {len(r)} | {rms} | {'/'.join(f'{v:.2f}' for v in ne)} | "
              f"{'/'.join(f'{v:.2f}' for v in nf)} | {sum(x['refits_failed'] for x in r)} |")


if __name__ == "__main__":
    main()
