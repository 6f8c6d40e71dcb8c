"""The joint covariance of all EOPs of an adjustment (``eop_cov.npz``, beside ``eop.csv``), in the exact
factor form

    Cov = D + G M Gᵀ     (6N × 6N over the images in ``image_id`` order, each X, Y, Z (m), omega, phi,
                          kappa (rad): SI, unlike eop.csv's degrees)

with D (N, 6, 6) per-image blocks, G (6N, m) sparse (CSR) and M (m, m) symmetric (its upper
triangle stored). A field adjustment that eliminates its poses writes D = its per-pose Schur part and
M = the covariance of the points and intrinsics it kept, so the file stays small (an image's row of G
touches only its points and camera): see :mod:`mmsba.ba.eop_joint`. Block (i, i) is image i's 6×6
covariance (eop.csv's columns); blocks (i, j) are the correlations between images through shared
points and intrinsics. Format: docs/formats.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from mmsba.io.atomic import atomic_open
from mmsba.io.errors import InputError, load_npz

FORMAT = "mmsba-eop-cov/1"
UNITS = "X, Y, Z m; omega, phi, kappa rad (world_from_photo, docs/conventions.md); Cov = D + G M G^T"
#: relative tolerance for the sidecar's per-image blocks against eop.csv's covariances
MATCH_RTOL = 1e-6


def sidecar_path(eop_path: str | Path) -> Path:
    """``…/eop.csv`` → ``…/eop_cov.npz``."""
    p = Path(eop_path)
    return p.with_name(p.stem + "_cov.npz")


@dataclass
class EOPJointCovariance:
    """``image_ids`` (N,), ``D`` (N, 6, 6), ``G`` (6N, m) CSR, ``M`` (m, m); ``sigma0`` of the adjustment
    (already applied: the covariance is scaled by σ0²), ``source`` the file it came from."""

    image_ids: list[str]
    D: np.ndarray
    G: sp.csr_matrix
    M: np.ndarray
    sigma0: float = 1.0
    source: str = ""

    def __len__(self) -> int:
        return len(self.image_ids)

    def index(self) -> dict[str, int]:
        return {p: i for i, p in enumerate(self.image_ids)}

    def block(self, a, b=None) -> np.ndarray:
        """Cov(EOPs of images ``a``, EOPs of images ``b``) (6|a|, 6|b|), ``a``/``b`` indices into
        ``image_ids`` (b default: a)."""
        a = np.asarray(a, int)
        b = a if b is None else np.asarray(b, int)
        ra = (6 * a[:, None] + np.arange(6)).ravel()
        rb = (6 * b[:, None] + np.arange(6)).ravel()
        Ga, Gb = self.G[ra], self.G[rb]
        out = np.array((Gb @ np.asarray(Ga @ self.M).T).T)
        common = np.flatnonzero(a[:, None] == b[None, :])
        for flat in common:
            i, j = divmod(int(flat), len(b))
            out[6 * i:6 * i + 6, 6 * j:6 * j + 6] += self.D[a[i]]
        return out

    def marginals(self) -> np.ndarray:
        """Per-image 6×6 covariances (N, 6, 6): the diagonal blocks."""
        out = self.D.copy()
        G = self.G.tocsr()
        GM = np.asarray(G @ self.M)  # dense (6N, m)
        for i in range(len(self)):
            r = slice(6 * i, 6 * i + 6)
            out[i] += np.asarray(G[r] @ GM[r].T)
        return 0.5 * (out + np.swapaxes(out, 1, 2))

    def subset(self, ids: list[str]) -> EOPJointCovariance:
        """The images ``ids`` (all in the file), in that order."""
        idx = self.index()
        k = np.array([idx[i] for i in ids], int)
        rows = (6 * k[:, None] + np.arange(6)).ravel()
        return EOPJointCovariance(list(ids), self.D[k], self.G[rows].tocsr(), self.M, self.sigma0, self.source)


def write_eop_cov(path: str | Path, joint: EOPJointCovariance) -> None:
    """Write the factor form as an ``.npz`` (atomic; see docs/formats.md)."""
    G = joint.G.tocsr()
    with atomic_open(path, "wb") as f:
        np.savez(f, format=np.array(FORMAT), units=np.array(UNITS), image_id=np.array(joint.image_ids),
                 D=joint.D, G_data=G.data, G_indices=G.indices.astype(np.int32), G_indptr=G.indptr.astype(np.int64),
                 G_shape=np.array(G.shape, np.int64), M_upper=joint.M[np.triu_indices(len(joint.M))],
                 sigma0=np.array(float(joint.sigma0)))


def read_eop_cov(path: str | Path) -> EOPJointCovariance:
    """Read and validate ``eop_cov.npz``: names the file and the array at fault."""
    path = Path(path)
    z = load_npz(path, ("image_id", "D", "G_data", "G_indices", "G_indptr", "G_shape", "M_upper"), FORMAT)
    ids = [str(s) for s in z["image_id"]]
    D, upper = np.asarray(z["D"], float), np.asarray(z["M_upper"], float)
    data, indices, indptr = np.asarray(z["G_data"], float), z["G_indices"], z["G_indptr"]
    shape = tuple(int(s) for s in z["G_shape"])
    sigma0 = float(z["sigma0"]) if "sigma0" in z else 1.0
    n = len(ids)
    if len(set(ids)) != n:
        dup = next(i for i in ids if ids.count(i) > 1)
        raise InputError(path, f"duplicate image id '{dup}'", column="image_id")
    if D.shape != (n, 6, 6):
        raise InputError(path, f"D must be ({n}, 6, 6), got {D.shape}", column="D")
    m = int(round((np.sqrt(8 * upper.size + 1) - 1) / 2)) if upper.ndim == 1 else -1
    if m < 0 or m * (m + 1) // 2 != upper.size:
        raise InputError(path, f"M_upper must hold a triangle m (m + 1) / 2 long, got {upper.shape}",
                         column="M_upper")
    M = np.zeros((m, m))
    M[np.triu_indices(m)] = upper
    M = M + np.triu(M, 1).T
    if len(shape) != 2 or shape != (6 * n, m):
        raise InputError(path, f"G_shape must be ({6 * n}, {m}), got {shape}", column="G_shape")
    try:
        G = sp.csr_matrix((data, np.asarray(indices, np.int64), np.asarray(indptr, np.int64)), shape=shape)
        G.check_format(full_check=True)
    except (ValueError, TypeError) as e:
        raise InputError(path, f"G is not a valid CSR matrix ({e})", column="G_indices") from None
    for k, a in (("D", D), ("M_upper", M), ("G_data", data)):
        if not np.isfinite(a).all():
            raise InputError(path, "non-finite values", column=k)
    if m and np.linalg.eigvalsh(M)[0] < -1e-9 * np.abs(M).max():
        raise InputError(path, "M is not positive semidefinite", column="M_upper")
    ev = np.linalg.eigvalsh(0.5 * (D + np.swapaxes(D, 1, 2)))
    bad = np.flatnonzero(ev[:, 0] < -1e-9 * np.maximum(ev[:, -1], 1e-300))
    if bad.size:
        raise InputError(path, f"D of image '{ids[bad[0]]}' is not positive semidefinite", column="D")
    return EOPJointCovariance(ids, D, G, M, sigma0, str(path))


def check_against_eop(joint: EOPJointCovariance, eop, eop_path: str | Path, joint_path: str | Path
                      ) -> EOPJointCovariance:
    """The sidecar restricted to (and ordered as) the images of the EOP table ``eop``; refuses a sidecar
    that lacks one of them or whose per-image covariances disagree with eop.csv's (another run's file)."""
    idx = joint.index()
    missing = [i for i in eop.image_ids if i not in idx]
    if missing:
        raise InputError(joint_path, f"{len(missing)} image(s) of {Path(eop_path).name} are not in it, e.g. "
                         f"'{missing[0]}'", column="image_id")
    sub = joint.subset(list(eop.image_ids))
    ref = eop.covariance()
    if ref is not None:
        mine = sub.marginals()
        scale = np.sqrt(np.einsum("nii->ni", ref))
        scale = np.where(scale > 0, scale, 1.0)
        diff = np.abs(mine - ref) / (scale[:, :, None] * scale[:, None, :])
        worst = np.unravel_index(int(np.argmax(diff)), diff.shape) if diff.size else None
        if worst is not None and diff[worst] > MATCH_RTOL:
            k = worst[0]
            line = f" line {eop.lines[k]}" if eop.lines else ""
            raise InputError(joint_path, f"the covariance of image '{eop.image_ids[k]}' differs from "
                             f"{Path(eop_path).name}{line}'s (by {diff[worst]:.2g} of its sigmas²): not the "
                             "same adjustment", column="D")
    return sub
