"""A stand-in system calibration for development, tests and the demo until a real one is at hand:
the simulator's true ``body_from_cam`` disturbed by errors drawn from stated sigmas, written with
those sigmas as calibration.json (the same file the lever-arm/boresight calibration writes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import body_from_cam_from_calibration, calibration_from_body_from_cam
from mmsba.io.calibration import CameraCalibration, SystemCalibration, read_calibration, write_calibration


def stand_in_calibration(truth: SystemCalibration, sigma_lever_m: float = 0.01, sigma_boresight_deg: float = 0.02,
                         seed: int | None = 0) -> SystemCalibration:
    """Disturb every camera's lever arm (m) and boresight omega, phi, kappa (rad) by Gaussian errors of
    the given sigmas (``seed = None``: no disturbance) and attach the diagonal covariance."""
    sig = np.array([sigma_lever_m] * 3 + [np.radians(sigma_boresight_deg)] * 3)
    rng = None if seed is None else np.random.default_rng(seed)
    cams = {}
    for cid, c in truth.cameras.items():
        lever, opk = calibration_from_body_from_cam(c.body_from_cam)
        q = np.concatenate([lever, opk])
        if rng is not None:
            q = q + rng.normal(0.0, sig)
        cams[cid] = CameraCalibration(body_from_cam_from_calibration(q[:3], *q[3:]), np.diag(sig**2))
    meta = {"note": f"stand-in: truth disturbed by sigma {sigma_lever_m} m, {sigma_boresight_deg} deg "
                    f"(seed {seed})"}
    return SystemCalibration(cams, "stand-in", meta)


def write_stand_in_calibration(truth_path: str | Path, out_path: str | Path, **kwargs) -> Path:
    """Read a truth calibration.json, write its stand-in (see :func:`stand_in_calibration`) to ``out_path``."""
    write_calibration(out_path, stand_in_calibration(read_calibration(truth_path), **kwargs))
    return Path(out_path)
