"""Consistency checks of a written simulation against its truth folder, from the files alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.io.cameras import read_cameras
from mmsba.io.control_points import read_control_points
from mmsba.io.eop import read_eop
from mmsba.io.images import read_images, read_observations


def reprojection_residuals(project: str | Path, truth: str | Path) -> np.ndarray:
    """Re-project every observation of ``project`` with the truth folder's cameras.json, eop.csv
    (omega-phi-kappa) and control_points.csv; returns residuals (N, 2) in px (observed − projected)."""
    project, truth = Path(project), Path(truth)
    cams = read_cameras(truth / "cameras.json")
    eop = read_eop(truth / "eop.csv")
    pts = read_control_points(truth / "control_points.csv")
    images = read_images(project / "images.csv")
    obs = read_observations(project / "observations.csv")
    cam_of = dict(zip(images.ids, images.camera_ids, strict=True))
    e_idx, p_idx = eop.index(), pts.index()
    res = np.empty((len(obs), 2))
    order = np.argsort(obs.image_ids, kind="stable")
    start = 0
    ids = np.asarray(obs.image_ids)[order]
    while start < len(order):
        stop = start
        while stop < len(order) and ids[stop] == ids[start]:
            stop += 1
        sel = order[start:stop]
        img = ids[start]
        cfw = eop.cam_from_world(e_idx[img])
        X = cfw.apply(pts.xyz[[p_idx[obs.point_ids[i]] for i in sel]])
        res[sel] = obs.xy[sel] - cams[cam_of[img]].project(X)
        start = stop
    return res


def trajectory_error_series(estimate: str | Path, truth: str | Path, frame) -> tuple[np.ndarray, np.ndarray,
                                                                                     np.ndarray | None]:
    """Per epoch of an estimated trajectory.csv: its times (s), estimate − truth (n, 3) E, N, U in the mapping
    ``frame`` (m; the truth folder's trajectory.csv interpolated to the epochs) and the stated sigmas (n, 3) m
    (None when the file has none)."""
    from mmsba.io.trajectory import read_trajectory

    est, tru = read_trajectory(estimate), read_trajectory(truth)
    at = [np.interp(est.time, tru.time, v) for v in (tru.lat_deg, tru.lon_deg, tru.h)]
    e = frame.enu_from_geodetic(est.lat_deg, est.lon_deg, est.h) - frame.enu_from_geodetic(*at)
    return est.time, e, est.sigma_enu


def trajectory_errors(estimate: str | Path, truth: str | Path, frame, window: tuple[float, float]) -> dict:
    """Errors of an estimated trajectory.csv against the truth folder's trajectory.csv inside the time
    ``window`` (s): horizontal max and RMS (m), up RMS (m), and the RMS of the errors divided by the
    stated sigmas per axis E, N, U (1 when the sigmas are right). ``frame``: the mapping frame."""
    t, e, sig = trajectory_error_series(estimate, truth, frame)
    m = (t >= window[0]) & (t <= window[1])
    if not m.any():
        raise ValueError(f"{estimate}: no epoch inside {window}")
    e = e[m]
    hz = np.hypot(e[:, 0], e[:, 1])
    out = {"horizontal_max_m": float(hz.max()), "horizontal_rms_m": float(np.sqrt(np.mean(hz**2))),
           "up_rms_m": float(np.sqrt(np.mean(e[:, 2] ** 2))), "epochs": int(m.sum())}
    if sig is not None:
        out["normalised_rms_enu"] = np.sqrt(np.mean((e / sig[m]) ** 2, axis=0)).tolist()
    return out
