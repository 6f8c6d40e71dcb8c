"""Wall and CPU time of :func:`mmsba.resection.resect_project` on a survey project, and (with
``--compare``) the largest differences from a reference run that refines every start (``all_starts``).

The project is a folder from ``mmsba simulate`` (calibration and cameras from its truth/) or, without
``--project``, the survey scenario simulated in memory (seed 0, ``--indoor-minutes``).

    PYTHONPATH=. python -m cli.main simulate --scenario survey --seed 0 --out /tmp/fr-sim
    PYTHONPATH=. python benchmarks/resect_speed.py --project /tmp/fr-sim/project --truth /tmp/fr-sim/truth

Before (commit 79c67a9: numerical Jacobians, every start refined), the 10-minute-outage survey of
seed 0 (399 exposures with >= 3 control points; 398 resected, 4 rejected), 2 cores shared with other
jobs: ``mmsba resect`` 33.3 s CPU, 108 s wall (57 s wall / 28 s CPU in an earlier, quieter profile).
After (analytic Jacobians; the predicted start's shortcut), same machine: 2.6 s CPU, 5.2 s wall (13x CPU);
``all_starts=True``: 6.8 s CPU (4.9x). Differences and their cause: docs/feedback.md ("Speed of the resection").
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from mmsba.io.calibration import CameraCalibration, SystemCalibration, read_calibration
from mmsba.io.cameras import read_cameras
from mmsba.io.project import load_project
from mmsba.resection import ResectOptions, resect_project
from mmsba.resection.model import pose_difference


def _timed(project, cal, cams, opt):
    w, c = time.perf_counter(), time.process_time()
    res = resect_project(project, cal, cams, opt)
    return res, time.perf_counter() - w, time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--project", help="project folder (default: simulate the survey scenario in memory)")
    ap.add_argument("--truth", help="the simulation's truth/ folder (calibration.json, cameras.json)")
    ap.add_argument("--indoor-minutes", type=float, default=10.0)
    ap.add_argument("--compare", action="store_true", help="also run with all_starts=True and compare")
    a = ap.parse_args()
    if a.project:
        project = load_project(a.project)
        cal, cams = read_calibration(f"{a.truth}/calibration.json"), read_cameras(f"{a.truth}/cameras.json")
    else:
        from mmsba.sim.scenario import SimOptions, run_simulation

        sim = run_simulation(SimOptions(scenario="survey", seed=0, indoor_minutes=a.indoor_minutes))
        project, cams = sim.project, sim.rig.cameras
        cal = SystemCalibration({c: CameraCalibration(T) for c, T in sim.rig.body_from_cam.items()}, "truth")
    opt = ResectOptions()
    res, wall, cpu = _timed(project, cal, cams, opt)
    print(f"resect_project: {len(res.poses)} poses, {res.counts['rejected']} rejected; "
          f"wall {wall:.2f} s, CPU {cpu:.2f} s")
    if a.compare:
        ref, wall2, cpu2 = _timed(project, cal, cams, replace(opt, all_starts=True))
        print(f"all_starts=True: {len(ref.poses)} poses; wall {wall2:.2f} s, CPU {cpu2:.2f} s")
        a_ids, b_ids = [p.exposure_id for p in res.poses], [p.exposure_id for p in ref.poses]
        print("same accepted exposures:", a_ids == b_ids)
        if a_ids == b_ids:
            dp = max(np.abs(pose_difference(p.world_from_body, q.world_from_body)).max() for p, q in
                     zip(res.poses, ref.poses, strict=True))
            dc = max(np.abs(p.cov - q.cov).max() / np.abs(q.cov).max()
                     for p, q in zip(res.poses, ref.poses, strict=True))
            print(f"max |pose difference| {dp:.2e} (m, rad); max covariance difference {dc:.2e} (relative)")


if __name__ == "__main__":
    main()
