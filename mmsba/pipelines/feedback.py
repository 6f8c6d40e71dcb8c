"""The GNSS-outage workflow with control-point feedback (Chu & Chiang, Sections 4–5), as one chain of
real stages, each reading the files the previous one wrote:

1. navigation without feedback from the project's raw IMU and GNSS (``imu``, ``gnss``, ``nav_config`` in
   project.toml): the paper's baseline, pure INS smoothing through the outage (no ZUPT, no NHC), and, as
   separate rows, the same with stop updates and non-holonomic constraints;
2. DG of every measured point with each of those trajectories (their full pose covariances and error
   chains), check points against their surveyed coordinates;
3. resection of every exposure that sees >= 3 control points, predicted from the pure-INS trajectory,
   into body poses with 6×6 covariances (image noise, control survey, calibration);
4. navigation again with those poses as EKF updates, then the RTS smoother: the corrected trajectory;
5. DG with it, and the report (the paper's Tables 4, 5 and 6 beside ours).

``out/`` holds ``nav-<row>/`` (trajectory.csv, its error chain, the nav summary), ``<row>/`` (DG run
folders as ``mmsba dg`` writes them), ``poses.csv`` (+ rejections, summary), ``trajectory.csv`` (the
corrected trajectory with its error chain), ``report/`` and ``feedback.json`` / ``feedback.md``.
A control-point density sweep (``sweep_spacings_m``) thins the control points used by the resection to
one group every ~S m and repeats steps 3–5 for each S, into ``sweep/<S>m/``; ``sweep_sparse`` adds the
sparse network (:func:`sparse_control`: no exposure sees more than 2 control points) into ``sweep/sparse/``.

``mode="tight"`` replaces steps 3–4: no resection; every control-point measurement is a 2-D image update
of the navigation filter (:mod:`mmsba.nav.image_updates`), so exposures with 1–2 control points help.
The run folders and the report are the same (``nav-with/``, ``with/``, ``trajectory.csv``); the counts of
the image updates (applied, gated, listed in ``nav-with/trajectory.json``) stand where the resection's do.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from mmsba.georef.intersect import IntersectOptions
from mmsba.georef.run import DGOptions
from mmsba.io.control_points import ControlPoints
from mmsba.io.project import Project, load_project
from mmsba.nav.config import NavConfig
from mmsba.nav.image_updates import ImageUpdateOptions
from mmsba.resection.run import ResectOptions

#: feedback modes: loose (resected exposures as pose updates, the paper) or tight (image updates)
MODES = ("loose", "tight")

#: the rows without feedback: name → (label, NavConfig overrides)
BASELINES = {
    "without": ("pure INS smoothing (no feedback)", {"zupt": False, "nhc": False}),
    "zupt-nhc": ("ZUPT + NHC (no feedback)", {"zupt": True, "nhc": True}),
}


#: relative tolerance of the thinning spacing ("a group every ~S m": surveyed groups are not exactly S apart)
SPACING_TOLERANCE = 0.1


def _default_dg() -> DGOptions:
    # as an operator measures: each point in the near images (<= 9 m) of one pass
    return DGOptions(IntersectOptions(), pass_gap_s=20.0, max_range_m=9.0, write_ply=False)


@dataclass
class FeedbackOptions:
    """``baselines``: rows without feedback (keys of :data:`BASELINES`; ``without`` is the paper's Table 4
    and the trajectory the resection is predicted from); ``feedback_on``: the baseline whose navigation
    config takes the pose updates (the paper: pure INS smoothing); ``sweep_spacings_m``: control-point
    spacings (m) of the density sweep (empty: none); ``open_sky``: a DG run folder of an open-sky survey
    for the with-feedback / open-sky ratio; ``navigated``: a folder :func:`navigate_baselines` wrote for
    the same project (its ``nav-<row>/`` are taken instead of navigating again when their inputs and
    configuration are the ones this run would use; otherwise navigated here); ``workers`` 2: the rows
    without feedback are georeferenced in a second process while the feedback loop runs (same results);
    ``mode``: ``loose`` (resection → pose updates) or ``tight`` (image updates, ``image`` their options);
    ``sweep_sparse``: a sweep row with :func:`sparse_control`'s network."""

    dg: DGOptions = field(default_factory=_default_dg)
    resect: ResectOptions = field(default_factory=ResectOptions)
    baselines: tuple[str, ...] = ("without", "zupt-nhc")
    feedback_on: str = "without"
    sweep_spacings_m: tuple[float, ...] = ()
    open_sky: Path | None = None
    navigated: Path | None = None
    workers: int = 1
    mode: str = "loose"
    image: ImageUpdateOptions = field(default_factory=ImageUpdateOptions)
    sweep_sparse: bool = False


@dataclass
class FeedbackResult:
    summary: dict
    folder: Path


def thin_control(points: ControlPoints, spacing_m: float, group_radius_m: float = 4.0) -> ControlPoints:
    """Keep the control points of one group every ~``spacing_m`` (m) and mark the others ``unused``.

    Groups: control points within ``group_radius_m`` of each other (a resection needs a group, not a
    lone point). Groups are taken in order of their E, N coordinates and kept when their centroid is at
    least ``spacing_m`` (less :data:`SPACING_TOLERANCE`) from every group kept before."""
    role = list(points.role)
    idx = np.array([i for i, r in enumerate(role) if r == "control"], int)
    if spacing_m <= 0 or len(idx) == 0:
        return points
    xyz = points.xyz[idx]
    label = -np.ones(len(idx), int)
    for i in range(len(idx)):  # single-linkage grouping
        if label[i] < 0:
            label[i] = label.max() + 1
            stack = [i]
            while stack:
                j = stack.pop()
                near = np.flatnonzero((label < 0) & (np.linalg.norm(xyz - xyz[j], axis=1) < group_radius_m))
                label[near] = label[i]
                stack += near.tolist()
    cents = np.array([xyz[label == g].mean(0) for g in range(label.max() + 1)])
    order = np.lexsort((cents[:, 1], cents[:, 0]))
    kept: list[int] = []
    for g in order:
        if all(np.linalg.norm(cents[g, :2] - cents[k, :2]) >= (1.0 - SPACING_TOLERANCE) * spacing_m for k in kept):
            kept.append(int(g))
    for i, g in zip(idx, label, strict=True):
        if g not in kept:
            role[i] = "unused"
    return ControlPoints(list(points.ids), points.xyz, points.sigma, role)


def sparse_control(project: Project, max_per_exposure: int = 2, calibration_time_offset_s: float = 0.0
                   ) -> ControlPoints:
    """A sparse control network: the project's control points thinned so that no exposure (images within
    :data:`mmsba.georef.poses.SAME_EXPOSURE_S` of one time) sees more than ``max_per_exposure`` of them, so
    no image either (the others marked ``unused``). Greedy in the order of each point's first sighting: a
    point is kept when no exposure that sees it would then see more than the limit (even rig resection,
    needing 3, cannot run)."""
    from mmsba.georef.poses import SAME_EXPOSURE_S

    cp = project.control_points
    ci = cp.index()
    obs = project.observations
    img = project.images.index()
    t = np.asarray(project.images.time, float)
    order = np.argsort(t, kind="stable")
    exp_of = np.empty(len(t), int)
    exp_of[order] = np.concatenate([[0], np.cumsum(np.diff(t[order]) > SAME_EXPOSURE_S)])[:len(t)]
    seen: dict[str, set] = {}
    first: dict[str, float] = {}
    for im, p in zip(obs.image_ids, obs.point_ids, strict=True):
        if p in ci and cp.role[ci[p]] == "control":
            i = img[im]
            seen.setdefault(p, set()).add(int(exp_of[i]))
            first[p] = min(first.get(p, np.inf), float(t[i]))
    count: dict[int, int] = {}
    role = list(cp.role)
    for p in sorted(first, key=lambda q: (first[q], q)):
        if all(count.get(e, 0) < max_per_exposure for e in seen[p]):
            for e in seen[p]:
                count[e] = count.get(e, 0) + 1
        else:
            role[ci[p]] = "unused"
    for p in cp.ids:  # control points never measured: unused too (they change nothing)
        if cp.role[ci[p]] == "control" and p not in first:
            role[ci[p]] = "unused"
    return ControlPoints(list(cp.ids), cp.xyz, cp.sigma, role)


def nav_config(project: Project) -> NavConfig:
    """The project's navigation config (``nav_config`` in project.toml), or the defaults."""
    p = project.file("nav_config")
    return NavConfig.from_toml(p) if p is not None and p.is_file() else NavConfig()


def raw_nav_files(project: Project) -> tuple[Path, Path]:
    """The project's raw IMU and GNSS files; a clear error when project.toml names none."""
    imu, gnss = project.file("imu"), project.file("gnss")
    toml = (project.folder or Path(".")) / "project.toml"
    for key, p in (("imu", imu), ("gnss", gnss)):
        if p is None:
            raise ValueError(f"{toml}: [files] names no '{key}' file: the feedback workflow navigates from the "
                             f"raw IMU and GNSS (simulate a survey, or add imu = ..., gnss = ...)")
        if not p.is_file():
            raise FileNotFoundError(f"{toml}: [files] {key} = {p.name}: {p} not found")
    return imu, gnss


def gnss_outages(gnss: Path, min_gap_s: float = 5.0) -> list[tuple[float, float]]:
    """The GNSS outages of an RTKLIB .pos file: gaps between solutions longer than ``min_gap_s``, as
    (start, end) in GPS seconds (seconds since the GPS epoch, the project's time scale)."""
    from mmsba.nav.readers import read_rtklib_pos

    pos = read_rtklib_pos(gnss)
    t = np.asarray(pos.fixes.t, float) + (pos.week or 0) * 604800.0
    gap = np.flatnonzero(np.diff(t) > min_gap_s)
    return [(float(t[i]), float(t[i + 1])) for i in gap]


def _navigate(imu: Path, gnss: Path, cfg: NavConfig, out: Path, pose_updates=None, image_updates=None) -> dict:
    from mmsba.nav.pipeline import navigate_files

    out.mkdir(parents=True, exist_ok=True)
    return navigate_files(imu, gnss, cfg, out / "trajectory.csv", pose_updates=pose_updates,
                          image_updates=image_updates)


def _baseline_configs(project: Project) -> dict[str, NavConfig]:
    base = nav_config(project)
    return {b: replace(base, **BASELINES[b][1]) for b in BASELINES}


def navigate_baselines(project_dir: str | Path, out: str | Path, baselines: tuple[str, ...] = tuple(BASELINES)) -> Path:
    """Step 1 alone, into ``out/nav-<row>/``, for a later :func:`run_feedback` (``navigated``): the rows
    without feedback need no calibration, so they can run while it is being made. Returns ``out``."""
    project = load_project(project_dir)
    imu, gnss = raw_nav_files(project)
    cfgs = _baseline_configs(project)
    out = Path(out)
    for b in baselines:
        _navigate(imu, gnss, cfgs[b], out / f"nav-{b}")
    return out


def _reuse_navigation(navigated: Path | None, row: str, imu: Path, gnss: Path, cfg: NavConfig,
                      out: Path) -> dict | None:
    """``navigated/nav-<row>/`` copied to ``out`` when it is complete and was made from these inputs with
    this configuration; its summary (with ``trajectory`` naming the copy), else None."""
    import json

    from mmsba.io.run_folder import public_text

    src = None if navigated is None else Path(navigated) / f"nav-{row}"
    if src is None or not (src / "trajectory.json").is_file():
        return None
    s = json.loads((src / "trajectory.json").read_text())
    same = (s.get("complete") is True and s.get("config") == json.loads(json.dumps(cfg.to_dict()))
            and s.get("imu") == public_text(str(imu)) and s.get("gnss") == public_text(str(gnss)))
    if not same:
        return None
    from mmsba.io.atomic import write_json

    shutil.copytree(src, out)
    for k in ("trajectory", "trajectory_cov", "trajectory_forward"):  # name the copies
        if isinstance(s.get(k), str):
            s[k] = str(out / Path(s[k]).name)
    s["navigated_in"] = str(src)
    write_json(out / "trajectory.json", s)
    return s


def baseline_dgs(project_folder: Path, inputs: tuple, opts: DGOptions,
                 jobs: list[tuple[Path, Path, str]]) -> list[dict]:
    """DG of the project with each (out folder, trajectory.csv, label) of ``jobs``; their row summaries."""
    project = load_project(project_folder)
    return [_dg(project, inputs, opts, out, traj, label) for out, traj, label in jobs]


def _dg(project: Project, inputs: tuple, opts: DGOptions, out: Path, trajectory: Path, label: str) -> dict:
    from mmsba.georef.run import run_dg

    cal_path, cams_path = inputs
    res = run_dg(project.folder, cal_path, out, cams_path, opts, command="feedback dg", trajectory_path=trajectory)
    s = res.summary
    return {"label": label, "run": str(out), "trajectory": str(trajectory), "table3": s["table3"],
            "nees": s["nees"], "predicted_rms_3d_m": s.get("predicted_rms_3d_with_survey_m"),
            "counts": s["counts"]}


def _resect(project: Project, cal, cams, opts: ResectOptions, trajectory: Path, out_csv: Path) -> dict:
    from mmsba.resection.run import run_resect

    res = run_resect(project, cal, cams, out_csv, opts, trajectory=trajectory)
    return {"poses": str(out_csv), "counts": res.counts}


def _feedback_chain(project: Project, inputs: tuple, opt: FeedbackOptions, imu: Path, gnss: Path, cfg: NavConfig,
                    predicted_from: Path, out: Path, log: Callable[[str], None]) -> dict:
    """Steps 3–5 into ``out``: resect → nav with pose updates → DG (tight: nav with image updates → DG).
    ``inputs``: (calibration path, cameras path or None). Returns the rows' summaries."""
    cal_path, cams_path = inputs
    if opt.mode == "tight":
        return _tight_chain(project, inputs, opt, imu, gnss, cfg, out, log)
    log("resection of the exposures that see >= 3 control points")
    poses = out / "resection" / "poses.csv"
    rs = _resect(project, cal_path, cams_path, opt.resect, predicted_from, poses)
    if rs["counts"]["resected"] == 0:
        raise RuntimeError(f"no exposure could be resected ({rs['counts']}): no pose updates for the feedback")
    log(f"navigation with {rs['counts']['resected']} pose updates")
    nv = _navigate(imu, gnss, cfg, out / "nav-with", pose_updates=poses)
    traj = out / "nav-with" / "trajectory.csv"
    log("direct georeferencing with the corrected trajectory")
    dg = _dg(project, inputs, opt.dg, out / "with", traj, "control-point feedback")
    return {"resection": rs, "nav": _nav_row(nv), "dg": dg}


def _tight_chain(project: Project, inputs: tuple, opt: FeedbackOptions, imu: Path, gnss: Path, cfg: NavConfig,
                 out: Path, log: Callable[[str], None]) -> dict:
    """Tight steps 3–5 into ``out``: nav with every control-point measurement as an image update → DG."""
    from mmsba.nav.image_updates import build_image_updates

    cal_path, cams_path = inputs
    u = build_image_updates(project, cal_path, cams_path, opt.image)
    if len(u) == 0:
        raise RuntimeError("no control-point measurements: no image updates for the tight feedback")
    n_exp = len(np.unique(u.exposure))
    log(f"navigation with {len(u)} control-point image updates ({n_exp} exposures)")
    nv = _navigate(imu, gnss, cfg, out / "nav-with", image_updates=u)
    traj = out / "nav-with" / "trajectory.csv"
    log("direct georeferencing with the corrected trajectory")
    dg = _dg(project, inputs, opt.dg, out / "with", traj, "tight control-point feedback")
    per_exp = np.bincount(u.exposure)
    counts = {"measurements": len(u), "applied": nv["image_updates"], "rejected": nv["image_updates_rejected"],
              "behind_camera": nv["image_updates_behind_camera"], "outside_imu": nv["image_updates_outside_imu"],
              "exposures": n_exp, "control_points": len(set(u.point_ids)),
              "max_control_points_per_exposure": int(max((len({u.point_ids[k] for k in np.flatnonzero(u.exposure == e)})
                                                          for e in range(len(per_exp))), default=0)),
              "nis_mean": nv["image_nis_mean"],
              # exposures linearised at the iterated point, those moved by more than 1 m (re-acquired after a
              # gap), and those rejected because no linearisation point was found (nav-with/trajectory.json)
              "exposures_relinearised": len(nv["image_refits"]),
              "exposures_reacquired": sum(r["position_m"] > 1.0 for r in nv["image_refits"]),
              "exposures_rejected": len(nv["image_refits_failed"])}
    return {"image_updates": counts, "nav": _nav_row(nv), "dg": dg}


def _nav_row(s: dict) -> dict:
    keep = ("trajectory", "epochs", "gnss_updates", "gnss_rejected", "zupt_updates", "nhc_updates",
            "pose_updates_given", "pose_updates", "pose_updates_rejected", "pose_updates_outside_imu", "pose_rejected",
            "pose_nis_mean", "image_updates_given", "image_updates", "image_updates_rejected",
            "image_updates_behind_camera", "image_updates_outside_imu", "image_rejected", "image_nis_mean",
            "smoothed_sigma_enu_m_max", "wall_time_s")
    return {k: s[k] for k in keep if k in s}


def run_feedback(project_dir: str | Path, calibration: str | Path, cameras: str | Path | None, out: str | Path,
                 options: FeedbackOptions | None = None, log: Callable[[str], None] | None = None) -> FeedbackResult:
    """Run the whole loop (module docstring) into the run folder ``out`` (whole or not at all:
    :mod:`mmsba.io.run_folder`); returns feedback.json's content and the folder."""
    from mmsba.io.run_folder import public_paths, staged_run_folder

    opt = options or FeedbackOptions()
    with staged_run_folder(out, inputs=[project_dir, calibration, cameras, opt.open_sky]) as tmp:
        summary = _run_feedback(project_dir, calibration, cameras, tmp, opt, log)
        summary = public_paths(summary)
    return FeedbackResult(summary, Path(out))


def _run_feedback(project_dir, calibration, cameras, out: Path, opt: FeedbackOptions,
                  log: Callable[[str], None] | None) -> dict:
    from mmsba.io.atomic import write_json, write_text
    from mmsba.io.calibration import read_calibration
    from mmsba.io.cameras import read_cameras
    from mmsba.provenance import record_run
    from mmsba.report.feedback import ReportRow, build_feedback_report

    log = log or (lambda _m: None)
    out = Path(out)
    project = load_project(project_dir)
    imu, gnss = raw_nav_files(project)
    read_calibration(calibration)  # read now, so that bad input fails before any work
    if cameras is not None:
        read_cameras(cameras)
    inputs = (Path(calibration), Path(cameras) if cameras else None)
    unknown = [b for b in (*opt.baselines, opt.feedback_on) if b not in BASELINES]
    if unknown:
        raise ValueError(f"unknown baseline(s) {', '.join(unknown)}: choose from {', '.join(BASELINES)}")
    if opt.mode not in MODES:
        raise ValueError(f"feedback mode must be one of {', '.join(MODES)}, not {opt.mode!r}")
    if "without" not in opt.baselines:
        raise ValueError("the baselines must include 'without' (pure INS smoothing, the paper's Table 4)")
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"project": str(project_dir), "calibration": str(calibration),
                     "cameras": str(cameras) if cameras else None, "mode": opt.mode, "rows": {}, "nav": {}}
    cfgs = _baseline_configs(project)
    for b in opt.baselines:
        label = BASELINES[b][0]
        nav = _reuse_navigation(opt.navigated, b, imu, gnss, cfgs[b], out / f"nav-{b}")
        if nav is None:
            log(f"navigation: {label}")
            nav = _navigate(imu, gnss, cfgs[b], out / f"nav-{b}")
        else:
            log(f"navigation: {label} (taken from {opt.navigated})")
        summary["nav"][b] = _nav_row(nav)
    jobs = [(out / b, out / f"nav-{b}" / "trajectory.csv", BASELINES[b][0]) for b in opt.baselines]
    predicted = out / "nav-without" / "trajectory.csv"
    if opt.workers >= 2:  # the rows without feedback georeferenced in a second process beside the loop
        from mmsba.pipelines.side_process import SideProcess

        log("direct georeferencing of the rows without feedback (in a second process)")
        with SideProcess(baseline_dgs, project.folder, inputs, opt.dg, jobs) as side:
            chain = _feedback_chain(project, inputs, opt, imu, gnss, cfgs[opt.feedback_on], predicted, out, log)
            rows = side.result()
    else:
        log("direct georeferencing of the rows without feedback")
        rows = baseline_dgs(project.folder, inputs, opt.dg, jobs)
        chain = _feedback_chain(project, inputs, opt, imu, gnss, cfgs[opt.feedback_on], predicted, out, log)
    summary["rows"].update(zip(opt.baselines, rows, strict=True))
    if opt.mode == "tight":
        summary["image_updates"] = chain["image_updates"]
    else:
        summary["resection"] = chain["resection"]
    summary["nav"]["with"] = chain["nav"]
    summary["rows"]["with"] = chain["dg"]
    for name in ("trajectory.csv", "trajectory_cov.npz"):  # the corrected trajectory, beside the report
        src = out / "nav-with" / name
        if src.is_file():
            shutil.copyfile(src, out / name)

    sweep = []
    label = BASELINES[opt.feedback_on][0].split(" (")[0] + (" + tight" if opt.mode == "tight" else "") + " + feedback"
    cases = [(s, f"{s:g}m") for s in opt.sweep_spacings_m] + ([(None, "sparse")] if opt.sweep_sparse else [])
    for s, name in cases:
        if s is None:
            log("density sweep: sparse network (no exposure sees more than 2 control points)")
            thin = replace(project, control_points=sparse_control(project))
        else:
            log(f"density sweep: control every ~{s:g} m")
            thin = replace(project, control_points=thin_control(project.control_points, s))
        n_ctrl = sum(r == "control" for r in thin.control_points.role)
        try:
            c = _feedback_chain(thin, inputs, opt, imu, gnss, cfgs[opt.feedback_on], predicted, out / "sweep" / name,
                                log)
        except RuntimeError as e:  # e.g. loose feedback on the sparse network: nothing to resect
            sweep.append({"label": label, "spacing_m": s, "network": name, "control_points": n_ctrl,
                          "pose_updates": 0, "failed": str(e)})
            continue
        t3 = c["dg"]["table3"]
        n_upd = c["image_updates"]["applied"] if opt.mode == "tight" else c["resection"]["counts"]["resected"]
        sweep.append({"label": label, "spacing_m": s, "network": name, "control_points": n_ctrl,
                      "pose_updates": n_upd, "rms_3d_m": t3["rows"]["RMS"]["3D"],
                      "predicted_rms_3d_m": c["dg"]["predicted_rms_3d_m"],
                      "mean_nees": c["dg"]["nees"]["mean_nees"], "run": c["dg"]["run"],
                      **({"image_updates": c["image_updates"]} if opt.mode == "tight" else {})})
    summary["sweep"] = sweep

    log("report")
    rows = [ReportRow(b, summary["rows"][b]["label"], out / b) for b in opt.baselines]
    rows.append(ReportRow("with", ("tight " if opt.mode == "tight" else "") + "control-point feedback", out / "with"))
    outages = gnss_outages(gnss)
    summary["gnss_outages"] = [list(o) for o in outages]
    note = (f"Tight feedback, image updates: {chain['image_updates']}." if opt.mode == "tight"
            else f"Resection: {chain['resection']['counts']}.")
    rep = build_feedback_report(rows, out / "report", open_sky=opt.open_sky, outages=outages,
                                sweep=[r for r in sweep if "failed" not in r] or None, notes=[note])
    summary["table6"] = rep["table6"]
    summary["with_over_open_sky_rms_3d"] = rep["with_over_open_sky_rms_3d"]
    write_json(out / "feedback.json", summary)
    write_text(out / "feedback.md", (out / "report" / "feedback.md").read_text())
    record_run(out, "feedback", {"project": str(project_dir), "calibration": str(calibration),
                                 "cameras": str(cameras) if cameras else None, "baselines": list(opt.baselines),
                                 "feedback_on": opt.feedback_on, "sweep_spacings_m": list(opt.sweep_spacings_m),
                                 "workers": opt.workers, "resect": asdict(opt.resect), "mode": opt.mode,
                                 "image": asdict(opt.image), "sweep_sparse": opt.sweep_sparse})
    return summary


def parse_spacings(text: str) -> tuple[float, ...]:
    """``"10,20,50"`` → (10.0, 20.0, 50.0); empty → ()."""
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"--sweep takes comma-separated spacings in metres, e.g. 10,20,50; got {text!r}") from None
    if any(v <= 0 for v in vals):
        raise ValueError(f"--sweep spacings must be > 0 m, got {text!r}")
    return vals


__all__ = ("FeedbackOptions", "FeedbackResult", "run_feedback", "thin_control", "sparse_control", "parse_spacings",
           "BASELINES", "MODES")
