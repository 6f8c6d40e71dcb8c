"""Predicted precision of a planned calibration mission, without Monte Carlo: the mission is simulated
with every measurement at its true value (image points, surveyed coordinates, POS values, exposure
times; :attr:`mmsba.sim.scenario.SimOptions.noise_free`) while every stated sigma stays, and run through
the same field adjustment, two-step and one-step as real data. At the truth the estimates do not move,
so each method's covariance at the a-priori variance factor 1 is its prediction: the EOPs' (eop.csv,
eop_cov.npz), every camera's lever arm and boresight (with the cameras' cross covariances), and from
them the DG error at given object distances.

The POS enters through the mission's navigation: raw IMU + GNSS simulated for the planned trajectory
and run through mmsba nav give the filter's own error chain (trajectory_cov.npz) — the covariance the
filter states for that IMU grade and that mission, which the planner takes as the POS error model.

Frames and units as in docs/conventions.md: lever arms in the body frame (m), boresight sigmas about
the camera's own x, y, z axes (rad inside, degrees only in the reports).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mmsba.io.calibration import SystemCalibration
from mmsba.plan.mission import MissionSpec

#: the factors whose removal the planner tries, in the order they are reported
FACTORS = ("pos", "control", "principal_point")
FACTOR_NAMES = {"pos": "POS (trajectory errors)", "control": "control survey",
                "principal_point": "principal point (self-calibration)", "geometry": "geometry (image measurements, "
                "number and layout of images)"}


@dataclass
class Prediction:
    """Predicted covariances of one mission (SI): ``methods`` maps "two-step" / "one-step" to the
    calibration with its predicted covariances; ``eop`` the EOP table with per-image 6×6 covariances;
    ``pos_sigma`` the median POS sigmas over the exposures (E, N, U m; roll, pitch, heading rad);
    ``truth`` the true body_from_cam per camera (the noise-free estimates equal it: a check)."""

    spec: MissionSpec
    methods: dict[str, SystemCalibration]
    eop: object
    pos_sigma: np.ndarray
    truth: dict
    counts: dict = field(default_factory=dict)
    seconds: float = 0.0
    #: two-step: per camera the rotation covariance (camera axes, rad²) of each part: "pos", "eop"
    parts: dict = field(default_factory=dict)
    work: Path | None = None

    def boresight_sigma(self, method: str) -> dict[str, np.ndarray]:
        """Per camera the predicted boresight sigmas about the camera's x, y, z axes (rad)."""
        return {c: k.rotation_sigma_cam for c, k in self.methods[method].cameras.items()}

    def worst_boresight(self, method: str) -> float:
        """The largest per-axis boresight sigma over all cameras (rad)."""
        return float(max(np.max(s) for s in self.boresight_sigma(method).values()))

    def estimate_error(self, method: str) -> float:
        """Largest rotation (rad) between a noise-free estimate and the truth (should be ~0)."""
        from mmsba.geometry.rotations import angle_between

        return float(max(angle_between(k.body_from_cam.R, self.truth[c].R)
                         for c, k in self.methods[method].cameras.items()))


def plan_sim_options(spec: MissionSpec) -> dict:
    """:class:`~mmsba.sim.scenario.SimOptions` keywords of the plan's noise-free run of ``spec``. With the
    POS model "imu" the plan's navigation filter runs with the IMU grade's own angle random walk: a
    project's nav.toml raises it isotropically (:func:`mmsba.sim.raw_sensors.tuned_arw_deg_rth`, about
    6x for the navigation grade on the default mission) so that the filter covers the roll and pitch
    steps of the unmodelled gyro misalignment, and its stated heading is then 1/0.60 of the heading error
    it makes; the chain at the IMU's own ARW states 1/1.35 of it (the tuned filter is suboptimal), so
    "imu" bounds the heading-driven sigmas from below, "filter" (the default) from above (docs/plan.md,
    24 seeds). Roll and pitch lose the cover with "imu", which moves a boresight or a DG point by less
    than 1 % of its sigma."""
    from mmsba.nav.imu import IMU_GRADES

    o = spec.sim_options()
    if spec.pos_source == "nav" and spec.pos_model == "imu":
        arw = float(np.degrees(IMU_GRADES[spec.imu_grade].arw) * 60.0)  # deg/√h
        o["sensors"] = o["sensors"] | {"nav": {"imu": {"arw_deg_rth": arw}}}
    return o


def simulate_mission(field_folder: str | Path | None, spec: MissionSpec, out: Path, *, control_known: bool = False):
    """Noise-free simulation of ``spec`` on the field written to ``out`` (project/, truth/); returns the
    Simulation. ``control_known``: the control sigmas set to 0.1 mm (the 'control survey removed' variant)."""
    from mmsba.io.control_points import ControlPoints
    from mmsba.sim.scenario import SimOptions, run_simulation, write_simulation

    opts = SimOptions(**plan_sim_options(spec), field_folder=None if field_folder is None else str(field_folder),
                      noise_free=True, exact_cameras=True)
    sim = run_simulation(opts)
    cp = sim.project.control_points
    sigma = cp.sigma.copy()
    if spec.control_sigma_m is not None:
        sigma[:] = spec.control_sigma_m
    if control_known:
        sigma[:] = 1e-4
    sim.project = replace(sim.project, control_points=ControlPoints(list(cp.ids), cp.xyz, sigma, list(cp.role)))
    write_simulation(sim, out)
    return sim


def field_ba_a_priori(project_dir: Path, out: Path, fixed_groups: tuple[str, ...] = ()) -> dict:
    """The field adjustment of a noise-free project, its covariances at the a-priori variance factor 1
    (σ0 of noise-free measurements is 0); writes eop.csv, eop_cov.npz, cameras.json… into ``out``."""
    from mmsba.adjust.blocks import IntrinsicsGroups
    from mmsba.ba.adjust import AdjustOptions, _fill_covariances
    from mmsba.ba.job import GROUPS
    from mmsba.ba.pipeline import FieldBAOptions, run_field_ba
    from mmsba.ba.project import field_data_from_project
    from mmsba.ba.report import write_field_ba
    from mmsba.io.project import load_project

    proj = load_project(project_dir)
    data, ids, start = field_data_from_project(proj)
    groups = IntrinsicsGroups(**{g: g not in fixed_groups for g in GROUPS})
    fb = run_field_ba(data, FieldBAOptions(adjust=AdjustOptions(intrinsics=groups), snooping=False), start_poses=start)
    res, ba = fb.result, fb.problem
    res.sigma0 = 1.0  # a priori: the stated sigmas are the truth of a plan
    _fill_covariances(res, ba, ba.stats, {i: np.array(ba.pose_block(i)) for i in ba.image_ids}, None, None)
    out.mkdir(parents=True, exist_ok=True)
    return write_field_ba(out, data, fb, ids)


def _two_step(project_dir: Path, ba_dir: Path, chain: bool = True):
    from mmsba.calibration.run import _cameras_with_eops, _eop_joint
    from mmsba.calibration.two_step import TwoStepOptions, two_step
    from mmsba.io.eop import read_eop
    from mmsba.io.project import load_project
    from mmsba.trajectory import Trajectory

    project = load_project(project_dir)
    eop_file = ba_dir / "eop.csv"
    eop = read_eop(eop_file)
    opts = TwoStepOptions()
    traj = Trajectory(project.trajectory, project.field.frame, max_gap_s=opts.max_gap_s)
    n_images = {c: project.images.camera_ids.count(c) for c in sorted(set(project.images.camera_ids))}
    eop, _ = _cameras_with_eops(eop, project.images, n_images, eop_file)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        joint = _eop_joint(eop, eop_file)
    cal, results = two_step(eop, project.images, traj, opts=opts, chain=project.trajectory_cov if chain else None,
                            eop_joint=joint)
    return project, traj, eop, joint, cal, results


def _parts(results: dict, errs, joint) -> dict:
    """Per camera the two-step's rotation covariance (camera axes, rad²) from the POS alone and from the
    EOPs alone (their sum is the total before the variance-factor scaling, which is 1 here)."""
    from mmsba.calibration.two_step import _eop_cov, _traj_cov

    out = {}
    for c, r in results.items():
        sel = [it for it, u in zip(r.per_image, r.used, strict=True) if u]
        T = _traj_cov(sel, sel, errs)
        E = _eop_cov(sel, sel, joint)
        out[c] = {"pos": (r.gain @ T @ r.gain.T)[3:, 3:], "eop": (r.gain @ E @ r.gain.T)[3:, 3:]}
    return out


def predict(field_folder: str | Path | None, spec: MissionSpec, work: str | Path, one_step: bool = True,
            control_known: bool = False) -> Prediction:
    """Predicted covariances of ``spec`` on the field (None: the shipped courtyard); intermediate files
    (the noise-free project, the field adjustment) go to ``work``. ``control_known``: the control sigmas
    at 0.1 mm (the prediction without the control survey's share)."""
    from mmsba.calibration.one_step import OneStepOptions
    from mmsba.calibration.one_step import one_step as run_one_step
    from mmsba.calibration.two_step import TrajectoryErrors
    from mmsba.io.cameras import read_cameras

    t0 = time.perf_counter()
    work = Path(work)
    sim = simulate_mission(field_folder, spec, work / "sim", control_known=control_known)
    summary = field_ba_a_priori(work / "sim" / "project", work / "ba")
    project, traj, eop, joint, cal, results = _two_step(work / "sim" / "project", work / "ba")
    methods = {"two-step": cal}
    # the trajectory errors the two-step used, for the split into POS and EOP parts
    items = [it for r in results.values() for it in r.per_image]
    from mmsba.georef.poses import chain_parameter_covariance

    etimes = np.unique([it.time for it in items])
    pose = traj.interpolate(etimes)
    errs = TrajectoryErrors("smoother chain", etimes, chain_parameter_covariance(
        project.trajectory_cov, traj, etimes, pose.position, pose.rpy)) if project.trajectory_cov is not None else \
        TrajectoryErrors("gauss-markov", etimes)
    parts = _parts(results, errs, joint)
    if one_step:
        cams = read_cameras(work / "ba" / "cameras.json")
        one = run_one_step(cams, project.images, project.observations, project.sigma_px(), project.control_points,
                           traj, {c: k.body_from_cam for c, k in cal.cameras.items()}, OneStepOptions(a_priori=True),
                           sources={"cameras": str(work / "ba" / "cameras.json"), "eop": str(work / "ba" / "eop.csv")},
                           chain=project.trajectory_cov)
        methods["one-step"] = one.calibration
    ps = traj.interpolate(np.unique(project.images.time)).sigma
    pos_sigma = np.median(ps, axis=0) if ps is not None else np.full(6, np.nan)
    counts = {"images": len(project.images), "exposures": len(np.unique(project.images.time)),
              "observations": len(project.observations), "mission_s": float(
                  sim.mission.trajectory.t_end - sim.mission.trajectory.t_start),
              "field_ba_sigma0_noise_free": summary.get("sigma0")}
    return Prediction(spec, methods, eop, pos_sigma, dict(sim.rig.body_from_cam), counts, time.perf_counter() - t0,
                      parts, work)


def factor_analysis(field_folder: str | Path | None, spec: MissionSpec, base: Prediction, work: str | Path) -> dict:
    """Which factor limits the two-step's boresight: the worst-axis sigma (rad, over cameras) with each
    factor removed in turn — POS errors (the trajectory part of the two-step dropped), the control survey
    (control sigmas 0.1 mm), the principal point (held at its true value in the field adjustment) —
    and with all three removed (what the image geometry alone gives). The limiting factor is the one whose
    removal lowers the sigma most; "geometry" when the three together remove less than half the variance."""
    work = Path(work)
    total = base.worst_boresight("two-step")
    out = {"all": total}
    out["pos"] = float(max(np.sqrt(np.max(np.diag(p["eop"]))) for p in base.parts.values()))
    simulate_mission(field_folder, spec, work / "sim_ctrl", control_known=True)
    field_ba_a_priori(work / "sim_ctrl" / "project", work / "ba_ctrl")
    *_, cal_c, _ = _two_step(work / "sim_ctrl" / "project", work / "ba_ctrl")
    out["control"] = float(max(np.max(k.rotation_sigma_cam) for k in cal_c.cameras.values()))
    field_ba_a_priori(work / "sim" / "project", work / "ba_pp", fixed_groups=("principal_point",))
    *_, cal_p, _ = _two_step(work / "sim" / "project", work / "ba_pp")
    out["principal_point"] = float(max(np.max(k.rotation_sigma_cam) for k in cal_p.cameras.values()))
    field_ba_a_priori(work / "sim_ctrl" / "project", work / "ba_none", fixed_groups=("principal_point",))
    # geometry alone: the EOP part of the two-step with the control survey and the principal point removed
    from mmsba.calibration.two_step import _eop_cov

    *_, joint_n, _, res_n = _two_step(work / "sim_ctrl" / "project", work / "ba_none")
    geo = 0.0
    for r in res_n.values():
        sel = [it for it, u in zip(r.per_image, r.used, strict=True) if u]
        geo = max(geo, float(np.sqrt(np.max(np.diag((r.gain @ _eop_cov(sel, sel, joint_n) @ r.gain.T)[3:, 3:])))))
    out["geometry"] = geo
    gain = {f: total**2 - out[f] ** 2 for f in FACTORS}
    best = max(gain, key=gain.get)
    limiting = "geometry" if geo**2 > 0.5 * total**2 else best
    return {"worst_sigma_rad": out, "variance_removed_rad2": gain, "limiting": limiting,
            "limiting_name": FACTOR_NAMES[limiting]}
