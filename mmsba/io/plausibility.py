"""Is a surveyed point somewhere the project's cameras could have seen it?

A control or check point that images measured must lie within sight of the exposures that measured it.
The project's own data tell how far that is: for every measured surveyed point its shortest ray (the
distance to the nearest exposure that measured it; exposure positions from the trajectory at the image
times, else from eop.csv) and, over all points, the 95th percentile of those shortest rays, r95. A
point whose shortest ray is more than ``FACTOR`` x r95 is refused: no camera of this project saw it
there (a typing error, or coordinates in another frame). Without exposure positions the distance to the
median of the measured points stands in for the ray. Mapping-frame metres throughout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.io.errors import InputError

FACTOR = 10.0  # margin over the project's own r95: ranges vary, but not by an order of magnitude
MIN_POINTS = 5  # fewer measured points give no distribution to judge by


def exposure_positions(project) -> tuple[np.ndarray, str]:
    """Mapping-frame positions (N_images, 3) m of every image (NaN where unknown) and their source."""
    images = project.images
    pos = np.full((len(images), 3), np.nan)
    tr = project.trajectory
    if tr is not None and len(tr) >= 2:
        inside = (images.time >= tr.time[0]) & (images.time <= tr.time[-1])
        if inside.any():
            t = images.time[inside]
            lat, lon, h = (np.interp(t, tr.time, v) for v in (tr.lat_deg, tr.lon_deg, tr.h))
            pos[inside] = project.field.frame.enu_from_geodetic(lat, lon, h)
            return pos, "trajectory"
    if project.eop is not None:
        idx = images.index()
        for i, img in enumerate(project.eop.image_ids):
            pos[idx[img]] = project.eop.center[i]
        return pos, "eop"
    return pos, "none"


def check_point_distances(project, path: str | Path) -> dict:
    """Refuse measured control/check points implausibly far from the exposures that measured them
    (see the module docstring); ``path`` is control_points.csv (named in the error). Returns what was
    compared (for summaries)."""
    cp, obs = project.control_points, project.observations
    if len(cp) == 0 or len(obs) == 0:
        return {"checked": 0}
    cidx = cp.index()
    iidx = project.images.index()
    pt = np.array([cidx.get(p, -1) for p in obs.point_ids])
    im = np.array([iidx.get(i, -1) for i in obs.image_ids])
    use = (pt >= 0) & (im >= 0)
    pos, source = exposure_positions(project)
    measured = np.unique(pt[use])
    if source != "none":
        use &= np.isfinite(pos[np.maximum(im, 0)]).all(1)
        ray = np.linalg.norm(cp.xyz[pt[use]] - pos[im[use]], axis=1)
        dist = np.full(len(cp), np.inf)
        np.minimum.at(dist, pt[use], ray)
        measured = np.unique(pt[use])
        what = "its shortest ray (to the nearest exposure that measured it)"
    else:
        centre = np.median(cp.xyz[measured], axis=0) if measured.size else np.zeros(3)
        dist = np.linalg.norm(cp.xyz - centre, axis=1)
        what = "its distance to the median of the measured points"
    if measured.size < MIN_POINTS:
        return {"checked": int(measured.size), "source": source}
    r95 = float(np.quantile(dist[measured], 0.95))
    limit = FACTOR * max(r95, 1e-3)
    far = measured[dist[measured] > limit]
    if far.size:
        k = int(far[np.argmax(dist[far])])
        basis = f"exposures from {source}" if source != "none" else "no exposure positions known"
        line = cp.lines[k] if cp.lines is not None else None
        raise InputError(path, f"{cp.role[k]} point '{cp.ids[k]}' at E, N, U = "
                         f"{', '.join(f'{v:.6g}' for v in cp.xyz[k])} m: {what} is {dist[k]:.4g} m, "
                         f"while this project's measured points are within {r95:.3g} m (95th percentile, "
                         f"{basis}); more than {FACTOR:g} times that is not a point these "
                         f"cameras saw (a typing error or another frame?); {far.size} point(s) so",
                         line, "E")
    return {"checked": int(measured.size), "source": source, "r95_m": r95, "limit_m": limit}
