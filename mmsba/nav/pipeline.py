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
from mmsba.nav.readers import ImuRates
from mmsba.nav.smoother import NavSolution, forward_solution, rts_smooth
from mmsba.sim.imu import ImuData


@dataclass
class NavResult:
    forward: NavSolution
    smoothed: NavSolution | None
    stats: FilterStats
    alignment_rpy: np.ndarray


def run_navigation(imu: ImuData, gnss: GnssFixes, cfg: NavConfig,
                   pose_updates: list[PoseUpdate] | None = None, static_windows=(),
                   detect_stops: bool = True, smooth: bool = True, store_ram_limit_bytes: float = 1.0e9,
                   progress: Callable[[str, float], None] | None = None) -> NavResult:
    """Align at the start (the vehicle must be at rest for ``cfg.align_static_s``), run the forward
    filter over the whole IMU record, then the RTS smoother. Body-frame IMU increments expected
    (apply :attr:`NavConfig.body_from_imu` before). ``progress(stage, fraction)`` is optional."""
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
    try:
        fwd = forward_solution(store)
        sm = rts_smooth(store, None if progress is None else (lambda f: progress("smoother", f))) if smooth \
            else None
    finally:
        store.close()
    return NavResult(fwd, sm, kf.stats, al.rpy.copy())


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
                   config_source="navigation config") -> dict:
    """Files in, ``trajectory.csv`` (smoothed) and ``<stem>_forward.csv`` plus ``<stem>.json`` summary
    out, as one set: written aside and moved into place together at the end, the summary (which lists
    the set's files with sizes and sha256) last (:func:`mmsba.io.run_folder.staged_files`). Inputs are
    checked against each other first (:mod:`mmsba.nav.input_checks`): what they refuse is a
    NavInputError; lines left out are counted in the summary's ``input_checks`` and listed in its
    ``input_warnings``. Returns the summary."""
    import time
    from pathlib import Path

    from mmsba.io.run_folder import staged_files
    from mmsba.nav.output import write_json_summary

    t_wall = time.perf_counter()
    out_path = Path(out_path)
    fwd_path = out_path.with_name(out_path.stem + "_forward.csv")
    json_path = out_path.with_suffix(".json")
    with staged_files(out_path, json_path) as tmp:  # the three files appear together, the summary last
        summary = _navigate(imu_path, gnss_path, cfg, out_path, fwd_path, tmp, progress, config_source)
        summary["wall_time_s"] = time.perf_counter() - t_wall
        write_json_summary(tmp / json_path.name, summary)
    return summary


def _navigate(imu_path, gnss_path, cfg: NavConfig, out_path, fwd_path, tmp, progress, config_source) -> dict:
    """Check the inputs, navigate and write both trajectories into the staging folder ``tmp``; returns
    the summary."""
    from mmsba.io.atomic import finite_or_none
    from mmsba.nav.input_checks import check_gnss
    from mmsba.nav.output import trajectory_table, write_trajectory_csv
    from mmsba.nav.readers import read_rtklib_pos

    imu, rates, imu_report, warnings = _load_imu(imu_path, cfg, config_source)
    pos, gnss_report, gnss_warnings = check_gnss(read_rtklib_pos(gnss_path), imu, rates.week, gnss_path, imu_path,
                                                 cfg)
    warnings += gnss_warnings
    res = run_navigation(imu, pos.fixes, cfg, progress=progress)
    write_trajectory_csv(tmp / out_path.name, trajectory_table(res.smoothed))
    write_trajectory_csv(tmp / fwd_path.name, trajectory_table(res.forward))
    _, _, _, _, sig_p, sig_a = res.smoothed.local_level()
    summary = {
        "imu": str(imu_path), "gnss": str(gnss_path), "trajectory": str(out_path),
        "trajectory_forward": str(fwd_path), "gps_week": pos.week,
        "t_start": float(imu.t[0]), "t_end": float(imu.t[-1]), "imu_samples": len(imu),
        "epochs": res.stats.n_epochs, "gnss_updates": res.stats.n_gnss,
        "gnss_rejected": res.stats.n_gnss_rejected, "zupt_updates": res.stats.n_zupt,
        "nhc_updates": res.stats.n_nhc,
        "gnss_nis_mean": finite_or_none(res.stats.gnss_nis_mean),  # None: no GNSS update
        "alignment_rpy_deg": np.degrees(res.alignment_rpy).tolist(),
        "smoothed_sigma_enu_m_max": sig_p.max(0).tolist(),
        "smoothed_sigma_rpy_deg_max": np.degrees(sig_a.max(0)).tolist(),
        "input_checks": {"imu": imu_report, "gnss": gnss_report}, "input_warnings": warnings,
        "config": cfg.to_dict(),
    }
    return summary
