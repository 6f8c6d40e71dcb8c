"""Images (`images.csv`: ``image_id,camera_id,time``; time in GPS seconds) and image measurements
(`observations.csv`: ``image_id,point_id,x,y[,sigma_px]``; pixels, COLMAP origin)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.io.csvtable import read_csv, write_csv
from mmsba.io.errors import InputError


@dataclass
class Images:
    """Exposures: image id, camera id and exposure time (GPS s)."""

    ids: list[str]
    camera_ids: list[str]
    time: np.ndarray
    lines: list[int] | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.ids)}


@dataclass
class Observations:
    """Image measurements: (N,) image and point ids, xy (N, 2) px and sigma_px (N,) (NaN = default)."""

    image_ids: list[str]
    point_ids: list[str]
    xy: np.ndarray
    sigma_px: np.ndarray
    lines: list[int] | None = None

    def __len__(self) -> int:
        return len(self.image_ids)

    def subset(self, mask) -> Observations:
        idx = np.flatnonzero(mask)
        return Observations([self.image_ids[i] for i in idx], [self.point_ids[i] for i in idx],
                            self.xy[idx], self.sigma_px[idx],
                            None if self.lines is None else [self.lines[i] for i in idx])


def read_images(path: str | Path) -> Images:
    t = read_csv(path, ["image_id", "camera_id", "time"], min_rows=1)
    images = Images(t.ids("image_id"), t.text("camera_id"), t.number("time", default=np.nan), t.lines)
    seen: dict[tuple[str, float], int] = {}
    for key, line in zip(zip(images.camera_ids, images.time.tolist(), strict=True), t.lines, strict=True):
        if np.isnan(key[1]):  # unknown (e.g. still photos of a calibration board): nothing to compare
            continue
        if key in seen:  # one camera cannot expose twice at one instant: an image listed under two ids
            raise InputError(t.path, f"camera '{key[0]}' has a second image at time {key[1]!r} (first on line "
                             f"{seen[key]})", line, "time")
        seen[key] = line
    return images


def write_images(path: str | Path, images: Images) -> None:
    write_csv(path, {"image_id": images.ids, "camera_id": images.camera_ids, "time": images.time})


def read_observations(path: str | Path) -> Observations:
    t = read_csv(path, ["image_id", "point_id", "x", "y"], ["sigma_px"], min_rows=1)
    image_ids, point_ids = t.text("image_id"), t.text("point_id")
    seen: dict[tuple[str, str], int] = {}
    for key, line in zip(zip(image_ids, point_ids, strict=True), t.lines, strict=True):
        if key in seen:
            raise InputError(t.path, f"point '{key[1]}' measured twice in image '{key[0]}' "
                             f"(first on line {seen[key]})", line, "point_id")
        seen[key] = line
    sigma = t.number("sigma_px", positive=True, default=np.nan) if t.has("sigma_px") else np.full(len(t), np.nan)
    return Observations(image_ids, point_ids, t.numbers(["x", "y"]), sigma, t.lines)


def write_observations(path: str | Path, obs: Observations) -> None:
    cols = {"image_id": obs.image_ids, "point_id": obs.point_ids, "x": obs.xy[:, 0], "y": obs.xy[:, 1]}
    if np.isfinite(obs.sigma_px).any():
        cols["sigma_px"] = obs.sigma_px
    write_csv(path, cols)
