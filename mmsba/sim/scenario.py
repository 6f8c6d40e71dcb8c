"""Simulated scenarios written as a project folder plus a separate truth folder.

``simulate("calibration" | "survey", seed, out)`` writes::

    out/project/   project.toml, field.toml, control_points.csv (surveyed, 2 cm), cameras.json
                   (nominal intrinsics), images.csv, observations.csv, trajectory.csv (POS, with sigmas)
    out/truth/     cameras.json (true), eop.csv (true), control_points.csv (true coordinates),
                   trajectory.csv (true, at the POS times), calibration.json (true body_from_cam),
                   blunders.csv, pos_errors.csv, scenario.json

All in the formats of docs/formats.md, via mmsba.io.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.io.atomic import write_json
from mmsba.io.calibration import CameraCalibration, SystemCalibration, write_calibration
from mmsba.io.cameras import write_cameras
from mmsba.io.control_points import ControlPoints, Field, write_control_points
from mmsba.io.csvtable import write_csv
from mmsba.io.eop import EOPTable, write_eop
from mmsba.io.images import Images, Observations
from mmsba.io.project import Project, save_project
from mmsba.io.trajectory import write_trajectory
from mmsba.sim.field import CRS_EPSG, ORIGIN, SURVEY_SIGMA_M, calibration_field
from mmsba.sim.measure import MeasureOptions, measure
from mmsba.sim.missions import Mission, calibration_mission, survey_mission
from mmsba.sim.pos_error import PosErrorModel, pos_trajectory
from mmsba.sim.rig import RigTruth, ladybug_rig

SCENARIOS = ("calibration", "survey")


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
    exact_cameras: bool = False
    measure: dict = field(default_factory=dict)
    rig: dict = field(default_factory=dict)  # keyword arguments of ladybug_rig (lever_arm, boresight_rotvec, ...)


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


def run_simulation(opts: SimOptions) -> Simulation:
    """Simulate in memory."""
    if opts.scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario '{opts.scenario}', choose from {', '.join(SCENARIOS)}")
    rng = np.random.default_rng(opts.seed)
    rig = ladybug_rig(seed=opts.seed, **opts.rig)
    if opts.scenario == "calibration":
        mission = calibration_mission(seed=opts.seed)
        fld = calibration_field()
        scene, listed, field_info = fld.scene, fld.listed, fld.field
    else:
        mission = survey_mission(seed=opts.seed, indoor_minutes=opts.indoor_minutes,
                                 exposure_interval_s=opts.exposure_interval_s,
                                 control_spacing_m=opts.control_spacing_m)
        scene = mission.scene
        listed = ControlPoints(list(scene.ids), scene.xyz + rng.normal(0, SURVEY_SIGMA_M, scene.xyz.shape),
                               np.full(scene.xyz.shape, SURVEY_SIGMA_M), list(scene.role))
        field_info = Field("survey-route", ORIGIN, CRS_EPSG, "Simulated survey route: street, building, street")
    traj = mission.trajectory
    cam_ids = rig.camera_ids
    image_ids, image_cams, image_times, poses = [], [], [], []
    Rwb = traj.world_from_body(mission.exposure_times)
    pwb = traj.position(mission.exposure_times)
    for k, t in enumerate(mission.exposure_times):
        world_from_body = Rigid3(Rwb[k], pwb[k])
        for cid in cam_ids:
            image_ids.append(f"{mission.name[:3]}{k + 1:04d}_{cid}")
            image_cams.append(cid)
            image_times.append(t)
            poses.append(world_from_body * rig.body_from_cam[cid])
    # survey: an operator measures points of interest in the near images (object distance ~7 m)
    defaults = {"max_range_m": 15.0} if opts.scenario == "survey" else {}
    mopts = MeasureOptions(noise_px=opts.noise_px, blunder_fraction=opts.blunder_fraction,
                           **(defaults | opts.measure))
    meas = measure(scene, [rig.cameras[c] for c in image_cams], [p.inverse() for p in poses], mopts, rng)
    obs = Observations([image_ids[i] for i in meas.image], [scene.ids[j] for j in meas.point], meas.xy,
                       np.full(len(meas.image), np.nan))
    pos, true_traj, pos_err = pos_trajectory(traj, ORIGIN, opts.pos_rate_hz, mission.outages,
                                             PosErrorModel(), seed=opts.seed + 1)
    cameras = rig.cameras if opts.exact_cameras else rig.nominal
    project = Project(name=f"sim-{opts.scenario}-seed{opts.seed}", field=field_info, control_points=listed,
                      cameras=cameras, images=Images(image_ids, image_cams, np.asarray(image_times)),
                      observations=obs, trajectory=pos, observation_sigma_px=opts.noise_px)
    truth_points = ControlPoints(list(scene.ids), scene.xyz.copy(), np.full(scene.xyz.shape, 1e-6), list(scene.role))
    return Simulation(opts, mission, rig, project, truth_points, poses, meas.blunder, pos_err, true_traj)


def write_simulation(sim: Simulation, out: str | Path) -> tuple[Path, Path]:
    """Write out/project and out/truth; returns both folders."""
    out = Path(out)
    proj = save_project(out / "project", sim.project)
    truth = out / "truth"
    truth.mkdir(parents=True, exist_ok=True)
    write_cameras(truth / "cameras.json", sim.rig.cameras)
    write_eop(truth / "eop.csv", EOPTable.from_poses(sim.project.images.ids, sim.true_world_from_cam))
    write_control_points(truth / "control_points.csv", sim.truth_points)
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
        "stops": [list(s) for s in m.stops],
        "counts": {"images": len(sim.project.images), "observations": len(obs),
                   "points": len(sim.truth_points), "blunders": int(len(bl))},
    })
    return proj, truth


def simulate(scenario: str, seed: int, out: str | Path, **options) -> tuple[Simulation, Path, Path]:
    """Simulate a scenario and write it; returns (simulation, project folder, truth folder)."""
    sim = run_simulation(SimOptions(scenario=scenario, seed=seed, **options))
    proj, truth = write_simulation(sim, out)
    return sim, proj, truth


def load_truth_summary(truth: str | Path) -> dict:
    return json.loads((Path(truth) / "scenario.json").read_text())
