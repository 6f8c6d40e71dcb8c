"""Variance-component estimation for a block of photos: the stated sigmas of each group of observations
are rescaled by that group's σ0 (redundancy-weighted, Förstner's iteration) and the block re-adjusted,
until every group's σ0 is within ``tol`` of 1.

Groups (as `BlockResult.counts["variance_components"]`): the tie image measurements; the ground-control
clicks (control and check points' image measurements together: they are one kind of measurement, and a
lone check point's own redundancy is too small to estimate its sigma); the control survey; the position
priors (GPS). A group with less redundancy than ``min_redundancy`` keeps its sigma.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mmsba.block.adjust import BlockOptions, BlockResult, block_adjust
from mmsba.io.cameras import CameraModel
from mmsba.io.project import Project

CLICKS = ("control image measurements", "check image measurements")


def group_factors(vc: dict, min_redundancy: float = 5.0) -> dict[str, float]:
    """σ0 per rescalable group from one adjustment's variance components (control and check clicks pooled)."""
    out = {}
    for name in ("tie image measurements", "control survey", "position priors"):
        v = vc.get(name)
        if v and v["redundancy"] >= min_redundancy:
            out[name] = v["sigma0"]
    clicks = [vc[n] for n in CLICKS if n in vc]
    r = sum(v["redundancy"] for v in clicks)
    if r >= min_redundancy:
        out["ground control clicks"] = float(np.sqrt(sum(v["sigma0"] ** 2 * v["redundancy"] for v in clicks) / r))
    return out


def rescaled(project: Project, factors: dict[str, float]) -> Project:
    """The project with each group's sigmas multiplied by its factor (empty sigma_px cells made explicit)."""
    obs = project.observations
    sig = np.where(np.isfinite(obs.sigma_px), obs.sigma_px, project.observation_sigma_px).astype(float)
    role = dict(zip(project.control_points.ids, project.control_points.role, strict=True))
    is_gcp = np.array([p in role for p in obs.point_ids], dtype=bool)
    sig = sig * np.where(is_gcp, factors.get("ground control clicks", 1.0), factors.get("tie image measurements", 1.0))
    cp = project.control_points
    ctrl = np.array([r == "control" for r in cp.role], dtype=bool)[:, None]
    cp_sigma = np.where(ctrl, cp.sigma * factors.get("control survey", 1.0), cp.sigma)
    pp = project.position_priors
    if pp is not None:
        pp = replace(pp, sigma=pp.sigma * factors.get("position priors", 1.0))
    return replace(project, observations=replace(obs, sigma_px=sig), control_points=replace(cp, sigma=cp_sigma),
                   position_priors=pp)


def adjust_with_variance_components(project: Project, cameras: dict[str, CameraModel],
                                    opts: BlockOptions | None = None, max_iterations: int = 8, tol: float = 0.03,
                                    progress=None) -> tuple[BlockResult, Project, list[dict]]:
    """Adjust a photo block (no trajectory), re-weighting its groups until their σ0 are within ``tol`` of 1.
    Returns the last result, the re-weighted project and per iteration the factors applied so far
    (cumulative: the estimated sigma = stated × factor)."""
    if project.trajectory is not None or project.trajectory_cov is not None:
        raise ValueError("variance components: implemented for a block of photos (a trajectory prior's "
                         "error chain is not rescaled)")
    say = progress or (lambda m: None)
    total: dict[str, float] = {}
    history = []
    p = project
    for it in range(1, max_iterations + 1):
        res = block_adjust(p, None, cameras, opts)
        f = group_factors(res.counts.get("variance_components", {}))
        history.append({"iteration": it, "sigma0": res.sigma0, "group_sigma0": f, "factors": dict(total)})
        say(f"variance components, iteration {it}: " + ", ".join(f"{k} {v:.2f}" for k, v in f.items()))
        if all(abs(v - 1) <= tol for v in f.values()):
            res.counts["variance_component_factors"] = dict(total)
            res.counts["variance_component_iterations"] = it
            return res, p, history
        for k, v in f.items():
            total[k] = total.get(k, 1.0) * v
        p = rescaled(p, f)
    res.counts["variance_component_factors"] = dict(total)
    res.counts["variance_component_iterations"] = max_iterations
    res.counts["variance_components_converged"] = False
    return res, p, history
