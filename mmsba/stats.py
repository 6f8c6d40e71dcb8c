"""Statistical quantiles used by the tests of many estimators (resection, the EKF's gates, the w-tests).

From ``scipy.special`` (the same functions scipy.stats calls; importing scipy.stats alone takes ~0.35 s of a
command's start)."""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import chdtrc, chdtri, ndtri


@functools.lru_cache(maxsize=4096)
def chi2_quantile(p: float, dof: int) -> float:
    """The chi-square ``p`` quantile with ``dof`` degrees of freedom (cached: per-exposure and per-update tests
    ask the same few again and again)."""
    return float(chdtri(dof, 1.0 - p))


def chi2_quantiles(p: float, dof: np.ndarray) -> np.ndarray:
    """The chi-square ``p`` quantile per element of ``dof``."""
    return chdtri(np.asarray(dof, dtype=float), 1.0 - p)


def chi2_sf(x: float, dof: float) -> float:
    """P(χ²_dof > x)."""
    return float(chdtrc(dof, x))


def normal_isf(q: float) -> float:
    """The standard-normal value exceeded with probability ``q``."""
    return float(-ndtri(q))
