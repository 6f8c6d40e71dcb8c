"""Natural tie points of the survey: façade and ground features along the route, as a feature matcher
would find them (option ``SimOptions.tie_points`` of the survey scenario; off by default).

- **Features**: random points on every wall up to ``max_height_m`` (``wall_density_per_m2``) and on the
  ground within ``ground_band_m`` of each wall's foot on the corridor side (``ground_density_per_m2``).
- **Visibility**: the measurement simulator's own test (in front, inside the image, not behind a wall,
  incidence), with a shorter range (``max_range_m``) and a smaller incidence limit than coded targets:
  natural texture is matched only while it looks alike.
- **Tracks**: a sequential matcher follows a feature through consecutive exposures; a detection is
  missed with probability ``dropout``; a track ends at a gap of more than ``max_gap_exposures`` or after
  ``max_track_exposures`` exposures (appearance change), and the next detection starts a new tie point
  (another id, the same true coordinates: no loop-closure matching). Tracks with fewer than
  ``min_track_images`` images are dropped.
- **Noise and wrong matches**: Gaussian noise ``noise_px`` (written as the measurement's ``sigma_px``);
  a fraction ``wrong_match_fraction`` of the measurements is moved by ``wrong_match_px`` (uniform
  magnitude, random direction): a look-alike neighbour matched instead. truth/blunders.csv lists them.

Tie points are written as measurements of point ids ``T00001 …`` that are not in control_points.csv
(what makes a tie point in the project format, docs/formats.md); their true coordinates go to
``truth/tie_points.csv`` (control_points.csv columns, role ``tie``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.io.cameras import CameraModel
from mmsba.sim.measure import MeasureOptions, visible_projections
from mmsba.sim.world import Scene, Wall


@dataclass
class TieOptions:
    wall_density_per_m2: float = 0.25
    ground_density_per_m2: float = 0.1
    max_height_m: float = 6.0
    ground_band_m: float = 4.0
    max_range_m: float = 12.0
    max_incidence_deg: float = 60.0
    noise_px: float = 0.7
    dropout: float = 0.15
    max_gap_exposures: int = 1
    max_track_exposures: int = 12
    min_track_images: int = 3
    wrong_match_fraction: float = 0.01
    wrong_match_px: tuple[float, float] = (5.0, 40.0)


@dataclass
class TieMeasurements:
    """Per measurement: image index, tie index, noisy xy (px), blunder offset (px); per tie: true xyz."""

    image: np.ndarray
    tie: np.ndarray
    xy: np.ndarray
    blunder: np.ndarray
    xyz: np.ndarray
    ids: list[str]


def tie_options(options: dict | bool | None) -> TieOptions | None:
    """The tie options of ``SimOptions.tie_points``: None/False off, True the defaults, a dict over them."""
    if options is None or options is False:
        return None
    if options is True:
        return TieOptions()
    if not isinstance(options, dict):
        raise ValueError(f"tie_points must be true, false or a table of TieOptions fields, not {options!r}")
    unknown = set(options) - set(TieOptions.__dataclass_fields__)
    if unknown:
        raise ValueError(f"tie_points: unknown option(s) {', '.join(sorted(unknown))}")
    o = dict(options)
    if "wrong_match_px" in o:
        o["wrong_match_px"] = tuple(o["wrong_match_px"])
    return TieOptions(**o)


def tie_features(walls: list[Wall], opts: TieOptions, rng: np.random.Generator) -> Scene:
    """Natural features on the walls and the ground in front of them, as a scene (role ``tie``)."""
    scene = Scene(walls)
    for k, w in enumerate(walls):
        d = w.b - w.a
        length = float(np.linalg.norm(d))
        h = min(w.height, opts.max_height_m)
        n = rng.poisson(opts.wall_density_per_m2 * length * h)
        f = rng.uniform(0, 1, n)
        xyz = np.column_stack([w.a + np.outer(f, d), rng.uniform(0.1, h, n)])
        scene.add([""] * n, xyz, np.tile(w.normal, (n, 1)), "tie", k)
        m = rng.poisson(opts.ground_density_per_m2 * length * opts.ground_band_m)
        f = rng.uniform(0, 1, m)
        off = rng.uniform(0.2, opts.ground_band_m, m)
        xy = w.a + np.outer(f, d) + np.outer(off, w.normal[:2])
        scene.add([""] * m, np.column_stack([xy, np.zeros(m)]), np.tile([0.0, 0.0, 1.0], (m, 1)), "tie", -1)
    return scene


def measure_ties(walls: list[Wall], cameras: list[CameraModel], cam_from_world: list[Rigid3],
                 exposure: np.ndarray, opts: TieOptions, seed: int) -> TieMeasurements:
    """Tie-point measurements of every image (camera model, pose and exposure index per image)."""
    rng = np.random.default_rng(seed + 104729)
    scene = tie_features(walls, opts, rng)
    mopts = replace(MeasureOptions(), max_range_m=opts.max_range_m, max_incidence_deg=opts.max_incidence_deg)
    im, ft, xy = [], [], []
    for i, (cam, pose) in enumerate(zip(cameras, cam_from_world, strict=True)):
        idx, p = visible_projections(scene, cam, pose, mopts)
        keep = rng.uniform(size=len(idx)) >= opts.dropout
        im.append(np.full(int(keep.sum()), i))
        ft.append(idx[keep])
        xy.append(p[keep])
    image = np.concatenate(im).astype(int)
    feat = np.concatenate(ft).astype(int)
    xy_true = np.vstack(xy)
    # tracks: per feature, its detections in exposure order, cut at gaps and at the longest track
    expo = exposure[image]
    order = np.lexsort((image, expo, feat))
    image, feat, xy_true, expo = image[order], feat[order], xy_true[order], expo[order]
    new = np.ones(len(feat), bool)
    new[1:] = (feat[1:] != feat[:-1]) | (expo[1:] - expo[:-1] > opts.max_gap_exposures + 1)
    track = np.cumsum(new) - 1
    start_expo = expo[new][track]
    extra = (expo - start_expo) // max(1, opts.max_track_exposures)  # a long track restarts
    key = track * 100000 + extra
    _, track = np.unique(key, return_inverse=True)
    n_img = np.bincount(track)
    ok = n_img[track] >= opts.min_track_images
    image, feat, xy_true, track = image[ok], feat[ok], xy_true[ok], track[ok]
    _, track = np.unique(track, return_inverse=True)
    xyz = np.zeros((track.max() + 1 if len(track) else 0, 3))
    xyz[track] = scene.xyz[feat]
    noisy = xy_true + rng.normal(0.0, opts.noise_px, xy_true.shape)
    blunder = np.zeros_like(noisy)
    nb = int(round(opts.wrong_match_fraction * len(image)))
    if nb:
        sel = rng.choice(len(image), nb, replace=False)
        mag = rng.uniform(*opts.wrong_match_px, nb)
        ang = rng.uniform(0, 2 * np.pi, nb)
        blunder[sel] = np.column_stack([mag * np.cos(ang), mag * np.sin(ang)])
        size = np.array([[cameras[i].width, cameras[i].height] for i in image[sel]], float)
        for sign in (-1.0, 0.0):  # a wrong match lies inside the image: flip the offset, else none
            p = noisy[sel] + blunder[sel]
            out = np.any((p < 1.0) | (p > size - 1.0), axis=1)
            blunder[sel[out]] *= sign
    ids = [f"T{k + 1:05d}" for k in range(len(xyz))]
    return TieMeasurements(image, track, noisy + blunder, blunder, xyz, ids)
