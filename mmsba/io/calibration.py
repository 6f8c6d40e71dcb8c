"""System calibration (`calibration.json`): per camera the lever arm and boresight, with sigmas.

::

    {"method": "two-step", "frame": "...",
     "cameras": {"cam1": {
        "lever_arm_m": [x, y, z],              # camera projection centre in the body frame (FRD)
        "lever_arm_sigma_m": [sx, sy, sz],
        "boresight_opk_deg": [omega, phi, kappa],   # body_from_photo = Rx(omega) Ry(phi) Rz(kappa)
        "boresight_sigma_deg": [so, sp, sk],
        "body_from_cam_quat_xyzw": [qx, qy, qz, qw],
        "covariance": 6x6 over (x, y, z [m], omega, phi, kappa [rad])   # optional
     }},
     "cross_covariance": [{"cameras": ["cam1", "cam2"], "covariance": 6x6}, ...]}   # optional

Inside: ``CameraCalibration.body_from_cam`` (Rigid3) and the covariance in m and rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.geometry.rigid import Rigid3, body_from_cam_from_calibration, calibration_from_body_from_cam
from mmsba.io.atomic import write_json
from mmsba.io.errors import InputError, load_json

FRAME_NOTE = ("lever arm: camera projection centre in the IMU body frame (x forward, y right, z down), m; "
              "boresight: body_from_photo = Rx(omega) Ry(phi) Rz(kappa), deg; quaternion of body_from_cam")


@dataclass
class CameraCalibration:
    """Lever arm (m) and boresight of one camera; ``covariance`` 6x6 over (x, y, z, omega, phi, kappa)
    in m and rad, or None when unknown."""

    body_from_cam: Rigid3
    covariance: np.ndarray | None = None

    @property
    def lever_arm(self) -> np.ndarray:
        return self.body_from_cam.t

    @property
    def boresight_opk(self) -> np.ndarray:
        """body_from_photo omega, phi, kappa (rad)."""
        return calibration_from_body_from_cam(self.body_from_cam)[1]

    @property
    def sigma(self) -> np.ndarray | None:
        return None if self.covariance is None else np.sqrt(np.diag(self.covariance))


@dataclass
class SystemCalibration:
    """Every camera's calibration; ``cross`` holds the 6x6 covariances between two cameras' parameter
    vectors (``(a, b)`` with a before b in ``cameras``' order): calibrations from one trajectory share its
    errors, so they are not independent."""

    cameras: dict[str, CameraCalibration]
    method: str = ""
    meta: dict = field(default_factory=dict)
    cross: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)

    def cross_covariance(self, a: str, b: str) -> np.ndarray | None:
        """Cov(x_a, x_b) (6x6, m and rad) or None when unknown."""
        if (a, b) in self.cross:
            return self.cross[(a, b)]
        if (b, a) in self.cross:
            return self.cross[(b, a)].T
        return None


def write_calibration(path: str | Path, cal: SystemCalibration) -> None:
    cams = {}
    for cid, c in cal.cameras.items():
        lever, opk = calibration_from_body_from_cam(c.body_from_cam)
        d = {"lever_arm_m": lever.tolist(), "boresight_opk_deg": np.degrees(opk).tolist(),
             "body_from_cam_quat_xyzw": c.body_from_cam.quat_xyzw.tolist()}
        if c.covariance is not None:
            s = c.sigma
            d["lever_arm_sigma_m"] = s[:3].tolist()
            d["boresight_sigma_deg"] = np.degrees(s[3:]).tolist()
            d["covariance"] = np.asarray(c.covariance).tolist()
        cams[cid] = d
    data = {"method": cal.method, "frame": FRAME_NOTE, **cal.meta, "cameras": cams}
    if cal.cross:
        data["cross_covariance"] = [{"cameras": [a, b], "covariance": np.asarray(c).tolist()}
                                    for (a, b), c in cal.cross.items()]
    write_json(path, data)


def _vec(path, cid, d, key, n=3):
    v = d.get(key)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) for x in v):
        raise InputError(path, f"camera '{cid}': {key} must be {n} numbers", None, key)
    return np.asarray(v, float)


def read_calibration(path: str | Path) -> SystemCalibration:
    path = Path(path)
    data = load_json(path)
    cams_in = data.get("cameras") if isinstance(data, dict) else None
    if not isinstance(cams_in, dict) or not cams_in:
        raise InputError(path, "expected an object with a non-empty 'cameras' object", 1, "cameras")
    cams = {}
    for cid, d in cams_in.items():
        if not isinstance(d, dict):
            raise InputError(path, f"camera '{cid}' must be an object", None, cid)
        lever = _vec(path, cid, d, "lever_arm_m")
        opk = np.radians(_vec(path, cid, d, "boresight_opk_deg"))
        cov = None
        if "covariance" in d:
            cov = np.asarray(d["covariance"], float)
            if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
                raise InputError(path, f"camera '{cid}': covariance must be 6x6 finite numbers", None, "covariance")
        elif "lever_arm_sigma_m" in d and "boresight_sigma_deg" in d:
            s = np.concatenate([_vec(path, cid, d, "lever_arm_sigma_m"),
                                np.radians(_vec(path, cid, d, "boresight_sigma_deg"))])
            cov = np.diag(s**2)
        cams[cid] = CameraCalibration(body_from_cam_from_calibration(lever, *opk), cov)
    cross = {}
    for k, item in enumerate(data.get("cross_covariance", [])):
        pair, cov = item.get("cameras"), np.asarray(item.get("covariance"), float)
        if not (isinstance(pair, list) and len(pair) == 2 and all(c in cams for c in pair)) or cov.shape != (6, 6):
            raise InputError(path, f"cross_covariance[{k}]: needs two known cameras and a 6x6 covariance",
                             None, "cross_covariance")
        cross[(pair[0], pair[1])] = cov
    meta = {k: v for k, v in data.items() if k not in ("cameras", "method", "frame", "cross_covariance")}
    return SystemCalibration(cams, str(data.get("method", "")), meta, cross)
