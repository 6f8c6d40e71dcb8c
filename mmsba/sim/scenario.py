"""Simulated scenarios written as a project folder plus a separate truth folder.

``simulate("calibration" | "survey", seed, out)`` writes::

    out/project/   project.toml, field.toml, control_points.csv (surveyed, 2 cm), cameras.json
                   (nominal intrinsics), images.csv (exposure times with trigger jitter),
                   observations.csv, imu.csv + gnss.pos + nav.toml (raw navigation data,
                   ``pos_source = "nav"``), trajectory.csv (what the navigation filter + RTS smoother
                   made of them, with sigmas), trajectory_cov.npz (its error chain), trajectory.json
    out/truth/     cameras.json (true), eop.csv (true), control_points.csv (true coordinates),
                   trajectory.csv (true, at the POS times), calibration.json (true body_from_cam),
                   blunders.csv, pos_errors.csv, exposure_times.csv (true), scenario.json

``pos_source = "error-model"`` instead samples the old POS error model (:mod:`mmsba.sim.pos_error`)
at ``pos_rate_hz`` (no raw data, no error chain).

All in the formats of docs/formats.md, via mmsba.io.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.io.atomic import atomic_open, write_json
from mmsba.io.calibration import CameraCalibration, SystemCalibration, write_calibration
from mmsba.io.cameras import write_cameras
from mmsba.io.control_points import ControlPoints, Field, write_control_points
from mmsba.io.csvtable import write_csv
from mmsba.io.eop import EOPTable, write_eop
from mmsba.io.images import Images, Observations
from mmsba.io.project import Project, save_project
from mmsba.io.trajectory import write_trajectory
from mmsba.sim.field import CRS_EPSG, ORIGIN, SURVEY_SIGMA_M, calibration_field, field_from_folder
from mmsba.sim.measure import MeasureOptions, measure
from mmsba.sim.missions import Mission, calibration_mission, kinematic_calibration_mission, survey_mission
from mmsba.sim.pos_error import PosErrorModel, pos_trajectory, sample_truth
from mmsba.sim.raw_sensors import RAW_FILES, RawSensorOptions, simulate_raw_sensors
from mmsba.sim.rig import RigTruth, ladybug_rig
from mmsba.sim.ties import measure_ties, tie_options

SCENARIOS = ("calibration", "survey")
POS_SOURCES = ("nav", "error-model")
#: calibration missions: the static stations of the paper, or the cart driven through the field
MISSIONS = ("static", "kinematic")


@dataclass
class SimOptions:
    """Options of a simulation run (all recorded in truth/scenario.json)."""

    scenario: str = "calibration"
    seed: int = 0
    noise_px: float = 0.5
    blunder_fraction: float = 0.0
    pos_rate_hz: float = 50.0
    indoor_minutes: float = 10.0
    exposure_interval_s: float = 2.0
    control_spacing_m: float = 20.0  # survey: control-point groups every ~this along each wall
    #: survey: 1-sigma survey error per axis (m) of the control and check points (drawn and stated)
    survey_sigma_m: float = SURVEY_SIGMA_M
    exact_cameras: bool = False
    measure: dict = field(default_factory=dict)
    rig: dict = field(default_factory=dict)  # keyword arguments of ladybug_rig (lever_arm, boresight_rotvec, ...)
    #: "nav": raw IMU + GNSS through the navigation filter and smoother; "error-model": the old POS model
    pos_source: str = "nav"
    #: raw-sensor options (mmsba.sim.raw_sensors.RawSensorOptions fields: imu_grade, imu_rate_hz, nav, ...)
    sensors: dict = field(default_factory=dict)
    #: 1-sigma camera trigger jitter (s): images.csv times differ from the true exposures by this
    trigger_jitter_s: float = 0.002
    #: camera–IMU time offset (s): the cameras expose this long after the time images.csv records
    #: (a late trigger or an early stamp); truth/scenario.json keeps it
    trigger_delay_s: float = 0.0
    #: calibration scenario: "static" (stations) or "kinematic" (driven, :func:`kinematic_calibration_mission`)
    mission: str = "static"
    #: kinematic mission: seconds between exposures
    kinematic_interval_s: float = 3.0
    #: keyword arguments of the mission builder (calibration_mission: stations, headings_deg, rounds,
    #: settle_s; survey_mission: speed, half_width, street_length, ...), over the defaults above
    mission_options: dict = field(default_factory=dict)
    #: calibration: a field folder (field.toml, control_points.csv, truth_points.csv) instead of the shipped one
    field_folder: str | None = None
    #: planning (mmsba plan): every measurement is the truth (image points, surveyed coordinates, POS values,
    #: exposure times) while every stated sigma stays, so an adjustment's covariance is its prediction
    noise_free: bool = False
    #: survey: natural tie points (façade and ground features, :mod:`mmsba.sim.ties`): None/False off (the
    #: default: the project has control and check points only), True the defaults, or a dict of TieOptions
    #: fields; drawn from their own random stream, so every other draw is the same with and without them
    tie_points: dict | bool | None = None


@dataclass
class Simulation:
    """Everything a simulation made, in memory (truth and the project a user would get)."""

    options: SimOptions
    mission: Mission
    rig: RigTruth
    project: Project
    truth_points: ControlPoints
    true_world_from_cam: list[Rigid3]
    blunder: np.ndarray
    pos_errors: np.ndarray
    true_trajectory: object
    #: raw navigation files (name -> bytes) and the navigation summary, when pos_source = "nav"
    raw_files: dict = field(default_factory=dict)
    nav_summary: dict = field(default_factory=dict)
    #: true coordinates of the tie points (role "tie"), when SimOptions.tie_points asked for them
    tie_points: ControlPoints | None = None


def run_simulation(opts: SimOptions) -> Simulation:
    """Simulate in memory."""
    if opts.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario '{opts.scenario}', choose from {', '.join(SCENARIOS)}")
    rng = np.random.default_rng(opts.seed)
    rig = ladybug_rig(seed=opts.seed, **opts.rig)
    if opts.mission not in MISSIONS:
        raise ValueError(f"unknown mission '{opts.mission}', choose from {', '.join(MISSIONS)}")
    if opts.mission != "static" and opts.scenario != "calibration":
        raise ValueError(f"mission '{opts.mission}' is a calibration mission (scenario calibration)")
    if opts.scenario == "calibration":
        mission = (calibration_mission(seed=opts.seed, **opts.mission_options) if opts.mission == "static" else
                   kinematic_calibration_mission(seed=opts.seed, exposure_interval_s=opts.kinematic_interval_s,
                                                 **opts.mission_options))
        fld = calibration_field() if opts.field_folder is None else field_from_folder(opts.field_folder)
        scene, listed, field_info = fld.scene, fld.listed, fld.field
        if opts.noise_free:
            at = {p: i for i, p in enumerate(scene.ids)}
            listed = ControlPoints(list(listed.ids), scene.xyz[[at[p] for p in listed.ids]], listed.sigma.copy(),
                                   list(listed.role))
    else:
        mission_defaults = {"indoor_minutes": opts.indoor_minutes, "exposure_interval_s": opts.exposure_interval_s,
                        "control_spacing_m": opts.control_spacing_m}
        mission = survey_mission(seed=opts.seed, **(mission_defaults | opts.mission_options))
        scene = mission.scene
        listed = ControlPoints(list(scene.ids), scene.xyz + (0.0 if opts.noise_free else 1.0)
                               * rng.normal(0, opts.survey_sigma_m, scene.xyz.shape),
                               np.full(scene.xyz.shape, opts.survey_sigma_m), list(scene.role))
        field_info = Field("survey-route", ORIGIN, CRS_EPSG, "Simulated survey route: street, building, street")
    traj = mission.trajectory
    cam_ids = rig.camera_ids
    image_ids, image_cams, image_times, poses = [], [], [], []
    Rwb = traj.world_from_body(mission.exposure_times)
    pwb = traj.position(mission.exposure_times)
    # the rig triggers its cameras together; the recorded time is off by the trigger jitter and, with a
    # trigger delay d, early by d (the pose of an exposure stamped t is the trajectory at t + d)
    jitter = np.random.default_rng(opts.seed + 53).normal(0.0, opts.trigger_jitter_s, len(mission.exposure_times))
    recorded = mission.exposure_times + (0.0 if opts.noise_free else 1.0) * jitter - opts.trigger_delay_s
    for k, t in enumerate(recorded):
        world_from_body = Rigid3(Rwb[k], pwb[k])
        for cid in cam_ids:
            image_ids.append(f"{mission.name[:3]}{k + 1:04d}_{cid}")
            image_cams.append(cid)
            image_times.append(t)
            poses.append(world_from_body * rig.body_from_cam[cid])
    # survey: an operator measures points of interest in the near images (object distance ~7 m)
    defaults = {"max_range_m": 15.0} if opts.scenario == "survey" else {}
    mopts = MeasureOptions(noise_px=0.0 if opts.noise_free else opts.noise_px, blunder_fraction=opts.blunder_fraction,
                           **(defaults | opts.measure))
    meas = measure(scene, [rig.cameras[c] for c in image_cams], [p.inverse() for p in poses], mopts, rng)
    obs = Observations([image_ids[i] for i in meas.image], [scene.ids[j] for j in meas.point], meas.xy,
                       np.full(len(meas.image), np.nan))
    blunders, tie_truth = meas.blunder, None
    tie_opts = tie_options(opts.tie_points)
    if tie_opts is not None:
        if opts.scenario != "survey":
            raise ValueError("tie_points: natural tie points are an option of the survey scenario")
        if opts.noise_free:
            tie_opts = replace(tie_opts, noise_px=0.0, wrong_match_fraction=0.0)
        n_cams = len(cam_ids)
        ties = measure_ties(scene.walls, [rig.cameras[c] for c in image_cams], [p.inverse() for p in poses],
                            np.arange(len(image_ids)) // n_cams, tie_opts, opts.seed)
        obs = Observations(obs.image_ids + [image_ids[i] for i in ties.image],
                           obs.point_ids + [ties.ids[j] for j in ties.tie], np.vstack([obs.xy, ties.xy]),
                           np.concatenate([obs.sigma_px, np.full(len(ties.image), max(tie_opts.noise_px, 1e-3))]))
        blunders = np.vstack([blunders, ties.blunder])
        tie_truth = ControlPoints(ties.ids, ties.xyz, np.full(ties.xyz.shape, 1e-6), ["tie"] * len(ties.ids))
    raw, nav_summary, traj_cov = {}, {}, None
    if opts.pos_source == "nav":
        pos, traj_cov, raw, nav_summary = _navigated_pos(mission, opts, recorded)
        true_traj = sample_truth(traj, ORIGIN, pos.time)
        pos_err = pos_errors(pos, true_traj, ORIGIN)
    elif opts.pos_source == "error-model":
        pos, true_traj, pos_err = pos_trajectory(traj, ORIGIN, opts.pos_rate_hz, mission.outages,
                                                 PosErrorModel(), seed=opts.seed + 1)
    else:
        raise ValueError(f"unknown pos_source '{opts.pos_source}', choose from {', '.join(POS_SOURCES)}")
    if opts.noise_free:  # the POS values are the truth; its sigmas (and the filter's error chain) stay
        pos = replace(pos, lat_deg=true_traj.lat_deg.copy(), lon_deg=true_traj.lon_deg.copy(), h=true_traj.h.copy(),
                      rpy=true_traj.rpy.copy())
        pos_err = np.zeros_like(pos_err)
        if traj_cov is not None:  # the chain's reference positions follow the values
            from mmsba.trajectory import Trajectory

            tt = np.clip(traj_cov.t, pos.time[0], pos.time[-1])
            traj_cov = replace(traj_cov, r_ecef=ORIGIN.ecef_from_enu(Trajectory(pos, ORIGIN)._pos(tt)))
    cameras = rig.cameras if opts.exact_cameras else rig.nominal
    project = Project(name=f"sim-{opts.scenario}-seed{opts.seed}", field=field_info, control_points=listed,
                      cameras=cameras, images=Images(image_ids, image_cams, np.asarray(image_times)),
                      observations=obs, trajectory=pos, observation_sigma_px=opts.noise_px,
                      trajectory_cov=traj_cov, exposure_time_sigma_s=opts.trigger_jitter_s)
    truth_points = ControlPoints(list(scene.ids), scene.xyz.copy(), np.full(scene.xyz.shape, 1e-6), list(scene.role))
    return Simulation(opts, mission, rig, project, truth_points, poses, blunders, pos_err, true_traj,
                      raw, nav_summary, tie_truth)


def _navigated_pos(mission: Mission, opts: SimOptions, exposure_times: np.ndarray):
    """Raw IMU + GNSS files of the mission and the navigation pipeline run on them (in a scratch
    folder); returns the smoothed trajectory, its error chain, the raw files' bytes and the summary."""
    import tempfile

    from mmsba.io.trajectory import read_trajectory
    from mmsba.io.trajectory_cov import read_trajectory_cov

    so = RawSensorOptions(**({"chain_rate_hz": 0.2} | opts.sensors))
    with tempfile.TemporaryDirectory(prefix="mmsba-sim-") as tmp:
        r = simulate_raw_sensors(mission, ORIGIN, tmp, so, seed=opts.seed, exposure_times=exposure_times)
        pos = read_trajectory(r.files["trajectory"])
        chain = read_trajectory_cov(r.files["trajectory_cov"])
        raw = {RAW_FILES[k]: r.files[k].read_bytes() for k in RAW_FILES}
        raw["trajectory.json"] = r.files["trajectory"].with_suffix(".json").read_bytes()
    summary = dict(r.nav_summary) | {"degraded_gnss_windows": [list(w) for w in r.degraded_windows],
                                     "gnss_float_fixes": int(np.sum(r.gnss_q == 2))}
    return pos, chain, raw, summary


def pos_errors(pos, true_tab, frame) -> np.ndarray:
    """POS minus truth (N, 6): mapping-frame E, N, U (m) and roll, pitch, heading (rad, wrapped)."""
    e = frame.enu_from_geodetic(pos.lat_deg, pos.lon_deg, pos.h) - frame.enu_from_geodetic(
        true_tab.lat_deg, true_tab.lon_deg, true_tab.h)
    a = (pos.rpy - true_tab.rpy + np.pi) % (2 * np.pi) - np.pi
    return np.hstack([e, a])


def write_simulation(sim: Simulation, out: str | Path) -> tuple[Path, Path]:
    """Write out/project and out/truth; returns both folders."""
    out = Path(out)
    names = {k: v for k, v in RAW_FILES.items() if v in sim.raw_files}
    proj = save_project(out / "project", sim.project, extra_files=names)
    for name, data in sim.raw_files.items():
        with atomic_open(proj / name, "wb") as f:
            f.write(data)
    truth = out / "truth"
    truth.mkdir(parents=True, exist_ok=True)
    write_csv(truth / "exposure_times.csv", {"exposure": np.arange(1, len(sim.mission.exposure_times) + 1),
                                             "time": sim.mission.exposure_times})
    write_cameras(truth / "cameras.json", sim.rig.cameras)
    write_eop(truth / "eop.csv", EOPTable.from_poses(sim.project.images.ids, sim.true_world_from_cam))
    write_control_points(truth / "control_points.csv", sim.truth_points)
    if sim.tie_points is not None:
        tp = sim.tie_points
        write_csv(truth / "tie_points.csv", {"point_id": tp.ids, "E": tp.xyz[:, 0], "N": tp.xyz[:, 1],
                                             "U": tp.xyz[:, 2], "role": tp.role})
    write_trajectory(truth / "trajectory.csv", sim.true_trajectory)
    write_calibration(truth / "calibration.json", SystemCalibration(
        {c: CameraCalibration(p) for c, p in sim.rig.body_from_cam.items()}, "truth"))
    obs = sim.project.observations
    bl = np.flatnonzero(np.any(sim.blunder != 0, axis=1))
    write_csv(truth / "blunders.csv", {"image_id": [obs.image_ids[i] for i in bl],
                                       "point_id": [obs.point_ids[i] for i in bl],
                                       "dx": sim.blunder[bl, 0], "dy": sim.blunder[bl, 1]})
    err = sim.pos_errors
    write_csv(truth / "pos_errors.csv", {"time": sim.project.trajectory.time, "dE": err[:, 0], "dN": err[:, 1],
                                         "dU": err[:, 2], "droll_deg": np.degrees(err[:, 3]),
                                         "dpitch_deg": np.degrees(err[:, 4]),
                                         "dheading_deg": np.degrees(err[:, 5])})
    m = sim.mission
    write_json(truth / "scenario.json", {
        "options": asdict(sim.options),
        "mission": m.name,
        "t_start": m.trajectory.t_start, "t_end": m.trajectory.t_end,
        "exposure_times": m.exposure_times,
        "gnss_outages": [list(o) for o in m.outages],
        "navigation": sim.nav_summary,
        "stops": [list(s) for s in m.stops],
        "counts": {"images": len(sim.project.images), "observations": len(obs),
                   "points": len(sim.truth_points), "blunders": int(len(bl))}
        | ({} if sim.tie_points is None else {"tie_points": len(sim.tie_points)}),
    })
    return proj, truth


def simulate(scenario: str, seed: int, out: str | Path, **options) -> tuple[Simulation, Path, Path]:
    """Simulate a scenario and write it as the run folder ``out`` (project/, truth/, run.json; whole or
    not at all: :mod:`mmsba.io.run_folder`); returns (simulation, project folder, truth folder)."""
    from mmsba.io.run_folder import staged_run_folder
    from mmsba.provenance import record_run

    out = Path(out)
    with staged_run_folder(out) as tmp:
        sim = run_simulation(SimOptions(scenario=scenario, seed=seed, **options))
        proj, truth = write_simulation(sim, tmp)
        record_run(tmp, "simulate", {"scenario": scenario, "seed": seed, **options})
    return sim, out / proj.relative_to(tmp), out / truth.relative_to(tmp)
