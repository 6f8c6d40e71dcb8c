"""ArUco/AprilTag markers: detect and identify (OpenCV's ArucoDetector), then measure each marker's
surveyed point from its four outer edges.

Each edge of the black outer square is sampled by intensity profiles (mmsba.targets.edges); the edge
points are undistorted to ideal pixels (the pinhole image of the same camera: ``fx x + cx``, ``fy y + cy``
with x, y the normalised ray), where the square's sides are straight lines; a line is fitted to each
side, the corners are the intersections of adjacent lines, and the marker centre is the intersection
of the diagonals (the perspective image of the centre; the mean of the corners is not), distorted back
into the image. The covariance (px²) follows from the lines' fit (residual scatter pooled over the
four sides) by first-order propagation. Pixel coordinates: COLMAP's (top-left pixel centre at
(0.5, 0.5)); OpenCV's detector corners are shifted by +0.5 on reading.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mmsba.io.cameras import CameraModel
from mmsba.targets.definition import TargetSpec
from mmsba.targets.edges import edge_points

PROFILE_SPACING_PX = 2.0  # along an edge: profiles this far apart share no pixels (independent noise)
END_MARGIN = 0.12  # fraction of a side left out at each end (the corners)
MAX_EDGE_SIGMA_PX = 0.35
MAX_OUTLIER_FRACTION = 0.34
OUTLIER_FLOOR_PX = 0.15  # residuals below this are never outliers (a small MAD from few points)
MIN_POINTS_PER_SIDE = 4
DETECT_PAD_PX = 32
#: the edge method's own error (per axis) on a marker 30 px across that the lines' scatter does not
#: state: on noise-free renders (true camera) the error beyond the fit's stated part,
#: sqrt(RMS^2 - fit^2), is 0.026 px at 32 px, 0.020 at 42, 0.015 at 52, 0.009 at 62 and no larger
#: below 30 px (docs/targets.md). It varies slowly along an edge (so the scatter misses it) and is
#: added in quadrature, falling as 1 / size above 30 px and held below. (Until 2026-12 the term was
#: the whole noise-free RMS, 0.03 px falling as 1 / sqrt(size): that counted the quantisation and
#: pixel-phase scatter twice, once in the fit; the pooled normalised error of 20-60 px markers was
#: 0.63-0.66, conservative.)
METHOD_SIGMA_PX_AT_30 = 0.025


def method_sigma_px(size_px: float) -> float:
    return METHOD_SIGMA_PX_AT_30 * min(1.0, 30.0 / max(size_px, 1.0))


def half_window_px(cell_px: float) -> float:
    """Half length of an edge profile: inside the border cell and the quiet zone, at least 1.5 px."""
    return float(np.clip(0.45 * cell_px, 1.5, 4.0))


@dataclass
class MarkerMeasurement:
    """One measured marker: id, surveyed point xy (px), its covariance (2, 2) px², the four outer
    corners (4, 2) px (OpenCV's order), the marker's side (px) and the edge-fit scatter (px)."""

    marker_id: int
    xy: np.ndarray
    cov: np.ndarray
    corners: np.ndarray
    size_px: float
    edge_sigma_px: float

    @property
    def sigma_px(self) -> float:
        """Isotropic equivalent sqrt(trace / 2) of the covariance."""
        return float(np.sqrt(np.trace(self.cov) / 2))


@dataclass
class MarkerCounts:
    """What happened to the candidates of one image (nothing is dropped without a count)."""

    detected: int = 0
    measured: int = 0
    unknown_ids: list[int] = field(default_factory=list)
    rejected_candidates: int = 0  # square candidates OpenCV could not decode
    border_cut: int = 0  # markers too close to the image border to measure all four edges
    duplicate_ids: int = 0  # an id seen twice in one image: both left out
    fit_failed: dict[str, int] = field(default_factory=dict)

    def fail(self, reason: str) -> None:
        self.fit_failed[reason] = self.fit_failed.get(reason, 0) + 1


class IdealPixels:
    """Distorted pixels ↔ ideal (undistorted pinhole) pixels of one camera."""

    def __init__(self, camera: CameraModel):
        self.model = camera
        self.cam = camera.to_pycolmap()
        p = np.asarray(camera.params, float)
        self.f = p[:2] if camera.model not in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") else p[[0, 0]]
        self.c = p[2:4] if camera.model not in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL") else p[1:3]

    def to_ideal(self, xy: np.ndarray) -> np.ndarray:
        uv = np.asarray(self.cam.cam_from_img(np.ascontiguousarray(np.reshape(xy, (-1, 2)), dtype=float)))
        return uv * self.f + self.c

    def to_image(self, ideal: np.ndarray) -> np.ndarray:
        uv = (np.reshape(ideal, (-1, 2)) - self.c) / self.f
        return np.asarray(self.cam.img_from_cam(np.column_stack([uv, np.ones(len(uv))])))


def detector_for(spec: TargetSpec, image_size: tuple[int, int], min_side_px: float = 10.0):
    """An ArucoDetector for the field's dictionary; finds markers down to ``min_side_px`` across."""
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.minMarkerPerimeterRate = min(0.03, 4 * min_side_px / max(image_size))
    return cv2.aruco.ArucoDetector(spec.cv_dictionary(), params)


def correlation_inflation(residuals: list[np.ndarray]) -> float:
    """Variance factor (1 + rho) / (1 - rho) of a line fit whose residuals (each array ordered along
    its line) have lag-one autocorrelation rho (pooled, clipped to [0, 0.8]): neighbouring profiles
    share blur and pixel-phase errors, so fewer of them are independent than counted. The residuals of
    a fitted line are anti-correlated by about -2/n even for independent errors: that is added back."""
    use = [r for r in residuals if len(r) > 2]
    num = sum(float(np.sum(r[1:] * r[:-1])) for r in use)
    den = sum(float(np.sum(r**2)) for r in use)
    if den <= 0:
        return 1.0
    n = sum(len(r) for r in use) / len(use)
    rho = float(np.clip(num / den + 2.0 / n, 0.0, 0.8))
    return (1 + rho) / (1 - rho)


def _line_fit(p: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, np.ndarray]:
    """Total least squares line through points (K, 2): unit normal, offset (normal . p = d), the
    points' positions along the line from the centroid, their residuals, and the centroid."""
    m = p.mean(0)
    _, _, vt = np.linalg.svd(p - m, full_matrices=False)
    direction, normal = vt[0], vt[1]
    return normal, float(normal @ m), (p - m) @ direction, (p - m) @ normal, m


def _intersect(n1, d1, n2, d2) -> np.ndarray:
    return np.linalg.solve(np.array([n1, n2]), np.array([d1, d2]))


def _corners_from_lines(lines) -> np.ndarray:
    """Corner k = side k-1 ∩ side k (side k runs from corner k to corner k+1)."""
    return np.array([_intersect(*lines[k - 1][:2], *lines[k][:2]) for k in range(4)])


def _diagonal_centre(c: np.ndarray) -> np.ndarray:
    d1, d2 = c[2] - c[0], c[3] - c[1]
    t = np.linalg.solve(np.column_stack([d1, -d2]), c[1] - c[0])
    return c[0] + t[0] * d1


def _outward_normals(poly: np.ndarray, k: int, pts: np.ndarray) -> np.ndarray:
    """Unit normals at ``pts`` of side k of ``poly`` (4, 2) pointing away from its centroid."""
    t = poly[(k + 1) % 4] - poly[k]
    n = np.array([-t[1], t[0]]) / np.linalg.norm(t)
    if (pts.mean(0) - poly.mean(0)) @ n < 0:
        n = -n
    return np.tile(n, (len(pts), 1))


def _side_points(image: np.ndarray, ideal: IdealPixels, corners_img: np.ndarray, corners_ideal: np.ndarray | None,
                 k: int, half_window: float) -> tuple[np.ndarray, np.ndarray]:
    """Edge points of side k in ideal pixels, and their quality mask. Profiles are placed along the
    chord between the image corners (first pass) or along the fitted ideal line mapped back into the
    image (second pass, ``corners_ideal`` given), so a side curved by distortion stays centred."""
    a, b = corners_img[k], corners_img[(k + 1) % 4]
    length = np.linalg.norm(b - a)
    count = max(MIN_POINTS_PER_SIDE, int((1 - 2 * END_MARGIN) * length / PROFILE_SPACING_PX))
    u = np.linspace(END_MARGIN, 1 - END_MARGIN, count)
    if corners_ideal is None:
        base = a + u[:, None] * (b - a)
        normal = _outward_normals(corners_img, k, base)
    else:
        ia, ib = corners_ideal[k], corners_ideal[(k + 1) % 4]
        base = ideal.to_image(ia + u[:, None] * (ib - ia))
        eps = 0.5 / max(length, 1.0)
        tang = ideal.to_image(ia + (u + eps)[:, None] * (ib - ia)) - ideal.to_image(ia + (u - eps)[:, None] * (ib - ia))
        tang /= np.linalg.norm(tang, axis=1, keepdims=True)
        normal = np.column_stack([-tang[:, 1], tang[:, 0]])
        if np.mean((base - corners_img.mean(0)) * normal) < 0:
            normal = -normal
    pts, ok = edge_points(image, base, normal, half_window)
    out = np.full_like(pts, np.nan)
    if ok.any():
        out[ok] = ideal.to_ideal(pts[ok])
    return out, ok


def _fit_sides(side_pts: list[np.ndarray], kept: list[np.ndarray] | None = None):
    """Robust line per side: drop points off by > 3.5 robust sigmas, once. None when a side fails.
    ``kept`` (a list) receives the points each line was fitted to."""
    lines = []
    for p in side_pts:
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) < MIN_POINTS_PER_SIDE:
            return None, "too few edge points"
        normal, d, t, r, _ = _line_fit(p)
        mad = 1.4826 * np.median(np.abs(r - np.median(r)))
        keep = np.abs(r) <= max(3.5 * mad, OUTLIER_FLOOR_PX)
        if keep.sum() < MIN_POINTS_PER_SIDE or 1 - keep.mean() > MAX_OUTLIER_FRACTION:
            return None, "edge not straight (occluded?)"
        lines.append(_line_fit(p[keep]))
        if kept is not None:
            kept.append(p[keep])
    return lines, ""


def _point_from_lines(lines, point: str) -> np.ndarray:
    cc = _corners_from_lines(lines)
    return _diagonal_centre(cc) if point == "centre" else cc[int(point[-1])]


def camera_jacobian(ideal: IdealPixels, image_pts: list[np.ndarray], idx: np.ndarray, point: str) -> np.ndarray:
    """Jacobian (2, len(idx)) px per parameter unit of the measured point with respect to the camera
    parameters ``idx``, the edge points held fixed in the image (``image_pts``: per side, the image
    pixels the lines were fitted to): each parameter is moved, the points undistorted with the moved
    camera, the lines refitted, the diagonals intersected and the centre distorted back with the moved
    camera. This is the error the camera model's error leaves in the measured point beyond the
    projection through the same camera: the image was made by the true camera, so measured(true) =
    project(true) and measured(wrong) - project(true) = J (wrong - true). A locally affine error
    cancels in it (a pinhole's f and c do not enter at all); what is left is the distortion error's
    curvature across the marker (docs/targets.md)."""
    cam = ideal.model
    p0 = np.asarray(cam.params, float)
    J = np.empty((2, len(idx)))
    for j, k in enumerate(idx):
        h = 1e-3 * max(abs(p0[k]), 1.0) if k < 4 else 1e-4  # focal/principal point px; distortion unitless
        q = []
        for sgn in (1, -1):
            p = p0.copy()
            p[k] += sgn * h
            moved = IdealPixels(CameraModel(cam.camera_id, cam.model, cam.width, cam.height, p))
            lines = [_line_fit(moved.to_ideal(x)) for x in image_pts]
            q.append(moved.to_image(_point_from_lines(lines, point))[0])
        J[:, j] = (q[0] - q[1]) / (2 * h)
    return J


def measure_marker(image: np.ndarray, ideal: IdealPixels, corners_cv: np.ndarray, n_cells: int, point: str,
                   camera_cov: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[MarkerMeasurement | None, str]:
    """Measure one detected marker (``corners_cv``: OpenCV's 4 corners, OpenCV pixel convention);
    returns the measurement (``marker_id`` left -1) or None with the reason. ``camera_cov`` = (parameter
    indices, their covariance) of the camera model: its error is then added to the point's covariance
    (``camera_jacobian``); without it the covariance is conditional on the camera model."""
    corners = np.asarray(corners_cv, float).reshape(4, 2) + 0.5
    size = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
    cell = size / n_cells
    hw = half_window_px(cell)
    corners_ideal = None
    for _ in range(2):
        side_pts = [_side_points(image, ideal, corners, corners_ideal, k, hw)[0] for k in range(4)]
        kept: list[np.ndarray] = []
        lines, why = _fit_sides(side_pts, kept)
        if lines is None:
            return None, why
        corners_ideal = _corners_from_lines(lines)
    dof = sum(len(ln[3]) for ln in lines) - 8
    sigma = float(np.sqrt(sum(np.sum(ln[3] ** 2) for ln in lines) / max(dof, 1)))
    if sigma > MAX_EDGE_SIGMA_PX:
        return None, "edge fit scatter too large"
    inflation = correlation_inflation([ln[3][np.argsort(ln[2])] for ln in lines])

    def measured(delta: np.ndarray) -> np.ndarray:
        """Measured point (ideal px) with line k shifted by delta[2k] (px) and turned by delta[2k+1]
        (rad) about its centroid: the two independent errors of a fitted line."""
        moved = []
        for k, (normal, _, _, _, m) in enumerate(lines):
            ca, sa = np.cos(delta[2 * k + 1]), np.sin(delta[2 * k + 1])
            n2 = np.array([ca * normal[0] - sa * normal[1], sa * normal[0] + ca * normal[1]])
            moved.append((n2, float(n2 @ m) + delta[2 * k]))
        cc = _corners_from_lines(moved)
        return _diagonal_centre(cc) if point == "centre" else cc[int(point[-1])]

    q0 = measured(np.zeros(8))
    var = np.zeros(8)
    for k, (_, _, t, r, _) in enumerate(lines):
        var[2 * k] = inflation * sigma**2 / len(r)
        var[2 * k + 1] = inflation * sigma**2 / max(np.sum(t**2), 1e-9)
    J = np.empty((2, 8))
    for i in range(8):
        h = np.zeros(8)
        h[i] = 1e-4 if i % 2 == 0 else 1e-6
        J[:, i] = (measured(h) - measured(-h)) / (2 * h[i])
    cov_ideal = (J * var) @ J.T
    xy = ideal.to_image(q0)[0]
    # ideal → image Jacobian (distortion), by central differences
    D = np.empty((2, 2))
    for i in range(2):
        h = np.zeros(2)
        h[i] = 1e-3
        D[:, i] = (ideal.to_image(q0 + h)[0] - ideal.to_image(q0 - h)[0]) / 2e-3
    cov = D @ cov_ideal @ D.T + method_sigma_px(size) ** 2 * np.eye(2)
    if camera_cov is not None and len(camera_cov[0]):
        Jc = camera_jacobian(ideal, [ideal.to_image(x) for x in kept], np.asarray(camera_cov[0]), point)
        cov = cov + Jc @ camera_cov[1] @ Jc.T
    img_corners = ideal.to_image(corners_ideal)
    if np.max(np.linalg.norm(img_corners - corners, axis=1)) > max(3.0, 0.75 * cell):  # OpenCV drifts with blur
        return None, "corners moved too far from the detection"
    return MarkerMeasurement(-1, xy, cov, img_corners, size, sigma), ""


def measure_markers(gray: np.ndarray, camera: CameraModel, spec: TargetSpec, detector=None,
                    ideal: IdealPixels | None = None, camera_cov: tuple[np.ndarray, np.ndarray] | None = None,
                    ) -> tuple[dict[str, MarkerMeasurement], MarkerCounts]:
    """Detect, identify and measure the field's markers in one 8-bit grey image; returns measurements
    by surveyed point id and the counts of everything left out. ``camera_cov``: see ``measure_marker``."""
    import cv2

    h, w = gray.shape
    detector = detector or detector_for(spec, (w, h))
    ideal = ideal or IdealPixels(camera)
    pad = DETECT_PAD_PX  # OpenCV misses markers within a few cells of the border; a replicated frame helps
    corners, ids, rejected = detector.detectMarkers(cv2.copyMakeBorder(gray, pad, pad, pad, pad, cv2.BORDER_REPLICATE))
    counts = MarkerCounts(rejected_candidates=len(rejected))
    out: dict[str, MarkerMeasurement] = {}
    if ids is None:
        return out, counts
    ids = ids.ravel().astype(int)
    counts.detected = len(ids)
    n_cells = spec.cv_dictionary().markerSize + 2
    m2p = spec.marker_to_point()
    image = gray.astype(np.float32)
    uniq, n_seen = np.unique(ids, return_counts=True)
    dup = set(uniq[n_seen > 1].tolist())
    for c, mid in zip(corners, ids, strict=True):
        if mid not in m2p:
            counts.unknown_ids.append(int(mid))
            continue
        if mid in dup:
            counts.duplicate_ids += 1
            continue
        c = c.reshape(4, 2) - pad
        size = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
        margin = half_window_px(size / n_cells) + 2.0
        if c.min() < margin or c[:, 0].max() > w - margin or c[:, 1].max() > h - margin:
            counts.border_cut += 1
            continue
        m, why = measure_marker(image, ideal, c, n_cells, spec.point, camera_cov)
        if m is None:
            counts.fail(why)
            continue
        m.marker_id = int(mid)
        out[m2p[mid]] = m
    counts.measured = len(out)
    return out, counts
