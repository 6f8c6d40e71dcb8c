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
the joint NEES over all cameras with the cross covariances (18 dof × seeds).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration_nees import _seeds, prepare  # noqa: E402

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


def evaluate(pred: SystemCalibration, records: list[dict]) -> dict:
    """Errors and stated covariances of ``records`` (see :func:`seed_record`) against the predicted
    covariance ``pred``."""
    cams, C = cam_axis_covariance(pred)
    n = len(records)
    for r in records:
        if r["cameras"] != cams:
            raise ValueError(f"a result's cameras {r['cameras']} are not the plan's {cams}")
    E = np.array([r["errors"] for r in records])  # (n, 6k)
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
        if args.results is not None:
            args.results.parent.mkdir(parents=True, exist_ok=True)
            with args.results.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            if args.drop:
                shutil.rmtree(d)
        print(f"seed {s} ready", flush=True)
    res = {}
    for m in FILES:
        res[m] = evaluate(read_calibration(plan / f"calibration_predicted_{m}.json"), runs[m])
        print_table(m, res[m])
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
    """Per method and camera: RMS actual error / RMS predicted sigma of lever arm and boresight, with the
    band ±30 % and the 99 % interval of sqrt(NEES)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(res), figsize=(5.2 * len(res), 3.8), sharey=True)
    for ax, (m, r) in zip(np.atleast_1d(axes), res.items(), strict=True):
        cams = list(r["per_camera"])
        x = np.arange(len(cams))
        for k, (g, col) in enumerate((("lever", "tab:blue"), ("boresight", "tab:orange"))):
            ax.bar(x + (k - 0.5) * 0.38, [r["per_camera"][c][g]["rms_error_over_predicted"] for c in cams], 0.36,
                   color=col, label=f"{g}: RMS error / predicted σ")
            ax.plot(x + (k - 0.5) * 0.38, [np.sqrt(r["per_camera"][c][g]["nees"]) for c in cams], "kD", ms=4,
                    label="√(pooled NEES), 3 dof × seeds" if k == 0 else None)
        lo, hi = np.sqrt(r["interval_99_per_camera"])
        ax.axhspan(lo, hi, color="green", alpha=0.12, label="99 % interval of √NEES")
        for y in (0.7, 1.3):
            ax.axhline(y, color="k", ls=":", lw=1)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xticks(x, cams)
        ax.set_title(f"{m}, {r['seeds']} seeds (nav POS)")
        ax.grid(alpha=0.3, axis="y")
    np.atleast_1d(axes)[0].set_ylabel("actual / predicted (dotted: ±30 %)")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="lower left")
    fig.text(0.01, -0.02, command, fontsize=7)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


if __name__ == "__main__":
    main()
