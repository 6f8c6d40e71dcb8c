"""The report's plots (matplotlib, Agg), returned as PNG bytes: error vectors on a plan of the route,
3D error against object distance, and the distribution of 3D errors. Mapping-frame metres."""

from __future__ import annotations

import io

import numpy as np


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _nice(x: float) -> float:
    """Largest 1, 2 or 5 times a power of ten not above x."""
    p = 10.0 ** np.floor(np.log10(x))
    return float(p * (5 if x / p >= 5 else 2 if x / p >= 2 else 1))


def _figure(w: float, h: float):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(w, h))


def plan_plot(track: np.ndarray, cameras: np.ndarray, points: np.ndarray, check_xyz: np.ndarray,
              check_err: np.ndarray, check_flag: np.ndarray, title: str) -> bytes:
    """Plan (E, N) of the trajectory, camera centres, points and check-point error vectors (horizontal
    error, exaggerated by a stated factor; colour = vertical error)."""
    ext = np.vstack([track[:, :2], points[np.isfinite(points).all(1), :2]])
    w, h = np.ptp(ext[:, 0]) + 10.0, np.ptp(ext[:, 1]) + 10.0
    ratio = float(np.clip(h / w, 0.3, 0.9))  # a long street gets some margin across, equal scales kept
    fig, ax = _figure(9.5, 9.5 * ratio + 1.5)
    ax.plot(track[:, 0], track[:, 1], "-", color="0.35", lw=1.2, label="trajectory (body)")
    ax.plot(cameras[:, 0], cameras[:, 1], ".", color="orange", ms=2, label="camera centres")
    ok = np.isfinite(points).all(1)
    ax.plot(points[ok, 0], points[ok, 1], "o", mfc="none", mec="tab:blue", ms=4, lw=0.5, label="points")
    if len(check_xyz):
        herr = np.hypot(check_err[:, 0], check_err[:, 1])
        span = max(np.ptp(track[:, 0]), np.ptp(track[:, 1]), 1.0)
        scale = 0.08 * span / max(float(np.max(herr)), 1e-6)
        scale = _nice(scale)
        q = ax.quiver(check_xyz[:, 0], check_xyz[:, 1], check_err[:, 0] * scale, check_err[:, 1] * scale,
                      check_err[:, 2], cmap="coolwarm", angles="xy", scale_units="xy", scale=1, width=0.005,
                      zorder=5)
        fig.colorbar(q, ax=ax, label="height error dH (m)", shrink=0.8)
        bad = np.asarray(check_flag, bool)
        ax.plot(check_xyz[~bad, 0], check_xyz[~bad, 1], "^", color="tab:green", ms=6, label="check points")
        if bad.any():
            ax.plot(check_xyz[bad, 0], check_xyz[bad, 1], "x", color="red", ms=8, label="flagged check points")
        ax.set_title(f"{title}\nhorizontal error vectors exaggerated {scale:g}×")
    else:
        ax.set_title(title)
    ax.set_xlabel("E (m)")
    ax.set_ylabel("N (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=5, fontsize=8, frameon=False)
    return _png(fig)


def distance_plot(distance: np.ndarray, err3d: np.ndarray, sigma3d: np.ndarray, flag: np.ndarray,
                  calib_d: list[float] | None = None, calib_sigma: list[float] | None = None) -> bytes:
    """3D error (m) against object distance (m), with each point's stated 3D sigma and the
    calibration-only prediction."""
    fig, ax = _figure(7.5, 4.5)
    bad = np.asarray(flag, bool)
    ax.plot(distance[~bad], err3d[~bad], "o", color="tab:green", label="measured 3D error")
    if bad.any():
        ax.plot(distance[bad], err3d[bad], "x", color="red", ms=8, label="flagged")
    ax.plot(distance, sigma3d, "_", color="k", ms=12, mew=2, label="stated 3D sigma of DG − surveyed")
    if calib_d and calib_sigma:
        ax.plot(calib_d, calib_sigma, "--", color="tab:purple", label="calibration alone (predicted)")
    d = np.asarray(distance, float)
    d = d[np.isfinite(d)]
    if d.size:  # the measured range; the calibration curve is cut to it
        ax.set_xlim(min(0.9 * d.min(), d.min() - 1.0), max(1.1 * d.max(), d.max() + 1.0))
    ax.set_xlabel("object distance: mean ray range (m)")
    ax.set_ylabel("3D error (m)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("3D error against object distance")
    return _png(fig)


def histogram_plot(err3d: np.ndarray, rms3d: float | None, predicted_rms3d: float | None) -> bytes:
    """Distribution of 3D errors (m) with the measured and predicted RMS (None: absent, not drawn)."""
    fig, ax = _figure(7.5, 4.0)
    if not len(err3d):
        ax.text(0.5, 0.5, "no check points", ha="center", va="center", transform=ax.transAxes)
    bins = max(5, min(25, int(np.sqrt(max(len(err3d), 1))) * 2))
    ax.hist(err3d, bins=bins, color="tab:blue", alpha=0.7, edgecolor="white")
    if rms3d is not None and np.isfinite(rms3d):
        ax.axvline(rms3d, color="k", lw=2, label=f"measured RMS 3D {rms3d:.3f} m")
    if predicted_rms3d is not None and np.isfinite(predicted_rms3d):
        ax.axvline(predicted_rms3d, color="tab:orange", lw=2, ls="--",
                   label=f"predicted RMS 3D {predicted_rms3d:.3f} m")
    ax.set_xlabel("3D error (m)")
    ax.set_ylabel("check points")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    ax.set_title("Distribution of 3D errors")
    return _png(fig)
