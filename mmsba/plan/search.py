"""Predicted DG error at object distances, and the search for the number of rounds or stations that
reaches a target (boresight sigma per axis about the camera's own axes, DG sigma at a distance).

The DG quantity (:func:`dg_point_covariance`): the point a single ray of a camera gives by Eq. (1) when
its distance D along the ray is known, ``X = p + R_wb (lever + D R_bc r)``; its 3D error from

- calibration: lever arm and boresight (their 6×6 covariance, body-side rotation), as
  ``mmsba.report.accuracy.predicted_calibration_sigma``;
- POS: the survey's position sigma (E, N, U) plus its attitude, small body rotations taken as
  (roll, pitch, heading) — exact for a level vehicle — moving the point by ``-[lever + D R_bc r]x δθ``;
- image measurement: the pixel noise moving the ray, ``D σ_px / f`` on each of the two axes across an
  on-axis ray.

The plan's "DG σ at D" is ``sqrt(trace)`` of that covariance for the ray along the optical axis. The
position and lever-arm errors move the point along the ray too; an error of D itself (the range a
multi-ray intersection finds) is not in it. The survey's POS sigma: mission.toml [survey] or, by
default, the median the navigation filter states at the exposures with GNSS fixes of the default survey
(:func:`survey_pos_sigma`, a noise-free ``mmsba simulate --scenario survey`` of the mission's IMU).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.plan.mission import MissionSpec
from mmsba.plan.predict import Prediction, factor_analysis, predict

SEARCH_OVER = ("rounds", "stations")
#: candidate numbers of stations (a ring of that many around the field)
STATION_COUNTS = (3, 4, 6, 8, 10, 12, 16, 20, 24)


def gnss_fixed(times, outages, degraded) -> np.ndarray:
    """Mask of the ``times`` (s) outside every GNSS outage and degraded (float) window [(t0, t1)]: the
    exposures whose POS has GNSS fixes, the open-sky survey the plan's DG sigma is for."""
    t = np.asarray(times, float)
    ok = np.ones(len(t), bool)
    for a, b in [*outages, *degraded]:
        ok &= ~((t >= a) & (t <= b))
    return ok


_SURVEY_POS: dict = {}


def survey_pos_sigma(spec: MissionSpec) -> dict:
    """The POS sigmas of the default survey (``mmsba simulate --scenario survey`` with the mission's IMU
    grade, rate, POS source and model, seed): a noise-free simulation, whose navigation filter states
    its sigmas at the exposures; the median (E, N, U m; roll, pitch, heading rad) over the exposures with
    GNSS fixes (:func:`gnss_fixed`), the median speed there (m/s) and the trigger jitter (s), which moves
    a point along the direction of travel (body x) by speed × jitter. Cached per POS setting."""
    from mmsba.plan.predict import plan_sim_options
    from mmsba.sim.field import ORIGIN
    from mmsba.sim.scenario import SimOptions, run_simulation
    from mmsba.trajectory import Trajectory

    o = plan_sim_options(spec)
    o.pop("mission_options", None)
    o["scenario"] = "survey"
    key = repr(sorted(o.items()))
    if key not in _SURVEY_POS:
        sim = run_simulation(SimOptions(**o, noise_free=True))
        t = sim.mission.exposure_times
        ok = gnss_fixed(t, sim.mission.outages, sim.nav_summary.get("degraded_gnss_windows", []))
        sample = Trajectory(sim.project.trajectory, ORIGIN).interpolate(t[ok])
        speed = np.linalg.norm(sim.mission.trajectory.velocity(t[ok]), axis=1)
        _SURVEY_POS[key] = {"sigma": np.median(sample.sigma, axis=0), "speed_mps": float(np.median(speed)),
                            "time_sigma_s": float(sim.project.exposure_time_sigma_s), "exposures": int(ok.sum())}
    return _SURVEY_POS[key]


def dg_point_covariance(cam, distance_m: float, ray_cam, pos_cov, att_cov, pixel_sigma_rad: float,
                        world_from_body=None) -> dict[str, np.ndarray]:
    """Covariance parts (3×3, m²) of the DG point of one ray at a known distance (module docstring):
    ``cam`` a :class:`~mmsba.io.calibration.CameraCalibration` with its 6×6 covariance (None: no
    calibration part), ``ray_cam`` the ray in the camera frame, ``pos_cov`` the survey POS position
    covariance (3×3, m², in the frame the result is in: the body frame without ``world_from_body``,
    else the mapping frame), ``att_cov`` the roll, pitch, heading covariance (3×3, rad², body
    rotations), ``pixel_sigma_rad`` the image noise over the focal length (σ_px / f, per normalised image
    coordinate). ``world_from_body`` (3×3): the parts in the mapping frame."""
    from mmsba.geometry.rigid import calibration_jacobian
    from mmsba.geometry.rotations import skew

    r = np.asarray(ray_cam, float)
    R_bc = cam.body_from_cam.R
    n = r / np.linalg.norm(r)
    u = R_bc @ n  # the ray in the body frame
    D = float(distance_m)
    parts = {}
    if cam.covariance is not None:
        J = np.hstack([-skew(D * u), np.eye(3)]) @ calibration_jacobian(cam.body_from_cam)
        parts["calibration"] = J @ cam.covariance @ J.T
    else:
        parts["calibration"] = np.zeros((3, 3))
    S = skew(cam.lever_arm + D * u)
    parts["pos_attitude"] = S @ np.asarray(att_cov) @ S.T
    # the pixel noise moves the normalised image point (x/z, y/z) by σ_px / f per axis; the unit ray moves by
    # (I - n nᵀ) / |r| · δ(x/z, y/z, 0) with r scaled to z = 1, the point by D times that, in the body frame
    r1 = r / r[2]
    Jn = (np.eye(3) - np.outer(n, n)) / np.linalg.norm(r1)
    Jimg = D * R_bc @ Jn[:, :2]
    parts["image"] = pixel_sigma_rad**2 * Jimg @ Jimg.T
    if world_from_body is not None:
        Rw = np.asarray(world_from_body)
        parts = {k: Rw @ v @ Rw.T for k, v in parts.items()}
    parts["pos_position"] = np.asarray(pos_cov, float)
    parts["total"] = sum(parts.values())
    return parts


def survey_pos(pred: Prediction) -> dict:
    """The survey's POS for the DG prediction: sigmas (E, N, U m; roll, pitch, heading rad), along-track
    sigma from the trigger jitter (m) and where they come from (mission.toml [survey] pos_sigma_m /
    att_sigma_deg; else ``pos_from``: "survey" the default survey's filter, "mission" the calibration
    mission's median)."""
    spec = pred.spec
    along, src = 0.0, "the calibration mission's median POS sigma (open sky, static)"
    if spec.survey_pos_from == "survey":
        sp = survey_pos_sigma(spec)
        base, along = sp["sigma"], sp["speed_mps"] * sp["time_sigma_s"]
        src = (f"the navigation filter's median sigma at the {sp['exposures']} exposures with GNSS fixes of the "
               f"default survey (mmsba simulate --scenario survey); trigger jitter {sp['time_sigma_s'] * 1e3:g} ms "
               f"at {sp['speed_mps']:.2f} m/s")
    else:
        base = pred.pos_sigma
    pos = spec.survey_pos_sigma_m if spec.survey_pos_sigma_m is not None else base[:3]
    att = spec.survey_att_sigma_rad if spec.survey_att_sigma_rad is not None else base[3:]
    if spec.survey_pos_sigma_m is not None or spec.survey_att_sigma_rad is not None:
        src = "mission.toml [survey]" + ("" if spec.survey_pos_sigma_m is not None and spec.survey_att_sigma_rad
                                         is not None else f" and {src}")
    return {"pos": np.asarray(pos, float), "att": np.asarray(att, float), "along_track_m": float(along), "from": src}


def dg_sigma(pred: Prediction, method: str, distances_m, focal_px: dict[str, float]) -> dict:
    """Per camera and distance the predicted DG sigma (m) of a point at that known distance on the
    optical axis, ``sqrt(trace)`` of :func:`dg_point_covariance`, and its parts (module docstring)."""
    spec = pred.spec
    cal = pred.methods[method]
    d = [float(x) for x in distances_m]
    sp = survey_pos(pred)
    pos_cov = np.diag(sp["pos"] ** 2) + np.diag([sp["along_track_m"] ** 2, 0.0, 0.0])  # body frame, level
    out = {"distance_m": d, "per_camera": {}, "pos_sigma_m": sp["pos"].tolist(),
           "att_sigma_deg": np.degrees(sp["att"]).tolist(), "along_track_jitter_m": sp["along_track_m"],
           "pos_from": sp["from"], "noise_px": spec.noise_px, "focal_px": {c: float(f) for c, f in focal_px.items()}}
    for cid, c in cal.cameras.items():
        rows = []
        for D in d:
            P = dg_point_covariance(c, D, (0.0, 0.0, 1.0), pos_cov, np.diag(sp["att"] ** 2),
                                    spec.noise_px / focal_px[cid])
            rows.append({k: float(np.sqrt(np.trace(v))) for k, v in P.items()})
        out["per_camera"][cid] = rows
    return out


def worst_dg(dg: dict, distance_m: float) -> float:
    k = int(np.argmin(np.abs(np.asarray(dg["distance_m"]) - distance_m)))
    return float(max(rows[k]["total"] for rows in dg["per_camera"].values()))


def focal_lengths(pred: Prediction) -> dict[str, float]:
    from mmsba.io.cameras import read_cameras

    return {c: float(m.params[0]) for c, m in read_cameras(pred.work / "ba" / "cameras.json").items()}


def search(field_folder, spec: MissionSpec, work: str | Path, over: str = "rounds", boresight_rad: float | None = None,
           dg_m: float | None = None, dg_distance_m: float = 7.0, methods=("two-step", "one-step"),
           max_rounds: int = 8, progress=None, start: int = 1) -> dict:
    """Predict missions with ``start``, ``start`` + 1, … rounds (or :data:`STATION_COUNTS` stations from
    ``start`` on) until every method
    reaches the targets or the candidates run out; returns per candidate the worst boresight sigma per
    method (rad, per axis about the camera axes, over cameras) and worst DG sigma at ``dg_distance_m``,
    the first candidate that reaches the targets per method (None: not reached), and the limiting-factor
    analysis of the last candidate predicted."""
    if over not in SEARCH_OVER:
        raise ValueError(f"search over {' | '.join(SEARCH_OVER)}, got {over!r}")
    if boresight_rad is None and dg_m is None:
        raise ValueError("give a target: boresight sigma and/or DG sigma")
    work = Path(work)
    cands = list(range(start, max_rounds + 1)) if over == "rounds" else [n for n in STATION_COUNTS if n >= start]
    if not cands:
        raise ValueError(f"no candidate {over} from {start} (most rounds {max_rounds})")
    curve, reached, preds = [], dict.fromkeys(methods), {}
    for n in cands:
        s = spec.with_rounds(n) if over == "rounds" else spec.with_station_count(n)
        if progress:
            progress(f"predicting {n} {over}")
        p = predict(field_folder, s, work / f"{over}_{n}", one_step="one-step" in methods)
        preds[n] = p
        f = focal_lengths(p)
        row = {over: n, "mission_s": p.counts["mission_s"], "exposures": p.counts["exposures"]}
        for m in methods:
            b = p.worst_boresight(m)
            g = worst_dg(dg_sigma(p, m, [dg_distance_m], f), dg_distance_m)
            ok = (boresight_rad is None or b <= boresight_rad) and (dg_m is None or g <= dg_m)
            row[m] = {"boresight_worst_rad": b, "dg_worst_m": g, "reaches": bool(ok)}
            if ok and reached[m] is None:
                reached[m] = n
        curve.append(row)
        if all(v is not None for v in reached.values()):
            break
    last = cands[len(curve) - 1]
    factors = factor_analysis(field_folder, preds[last].spec, preds[last], work / f"{over}_{last}")
    return {"over": over, "targets": {"boresight_rad": boresight_rad, "dg_m": dg_m, "dg_distance_m": dg_distance_m},
            "curve": curve, "reached": reached, "factors_at": last, "factors": factors,
            "predictions": preds}
