"""Raw IMU + GNSS in, forward and smoothed trajectory out: alignment, forward EKF and RTS smoother."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pymap3d

from mmsba.nav.alignment import heading_from_track, static_alignment
from mmsba.nav.config import NavConfig
from mmsba.nav.ekf import EpochStore, FilterStats, ForwardFilter, initial_state
from mmsba.nav.measurements import GnssFixes, PoseUpdate
from mmsba.nav.smoother import NavSolution, forward_solution, rts_smooth
from mmsba.sim.imu import ImuData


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


def run_navigation(imu: ImuData, gnss: GnssFixes, cfg: NavConfig,
                   pose_updates: list[PoseUpdate] | None = None, static_windows=(),
                   detect_stops: bool = True, smooth: bool = True, store_ram_limit_bytes: float = 1.0e9,
                   progress: Callable[[str, float], None] | None = None,
                   chain_rate_hz: float | None = None, chain_times=None) -> NavResult:
    """Align at the start (the vehicle must be at rest for ``cfg.align_static_s``), run the forward
    filter over the whole IMU record, then the RTS smoother. Body-frame IMU increments expected
    (apply :attr:`NavConfig.body_from_imu` before). ``progress(stage, fraction)`` is optional.
    With ``chain_rate_hz`` and/or ``chain_times`` the smoothed solution carries its error chain
    (:class:`mmsba.nav.smoother.SmootherChain`) at :func:`chain_epoch_indices`."""
    g = gnss.select(np.isin(gnss.q, cfg.gnss_accept_q))
    if len(g) == 0:
        raise ValueError("no usable GNSS fixes")
    t_al = imu.t[0] + cfg.align_static_s
    first = int(np.searchsorted(g.t, imu.t[0]))
    first = min(first, len(g) - 1)
    r_ant = g.r_ecef[first]
    lat, lon, h = pymap3d.ecef2geodetic(*r_ant)
    al = static_alignment(imu, t_al, np.radians(lat), h, cfg.grade, gyrocompass=cfg.alignment == "static")
    if cfg.alignment == "motion":
        enu = np.stack(pymap3d.ecef2enu(g.r_ecef[:, 0], g.r_ecef[:, 1], g.r_ecef[:, 2], lat, lon, h), -1)
        heading, _ = heading_from_track(g.t, enu, imu, imu.t[0], al.rpy, cfg.align_motion_speed_mps)
        al.rpy[2] = heading
        al.sigma_rpy[2] = np.radians(max(cfg.init_sigma_heading_deg, 1.0))
    elif cfg.alignment != "static":
        raise ValueError(f"alignment must be 'static' or 'motion', not {cfg.alignment!r}")
    s0 = initial_state(r_ant, al.ned_from_body)
    s0.r = s0.r - s0.C @ np.asarray(cfg.lever_arm_antenna_m, float)
    kf = ForwardFilter(imu, cfg, s0, al, g, pose_updates, static_windows, detect_stops)
    store = EpochStore(len(kf.idx), kf.n, store_ram_limit_bytes)
    kf.run(store, progress=None if progress is None else (lambda f: progress("filter", f)))
    chain_ep = None
    if chain_rate_hz or chain_times is not None:
        chain_ep = chain_epoch_indices(store.t, kf.is_regular, chain_rate_hz, chain_times)
    try:
        fwd = forward_solution(store)
        sm = rts_smooth(store, None if progress is None else (lambda f: progress("smoother", f)),
                        chain_epochs=chain_ep) if smooth else None
    finally:
        store.close()
    return NavResult(fwd, sm, kf.stats, al.rpy.copy())


def pose_update_summary(stats: FilterStats, path: str | None, n_given: int) -> dict:
    """Pose-update counts for the nav summary: given, applied, rejected by the innovation gate (listed
    with their time and NIS), and the mean NIS of the applied ones."""
    inn = stats.pose_innovations
    applied = [n for _, n, ok in inn if ok]
    return {"pose_updates_file": path, "pose_updates_given": n_given, "pose_updates": stats.n_pose,
            "pose_updates_rejected": stats.n_pose_rejected,
            "pose_updates_outside_imu": n_given - len(inn),
            "pose_rejected": [{"time": t, "nis": n} for t, n, ok in inn if not ok],
            "pose_nis_mean": float(np.mean(applied)) if applied else float("nan")}


def load_imu(path, cfg: NavConfig) -> ImuData:
    """Read an IMU file into body-frame increments: the rtklibexplorer GPS-time CSV (header with
    ``gps_sow_s``) or the raw CSV with its ``.tag`` time-tag file beside it; applies
    ``cfg.body_from_imu`` and ``cfg.imu_time_offset_s``."""
    from pathlib import Path

    from mmsba.nav.readers import NavInputError, rates_to_increments, read_imu_csv_tag, read_imu_gpst_csv

    path = Path(path)
    with open(path, encoding="utf-8", errors="replace") as f:
        head = "".join(f.readline() for _ in range(3))
    if "gps_sow_s" in head:
        rates = read_imu_gpst_csv(path)
    elif path.with_name(path.name + ".tag").exists():
        rates, _ = read_imu_csv_tag(path)
    else:
        raise NavInputError(path, "unknown IMU format: need a 'gps_sow_s' header or a .tag file beside it")
    return rates_to_increments(rates, cfg.body_from_imu, cfg.imu_time_offset_s)


def navigate_files(imu_path, gnss_path, cfg: NavConfig, out_path,
                   progress: Callable[[str, float], None] | None = None,
                   chain_rate_hz: float | None = 1.0, chain_times=None, pose_updates=None) -> dict:
    """Files in, ``trajectory.csv`` (smoothed), its error chain ``trajectory_cov.npz`` (at
    ``chain_rate_hz`` and at the epochs nearest ``chain_times``, e.g. exposures; None and None: not
    written) and ``<stem>_forward.csv`` plus ``<stem>.json`` summary out. Returns the summary.
    ``pose_updates``: a poses.csv path (times checked against the IMU span, in the output time scale)
    or a list of :class:`PoseUpdate`.

    Times: seconds of the GPS week as in the files, or, with ``cfg.time_scale = "gps_seconds"``,
    seconds since the GPS epoch (the week of the GNSS file added to IMU and GNSS times alike)."""
    import time
    from pathlib import Path

    from mmsba.io.trajectory_cov import sidecar_path
    from mmsba.nav.output import trajectory_table, write_json_summary, write_trajectory_cov, write_trajectory_csv
    from mmsba.nav.readers import WEEK, read_rtklib_pos

    t_wall = time.perf_counter()
    out_path = Path(out_path)
    imu = load_imu(imu_path, cfg)
    pos = read_rtklib_pos(gnss_path)
    fixes = pos.fixes
    if cfg.time_scale == "gps_seconds":
        offset = pos.week * WEEK
        imu = ImuData(imu.t + offset, imu.dtheta, imu.dvel)
        fixes = GnssFixes(fixes.t + offset, fixes.r_ecef, fixes.cov_ecef, fixes.q, fixes.v_ecef, fixes.vcov_ecef)
    elif cfg.time_scale != "week_seconds":
        raise ValueError(f"time_scale must be 'week_seconds' or 'gps_seconds', not {cfg.time_scale!r}")
    poses_path = None
    if pose_updates is not None and not isinstance(pose_updates, list):
        from mmsba.io.poses import read_poses
        from mmsba.nav.measurements import pose_updates_from_table

        poses_path = str(pose_updates)
        pose_updates = pose_updates_from_table(read_poses(pose_updates, time_span=(float(imu.t[0]), float(imu.t[-1]))))
    res = run_navigation(imu, fixes, cfg, pose_updates=pose_updates, progress=progress, chain_rate_hz=chain_rate_hz,
                         chain_times=chain_times)
    write_trajectory_csv(out_path, trajectory_table(res.smoothed))
    cov_path = None
    if res.smoothed.chain is not None:
        cov_path = sidecar_path(out_path)
        write_trajectory_cov(cov_path, res.smoothed, f"mmsba nav: {Path(imu_path).name} + {Path(gnss_path).name}")
    fwd_path = out_path.with_name(out_path.stem + "_forward.csv")
    write_trajectory_csv(fwd_path, trajectory_table(res.forward))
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
        "nhc_updates": res.stats.n_nhc, "gnss_nis_mean": res.stats.gnss_nis_mean,
        **pose_update_summary(res.stats, poses_path, len(pose_updates or [])),
        "alignment_rpy_deg": np.degrees(res.alignment_rpy).tolist(),
        "smoothed_sigma_enu_m_max": sig_p.max(0).tolist(),
        "smoothed_sigma_rpy_deg_max": np.degrees(sig_a.max(0)).tolist(),
        "config": cfg.to_dict(), "wall_time_s": time.perf_counter() - t_wall,
    }
    write_json_summary(out_path.with_suffix(".json"), summary)
    return summary
