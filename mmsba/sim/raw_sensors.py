"""Raw navigation sensors of a simulated mission, written as files, and the navigation run on them.

:func:`simulate_raw_sensors` writes, for a :class:`~mmsba.sim.missions.Mission`:

* ``imu.csv``  — the rtklibexplorer GPS-time IMU CSV (what :func:`mmsba.nav.pipeline.load_imu` reads):
  exact inverse mechanization of the truth plus the grade's errors (:func:`mmsba.sim.imu.add_imu_errors`)
  and errors the filter does **not** model: a fixed axis misalignment (non-orthogonality) of gyros and
  accelerometers, and narrow-band vibration (17 Hz, 23 Hz, while moving; zero mean);
* ``gnss.pos`` — RTKLIB solution of the antenna (1 Hz, fixed RTK 2/2/4 cm white), dropped in the
  outages and *degraded* for ``degraded_s`` around each outage (the building entrance): float
  fixes (Q = 2) whose errors are time-correlated (Gauss–Markov, τ = 15 s) plus a multipath bias
  constant over each degraded pass; the stated sigmas are the marginal ones (the correlation is not
  stated, as a receiver would not);
* ``nav.toml`` — the :class:`~mmsba.nav.config.NavConfig` used (the paper's baseline by default:
  pure INS smoothing through the outage, no ZUPT, no NHC);

then runs the real pipeline on those files (:func:`mmsba.nav.pipeline.navigate_files`: forward EKF
+ RTS smoother) into ``trajectory.csv`` and its error chain ``trajectory_cov.npz``.
Times in the files: GPS week and seconds of week; the navigation outputs GPS seconds
(``time_scale = "gps_seconds"``), the scale of the rest of the project.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.frames import MappingFrame, ecef_from_enu_rotation
from mmsba.nav.config import NavConfig
from mmsba.nav.measurements import GnssFixes
from mmsba.nav.simulated import ANTENNA_LEVER_ARM
from mmsba.sim.gnss import simulate_gnss, write_rtklib_pos
from mmsba.sim.imu import IMU_GRADES, ImuData, add_imu_errors, simulate_ideal_imu, write_imu_gpst_csv

WEEK = 604800.0
#: unmodelled axis misalignment (1-sigma per off-diagonal term, rad) by grade: a calibrated
#: navigation-grade unit ~1 arcsec, a tactical one ~0.005°, MEMS ~0.05°.
MISALIGNMENT_RAD = {"navigation": 5e-6, "tactical": 1e-4, "mems": 1e-3}
#: vibration while moving: (frequency Hz, gyro amplitude rad/s, accel amplitude m/s²)
VIBRATION = ((17.0, np.radians(0.02), 0.05), (23.0, np.radians(0.01), 0.03))

RAW_FILES = {"imu": "imu.csv", "gnss": "gnss.pos", "nav_config": "nav.toml"}


@dataclass
class RawSensorOptions:
    """Options of the raw-sensor simulation (recorded in truth/scenario.json)."""

    imu_grade: str = "navigation"
    imu_rate_hz: float = 100.0
    gnss_rate_hz: float = 1.0
    gnss_sigma_enu: tuple = (0.02, 0.02, 0.04)
    #: seconds before each outage start and after each outage end with degraded (float) GNSS
    degraded_s: float = 20.0
    degraded_gm_sigma_enu: tuple = (0.10, 0.10, 0.20)
    degraded_gm_tau_s: float = 15.0
    degraded_bias_sigma_enu: tuple = (0.08, 0.08, 0.15)
    unmodelled_imu: bool = True
    #: NavConfig overrides (e.g. {"zupt": True, "nhc": True}); lever arm, grade, time scale are set here
    nav: dict = field(default_factory=dict)
    #: error chain epochs per second (plus the exposures)
    chain_rate_hz: float = 1.0


@dataclass
class RawSensors:
    """What :func:`simulate_raw_sensors` wrote and measured: file paths, the navigation summary,
    the GNSS quality per fix and the degraded windows (GPS s)."""

    files: dict
    nav_summary: dict
    degraded_windows: list
    gnss_q: np.ndarray
    config: NavConfig


def nav_config_for(grade: str, align_static_s: float, overrides: dict | None = None,
                   arw_deg_rth: float | None = None) -> NavConfig:
    """The navigation configuration of a simulated project (paper baseline unless overridden); with
    ``arw_deg_rth`` the filter's ARW is tuned to that value (see :func:`tuned_arw_deg_rth`)."""
    base = dict(imu_grade=grade, lever_arm_antenna_m=list(ANTENNA_LEVER_ARM), time_scale="gps_seconds",
                zupt=False, nhc=False, align_static_s=align_static_s)
    if arw_deg_rth is not None:
        base["imu"] = {"arw_deg_rth": float(arw_deg_rth)}
    return NavConfig.from_dict(base | dict(overrides or {}))


def tuned_arw_deg_rth(grade: str, traj, rate_hz: float = 20.0) -> float:
    """The filter's angle random walk (deg/√h) tuned to cover the unmodelled gyro misalignment δ, as
    one tunes process noise on real data: each turn by Δψ tilts the platform by ≈ δ Δψ, so over a
    mission of length T with turns of ≈ 90° the equivalent white-noise density is
    q = δ² (π/2) ∫|ω_z| dt / T per axis; twice that is added to the grade's ARW² (the factor 2, for
    the tilt steps' coupling into position in an outage, is what makes the smoother's outage NEES
    ≈ 1 in benchmarks/dg_nav_outage.py). Roll and pitch need it; heading, which the misalignment
    hardly affects, is then stated conservatively (the filter's ARW is isotropic)."""
    t = np.arange(traj.t_start, traj.t_end, 1.0 / rate_hz)
    wz = traj.angular_rate_body(t)[:, 2]
    T = traj.t_end - traj.t_start
    q = MISALIGNMENT_RAD.get(grade, 1e-4) ** 2 * (np.pi / 2) * np.sum(np.abs(wz)) / rate_hz / T
    arw = IMU_GRADES[grade].arw  # rad/√s
    return float(np.degrees(np.sqrt(arw**2 + 2.0 * q)) * 60.0)


def _unmodelled(imu: ImuData, traj, rng: np.random.Generator, grade: str) -> ImuData:
    """Misalignment (fixed, off-diagonal) and vibration while moving, added to ideal increments."""
    sig = MISALIGNMENT_RAD.get(grade, 1e-4)
    Mg = np.eye(3) + (1 - np.eye(3)) * rng.normal(0, sig, (3, 3))
    Ma = np.eye(3) + (1 - np.eye(3)) * rng.normal(0, sig, (3, 3))
    dth, dv = imu.dtheta @ Mg.T, imu.dvel @ Ma.T
    t1 = imu.t
    t0 = t1 - imu.dt
    moving = (np.linalg.norm(traj.velocity(t1 - 0.5 * imu.dt), axis=1) > 0.05)[:, None]
    for f, ag, aa in VIBRATION:
        ph = rng.uniform(0, 2 * np.pi, (2, 3))
        w = 2 * np.pi * f
        # exact integrals of a sin(w t + phi) over each interval
        integ = [(np.cos(w * t0[:, None] + p) - np.cos(w * t1[:, None] + p)) / w for p in ph]
        dth = dth + moving * ag * integ[0]
        dv = dv + moving * aa * integ[1]
    return ImuData(imu.t, dth, dv)


def _degrade(fixes: GnssFixes, outages, o: RawSensorOptions, rng: np.random.Generator):
    """Float fixes with time-correlated errors and a multipath bias around each outage."""
    windows = []
    for a, b in outages:
        windows += [(a - o.degraded_s, a), (b, b + o.degraded_s)]
    t = fixes.t
    import pymap3d

    lat, lon, _ = pymap3d.ecef2geodetic(fixes.r_ecef[:, 0], fixes.r_ecef[:, 1], fixes.r_ecef[:, 2])
    R = ecef_from_enu_rotation(np.asarray(lat), np.asarray(lon))
    r, cov, q = fixes.r_ecef.copy(), fixes.cov_ecef.copy(), fixes.q.copy()
    gm = np.asarray(o.degraded_gm_sigma_enu, float)
    bias_s = np.asarray(o.degraded_bias_sigma_enu, float)
    white = np.asarray(o.gnss_sigma_enu, float)
    stated = np.sqrt(gm**2 + bias_s**2 + white**2)
    for w0, w1 in windows:
        idx = np.flatnonzero((t >= w0) & (t < w1))
        if not idx.size:
            continue
        phi = np.exp(-np.diff(t[idx], prepend=t[idx[0]]) / o.degraded_gm_tau_s)
        x = np.empty((len(idx), 3))
        x[0] = rng.normal(0, gm)
        for k in range(1, len(idx)):
            x[k] = phi[k] * x[k - 1] + rng.normal(0, gm * np.sqrt(1 - phi[k] ** 2))
        err = x + rng.normal(0, bias_s)
        r[idx] += np.einsum("nij,nj->ni", R[idx], err)
        cov[idx] = R[idx] @ np.diag(stated**2) @ np.swapaxes(R[idx], 1, 2)
        q[idx] = 2
    return GnssFixes(t, r, cov, q), windows


def simulate_raw_sensors(mission, frame: MappingFrame, folder: str | Path, opts: RawSensorOptions | None = None,
                         seed: int = 0, exposure_times=None, align_static_s: float | None = None,
                         trajectory_name: str = "trajectory.csv") -> RawSensors:
    """Write imu.csv, gnss.pos and nav.toml for ``mission`` into ``folder`` and navigate them into
    ``folder/trajectory_name`` + its error chain (at ``opts.chain_rate_hz`` and ``exposure_times``)."""
    import tomli_w

    from mmsba.io.atomic import write_text
    from mmsba.nav.pipeline import navigate_files

    o = opts or RawSensorOptions()
    if o.imu_grade not in IMU_GRADES:
        raise ValueError(f"unknown IMU grade '{o.imu_grade}' ({', '.join(sorted(IMU_GRADES))})")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed + 31)
    traj = mission.trajectory
    ideal = simulate_ideal_imu(traj, frame, o.imu_rate_hz)
    if o.unmodelled_imu:
        ideal = _unmodelled(ideal, traj, rng, o.imu_grade)
    imu, _ = add_imu_errors(ideal, IMU_GRADES[o.imu_grade], seed=seed + 10)
    gnss, _ = simulate_gnss(traj, frame, ANTENNA_LEVER_ARM, o.gnss_rate_hz, o.gnss_sigma_enu,
                            outages=mission.outages, seed=seed + 20)
    gnss, windows = _degrade(gnss, mission.outages, o, rng)
    week = int(np.floor(traj.t_start / WEEK))
    off = week * WEEK
    files = {k: folder / v for k, v in RAW_FILES.items()}
    write_imu_gpst_csv(files["imu"], ImuData(imu.t - off, imu.dtheta, imu.dvel), week)
    write_rtklib_pos(files["gnss"], GnssFixes(gnss.t - off, gnss.r_ecef, gnss.cov_ecef, gnss.q), week)
    static0 = mission.stops[0][1] - mission.stops[0][0] if mission.stops else 30.0
    arw = tuned_arw_deg_rth(o.imu_grade, traj) if o.unmodelled_imu else None
    cfg = nav_config_for(o.imu_grade, align_static_s or max(5.0, static0 - 5.0), o.nav, arw)
    d = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.to_dict().items()}
    write_text(files["nav_config"], "# navigation config of this simulated project (mmsba.nav.config.NavConfig)\n"
               + tomli_w.dumps({k: v for k, v in d.items() if v is not None and v != {}}))
    out = folder / trajectory_name
    summary = navigate_files(files["imu"], files["gnss"], NavConfig.from_toml(files["nav_config"]), out,
                             chain_rate_hz=o.chain_rate_hz, chain_times=exposure_times)
    files["trajectory"] = out
    files["trajectory_cov"] = Path(summary["trajectory_cov"])
    summary["raw_sensor_options"] = asdict(o)
    return RawSensors(files, summary, windows, gnss.q, cfg)
