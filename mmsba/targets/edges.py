"""Sub-pixel edge points of a dark/bright step edge: intensity profiles across the edge fitted with a
blurred step (an error function), all profiles at once by Gauss-Newton.

Pixel coordinates follow COLMAP (docs/conventions.md): the centre of pixel (col i, row j) is
(i + 0.5, j + 0.5); images are sampled with OpenCV's bilinear ``remap`` at (x - 0.5, y - 0.5).
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

PROFILE_STEP_PX = 0.25


def sample_image(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at COLMAP pixel positions ``xy`` (..., 2); NaN outside."""
    import cv2

    pts = np.asarray(xy, np.float32).reshape(-1, 1, 2) - np.float32(0.5)
    vals = cv2.remap(image, pts[..., 0], pts[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    h, w = image.shape
    inside = (pts[..., 0] >= 0) & (pts[..., 0] <= w - 1) & (pts[..., 1] >= 0) & (pts[..., 1] <= h - 1)
    return np.where(inside, vals, np.nan).reshape(np.asarray(xy).shape[:-1])


def fit_step_profiles(s: np.ndarray, prof: np.ndarray, iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Fit I(s) = a + b (1 + erf((s - s0) / (sqrt 2 w))) / 2 to each row of ``prof`` (K, M) sampled at
    offsets ``s`` (M,) px, rising (dark to bright) with s. Returns s0 (K,) px and a quality mask (K,):
    finite samples, positive contrast b, the edge in the middle 80 % of the window and its width w
    in (0.2, window / 2)."""
    K = prof.shape[0]
    ok = np.all(np.isfinite(prof), axis=1)
    p = np.where(np.isfinite(prof), prof, 0.0)
    m = max(2, prof.shape[1] // 5)
    lo, hi = p[:, :m].mean(1), p[:, -m:].mean(1)
    b = hi - lo
    # start: where the profile crosses its mid level
    mid = (lo + hi) / 2
    above = p > mid[:, None]
    first = np.argmax(above, axis=1)
    s0 = s[np.clip(first, 0, len(s) - 1)] - PROFILE_STEP_PX / 2
    w = np.full(K, 0.8)
    a = lo.copy()
    span = s[-1] - s[0]
    for _ in range(iterations):
        z = (s[None, :] - s0[:, None]) / (np.sqrt(2) * w[:, None])
        e = 0.5 * (1 + erf(z))
        g = np.exp(-z**2) / np.sqrt(np.pi)  # d e / d z
        r = p - (a[:, None] + b[:, None] * e)
        dz_ds0 = -1.0 / (np.sqrt(2) * w[:, None])
        dz_dw = -z / w[:, None]
        J = np.stack([np.ones_like(e), e, b[:, None] * g * dz_ds0, b[:, None] * g * dz_dw], axis=2)  # K, M, 4
        JtJ = np.einsum("kmi,kmj->kij", J, J) + 1e-9 * np.eye(4)
        Jtr = np.einsum("kmi,km->ki", J, r)
        try:
            d = np.linalg.solve(JtJ, Jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:
            ok[:] = False
            break
        d[:, 2] = np.clip(d[:, 2], -0.5, 0.5)
        d[:, 3] = np.clip(d[:, 3], -0.3, 0.3)
        a, b, s0, w = a + d[:, 0], b + d[:, 1], s0 + d[:, 2], np.maximum(w + d[:, 3], 0.1)
    ok &= np.isfinite(s0) & (b > 0) & (np.abs(s0) < 0.4 * span) & (w > 0.2) & (w < span / 2)
    return s0, ok


def edge_points(image: np.ndarray, base: np.ndarray, normal: np.ndarray, half_window_px: float,
                contrast_min: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Edge points (K, 2) px near ``base`` (K, 2) along unit ``normal`` (K, 2), dark towards -normal and
    bright towards +normal, from profiles of +/- ``half_window_px``; and their quality mask (K,)."""
    s = np.arange(-half_window_px, half_window_px + 1e-9, PROFILE_STEP_PX)
    pos = base[:, None, :] + s[None, :, None] * normal[:, None, :]
    prof = sample_image(image, pos)
    s0, ok = fit_step_profiles(s, prof)
    if contrast_min > 0:
        ok &= (np.nanmean(prof[:, -3:], 1) - np.nanmean(prof[:, :3], 1)) > contrast_min
    return base + s0[:, None] * normal, ok
