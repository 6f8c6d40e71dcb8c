"""Exterior orientation (`eop.csv`): ``image_id,X,Y,Z,omega,phi,kappa`` plus optional
``sigma_X,sigma_Y,sigma_Z,sigma_omega,sigma_phi,sigma_kappa`` (all six or none; 0 for an image held
fixed by a minimal datum).

X, Y, Z: camera projection centre in the mapping frame (m). omega, phi, kappa: degrees, with
``world_from_photo = Rx(omega) Ry(phi) Rz(kappa)`` (docs/conventions.md). Inside, radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3, eop_from_world_from_cam, world_from_cam_from_eop
from mmsba.io.csvtable import read_csv, write_csv
from mmsba.io.errors import InputError

COLUMNS = ["image_id", "X", "Y", "Z", "omega", "phi", "kappa"]
SIGMAS = ["sigma_X", "sigma_Y", "sigma_Z", "sigma_omega", "sigma_phi", "sigma_kappa"]


@dataclass
class EOPTable:
    """Per image: projection centre (N, 3) m, omega-phi-kappa (N, 3) rad, optional sigmas (N, 6)
    (m, m, m, rad, rad, rad)."""

    image_ids: list[str]
    center: np.ndarray
    opk: np.ndarray
    sigma: np.ndarray | None = None
    lines: list[int] | None = None

    def __len__(self) -> int:
        return len(self.image_ids)

    def world_from_cam(self, i: int) -> Rigid3:
        return world_from_cam_from_eop(self.center[i], *self.opk[i])

    def cam_from_world(self, i: int) -> Rigid3:
        return self.world_from_cam(i).inverse()

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.image_ids)}

    @staticmethod
    def from_poses(image_ids: list[str], world_from_cam: list[Rigid3], sigma=None) -> EOPTable:
        centers, opks = zip(*(eop_from_world_from_cam(p) for p in world_from_cam), strict=True)
        return EOPTable(list(image_ids), np.array(centers), np.array(opks), sigma)


def read_eop(path: str | Path) -> EOPTable:
    t = read_csv(path, COLUMNS, SIGMAS, min_rows=1)
    sigma = None
    present = [c for c in SIGMAS if t.has(c)]
    if present:
        missing = [c for c in SIGMAS if not t.has(c)]
        if missing:
            raise InputError(t.path, f"sigma columns come as a set; missing {', '.join(missing)}", 1)
        sigma = t.numbers(SIGMAS, nonnegative=True)  # 0: held fixed by the datum (free network)
        sigma[:, 3:] = np.radians(sigma[:, 3:])
    return EOPTable(t.ids("image_id"), t.numbers(["X", "Y", "Z"]),
                    np.radians(t.numbers(["omega", "phi", "kappa"])), sigma, t.lines)


def write_eop(path: str | Path, eop: EOPTable) -> None:
    deg = np.degrees(eop.opk)
    cols = {"image_id": eop.image_ids, "X": eop.center[:, 0], "Y": eop.center[:, 1], "Z": eop.center[:, 2],
            "omega": deg[:, 0], "phi": deg[:, 1], "kappa": deg[:, 2]}
    if eop.sigma is not None:
        s = np.asarray(eop.sigma, float).copy()
        s[:, 3:] = np.degrees(s[:, 3:])
        cols |= {name: s[:, k] for k, name in enumerate(SIGMAS)}
    write_csv(path, cols)
