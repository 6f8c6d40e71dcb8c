"""Parameter blocks and their manifolds: the pycolmap scaffold that owns the blocks, and held-constant sets.

Pose blocks need a quaternion × Euclidean manifold that pyceres cannot build from Python (no
ProductManifold; Python manifolds fail), so pycolmap builds the Ceres problem: every image gets one spare
keypoint, a throw-away point seen once by every image makes pycolmap create each pose block with its
manifold, and the point is then removed with its residuals (:func:`pose_problem`). Every residual of the
problem is then added by :mod:`mmsba.adjust.residuals`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyceres
import pycolmap

# Parameter-group indices per camera model (pycolmap parameter order).
GROUPS: dict[str, dict[str, list[int]]] = {
    "SIMPLE_PINHOLE": {"focal": [0], "principal_point": [1, 2], "radial": [], "decentering": []},
    "PINHOLE": {"focal": [0, 1], "principal_point": [2, 3], "radial": [], "decentering": []},
    "SIMPLE_RADIAL": {"focal": [0], "principal_point": [1, 2], "radial": [3], "decentering": []},
    "RADIAL": {"focal": [0], "principal_point": [1, 2], "radial": [3, 4], "decentering": []},
    "OPENCV": {"focal": [0, 1], "principal_point": [2, 3], "radial": [4, 5], "decentering": [6, 7]},
    # k4..k6 (indices 9-11) are never estimated: they stay at their value (normally 0).
    "FULL_OPENCV": {"focal": [0, 1], "principal_point": [2, 3], "radial": [4, 5, 8], "decentering": [6, 7]},
}
GROUP_NAMES = ("focal", "principal_point", "radial", "decentering")


@dataclass
class IntrinsicsGroups:
    """Which self-calibration groups of a camera are free (True) or held at their value."""

    focal: bool = True
    principal_point: bool = True
    radial: bool = True
    decentering: bool = True

    @staticmethod
    def fixed() -> IntrinsicsGroups:
        return IntrinsicsGroups(False, False, False, False)

    @staticmethod
    def of(names) -> IntrinsicsGroups:
        """The groups named in ``names`` free, the others held."""
        return IntrinsicsGroups(*(g in names for g in GROUP_NAMES))

    def free_indices(self, model_name: str) -> list[int]:
        """Indices into the camera's params that are estimated."""
        if model_name not in GROUPS:
            raise ValueError(f"self-calibration groups not defined for camera model {model_name}")
        g = GROUPS[model_name]
        idx: list[int] = []
        for name in GROUP_NAMES:
            if getattr(self, name):
                idx += g[name]
        return sorted(idx)


def image_with_spare_keypoint(name: str, xy: np.ndarray, camera_id: int, image_id: int) -> pycolmap.Image:
    """A pycolmap image with keypoints ``xy`` (px) and one spare keypoint at the end for :func:`pose_problem`."""
    kp = np.vstack([np.asarray(xy, dtype=float).reshape(-1, 2), [[1.0, 1.0]]])
    return pycolmap.Image(name=name, keypoints=kp, camera_id=camera_id, image_id=image_id)


@dataclass
class PoseProblem:
    """A Ceres problem created by pycolmap over a reconstruction's pose blocks (with their manifolds) and
    nothing else yet. ``adjuster`` keeps pycolmap's problem alive; ``ba_options``/``config`` choose the
    linear solver (:mod:`mmsba.adjust.solve`)."""

    problem: pyceres.Problem
    config: pycolmap.BundleAdjustmentConfig
    ba_options: pycolmap.BundleAdjustmentOptions
    adjuster: object


def pose_problem(rec: pycolmap.Reconstruction, image_ids, refine_rig_from_world: bool | None = None,
                 refine_sensor_from_rig: bool | None = None) -> PoseProblem:
    """Let pycolmap create the pose blocks of the images ``image_ids`` (each made by
    :func:`image_with_spare_keypoint`, registered, its frame added) and no residual: a point seen once by
    every image on its spare keypoint is added, the adjuster built, and the point removed again.
    Intrinsics blocks are created constant (free them with :func:`hold_camera_params`)."""
    track = pycolmap.Track()
    for iid in image_ids:
        track.add_element(iid, rec.image(iid).num_points2D() - 1)
    spare = rec.add_point3D(np.zeros(3), track)
    ba_options = pycolmap.BundleAdjustmentOptions()
    ba_options.refine_focal_length = False
    ba_options.refine_principal_point = False
    ba_options.refine_extra_params = False
    if refine_rig_from_world is not None:  # None: pycolmap's default
        ba_options.refine_rig_from_world = refine_rig_from_world
    if refine_sensor_from_rig is not None:
        ba_options.refine_sensor_from_rig = refine_sensor_from_rig
    ba_options.print_summary = False
    config = pycolmap.BundleAdjustmentConfig()
    for iid in image_ids:
        config.add_image(iid)
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(ba_options, config, rec)
    problem = adjuster.problem
    problem.remove_parameter_block(rec.points3D[spare].xyz)
    rec.delete_point3D(spare)
    return PoseProblem(problem, config, ba_options, adjuster)


def hold_camera_params(problem: pyceres.Problem, params: np.ndarray, free: list[int]) -> None:
    """Estimate only the parameters ``free`` of an intrinsics block (a SubsetManifold holds the others);
    none free: the block is constant."""
    if not free:
        problem.set_parameter_block_constant(params)
        return
    n = len(params)
    problem.set_parameter_block_variable(params)
    held = sorted(set(range(n)) - set(free))
    if held:
        problem.set_manifold(params, pyceres.SubsetManifold(n, held))


def hold_point_axis(problem: pyceres.Problem, xyz: np.ndarray, axis: int) -> None:
    """Hold one coordinate of a point block (a minimal datum's scale)."""
    problem.set_manifold(xyz, pyceres.SubsetManifold(3, [axis]))
