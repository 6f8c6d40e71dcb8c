"""The planner's outputs: report.md, report.html, plan.json, eop_predicted.csv, calibration_predicted_<method>.json
and the plots (boresight sigma against rounds or stations, DG sigma against object distance).
Degrees and millimetres only here."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_json, write_text
from mmsba.io.calibration import write_calibration
from mmsba.plan.predict import FACTOR_NAMES, Prediction
from mmsba.plan.search import dg_sigma, focal_lengths


def _png(fig) -> bytes:
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _fig(w=6.4, h=4.0):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(w, h))


def curve_plot(curve: list[dict], over: str, methods, target_deg: float | None) -> bytes:
    """Worst predicted boresight sigma (deg, per axis about the camera axes, over cameras) per candidate."""
    fig, ax = _fig()
    x = [r[over] for r in curve]
    for m in methods:
        ax.plot(x, [np.degrees(r[m]["boresight_worst_rad"]) for r in curve], "o-", label=m)
    if target_deg is not None:
        ax.axhline(target_deg, color="k", ls="--", lw=1, label=f"target {target_deg:g}°")
    ax.set_xlabel(over)
    ax.set_ylabel("predicted boresight σ, worst axis and camera (deg)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    return _png(fig)


def dg_plot(dg: dict[str, dict], target_m: float | None, target_d: float | None) -> bytes:
    """Predicted DG sigma (m, worst camera) against object distance, per method, with its parts (two-step)."""
    fig, ax = _fig()
    for m, g in dg.items():
        d = g["distance_m"]
        ax.plot(d, [max(rows[k]["total"] for rows in g["per_camera"].values()) for k in range(len(d))], "o-",
                label=f"{m}: total")
    g = next(iter(dg.values()))
    d = g["distance_m"]
    for part, col in (("calibration", "tab:green"), ("pos_attitude", "tab:red"), ("pos_position", "tab:purple"),
                      ("image", "tab:brown")):
        ax.plot(d, [max(rows[k][part] for rows in g["per_camera"].values()) for k in range(len(d))], ls="--",
                lw=1, color=col, label=f"{next(iter(dg))}: {part.replace('_', ' ')}")
    if target_m is not None:
        ax.axhline(target_m, color="k", lw=1, ls="--")
        if target_d is not None:
            ax.plot([target_d], [target_m], "kx", ms=9, label=f"target {target_m:g} m at {target_d:g} m")
    ax.set_xlabel("object distance (m)")
    ax.set_ylabel("predicted DG σ across the ray, worst camera (m)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _png(fig)


def _cal_rows(pred: Prediction, method: str) -> list[list[str]]:
    rows = []
    for cid, c in pred.methods[method].cameras.items():
        s = c.sigma
        mark = " †" if c.near_gimbal_lock else ""
        rows.append([f"{cid}{mark}", ", ".join(f"{v * 1e3:.2f}" for v in s[:3]),
                     ", ".join(f"{v:.4f}" for v in np.degrees(c.rotation_sigma_cam)),
                     ", ".join(f"{v:.4f}" for v in np.degrees(s[3:]))])
    return rows


def _eop_rows(pred: Prediction) -> tuple[list[list[str]], dict]:
    """Per camera the median and largest predicted EOP sigmas: position (mm, 3D) and attitude about the
    camera axes (deg, worst axis)."""
    from mmsba.io.eop import rotation_sigma_cam

    eop = pred.eop
    cam_of = {i: i.rsplit("_", 1)[-1] for i in eop.image_ids}
    pos = np.sqrt(np.sum(eop.sigma[:, :3] ** 2, axis=1))
    rot = np.degrees(rotation_sigma_cam(eop)).max(axis=1)
    rows, js = [], {}
    for cid in sorted(set(cam_of.values())):
        k = np.array([cam_of[i] == cid for i in eop.image_ids])
        js[cid] = {"images": int(k.sum()), "position_3d_m_median": float(np.median(pos[k])),
                   "position_3d_m_max": float(pos[k].max()), "rotation_cam_deg_median": float(np.median(rot[k])),
                   "rotation_cam_deg_max": float(rot[k].max())}
        rows.append([cid, str(int(k.sum())), f"{np.median(pos[k]) * 1e3:.1f} / {pos[k].max() * 1e3:.1f}",
                     f"{np.median(rot[k]):.4f} / {rot[k].max():.4f}"])
    return rows, js


def write_plan(out: str | Path, pred: Prediction, search: dict | None = None, sweep: list[dict] | None = None,
               command: str = "") -> dict:
    """Write the planner's outputs into ``out``; returns plan.json's content."""
    from mmsba.report import html as hp

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    methods = list(pred.methods)
    spec = pred.spec
    f = focal_lengths(pred)
    dg = {m: dg_sigma(pred, m, spec.distances_m, f) for m in methods}
    for m, cal in pred.methods.items():
        write_calibration(out / f"calibration_predicted_{m}.json", cal)
    shutil.copyfile(pred.work / "ba" / "eop.csv", out / "eop_predicted.csv")
    eop_rows, eop_js = _eop_rows(pred)
    sig_head = ["camera", "lever arm σ x, y, z (mm)", "boresight σ about camera x, y, z (deg)",
                "boresight σ omega, phi, kappa (deg)"]
    gimbal = any(c.near_gimbal_lock for cal in pred.methods.values() for c in cal.cameras.values())
    note = ("† near gimbal lock (|phi| > 80°): omega and kappa are not separable there; read the sigmas "
            "about the camera's own axes.") if gimbal else ""
    ps = pred.pos_sigma
    md = ["# Mission plan: predicted precision", "",
          f"Command: `{command}`" if command else "",
          "", "Predicted from the adjustments' covariances on noise-free simulated measurements of the planned "
          "mission (every stated sigma kept, a-priori variance factor 1; no Monte Carlo). The POS error model "
          f"is the navigation filter's own error chain for the {spec.imu_grade}-grade IMU on this trajectory.", "",
          f"Mission: {spec.rounds} round(s), {len(spec.stations)} stations, {len(spec.headings_rad)} headings, "
          f"{pred.counts['exposures']} exposures, {pred.counts['images']} images, {pred.counts['observations']} "
          f"image measurements, {pred.counts['mission_s'] / 60:.1f} min; image noise {spec.noise_px:g} px; "
          f"median POS sigma at the exposures: {', '.join(f'{v * 1e3:.1f}' for v in ps[:3])} mm (E, N, U), "
          f"{', '.join(f'{v:.4f}' for v in np.degrees(ps[3:]))}° (roll, pitch, heading).", ""]
    for m in methods:
        md += [f"## Lever arm and boresight, {m}", "", hp.markdown_table(sig_head, _cal_rows(pred, m))]
        if note:
            md += [note, ""]
    md += ["## EOPs (every image; eop_predicted.csv)", "",
           hp.markdown_table(["camera", "images", "position σ 3D median / max (mm)",
                      "attitude σ about camera axes, worst axis, median / max (deg)"], eop_rows)]
    d_rows = []
    for k, D in enumerate(spec.distances_m):
        row = [f"{D:g}"]
        for m in methods:
            row.append(f"{max(r[k]['total'] for r in dg[m]['per_camera'].values()):.4f}")
        g = dg[methods[0]]["per_camera"]
        row += [f"{max(r[k][p] for r in g.values()):.4f}" for p in ("calibration", "pos_position", "pos_attitude",
                                                                       "image")]
        d_rows.append(row)
    g0 = dg[methods[0]]
    md += ["## DG point at object distances (a point at that known distance on the optical axis, one ray: "
           "3D σ, worst camera)", "",
           hp.markdown_table(["distance (m)", *[f"{m} total (m)" for m in methods],
                      f"{methods[0]}: calibration", "POS position", "POS attitude", "image"], d_rows),
           f"POS of the survey: {', '.join(f'{v * 1e3:.1f}' for v in g0['pos_sigma_m'])} mm, "
           f"{', '.join(f'{v:.4f}' for v in g0['att_sigma_deg'])}° ({g0['pos_from']}). An error of the distance "
           "itself (what intersecting several rays finds) is not in these sigmas.", "", "![DG sigma](dg_sigma.png)", ""]
    plots = {"dg_sigma.png": dg_plot(dg, search["targets"]["dg_m"] if search else None,
                                     search["targets"]["dg_distance_m"] if search else None)}
    curve, over = (search["curve"], search["over"]) if search else (sweep, "rounds") if sweep else (None, None)
    if curve:
        tgt = search["targets"]["boresight_rad"] if search else None
        plots["boresight_sigma.png"] = curve_plot(curve, over, methods, None if tgt is None else np.degrees(tgt))
        md += [f"## Boresight σ against {over}", "",
               hp.markdown_table([over, "mission (min)", *[f"{m}: worst boresight σ (deg)" for m in methods],
                          *([f"{m}: DG σ at {search['targets']['dg_distance_m']:g} m (m)" for m in methods]
                            if search else [])],
                         [[str(r[over]), f"{r['mission_s'] / 60:.1f}",
                           *[f"{np.degrees(r[m]['boresight_worst_rad']):.4f}" for m in methods],
                           *([f"{r[m]['dg_worst_m']:.4f}" for m in methods] if search else [])] for r in curve]),
               "![boresight sigma](boresight_sigma.png)", ""]
    if search:
        t = search["targets"]
        want = " and ".join(x for x in (
            f"boresight σ ≤ {np.degrees(t['boresight_rad']):g}° per axis about the camera axes"
            if t["boresight_rad"] is not None else "",
            f"DG σ ≤ {t['dg_m']:g} m at {t['dg_distance_m']:g} m" if t["dg_m"] is not None else "") if x)
        md += ["## Target search", "", f"Target: {want}, every camera.", ""]
        for m in methods:
            n = search["reached"][m]
            md.append(f"- {m}: " + (f"**{n} {search['over']}**" if n is not None else
                                    f"not reached with up to {search['curve'][-1][search['over']]} {search['over']}"))
        fa = search["factors"]
        ws = fa["worst_sigma_rad"]
        md += ["", f"Limiting factor (two-step, at {search['factors_at']} {search['over']}): "
               f"**{fa['limiting_name']}**. Worst boresight σ (deg) with each factor removed:", "",
               hp.markdown_table(["case", "σ (deg)"], [["as planned", f"{np.degrees(ws['all']):.4f}"]] + [
                   [f"without {FACTOR_NAMES[k]}", f"{np.degrees(ws[k]):.4f}"] for k in ("pos", "control",
                                                                                        "principal_point")]
                   + [["image geometry alone (all three removed)", f"{np.degrees(ws['geometry']):.4f}"]])]
    md = [x for x in md if x is not None]
    write_text(out / "report.md", "\n".join(md) + "\n")
    for name, png in plots.items():
        (out / name).write_bytes(png)
    parts = [hp.paragraph(x) for x in md[4:6] if x]
    for m in methods:
        parts.append(hp.table(f"Lever arm and boresight, {m}", sig_head, _cal_rows(pred, m)))
    parts.append(hp.table("EOPs", ["camera", "images", "position σ median / max (mm)",
                                   "attitude σ about camera axes median / max (deg)"], eop_rows))
    parts += [hp.image(png, name) for name, png in plots.items()]
    write_text(out / "report.html", hp.page("Mission plan: predicted precision", parts))
    js = {"mission": spec.describe(), "counts": pred.counts, "seconds": pred.seconds,
          "pos_sigma_median": {"enu_m": ps[:3].tolist(), "rpy_deg": np.degrees(ps[3:]).tolist()},
          "methods": {m: {c: {"lever_arm_sigma_m": k.sigma[:3].tolist(),
                              "boresight_sigma_cam_deg": np.degrees(k.rotation_sigma_cam).tolist(),
                              "boresight_sigma_opk_deg": np.degrees(k.sigma[3:]).tolist(),
                              "near_gimbal_lock": k.near_gimbal_lock}
                          for c, k in cal.cameras.items()} for m, cal in pred.methods.items()},
          "eop": eop_js, "dg": dg, "two_step_parts_rotation_cam_deg": {
              c: {k: np.degrees(np.sqrt(np.diag(v))).tolist() for k, v in p.items()} for c, p in pred.parts.items()}}
    if curve:
        js["curve"] = {"over": over, "rows": curve}
    if search:
        js["search"] = {k: v for k, v in search.items() if k not in ("predictions", "curve")}
    write_json(out / "plan.json", js)
    return js
