"""Why a DG run measured nothing: refuse it, with the reason, rather than write a run folder of flags.

A DG run whose every point is flagged (or that has no point at all) has no coordinate anyone could
use: ``mmsba dg`` exits non-zero and names the cause (the flag reasons counted, and what they point
to: the calibration file, the intrinsics, single rays, ...). A run where only some points are flagged
is a result: they are counted and listed, and the command exits 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.io.errors import InputError

#: flag prefix → what it points to ({cal} = the calibration file, {cams} = the intrinsics, {obs} = the measurements)
_HINTS = (
    ("single ray", "every such point is measured in one image only ({obs}): measure it in two images or "
                   "give --ground-height"),
    ("failed: ", "the rays give no point in front of the cameras, or the intrinsics ({cams}) cannot turn "
                 "the pixels into rays: check the lever arms/boresights ({cal}) and the intrinsics"),
    ("rays meet badly", "the rays miss each other far beyond their sigmas: the calibration ({cal}) or the "
                        "intrinsics ({cams}) do not fit these images"),
    ("weak intersection angle", "the rays are nearly parallel: measure the points in images further apart "
                                "or lower --min-angle"),
)


class NothingMeasuredError(ValueError):
    """A DG run that georeferenced no usable point (exit 1; nothing is written)."""


def refuse_if_nothing_measured(result, project_dir: str | Path) -> None:
    """Raise :class:`NothingMeasuredError` (or :class:`InputError` for a project without measurements) when
    no point of ``result`` (a :class:`mmsba.georef.run.DGResult`) is georeferenced and unflagged."""
    s, pts = result.summary, result.points
    obs_file = Path(project_dir) / result.project.meta.get("files", {}).get("observations", "observations.csv")
    if not len(pts.point_ids):
        raise InputError(obs_file, "no measurements of the project's images: nothing to georeference")
    good = np.isfinite(pts.xyz).all(1) & np.array([not f for f in pts.flag], bool)
    if good.any():
        return
    cal, cams = s["calibration"], s["cameras"]
    if cams == "project cameras.json":
        cams = (f"{Path(project_dir) / result.project.meta.get('files', {}).get('cameras', 'cameras.json')}, the "
                "project's own; a field adjustment's cameras.json goes in with --cameras")
    lines = []
    for prefix, hint in _HINTS:
        hit = [f for f in pts.flag if prefix in f]
        if not hit:
            continue
        line = f"{len(hit)} × {prefix.rstrip(': ')} (e.g. '{hit[0]}')"
        if prefix == "rays meet badly":
            ratio = np.sqrt(np.nanmedian(pts.chi2[[i for i, f in enumerate(pts.flag) if prefix in f]]
                                         / np.maximum(pts.dof[[i for i, f in enumerate(pts.flag) if prefix in f]],
                                                      1)))
            line += f"; the residuals are a median {ratio:.0f} times their stated sigmas"
        lines.append(f"{line}: {hint.format(cal=cal, cams=cams, obs=obs_file)}")
    n = len(pts.point_ids)
    raise NothingMeasuredError(f"no usable point: all {n} of {n} points are flagged — " + "; ".join(lines)
                          + ". Nothing written.")
