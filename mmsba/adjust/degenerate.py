"""Normal equations the data do not determine: refused with the weakest parameters named.

Used by every adjustment's statistics step (:mod:`mmsba.adjust.stats`); the field BA's checks of its
input sit in :mod:`mmsba.ba.degenerate`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

#: smallest acceptable reciprocal condition number of the (Jacobi-scaled) normal equations
MIN_RCOND = 1e-13


class DegenerateAdjustmentError(ValueError):
    """The data do not determine the adjustment (exit 1): the message names what is degenerate."""


def conditioned_inverse(S: np.ndarray, labels: list[str] | Callable[[], list[str]], what: str) -> np.ndarray:
    """Inverse of the normal equations ``S`` (symmetric, unit weight) by Cholesky of its Jacobi-scaled form;
    refuses (:class:`DegenerateAdjustmentError`) when ``S`` is singular or its reciprocal condition number is
    below :data:`MIN_RCOND`, naming the parameters of the weakest direction. ``labels``: one per column (or a
    function returning them, called only for a message); ``what``: which system, for the message."""
    if not len(S):
        return np.zeros((0, 0))
    from scipy.linalg import LinAlgError, cho_factor
    from scipy.linalg.lapack import dpocon, dpotri

    def names() -> list[str]:
        return labels() if callable(labels) else labels

    diag = np.diag(S)
    bad = np.flatnonzero(~np.isfinite(diag) | (diag <= 0))
    if len(bad) or not np.isfinite(S).all():
        j = int(bad[0]) if len(bad) else int(np.flatnonzero(~np.isfinite(S).all(axis=0))[0])
        raise DegenerateAdjustmentError(f"{what}: {names()[j]} is not determined by any measurement (rank deficient)")
    d = np.sqrt(diag)
    Sc = S / np.outer(d, d)
    rcond, c = 0.0, None
    try:
        c = cho_factor(Sc, lower=False, check_finite=False)
        rcond = float(dpocon(c[0], np.abs(Sc).sum(axis=0).max())[0])
    except LinAlgError:
        pass
    if rcond >= MIN_RCOND:
        inv, info = dpotri(c[0], lower=0)  # from the Cholesky factor: upper triangle of Sc⁻¹
        if info == 0:
            inv = np.triu(inv) + np.triu(inv, 1).T
            return inv / np.outer(d, d)
    raise DegenerateAdjustmentError(f"{what}: {_weakest(Sc, names(), rcond)}")


def check_blocks(A: np.ndarray, labels: list[str], what: str) -> None:
    """Refuse small diagonal blocks ``A`` (n, k, k) of the normal equations (the eliminated points or poses)
    that are singular or numerically so (eigenvalue ratio below :data:`MIN_RCOND`; not scaled: a point's
    three coordinates share their unit, and a depth the rays do not fix shows as one tiny eigenvalue)."""
    if not len(A):
        return
    w = np.linalg.eigvalsh(A)
    ratio = w[:, 0] / np.maximum(w[:, -1], 1e-300)
    bad = np.flatnonzero(~(ratio >= MIN_RCOND))
    if not len(bad):
        return
    worst = bad[np.argsort(ratio[bad])[:3]]
    err = DegenerateAdjustmentError(
        f"{what}: {len(bad)} block(s) of the normal equations are singular or numerically so, e.g. "
        + ", ".join(f"{labels[i]} (eigenvalue ratio {max(ratio[i], 0):.1e})" for i in worst)
        + ": their measurements do not determine them (rays from one position or nearly parallel, identical "
        "images?)")
    err.indices = [int(i) for i in bad]  # which of the blocks (a caller may drop them and try again)
    raise err


def _weakest(Sc: np.ndarray, labels: list[str], rcond: float) -> str:
    w, V = np.linalg.eigh(Sc)
    v = V[:, 0]
    top = [j for j in np.argsort(-np.abs(v))[:4] if abs(v[j]) > 0.1]
    names = ", ".join(f"{labels[j]} ({abs(v[j]):.2f})" for j in top)
    return (f"the normal equations are {'singular' if w[0] <= 1e-14 else 'numerically singular'} (reciprocal "
            f"condition {max(rcond, 0.0):.1e} < {MIN_RCOND:g}); the weakest direction involves {names}. Typical "
            "causes: images with identical poses or observations, too few or collinear control points, a "
            "point seen from one position only")
