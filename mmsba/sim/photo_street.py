"""A simulated block of photos along a street (the input `mmsba images-to-project` makes from real images):
one façade beside a street photographed every ``spacing_m`` by a hand-held camera, every image its own
pose, GPS position priors, surveyed control and check points on the façade, natural tie points.

Frames: the mapping frame (E, N, U; m), the street along +E, the façade ~12 m to the north; the camera
looks north (cam x → E, cam y → down, cam z → N) with a few degrees of random attitude. Pixels: COLMAP
convention (origin the top-left corner). The truth comes from here; the errors are drawn independently
of any estimator (Gaussian pixel noise, GPS noise, start-pose offsets).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmsba.geometry.frames import MappingFrame
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import exp_so3
from mmsba.io.cameras import CameraModel
from mmsba.io.control_points import ControlPoints, Field
from mmsba.io.eop import EOPTable
from mmsba.io.images import Images, Observations
from mmsba.io.position_priors import PositionPriors
from mmsba.io.project import Project

CAMERA = CameraModel("cam1", "RADIAL", 1200, 900, np.array([1000.0, 600.0, 450.0, -0.05, 0.01]))
LOOK_NORTH = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T  # world_from_cam of a level camera facing N


@dataclass
class StreetOptions:
    n_images: int = 7
    spacing_m: float = 2.0
    #: façade points per metre of street (≈ 11 gives ~190 measurements per image, tracks of ~7 images)
    points_per_m: float = 11.0
    #: positions along the street (m from the first image) of the control and check points: the façade
    #: point nearest to (x, 4 m high) is surveyed
    control_x: tuple[float, ...] = (0.0, 4.0, 8.0, 12.0)
    check_x: tuple[float, ...] = (2.0, 6.0, 10.0)
    control_sigma_m: float = 0.005
    sigma_px: float = 0.7
    #: GPS sigmas (E/N, U) of the position priors; None: no GPS
    gps_sigma_m: tuple[float, float] | None = (0.5, 1.0)
    #: start poses (eop.csv) off by these sigmas (m, rad)
    start_sigma: tuple[float, float] = (0.3, 0.017)
    #: the street bends away from the façade by this much at both ends (a straight street with GPS alone
    #: leaves the roll about it free) ...
    bend_m: float = 0.0
    #: ... and/or winds with this amplitude and wavelength (m)
    wiggle_m: float = 0.0
    wavelength_m: float = 200.0
    #: where the street starts (m along E from the mapping frame's origin)
    x0_m: float = 0.0
    #: pixels added to the first measurement of the first control point (a wrong click)
    blunder_px: float = 0.0


def control_every(length_m: float, every_m: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Control at 0, every_m, ... ≤ length_m and check points half-way between them."""
    c = np.arange(0.0, length_m + 1e-9, every_m)
    return tuple(c.tolist()), tuple(((c[:-1] + c[1:]) / 2).tolist())


def _centreline(x: np.ndarray, o: StreetOptions, length: float) -> np.ndarray:
    half = max(length / 2, 1e-9)
    return -o.bend_m * ((x - length / 2) / half) ** 2 + o.wiggle_m * np.sin(2 * np.pi * x / o.wavelength_m)


def street_photo_block(seed: int, options: StreetOptions | None = None,
                       camera: CameraModel = CAMERA) -> tuple[Project, list[Rigid3], dict[str, np.ndarray]]:
    """The project (start poses in eop.csv, GPS as position priors), the true world_from_cam per image and
    the true point coordinates by id (``gcp<k>`` surveyed, ``t<k>`` tie points)."""
    o = options or StreetOptions()
    rng = np.random.default_rng(seed)
    length = (o.n_images - 1) * o.spacing_m
    margin = 12.0
    n_pts = int(round((length + 2 * margin) * o.points_per_m))
    px = np.sort(rng.uniform(-margin, length + margin, n_pts))
    X = np.column_stack([px, 12 + _centreline(px, o, length) + rng.uniform(-1.5, 1.5, n_pts),
                         rng.uniform(0, 8, n_pts)])
    surveyed = {}
    for role, xs in (("control", o.control_x), ("check", o.check_x)):
        for x in xs:
            i = int(np.argmin((X[:, 0] - x) ** 2 + (X[:, 2] - 4) ** 2 + 1e6 * np.isin(np.arange(n_pts),
                                                                                      list(surveyed))))
            surveyed[i] = role
    names = np.array([f"t{i}" for i in range(n_pts)], dtype=object)
    for k, i in enumerate(surveyed):
        names[i] = f"gcp{k}"
    ids, truth = [f"im{k:05d}.jpg" for k in range(o.n_images)], []
    for k in range(o.n_images):
        x = k * o.spacing_m
        truth.append(Rigid3(LOOK_NORTH @ exp_so3(rng.normal(0, 0.03, 3)),
                            np.array([x, _centreline(np.array([x]), o, length)[0] + rng.normal(0, 0.2), 1.6])))
    img_ids, pt_idx, xy = [], [], []
    reach = 12 * camera.width / (2 * camera.params[0]) + 6  # half the façade strip one image sees, and more
    for k, W in enumerate(truth):
        lo, hi = np.searchsorted(px, [W.t[0] - reach, W.t[0] + reach])
        cand = np.arange(lo, hi)
        xc = W.inverse().apply(X[cand])
        uv = camera.project(xc)
        ok = (xc[:, 2] > 1) & np.all(np.isfinite(uv), 1) & (uv[:, 0] > 0) & (uv[:, 0] < camera.width) \
            & (uv[:, 1] > 0) & (uv[:, 1] < camera.height)
        img_ids += [ids[k]] * int(ok.sum())
        pt_idx.append(cand[ok])
        xy.append(uv[ok] + rng.normal(0, o.sigma_px, (int(ok.sum()), 2)))
    pt_idx = np.concatenate(pt_idx)
    xy = np.clip(np.concatenate(xy), 0.5, [camera.width - 0.5, camera.height - 0.5])
    pt_ids = names[pt_idx].tolist()
    if o.blunder_px and surveyed:
        first = next(i for i, r in surveyed.items() if r == "control")
        j = int(np.flatnonzero(pt_idx == first)[0])
        xy[j] += o.blunder_px
    obs = Observations(img_ids, pt_ids, xy, np.full(len(xy), np.nan))
    cp_idx = list(surveyed)
    cp_sig = np.full((len(cp_idx), 3), o.control_sigma_m)
    cp = ControlPoints([names[i] for i in cp_idx], X[cp_idx] + rng.normal(0, 1, (len(cp_idx), 3)) * cp_sig, cp_sig,
                       [surveyed[i] for i in cp_idx])
    sp, sa = o.start_sigma
    start = [Rigid3(W.R @ exp_so3(rng.normal(0, sa, 3)), W.t + rng.normal(0, sp, 3)) for W in truth]
    priors = None
    if o.gps_sigma_m is not None:
        sg = np.array([o.gps_sigma_m[0], o.gps_sigma_m[0], o.gps_sigma_m[1]])
        priors = PositionPriors(ids, np.array([W.t for W in truth]) + rng.normal(0, 1, (o.n_images, 3)) * sg,
                                np.tile(sg, (o.n_images, 1)))
    project = Project("photo street", Field("façade", MappingFrame(52.5, 13.4, 40.0)), cp, {camera.camera_id: camera},
                      Images(ids, [camera.camera_id] * o.n_images, np.full(o.n_images, np.nan)), obs,
                      eop=EOPTable.from_poses(ids, start), observation_sigma_px=o.sigma_px, position_priors=priors)
    if o.x0_m:
        project, truth, X = _shifted(project, truth, X, np.array([o.x0_m, 0.0, 0.0]))
    return project, truth, {names[i]: X[i] for i in range(n_pts)}


def _shifted(project: Project, truth: list[Rigid3], X: np.ndarray, d: np.ndarray):
    """Everything moved by ``d`` (m) in the mapping frame."""
    from dataclasses import replace

    eop = project.eop
    start = [Rigid3(eop.world_from_cam(k).R, eop.world_from_cam(k).t + d) for k in range(len(eop.image_ids))]
    pp = project.position_priors
    return (replace(project, control_points=replace(project.control_points, xyz=project.control_points.xyz + d),
                    eop=EOPTable.from_poses(eop.image_ids, start),
                    position_priors=None if pp is None else replace(pp, xyz=pp.xyz + d)),
            [Rigid3(W.R, W.t + d) for W in truth], X + d)
