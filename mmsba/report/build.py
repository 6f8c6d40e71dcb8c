"""`mmsba report`: the accuracy report of a DG run folder (see :mod:`mmsba.georef.run`).

Writes ``report.md``, ``report.json``, ``report.html`` (self-contained, plots embedded),
``table3.csv``, ``checkpoints.csv``, the plots as PNG, ``overview.png`` when offscreen rendering
works, and with ``compare`` the other run's Table 3 and the paper's Table 6 (``table6.csv``).
``compare`` is the reference run ("before", e.g. without control-point feedback); the reported run is
"after": Table 6 = (RMS_before - RMS_after) / RMS_after.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_json, write_text
from mmsba.io.csvtable import read_csv, write_csv
from mmsba.io.errors import InputError, load_json
from mmsba.io.run_folder import staged_run_folder
from mmsba.report import html as hp
from mmsba.report.accuracy import COLUMNS, ROWS, table3_csv_columns, table3_markdown
from mmsba.report.compare import ratio_text, table6, table6_markdown
from mmsba.report.consistency import verify_run
from mmsba.report.plots import distance_plot, histogram_plot, plan_plot

CHECK_COLUMNS = ["point_id", "dE", "dN", "dH", "d2D", "d3D", "object_distance_m", "n_rays", "sigma_E", "sigma_N",
                 "sigma_U", "nees", "flag"]


def load_run(run_dir: str | Path) -> dict:
    """A DG run folder's summary (dg.json) and tables, as arrays (mapping-frame m)."""
    run_dir = Path(run_dir)
    summary = _nan_to_none(load_json(run_dir / "dg.json",
                                     "file not found (not a DG run folder: run `mmsba dg` first)"))
    for key in ("table3", "nees"):
        if not isinstance(summary, dict) or not isinstance(summary.get(key), dict):
            raise InputError(run_dir / "dg.json", f"not a DG summary: no '{key}' object", column=key)
    ck = read_csv(run_dir / "checkpoints.csv", CHECK_COLUMNS)
    pts = read_csv(run_dir / "points.csv", ["point_id", "E", "N", "U", "flag"])
    tr = read_csv(run_dir / "trajectory.csv", ["E", "N", "U"], ["time"])
    im = read_csv(run_dir / "images.csv", ["E", "N", "U"])
    p_ids = pts.ids("point_id")
    p_xyz = np.column_stack([pts.number(c, default=np.nan) for c in ("E", "N", "U")])
    pidx = {p: i for i, p in enumerate(p_ids)}
    c_ids = ck.ids("point_id") if len(ck) else []
    for p, line in zip(c_ids, ck.lines, strict=True):
        if p not in pidx:
            raise InputError(ck.path, f"check point '{p}' is not in points.csv", line, "point_id")
    d = np.column_stack([ck.number(c) for c in ("dE", "dN", "dH")]) if len(ck) else np.empty((0, 3))
    summary["table3"] = verify_run(run_dir, summary, c_ids, d, ck.rows["flag"], p_ids)
    return {
        "dir": run_dir, "summary": summary, "check_ids": c_ids, "d": d,
        "distance": ck.number("object_distance_m", default=np.nan), "n_rays": ck.number("n_rays"),
        "sigma": np.column_stack([ck.number(c, default=np.nan) for c in ("sigma_E", "sigma_N", "sigma_U")])
        if len(ck) else np.empty((0, 3)),
        "nees": ck.number("nees", default=np.nan), "flag": ck.rows["flag"],
        "sigma3_total": ck.number("sigma_3d_with_survey", default=np.nan),
        "check_xyz": p_xyz[[pidx[p] for p in c_ids]] if len(ck) else np.empty((0, 3)),
        "points": p_xyz, "point_ids": p_ids, "point_flag": pts.rows["flag"],
        "track": np.column_stack([tr.number(c) for c in ("E", "N", "U")]),
        "track_t": tr.number("time") if tr.has("time") else np.arange(len(tr), dtype=float),
        "cameras": np.column_stack([im.number(c) for c in ("E", "N", "U")]),
    }


def _nan_to_none(o):
    """Run folders written before dg.json refused NaN spelled an absent value NaN: read it as None."""
    if isinstance(o, float) and o != o:
        return None
    if isinstance(o, dict):
        return {k: _nan_to_none(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_nan_to_none(v) for v in o]
    return o


def _t3_rows(t: dict) -> list[list[str]]:
    return [[r] + [_fmt(t['rows'][r][c]) or "—" for c in COLUMNS] for r in ROWS]


def _fmt(v, d=3) -> str:
    return "" if v is None or not np.isfinite(v) else f"{v:.{d}f}"


def _g(v) -> str:
    """A number or a setting written as text (e.g. "inf"); a dash when absent."""
    return "—" if v is None else (v if isinstance(v, str) else f"{v:g}")


def build_report(run_dir: str | Path, out: str | Path, compare: str | Path | None = None,
                 render: bool = True, label: str | None = None, compare_label: str | None = None) -> dict:
    """Write the report of ``run_dir`` into the run folder ``out`` (see module docstring; whole or not at
    all: :mod:`mmsba.io.run_folder`); returns report.json's content."""
    with staged_run_folder(out, inputs=[run_dir, compare]) as tmp:
        return _write_report(run_dir, tmp, compare, render, label, compare_label)


def _write_report(run_dir: str | Path, out: Path, compare: str | Path | None, render: bool, label: str | None,
                  compare_label: str | None) -> dict:
    from mmsba.provenance import record_run

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    run = load_run(run_dir)
    s = run["summary"]
    label = label or Path(run_dir).name
    t3 = s["table3"]
    ok = np.array([not f for f in run["flag"]], bool)
    d3 = np.linalg.norm(run["d"], axis=1)
    sig3 = np.linalg.norm(run["sigma"], axis=1)
    sig3_total = run["sigma3_total"]
    pred_total = s.get("predicted_rms_3d_with_survey_m")
    nees = s["nees"]
    pred_rms = s.get("predicted_rms_3d_m")
    pc = s.get("predicted_calibration", {})
    dist_med = s["object_distance_m"]["median"]
    epsg = s["frame"].get("crs_epsg")
    crs_note = (f"Coordinates: mapping frame (local ENU at lat {s['frame']['origin_lat_lon_h'][0]:.6f}°, "
                f"lon {s['frame']['origin_lat_lon_h'][1]:.6f}°, h {s['frame']['origin_lat_lon_h'][2]:.2f} m)"
                + (f"; points.csv also in EPSG:{epsg} ({s['frame'].get('crs_name', '')})" if epsg else "")
                + ". Errors are DG minus surveyed, E/N/H in metres.")
    report: dict = {"run": str(run_dir), "label": label, "table3": t3, "nees": nees,
                    "counts": s["counts"], "object_distance_m": s["object_distance_m"],
                    "predicted_rms_3d_m": pred_rms, "measured_rms_3d_m": t3["rows"]["RMS"]["3D"],
                    "predicted_calibration": pc, "crs_epsg": epsg}

    rendered, why = (False, "rendering switched off (--no-render)")
    ply_dir = Path(run_dir)
    job = None
    if render and (ply_dir / "points.ply").is_file():  # the 3D overview renders in a child while we plot
        from mmsba.report.ply import start_overview

        job = start_overview(ply_dir, out / "overview.png")
    elif render:
        why = "the run folder has no PLY files"
    # --- plots
    try:
        pngs = {
            "plan.png": plan_plot(run["track"], run["cameras"], run["points"], run["check_xyz"], run["d"], ~ok,
                                  f"Route plan and check-point errors ({label})"),
            "error_vs_distance.png": distance_plot(run["distance"], d3, sig3_total, ~ok, pc.get("distance_m"),
                                                   pc.get("rms")),
            "error_histogram.png": histogram_plot(d3[ok], t3["rows"]["RMS"]["3D"], pred_total),
        }
    except BaseException:
        if job is not None:
            job.cancel()
        raise
    for name, png in pngs.items():
        with open(out / name, "wb") as f:
            f.write(png)
    if job is not None:
        rendered, why = job.finish()
    report["overview_rendered"] = rendered
    report["overview_note"] = why

    # --- comparison
    cmp_md = ""
    cmp_html: list[str] = []
    if compare is not None:
        other = load_run(compare)
        compare_label = compare_label or Path(compare).name
        t6 = table6(other["summary"]["table3"], t3)
        report["compare"] = {"run": str(compare), "label": compare_label, "table3": other["summary"]["table3"],
                             "nees": other["summary"]["nees"], "table6": t6}
        cols6 = {"row": ["RMS (rate of progress, 100%)", "RMS ratio"]}
        for c in COLUMNS:
            cols6[c] = [t6["rate_of_progress"][c], t6["rms_ratio"][c]]
        write_csv(out / "table6.csv", cols6)
        cmp_md = ("\n## Side by side\n\n" + table3_markdown(other["summary"]["table3"], f"Reference: {compare_label}")
                  + "\n" + table3_markdown(t3, f"This run: {label}") + "\n"
                  + table6_markdown(t6, compare_label, label))
        cmp_html = ["<h2>Side by side</h2>", '<div class="side">',
                    hp.table(f"Reference: {compare_label} — Number: {other['summary']['table3']['number']}",
                            ["(meter)", *COLUMNS], _t3_rows(other["summary"]["table3"])),
                    hp.table(f"This run: {label} — Number: {t3['number']}", ["(meter)", *COLUMNS], _t3_rows(t3)),
                    "</div>",
                    hp.table("The rate of progress (paper's Table 6): (RMS before − RMS after) / RMS after",
                            ["(100%)", *COLUMNS],
                            [["RMS"] + [ratio_text(t6['rate_of_progress'][c]) for c in COLUMNS],
                             ["RMS ratio"] + [ratio_text(t6['rms_ratio'][c]) for c in COLUMNS]])]

    # --- tables shared by Markdown and HTML
    check_rows = [[p, _fmt(e[0]), _fmt(e[1]), _fmt(e[2]), _fmt(np.hypot(e[0], e[1])), _fmt(np.linalg.norm(e)),
                   _fmt(dd, 1), str(int(n)), _fmt(sg, 3), _fmt(ne, 2), f]
                  for p, e, dd, n, sg, ne, f in zip(run["check_ids"], run["d"], run["distance"], run["n_rays"],
                                                    sig3, run["nees"], run["flag"], strict=True)]
    check_head = ["point", "dE", "dN", "dH", "2D", "3D", "object dist. (m)", "rays", "sigma 3D", "NEES", "flag"]
    pred_rows = [[f"{d:g}", _fmt(v)] for d, v in zip(pc.get("distance_m", []), pc.get("rms", []), strict=False)]
    meas = [["predicted RMS 3D (DG covariances: image + trajectory + calibration)", _fmt(pred_rms)],
            ["predicted RMS 3D of DG − surveyed (adds the survey sigmas)", _fmt(pred_total)],
            ["measured RMS 3D (check points: DG − surveyed)",
             _fmt(t3["rows"]["RMS"]["3D"]) if t3["number"] else "no check points"],
            ["median object distance (m)", _fmt(dist_med, 1)],
            ["mean NEES (e^T S^-1 e / 3; 1 = sigmas right)", _fmt(nees["mean_nees"], 2)],
            ["NEES interval if the points were independent (99 %)",
             " – ".join(_fmt(v, 2) for v in nees["interval_independent"] or [])]]
    flagged = [[p, f] for p, f in zip(run["point_ids"], run["point_flag"], strict=True) if f]
    c = s["counts"]
    counts = (f"{c['images']} images at {c['exposures']} exposures, {c['measurements']} measurements, "
              f"{c['points']} points ({c['intersected']} georeferenced, {c['single_ray']} single-ray, "
              f"{c['ground']} on the ground surface), {c['flagged']} flagged; {c['check_points']} check points, "
              f"{c['check_points_flagged']} of them flagged and left out of Table 3.")
    opts = s["options"]
    em = s.get("error_model", {})
    given = (f" (trajectory.csv {'has' if em.get('trajectory_sigmas') else 'has NO'} sigmas; calibration "
             f"covariances for {len(em.get('calibration_covariances', []))} camera(s); image sigma "
             f"{_g(em.get('image_sigma_px_median'))} px)") if em else ""
    method = (f"Propagation: trajectory {'on' if opts['propagate_trajectory'] else 'off'}, calibration "
              f"{'on' if opts['propagate_calibration'] else 'off'}{given}; trajectory error correlation times "
              f"{_g(opts['tau_pos_s'])} s (position), {_g(opts['tau_att_s'])} s (attitude). Calibration: "
              f"{s['calibration']} ({s.get('calibration_method', '')}). Flags: chi-square test at "
              f"alpha = {opts['alpha']:g}, intersection angle below {opts['min_angle_deg']:g} deg.")

    no_checks = ""
    if not c["check_points"]:
        no_checks = ("No check points: the run has no point of the check roles in control_points.csv, so there "
                     "is no measured accuracy (Table 3 is empty); the predicted figures stand alone.")
    elif not t3["number"]:
        no_checks = (f"No usable check points: all {c['check_points']} are flagged (see the flagged points), so "
                     "there is no measured accuracy (Table 3 is empty).")
    md = [f"# DG accuracy report — {label}", "", *([f"**{no_checks}**", ""] if no_checks else []), counts, "",
          crs_note, "", method, "",
          "## Table 3", "", table3_markdown(t3, "DG accuracy of the check points"),
          "2D and 3D: statistics of the error magnitudes (AVG = mean magnitude), as in the paper; "
          "STD with n − 1.", "",
          *([table3_markdown(s["table3_including_flagged"],
                             f"Including the {c['check_points_flagged']} flagged check points"), ""]
            if c["check_points_flagged"] else []),
          "## Predicted and measured accuracy", "", hp.markdown_table(["quantity", "value"], meas),
          "", "Calibration alone (lever-arm and boresight sigmas), predicted 3D sigma on the optical axis, "
          "RMS over cameras:", "", hp.markdown_table(["object distance (m)", "3D sigma (m)"], pred_rows), "",
          "## Check points", "", hp.markdown_table(check_head, check_rows)]
    if flagged:
        md += ["", "## Flagged points", "", hp.markdown_table(["point", "reason"], flagged)]
    md += ["", f"3D overview: {'overview.png' if rendered else why}.", cmp_md]
    write_text(out / "report.md", "\n".join(md) + "\n")
    write_csv(out / "table3.csv", table3_csv_columns(t3))
    write_csv(out / "checkpoints.csv", {h: [r[k] for r in check_rows] for k, h in enumerate(check_head)})

    parts = [*([hp.paragraph(no_checks, "warn")] if no_checks else []), hp.paragraph(counts),
             hp.paragraph(crs_note, "note"), hp.paragraph(method, "note"),
             "<h2>DG accuracy of the check points (Table 3)</h2>",
             hp.table(f"Number: {t3['number']}", ["(meter)", *COLUMNS], _t3_rows(t3)),
             hp.paragraph("2D and 3D: statistics of the error magnitudes (AVG = mean magnitude), as in the "
                         "paper; STD with n − 1.", "note"),
             *([hp.table(f"Including the {c['check_points_flagged']} flagged check points — Number: "
                         f"{s['table3_including_flagged']['number']}", ["(meter)", *COLUMNS],
                         _t3_rows(s["table3_including_flagged"]))] if c["check_points_flagged"] else []),
             "<h2>Predicted and measured accuracy</h2>", hp.table("", ["quantity", "value"], meas),
             hp.table("Calibration alone: predicted 3D sigma on the optical axis (RMS over cameras)",
                     ["object distance (m)", "3D sigma (m)"], pred_rows),
             *cmp_html,
             "<h2>Error vectors on the route</h2>", hp.image(pngs["plan.png"], "plan of the route with error vectors"),
             "<h2>Error against object distance</h2>", hp.image(pngs["error_vs_distance.png"], "3D error vs distance"),
             "<h2>Distribution of 3D errors</h2>", hp.image(pngs["error_histogram.png"], "histogram of 3D errors"),
             "<h2>3D overview</h2>"]
    if rendered:
        parts.append(hp.image((out / "overview.png").read_bytes(), "rendered 3D overview"))
        parts.append(hp.paragraph("Green: check points; blue: other points; red: flagged; orange: camera "
                                 "centres; grey line: trajectory.", "note"))
    else:
        parts.append(hp.paragraph(f"No rendered overview: {why}. The PLY files are in the run folder.", "warn"))
    parts += ["<h2>Check points</h2>", hp.table("DG minus surveyed (m)", check_head, check_rows)]
    if flagged:
        parts += ["<h2>Flagged points</h2>", hp.table("", ["point", "reason"], flagged)]
    write_text(out / "report.html", hp.page(f"DG accuracy report — {label}", parts))
    write_json(out / "report.json", report)
    record_run(out, "report", {"run_dir": str(run_dir), "compare": str(compare) if compare else None,
                               "render": render})
    return report
