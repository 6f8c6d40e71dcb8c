"""The control-point feedback report: the paper's Tables 4, 5 and 6 from DG run folders, ours beside the
paper's, every trajectory variant as a row, and the DG error along the route with and without feedback.

Input: DG run folders (as ``mmsba dg`` writes them), each with a label and a key; ``before`` and ``after``
name the rows that make Table 4 (without feedback) and Table 5 (with). Errors are DG minus surveyed in
the mapping frame (E, N, H = ENU, m). Writes ``feedback.md``, ``feedback.html``, ``feedback.json``,
``tables.csv`` and the plots as PNG into ``out``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_json, write_text
from mmsba.io.csvtable import write_csv
from mmsba.report import html as hp
from mmsba.report import paper
from mmsba.report.accuracy import COLUMNS, ROWS, table3_markdown
from mmsba.report.build import load_run
from mmsba.report.compare import table6


@dataclass
class ReportRow:
    """One trajectory variant's DG run: ``key`` (e.g. ``without``), a label for people, the run folder."""

    key: str
    label: str
    run_dir: Path


def route_position(track_t: np.ndarray, track_xyz: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point (n, 3) the time (s) and the distance along the route (m) of the nearest track sample
    (horizontal distance)."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(track_xyz[:, :2], axis=0), axis=1))])
    if len(xyz) == 0:
        return np.empty(0), np.empty(0)
    d = np.linalg.norm(xyz[:, None, :2] - track_xyz[None, :, :2], axis=2)
    k = np.argmin(d, axis=1)
    return track_t[k], along[k]


def _route_plot(series: list[dict], outages: Sequence[tuple[float, float]], t0: float) -> bytes:
    from mmsba.report.plots import _figure, _png

    fig, ax = _figure(9.0, 4.2)
    for a, b in outages:
        ax.axvspan(a - t0, b - t0, color="0.9", zorder=0)
    colors = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown")
    for s, c in zip(series, colors, strict=False):
        o = np.argsort(s["t"])
        ax.plot(s["t"][o] - t0, s["err3d"][o], "o", ms=4, color=c, label=f"{s['label']}: |DG − surveyed|")
        ax.plot(s["t"][o] - t0, s["sigma3d"][o], "-", lw=1, color=c, alpha=0.6, label=f"{s['label']}: stated 3D σ")
    ax.set_yscale("log")
    ax.set_xlabel("time of the nearest exposure since the start (s); grey: GNSS outage")
    ax.set_ylabel("3D error of the check point (m)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("DG error along the route")
    return _png(fig)


def _sweep_plot(sweep: list[dict]) -> bytes:
    from mmsba.report.plots import _figure, _png

    fig, ax = _figure(6.0, 4.0)
    sweep = [s for s in sweep if s.get("spacing_m") is not None]  # the sparse network has no spacing: table only
    labels = sorted({s["label"] for s in sweep})
    for lab in labels:
        r = sorted((s for s in sweep if s["label"] == lab), key=lambda s: s["spacing_m"])
        x = [s["spacing_m"] for s in r]
        ax.plot(x, [s["rms_3d_m"] for s in r], "o-", label=f"{lab}: measured 3D RMS")
        if all("predicted_rms_3d_m" in s for s in r):
            ax.plot(x, [s["predicted_rms_3d_m"] for s in r], "--", label=f"{lab}: predicted")
    ax.set_xlabel("control-point spacing along the indoor route (m)")
    ax.set_ylabel("DG 3D RMS of the check points (m)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Control-point density")
    return _png(fig)


def _rows(t: dict) -> list[list[str]]:
    return [[r] + [_f(t["rows"][r][c]) for c in COLUMNS] for r in ROWS]


def _f(v, d: int = 3) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{d}f}"


def _side(ours: dict, theirs: dict) -> list[list[str]]:
    return [[f"{r} (ours)"] + [_f(ours["rows"][r][c]) for c in COLUMNS] for r in ROWS] + \
           [[f"{r} (paper)"] + [_f(theirs["rows"][r][c]) for c in COLUMNS] for r in ROWS]


def build_feedback_report(rows: Sequence[ReportRow], out: str | Path, before: str = "without", after: str = "with",
                          open_sky: Path | None = None, outages: Sequence[tuple[float, float]] = (),
                          sweep: list[dict] | None = None, notes: Sequence[str] = ()) -> dict:
    """Write the feedback report into ``out`` (created) and return feedback.json's content."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {r.key: (r, load_run(r.run_dir)) for r in rows}
    if before not in runs or after not in runs:
        raise ValueError(f"the feedback report needs rows '{before}' and '{after}', got {', '.join(runs)}")
    sky = load_run(open_sky) if open_sky is not None else None
    t_b, t_a = runs[before][1]["summary"]["table3"], runs[after][1]["summary"]["table3"]
    t6 = table6(t_b, t_a) if t_b["number"] and t_a["number"] else None

    summary_rows, series, report_rows = [], [], {}
    for key, (row, run) in runs.items():
        s = run["summary"]
        t3 = s["table3"]
        ok = np.array([not f for f in run["flag"]], bool)
        err3 = np.linalg.norm(run["d"], axis=1)
        tt, along = route_position(run["track_t"], run["track"], run["check_xyz"])
        series.append({"label": row.label, "t": tt[ok], "err3d": err3[ok], "sigma3d": run["sigma3_total"][ok]})
        nees = s["nees"]
        report_rows[key] = {"label": row.label, "run": str(row.run_dir), "table3": t3, "nees": nees,
                            "predicted_rms_3d_m": s.get("predicted_rms_3d_with_survey_m"),
                            "check_points": [{"point_id": p, "time_s": float(a), "along_route_m": float(b),
                                              "err_3d_m": float(e), "sigma_3d_m": float(g), "flag": f}
                                             for p, a, b, e, g, f in zip(run["check_ids"], tt, along, err3,
                                                                         run["sigma3_total"], run["flag"],
                                                                         strict=True)]}
        summary_rows.append([row.label, str(t3["number"]), _f(t3["rows"]["RMS"]["2D"]), _f(t3["rows"]["RMS"]["3D"]),
                             _f(s.get("predicted_rms_3d_with_survey_m")), _f(nees["mean_nees"], 2),
                             " – ".join(_f(v, 2) for v in nees["interval_independent"]),
                             _f(s["object_distance_m"]["median"], 1)])
    sky_row = []
    if sky is not None:
        ts = sky["summary"]["table3"]
        sky_row = [["open sky (reference)", str(ts["number"]), _f(ts["rows"]["RMS"]["2D"]), _f(ts["rows"]["RMS"]["3D"]),
                    _f(sky["summary"].get("predicted_rms_3d_with_survey_m")),
                    _f(sky["summary"]["nees"]["mean_nees"], 2),
                    " – ".join(_f(v, 2) for v in sky["summary"]["nees"]["interval_independent"]),
                    _f(sky["summary"]["object_distance_m"]["median"], 1)]]
    head = ["trajectory", "check points", "RMS 2D (m)", "RMS 3D (m)", "predicted RMS 3D (m)", "mean NEES",
            "NEES interval (independent points, 99 %)", "median object distance (m)"]
    first_track = runs[before][1]["track_t"]
    t0 = float(first_track[0]) if len(first_track) else 0.0
    pngs = {"error_along_route.png": _route_plot(series, outages, t0)}
    if sweep:
        pngs["density_sweep.png"] = _sweep_plot(sweep)
    for name, png in pngs.items():
        (out / name).write_bytes(png)

    lb, la = runs[before][0].label, runs[after][0].label
    t6_rows = []
    if t6 is not None:
        t6_rows = [["RMS (ours)"] + [_f(t6["rate_of_progress"][c], 2) for c in COLUMNS],
                   ["RMS (paper)"] + [_f(paper.TABLE6_RATE[c], 2) for c in COLUMNS],
                   ["RMS ratio (ours)"] + [_f(t6["rms_ratio"][c], 2) for c in COLUMNS]]
    ratio_sky = (t_a["rows"]["RMS"]["3D"] / sky["summary"]["table3"]["rows"]["RMS"]["3D"]
                 if sky is not None and sky["summary"]["table3"]["number"] else None)
    key_lines = [f"With feedback the 3D RMS is {_f(t_a['rows']['RMS']['3D'])} m against "
                 f"{_f(t_b['rows']['RMS']['3D'])} m without"
                 + (f" (RMS ratio {_f(t6['rms_ratio']['3D'], 2)}; the paper: 4.777 m → 0.410 m, 11.7×)" if t6 else "")
                 + "."]
    if ratio_sky is not None:
        key_lines.append(f"With feedback / open sky, 3D RMS: {ratio_sky:.2f}× (the paper: 0.410 / 0.117 = 3.5×).")
    md = ["# Control-point feedback report", "", *key_lines, "", *notes, "",
          "## All trajectories", "", hp.markdown_table(head, sky_row + summary_rows),
          f"## Table 4 — without control-point feedback ({lb})", "",
          table3_markdown(t_b, f"Ours ({lb})"), table3_markdown(paper.TABLE4, "Paper's Table 4"),
          f"## Table 5 — with control-point feedback ({la})", "",
          table3_markdown(t_a, f"Ours ({la})"), table3_markdown(paper.TABLE5, "Paper's Table 5"),
          "## Table 6 — the rate of progress", "",
          "(RMS before − RMS after) / RMS after, in units of 100 %, as in the paper; and the plain ratio.", "",
          hp.markdown_table(["(100%)", *COLUMNS], t6_rows) if t6_rows else "No check points in one of the two runs.",
          "", "2D and 3D: statistics of the error magnitudes, as in the paper. Errors: DG − surveyed (m).", "",
          "Plot: error_along_route.png" + (", density_sweep.png" if sweep else "")]
    if sweep:
        md += ["", "## Control-point density", "",
               hp.markdown_table(["trajectory", "control spacing (m)", "control points", "pose updates", "RMS 3D (m)",
                          "predicted RMS 3D (m)", "mean NEES"],
                         [[s["label"], f"{s['spacing_m']:g}" if s.get("spacing_m") is not None else
                           "sparse (<= 2 per exposure)", str(s.get("control_points", "")),
                           str(s.get("pose_updates", "")), _f(s["rms_3d_m"]), _f(s.get("predicted_rms_3d_m")),
                           _f(s.get("mean_nees"), 2)] for s in sweep])]
    write_text(out / "feedback.md", "\n".join(md) + "\n")

    parts = [*(hp.paragraph(x) for x in key_lines), *(hp.paragraph(x, "note") for x in notes),
             "<h2>All trajectories</h2>", hp.table("", head, sky_row + summary_rows),
             "<h2>Table 4 and Table 5: without and with control-point feedback</h2>", '<div class="side">',
             hp.table(f"Table 4, without feedback ({lb}) — ours n = {t_b['number']}, paper n = 18",
                      ["(meter)", *COLUMNS], _side(t_b, paper.TABLE4)),
             hp.table(f"Table 5, with feedback ({la}) — ours n = {t_a['number']}, paper n = 24",
                      ["(meter)", *COLUMNS], _side(t_a, paper.TABLE5)), "</div>",
             hp.table("Table 6, the rate of progress: (RMS before − RMS after) / RMS after (100 %)",
                      ["(100%)", *COLUMNS], t6_rows) if t6_rows else hp.paragraph("No Table 6: no check points.",
                                                                                  "warn"),
             "<h2>DG error along the route</h2>", hp.image(pngs["error_along_route.png"], "DG error along the route")]
    if sweep:
        parts += ["<h2>Control-point density</h2>", hp.image(pngs["density_sweep.png"], "density sweep")]
    write_text(out / "feedback.html", hp.page("Control-point feedback report", parts))
    cols: dict[str, list] = {"table": [], "row": [], "number": []}
    for name, t in (("table4_ours", t_b), ("table4_paper", paper.TABLE4), ("table5_ours", t_a),
                    ("table5_paper", paper.TABLE5)):
        for r in ROWS:
            cols["table"].append(name)
            cols["row"].append(r)
            cols["number"].append(t["number"])
            for c in COLUMNS:
                cols.setdefault(c, []).append(t["rows"][r][c])
    write_csv(out / "tables.csv", cols)
    report = {"before": before, "after": after, "rows": report_rows, "table6": t6,
              "paper": {"table3": paper.TABLE3, "table4": paper.TABLE4, "table5": paper.TABLE5,
                        "table6_rate_of_progress": paper.TABLE6_RATE},
              "open_sky": None if sky is None else {"run": str(open_sky), "table3": sky["summary"]["table3"],
                                                     "nees": sky["summary"]["nees"]},
              "with_over_open_sky_rms_3d": ratio_sky, "sweep": sweep or [], "outages": [list(o) for o in outages]}
    write_json(out / "feedback.json", report)
    return report
