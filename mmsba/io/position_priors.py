"""`position_priors.csv`: a measured position of each image's projection centre (e.g. a phone's EXIF GPS),
``image_id,E,N,U,sigma_E,sigma_N,sigma_U`` (mapping frame, m), used by `mmsba block-ba` on a project without
a trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.io.csvtable import read_csv, write_csv

COLUMNS = ["image_id", "E", "N", "U", "sigma_E", "sigma_N", "sigma_U"]


@dataclass
class PositionPriors:
    """Per-image projection-centre priors: ids, xyz (N, 3) and per-axis sigmas (N, 3), mapping frame m."""

    image_ids: list[str]
    xyz: np.ndarray
    sigma: np.ndarray
    lines: list[int] | None = None

    def __len__(self) -> int:
        return len(self.image_ids)


def read_position_priors(path: str | Path) -> PositionPriors:
    t = read_csv(path, COLUMNS, min_rows=1)
    return PositionPriors(t.ids("image_id"), t.numbers(["E", "N", "U"]),
                          t.numbers(["sigma_E", "sigma_N", "sigma_U"], positive=True), t.lines)


def write_position_priors(path: str | Path, p: PositionPriors) -> None:
    write_csv(path, {"image_id": p.image_ids, "E": p.xyz[:, 0], "N": p.xyz[:, 1], "U": p.xyz[:, 2],
                     "sigma_E": p.sigma[:, 0], "sigma_N": p.sigma[:, 1], "sigma_U": p.sigma[:, 2]})
