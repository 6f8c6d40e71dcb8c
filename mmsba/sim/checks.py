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
