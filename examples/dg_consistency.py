"""Are the DG point sigmas honest? Simulated open-sky surveys, errors against the true coordinates.

For seeds 0-2 (python examples/dg_consistency.py [seeds...]):
* perfect trajectory, calibration and intrinsics: 3D RMS error against the image-noise-only prediction;
* simulated POS errors and a stand-in calibration (truth disturbed by 1 cm / 0.02 deg, with those
  sigmas): mean NEES (e^T Sigma^-1 e / 3) with propagation on, off, and with the exposures' trajectory
  errors treated as independent.
All points (control and check) of the survey, each from all its rays; object distance = mean ray range.
"""

import sys
from dataclasses import replace

import numpy as np

from mmsba.georef.intersect import IntersectOptions
from mmsba.georef.run import DGOptions, georeference
from mmsba.georef.stand_in import stand_in_calibration
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.sim.scenario import SimOptions, run_simulation


def errors(result, sim):
    truth = dict(zip(sim.truth_points.ids, sim.truth_points.xyz, strict=True))
    e = result.points.xyz - np.array([truth[p] for p in result.points.point_ids])
    nees = np.array([x @ np.linalg.solve(c, x) / 3 for x, c in zip(e, result.points.cov, strict=True)])
    return e, nees


def main(seeds):
    print("| seed | points | object dist. (m) | perfect: RMS 3D (m) | image-only predicted (m) | perfect NEES | "
          "POS+cal: RMS 3D (m) | NEES on | NEES off | NEES independent exposures |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for seed in seeds:
        sim = run_simulation(SimOptions("survey", seed, indoor_minutes=0.0))
        truth_cal = SystemCalibration({c: CameraCalibration(p) for c, p in sim.rig.body_from_cam.items()}, "truth")
        perfect = georeference(replace(sim.project, trajectory=sim.true_trajectory, trajectory_cov=None), truth_cal,
                               sim.rig.cameras)
        e0, n0 = errors(perfect, sim)
        pred0 = np.sqrt(np.mean(np.einsum("pii->p", perfect.points.cov_image)))
        cal = stand_in_calibration(truth_cal, 0.01, 0.02, seed=10 + seed)
        out = {}
        for name, opt in {"on": IntersectOptions(),
                          "off": IntersectOptions(propagate_trajectory=False, propagate_calibration=False),
                          "ind": IntersectOptions(tau_pos_s=0.0, tau_att_s=0.0)}.items():
            out[name] = errors(georeference(sim.project, cal, sim.rig.cameras, DGOptions(opt)), sim)
        rms = lambda e: np.sqrt(np.mean(np.sum(e**2, 1)))  # noqa: E731
        print(f"| {seed} | {len(n0)} | {np.median(perfect.points.object_distance):.1f} | {rms(e0):.4f} | {pred0:.4f} | "
              f"{n0.mean():.2f} | {rms(out['on'][0]):.3f} | {out['on'][1].mean():.2f} | {out['off'][1].mean():.0f} | "
              f"{out['ind'][1].mean():.2f} |")


if __name__ == "__main__":
    main([int(s) for s in sys.argv[1:]] or [0, 1, 2])
