"""Write the outputs of a field bundle adjustment: eop.csv (with full 6×6 covariances) and eop_cov.npz
(their joint covariance between images), cameras.json, Australis parameters,
precision, residual reports and the summary (Markdown and JSON).

Units in the files: metres, degrees for angles (eop.csv), pixels for image residuals, mm for
Australis parameters. Every measurement of the input is counted in summary.json ("counts").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.ba.australis import australis_from_camera, write_australis
from mmsba.ba.eop_joint import joint_eop_covariance
from mmsba.ba.pipeline import FieldBAResult
from mmsba.ba.problem import FieldData
from mmsba.ba.project import IdMaps
from mmsba.io.atomic import write_json, write_text
from mmsba.io.cameras import CameraModel, write_cameras
from mmsba.io.csvtable import write_csv
from mmsba.io.eop import EOPTable, write_eop
from mmsba.io.eop_cov import write_eop_cov


def _names(camera) -> list[str]:
    return [s.strip() for s in camera.params_info.split(",")]


def camera_precision(names: list[str], params, idx, cov: np.ndarray) -> dict:
    """One camera's entry of camera_precision.json: estimated parameters with sigma (their unit: px, or
    none for distortion coefficients), the held ones, and the correlation matrix of the estimated ones."""
    idx = list(idx)
    d = np.sqrt(np.diag(cov)) if idx else np.zeros(0)
    return {
        "parameters": {names[k]: {"value": float(params[k]), "sigma": float(d[j])} for j, k in enumerate(idx)},
        "fixed": {names[k]: float(params[k]) for k in range(len(names)) if k not in idx},
        "correlation_order": [names[k] for k in idx],
        "correlation": (cov / np.outer(d, d)).tolist() if idx else [],
    }


def write_field_ba(
    out: str | Path, data: FieldData, fb: FieldBAResult, ids: IdMaps | None = None, pixel_size_mm: float = 0.00345
) -> dict:
    """Write every output file into ``out``; returns the summary dict (also in summary.json)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res = fb.result
    if ids is None:
        ids = IdMaps(
            {str(i.image_id): i.image_id for i in data.images},
            {str(c): c for c in data.cameras},
            {str(p.point_id): p.point_id for p in data.points},
        )
    inv_img, inv_cam, inv_pt = ids.inverse()
    imap = data.image_map()
    pmap = data.point_map()

    # eop.csv
    iids = sorted(res.eop)
    eop = np.array([res.eop[i] for i in iids]).reshape(-1, 6)
    cov = np.array([res.eop_cov[i] for i in iids]).reshape(-1, 6, 6)
    names = [inv_img[i] for i in iids]
    write_eop(out / "eop.csv", EOPTable(names, eop[:, :3], eop[:, 3:], cov=cov))
    eop_joint = _write_joint(out / "eop_cov.npz", fb, iids, names)

    # cameras.json, Australis, precision
    cams, aus, prec, aus_cams = {}, {}, {}, {}
    for cid, cam in res.cameras.items():
        name = inv_cam[cid]
        cams[name] = CameraModel(name, cam.model_name, cam.width, cam.height, np.array(cam.params))
        a, fit = australis_from_camera(cam, pixel_size_mm)
        aus_cams[name] = a
        aus[name] = {
            **a.to_dict(),
            "max_fit_residual_px": fit,
            "convention": "Fraser 1997: x, y in mm, origin image centre, y up; correction added to "
            "measured coordinates",
        }
        prec[name] = camera_precision(_names(cam), cam.params, *res.camera_cov[cid])
    write_cameras(out / "cameras.json", cams)
    write_australis(out / "cameras_australis.json", aus_cams, {k: v["max_fit_residual_px"] for k, v in aus.items()})
    write_json(out / "camera_precision.json", prec)

    # points.csv (adjusted control and tie points)
    pids = sorted(res.points)
    P = np.array([res.points[p] for p in pids]).reshape(-1, 3)
    S = np.array([np.sqrt(np.diag(res.point_cov[p])) for p in pids]).reshape(-1, 3)
    write_csv(
        out / "points.csv",
        {
            "point_id": [inv_pt[p] for p in pids],
            "E": P[:, 0],
            "N": P[:, 1],
            "U": P[:, 2],
            "sigma_E": S[:, 0],
            "sigma_N": S[:, 1],
            "sigma_U": S[:, 2],
            "role": [pmap[p].role if p in pmap else "tie" for p in pids],
        },
    )

    # residuals per image and per point
    obs = data.observations
    oi = res.obs_index
    r = res.residuals_px
    wabs = np.abs(res.w).max(axis=1) if len(res.w) else np.zeros(0)
    img_of, pt_of = obs.image_id[oi], obs.point_id[oi]
    n_i, sq_i, w_i = _grouped(img_of, iids, r, wabs)
    write_csv(out / "residuals_images.csv", {
        "image_id": [inv_img[i] for i in iids], "camera_id": [inv_cam[imap[i].camera_id] for i in iids], "n": n_i,
        "rms_x_px": _rms(sq_i[:, 0], n_i), "rms_y_px": _rms(sq_i[:, 1], n_i), "rms_px": _rms(sq_i.sum(axis=1), n_i),
        "max_abs_w": w_i})
    n_p, sq_p, w_p = _grouped(pt_of, pids, r, wabs)
    write_csv(out / "residuals_points.csv", {
        "point_id": [inv_pt[p] for p in pids], "role": [pmap[p].role if p in pmap else "tie" for p in pids],
        "n": n_p, "rms_px": _rms(sq_p.sum(axis=1), n_p), "max_abs_w": w_p})

    # flagged blunders (adjustment and check-point intersections)
    fl = {
        k: []
        for k in (
            "kind",
            "round",
            "image_id",
            "point_id",
            "w",
            "w_x",
            "w_y",
            "w_z",
            "residual_x",
            "residual_y",
            "residual_z",
            "redundancy_x",
            "redundancy_y",
        )
    }
    flagged = fb.snooping.flagged if fb.snooping else []
    for f in flagged:
        w3 = list(f.w_xy) + [float("nan")] * (3 - len(f.w_xy))
        r3 = list(f.residual) + [float("nan")] * (3 - len(f.residual))
        red = list(f.redundancy) + [float("nan")] * (2 - len(f.redundancy))
        fl["kind"].append("image measurement (px)" if f.kind == "image" else "control point (m)")
        fl["round"].append(f.round)
        fl["image_id"].append(inv_img.get(f.image_id, ""))
        fl["point_id"].append(inv_pt[f.point_id])
        fl["w"].append(f.w)
        for a, v in zip(("w_x", "w_y", "w_z"), w3, strict=True):
            fl[a].append(v)
        for a, v in zip(("residual_x", "residual_y", "residual_z"), r3, strict=True):
            fl[a].append(v)
        fl["redundancy_x"].append(red[0])
        fl["redundancy_y"].append(red[1])
    for j, w in fb.check_points.flagged_obs:
        fl["kind"].append("check-point ray (px)")
        fl["round"].append(0)
        fl["image_id"].append(inv_img[int(obs.image_id[j])])
        fl["point_id"].append(inv_pt[int(obs.point_id[j])])
        fl["w"].append(w)
        for a in ("w_x", "w_y", "w_z", "residual_x", "residual_y", "residual_z", "redundancy_x", "redundancy_y"):
            fl[a].append(float("nan"))
    write_csv(out / "flagged.csv", fl)

    # check points
    cp = fb.check_points.points
    D = np.array([p.diff for p in cp]).reshape(-1, 3)
    CS = np.array([np.sqrt(np.diag(p.cov)) for p in cp]).reshape(-1, 3)
    write_csv(
        out / "check_points.csv",
        {
            "point_id": [inv_pt[p.point_id] for p in cp],
            "dE": D[:, 0],
            "dN": D[:, 1],
            "dU": D[:, 2],
            "sigma_E": CS[:, 0],
            "sigma_N": CS[:, 1],
            "sigma_U": CS[:, 2],
            "n_rays": [p.n_rays for p in cp],
        },
    )

    summary = {
        "sigma0": res.sigma0,
        "redundancy": res.redundancy_total,
        "unknowns": res.n_unknowns,
        "iterations_last_adjustment": res.iterations,
        "snooping_rounds": fb.snooping.rounds if fb.snooping else 0,
        "robust_start": _robust_summary(fb),
        "termination": res.termination,
        "time_s": fb.time_s,
        "datum": res.datum,
        "counts": fb.counts,
        "resection_failed": {inv_img[i]: why for i, why in fb.resection.failed.items()},
        "check_points": fb.check_points.statistics(),
        "check_points_not_intersected": {inv_pt[p]: why for p, why in fb.check_points.not_intersected.items()},
        "points_without_start": {inv_pt[p]: why for p, why in fb.points_without_start.items()},
        # eop.csv start poses not used (their control points' RMS in px; "behind" the camera)
        "start_poses_not_used": {k: (round(v, 1) if np.isfinite(v) else "behind the camera")
                                 for k, v in fb.start_poses_not_used.items()},
        "australis_max_fit_residual_px": {k: v["max_fit_residual_px"] for k, v in aus.items()},
        "covariances": "all scaled by sigma0^2",
        "eop_joint_covariance": eop_joint,
    }
    write_json(out / "summary.json", summary)
    write_text(out / "summary.md", summary_markdown(summary, prec))
    return summary


def _robust_summary(fb: FieldBAResult) -> dict | str:
    """The robust start's figures (round 0 of flagged.csv), or why there was none."""
    sn = fb.snooping
    if sn is None or not sn.robust_start:
        return "none"
    return {"sigma_hat": sn.robust_sigma, "threshold_abs_e_over_sigma_hat": sn.gross_threshold,
            "removed": sum(f.round == 0 and f.kind == "image" for f in sn.flagged),
            "taken_back": len(sn.readmitted)}


def _write_joint(path: Path, fb: FieldBAResult, iids: list[int], names: list[str]) -> str:
    """Write the EOPs' joint covariance between images (eop_cov.npz, :mod:`mmsba.io.eop_cov`); returns
    the file name, or why there is none (the inner datum)."""
    if fb.result.datum == "inner" or fb.problem.stats is None:
        return f"none: not available for the {fb.result.datum} datum"
    write_eop_cov(path, joint_eop_covariance(fb.problem, fb.result, iids, names))
    return path.name


def _robust_line(r: dict | str) -> str:
    if not isinstance(r, dict):
        return "- robust start: none"
    return (f"- robust start (Cauchy loss): {r['removed']} measurements removed at |e|/σ̂ > "
            f"{r['threshold_abs_e_over_sigma_hat']:.2f} (σ̂ {r['sigma_hat']:.3f}; round 0 of flagged.csv), "
            f"{r['taken_back']} more taken back at the least-squares solution")


def summary_markdown(s: dict, prec: dict) -> str:
    c = s["counts"]
    lines = [
        "# Field bundle adjustment",
        "",
        f"- sigma0 (a posteriori, unit weight): **{s['sigma0']:.4f}**  (redundancy {s['redundancy']:.0f}, "
        f"{s['unknowns']} unknowns, datum: {s['datum']})",
        f"- iterations (last adjustment): {s['iterations_last_adjustment']}, snooping rounds: "
        f"{s['snooping_rounds']}, time {s['time_s']:.2f} s, termination {s['termination']}",
        _robust_line(s.get("robust_start", "none")),
        "- covariances and sigmas are scaled by sigma0²",
        "",
        "## Counts",
        "",
        "| item | count |",
        "|---|---|",
    ]
    lines += [f"| {k.replace('_', ' ')} | {v} |" for k, v in c.items()]
    if s["resection_failed"]:
        lines += ["", f"## Images without a start value ({len(s['resection_failed'])})", ""]
        lines += [f"- {k}: {v}" for k, v in sorted(s["resection_failed"].items())]
    lines += ["", "## Cameras (value ± sigma)", ""]
    for name, p in prec.items():
        lines += [f"### {name}", "", "| parameter | value | sigma |", "|---|---|---|"]
        lines += [f"| {k} | {v['value']:.6g} | {v['sigma']:.3g} |" for k, v in p["parameters"].items()]
        lines += [f"- Australis fit: largest residual {s['australis_max_fit_residual_px'][name]:.3f} px", ""]
    if s["check_points"]:
        lines += [
            "## Check points (intersected − surveyed, m)",
            "",
            "| | E | N | U | 2D | 3D |",
            "|---|---|---|---|---|---|",
        ]
        for stat in ("AVG", "STD", "RMS"):
            lines.append(
                f"| {stat} | "
                + " | ".join(f"{s['check_points'][k][stat]:.4f}" for k in ("E", "N", "U", "2D", "3D"))
                + " |"
            )
    return "\n".join(lines) + "\n"


def _grouped(keys: np.ndarray, ids, r: np.ndarray, wabs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per id of ``ids``: the number of residual rows whose key it is, the sums of their squared x and y
    residuals (n, 2), and their largest |w| (NaN where none)."""
    ids = np.asarray(list(ids))
    order = np.argsort(ids, kind="stable")
    pos = np.searchsorted(ids[order], keys)
    pos = np.minimum(pos, max(len(ids) - 1, 0))
    hit = (ids[order][pos] == keys) if len(ids) else np.zeros(len(keys), bool)
    g = order[pos[hit]]
    n = np.bincount(g, minlength=len(ids))
    sq = np.stack([np.bincount(g, weights=r[hit, k] ** 2, minlength=len(ids)) for k in (0, 1)], axis=1)
    wmax = np.full(len(ids), -np.inf)
    np.maximum.at(wmax, g, wabs[hit])
    return n, sq, np.where(n > 0, wmax, np.nan)


def _rms(sum_sq: np.ndarray, n: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(sum_sq / np.maximum(n, 1)), np.nan)
