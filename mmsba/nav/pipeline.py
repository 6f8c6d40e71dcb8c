"""Raw IMU + GNSS in, forward and smoothed trajectory out: alignment, forward EKF and RTS smoother."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pymap3d

from mmsba.nav.alignment import heading_from_track, static_alignment
from mmsba.nav.config import NavConfig
from mmsba.nav.ekf import EpochStore, FilterStats, ForwardFilter, initial_state
from mmsba.nav.imu import ImuData
from mmsba.nav.measurements import GnssFixes, PoseUpdate
from mmsba.nav.readers import ImuRates
from mmsba.nav.shared_errors import SharedErrors
from mmsba.nav.smoother import NavSolution, forward_solution, rts_smooth


@dataclass
class NavResult:
    forward: NavSolution
    smoothed: NavSolution | None
    stats: FilterStats
    alignment_rpy: np.ndarray


def chain_epoch_indices(t: np.ndarray, regular: np.ndarray, rate_hz: float | None,
                        times=None) -> np.ndarray:
    """Epochs (indices into ``t``) at which the smoother keeps its error chain: the first regular
    epoch of every 1/``rate_hz`` interval (none when ``rate_hz`` is None or 0), the epoch nearest to
    each of ``times`` (e.g. the exposures), and the first and last."""
    t = np.asarray(t, float)
    sel = [np.array([0, len(t) - 1])]
    if rate_hz:
        reg = np.flatnonzero(regular)
        bins = np.floor((t[reg] - t[0]) * rate_hz + 1e-9).astype(np.int64)
        sel.append(reg[np.concatenate([[True], np.diff(bins) > 0])])
    if times is not None and len(times):
        tt = np.asarray(times, float)
        tt = tt[(tt >= t[0]) & (tt <= t[-1])]
        k = np.clip(np.searchsorted(t, tt), 1, len(t) - 1)
        k -= (tt - t[k - 1]) < (t[k] - tt)
        sel.append(k)
    return np.unique(np.concatenate(sel)).astype(int)


#: above this static-alignment heading sigma (deg) gyrocompassing is meaningless for the EKF: warned
#: (a MEMS gyro's 100 deg/h bias gives ~400 deg; one seed of the simulated MEMS cart converged 48 deg off)
GYROCOMPASS_MAX_SIGMA_DEG = 10.0


def run_navigation(imu: ImuData, gnss: GnssFixes, cfg: NavConfig,
                   pose_updates: list[PoseUpdate] | None = None, static_windows=(),
                   detect_stops: bool = True, smooth: bool = True, store_ram_limit_bytes: float = 1.0e9,
                   progress: Callable[[str, float], None] | None = None,
                   chain_rate_hz: float | None = None, chain_times=None, shared: SharedErrors | None = None,
                   image_updates=None) -> NavResult:
    """Align at the start (the vehicle must be at rest for ``cfg.align_static_s``), run the forward
    filter over the whole IMU record, then the RTS smoother. Body-frame IMU increments expected
    (apply :attr:`NavConfig.body_from_imu` before). ``progress(stage, fraction)`` is optional.
    With ``chain_rate_hz`` and/or ``chain_times`` the smoothed solution carries its error chain
    (:class:`mmsba.nav.smoother.SmootherChain`) at :func:`chain_epoch_indices`; the IMU samples on
    either side of each of ``chain_times`` (e.g. the camera exposures) also become output epochs, so
    the trajectory is interpolated over one IMU interval there, not over 1/epoch_rate_hz (a cart's
    attitude changes too fast for that at the µrad level of a navigation-grade solution). ``shared``: the
    errors the pose updates share (their ``G``), carried by :mod:`mmsba.nav.shared_errors`.
    ``image_updates``: control-point image measurements (:class:`mmsba.nav.image_updates.ImageUpdates`,
    tight feedback), their shared errors carried the same way."""
    g = gnss.select(np.isin(gnss.q, cfg.gnss_accept_q))
    if len(g) == 0:
        raise ValueError("no usable GNSS fixes")
    if cfg.gnss_float_sigma_scale != 1.0:
        f = np.where(g.q == 2, cfg.gnss_float_sigma_scale**2, 1.0)[:, None, None]
        g = GnssFixes(g.t, g.r_ecef, g.cov_ecef * f, g.q, g.v_ecef, g.vcov_ecef)
    t_al = imu.t[0] + cfg.align_static_s
    first = int(np.searchsorted(g.t, imu.t[0]))
    first = min(first, len(g) - 1)
    r_ant = g.r_ecef[first]
    lat, lon, h = pymap3d.ecef2geodetic(*r_ant)
    al = static_alignment(imu, t_al, np.radians(lat), h, cfg.grade, gyrocompass=cfg.alignment == "static")
    if cfg.alignment == "static" and al.sigma_rpy[2] > np.radians(GYROCOMPASS_MAX_SIGMA_DEG):
        import warnings

        warnings.warn(f"static alignment: gyrocompassing with this gyro ({cfg.imu_grade}) gives a heading sigma of "
                      f"{np.degrees(al.sigma_rpy[2]):.0f} deg, beyond the filter's small-angle error model; use "
                      "alignment = \"motion\" (heading from the GNSS track)", stacklevel=2)
    if cfg.alignment == "motion":
        enu = np.stack(pymap3d.ecef2enu(g.r_ecef[:, 0], g.r_ecef[:, 1], g.r_ecef[:, 2], lat, lon, h), -1)
        heading, _ = heading_from_track(g.t, enu, imu, imu.t[0], al.rpy, cfg.align_motion_speed_mps)
        al.rpy[2] = heading
        al.sigma_rpy[2] = np.radians(max(cfg.init_sigma_heading_deg, 1.0))
    elif cfg.alignment != "static":
        raise ValueError(f"alignment must be 'static' or 'motion', not {cfg.alignment!r}")
    s0 = initial_state(r_ant, al.ned_from_body)
    s0.r = s0.r - s0.C @ np.asarray(cfg.lever_arm_antenna_m, float)
    extra = ()
    if chain_times is not None:  # the two IMU samples around each time, so it is never interpolated far
        h = 0.5 * float(np.median(imu.dt))
        extra = np.concatenate([np.asarray(chain_times, float) - h, np.asarray(chain_times, float) + h])
    kf = ForwardFilter(imu, cfg, s0, al, g, pose_updates, static_windows, detect_stops, epoch_times=extra,
                       shared=shared, image_updates=image_updates)
    shared = kf.shared
    store = EpochStore(len(kf.idx), kf.n, store_ram_limit_bytes)
    t_ep = imu.t[kf.idx]
    chain_ep = None
    if chain_rate_hz or chain_times is not None:
        chain_ep = chain_epoch_indices(t_ep, kf.is_regular, chain_rate_hz, chain_times)
    if shared is not None:  # the shared part is exact at the chain epochs (else every 10th), linear between
        kf.shared_keep = np.zeros(len(t_ep), bool)
        kf.shared_keep[chain_ep if chain_ep is not None else np.arange(0, len(t_ep), 10)] = True
        kf.shared_keep[[0, -1]] = True
    kf.run(store, progress=None if progress is None else (lambda f: progress("filter", f)))
    try:
        fwd = forward_solution(store, kf.tracker)
        sm = rts_smooth(store, None if progress is None else (lambda f: progress("smoother", f)),
                        chain_epochs=chain_ep, tracker=kf.tracker) if smooth else None
    finally:
        store.close()
    return NavResult(fwd, sm, kf.stats, al.rpy.copy())


def intervals(times, max_gap_s: float) -> list[list[float]]:
    """Sorted event times (s) merged into [first, last] intervals wherever consecutive ones are at most
    ``max_gap_s`` apart."""
    t = np.sort(np.asarray(times, float))
    if len(t) == 0:
        return []
    cut = np.flatnonzero(np.diff(t) > max_gap_s)
    starts, ends = np.r_[t[0], t[cut + 1]], np.r_[t[cut], t[-1]]
    return [[float(a), float(b)] for a, b in zip(starts, ends, strict=True)]


def qc_summary(stats: FilterStats, t_start: float, t_end: float, outage_gap_s: float = 1.5,
               stop_gap_s: float = 0.5) -> dict:
    """Quality control of a run, the flags a POS user reads first: the GNSS outage map (every span of
    more than ``outage_gap_s`` without an applied GNSS update, record ends included), the applied stops
    (ZUPT/ZARU) and the stops refused as start-offs as intervals, the float fixes applied and the GNSS
    fixes the gate rejected (times, s)."""
    tg = np.r_[t_start, [g[0] for g in stats.gnss_innovations], t_end]
    gaps = np.flatnonzero(np.diff(tg) > outage_gap_s)
    return {
        "gnss_outages": [[float(tg[k]), float(tg[k + 1])] for k in gaps],
        "gnss_outage_total_s": float(np.sum(np.diff(tg)[gaps])),
        "stops": intervals(stats.zupt_times, stop_gap_s),
        "stops_refused_accelerating": intervals(stats.zupt_refused_times, stop_gap_s),
        "gnss_float_applied": len(stats.gnss_float_times),
        "gnss_float_intervals": intervals(stats.gnss_float_times, outage_gap_s),
        "gnss_gated_times": [float(t) for t in stats.gnss_rejected_times],
        "nhc_gated": stats.n_nhc_rejected,
    }


def pose_update_summary(stats: FilterStats, path: str | None, n_given: int) -> dict:
    """Pose-update counts for the nav summary: given, applied, rejected by the innovation gate (listed
    with their time and NIS), and the mean NIS of the applied ones."""
    inn = stats.pose_innovations
    applied = [n for _, n, ok in inn if ok]
    return {"pose_updates_file": path, "pose_updates_given": n_given, "pose_updates": stats.n_pose,
            "pose_updates_rejected": stats.n_pose_rejected,
            "pose_updates_outside_imu": n_given - len(inn),
            "pose_rejected": [{"time": t, "nis": n} for t, n, ok in inn if not ok],
            "pose_nis_mean": float(np.mean(applied)) if applied else None}


def image_update_summary(stats: FilterStats, n_given: int, source: str | None = None) -> dict:
    """Image-update counts for the nav summary: given, applied, rejected by the 2-dof innovation gate
    (listed with time, image, point, NIS and observations.csv line), behind the camera, and the mean NIS of
    the applied ones."""
    inn = stats.image_innovations
    applied = [x[3] for x in inn if x[4]]
    return {"image_updates_file": source, "image_updates_given": n_given, "image_updates": stats.n_image,
            "image_updates_rejected": stats.n_image_rejected, "image_updates_behind_camera": stats.n_image_behind,
            "image_updates_outside_imu": n_given - len(inn),
            "image_rejected": [{"time": t, "image_id": im, "point_id": p, "nis": nis if np.isfinite(nis) else None,
                                "line": ln} for t, im, p, nis, ok, ln in inn if not ok],
            "image_nis_mean": float(np.mean(applied)) if applied else None,
            "image_refits": [{"time": t, "position_m": dp, "attitude_rad": da} for t, dp, da in stats.image_refits],
            "image_refits_failed": list(stats.image_refits_failed)}


def read_imu(path) -> ImuRates:
    """Read an IMU file as rates: the rtklibexplorer GPS-time CSV (header with ``gps_sow_s``) or the raw
    CSV with its ``.tag`` time-tag file beside it."""
    from pathlib import Path

    from mmsba.nav.readers import NavInputError, read_imu_csv_tag, read_imu_gpst_csv

    path = Path(path)
    if not path.is_file():
        raise NavInputError(path, "file not found")
    with open(path, "rb") as f:  # only to tell the format; the readers decode (and check) the whole file
        head = "\n".join(f.read(8192).decode("utf-8", errors="replace").splitlines()[:3])
    if "gps_sow_s" in head:
        return read_imu_gpst_csv(path)
    if path.with_name(path.name + ".tag").exists():
        return read_imu_csv_tag(path)[0]
    raise NavInputError(path, "unknown IMU format: need a 'gps_sow_s' header or a .tag file beside it")


def load_imu(path, cfg: NavConfig, config_source="navigation config") -> ImuData:
    """Read an IMU file (see :func:`read_imu`), check it (:func:`mmsba.nav.input_checks.check_imu`) and
    turn it into body-frame increments: applies ``cfg.body_from_imu`` and ``cfg.imu_time_offset_s``."""
    return _load_imu(path, cfg, config_source)[0]


def _load_imu(path, cfg: NavConfig, config_source) -> tuple[ImuData, ImuRates, dict, list[str]]:
    from mmsba.nav.input_checks import check_gravity, check_imu
    from mmsba.nav.readers import rates_to_increments

    rates, report, warnings = check_imu(read_imu(path), path, cfg, config_source)
    imu = rates_to_increments(rates, cfg.body_from_imu, cfg.imu_time_offset_s)
    report["alignment_specific_force_mps2"] = check_gravity(imu, path, cfg)
    return imu, rates, report, warnings


def navigate_files(imu_path, gnss_path, cfg: NavConfig, out_path,
                   progress: Callable[[str, float], None] | None = None,
                   config_source="navigation config", chain_rate_hz: float | None = 1.0, chain_times=None,
                   pose_updates=None, image_updates=None) -> dict:
    """Files in, ``trajectory.csv`` (smoothed), its error chain ``<stem>_cov.npz`` (at ``chain_rate_hz``
    and at the epochs nearest ``chain_times``, e.g. exposures; None and None: not written) and
    ``<stem>_forward.csv`` plus ``<stem>.json`` summary out, as one set: written aside and moved into
    place together at the end, the summary (which lists the set's files with sizes and sha256) last
    (:func:`mmsba.io.run_folder.staged_files`). Inputs are checked against each other first
    (:mod:`mmsba.nav.input_checks`): what they refuse is a NavInputError; lines left out are counted in
    the summary's ``input_checks`` and listed in its ``input_warnings``. ``pose_updates``: a poses.csv
    path (times checked against the IMU span, in the output time scale) or a list of
    :class:`PoseUpdate`; ``image_updates``: control-point image measurements (tight feedback), an
    :class:`mmsba.nav.image_updates.ImageUpdateFiles` (observations.csv with the project's images and control
    points, calibration.json, cameras.json) or an :class:`~mmsba.nav.image_updates.ImageUpdates`.
    Returns the summary.

    Times: seconds of the GPS week as in the files, or, with ``cfg.time_scale = "gps_seconds"``,
    seconds since the GPS epoch (the week of the IMU file added to IMU and GNSS times alike)."""
    import time
    from pathlib import Path

    from mmsba.io.run_folder import staged_files
    from mmsba.nav.output import write_json_summary

    t_wall = time.perf_counter()
    out_path = Path(out_path)
    fwd_path = out_path.with_name(out_path.stem + "_forward.csv")
    json_path = out_path.with_suffix(".json")
    with staged_files(out_path, json_path) as tmp:  # the files appear together, the summary last
        summary = _navigate(imu_path, gnss_path, cfg, out_path, fwd_path, tmp, progress, config_source,
                            chain_rate_hz, chain_times, pose_updates, image_updates)
        summary["wall_time_s"] = time.perf_counter() - t_wall
        write_json_summary(tmp / json_path.name, summary)
    return summary


def _separation_report(res: NavResult, qc: dict, tmp, out_path) -> dict:
    """The forward/backward separation (:mod:`mmsba.nav.separation`) for the summary, with its plot
    ``<stem>_qc.png`` and a page ``<stem>_qc.html`` / ``.md`` (outage map, flags, separation) in ``tmp``."""
    from pathlib import Path

    from mmsba.io.atomic import write_text
    from mmsba.nav.separation import forward_backward_separation, separation_plot
    from mmsba.report import html

    sep = forward_backward_separation(res.forward, res.smoothed)
    summ = sep.summary()
    stem = Path(out_path).stem
    png = Path(tmp) / f"{stem}_qc.png"
    separation_plot(sep, qc["gnss_outages"], png)
    rows = [["horizontal separation max (m)", f"{summ['horizontal_max_m']:.3f}"],
            ["horizontal separation RMS (m)", f"{summ['horizontal_rms_m']:.3f}"],
            ["vertical separation max (m)", f"{summ['vertical_max_m']:.3f}"],
            ["largest separation / sigma, E, N, U", ", ".join(f"{z:.1f}" for z in summ["normalised_max_enu"])],
            ["NIS mean (3 dof; honest ≈ 3)", f"{summ['nis_mean']:.2f}"],
            [f"epochs above the gate (α = {summ['gate_alpha']:g})", f"{summ['above_gate_fraction']:.2%}"],
            ["GNSS outages (> 1.5 s without an applied fix)", f"{len(qc['gnss_outages'])}, "
                                                              f"{qc['gnss_outage_total_s']:.1f} s in all"],
            ["GNSS fixes gated", str(len(qc["gnss_gated_times"]))],
            ["float fixes applied", str(qc["gnss_float_applied"])]]
    spans = [[f"{a:.1f}", f"{b:.1f}", f"{b - a:.1f}"] for a, b in qc["gnss_outages"]]
    flags = [[f"{a:.1f}", f"{b:.1f}", f"{b - a:.1f}"] for a, b in summ["flagged"]]
    head = ["from (s)", "to (s)", "length (s)"]
    page = html.page(f"Navigation QC: {stem}", [
        html.paragraph("Forward − smoothed position against sqrt(P_f − P_s): the forward/backward separation "
                       "test (mmsba.nav.separation). Flagged: epochs whose 3-dof NIS exceeds the gate."),
        html.table("Quality figures", ["figure", "value"], rows), html.image(png.read_bytes(), "separation"),
        html.table("GNSS outages", head, spans or [["—", "—", "—"]]),
        html.table("Separation flagged", head, flags or [["—", "—", "—"]])])
    write_text(Path(tmp) / f"{stem}_qc.html", page)
    md = [f"# Navigation QC: {stem}", "", html.markdown_table(["figure", "value"], rows),
          f"![separation]({png.name})", "", "## GNSS outages", "", html.markdown_table(head, spans or [["—"] * 3]),
          "## Separation flagged", "", html.markdown_table(head, flags or [["none", "", ""]])]
    write_text(Path(tmp) / f"{stem}_qc.md", "\n".join(md) + "\n")
    return summ


def _navigate(imu_path, gnss_path, cfg: NavConfig, out_path, fwd_path, tmp, progress, config_source,
              chain_rate_hz, chain_times, pose_updates, image_updates=None) -> dict:
    """Check the inputs, navigate and write both trajectories and the error chain into the staging
    folder ``tmp``; returns the summary."""
    from pathlib import Path

    from mmsba.io.atomic import finite_or_none
    from mmsba.io.trajectory_cov import sidecar_path
    from mmsba.nav.input_checks import check_gnss
    from mmsba.nav.output import trajectory_table, write_trajectory_cov, write_trajectory_csv
    from mmsba.nav.readers import WEEK, read_rtklib_pos

    imu, rates, imu_report, warnings = _load_imu(imu_path, cfg, config_source)
    pos, gnss_report, gnss_warnings = check_gnss(read_rtklib_pos(gnss_path), imu, rates.week, gnss_path, imu_path,
                                                 cfg)
    warnings += gnss_warnings
    fixes = pos.fixes
    if cfg.time_scale == "gps_seconds":
        offset = rates.week * WEEK
        imu = ImuData(imu.t + offset, imu.dtheta, imu.dvel)
        fixes = GnssFixes(fixes.t + offset, fixes.r_ecef, fixes.cov_ecef, fixes.q, fixes.v_ecef, fixes.vcov_ecef)
    elif cfg.time_scale != "week_seconds":
        raise ValueError(f"time_scale must be 'week_seconds' or 'gps_seconds', not {cfg.time_scale!r}")
    poses_path = None
    shared = shared_path = None
    if pose_updates is not None and not isinstance(pose_updates, list):
        from mmsba.io.poses import read_poses
        from mmsba.io.poses_shared import read_poses_shared
        from mmsba.io.poses_shared import sidecar_path as poses_sidecar
        from mmsba.nav.measurements import pose_updates_from_table

        poses_path = str(pose_updates)
        table = read_poses(pose_updates, time_span=(float(imu.t[0]), float(imu.t[-1])))
        sp = poses_sidecar(pose_updates)
        sh = read_poses_shared(sp, table.exposure_ids) if sp.is_file() else None
        if sh is not None:
            shared_path = str(sp)
            shared = SharedErrors(sh.names, sh.prior, sh.estimate, sh.calibration)
        pose_updates = pose_updates_from_table(table, sh)
    image_source = None
    if image_updates is not None:
        from mmsba.nav.image_updates import ImageUpdateFiles

        if isinstance(image_updates, ImageUpdateFiles):
            image_source = str(image_updates.observations or image_updates.project)
            image_updates = image_updates.load()
        if pose_updates and shared is not None:
            raise ValueError("tight (image updates) and loose (pose updates with shared errors) feedback cannot be "
                             "combined in one run")
    res = run_navigation(imu, fixes, cfg, pose_updates=pose_updates, progress=progress, chain_rate_hz=chain_rate_hz,
                         chain_times=chain_times, shared=shared, image_updates=image_updates)
    write_trajectory_csv(tmp / out_path.name, trajectory_table(res.smoothed))
    cov_path = None
    if res.smoothed.chain is not None:
        cov_path = sidecar_path(out_path)
        write_trajectory_cov(tmp / cov_path.name, res.smoothed,
                             f"mmsba nav: {Path(imu_path).name} + {Path(gnss_path).name}")
    write_trajectory_csv(tmp / fwd_path.name, trajectory_table(res.forward))
    qc = qc_summary(res.stats, float(imu.t[0]), float(imu.t[-1]))
    try:  # the QC page is a report on the run, not part of it: a failure there is recorded, not fatal
        qc["separation"] = _separation_report(res, qc, tmp, out_path)
    except (ValueError, np.linalg.LinAlgError, OSError, RuntimeError) as e:
        qc["separation"] = {"error": f"{type(e).__name__}: {e}"}
        warnings.append(f"forward/backward separation and QC page not made: {e}")
    _, _, _, _, sig_p, sig_a = res.smoothed.local_level()
    summary = {
        "imu": str(imu_path), "gnss": str(gnss_path), "trajectory": str(out_path),
        "trajectory_cov": None if cov_path is None else str(cov_path),
        "chain_epochs": 0 if res.smoothed.chain is None else len(res.smoothed.chain.t),
        "time_scale": cfg.time_scale,
        "trajectory_forward": str(fwd_path), "gps_week": pos.week,
        "t_start": float(imu.t[0]), "t_end": float(imu.t[-1]), "imu_samples": len(imu),
        "epochs": res.stats.n_epochs, "gnss_updates": res.stats.n_gnss,
        "gnss_rejected": res.stats.n_gnss_rejected, "zupt_updates": res.stats.n_zupt,
        "nhc_updates": res.stats.n_nhc,
        "qc": qc,
        "gnss_nis_mean": finite_or_none(res.stats.gnss_nis_mean),  # None: no GNSS update
        **pose_update_summary(res.stats, poses_path, len(pose_updates or [])),
        **({} if image_updates is None else image_update_summary(res.stats, len(image_updates), image_source)),
        "image_shared_errors": None if image_updates is None or image_updates.shared is None else {
            "control_point_errors": int(image_updates.shared.estimate.sum()),
            "calibration_errors": int((~image_updates.shared.estimate).sum())},
        "pose_shared_errors": None if shared is None else {
            "file": shared_path, "control_point_errors": int(shared.estimate.sum()),
            "calibration_errors": int((~shared.estimate).sum())},
        "alignment_rpy_deg": np.degrees(res.alignment_rpy).tolist(),
        "smoothed_sigma_enu_m_max": sig_p.max(0).tolist(),
        "smoothed_sigma_rpy_deg_max": np.degrees(sig_a.max(0)).tolist(),
        "input_checks": {"imu": imu_report, "gnss": gnss_report}, "input_warnings": warnings,
        "config": cfg.to_dict(),
    }
    return summary
