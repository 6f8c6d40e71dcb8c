"""The paper's two-step calibration, Eq. (2)/(3): from bundle-adjusted EOPs and the INS/GNSS pose
interpolated at each exposure, per image

    r_bc^b = R_M^b (r_oc^M - r_ob^M),    R_c^b = R_M^b R_c^M,

i.e. body_from_cam = world_from_body(t)^-1 * world_from_cam, with the EOP and trajectory covariances
propagated to first order; then per camera a generalised-least-squares mean on SO(3) x R^3.

Error model of the mean: EOP errors correlated between images as the field adjustment's joint
covariance says (``eop_cov.npz`` beside eop.csv, :mod:`mmsba.io.eop_cov`: shared control and tie points,
shared intrinsics) when there is one, else independent between images with each image's full 6×6
(eop.csv's covariance columns, or its sigmas); trajectory errors correlated between
exposures as the navigation smoother's error chain says (``trajectory_cov.npz``, the joint 6×6-per-
exposure covariance through :func:`mmsba.georef.poses.chain_parameter_covariance`) when the project has
one, else as an assumed first-order Gauss–Markov process, exp(-|dt| / tau) per component with
``tau_pos_s`` / ``tau_att_s`` (the fallback; :attr:`TrajectoryErrors.source` says which). The
mean's covariance is scaled up (never down) by the a-posteriori variance factor when the images
scatter more than their covariances say. Outliers (chi-square test of an image's 6-vector against
the mean, 99.9 %) are reported and left out, one at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3, calibration_from_body_from_cam
from mmsba.geometry.rotations import CAM_FROM_PHOTO, exp_so3, log_so3, mean_rotation, opk_to_matrix
from mmsba.georef.poses import chain_parameter_covariance
from mmsba.io.calibration import CameraCalibration, SystemCalibration
from mmsba.io.eop import EOPTable
from mmsba.io.eop_cov import EOPJointCovariance
from mmsba.io.images import Images
from mmsba.io.trajectory_cov import TrajectoryCovariance
from mmsba.stats import chi2_quantile, chi2_sf
from mmsba.trajectory import Trajectory


@dataclass
class TwoStepOptions:
    tau_pos_s: float = 30.0
    tau_att_s: float = 60.0
    outlier_probability: float = 0.999
    max_gap_s: float = 1.0
    spread_alpha: float = 0.001  # significance of the chi-square test of the per-image spread (a warning)
    #: use the trajectory's error chain (trajectory_cov.npz) when the project has one; False forces the tau fallback
    use_trajectory_chain: bool = True
    #: use the EOPs' joint covariance between images (eop_cov.npz beside eop.csv) when there is one; False
    #: treats the EOP errors as independent between images (each image's full 6×6 still used)
    use_eop_joint: bool = True


@dataclass
class ImageCalibration:
    """Per-image body_from_cam with its 6x6 covariance over (lever x, y, z [m], rotation vector [rad])
    split into the EOP part and the trajectory part (they are propagated separately)."""

    image_id: str
    camera_id: str
    time: float
    body_from_cam: Rigid3
    jac_traj: np.ndarray  # d(lever, rotvec) / d(E, N, U, roll, pitch, heading)
    cov_eop: np.ndarray
    traj_sigma: np.ndarray  # (6,)
    exposure: int = -1  # index into TrajectoryErrors.times
    jac_eop: np.ndarray | None = None  # d(lever, rotvec) / d(X, Y, Z, omega, phi, kappa)
    eop_row: int = -1  # row of the image in the EOP table (and its joint covariance)


#: where the trajectory-error correlation between exposures comes from
SOURCE_CHAIN, SOURCE_GAUSS_MARKOV = "smoother chain", "gauss-markov"


@dataclass
class TrajectoryErrors:
    """Covariance of the trajectory parameters (E, N, U m; roll, pitch, heading rad) between exposures:
    ``cov`` (6K, 6K) over the exposures at ``times`` (K,) GPS s from the smoother's chain, or None for
    the Gauss–Markov fallback with ``tau_pos_s`` / ``tau_att_s`` and the trajectory.csv sigmas."""

    source: str
    times: np.ndarray
    cov: np.ndarray | None = None
    tau_pos_s: float = 30.0
    tau_att_s: float = 60.0
    chain_file: str | None = None

    def describe(self) -> dict:
        if self.cov is not None:
            return {"source": self.source, "chain": self.chain_file, "exposures": len(self.times)}
        return {"source": self.source, "tau_pos_s": self.tau_pos_s, "tau_att_s": self.tau_att_s,
                "exposures": len(self.times)}


@dataclass
class CameraResult:
    camera_id: str
    calibration: CameraCalibration
    n_images: int
    spread_lever_m: np.ndarray  # per-image STD of the lever arm (Table 2)
    spread_opk_rad: np.ndarray  # per-image STD of omega, phi, kappa (Table 2)
    variance_factor: float
    outliers: list[tuple[str, float]] = field(default_factory=list)  # (image id, test statistic)
    per_image: list[ImageCalibration] = field(default_factory=list)
    used: np.ndarray | None = None
    gain: np.ndarray | None = None  # (6, 6n): the mean's linear map from the used images' vectors
    scale: float = 1.0  # variance factor applied to the mean's covariance
    to_opk: np.ndarray | None = None  # (6, 6): (lever, rotvec) → (lever, omega, phi, kappa)
    spread: dict = field(default_factory=dict)  # chi-square test of the spread against the sigmas (spread_test)
    #: per-image STD of the small rotation about the camera's own x, y, z axes (Table 2 without gimbal lock):
    #: RMS of log(R_mean^T R_i) over the used images, with the n / (n - 1) correction, rad
    spread_rot_cam_rad: np.ndarray | None = None


def _body_from_cam(x: np.ndarray, traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (2)/(3) for (N, 12) rows of (X, Y, Z, omega, phi, kappa, E, N, U, roll, pitch, heading):
    returns lever arms (N, 3) and R_body_from_cam (N, 3, 3)."""
    R_wc = opk_to_matrix(x[:, 3], x[:, 4], x[:, 5]) @ CAM_FROM_PHOTO
    R_bw = np.swapaxes(traj.world_from_body_at(x[:, 6:9], x[:, 9:12]), -1, -2)
    return np.einsum("nij,nj->ni", R_bw, x[:, :3] - x[:, 6:9]), R_bw @ R_wc


def per_image(eop: EOPTable, eop_cov: np.ndarray, images: Images, traj: Trajectory,
              chain: TrajectoryCovariance | None = None, opts: TwoStepOptions | None = None,
              ) -> tuple[list[ImageCalibration], TrajectoryErrors]:
    """Eq. (2)/(3) for every image that has an EOP; ``eop_cov`` (N, 6, 6) over X, Y, Z, omega, phi, kappa.
    Jacobians by central differences over all images at once. Returns the images and their exposures'
    trajectory errors (from ``chain`` when given, else the Gauss–Markov fallback of ``opts``)."""
    opts = opts or TwoStepOptions()
    img_idx = images.index()
    rows = [img_idx[i] for i in eop.image_ids]
    times = images.time[rows]
    pose = traj.interpolate(times, eop.image_ids)
    etimes, exposure = np.unique(times, return_inverse=True)
    if chain is not None:
        first = np.array([np.flatnonzero(exposure == k)[0] for k in range(len(etimes))])
        cov = chain_parameter_covariance(chain, traj, etimes, pose.position[first], pose.rpy[first])
        errs = TrajectoryErrors(SOURCE_CHAIN, etimes, cov, chain_file=chain.source or "trajectory_cov.npz")
    else:
        errs = TrajectoryErrors(SOURCE_GAUSS_MARKOV, etimes, None, opts.tau_pos_s, opts.tau_att_s)
    if chain is None and pose.sigma is None:
        raise ValueError("the trajectory has no sigma columns: the two-step calibration needs them")
    x0 = np.hstack([eop.center, eop.opk, pose.position, pose.rpy])
    lever0, R0 = _body_from_cam(x0, traj)
    R0T = np.swapaxes(R0, -1, -2)
    steps = np.array([1e-4] * 3 + [1e-6] * 3 + [1e-4] * 3 + [1e-6] * 3)
    J = np.empty((len(x0), 6, 12))
    for j in range(12):
        d = np.zeros(12)
        d[j] = steps[j]
        (lp, Rp), (lm, Rm) = _body_from_cam(x0 + d, traj), _body_from_cam(x0 - d, traj)
        J[:, :3, j] = (lp - lm) / (2 * steps[j])
        J[:, 3:, j] = (log_so3(R0T @ Rp) - log_so3(R0T @ Rm)) / (2 * steps[j])
    cov_eop = J[:, :, :6] @ eop_cov @ np.swapaxes(J[:, :, :6], -1, -2)
    sigma = pose.sigma if pose.sigma is not None else np.full((len(times), 6), np.nan)
    return [ImageCalibration(img, images.camera_ids[rows[k]], float(times[k]), Rigid3(R0[k], lever0[k]),
                             J[k, :, 6:], cov_eop[k], sigma[k], int(exposure[k]), J[k, :, :6], k)
            for k, img in enumerate(eop.image_ids)], errs


def _vec(p: Rigid3, R_ref: np.ndarray) -> np.ndarray:
    return np.concatenate([p.t, log_so3(R_ref.T @ p.R)])


def _traj_cov(a: list[ImageCalibration], b: list[ImageCalibration], errs: TrajectoryErrors) -> np.ndarray:
    """Trajectory-error covariance (6n_a, 6n_b) between the (lever, rotvec) vectors of two image sets:
    J_i S_ij J_j^T with S_ij the chain's covariance of the two exposures' trajectory parameters, or
    (fallback) S_ij = diag(sigma_i) rho(t_i - t_j) diag(sigma_j), rho = exp(-|dt| / tau)."""
    if errs.cov is not None:
        ia = (6 * np.array([it.exposure for it in a])[:, None] + np.arange(6)).ravel()
        ib = (6 * np.array([it.exposure for it in b])[:, None] + np.arange(6)).ravel()
        S = errs.cov[np.ix_(ia, ib)].reshape(len(a), 6, len(b), 6)
        Ja, Jb = np.stack([it.jac_traj for it in a]), np.stack([it.jac_traj for it in b])
        return np.einsum("iak,ikjl,jbl->iajb", Ja, S, Jb, optimize=True).reshape(6 * len(a), 6 * len(b))
    ta, tb = np.array([it.time for it in a]), np.array([it.time for it in b])
    dt = np.abs(ta[:, None] - tb[None, :])
    rho = np.empty((len(a), len(b), 6))
    rho[..., :3] = np.exp(-dt / errs.tau_pos_s)[..., None]
    rho[..., 3:] = np.exp(-dt / errs.tau_att_s)[..., None]
    JSa = np.stack([it.jac_traj * it.traj_sigma for it in a])  # (n, 6, 6): J diag(sigma)
    JSb = np.stack([it.jac_traj * it.traj_sigma for it in b])
    return np.einsum("iak,ijk,jbk->iajb", JSa, rho, JSb).reshape(6 * len(a), 6 * len(b))


def _eop_cov(a: list[ImageCalibration], b: list[ImageCalibration], joint: EOPJointCovariance | None) -> np.ndarray:
    """EOP-error covariance (6n_a, 6n_b) between the (lever, rotvec) vectors of two image sets:
    J_i Cov(EOP_i, EOP_j) J_jᵀ from the joint covariance, or (without one) the per-image blocks only."""
    if joint is None:
        out = np.zeros((6 * len(a), 6 * len(b)))
        pos = {id(it): j for j, it in enumerate(b)}
        for i, it in enumerate(a):
            if (j := pos.get(id(it))) is not None:
                out[6 * i:6 * i + 6, 6 * j:6 * j + 6] = it.cov_eop
        return out
    S = joint.block([it.eop_row for it in a], [it.eop_row for it in b]).reshape(len(a), 6, len(b), 6)
    Ja, Jb = np.stack([it.jac_eop for it in a]), np.stack([it.jac_eop for it in b])
    return np.einsum("iak,ikjl,jbl->iajb", Ja, S, Jb, optimize=True).reshape(6 * len(a), 6 * len(b))


def _joint_cov(items: list[ImageCalibration], R_ref: np.ndarray, errs: TrajectoryErrors,
               joint: EOPJointCovariance | None = None) -> np.ndarray:
    """Covariance (6n, 6n) of the stacked per-image (lever, rotvec about R_ref) vectors: trajectory
    errors plus EOP errors (correlated between images when ``joint`` is given).

    Each image's Jacobians are about its own rotation; the per-image rotations differ from R_ref by
    hundredths of a degree, so using them about R_ref is exact to first order."""
    C = _traj_cov(items, items, errs) + _eop_cov(items, items, joint)
    return 0.5 * (C + C.T)


def principal_point_rotation_cov(fx: float, fy: float, cov_cxcy: np.ndarray) -> np.ndarray:
    """Rotation-vector covariance (camera frame, rad²) equivalent to a principal-point covariance (px²):
    a shift of (cx, cy) turns every ray of the camera by (dcy / fy about x, -dcx / fx about y). It is
    common to all images of the camera, so the per-image EOPs do not average it out."""
    J = np.array([[0.0, 1.0 / fy], [-1.0 / fx, 0.0], [0.0, 0.0]])
    return J @ np.asarray(cov_cxcy, float) @ J.T


def calibrate_camera(items: list[ImageCalibration], opts: TwoStepOptions,
                     common_rotation_cov: np.ndarray | None = None, errs: TrajectoryErrors | None = None,
                     eop_joint: EOPJointCovariance | None = None) -> CameraResult:
    """GLS mean of one camera's per-image body_from_cam, with outlier rejection; ``errs``: the
    exposures' trajectory errors (default: the Gauss–Markov fallback of ``opts``); ``eop_joint``: the
    EOPs' joint covariance (rows ``ImageCalibration.eop_row``; default: EOP errors independent between images).

    ``common_rotation_cov`` (3x3, camera-frame rotation vector, rad²): an error shared by all images of
    the camera (e.g. from its principal point, :func:`principal_point_rotation_cov`), added to the mean."""
    if errs is None:
        errs = TrajectoryErrors(SOURCE_GAUSS_MARKOV, np.unique([it.time for it in items]), None, opts.tau_pos_s,
                                opts.tau_att_s)
    used = np.ones(len(items), bool)
    outliers: list[tuple[str, float]] = []
    while True:
        sel = [it for it, u in zip(items, used, strict=True) if u]
        n = len(sel)
        if n < 2:
            raise ValueError(f"camera {items[0].camera_id}: fewer than 2 usable images")
        R_ref = mean_rotation(np.stack([it.body_from_cam.R for it in sel]))
        x = np.concatenate([_vec(it.body_from_cam, R_ref) for it in sel])
        C = _joint_cov(sel, R_ref, errs, eop_joint)
        A = np.tile(np.eye(6), (n, 1))
        Ci = np.linalg.inv(C)
        N = A.T @ Ci @ A
        cov_mean = np.linalg.inv(N)
        mean = cov_mean @ A.T @ Ci @ x
        r = x - A @ mean
        dof = 6 * (n - 1)
        vf = float(r @ Ci @ r / dof)
        # per-image test: residual against its own covariance minus the mean's (scaled if vf > 1)
        scale = max(vf, 1.0)
        stats = np.empty(n)
        for i in range(n):
            Qi = (C[6 * i:6 * i + 6, 6 * i:6 * i + 6] - cov_mean) * scale
            ri = r[6 * i:6 * i + 6]
            stats[i] = ri @ np.linalg.solve(Qi, ri)
        worst = int(np.argmax(stats))
        if stats[worst] > chi2_quantile(opts.outlier_probability, 6) and n > 3:
            idx = np.flatnonzero(used)[worst]
            outliers.append((items[idx].image_id, float(stats[worst])))
            used[idx] = False
            continue
        break
    R_mean = R_ref @ exp_so3(mean[3:])
    bfc = Rigid3(R_mean, mean[:3])
    cov_vec = cov_mean * max(vf, 1.0)
    if common_rotation_cov is not None:
        cov_vec[3:, 3:] += common_rotation_cov
    # (lever, rotvec) → (lever, body_from_photo omega, phi, kappa)
    J = np.eye(6)
    opk0 = calibration_from_body_from_cam(bfc)[1]
    for j in range(3):
        d = np.zeros(3)
        d[j] = 1e-6
        J[3:, 3 + j] = (calibration_from_body_from_cam(Rigid3(R_mean @ exp_so3(d), bfc.t))[1]
                        - calibration_from_body_from_cam(Rigid3(R_mean @ exp_so3(-d), bfc.t))[1]) / 2e-6
    cov = J @ cov_vec @ J.T
    levers = np.array([it.body_from_cam.t for it in sel])
    opks = np.array([calibration_from_body_from_cam(it.body_from_cam)[1] for it in sel])
    d_opk = (opks - opk0 + np.pi) % (2 * np.pi) - np.pi
    d_rot = log_so3(R_mean.T @ np.stack([it.body_from_cam.R for it in sel]))  # camera axes (right perturbation)
    return CameraResult(items[0].camera_id, CameraCalibration(bfc, cov), n, levers.std(axis=0, ddof=1),
                        np.sqrt(np.mean(d_opk**2, axis=0) * n / (n - 1)), vf, outliers, items, used,
                        cov_mean @ A.T @ Ci, max(vf, 1.0), J, spread_test(r, C, dof, opts.spread_alpha),
                        np.sqrt(np.mean(d_rot**2, axis=0) * n / (n - 1)))


def spread_test(r: np.ndarray, C: np.ndarray, dof: int, alpha: float) -> dict:
    """Chi-square test of the per-image residuals ``r`` (6n: lever m, rotation vector rad, about the mean)
    against their joint covariance ``C``: ``T = r^T C^-1 r ~ chi2(dof)`` when the images scatter as their
    sigmas say. ``ratio`` = sqrt(T / dof): how many times their sigmas the images disagree (1 = as stated);
    ``axis_ratio``: the same per component (lever x, y, z, rotation x, y, z, each against its own variance)."""
    T = float(r @ np.linalg.solve(C, r))
    per = (r.reshape(-1, 6) ** 2 / np.diag(C).reshape(-1, 6)).mean(axis=0)
    return {"T": T, "dof": int(dof), "p_value": float(chi2_sf(T, dof)), "alpha": alpha,
            "passed": bool(chi2_sf(T, dof) >= alpha), "ratio": float(np.sqrt(T / dof)),
            "axis_ratio": np.sqrt(per).tolist(), "axes": ["lever_x", "lever_y", "lever_z", "rot_x", "rot_y", "rot_z"]}


def two_step(eop: EOPTable, images: Images, traj: Trajectory, eop_cov: np.ndarray | None = None,
             opts: TwoStepOptions | None = None, common_rotation_cov: dict[str, np.ndarray] | None = None,
             chain: TrajectoryCovariance | None = None, eop_joint: EOPJointCovariance | None = None,
             ) -> tuple[SystemCalibration, dict[str, CameraResult]]:
    """Two-step lever-arm/boresight calibration of every camera with images in ``eop``.

    ``eop_cov`` (N, 6, 6) over X, Y, Z (m), omega, phi, kappa (rad); default: ``eop.cov`` (eop.csv's
    covariance columns), else diagonal from ``eop.sigma`` (an error if none is given). ``eop_joint``: the
    EOPs' joint covariance between images (``eop_cov.npz``; every image of ``eop`` in it); with it the
    per-image blocks come from it and ``common_rotation_cov`` is not added (the joint covariance already
    holds the intrinsics' uncertainty, the principal point's included). ``common_rotation_cov``: per camera
    id, the rotation error all its images share (see :func:`principal_point_rotation_cov`); without it (and
    without ``eop_joint``) the boresight sigmas leave out the self-calibration's principal-point
    uncertainty. ``chain``: the trajectory's error chain (``project.trajectory_cov``); without it the
    exposures' trajectory errors correlate as the Gauss–Markov fallback of ``opts``.
    ``calibration.meta["trajectory_errors"]`` and ``["eop_errors"]`` say which models were used.
    """
    opts = opts or TwoStepOptions()
    if eop_joint is not None:
        idx = eop_joint.index()
        missing = [i for i in eop.image_ids if i not in idx]
        if missing:
            raise ValueError(f"{len(missing)} EOP image(s) not in the joint covariance, e.g. '{missing[0]}'")
        if list(eop_joint.image_ids) != list(eop.image_ids):
            eop_joint = eop_joint.subset(list(eop.image_ids))
        eop_cov = eop_joint.marginals()
        source = f"joint ({Path(eop_joint.source).name or 'eop_cov.npz'})"
        common_rotation_cov = None
    elif eop_cov is not None:
        source = "per-image 6x6 (given)"
    elif eop.cov is not None:
        eop_cov, source = eop.cov, "per-image 6x6 (eop.csv covariance columns)"
    elif eop.sigma is not None:
        eop_cov, source = eop.covariance(), "per-image sigmas (eop.csv, no correlations)"
    else:
        raise ValueError("the EOPs have no sigmas: the two-step calibration needs their precision")
    items, errs = per_image(eop, eop_cov, images, traj, chain, opts)
    results = {}
    for cam in sorted({it.camera_id for it in items}):
        results[cam] = calibrate_camera([it for it in items if it.camera_id == cam], opts,
                                        (common_rotation_cov or {}).get(cam), errs, eop_joint)
    eop_errors = {"source": source, "between_images": eop_joint is not None,
                  "principal_point_term": bool(common_rotation_cov)}
    cal = SystemCalibration({c: r.calibration for c, r in results.items()}, "two-step",
                            {"options": opts.__dict__, "trajectory_errors": errs.describe(),
                             "eop_errors": eop_errors},
                            _cross_covariances(results, errs, eop_joint))
    return cal, results


def _cross_covariances(results: dict[str, CameraResult], errs: TrajectoryErrors,
                       eop_joint: EOPJointCovariance | None = None) -> dict:
    """Cov(camera a, camera b) of the calibrations: their images share the trajectory's errors and, with
    the joint EOP covariance, the field points and intrinsics (without it EOP errors are independent between
    images and the principal point is each camera's own)."""
    cams = list(results)
    out = {}
    for i, a in enumerate(cams):
        ra = results[a]
        ia = [it for it, u in zip(ra.per_image, ra.used, strict=True) if u]
        for b in cams[i + 1:]:
            rb = results[b]
            ib = [it for it, u in zip(rb.per_image, rb.used, strict=True) if u]
            X = _traj_cov(ia, ib, errs)
            if eop_joint is not None:
                X = X + _eop_cov(ia, ib, eop_joint)
            cov_vec = np.sqrt(ra.scale * rb.scale) * ra.gain @ X @ rb.gain.T
            out[(a, b)] = ra.to_opk @ cov_vec @ rb.to_opk.T
    return out


def rotation_covariance(cal: CameraCalibration) -> np.ndarray:
    """3x3 covariance (rad²) of the boresight as a rotation vector in the camera frame (right perturbation
    of body_from_cam), from the calibration's omega-phi-kappa covariance through the analytic Jacobian
    (:func:`mmsba.geometry.rotations.opk_cov_to_rotvec_cov`; well defined at phi = ±90° too)."""
    return cal.rotation_covariance_cam


def predicted_dg_error(cal: CameraCalibration, distance_m: float) -> float:
    """3D RMS error (m) a calibration causes at a point ``distance_m`` along the camera's optical
    axis: lever-arm variance plus the boresight variance about the camera's x and y axes times D²."""
    C_rot = rotation_covariance(cal)
    return float(np.sqrt(np.trace(cal.covariance[:3, :3]) + distance_m**2 * (C_rot[0, 0] + C_rot[1, 1])))
