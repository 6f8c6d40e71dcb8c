"""The planner's predicted sigmas against the actual errors of simulated missions whose POS errors come
from the navigation filter (raw IMU + GNSS through mmsba nav: the simulator's default), not from the
planner's error model.

    PYTHONPATH=$PWD python benchmarks/plan_nees.py --work /tmp/plannees --seeds 0-23 [--link /tmp/eopcov]

1. ``mmsba plan`` of the default calibration mission (``--plan DIR``: an existing plan folder, else it is
   run into WORK/plan), i.e. one predicted covariance per method, lever arm and boresight of every
   camera with the cameras' cross covariances.
2. Per seed, the end-to-end run of benchmarks/calibration_nees.py (``simulate`` → ``field-ba`` →
   ``boresight --method one-step``, which also writes the two-step result); ``--link`` takes the
   simulate/field-ba folders of an earlier run (e.g. the ``--variants`` run's) by symbolic link.
3. Errors against the simulator's truth: lever arm (m, body frame) and boresight as the small rotation
   about the camera's own axes ``log(R_trueᵀ R_est)`` (rad; no gimbal lock for cam1), normalised by
   the *predicted* covariance (the plan's OPK covariance through the OPK → rotation-vector Jacobian).

Printed and written to WORK/plan_nees.json, per method: per camera the pooled NEES of the lever arm and
of the boresight (3 dof × seeds, 99 % chi-square interval), the ratio RMS actual error / RMS predicted
sigma per camera and group, the ratio predicted / stated sigma (the pipeline's own sigma per seed), and
the joint NEES over all cameras with the cross covariances (18 dof × seeds); per camera and component
the ratio RMS error / predicted sigma with its 99 % chi-square interval (a Markdown table).

``--results R.jsonl``: one line per seed (errors and the pipeline's stated covariance); seeds already in
it are not run again (an interrupted run resumes), ``--drop`` deletes each seed's folder once written.
``--control-draw``: every seed of the shipped field uses the same surveyed control coordinates, so the
survey's share of an error is a fixed offset over seeds; the errors minus that offset (from a noise-free
run with the surveyed coordinates) against the prediction without the survey's share.
``--pos``: the navigation filter's heading and U errors at the exposures of the seeds on disk against
the seed's own stated chain and the chains of the plan's POS models (mmsba.plan.mission.POS_MODELS).

    PYTHONPATH=$PWD python benchmarks/plan_nees.py --work /tmp/pn --seeds 0-23 --results /tmp/pn/results.jsonl \
        --plan PLAN [--control-draw] [--pos] [--figure docs/plan_nees.png]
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
from calibration_nees import _seeds, prepare, save_seed_record  # noqa: E402

from mmsba.geometry.rotations import log_so3, opk_rotvec_jacobian  # noqa: E402
from mmsba.io.calibration import SystemCalibration, read_calibration  # noqa: E402

FILES = {"two-step": "calibration_two_step.json", "one-step": "calibration.json"}


def cam_axis_covariance(cal: SystemCalibration) -> tuple[list[str], np.ndarray]:
    """Joint covariance (6n, 6n) of (lever m, rotation about the camera axes rad) of every camera, from
    calibration.json's OPK covariances and cross covariances."""
    cams = list(cal.cameras)
    T = {c: np.eye(6) for c in cams}
    for c in cams:
        T[c][3:, 3:] = opk_rotvec_jacobian(cal.cameras[c].boresight_opk, "cam")
    C = np.zeros((6 * len(cams), 6 * len(cams)))
    for i, a in enumerate(cams):
        C[6 * i:6 * i + 6, 6 * i:6 * i + 6] = T[a] @ cal.cameras[a].covariance @ T[a].T
        for j, b in enumerate(cams):
            if j > i and (X := cal.cross_covariance(a, b)) is not None:
                C[6 * i:6 * i + 6, 6 * j:6 * j + 6] = T[a] @ X @ T[b].T
                C[6 * j:6 * j + 6, 6 * i:6 * i + 6] = (T[a] @ X @ T[b].T).T
    return cams, C


def errors(cal: SystemCalibration, truth: SystemCalibration, cams: list[str]) -> np.ndarray:
    e = []
    for c in cams:
        t, k = truth.cameras[c].body_from_cam, cal.cameras[c].body_from_cam
        e.append(np.concatenate([k.t - t.t, log_so3(t.R.T @ k.R)]))
    return np.concatenate(e)


def seed_record(cal: SystemCalibration, truth: SystemCalibration) -> dict:
    """One seed's errors (6 per camera: lever m, rotation about the camera axes rad) and the pipeline's
    stated covariance of them (the full 6n × 6n with the cross covariances): a line of --results."""
    cams, S = cam_axis_covariance(cal)
    return {"cameras": cams, "errors": errors(cal, truth, cams).tolist(), "stated_cov": S.tolist()}


def ratio_interval(rms_over_sigma: float, n: int, level: float = 0.99) -> list[float]:
    """Chi-square interval of the ratio (true RMS error) / (predicted sigma) from ``n`` independent
    errors whose RMS over the predicted sigma is ``rms_over_sigma``: n·r̂²/r² ~ χ²(n)."""
    a = (1 - level) / 2
    return [float(rms_over_sigma * np.sqrt(n / chi2.ppf(1 - a, n))),
            float(rms_over_sigma * np.sqrt(n / chi2.ppf(a, n)))]


def evaluate(pred: SystemCalibration | tuple[list[str], np.ndarray], records: list[dict],
             offset: np.ndarray | None = None) -> dict:
    """Errors and stated covariances of ``records`` (see :func:`seed_record`) against the predicted
    covariance ``pred`` (a calibration, or its :func:`cam_axis_covariance`); ``offset`` (6k,) is subtracted
    from every seed's errors first (the control survey's fixed share, :func:`control_draw`)."""
    cams, C = cam_axis_covariance(pred) if isinstance(pred, SystemCalibration) else pred
    n = len(records)
    for r in records:
        if r["cameras"] != cams:
            raise ValueError(f"a result's cameras {r['cameras']} are not the plan's {cams}")
    E = np.array([r["errors"] for r in records])  # (n, 6k)
    if offset is not None:
        E = E - offset[None, :]
    stated = np.array([np.sqrt(np.diag(r["stated_cov"])) for r in records])
    lo, hi = (float(x) for x in chi2.ppf([0.005, 0.995], 3 * n) / (3 * n))
    out = {"seeds": n, "interval_99_per_camera": [round(lo, 3), round(hi, 3)],
           "interval_99_per_axis": (chi2.ppf([0.005, 0.995], n) / n).round(3).tolist(), "per_camera": {}}
    for i, c in enumerate(cams):
        row = {}
        for g, off in (("lever", 0), ("boresight", 3)):
            idx = np.arange(6 * i + off, 6 * i + off + 3)
            Ci = np.linalg.inv(C[np.ix_(idx, idx)])
            nees = float(np.mean(np.einsum("ni,ij,nj->n", E[:, idx], Ci, E[:, idx])) / 3)
            rms_err = float(np.sqrt(np.mean(E[:, idx] ** 2)))
            rms_pred = float(np.sqrt(np.mean(np.diag(C)[idx])))
            z2 = (E[:, idx] ** 2 / np.diag(C)[idx]).mean(axis=0)  # per axis: x, y, z (1 dof × seeds each)
            row[g] = {"nees": round(nees, 3), "inside_99": bool(lo <= nees <= hi),
                      "nees_per_axis": z2.round(3).tolist(),
                      "rms_error_over_predicted": round(rms_err / rms_pred, 3),
                      "predicted_over_stated": round(rms_pred / float(np.sqrt(np.mean(stated[:, idx] ** 2))), 3),
                      "rms_error": rms_err, "rms_predicted": rms_pred}
            # per component: RMS error / predicted sigma with its 99 % chi-square interval (n seeds);
            # passes when the interval reaches into [1/1.3, 1.3]
            comp = []
            for k in idx:
                r = float(np.sqrt(np.mean(E[:, k] ** 2) / C[k, k]))
                lo_r, hi_r = ratio_interval(r, n)
                comp.append({"ratio": round(r, 3), "interval_99": [round(lo_r, 3), round(hi_r, 3)],
                             "within_30": bool(hi_r >= 1 / 1.3 and lo_r <= 1.3),
                             "predicted_sigma": float(np.sqrt(C[k, k])),
                             "stated_sigma": float(np.sqrt(np.mean(stated[:, k] ** 2)))})
            row[g]["components"] = comp
        out["per_camera"][c] = row
    dof = 3 * len(cams)
    jlo, jhi = (float(x) for x in chi2.ppf([0.005, 0.995], dof * n) / (dof * n))
    for g, off in (("lever", 0), ("boresight", 3)):
        idx = np.array([6 * k + off + m for k in range(len(cams)) for m in range(3)])
        Ci = np.linalg.inv(C[np.ix_(idx, idx)])
        out[f"joint_nees_{g}"] = round(float(np.mean(np.einsum("ni,ij,nj->n", E[:, idx], Ci, E[:, idx])) / dof), 3)
    out["joint_interval_99"] = [round(jlo, 3), round(jhi, 3)]
    return out


def control_draw(work: Path, rounds: int | None, pos_model: str = "filter") -> dict[str, SystemCalibration]:
    """The field's one control survey, taken apart from the seeds: every seed of the shipped field uses the
    same surveyed coordinates (calibration_fields/courtyard/control_points.csv, one draw of its 2 cm
    sigmas), so over seeds the survey's share of an error is a fixed offset, not a spread. Returns per
    method the noise-free prediction of the mission with (a) the control sigmas at 0.1 mm (the prediction
    without the survey's share, the variant of the factor analysis) and the estimate from (b) the
    noise-free mission whose control points carry the surveyed coordinates instead of the true ones:
    its error against the truth is that draw's offset (linear, the same in every seed)."""
    from dataclasses import replace

    from mmsba.io.calibration import CameraCalibration
    from mmsba.io.control_points import ControlPoints, read_control_points, write_control_points
    from mmsba.plan import predict as plan_predict
    from mmsba.plan.mission import MissionSpec
    from mmsba.sim.field import shipped_field_folder

    spec = replace(MissionSpec() if rounds is None else MissionSpec().with_rounds(rounds), pos_model=pos_model)
    known = plan_predict.predict(None, spec, work / "known", control_known=True)
    surveyed = read_control_points(shipped_field_folder() / "control_points.csv")
    at = {p: i for i, p in enumerate(surveyed.ids)}
    original = plan_predict.simulate_mission

    def with_survey(field_folder, spec, out, control_known=False):
        sim = original(field_folder, spec, out, control_known=control_known)
        cp = sim.project.control_points
        write_control_points(out / "project" / "control_points.csv", ControlPoints(
            list(cp.ids), surveyed.xyz[[at[i] for i in cp.ids]], cp.sigma, list(cp.role)))
        return sim

    plan_predict.simulate_mission = with_survey
    try:
        drawn = plan_predict.predict(None, spec, work / "drawn")
    finally:
        plan_predict.simulate_mission = original
    out = {}
    for m in FILES:
        out[f"known:{m}"] = known.methods[m]
        out[f"offset:{m}"] = SystemCalibration(
            {c: CameraCalibration(k.body_from_cam) for c, k in drawn.methods[m].cameras.items()}, "control draw")
    out["truth"] = SystemCalibration({c: CameraCalibration(t) for c, t in drawn.truth.items()}, "truth")
    return out


def pos_record(sim_dir: Path, chains: dict) -> dict:
    """One seed's navigation errors at the exposures (sim_dir/truth/pos_errors.csv: the filter's smoothed
    trajectory minus the truth) and their sigmas from each error chain of ``chains`` (name → (chain,
    Trajectory); "project": the seed's own trajectory_cov.npz, the filter's stated): heading (rad) at
    the exposures, its mean over them (what a boresight averages), its deviation from that mean, and
    the mean U error (m, what a lever arm's z averages)."""
    from mmsba.georef.poses import chain_parameter_covariance
    from mmsba.io.trajectory import read_trajectory
    from mmsba.io.trajectory_cov import read_trajectory_cov
    from mmsba.sim.field import ORIGIN
    from mmsba.trajectory import Trajectory

    pe = np.genfromtxt(sim_dir / "truth" / "pos_errors.csv", delimiter=",", names=True)
    te = np.genfromtxt(sim_dir / "truth" / "exposure_times.csv", delimiter=",", names=True)["time"]
    h, u = np.radians(np.interp(te, pe["time"], pe["dheading_deg"])), np.interp(te, pe["time"], pe["dU"])
    own = {"project": (read_trajectory_cov(sim_dir / "project" / "trajectory_cov.npz"),
                       Trajectory(read_trajectory(sim_dir / "project" / "trajectory.csv"), ORIGIN))}
    w = np.full(len(te), 1.0 / len(te))
    out = {"heading_mean": float(h.mean()), "heading_rms": float(np.sqrt(np.mean(h**2))),
           "heading_dev": float(np.std(h)), "U_mean": float(u.mean()), "stated": {}}
    for name, (chain, traj) in (own | chains).items():
        p = traj.interpolate(te)
        C = chain_parameter_covariance(chain, traj, te, p.position, p.rpy)
        Ch, Cu = C[5::6, 5::6], C[2::6, 2::6]
        out["stated"][name] = {"heading_mean": float(np.sqrt(w @ Ch @ w)),
                               "heading_rms": float(np.sqrt(np.mean(np.diag(Ch)))),
                               "heading_dev": float(np.sqrt(max(np.trace(Ch) / len(te) - w @ Ch @ w, 0.0))),
                               "U_mean": float(np.sqrt(w @ Cu @ w))}
    return out


def _pos_chains(folder: Path, rounds: int | None, _cache: dict = {}) -> dict:  # noqa: B006
    """The error chains of the plan's POS models (the noise-free run of the default mission, per model)."""
    from dataclasses import replace

    from mmsba.io.trajectory import read_trajectory
    from mmsba.io.trajectory_cov import read_trajectory_cov
    from mmsba.plan.mission import POS_MODELS, MissionSpec
    from mmsba.plan.predict import simulate_mission
    from mmsba.sim.field import ORIGIN
    from mmsba.trajectory import Trajectory

    if folder not in _cache:
        spec = MissionSpec() if rounds is None else MissionSpec().with_rounds(rounds)
        _cache[folder] = {}
        for m in POS_MODELS:
            d = folder / m
            if not (d / "project" / "trajectory_cov.npz").is_file():
                simulate_mission(None, replace(spec, pos_model=m), d)
            _cache[folder][f"plan {m}"] = (read_trajectory_cov(d / "project" / "trajectory_cov.npz"),
                                           Trajectory(read_trajectory(d / "project" / "trajectory.csv"), ORIGIN))
    return _cache[folder]


def pos_table(records: list[dict]) -> dict:
    """Pooled over seeds: RMS actual / stated sigma per quantity and chain, with the 99 % interval."""
    n = len(records)
    res = {"seeds": n}
    print(f"\nnavigation errors at the exposures, {n} seeds: RMS actual / sigma [99 % chi-square interval]")
    print("| quantity | actual RMS | " + " | ".join(f"{k}: sigma, ratio" for k in records[0]["stated"]) + " |")
    print("|---" * (2 + len(records[0]["stated"])) + "|")
    for q, unit, f in (("heading_mean", "deg", np.degrees(1.0)), ("heading_rms", "deg", np.degrees(1.0)),
                       ("heading_dev", "deg", np.degrees(1.0)), ("U_mean", "mm", 1e3)):
        act = float(np.sqrt(np.mean([r[q] ** 2 for r in records])))
        cells, res[q] = [], {"actual_rms": act}
        for k in records[0]["stated"]:
            sig = float(np.sqrt(np.mean([r["stated"][k][q] ** 2 for r in records])))
            lo, hi = ratio_interval(act / sig, n)
            res[q][k] = {"sigma": sig, "ratio": act / sig, "interval_99": [lo, hi]}
            cells.append(f"{sig * f:.4f} {unit}, {act / sig:.2f} [{lo:.2f}, {hi:.2f}]")
        print(f"| {q} | {act * f:.4f} {unit} | " + " | ".join(cells) + " |")
    return res


def prepare_rounds(work: Path, seed: int, run: str, rounds: int) -> None:
    """As calibration_nees.prepare, for the default mission with ``rounds`` rounds (no CLI option for it)."""
    from mmsba.ba.job import field_ba_job
    from mmsba.calibration.run import run_boresight
    from mmsba.sim.scenario import simulate

    d = work / f"s{seed}"
    if not (d / "ba" / "eop.csv").is_file():
        simulate("calibration", seed, d / "sim", mission_options={"rounds": rounds})
        field_ba_job(d / "sim" / "project", d / "ba")
    if not (d / run / "calibration.json").is_file():
        run_boresight(d / "sim" / "project", d / run, eop_path=d / "ba" / "eop.csv",
                      cameras_path=d / "ba" / "cameras.json", method="one-step")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--seeds", default="0-23")
    ap.add_argument("--plan", type=Path, default=None, help="an existing `mmsba plan` output folder")
    ap.add_argument("--link", type=Path, default=None, help="take sN/sim and sN/ba from this folder (symlinks)")
    ap.add_argument("--run-name", default="cal")
    ap.add_argument("--rounds", type=int, default=None, help="missions of this many rounds (plan and seeds)")
    ap.add_argument("--ready-only", action="store_true", help="evaluate only the seeds already run (no new runs)")
    ap.add_argument("--results", type=Path, default=None, help="JSON lines, one per seed and run (errors and stated "
                    "covariances): seeds already in it are not run again, new ones are appended (resumable); "
                    "--drop then removes each seed's folder once its line is written")
    ap.add_argument("--drop", action="store_true", help="with --results: delete WORK/sN after its line is written")
    ap.add_argument("--control-draw", action="store_true", help="also compare with the control survey's fixed "
                    "share taken out: errors minus the offset of the field's one survey draw against the prediction "
                    "without the survey's share "
                    "(two more noise-free predictions with the plan's POS model, cached in WORK/control_draw_MODEL)")
    ap.add_argument("--pos", action="store_true", help="also the navigation errors at the exposures of the seeds "
                    "still on disk (WORK/sN/sim) against the filter's stated chain and the plan's POS models' chains "
                    "(noise-free runs of the default mission, cached in WORK/pos_chains)")
    ap.add_argument("--figure", type=Path, default=None, help="also draw RMS error / predicted sigma per camera "
                    "(PNG, e.g. docs/plan_nees.png)")
    args = ap.parse_args()
    seeds = _seeds(args.seeds)
    plan = args.plan or args.work / "plan"
    if not (plan / "plan.json").is_file():
        (args.work / "empty.toml").parent.mkdir(parents=True, exist_ok=True)
        (args.work / "empty.toml").write_text(f"[mission]\nrounds = {args.rounds}\n" if args.rounds else "")
        subprocess.run([sys.executable, "-m", "cli.main", "plan", "--mission", str(args.work / "empty.toml"),
                        "--out", str(plan), "--sweep", str(args.rounds or 3)], check=True)
    runs: dict[str, list] = {m: [] for m in FILES}
    done = {}
    if args.results is not None and args.results.is_file():
        for k, line in enumerate(args.results.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                key = (int(rec["seed"]), rec.get("rounds"), rec.get("run_name", "cal"))
                rec["methods"]
            except (ValueError, KeyError, TypeError) as exc:
                raise SystemExit(f"{args.results}:{k}: not a plan_nees result line ({exc})") from exc
            done[key] = rec
    for s in seeds:
        d = args.work / f"s{s}"
        if (rec := done.get((s, args.rounds, args.run_name))) is not None:
            for m in FILES:
                runs[m].append(rec["methods"][m])
            print(f"seed {s} from {args.results}", flush=True)
            continue
        if args.link is not None:
            d.mkdir(parents=True, exist_ok=True)
            for sub in ("sim", "ba"):
                if not (d / sub).exists():
                    (d / sub).symlink_to((args.link / f"s{s}" / sub).resolve())
        if args.ready_only and not all((d / args.run_name / n).is_file() for n in FILES.values()):
            continue
        if args.rounds:
            prepare_rounds(args.work, s, args.run_name, args.rounds)
        else:
            prepare(args.work, s, args.run_name, False)
        truth = read_calibration(d / "sim" / "truth" / "calibration.json")
        rec = {"seed": s, "rounds": args.rounds, "run_name": args.run_name,
               "methods": {m: seed_record(read_calibration(d / args.run_name / name), truth)
                           for m, name in FILES.items()}}
        for m in FILES:
            runs[m].append(rec["methods"][m])
        save_seed_record(args.results, rec, d, args.drop)
        print(f"seed {s} ready", flush=True)
    res = {}
    for m in FILES:
        res[m] = evaluate(read_calibration(plan / f"calibration_predicted_{m}.json"), runs[m])
        print_table(m, res[m])
    if args.control_draw:
        model = json.loads((plan / "plan.json").read_text())["mission"].get("pos_model", "filter")
        cd = args.work / f"control_draw_{model}"  # the plan's POS model
        cache = cd / "control_draw.json"
        if not cache.is_file():
            got = control_draw(cd, args.rounds, model)
            cache.write_text(json.dumps({
                "offset": {m: errors(got[f"offset:{m}"], got["truth"], list(got["truth"].cameras)).tolist()
                           for m in FILES},
                "known": {m: [list(got["truth"].cameras), cam_axis_covariance(got[f"known:{m}"])[1].tolist()]
                          for m in FILES}}))
        cached = json.loads(cache.read_text())
        for m in FILES:
            cams, K = cached["known"][m]
            res[f"{m} (control draw out)"] = evaluate((cams, np.array(K)), runs[m], np.array(cached["offset"][m]))
            print_table(f"{m}, the control survey's fixed offset taken out, against the prediction without the "
                        "survey's share", res[f"{m} (control draw out)"])
    if args.pos:
        res["pos"] = pos_table([pos_record(args.work / f"s{s}" / "sim", _pos_chains(args.work / "pos_chains",
                                                                                       args.rounds))
                                for s in seeds if (args.work / f"s{s}" / "sim" / "truth" / "pos_errors.csv").is_file()])
    (args.work / "plan_nees.json").write_text(json.dumps(res, indent=1))
    if args.figure is not None:
        figure(res, args.figure, " ".join(["PYTHONPATH=$PWD python benchmarks/plan_nees.py", *sys.argv[1:]]))


def print_table(method: str, r: dict) -> None:
    """Per camera and component: RMS error / predicted sigma [99 % interval], pooled NEES per group."""
    names = ("lever x", "lever y", "lever z", "rot cam x", "rot cam y", "rot cam z")
    print(f"\n{method}, {r['seeds']} seeds: RMS error / predicted sigma [99 % chi-square interval] per component "
          f"(* : interval misses [0.77, 1.3]); pooled NEES per group (99 % interval {r['interval_99_per_camera']})")
    print("| camera | " + " | ".join(names) + " | NEES lever | NEES boresight |")
    print("|---" * (len(names) + 3) + "|")
    for c, row in r["per_camera"].items():
        cells = [f"{x['ratio']:.2f} [{x['interval_99'][0]:.2f}, {x['interval_99'][1]:.2f}]"
                 + ("" if x["within_30"] else " *") for g in ("lever", "boresight") for x in row[g]["components"]]
        print(f"| {c} | " + " | ".join(cells) + f" | {row['lever']['nees']:.2f} | {row['boresight']['nees']:.2f} |")
    print(f"joint NEES lever {r['joint_nees_lever']}, boresight {r['joint_nees_boresight']} "
          f"(99 % interval {r['joint_interval_99']})", flush=True)


def figure(res: dict, path: Path, command: str) -> None:
    """Per method and camera, each component's RMS actual error / predicted sigma with its 99 %
    chi-square interval (lever x, y, z blue; rotation about camera x, y, z orange), the band 1/1.3 … 1.3."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    res = {k: v for k, v in res.items() if "per_camera" in v}
    fig, axes = plt.subplots(len(res), 1, figsize=(10, 2.6 * len(res)), sharex=True, squeeze=False)
    for ax, (m, r) in zip(axes[:, 0], res.items(), strict=True):
        cams = list(r["per_camera"])
        for i, c in enumerate(cams):
            for g, col, off in (("lever", "tab:blue", 0), ("boresight", "tab:orange", 3)):
                for k, x in enumerate(r["per_camera"][c][g]["components"]):
                    pos = 7 * i + off + k
                    lo, hi = x["interval_99"]
                    ax.errorbar(pos, x["ratio"], yerr=[[x["ratio"] - lo], [hi - x["ratio"]]], fmt="o", ms=3,
                                color=col, lw=1)
        ax.axhspan(1 / 1.3, 1.3, color="green", alpha=0.12)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylim(0.3, 4)
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yticks([0.5, 0.77, 1, 1.3, 2, 3], ["0.5", "0.77", "1", "1.3", "2", "3"])
        ax.set_title(f"{m}, {r['seeds']} seeds (nav POS): RMS error / predicted σ, 99 % interval", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[-1, 0].set_xticks([7 * i + 2.5 for i in range(len(cams))],
                           [f"{c}\nlever xyz | rot xyz" for c in cams], fontsize=8)
    fig.text(0.01, -0.01, command, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


if __name__ == "__main__":
    main()
