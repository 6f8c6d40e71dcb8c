"""A project folder: `project.toml` naming the project's files, and loading them with cross-checks.

project.toml::

    [project]
    name = "calibration"
    observation_sigma_px = 0.5     # sigma of measurements whose sigma_px is empty or absent
    exposure_time_sigma_s = 0.002  # optional: camera trigger jitter, 1-sigma of images.csv times

    [files]                        # paths relative to the folder; trajectory and the rest optional
    field = "field.toml"
    control_points = "control_points.csv"
    cameras = "cameras.json"
    images = "images.csv"
    observations = "observations.csv"
    trajectory = "trajectory.csv"
    trajectory_cov = "trajectory_cov.npz"  # the smoother's error chain (default: beside trajectory)
    eop = "eop.csv"
    imu = "imu.csv"                # raw navigation data the trajectory was made from (for mmsba nav)
    gnss = "gnss.pos"
    nav_config = "nav.toml"
    position_priors = "position_priors.csv"  # per-image projection-centre priors (EXIF GPS), no trajectory

Loading checks references: every image's camera must be in cameras.json, every measurement's image
in images.csv, every eop row's image in images.csv. Measured points that are not in
control_points.csv are tie points (counted, not an error).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mmsba.io.atomic import write_text
from mmsba.io.cameras import CameraModel, read_cameras, write_cameras
from mmsba.io.control_points import (
    ControlPoints,
    Field,
    read_control_points,
    read_field,
    write_control_points,
    write_field,
)
from mmsba.io.eop import EOPTable, read_eop, write_eop
from mmsba.io.errors import InputError, load_toml
from mmsba.io.images import (
    Images,
    Observations,
    read_images,
    read_observations,
    write_images,
    write_observations,
)
from mmsba.io.position_priors import PositionPriors, read_position_priors, write_position_priors
from mmsba.io.trajectory import TrajectoryTable, read_trajectory, write_trajectory
from mmsba.io.trajectory_cov import TrajectoryCovariance, read_trajectory_cov, sidecar_path, write_trajectory_cov

REQUIRED = ("field", "control_points", "cameras", "images", "observations")
OPTIONAL = ("trajectory", "trajectory_cov", "eop", "imu", "gnss", "nav_config", "position_priors")
#: files named in [files] that load_project does not read (raw data for other commands)
RAW = ("imu", "gnss", "nav_config")
DEFAULT_FILES = {"field": "field.toml", "control_points": "control_points.csv", "cameras": "cameras.json",
                 "images": "images.csv", "observations": "observations.csv",
                 "trajectory": "trajectory.csv", "trajectory_cov": "trajectory_cov.npz", "eop": "eop.csv",
                 "imu": "imu.csv", "gnss": "gnss.pos", "nav_config": "nav.toml",
                 "position_priors": "position_priors.csv"}


@dataclass
class Project:
    """Everything a project folder holds, in memory (mapping-frame metres, radians, GPS seconds)."""

    name: str
    field: Field
    control_points: ControlPoints
    cameras: dict[str, CameraModel]
    images: Images
    observations: Observations
    trajectory: TrajectoryTable | None = None
    eop: EOPTable | None = None
    observation_sigma_px: float = 0.5
    folder: Path | None = None
    meta: dict = field(default_factory=dict)
    #: the trajectory's error chain (trajectory_cov.npz), when the trajectory came with one
    trajectory_cov: TrajectoryCovariance | None = None
    #: 1-sigma of the images' exposure times (camera trigger jitter), s
    exposure_time_sigma_s: float = 0.0
    #: per-image projection-centre priors (position_priors.csv), for a project without a trajectory
    position_priors: PositionPriors | None = None

    def file(self, key: str) -> Path | None:
        """Path of a file named in project.toml's [files] (e.g. "imu", "gnss", "nav_config"), or None."""
        files = self.meta.get("files", {})
        if self.folder is None or key not in files:
            return None
        return self.folder / files[key]

    def sigma_px(self) -> np.ndarray:
        """Per-measurement sigma (px), the project default where the file gave none."""
        s = self.observations.sigma_px
        return np.where(np.isfinite(s), s, self.observation_sigma_px)

    def tie_point_ids(self) -> list[str]:
        known = set(self.control_points.ids)
        return sorted({p for p in self.observations.point_ids if p not in known})


def _check_refs(path: Path, values: list[str], known, lines, column: str, what: str) -> None:
    known = set(known)
    for i, v in enumerate(values):
        if v not in known:
            line = lines[i] if lines is not None else None
            raise InputError(path, f"unknown {what} '{v}'", line, column)


def _check_pixels(path: Path, obs: Observations, images: Images, cameras: dict[str, CameraModel]) -> None:
    """Every measurement inside its camera's image (0 … width, 0 … height px)."""
    idx = images.index()
    size = {c: (m.width, m.height) for c, m in cameras.items()}
    wh = np.array([size[images.camera_ids[idx[i]]] for i in obs.image_ids], float).reshape(-1, 2)
    bad = np.flatnonzero(((obs.xy < 0) | (obs.xy > wh)).any(1))
    if bad.size:
        k = int(bad[0])
        col = "x" if not 0 <= obs.xy[k, 0] <= wh[k, 0] else "y"
        raise InputError(path, f"measurement ({obs.xy[k, 0]:.6g}, {obs.xy[k, 1]:.6g}) px of '{obs.point_ids[k]}' "
                         f"lies outside image '{obs.image_ids[k]}' ({wh[k, 0]:.0f} x {wh[k, 1]:.0f} px); "
                         f"{bad.size} measurement(s) so", obs.lines[k] if obs.lines else None, col)


def load_project(folder: str | Path) -> Project:
    """Load and cross-check a project folder (see the module docstring); every problem is an InputError
    naming the file, line and field."""
    from mmsba.io.errors import read_text, toml_key_line
    from mmsba.io.plausibility import check_point_distances

    folder = Path(folder)
    toml_path = folder / "project.toml"
    if not toml_path.is_file():
        raise InputError(toml_path, "file not found (a project folder needs a project.toml)")
    meta = load_toml(toml_path)
    text = read_text(toml_path)
    files = meta.get("files", {})
    if not isinstance(files, dict):
        raise InputError(toml_path, "[files] must be a table", toml_key_line(text, "files"), column="files")
    unknown = set(files) - set(REQUIRED) - set(OPTIONAL)
    if unknown:
        raise InputError(toml_path, f"unknown file key(s) {', '.join(sorted(unknown))}",
                         toml_key_line(text, sorted(unknown)[0]), column="files")
    for k, v in files.items():
        if not isinstance(v, str) or not v.strip():
            raise InputError(toml_path, f"files.{k} must be a file name, got {v!r}", toml_key_line(text, k),
                             column=f"files.{k}")
    paths = {k: folder / files.get(k, DEFAULT_FILES[k]) for k in REQUIRED}
    for k in OPTIONAL:
        if k in files and k not in RAW:
            paths[k] = folder / files[k]
    info = meta.get("project", {})
    if not isinstance(info, dict):
        raise InputError(toml_path, "[project] must be a table", toml_key_line(text, "project"), column="project")
    sigma_px = info.get("observation_sigma_px", 0.5)
    if (not isinstance(sigma_px, (int, float)) or isinstance(sigma_px, bool) or not np.isfinite(sigma_px)
            or sigma_px <= 0):
        raise InputError(toml_path, f"observation_sigma_px must be a positive number, got {sigma_px!r}",
                         toml_key_line(text, "observation_sigma_px"), column="project.observation_sigma_px")
    name = info.get("name", folder.name)
    if not isinstance(name, str):
        raise InputError(toml_path, f"name must be a string, got {name!r}", toml_key_line(text, "name"),
                         column="project.name")
    cameras = read_cameras(paths["cameras"])
    images = read_images(paths["images"])
    _check_refs(paths["images"], images.camera_ids, cameras, images.lines, "camera_id", "camera")
    obs = read_observations(paths["observations"])
    _check_refs(paths["observations"], obs.image_ids, images.ids, obs.lines, "image_id", "image")
    _check_pixels(paths["observations"], obs, images, cameras)
    jitter = info.get("exposure_time_sigma_s", 0.0)
    if not isinstance(jitter, (int, float)) or jitter < 0:
        raise InputError(toml_path, f"exposure_time_sigma_s must be a number >= 0, got {jitter!r}",
                         column="project.exposure_time_sigma_s")
    traj_cov = None
    if "trajectory_cov" in paths:
        traj_cov = read_trajectory_cov(paths["trajectory_cov"])
    elif "trajectory" in paths and sidecar_path(paths["trajectory"]).is_file():
        traj_cov = read_trajectory_cov(sidecar_path(paths["trajectory"]))
    eop = read_eop(paths["eop"]) if "eop" in paths else None
    if eop is not None:
        _check_refs(paths["eop"], eop.image_ids, images.ids, eop.lines, "image_id", "image")
    priors = read_position_priors(paths["position_priors"]) if "position_priors" in paths else None
    if priors is not None:
        _check_refs(paths["position_priors"], priors.image_ids, images.ids, priors.lines, "image_id", "image")
    project = Project(
        name=name,
        field=read_field(paths["field"]),
        control_points=read_control_points(paths["control_points"]),
        cameras=cameras, images=images, observations=obs,
        trajectory=read_trajectory(paths["trajectory"]) if "trajectory" in paths else None,
        eop=eop, observation_sigma_px=float(sigma_px), folder=folder, meta=meta,
        trajectory_cov=traj_cov, exposure_time_sigma_s=float(jitter), position_priors=priors,
    )
    check_point_distances(project, paths["control_points"])
    return project


def with_trajectory(project: Project, trajectory_csv: str | Path) -> Project:
    """The project with another trajectory: ``trajectory_csv`` and its error chain beside it
    (:func:`mmsba.io.trajectory_cov.sidecar_path`), when there is one (else no chain)."""
    from dataclasses import replace

    p = Path(trajectory_csv)
    side = sidecar_path(p)
    return replace(project, trajectory=read_trajectory(p),
                   trajectory_cov=read_trajectory_cov(side) if side.is_file() else None)


def save_project(folder: str | Path, project: Project, extra: dict | None = None,
                 extra_files: dict[str, str] | None = None) -> Path:
    """Write every part of ``project`` into ``folder`` with a project.toml naming them; ``extra_files``
    (key -> relative path, keys of :data:`OPTIONAL`) are named too (the caller writes them)."""
    import tomli_w

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = {k: DEFAULT_FILES[k] for k in REQUIRED}
    write_field(folder / files["field"], project.field)
    write_control_points(folder / files["control_points"], project.control_points)
    write_cameras(folder / files["cameras"], project.cameras)
    write_images(folder / files["images"], project.images)
    write_observations(folder / files["observations"], project.observations)
    if project.trajectory is not None:
        files["trajectory"] = DEFAULT_FILES["trajectory"]
        write_trajectory(folder / files["trajectory"], project.trajectory)
    if project.trajectory_cov is not None:
        files["trajectory_cov"] = DEFAULT_FILES["trajectory_cov"]
        write_trajectory_cov(folder / files["trajectory_cov"], project.trajectory_cov)
    if project.eop is not None:
        files["eop"] = DEFAULT_FILES["eop"]
        write_eop(folder / files["eop"], project.eop)
    if project.position_priors is not None:
        files["position_priors"] = DEFAULT_FILES["position_priors"]
        write_position_priors(folder / files["position_priors"], project.position_priors)
    for k, v in (extra_files or {}).items():
        if k not in OPTIONAL:
            raise ValueError(f"unknown project file key {k!r}")
        files[k] = v
    info = {"name": project.name, "observation_sigma_px": project.observation_sigma_px}
    if project.exposure_time_sigma_s > 0:
        info["exposure_time_sigma_s"] = project.exposure_time_sigma_s
    meta = {"project": info, "files": files}
    if extra:
        meta |= extra
    write_text(folder / "project.toml", tomli_w.dumps(meta))
    return folder
