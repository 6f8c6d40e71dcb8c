"""Bundle Adjustment in the Large (BAL) problems read into the same machinery.

BAL model (Agarwal et al. 2010): P = R(r)·X + t, p = −P[0:2]/P[2] (camera looks down −z),
x = f·(1 + k1|p|² + k2|p|⁴)·p, pixels relative to the image centre with y up. This is COLMAP's
RADIAL model (f, cx=0, cy=0, k1, k2) after flipping the camera's y and z axes:
``cam_from_world = diag(1,−1,−1)·[R|t]`` and the measurement (x, y) becomes (x, −y).
Observations with the point behind the camera (BAL P_z > 0) are kept — the cost is the same
polynomial as BAL's — and counted in :attr:`BALProblem.behind_camera`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from mmsba.ba.problem import ROLE_TIE, FieldData, ImageSpec, Observations, PointSpec
from mmsba.geometry.rigid import Rigid3
from mmsba.geometry.rotations import CAM_FROM_PHOTO, exp_so3


@dataclass
class BALProblem:
    data: FieldData
    cam_from_world: dict[int, Rigid3]
    points: dict[int, np.ndarray]
    behind_camera: np.ndarray  # observation indices with the point behind the camera at the start


def read_bal(path: str | Path) -> BALProblem:
    """Read a BAL text problem: camera i → image id i+1 with its own RADIAL camera id i+1, point j → id j+1."""
    tok = Path(path).read_text().split()
    n_cam, n_pt, n_obs = int(tok[0]), int(tok[1]), int(tok[2])
    o = np.array(tok[3 : 3 + 4 * n_obs], dtype=float).reshape(n_obs, 4)
    k = 3 + 4 * n_obs
    cams = np.array(tok[k : k + 9 * n_cam], dtype=float).reshape(n_cam, 9)
    k += 9 * n_cam
    X = np.array(tok[k : k + 3 * n_pt], dtype=float).reshape(n_pt, 3)
    cameras, images, poses = {}, [], {}
    for i, c in enumerate(cams):
        cid = i + 1
        cameras[cid] = pycolmap.Camera(
            model="RADIAL", width=1, height=1, params=np.array([c[6], 0.0, 0.0, c[7], c[8]]), camera_id=cid
        )
        images.append(ImageSpec(cid, cid, f"bal{i:04d}"))
        poses[cid] = Rigid3(CAM_FROM_PHOTO @ exp_so3(c[:3]), CAM_FROM_PHOTO @ c[3:6])
    ci = o[:, 0].astype(np.int64) + 1
    pi = o[:, 1].astype(np.int64) + 1
    xy = np.column_stack([o[:, 2], -o[:, 3]])
    points = [PointSpec(j + 1, ROLE_TIE) for j in range(n_pt)]
    data = FieldData(cameras, images, points, Observations(ci, pi, xy, 1.0), meta={"source": str(path)})
    depth = np.array([poses[int(c)].apply(X[int(p) - 1])[2] for c, p in zip(ci, pi, strict=True)])
    return BALProblem(data, poses, {j + 1: X[j].copy() for j in range(n_pt)}, np.flatnonzero(depth <= 0))


def bal_cost(bal: BALProblem) -> float:
    """BAL's cost ½Σ|x_pred − x_obs|² at the file's values (numpy, the README's model)."""
    d = bal.data
    cost = 0.0
    for k in range(len(d.observations)):
        iid, pid = int(d.observations.image_id[k]), int(d.observations.point_id[k])
        f, _, _, k1, k2 = d.cameras[iid].params
        P = bal.cam_from_world[iid].apply(bal.points[pid])
        p = P[:2] / P[2]
        r2 = p @ p
        cost += 0.5 * float(np.sum((f * (1 + k1 * r2 + k2 * r2 * r2) * p - d.observations.xy[k]) ** 2))
    return cost


def to_reconstruction(bal: BALProblem) -> pycolmap.Reconstruction:
    """A plain pycolmap reconstruction of the BAL problem (one trivial rig and frame per camera)."""
    d = bal.data
    rec = pycolmap.Reconstruction()
    obs = d.observations
    for im in d.images:
        cam = d.cameras[im.camera_id]
        rec.add_camera(
            pycolmap.Camera(
                model=cam.model_name,
                width=cam.width,
                height=cam.height,
                params=np.array(cam.params),
                camera_id=cam.camera_id,
            )
        )
        rig = pycolmap.Rig(rig_id=im.camera_id)
        rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, im.camera_id))
        rec.add_rig(rig)
        sel = np.flatnonzero(obs.image_id == im.image_id)
        img = pycolmap.Image(name=im.name, keypoints=obs.xy[sel], camera_id=im.camera_id, image_id=im.image_id)
        frame = pycolmap.Frame(
            rig_id=im.camera_id, frame_id=im.image_id, rig_from_world=bal.cam_from_world[im.image_id].to_pycolmap()
        )
        frame.add_data_id(img.data_id)
        rec.add_frame(frame)
        img.frame_id = im.image_id
        rec.add_image(img)
        rec.register_frame(im.image_id)
    tracks: dict[int, pycolmap.Track] = {}
    for im in d.images:
        for j, k in enumerate(np.flatnonzero(obs.image_id == im.image_id)):
            tracks.setdefault(int(obs.point_id[k]), pycolmap.Track()).add_element(im.image_id, j)
    for pid, tr in sorted(tracks.items()):
        p = pycolmap.Point3D()
        p.xyz = bal.points[pid]
        p.track = tr
        rec.add_point3D_with_id(pid, p)
    return rec


def plain_pycolmap_ba(rec: pycolmap.Reconstruction) -> tuple[float, float, int]:
    """pycolmap's own bundle adjustment (default options, principal point fixed) in place.

    Returns (final cost ½Σr² in px², seconds, iterations).
    """
    import time

    import pyceres

    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = False
    config = pycolmap.BundleAdjustmentConfig()
    for iid in rec.reg_image_ids():
        config.add_image(iid)
    t0 = time.perf_counter()
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(options, config, rec)
    so = options.ceres.create_solver_options(config, adjuster.problem)
    summary = pyceres.SolverSummary()
    pyceres.solve(so, adjuster.problem, summary)
    dt = time.perf_counter() - t0
    return summary.final_cost, dt, summary.num_successful_steps + summary.num_unsuccessful_steps
