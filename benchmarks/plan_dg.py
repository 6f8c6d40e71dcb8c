"""The planner's DG sigma at 7 m against the actual DG errors of simulated seeds of the default survey
whose trajectory is what the navigation filter made of raw IMU + GNSS (not the planner's error model).

    PYTHONPATH=$PWD python benchmarks/plan_dg.py --work /tmp/pdg --seeds 0-23 --results /tmp/pdg/results.jsonl \
        [--plan PLAN] [--drop] [--mission-pos]

The quantity (mmsba.plan.search.dg_point_covariance): the DG point of one ray at a known distance D,
Eq. (1) with the scale known, ``X = p + R_wb (lever + D R_bc r)``; its 3D error. The plan states it as
``sqrt(trace)`` of its covariance for a ray on the optical axis at D = 7 m.

1. ``mmsba plan`` of the default calibration mission (``--plan DIR``: an existing plan folder of the
   default mission, else it is run into WORK/plan): per method the predicted lever-arm/boresight
   covariance, and the survey POS sigma the plan takes (by default the navigation filter's median at the
   GNSS-fixed exposures of a noise-free default survey).
2. Per seed: the default calibration mission end to end as benchmarks/calibration_nees.py does
   (``simulate --scenario calibration`` → ``field-ba`` → ``boresight --method one-step``, which also writes
   the two-step result), then ``simulate --scenario survey`` (the default survey: street, 10-min GNSS
   outage in a building, street) with the same seed (the same rig). Each survey image's pose is what
   ``mmsba dg`` takes (mmsba.georef.poses.image_poses: the project's trajectory at the image's time, the
   seed's calibration), its ray from the field adjustment's intrinsics (``dg --cameras``). Per camera one
   ray: the measurement of a surveyed point (truth coordinates) in an exposure with GNSS fixes (outside
   the outage and the float windows, mmsba.plan.search.gnss_fixed) whose true distance from the true
   projection centre is closest to 7 m (within 6–8 m). Its error: ``C + D R_wc r - X_true`` with D that
   true distance. One ray per camera and seed, so the seeds are independent draws.
3. Per method and camera, pooled over seeds: the NEES of those errors against the plan's covariance of
   the same ray (3 dof × seeds, 99 % chi-square interval), the ratio RMS 3D error / RMS predicted 3D
   sigma with its 99 % interval (Satterthwaite's chi-square of the 3D error: dof (Σ tr C)² / Σ tr C²), the
   plan's sigma at 7 m on the optical axis, and the same NEES against the sigmas the pipeline states for
   that seed (its trajectory sigma at the exposure and its calibration covariance) — which tells the
   planner's inputs from the formula. The error's share from the POS (error minus the error with the
   true trajectory) against the predicted POS share. All cameras pooled: the NEES over the six rays of
   every seed, with the interval of 18 dof × seeds (independent cameras) and of 3 dof × seeds (the
   widest: cameras as one draw, their rays sharing the survey's POS error).

``--results R.jsonl``: one line per seed (the rays: errors, geometry and the stated sigmas); seeds in
it are not run again (an interrupted run resumes); ``--drop`` deletes each seed's folder once its line
is written. Printed and written to WORK/plan_dg.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration_nees import _cli, _seeds, prepare, save_seed_record  # noqa: E402

from mmsba.io.calibration import CameraCalibration, read_calibration  # noqa: E402
from mmsba.plan.search import dg_point_covariance, gnss_fixed  # noqa: E402

FILES = {"two-step": "calibration_two_step.json", "one-step": "calibration.json"}
DISTANCE_M = 7.0
WINDOW_M = 1.0


def survey_rays(sim: Path, cal_path: Path, cameras_path: Path, distance_m: float = DISTANCE_M,
                window_m: float = WINDOW_M) -> dict:
    """Per camera the ray of a surveyed point at a true distance closest to ``distance_m`` (within
    ± ``window_m``) in a GNSS-fixed exposure of the survey ``sim`` (project/, truth/), DG'd with the
    calibration ``cal_path`` and intrinsics ``cameras_path``: its error (m, mapping frame) at the true
    distance, the error with the true trajectory instead (calibration + intrinsics + image noise), the ray
    in the camera frame (unit, from the estimated intrinsics), the distance, world_from_body (true), and
    the pipeline's stated sigmas for it (trajectory sigma at the exposure; the calibration's covariance)."""
    from mmsba.georef.camera_proj import Projector
    from mmsba.georef.poses import image_poses
    from mmsba.io.cameras import read_cameras
    from mmsba.io.control_points import read_control_points
    from mmsba.io.eop import read_eop
    from mmsba.io.project import load_project
    from mmsba.io.trajectory import read_trajectory
    from mmsba.trajectory import Trajectory

    project = load_project(sim / "project")
    cal = read_calibration(cal_path)
    truth_cal = read_calibration(sim / "truth" / "calibration.json")
    scen = json.loads((sim / "truth" / "scenario.json").read_text())
    frame = project.field.frame
    est = image_poses(project.images, Trajectory(project.trajectory, frame), cal, project.trajectory_cov)
    true_traj = image_poses(project.images, Trajectory(read_trajectory(sim / "truth" / "trajectory.csv"), frame), cal)
    teop = read_eop(sim / "truth" / "eop.csv")
    tix = teop.index()
    tp = read_control_points(sim / "truth" / "control_points.csv")
    txyz = dict(zip(tp.ids, tp.xyz, strict=True))
    obs = project.observations
    img = est.index()
    proj = Projector(read_cameras(cameras_path))
    fixed = gnss_fixed(est.exposure_time, scen["gnss_outages"], scen["navigation"].get("degraded_gnss_windows", []))
    best: dict[str, tuple] = {}
    for k in range(len(obs)):
        i = img[obs.image_ids[k]]
        if not fixed[est.exposure[i]] or obs.point_ids[k] not in txyz:
            continue
        wfc = teop.world_from_cam(tix[obs.image_ids[k]])
        D = float(np.linalg.norm(txyz[obs.point_ids[k]] - wfc.t))
        c = est.camera_ids[i]
        if abs(D - distance_m) <= window_m and (c not in best or abs(D - distance_m) < best[c][0]):
            best[c] = (abs(D - distance_m), k, i, D, wfc)
    out = {}
    for c, (_, k, i, D, wfc) in sorted(best.items()):
        r = proj.unproject(np.array([c]), obs.xy[k:k + 1])[0]
        X = txyz[obs.point_ids[k]]
        e = est.center[i] + D * est.R[i] @ r - X
        e_cal = true_traj.center[i] + D * true_traj.R[i] @ r - X
        wfb = wfc.R @ truth_cal.cameras[c].body_from_cam.R.T
        t = float(est.exposure_time[est.exposure[i]])
        out[c] = {"image": obs.image_ids[k], "point": obs.point_ids[k], "time": t,
                  "distance_m": D, "error_m": e.tolist(), "error_true_trajectory_m": e_cal.tolist(),
                  "ray_cam": r.tolist(), "world_from_body": wfb.tolist(),
                  "stated_traj_sigma": est.traj_sigma[est.exposure[i]].tolist(),
                  "stated_cal_cov": cal.cameras[c].covariance.tolist(),
                  "stated_time_sigma_s": float(project.exposure_time_sigma_s or 0.0),
                  "speed_mps": float(np.linalg.norm(_velocity(project, t)))}
    return out


def _velocity(project, t: float, h: float = 0.5) -> np.ndarray:
    from mmsba.trajectory import Trajectory

    tr = Trajectory(project.trajectory, project.field.frame)
    p = tr.interpolate(np.array([t - h, t + h])).position
    return (p[1] - p[0]) / (2 * h)


def ray_covariance(ray: dict, cam: CameraCalibration, pos_sigma, att_sigma, along_m: float, pixel_rad: float):
    """The planner's covariance parts (mapping frame) of one recorded ray (:func:`survey_rays`), with the
    POS sigmas (E, N, U m; roll, pitch, heading rad), along-track sigma ``along_m`` (trigger jitter), the
    image noise over the focal length and ``cam``'s lever arm, boresight and covariance."""
    Rwb = np.array(ray["world_from_body"])
    x = Rwb[:, 0]
    pos_cov = np.diag(np.asarray(pos_sigma) ** 2) + along_m**2 * np.outer(x, x)
    return dg_point_covariance(cam, ray["distance_m"], ray["ray_cam"], pos_cov, np.diag(np.asarray(att_sigma) ** 2),
                               pixel_rad, Rwb)


def ratio_interval(sum_err2: float, sum_trace: float, dof: float, level: float = 0.99) -> list[float]:
    """99 % interval of (true RMS 3D error) / (predicted RMS 3D sigma) from Σ|e|² over Σ tr C, with
    Σ|e|² / (r² Σ tr C) · dof ~ χ²(dof) (Satterthwaite)."""
    a = (1 - level) / 2
    r = np.sqrt(sum_err2 / sum_trace)
    return [float(r * np.sqrt(dof / chi2.ppf(1 - a, dof))), float(r * np.sqrt(dof / chi2.ppf(a, dof)))]


def evaluate(plan: Path, method: str, records: list[dict], mission_pos: bool = False) -> dict:
    """Per camera and pooled: NEES and RMS ratio of the rays of ``records`` against the plan (module
    docstring); ``mission_pos``: with the calibration mission's median POS sigma instead of the survey's
    (``[survey] pos_from = "mission"``, no trigger jitter), from the same plan.json."""
    js = json.loads((plan / "plan.json").read_text())
    dg = js["dg"][method]
    pred = read_calibration(plan / f"calibration_predicted_{method}.json")
    pos, att = np.array(dg["pos_sigma_m"]), np.radians(dg["att_sigma_deg"])
    along = float(dg.get("along_track_jitter_m", 0.0))
    if mission_pos:
        pos, att, along = np.array(js["pos_sigma_median"]["enu_m"]), np.radians(js["pos_sigma_median"]["rpy_deg"]), 0.0
        dg = dg | {"pos_from": "the calibration mission's median POS sigma (pos_from = mission)"}
    n = len(records)
    lo3, hi3 = (chi2.ppf([0.005, 0.995], 3 * n) / (3 * n)).tolist()
    out = {"seeds": n, "pos_from": dg["pos_from"], "interval_99_per_camera": [round(lo3, 3), round(hi3, 3)],
           "per_camera": {}}
    pooled = {"nees": [], "nees_stated": []}
    for c in pred.cameras:
        rays = [r["methods"][method][c] for r in records if c in r["methods"][method]]
        m = len(rays)
        if not m:
            continue
        lo, hi = (chi2.ppf([0.005, 0.995], 3 * m) / (3 * m)).tolist()
        nees, nees_st, e2, tr, tr2, pe2, ptr, ce2, ctr = [], [], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        pixel = dg["noise_px"] / dg["focal_px"][c]
        for ray in rays:
            P = ray_covariance(ray, pred.cameras[c], pos, att, along, pixel)
            e = np.array(ray["error_m"])
            nees.append(float(e @ np.linalg.solve(P["total"], e)) / 3)
            e2 += float(e @ e)
            tr += float(np.trace(P["total"]))
            tr2 += float(np.trace(P["total"] @ P["total"]))
            ep = e - np.array(ray["error_true_trajectory_m"])  # the POS share of the error
            pe2 += float(ep @ ep)
            ptr += float(np.trace(P["pos_position"] + P["pos_attitude"]))
            ec = np.array(ray["error_true_trajectory_m"])
            ce2 += float(ec @ ec)
            ctr += float(np.trace(P["calibration"] + P["image"]))
            st = ray["stated_traj_sigma"]
            cam_st = CameraCalibration(pred.cameras[c].body_from_cam, np.array(ray["stated_cal_cov"]))
            S = ray_covariance(ray, cam_st, st[:3], st[3:], ray["speed_mps"] * ray["stated_time_sigma_s"], pixel)
            nees_st.append(float(e @ np.linalg.solve(S["total"], e)) / 3)
        dof = tr**2 / tr2  # Satterthwaite over the pooled rays: (Σ tr C)² / Σ tr C²
        pooled["nees"] += nees
        pooled["nees_stated"] += nees_st
        r = float(np.sqrt(e2 / tr))
        out["per_camera"][c] = {
            "rays": m, "distance_m_mean": float(np.mean([x["distance_m"] for x in rays])),
            "nees": round(float(np.mean(nees)), 3), "interval_99": [round(lo, 3), round(hi, 3)],
            "inside_99": bool(lo <= np.mean(nees) <= hi), "nees_stated": round(float(np.mean(nees_st)), 3),
            "rms_error_m": float(np.sqrt(e2 / m)), "rms_predicted_m": float(np.sqrt(tr / m)),
            "ratio": round(r, 3), "ratio_interval_99": [round(x, 3) for x in ratio_interval(e2, tr, dof)],
            "ratio_dof": round(dof, 1), "within_30": None,
            "pos_share_ratio": round(float(np.sqrt(pe2 / ptr)), 3),
            "calibration_image_share_ratio": round(float(np.sqrt(ce2 / ctr)), 3),
            "plan_sigma_7m_axis_m": float(np.sqrt(np.trace(dg_point_covariance(
                pred.cameras[c], DISTANCE_M, (0.0, 0.0, 1.0), np.diag(pos**2) + np.diag([along**2, 0.0, 0.0]),
                np.diag(att**2), pixel)["total"])))}
        lo_r, hi_r = out["per_camera"][c]["ratio_interval_99"]
        out["per_camera"][c]["within_30"] = bool(hi_r >= 1 / 1.3 and lo_r <= 1.3)
    N = len(pooled["nees"])
    out["pooled_nees"] = round(float(np.mean(pooled["nees"])), 3)
    out["pooled_nees_stated"] = round(float(np.mean(pooled["nees_stated"])), 3)
    out["pooled_interval_99_independent"] = (chi2.ppf([0.005, 0.995], 3 * N) / (3 * N)).round(3).tolist()
    out["pooled_interval_99_one_draw_per_seed"] = [round(lo3, 3), round(hi3, 3)]
    return out


def print_table(method: str, r: dict) -> None:
    print(f"\n{method}, {r['seeds']} seeds, DG point at a known distance ≈ {DISTANCE_M:g} m (one ray per camera and "
          f"seed, GNSS-fixed exposures); survey POS of the plan: {r['pos_from']}")
    print("| camera | rays | mean D (m) | plan σ at 7 m on axis (mm) | RMS 3D error (mm) | RMS predicted σ (mm) | "
          "ratio [99 %] | NEES [99 %] | NEES, pipeline's stated σ | POS share ratio | calibration+image share ratio |")
    print("|---" * 11 + "|")
    for c, x in r["per_camera"].items():
        lo, hi = x["ratio_interval_99"]
        print(f"| {c} | {x['rays']} | {x['distance_m_mean']:.2f} | {x['plan_sigma_7m_axis_m'] * 1e3:.1f} | "
              f"{x['rms_error_m'] * 1e3:.1f} | {x['rms_predicted_m'] * 1e3:.1f} | {x['ratio']:.2f} [{lo:.2f}, {hi:.2f}]"
              f"{'' if x['within_30'] else ' *'} | {x['nees']:.2f} "
              f"[{x['interval_99'][0]:.2f}, {x['interval_99'][1]:.2f}]"
              f"{'' if x['inside_99'] else ' *'} | {x['nees_stated']:.2f} | {x['pos_share_ratio']:.2f} | "
              f"{x['calibration_image_share_ratio']:.2f} |")
    print(f"all cameras: NEES {r['pooled_nees']} (pipeline's stated σ: {r['pooled_nees_stated']}); 99 % interval "
          f"{r['pooled_interval_99_independent']} (independent cameras), {r['pooled_interval_99_one_draw_per_seed']} "
          "(the cameras of a seed as one draw)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--seeds", default="0-23")
    ap.add_argument("--plan", type=Path, default=None, help="an existing `mmsba plan` folder of the default mission")
    ap.add_argument("--results", type=Path, default=None, help="JSON lines, one per seed: seeds in it are not run "
                    "again, new ones are appended (resumable)")
    ap.add_argument("--drop", action="store_true", help="with --results: delete WORK/sN once its line is written")
    ap.add_argument("--ready-only", action="store_true", help="evaluate the seeds in --results only")
    ap.add_argument("--mission-pos", action="store_true", help="also against the plan with the calibration "
                    "mission's median POS sigma for the survey ([survey] pos_from = \"mission\")")
    args = ap.parse_args()
    plan = args.plan or args.work / "plan"
    if not (plan / "plan.json").is_file():
        args.work.mkdir(parents=True, exist_ok=True)
        (args.work / "empty.toml").write_text("")
        subprocess.run([sys.executable, "-m", "cli.main", "plan", "--mission", str(args.work / "empty.toml"),
                        "--out", str(plan), "--sweep", "3"], check=True)
    done = {}
    if args.results is not None and args.results.is_file():
        for k, line in enumerate(args.results.read_text().splitlines(), 1):
            if line.strip():
                try:
                    rec = json.loads(line)
                    done[int(rec["seed"])] = rec
                    rec["methods"]
                except (ValueError, KeyError, TypeError) as exc:
                    raise SystemExit(f"{args.results}:{k}: not a plan_dg result line ({exc})") from exc
    records = []
    for s in _seeds(args.seeds):
        if s in done:
            records.append(done[s])
            continue
        if args.ready_only:
            continue
        d = prepare(args.work, s, "cal", False)
        if not (d / "survey" / "truth" / "scenario.json").is_file():
            _cli("simulate", "--scenario", "survey", "--seed", str(s), "--out", str(d / "survey"))
        rec = {"seed": s, "methods": {m: survey_rays(d / "survey", d / "cal" / f, d / "ba" / "cameras.json")
                                      for m, f in FILES.items()}}
        records.append(rec)
        save_seed_record(args.results, rec, d, args.drop)
        print(f"seed {s} ready", flush=True)
    res = {m: evaluate(plan, m, records) for m in FILES}
    if args.mission_pos:
        res |= {f"{m}, calibration mission's POS": evaluate(plan, m, records, True) for m in FILES}
    for m, r in res.items():
        print_table(m, r)
    args.work.mkdir(parents=True, exist_ok=True)
    (args.work / "plan_dg.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
