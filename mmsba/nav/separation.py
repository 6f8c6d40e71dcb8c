"""Forward/backward separation of a smoothed run: the quality check POS users read first.

Inertial Explorer and POSPac show the difference of the forward and the backward solutions against their
combined sigma; where they disagree beyond it, the data or the model are wrong there (a bad fix, a wrong
lever arm, an outage the filter's noise does not cover). The RTS smoother runs no backward filter, but
the same test follows from its output. With x_f, P_f the forward (filtered) estimate, x_b, P_b the
backward one (the information after the epoch) and x_s, P_s their fusion (the smoothed estimate),

    x_s − x_f = P_f (P_f + P_b)⁻¹ (x_b − x_f),      P_f − P_s = P_f (P_f + P_b)⁻¹ P_f,

so the forward − smoothed difference d = x_f − x_s has covariance P_f − P_s when the model is right, and
dᵀ (P_f − P_s)⁻¹ d = (x_f − x_b)ᵀ (P_f + P_b)⁻¹ (x_f − x_b): the same normalised separation, exactly for
the full state. Here it is taken on the position marginal (ECEF → local ENU at the smoothed position):
per epoch d (m, E/N/U), its sigma sqrt(diag(P_f − P_s)) and the 3-dof NIS, with (1 mm)² added to the
covariance's diagonal so that sub-millimetre differences where both solutions agree (under GNSS, and at the
record's end where P_f = P_s) carry no weight (under RTK, where the difference's sigma is itself about
1 mm, this costs the test power). With shared errors (control points of pose or image updates) the forward
solution only considers them while the smoother estimates them, so P_f − P_s is approximate there: the
summary counts the epochs where it was indefinite beyond rounding (``indefinite_epochs``). An honest
filter gives a NIS of mean ≈ 3 and
``alpha`` of epochs above the χ²(1 − alpha, 3) gate (neighbouring epochs are strongly correlated, so
flags come in intervals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.frames import ecef_from_enu_rotation
from mmsba.nav.smoother import NavSolution
from mmsba.stats import chi2_quantile

#: added to the separation covariance's diagonal (m²): sub-millimetre differences carry no weight
FLOOR_M2 = 1e-6


@dataclass
class Separation:
    """Per epoch ``t`` (N,) s: forward − smoothed position ``d_enu`` (N, 3) m, its sigma ``sigma_enu``
    (N, 3) m (of the difference: sqrt(diag(P_f − P_s)), floor included), the 3-dof ``nis`` (N,), the gate's
    false-alarm rate ``alpha``."""

    t: np.ndarray
    d_enu: np.ndarray
    sigma_enu: np.ndarray
    nis: np.ndarray
    alpha: float = 0.001
    #: epochs whose P_f − P_s had an eigenvalue below −1e-3 of its largest (clipped to 0)
    indefinite: int = 0

    @property
    def gate(self) -> float:
        return chi2_quantile(1 - self.alpha, 3)

    def flagged_intervals(self, gap_s: float | None = None) -> list[list[float]]:
        """Intervals [t0, t1] (s) of epochs whose NIS exceeds the gate (epochs within ``gap_s`` merged;
        default 2.5 median epoch spacings, at least 1 s)."""
        from mmsba.nav.pipeline import intervals

        if gap_s is None:
            gap_s = max(1.0, 2.5 * float(np.median(np.diff(self.t)))) if len(self.t) > 1 else 1.0
        return intervals(self.t[self.nis > self.gate], gap_s)

    def summary(self) -> dict:
        """The figures for the nav summary's ``qc``: horizontal separation max / RMS (m), the largest
        normalised value per axis, NIS mean and the share above the gate, the flagged intervals."""
        h = np.hypot(self.d_enu[:, 0], self.d_enu[:, 1])
        z = np.abs(self.d_enu / self.sigma_enu)
        k = int(np.argmax(h)) if len(h) else 0
        return {"method": "forward − smoothed against sqrt(P_f − P_s) (= forward/backward separation)",
                "horizontal_max_m": float(h.max()) if len(h) else 0.0,
                "horizontal_max_time": float(self.t[k]) if len(h) else None,
                "horizontal_rms_m": float(np.sqrt(np.mean(h**2))) if len(h) else 0.0,
                "vertical_max_m": float(np.abs(self.d_enu[:, 2]).max()) if len(h) else 0.0,
                "normalised_max_enu": z.max(axis=0).tolist() if len(h) else [0.0] * 3,
                "nis_mean": float(np.mean(self.nis)) if len(h) else 0.0,
                "gate_alpha": self.alpha, "gate_chi2_3dof": self.gate,
                "above_gate_fraction": float(np.mean(self.nis > self.gate)) if len(h) else 0.0,
                "indefinite_epochs": self.indefinite, "flagged": self.flagged_intervals()}


def forward_backward_separation(forward: NavSolution, smoothed: NavSolution, alpha: float = 0.001) -> Separation:
    """:class:`Separation` of two solutions at the same epochs (module docstring)."""
    if len(forward.t) != len(smoothed.t) or not np.allclose(forward.t, smoothed.t, rtol=0, atol=1e-6):
        raise ValueError("forward and smoothed solutions must be at the same epochs")
    lat, lon, _ = smoothed.geodetic()
    R = ecef_from_enu_rotation(lat, lon)  # ecef_from_enu (N, 3, 3)
    Rt = np.swapaxes(R, 1, 2)
    d = np.einsum("kij,kj->ki", Rt, forward.r - smoothed.r)
    C = Rt @ (forward.cov_r - smoothed.cov_r) @ R
    C = 0.5 * (C + np.swapaxes(C, 1, 2))
    w, V = np.linalg.eigh(C)
    indefinite = int(np.sum(w[:, 0] < -1e-3 * np.maximum(w[:, -1], 1e-12)))
    w = np.maximum(w, 0.0)  # P_f − P_s is PSD in exact arithmetic (without shared errors); clip
    C = (V * w[:, None, :]) @ np.swapaxes(V, 1, 2) + FLOOR_M2 * np.eye(3)
    nis = np.einsum("ki,ki->k", d, np.linalg.solve(C, d[:, :, None])[:, :, 0])
    return Separation(np.asarray(smoothed.t, float), d, np.sqrt(np.diagonal(C, axis1=1, axis2=2)), nis, alpha,
                      indefinite)


def separation_plot(sep: Separation, outages: list[list[float]], path) -> None:
    """PNG: E, N, U separation with its ±3σ band and the NIS against its gate over time, the GNSS outages
    shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = float(sep.t[0]) if len(sep.t) else 0.0
    tt = sep.t - t0
    fig, axes = plt.subplots(4, 1, figsize=(9, 8), sharex=True)
    for i, (ax, name) in enumerate(zip(axes[:3], "ENU", strict=True)):
        ax.fill_between(tt, -3 * sep.sigma_enu[:, i], 3 * sep.sigma_enu[:, i], color="#cde", label="±3σ")
        ax.plot(tt, sep.d_enu[:, i], lw=0.8, color="#124", label="forward − smoothed")
        ax.set_ylabel(f"{name} (m)")
    axes[3].semilogy(tt, np.maximum(sep.nis, 1e-6), lw=0.6, color="#124")
    axes[3].axhline(sep.gate, color="#a30", ls="--", label=f"χ² gate (α = {sep.alpha:g})")
    axes[3].set_ylabel("NIS (3 dof)")
    axes[3].set_xlabel(f"time since {t0:.1f} s")
    for ax in axes:
        for a, b in outages:
            ax.axvspan(a - t0, b - t0, color="0.85", zorder=0)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[3].legend(fontsize=8, loc="upper left")
    axes[0].set_title("Forward/backward separation (grey: GNSS outages)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
