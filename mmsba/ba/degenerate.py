"""Degenerate field adjustments, refused before (or instead of) Ceres with what is degenerate named.

- No image can be oriented (too few control points per image, intrinsics that cannot be right, no
  measurements): the resection failures are counted by reason.
- Start poses (the project's eop.csv) that put an image's control points far from their measurements
  (identical or copied poses): the image's resection is used instead, and the replacements counted.
- Nothing left to adjust once single-ray points and images with fewer than three measurements are
  left out: the measurements are counted by why they were left out.
- A camera of the project without an adjusted image: its intrinsics would be missing from cameras.json.
- Normal equations that are singular or numerically so (rank, condition number): the parameters of
  the weakest direction are named (a point seen from one position, a pose without control, ...).

Messages name the project's files through ``FieldData.meta["files"]`` when the project layer set it.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from mmsba.adjust.degenerate import MIN_RCOND, DegenerateAdjustmentError, check_blocks, conditioned_inverse
from mmsba.ba.problem import ROLE_CONTROL, FieldData
from mmsba.geometry.rigid import Rigid3


def _file(data: FieldData, key: str, default: str) -> str:
    return str(data.meta.get("files", {}).get(key, default))


def _name(data: FieldData, image_id: int) -> str:
    im = data.image_map().get(image_id)
    return (im.name or str(image_id)) if im else str(image_id)


def _reasons(failed: dict[int, str], n: int = 3) -> str:
    kinds = Counter(_kind(r) for r in failed.values())
    return ", ".join(f"{c} × '{k}'" for k, c in kinds.most_common(n))


def _kind(reason: str) -> str:
    """A failure reason without its counts ("1 control points (< 4)" and "2 control points (< 4)" alike)."""
    import re

    return re.sub(r"(ratio|RMS\)?|puts its control points) \d+(\.\d+)?", r"\1 N", re.sub(r"^\d+", "N", reason))


def require_oriented_images(data: FieldData, poses: dict[int, Rigid3], failed: dict[int, str]) -> None:
    """Refuse a field adjustment in which no image has a start pose."""
    if poses:
        return
    obs_file = _file(data, "observations", "observations.csv")
    if not len(data.observations):
        raise DegenerateAdjustmentError(f"{obs_file}: no measurements: nothing to adjust")
    n_ctrl = len({int(p) for p in data.observations.point_id} & {p.point_id for p in data.points
                                                                  if p.role == ROLE_CONTROL})
    raise DegenerateAdjustmentError(
        f"no image could be oriented: the resection on control points failed for all {len(data.images)} images "
        f"({_reasons(failed)}); {n_ctrl} control point(s) of {_file(data, 'control_points', 'control_points.csv')} "
        f"are measured in {obs_file}. A resection needs 4 well-spread control points per image and intrinsics "
        f"({_file(data, 'cameras', 'cameras.json')}) that project them where they are measured")


def require_measured_control(data: FieldData) -> None:
    """Refuse a field adjustment whose datum is the control points when none is measured."""
    measured = {int(p) for p in data.observations.point_id}
    if any(p.role == ROLE_CONTROL and p.point_id in measured for p in data.points):
        return
    n = sum(p.role == ROLE_CONTROL for p in data.points)
    raise DegenerateAdjustmentError(
        f"{_file(data, 'control_points', 'control_points.csv')}: {n} control point(s) (role 'control'), none of them "
        f"measured in {_file(data, 'observations', 'observations.csv')}: the adjustment's datum (and the resection "
        "of start values) needs measured control points")


def require_distinct_images(data: FieldData, min_measurements: int = 3) -> None:
    """Refuse images whose measurements are identical to another image's (same points at the same pixels,
    to the last digit): copies, not observations; they would pass for independent data and shrink sigma0."""
    obs = data.observations
    order = np.lexsort((obs.xy[:, 1], obs.xy[:, 0], obs.point_id, obs.image_id))
    groups: dict[bytes, list[int]] = {}
    ids = obs.image_id[order]
    cuts = np.flatnonzero(np.diff(ids)) + 1
    for rows in np.split(order, cuts):
        if len(rows) < min_measurements:
            continue
        key = np.column_stack([obs.point_id[rows].astype(float), obs.xy[rows]]).tobytes()
        groups.setdefault(key, []).append(int(obs.image_id[rows[0]]))
    dup = [g for g in groups.values() if len(g) > 1]
    if dup:
        n = sum(len(g) for g in dup)
        g = dup[0]
        raise DegenerateAdjustmentError(
            f"{_file(data, 'observations', 'observations.csv')}: {n} images have measurements identical to another "
            f"image's (same points at the same pixels), e.g. {', '.join(_name(data, i) for i in g[:3])}"
            f"{' …' if len(g) > 3 else ''} ({len(groups)} distinct sets): copied rows are not independent "
            "observations")


def control_rms_px(data: FieldData, image_id: int, cam_from_world: Rigid3) -> float | None:
    """RMS (px) of the image's control-point measurements reprojected with ``cam_from_world``; None without."""
    obs, pmap = data.observations, data.point_map()
    sel = [k for k in np.flatnonzero(obs.image_id == image_id)
           if int(obs.point_id[k]) in pmap and pmap[int(obs.point_id[k])].role == ROLE_CONTROL]
    if not sel:
        return None
    cam = data.cameras[data.image_map()[image_id].camera_id]
    X = np.array([pmap[int(obs.point_id[k])].xyz for k in sel])
    Xc = (cam_from_world.R @ X.T).T + cam_from_world.t
    if np.any(Xc[:, 2] <= 0):
        return float("inf")
    uv = np.asarray(cam.img_from_cam(Xc), float)
    return float(np.sqrt(np.mean(np.sum((uv - obs.xy[sel]) ** 2, axis=1))))


def screen_start_poses(data: FieldData, start: dict[int, Rigid3], resected: dict[int, Rigid3],
                       failed: dict[int, str], max_error_px: float) -> tuple[dict[int, Rigid3], dict[str, float]]:
    """Start poses for the adjustment: the given ``start`` poses where they reproject the image's control
    points within ``max_error_px`` (RMS), else the image's resection (``resected``) if it has one, else the
    image fails (its reason added to ``failed``). Returns the poses and {image name: RMS px} of the start
    poses not used."""
    poses = dict(resected)
    rejected: dict[str, float] = {}
    for iid, T in start.items():
        err = control_rms_px(data, iid, T)
        if err is None or err <= max_error_px:
            poses[iid] = T
            failed.pop(iid, None)
            continue
        rejected[_name(data, iid)] = err
        if iid not in resected:
            failed[iid] = (f"start pose ({_file(data, 'eop', 'eop.csv')}) puts its control points {err:.0f} px "
                           f"(RMS) from their measurements and the resection failed ({failed.get(iid, 'no reason')})")
    return poses, rejected


def require_something_to_adjust(data: FieldData, n_used: int, left_out: dict[str, int]) -> None:
    """Refuse when no measurement is left for the adjustment; ``left_out`` counts why by category."""
    if n_used:
        return
    why = ", ".join(f"{n} {k}" for k, n in left_out.items() if n) or "none at all"
    raise DegenerateAdjustmentError(
        f"nothing to adjust: none of the {len(data.observations)} measurements of "
        f"{_file(data, 'observations', 'observations.csv')} can enter ({why}). A tie point must be measured "
        "in two oriented images, an image needs three measurements, and check points never enter")


def require_two_images(data: FieldData, image_ids: list[int]) -> None:
    if len(image_ids) < 2:
        raise DegenerateAdjustmentError(
            f"{_file(data, 'observations', 'observations.csv')}: only {len(image_ids)} image "
            f"({', '.join(_name(data, i) for i in image_ids)}) has measurements to adjust: a bundle adjustment "
            "needs two or more oriented images (a single image is a resection)")


def cameras_without_images(data: FieldData, adjusted: set[int], failed: dict[int, str]) -> dict[int, str]:
    """Cameras that have images in the project but none adjusted, with the reasons of their images."""
    out = {}
    for cid in sorted({im.camera_id for im in data.images}):
        imgs = [im.image_id for im in data.images if im.camera_id == cid]
        if any(i in adjusted for i in imgs):
            continue
        fails = {i: failed[i] for i in imgs if i in failed}
        out[cid] = f"{len(imgs)} images, none adjusted" + (f" (resection: {_reasons(fails, 2)})" if fails else "")
    return out


__all__ = [
    "MIN_RCOND",
    "DegenerateAdjustmentError",
    "cameras_without_images",
    "check_blocks",
    "conditioned_inverse",
    "control_rms_px",
    "require_distinct_images",
    "require_measured_control",
    "require_oriented_images",
    "require_something_to_adjust",
    "require_two_images",
    "screen_start_poses",
]
