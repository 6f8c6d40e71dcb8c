"""Tight control-point feedback: one measured control point in one image as a 2-D collinearity update of
the navigation filter (issue 13; the loose feedback resects whole exposures first, :mod:`mmsba.resection`).

Model of a measurement of control point X (mapping frame, ECEF ``X_e = ecef_from_enu(X)``) in camera c at
exposure time t (images.csv time + the calibration's time offset d)::

    x = proj_c(Xc),   Xc = R_cᵀ (Xb − t_c),   Xb = C(t)ᵀ (X_e − r(t)),

with ``body_from_cam_c = (R_c, t_c)`` from calibration.json, pycolmap's camera model ``proj_c`` (its
2×3 Jacobian ``D`` by batched central differences, :meth:`mmsba.georef.camera_proj.Projector.project_with_jacobian`)
and the body pose carried from the filter epoch to t as :func:`mmsba.nav.ekf.pose_innovation` does.
With the error state of :mod:`mmsba.nav.ekf` (``r_est = r + δr``, ``C_est = (I + [ψ×]) C``) and
``B = D R_cᵀ Cᵀ`` (d pixel / d X_e), the innovation ``y = x_pred − x_meas`` has

    H_δr = −B,   H_δv = −τ B,   H_ψ = B [(X_e − r)×]            (analytic; tests/test_nav_image_updates.py).

Errors that recur in every image that sees them are **not** measurement noise: the control point's survey
error a_X (listed − true, mapping-frame E, N, U), the calibration error a_c of the camera (used − true
lever arm and boresight, calibration.json's order) and, when calibration.json states its sigma, the time
offset error a_d. They enter as ``y = H δx − v − G a`` with ``G = −∂x/∂a``:

    G_X = −B R_ecef_from_world,   G_c = −J_pose M_c J_cal,   G_d = −J_pose [v; C ω_b − ω_ie],

(J_pose = [−B, B [(X_e − r)×]] the pixel's Jacobian for a move of the body pose, M_c the body-pose move
equivalent to a move of body_from_cam as in :meth:`mmsba.resection.model.ExposureModel.jacobian_calibration`)
and are carried by the same bias-separated estimator as the loose feedback's shared errors
(:mod:`mmsba.nav.shared_errors`): the control-point errors estimated, the calibration and time offset
considered. The white part v is the image noise (sigma_px) plus the trigger jitter (``exposure_time_sigma_s``
through ∂x/∂t; independent per measurement here, although shared within an exposure: at mm level).

Gating: each measurement's NIS (2 dof, the shared errors at their prior) against the chi-square quantile of
``1 − gate_alpha``; the measurements of one exposure are applied one by one in the order of their NIS at
the exposure's prediction (the most consistent first), each gated again after the updates before it, so a
mis-identified point meets a prediction the correct ones have already sharpened.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import calibration_from_body_from_cam, calibration_jacobian
from mmsba.geometry.rotations import skew
from mmsba.nav.earth import OMEGA_IE_ECEF
from mmsba.nav.mechanization import _exp_so3
from mmsba.nav.shared_errors import SharedErrors

IP, IV, IA = slice(0, 3), slice(3, 6), slice(6, 9)
TIME_OFFSET_NAME = "cal:time_offset:d"


@dataclass
class ImageUpdateOptions:
    """``gate_alpha``: false-alarm rate of the 2-dof innovation gate (0: no gating); ``control_covariance``
    / ``calibration_covariance``: carry those shared errors (False: taken as exact, for comparison)."""

    gate_alpha: float = 0.001
    control_covariance: bool = True
    calibration_covariance: bool = True


@dataclass
class ImageRig:
    """What the collinearity update needs besides the filter state: pycolmap cameras (``projector``),
    ``body_from_cam`` (Rigid3) per camera, ``cal_J`` per camera d[dθ, dl] / d(calibration parameters)
    (:func:`mmsba.geometry.rigid.calibration_jacobian`),
    ``R_ew`` = R_ecef_from_world and the columns of the shared errors (control point → first of 3 columns,
    camera → first of 6, the time offset's or -1)."""

    projector: object
    body_from_cam: dict
    cal_J: dict  # noqa: N815 (J as in the docs)
    R_ew: np.ndarray
    point_col: dict
    cam_col: dict
    time_col: int
    m: int


@dataclass
class ImageUpdates:
    """Control-point image measurements (sorted by time): exposure ``time`` (GPS s, time offset applied),
    ``image_ids``, ``camera_ids``, ``point_ids``, ``xy`` (K, 2) px, ``sigma_px`` (K,), the points'
    ECEF coordinates ``X_ecef`` (K, 3), ``exposure`` (K,) index of the exposure; the rig and the shared
    errors (None: none carried); ``time_sigma_s`` the trigger jitter."""

    time: np.ndarray
    image_ids: list[str]
    camera_ids: list[str]
    point_ids: list[str]
    xy: np.ndarray
    sigma_px: np.ndarray
    X_ecef: np.ndarray
    exposure: np.ndarray
    rig: ImageRig
    shared: SharedErrors | None
    time_sigma_s: float = 0.0
    options: ImageUpdateOptions = field(default_factory=ImageUpdateOptions)
    #: observations.csv line of each measurement (None: not from a file)
    lines: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.time)

    def select(self, keep) -> ImageUpdates:
        k = np.flatnonzero(keep)
        return ImageUpdates(self.time[k], [self.image_ids[i] for i in k], [self.camera_ids[i] for i in k],
                            [self.point_ids[i] for i in k], self.xy[k], self.sigma_px[k], self.X_ecef[k],
                            self.exposure[k], self.rig, self.shared, self.time_sigma_s, self.options,
                            None if self.lines is None else self.lines[k])


def _carry(s, tau: float, w_body) -> tuple[np.ndarray, np.ndarray]:
    """Body position and R_ecef_from_body carried ``tau`` s from the nominal state ``s``."""
    r = s.r + s.v * tau
    a, b = np.empty((3, 3)), np.empty((3, 3))
    _exp_so3(*(-OMEGA_IE_ECEF * tau), a)
    _exp_so3(*(np.asarray(w_body, float) * tau), b)
    return r, a @ s.C @ b


def project_point(rig: ImageRig, camera_id: str, r: np.ndarray, C: np.ndarray, X_ecef: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Predicted pixel (2,) (NaN behind the camera) and B = d pixel / d X_ecef (2, 3) at body pose (r, C)."""
    xy, B = project_points(rig, [camera_id], r, C, np.asarray(X_ecef, float)[None])
    return xy[0], B[0]


def project_points(rig: ImageRig, camera_ids, r: np.ndarray, C: np.ndarray, X_ecef: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_point` for K points (K, 3) in cameras ``camera_ids`` (K,) at one body pose: pixels
    (K, 2) and B (K, 2, 3), one projector call per camera."""
    cams = np.array(camera_ids, dtype=object)
    Rc_T = np.stack([rig.body_from_cam[c].R.T for c in cams])
    tc = np.stack([rig.body_from_cam[c].t for c in cams])
    Xc = np.einsum("kij,kj->ki", Rc_T, (X_ecef - r) @ C - tc)
    xy, D = rig.projector.project_with_jacobian(cams, Xc)
    return xy, D @ Rc_T @ C.T


def image_innovation(s, u: ImageUpdates, k: int, tau: float, w_body, n: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Innovation y (2,) (predicted − measured px), H (2, n), G (2, m) (None without shared errors) and the
    pixel's time derivative (2,) of measurement ``k`` taken ``tau`` s after the epoch of nominal state
    ``s``, the body turning at ``w_body`` (rad/s, body axes, w.r.t. inertial). Module docstring."""
    y, H, G, dxdt = image_innovations(s, u, np.array([k]), tau, w_body, n)
    return y[0], H[0], None if G is None else G[0], dxdt[0]


def image_innovations(s, u: ImageUpdates, ks: np.ndarray, tau: float, w_body, n: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`image_innovation` for the measurements ``ks`` (K,) of one exposure time at once: y (K, 2),
    H (K, 2, n), G (K, 2, m) or None, dx/dt (K, 2)."""
    rig = u.rig
    ks = np.asarray(ks, int)
    cams = [u.camera_ids[k] for k in ks]
    r, C = _carry(s, tau, w_body)
    X = u.X_ecef[ks]
    xy, B = project_points(rig, cams, r, C, X)
    d = X - r
    Bd = np.einsum("kij,kjl->kil", B, skew(d))  # B [d×]
    K = len(ks)
    H = np.zeros((K, 2, n))
    H[:, :, IP] = -B
    H[:, :, IV] = -tau * B
    H[:, :, IA] = Bd
    rate = np.concatenate([s.v, C @ np.asarray(w_body, float) - OMEGA_IE_ECEF])
    J_pose = np.concatenate([-B, Bd], axis=2)  # pixel per move [dp, eps] of the body pose (ECEF)
    dxdt = J_pose @ rate
    G = None
    if u.shared is not None:
        G = np.zeros((K, 2, rig.m))
        M = {}
        for i, k in enumerate(ks):
            c = rig.point_col.get(u.point_ids[k])
            if c is not None:
                G[i, :, c:c + 3] = -B[i] @ rig.R_ew
            cam = cams[i]
            c = rig.cam_col.get(cam)
            if c is not None:
                if cam not in M:
                    M[cam] = calibration_pose_jacobian(C, rig.body_from_cam[cam], rig.cal_J[cam])
                G[i, :, c:c + 6] = -J_pose[i] @ M[cam]
        if rig.time_col >= 0:
            G[:, :, rig.time_col] = -dxdt
    return xy - u.xy[ks], H, G, dxdt


def calibration_pose_jacobian(C: np.ndarray, body_from_cam, J_cal: np.ndarray) -> np.ndarray:
    """(6, 6) body-pose move [dp, eps] (ECEF) equivalent to a move of the calibration parameters (lever arm,
    boresight omega phi kappa) of a camera with ``body_from_cam`` at attitude C (R_ecef_from_body)."""
    M = np.zeros((6, 6))  # [dp, eps] from [dθ, dl]
    M[:3, :3] = skew(C @ body_from_cam.t) @ C
    M[:3, 3:] = C
    M[3:, :3] = C
    return M @ J_cal


def build_image_updates(project, calibration, cameras=None, options: ImageUpdateOptions | None = None
                        ) -> ImageUpdates:
    """The control-point measurements (role ``control``) of a :class:`mmsba.io.project.Project` as image
    updates, with the calibration (:class:`SystemCalibration` or path) and the intrinsics (dict, path, or
    None: the project's). Shared errors: every control point with a non-zero sigma, the calibration of
    every camera used (when calibration.json has its covariance), the time offset when its sigma is given."""
    from mmsba.georef.camera_proj import Projector
    from mmsba.io.calibration import SystemCalibration, read_calibration
    from mmsba.io.cameras import read_cameras
    from mmsba.io.poses_shared import CAL_PARAMS
    from mmsba.resection.run import _cal_covariance

    opt = options or ImageUpdateOptions()
    cal = calibration if isinstance(calibration, SystemCalibration) else read_calibration(calibration)
    cams = project.cameras if cameras is None else cameras if isinstance(cameras, dict) else read_cameras(cameras)
    cp = project.control_points
    ci = cp.index()
    obs = project.observations
    img = project.images.index()
    sig_px = project.sigma_px()
    rows = [k for k, p in enumerate(obs.point_ids) if p in ci and cp.role[ci[p]] == "control"]
    cam_of = [project.images.camera_ids[img[obs.image_ids[k]]] for k in rows]
    missing = sorted({c for c in cam_of if c not in cams or c not in cal.cameras})
    if missing:
        raise ValueError(f"no intrinsics or calibration for camera(s) {', '.join(missing)}")
    t = np.array([project.images.time[img[obs.image_ids[k]]] for k in rows], float) + cal.time_offset_s
    order = np.argsort(t, kind="stable")
    rows = [rows[i] for i in order]
    cam_of = [cam_of[i] for i in order]
    t = t[order]
    frame = project.field.frame
    pids = [obs.point_ids[k] for k in rows]
    X = np.array([cp.xyz[ci[p]] for p in pids], float).reshape(-1, 3)
    X_ecef = np.asarray(frame.ecef_from_enu(X), float).reshape(-1, 3)
    # exposures: measurements at one time (the rig's images)
    from mmsba.georef.poses import SAME_EXPOSURE_S

    exposure = np.concatenate([[0], np.cumsum(np.diff(t) > SAME_EXPOSURE_S)]).astype(int)[:len(t)]
    used_cams = sorted(set(cam_of))
    points = sorted({p for p in pids if np.all(cp.sigma[ci[p]] > 0)}) if opt.control_covariance else []
    cal_cov = _cal_covariance(cal, used_cams) if opt.calibration_covariance and used_cams else None
    cal_cams = used_cams if cal_cov is not None else []
    names = [f"cp:{q}:{a}" for q in points for a in "ENU"] + [f"cal:{c}:{p}" for c in cal_cams for p in CAL_PARAMS]
    t_sig = cal.time_offset_sigma_s if opt.calibration_covariance else None
    if t_sig:
        names.append(TIME_OFFSET_NAME)
    m = len(names)
    prior = np.zeros((m, m))
    point_col = {q: 3 * i for i, q in enumerate(points)}
    for q, c in point_col.items():
        prior[c:c + 3, c:c + 3] = np.diag(cp.sigma[ci[q]] ** 2)
    k0 = 3 * len(points)
    cam_col = {c: k0 + 6 * i for i, c in enumerate(cal_cams)}
    if cal_cams:
        prior[k0:k0 + 6 * len(cal_cams), k0:k0 + 6 * len(cal_cams)] = cal_cov
    time_col = m - 1 if t_sig else -1
    if t_sig:
        prior[time_col, time_col] = t_sig**2
    cal_vals = {}
    for c in cal_cams:
        lever, opk = calibration_from_body_from_cam(cal.cameras[c].body_from_cam)
        cal_vals[c] = np.concatenate([lever, opk])
    shared = SharedErrors(names, 0.5 * (prior + prior.T), np.array([x.startswith("cp:") for x in names], bool),
                          cal_vals) if m else None
    bfc = {c: cal.cameras[c].body_from_cam for c in used_cams}
    rig = ImageRig(Projector({c: cams[c] for c in used_cams}), bfc,
                   {c: calibration_jacobian(cal.cameras[c].body_from_cam) for c in used_cams},
                   np.asarray(frame.ecef_from_world, float), point_col, cam_col, time_col, m)
    return ImageUpdates(t, [obs.image_ids[k] for k in rows], cam_of, pids, obs.xy[rows].reshape(-1, 2),
                        sig_px[rows], X_ecef, exposure, rig, shared, project.exposure_time_sigma_s, opt,
                        np.array([obs.lines[k] if obs.lines else k + 2 for k in rows], int))


@dataclass
class ImageUpdateFiles:
    """Image updates named by files: the project folder (its images.csv, control_points.csv, field frame),
    the observations.csv to take the measurements from (None: the project's), calibration.json and the
    intrinsics (cameras.json or None: the project's)."""

    observations: Path | None
    calibration: Path
    cameras: Path | None = None
    project: Path | None = None
    options: ImageUpdateOptions = field(default_factory=ImageUpdateOptions)

    def load(self) -> ImageUpdates:
        from dataclasses import replace

        from mmsba.io.images import read_observations
        from mmsba.io.project import load_project

        folder = self.project if self.project is not None else Path(self.observations).parent
        project = load_project(folder)
        if self.observations is not None and Path(self.observations).resolve() != \
                (project.folder / project.meta.get("files", {}).get("observations", "observations.csv")).resolve():
            from mmsba.io.errors import InputError

            obs = read_observations(self.observations)
            known = set(project.images.ids)
            for i, im in enumerate(obs.image_ids):
                if im not in known:
                    raise InputError(self.observations, f"unknown image '{im}' (not in {folder}/images.csv)",
                                     obs.lines[i] if obs.lines else None, "image_id")
            project = replace(project, observations=obs)
        return build_image_updates(project, self.calibration, self.cameras, self.options)


__all__ = ["ImageUpdateOptions", "ImageUpdates", "ImageUpdateFiles", "build_image_updates", "image_innovation",
           "project_point", "TIME_OFFSET_NAME"]
