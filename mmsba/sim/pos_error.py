"""POS error model: the INS/GNSS trajectory that post-processing (filter + RTS smoother) would deliver.

Open sky: first-order Gauss–Markov errors of a few cm in position and hundredths of a degree in
attitude. In a GNSS outage: a smoothed error that is zero at both ends and grows towards the middle,
``b(t) = sin(pi (t - t0) / T)**2``-shaped, times a random amplitude per axis drawn with the peak sigma
(metres at the middle of a 10-minute outage; scaled as (T / 600 s)**1.5 for other lengths), plus a
slowly varying part. The stated sigmas are the model's own standard deviations, so they are honest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.frames import MappingFrame
from mmsba.io.trajectory import TrajectoryTable
from mmsba.sim.trajectory import SplineTrajectory


@dataclass
class PosErrorModel:
    """Sigmas in m (E, N, U) and rad (roll, pitch, heading); correlation times in s."""

    open_sigma_pos: tuple[float, float, float] = (0.02, 0.02, 0.03)
    open_sigma_att: tuple[float, float, float] = tuple(np.radians([0.005, 0.005, 0.015]))
    tau_pos: float = 30.0
    tau_att: float = 60.0
    outage_peak_pos: tuple[float, float, float] = (5.0, 5.0, 1.5)
    outage_peak_att: tuple[float, float, float] = tuple(np.radians([0.02, 0.02, 0.1]))
    outage_ref_s: float = 600.0
    outage_exponent: float = 1.5
    slow_fraction: float = 0.2  # share of the outage sigma that varies within the outage (tau = T / 4)


def gauss_markov(rng: np.random.Generator, t: np.ndarray, sigma, tau: float) -> np.ndarray:
    """Stationary first-order Gauss–Markov samples (len(t), len(sigma)) at increasing times t (s):
    x_k = phi_k x_{k-1} + sigma sqrt(1 - phi_k²) w_k with phi_k = exp(-(t_k - t_{k-1}) / tau)."""
    sigma = np.asarray(sigma, float)
    phi = np.exp(-np.diff(t) / tau)
    x = np.empty((len(t), len(sigma)))
    x[0] = rng.normal(0, sigma)
    w = rng.normal(size=(len(t) - 1, len(sigma))) * sigma * np.sqrt(1 - phi**2)[:, None]
    if len(t) > 1 and np.allclose(phi, phi[0]):
        from scipy.signal import lfilter

        x[1:] = lfilter([1.0], [1.0, -phi[0]], w, axis=0, zi=(phi[0] * x[0])[None, :])[0]
        return x
    for k in range(1, len(t)):
        x[k] = phi[k - 1] * x[k - 1] + w[k - 1]
    return x


def outage_envelope(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """sin² bump: 0 outside [t0, t1] and at its ends, 1 in the middle."""
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return np.sin(np.pi * s) ** 2


def pos_trajectory(truth: SplineTrajectory, frame: MappingFrame, rate_hz: float = 50.0,
                   outages=(), model: PosErrorModel | None = None, seed: int = 0,
                   times: np.ndarray | None = None) -> tuple[TrajectoryTable, TrajectoryTable, np.ndarray]:
    """Sample ``truth`` at ``rate_hz`` and add POS errors.

    Returns (erroneous trajectory with sigmas, true trajectory, the errors (N, 6) in E, N, U m and
    roll, pitch, heading rad). Attitude errors are added to the local-level angles.
    """
    model = model or PosErrorModel()
    rng = np.random.default_rng(seed)
    t = np.asarray(times, float) if times is not None else np.arange(truth.t_start, truth.t_end + 1e-9, 1 / rate_hz)
    if np.any(np.diff(t) <= 0):
        raise ValueError("POS sample times must increase strictly")
    err = np.hstack([gauss_markov(rng, t, model.open_sigma_pos, model.tau_pos),
                     gauss_markov(rng, t, model.open_sigma_att, model.tau_att)])
    var = np.tile(np.square(np.concatenate([model.open_sigma_pos, model.open_sigma_att])), (len(t), 1))
    peak = np.concatenate([model.outage_peak_pos, model.outage_peak_att])
    for t0, t1 in outages:
        scale = ((t1 - t0) / model.outage_ref_s) ** model.outage_exponent
        env = outage_envelope(t, t0, t1)[:, None]
        inside = (t >= t0) & (t <= t1)
        big = np.sqrt(1 - model.slow_fraction**2) * peak * scale
        slow_sigma = model.slow_fraction * peak * scale
        slow = np.zeros((len(t), 6))
        slow[inside] = gauss_markov(rng, t[inside], slow_sigma, (t1 - t0) / 4)
        err += env * (rng.normal(0, 1, 6) * big + slow)
        var += env**2 * (big**2 + slow_sigma**2)
    true_tab = sample_truth(truth, frame, t)
    enu = truth.position(t) + err[:, :3]
    geo = frame.geodetic_from_enu(enu)
    rpy = true_tab.rpy + err[:, 3:]
    sig = np.sqrt(var)
    out = TrajectoryTable(t, geo[:, 0], geo[:, 1], geo[:, 2], rpy, sig[:, :3], sig[:, 3:])
    return out, true_tab, err


def sample_truth(truth: SplineTrajectory, frame: MappingFrame, t: np.ndarray) -> TrajectoryTable:
    """Truth at times t as a trajectory table (no sigmas)."""
    enu = truth.position(t)
    geo = frame.geodetic_from_enu(enu)
    rpy = frame.rpy_from_world_rotation(geo[:, 0], geo[:, 1], truth.world_from_body(t))
    return TrajectoryTable(np.asarray(t, float), geo[:, 0], geo[:, 1], geo[:, 2], rpy)
