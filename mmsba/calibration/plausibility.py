"""Is a lever-arm/boresight calibration believable? Judged from the adjustment itself, not by caps.

Per camera, the two-step's per-image body_from_cam estimates must scatter about their mean as their
covariances say: ``T = r^T C^-1 r ~ chi2(6 (n - 1))`` (:func:`mmsba.calibration.two_step.spread_test`).
Its ratio ``sqrt(T / dof)`` tells how many times their sigmas the images disagree. A calibration that
fails the test at ``alpha`` gets a warning (its sigmas are already scaled up by the variance factor);
one whose ratio exceeds ``max_ratio`` (default 10: spreads ten times what the sigmas allow) is refused,
naming the camera, because no scaling makes such a mean meaningful: the EOPs are not of these images
(identical or copied poses), the angle columns are swapped or in another convention, or the trajectory
is of another time. A lever arm of 3 m is not refused for its size (vans carry cameras metres from the
IMU); it is refused when the images do not agree on it.

The one-step rig adjustment gets the same test through its a-posteriori sigma0.
"""

from __future__ import annotations

import numpy as np

DEFAULT_MAX_RATIO = 10.0
_AXES = ("lever arm x", "lever arm y", "lever arm z", "rotation x", "rotation y", "rotation z")


class ImplausibleCalibrationError(ValueError):
    """The per-image estimates disagree far beyond their sigmas (exit 1; nothing is written)."""


def spread_verdicts(results: dict, max_ratio: float = DEFAULT_MAX_RATIO, eop_file: str = "eop.csv") -> list[str]:
    """Raise :class:`ImplausibleCalibrationError` naming every camera whose spread ratio exceeds ``max_ratio``;
    return warnings (one line per camera) for those that fail the chi-square test but stay below it."""
    refused, warnings = [], []
    for cid, r in results.items():
        t = r.spread
        if not t:
            continue
        worst = int(np.argmax(t["axis_ratio"]))
        what = (f"{cid}: the {r.n_images} per-image estimates disagree {t['ratio']:.3g} times more than their "
                f"sigmas say (chi-square {t['T']:.4g} on {t['dof']} dof, p = {t['p_value']:.2g}; worst "
                f"{_AXES[worst]}, {t['axis_ratio'][worst]:.3g}×); per-image STD lever arm "
                + "/".join(f"{v:.3f}" for v in r.spread_lever_m) + " m, boresight "
                + "/".join(f"{v:.3f}" for v in np.degrees(r.spread_opk_rad)) + " deg")
        if t["ratio"] > max_ratio:
            refused.append(what)
        elif not t["passed"]:
            warnings.append(what)
    if refused:
        raise ImplausibleCalibrationError(
            f"implausible calibration, nothing written: {'; '.join(refused)}. The images do not agree on one "
            f"lever arm and boresight: are the EOPs ({eop_file}) of these images (identical or copied poses?), "
            f"in omega-phi-kappa degrees of docs/conventions.md (columns swapped?), and the trajectory of "
            f"the same time? (--max-spread-ratio sets the limit, now {max_ratio:g})")
    return warnings


def sigma0_verdict(sigma0: float, dof: int, max_ratio: float = DEFAULT_MAX_RATIO, cameras_file: str = "cameras.json",
                   eop_file: str = "eop.csv") -> None:
    """Refuse a one-step rig adjustment whose residuals are ``sigma0`` > ``max_ratio`` times their sigmas."""
    if not np.isfinite(sigma0) or sigma0 > max_ratio:
        raise ImplausibleCalibrationError(
            f"implausible one-step calibration, nothing written: the rig adjustment's residuals are "
            f"{sigma0:.3g} times their sigmas (sigma0 on {dof} dof; limit {max_ratio:g}). The start values "
            f"do not fit the images: check the intrinsics ({cameras_file}), the EOPs the two-step started "
            f"from ({eop_file}) and the trajectory")
