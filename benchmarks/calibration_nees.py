"""NEES of the lever-arm/boresight calibration over seeds of the simulated calibration mission, end to end:
``mmsba simulate`` (raw IMU + GNSS through the navigation filter and smoother) → ``mmsba field-ba`` →
``mmsba boresight --method one-step`` (which also writes the two-step result), each seed's stated
covariances against the simulator's truth.

    PYTHONPATH=$PWD python benchmarks/calibration_nees.py --work /tmp/calnees --seeds 0-7 [--run-name after]

Existing simulate/field-ba folders under --work are reused; --tau forces the Gauss–Markov fallback
(``use_trajectory_chain=False``) for the comparison. Per method and component (lever x, y, z; omega, phi,
kappa) the mean squared normalised error over seeds × cameras, and per group (6 lever arms, 6 boresights)
the joint NEES with the cameras' cross covariances, chi-square with 18 dof per seed, pooled: a correct
estimator lies in the 95 % interval shown.

``--variants`` (two-step only, in process, no one-step run) compares the EOP error models on the same
field adjustments: ``sigmas`` (eop.csv's diagonal sigmas, independent images, plus the principal-point
term: the behaviour before the covariance columns), ``full6`` (each image's full 6×6, still independent
images, plus the principal-point term) and ``joint`` (eop_cov.npz: the joint covariance between images,
which holds the intrinsics' uncertainty itself):

    PYTHONPATH=$PWD python benchmarks/calibration_nees.py --work /tmp/calnees --seeds 0-23 --variants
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

from mmsba.geometry.rigid import calibration_from_body_from_cam
from mmsba.io.calibration import read_calibration


def save_seed_record(results: Path | None, rec: dict, work: Path, drop: bool) -> None:
    """Append one seed's record to the JSON-lines file ``results`` and, with ``drop``, delete its work folder
    (only once the record is saved)."""
    if results is None:
        return
    results.parent.mkdir(parents=True, exist_ok=True)
    with results.open("a") as f:
        f.write(json.dumps(rec) + "\n")
    if drop:
        shutil.rmtree(work)


def _seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def _cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "cli.main", *args], check=True, stdout=subprocess.DEVNULL)


def prepare(work: Path, seed: int, run: str, tau: bool) -> Path:
    d = work / f"s{seed}"
    if not (d / "ba" / "eop.csv").is_file():
        _cli("simulate", "--scenario", "calibration", "--seed", str(seed), "--out", str(d / "sim"))
        _cli("field-ba", str(d / "sim" / "project"), "--out", str(d / "ba"))
    if not (d / run / "calibration.json").is_file():
        if tau:
            from mmsba.calibration.run import run_boresight

            run_boresight(d / "sim" / "project", d / run, eop_path=d / "ba" / "eop.csv",
                          cameras_path=d / "ba" / "cameras.json", method="one-step", use_trajectory_chain=False)
        else:
            _cli("boresight", str(d / "sim" / "project"), "--eop", str(d / "ba" / "eop.csv"), "--cameras",
                 str(d / "ba" / "cameras.json"), "--method", "one-step", "--out", str(d / run))
    return d


def errors(cal_path: Path, truth_path: Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Stacked errors (6 cameras × 6) and their joint covariance (36, 36) with the cross covariances."""
    cal, truth = read_calibration(cal_path), read_calibration(truth_path).cameras
    cams = list(cal.cameras)
    e, C = [], np.zeros((6 * len(cams), 6 * len(cams)))
    for i, a in enumerate(cams):
        t = truth[a].body_from_cam
        d_opk = calibration_from_body_from_cam(cal.cameras[a].body_from_cam)[1] - calibration_from_body_from_cam(t)[1]
        e.append(np.concatenate([cal.cameras[a].lever_arm - t.t, (d_opk + np.pi) % (2 * np.pi) - np.pi]))
        C[6 * i:6 * i + 6, 6 * i:6 * i + 6] = cal.cameras[a].covariance
        for j, b in enumerate(cams):
            if j > i and (X := cal.cross_covariance(a, b)) is not None:
                C[6 * i:6 * i + 6, 6 * j:6 * j + 6] = X
                C[6 * j:6 * j + 6, 6 * i:6 * i + 6] = X.T
    return np.concatenate(e), C, cal.meta.get("trajectory_errors", {}).get("source", "gauss-markov")


def table(d: Path, run: str) -> None:
    """Markdown table: per camera the lever-arm error norm (m) and boresight rotation error (deg) of both
    methods, with the stated rotation sigma (largest axis)."""
    from mmsba.calibration.two_step import rotation_covariance
    from mmsba.geometry.rotations import angle_between

    truth = read_calibration(d / "sim" / "truth" / "calibration.json").cameras
    cals = [read_calibration(d / run / n).cameras for n in ("calibration_two_step.json", "calibration.json")]
    print("| camera | two-step lever error (m) | two-step boresight error (deg) ± sigma | one-step lever error (m) "
          "| one-step boresight error (deg) ± sigma |\n|---|---|---|---|---|")
    for cid in cals[0]:
        t = truth[cid].body_from_cam
        cells = []
        for cal in cals:
            c = cal[cid]
            s = np.degrees(np.sqrt(np.linalg.eigvalsh(rotation_covariance(c)).max()))
            cells += [f"{np.linalg.norm(c.lever_arm - t.t):.4f}",
                      f"{np.degrees(angle_between(c.body_from_cam.R, t.R)):.4f} ± {s:.4f}"]
        print(f"| {cid} | " + " | ".join(cells) + " |")


def markov(d: Path) -> None:
    """Is a pose-only Markov chain between consecutive exposures (what a per-pair prior could carry) an
    adequate stand-in for the chain's joint covariance C? Cov(x_i, x_j) ≈ Φ_i … Φ_{j−1} Σ_j with
    Φ_k = C_{k,k+1} Σ_{k+1}⁻¹. Printed: the sigma of the GLS mean of a pose constant over all exposures
    (E, N, U m; roll, pitch, heading deg) that each model states, and the actual one when the errors
    follow C."""
    from mmsba.georef.poses import chain_parameter_covariance
    from mmsba.io.project import load_project
    from mmsba.trajectory import Trajectory

    p = load_project(d / "sim" / "project")
    traj = Trajectory(p.trajectory, p.field.frame)
    t = np.unique(p.images.time)
    pose = traj.interpolate(t)
    C = chain_parameter_covariance(p.trajectory_cov, traj, t, pose.position, pose.rpy)
    K = len(t)

    def blk(i, j):
        return C[6 * i:6 * i + 6, 6 * j:6 * j + 6]

    A = np.zeros_like(C)
    for j in range(K):
        A[6 * j:6 * j + 6, 6 * j:6 * j + 6] = M = blk(j, j)
        for i in range(j - 1, -1, -1):
            M = blk(i, i + 1) @ np.linalg.solve(blk(i + 1, i + 1), M)
            A[6 * i:6 * i + 6, 6 * j:6 * j + 6], A[6 * j:6 * j + 6, 6 * i:6 * i + 6] = M, M.T
    H = np.tile(np.eye(6), (K, 1))
    sc = np.array([1.0] * 3 + [np.degrees(1.0)] * 3)
    for name, S in (("exact chain", C), ("pose-only Markov", A)):
        N = np.linalg.inv(H.T @ np.linalg.solve(S, H))
        G = N @ H.T @ np.linalg.inv(S)
        print(f"{name}: stated {np.round(np.sqrt(np.diag(N)) * sc, 4).tolist()}, "
              f"actual {np.round(np.sqrt(np.diag(G @ C @ G.T)) * sc, 4).tolist()}")


VARIANTS = ("sigmas", "full6", "joint")


def variant_errors(d: Path, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """Two-step on seed folder ``d`` with the EOP error model ``variant`` (see the module docstring):
    the stacked errors (cameras × 6) and their joint covariance, as :func:`errors`."""
    import tempfile
    import warnings

    from mmsba.calibration.run import _cameras_with_eops, _eop_joint, _principal_point_common
    from mmsba.calibration.two_step import TwoStepOptions, two_step
    from mmsba.io.calibration import write_calibration
    from mmsba.io.eop import EOPTable, read_eop
    from mmsba.io.project import load_project
    from mmsba.trajectory import Trajectory

    project = load_project(d / "sim" / "project")
    eop_file = d / "ba" / "eop.csv"
    eop = read_eop(eop_file)
    if variant == "sigmas":
        eop = EOPTable(eop.image_ids, eop.center, eop.opk, eop.sigma, eop.lines)
    elif variant == "full6" and eop.cov is None:
        raise SystemExit(f"{eop_file} has no covariance columns: rerun field-ba")
    opts = TwoStepOptions()
    traj = Trajectory(project.trajectory, project.field.frame, max_gap_s=opts.max_gap_s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        common = _principal_point_common(eop_file.parent / "camera_precision.json")
    n_images = {c: project.images.camera_ids.count(c) for c in sorted(set(project.images.camera_ids))}
    eop, _ = _cameras_with_eops(eop, project.images, n_images, eop_file)
    joint = _eop_joint(eop, eop_file) if variant == "joint" else None
    if variant == "joint" and joint is None:
        raise SystemExit(f"no eop_cov.npz beside {eop_file}: rerun field-ba")
    cal, _ = two_step(eop, project.images, traj, opts=opts, common_rotation_cov=common,
                      chain=project.trajectory_cov, eop_joint=joint)
    with tempfile.TemporaryDirectory() as tmp:
        write_calibration(Path(tmp) / "c.json", cal)  # through the file, as DG would read it
        e, C, _ = errors(Path(tmp) / "c.json", d / "sim" / "truth" / "calibration.json")
    return e, C


def nees_summary(pairs: list[tuple[np.ndarray, np.ndarray]], seeds: list[int]) -> dict:
    """Per-component NEES (mean over seeds × cameras) and the joint lever / boresight NEES per dof pooled
    over seeds, each with its 95 % chi-square interval."""
    z2, joint = [], {"lever": [], "boresight": []}
    for e, C in pairs:
        z2.append((e / np.sqrt(np.diag(C))) ** 2)
        for g, off in (("lever", 0), ("boresight", 3)):
            idx = np.array([6 * k + off + m for k in range(len(e) // 6) for m in range(3)])
            joint[g].append(float(e[idx] @ np.linalg.solve(C[np.ix_(idx, idx)], e[idx])))
    n, dof = len(seeds), 3 * (len(pairs[0][0]) // 6)
    z2 = np.array(z2).reshape(n, -1, 6)
    units = np.array([1e3] * 3 + [np.degrees(1.0)] * 3)  # mm, deg
    sig = np.array([np.sqrt(np.diag(C)) for _, C in pairs]).reshape(n, -1, 6) * units
    err = np.array([e for e, _ in pairs]).reshape(n, -1, 6) * units
    res = {"seeds": seeds, "nees_per_component": z2.mean(axis=(0, 1)).round(2).tolist(),
           "rms_error_mm_deg": np.sqrt((err**2).mean(axis=(0, 1))).round(4).tolist(),
           "rms_stated_sigma_mm_deg": np.sqrt((sig**2).mean(axis=(0, 1))).round(4).tolist(),
           "components": ["lever_x", "lever_y", "lever_z", "omega", "phi", "kappa"],
           "interval_95_if_seeds_independent_only": (chi2.ppf([0.025, 0.975], n) / n).round(2).tolist()}
    for g, v in joint.items():
        res[f"joint_nees_{g}_per_dof"] = round(float(np.sum(v)) / (dof * n), 2)
        res[f"joint_nees_{g}_per_seed"] = np.round(np.array(v) / dof, 2).tolist()
    res["joint_interval_95"] = (chi2.ppf([0.025, 0.975], dof * n) / (dof * n)).round(2).tolist()
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--run-name", default="cal")
    ap.add_argument("--tau", action="store_true", help="force the Gauss–Markov fallback (no error chain)")
    ap.add_argument("--table", action="store_true", help="also print the per-camera errors of the first seed")
    ap.add_argument("--markov", action="store_true", help="also compare the chain with a pose-only Markov "
                    "approximation on the first seed")
    ap.add_argument("--variants", action="store_true", help="two-step only: compare the EOP error models "
                    f"{', '.join(VARIANTS)} on existing simulate/field-ba folders")
    args = ap.parse_args()
    seeds = _seeds(args.seeds)
    if args.variants:
        out = {}
        for v in VARIANTS:
            pairs = []
            for s in seeds:
                d = args.work / f"s{s}"
                if not (d / "ba" / "eop.csv").is_file():
                    _cli("simulate", "--scenario", "calibration", "--seed", str(s), "--out", str(d / "sim"))
                    _cli("field-ba", str(d / "sim" / "project"), "--out", str(d / "ba"))
                pairs.append(variant_errors(d, v))
            out[v] = {"eop_errors": v, **nees_summary(pairs, seeds)}
            print(json.dumps(out[v]))
        (args.work / "nees_variants.json").write_text(json.dumps(out, indent=1))
        return
    if args.markov:
        markov(prepare(args.work, seeds[0], args.run_name, args.tau))
    if args.table:
        table(prepare(args.work, seeds[0], args.run_name, args.tau), args.run_name)
    out = {}
    for name in ("calibration_two_step.json", "calibration.json"):
        z2, joint, src = [], {"lever": [], "boresight": []}, set()
        for s in seeds:
            d = prepare(args.work, s, args.run_name, args.tau)
            e, C, source = errors(d / args.run_name / name, d / "sim" / "truth" / "calibration.json")
            src.add(source)
            z2.append((e / np.sqrt(np.diag(C))) ** 2)
            for g, off in (("lever", 0), ("boresight", 3)):
                idx = np.array([6 * k + off + m for k in range(len(e) // 6) for m in range(3)])
                joint[g].append(float(e[idx] @ np.linalg.solve(C[np.ix_(idx, idx)], e[idx])))
        z2 = np.array(z2).reshape(len(seeds), -1, 6)
        n = len(seeds)
        res = {"method": "one-step" if name == "calibration.json" else "two-step", "trajectory_errors": sorted(src),
               "seeds": seeds, "nees_per_component": z2.mean(axis=(0, 1)).round(2).tolist(),
               "components": ["lever_x", "lever_y", "lever_z", "omega", "phi", "kappa"],
               "interval_95_if_seeds_independent_only": (chi2.ppf([0.025, 0.975], n) / n).round(2).tolist()}
        for g, v in joint.items():
            res[f"joint_nees_{g}_per_dof"] = round(float(np.sum(v)) / (18 * n), 2)
            res[f"joint_nees_{g}_per_seed"] = np.round(np.array(v) / 18, 2).tolist()
        res["joint_interval_95"] = (chi2.ppf([0.025, 0.975], 18 * n) / (18 * n)).round(2).tolist()
        out[res["method"]] = res
        print(json.dumps(res))
    (args.work / f"nees_{args.run_name}.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
