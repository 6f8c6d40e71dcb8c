"""Interop with COLMAP: a project (with EOPs and point coordinates) as a pycolmap Reconstruction, and
back; model folders written and read by pycolmap (text or binary).

COLMAP ids are integers: the string ids of cameras, images and points are kept in the image names
and in ``mmsba_ids.json`` beside the model. Images without an EOP and measurements of points
without coordinates cannot enter a reconstruction; they are counted in the returned report.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3
from mmsba.io.atomic import write_json
from mmsba.io.cameras import CameraModel
from mmsba.io.eop import EOPTable
from mmsba.io.images import Images, Observations

IDS_FILE = "mmsba_ids.json"


@dataclass
class ColmapIds:
    """String id ↔ COLMAP integer id for cameras, images and 3D points."""

    camera: dict[str, int] = field(default_factory=dict)
    image: dict[str, int] = field(default_factory=dict)
    point: dict[str, int] = field(default_factory=dict)
    skipped_images: list[str] = field(default_factory=list)
    skipped_observations: int = 0


def to_reconstruction(cameras: dict[str, CameraModel], images: Images, observations: Observations,
                      eop: EOPTable, point_xyz: dict[str, np.ndarray]):
    """Build a pycolmap.Reconstruction: images posed by ``eop``, points at ``point_xyz`` (mapping
    frame, m) with tracks from the measurements. Returns (reconstruction, ColmapIds)."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    ids = ColmapIds()
    for k, (cid, cam) in enumerate(cameras.items(), start=1):
        rec.add_camera_with_trivial_rig(cam.to_pycolmap(k))
        ids.camera[cid] = k
    e_idx = eop.index()
    by_image: dict[str, list[int]] = {}
    for i, img in enumerate(observations.image_ids):
        by_image.setdefault(img, []).append(i)
    tracks: dict[str, list] = {}
    next_image = 1
    for img, cid in zip(images.ids, images.camera_ids, strict=True):
        rows = by_image.get(img, [])
        if img not in e_idx:
            ids.skipped_images.append(img)
            ids.skipped_observations += len(rows)
            continue
        keep = [i for i in rows if observations.point_ids[i] in point_xyz]
        ids.skipped_observations += len(rows) - len(keep)
        xy = observations.xy[keep] if keep else np.empty((0, 2))
        image = pycolmap.Image(name=img, keypoints=xy, camera_id=ids.camera[cid], image_id=next_image)
        rec.add_image_with_trivial_frame(image, eop.cam_from_world(e_idx[img]).to_pycolmap())
        ids.image[img] = next_image
        for k, i in enumerate(keep):
            tracks.setdefault(observations.point_ids[i], []).append(pycolmap.TrackElement(next_image, k))
        next_image += 1
    for pid, elems in tracks.items():
        p3 = rec.add_point3D(np.asarray(point_xyz[pid], float), pycolmap.Track(elems))
        ids.point[pid] = p3
    rec.update_point_3d_errors()
    return rec, ids


def write_model(folder: str | Path, rec, ids: ColmapIds, text: bool = True) -> Path:
    """Write a COLMAP model folder (cameras, images, points3D, rigs, frames) plus mmsba_ids.json."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (rec.write_text if text else rec.write_binary)(str(folder))
    write_json(folder / IDS_FILE, {"camera": ids.camera, "image": ids.image, "point": ids.point})
    return folder


def from_reconstruction(rec, ids: ColmapIds | None = None):
    """(cameras, images, observations, eop, point_xyz) from a pycolmap.Reconstruction.

    Without ``ids``, camera and point ids are the COLMAP integers as strings; image ids are names.
    Image times are unknown to COLMAP and set to NaN.
    """
    cam_name = {v: k for k, v in (ids.camera if ids else {}).items()}
    pt_name = {v: k for k, v in (ids.point if ids else {}).items()}
    cameras = {}
    for cid, cam in sorted(rec.cameras.items()):
        name = cam_name.get(cid, str(cid))
        cameras[name] = CameraModel(name, cam.model.name, cam.width, cam.height, np.array(cam.params))
    img_ids, img_cams, poses = [], [], []
    o_img, o_pt, o_xy = [], [], []
    for _, image in sorted(rec.images.items()):
        img_ids.append(image.name)
        img_cams.append(cam_name.get(image.camera_id, str(image.camera_id)))
        poses.append(Rigid3.from_pycolmap(image.cam_from_world()).inverse())
        for p2 in image.points2D:
            if p2.has_point3D():
                o_img.append(image.name)
                o_pt.append(pt_name.get(p2.point3D_id, str(p2.point3D_id)))
                o_xy.append(np.asarray(p2.xy))
    points = {pt_name.get(pid, str(pid)): np.asarray(p.xyz) for pid, p in rec.points3D.items()}
    images = Images(img_ids, img_cams, np.full(len(img_ids), np.nan))
    obs = Observations(o_img, o_pt, np.array(o_xy).reshape(-1, 2), np.full(len(o_img), np.nan))
    return cameras, images, obs, EOPTable.from_poses(img_ids, poses), points


def read_model(folder: str | Path):
    """Read a COLMAP model folder (with mmsba_ids.json if present); see :func:`from_reconstruction`."""
    import pycolmap

    folder = Path(folder)
    rec = pycolmap.Reconstruction(str(folder))
    ids = None
    if (folder / IDS_FILE).is_file():
        d = json.loads((folder / IDS_FILE).read_text())
        ids = ColmapIds(d["camera"], d["image"], d["point"])
    return from_reconstruction(rec, ids)
