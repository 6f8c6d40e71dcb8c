"""The mission a planner predicts (``mission.toml``): rig, stations and rounds, POS grade, image noise,
control survey sigma and the object distances of the survey that will use the calibration.

::

    [mission]                       # the calibration mission of mmsba.sim.missions.calibration_mission
    rounds = 3                      # visits of every station (each with the headings turned further)
    stations = [[-12, -7], [0, -8]] # plan E, N (m) in the field's mapping frame; or
    station_count = 8               # that many stations on the default ellipse (13 m x 8 m semi-axes)
    headings_deg = [0, 90, 180, 270]
    settle_s = 2.0                  # standstill before and after each exposure (s)
    seed = 0                        # rig assembly tolerances, IMU noise draw of the filter's run
    [pos]
    source = "nav"                  # nav: raw IMU + GNSS through mmsba nav (its error chain) | error-model
    imu_grade = "navigation"        # navigation | tactical | mems
    imu_rate_hz = 100.0
    model = "filter"                # the POS error model of the plan (mmsba.plan.predict): filter | imu
    [images]
    noise_px = 0.5                  # image measurement sigma (px)
    [control]
    sigma_m = 0.02                  # optional: replaces the field's surveyed sigmas (m, every axis)
    [survey]
    distances_m = [3, 5, 7, 10, 15, 20]
    pos_from = "survey"             # the survey's POS: "survey" the navigation filter's median sigma at the
                                    # GNSS-fixed exposures of the default survey (mmsba simulate --scenario
                                    # survey, this IMU) | "mission" the calibration mission's median
    pos_sigma_m = [0.02, 0.02, 0.04]       # optional: the survey's POS sigmas E, N, U (m) and
    att_sigma_deg = [0.005, 0.005, 0.02]   # roll, pitch, heading (deg), over pos_from

Every key is optional; unknown keys, wrong types and out-of-range values are InputErrors naming the
file, line and key. Units: metres, seconds, pixels; degrees only here (radians inside).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mmsba.io.errors import InputError, load_toml, read_text, toml_key_line

GRADES = ("navigation", "tactical", "mems")
POS_SOURCES = ("nav", "error-model")
#: the plan's POS error model with ``source = "nav"``: "filter" the chain the project's filter states (its
#: ARW tuned up isotropically to cover the roll/pitch of unmodelled misalignment: its heading is 1/0.60 of
#: the heading error the filter makes), "imu" the chain of the filter run at the IMU's own ARW (the
#: optimal filter's: the suboptimal filter's heading error is 1.35x it) — docs/plan.md
POS_MODELS = ("filter", "imu")
#: where the DG prediction takes the survey's POS sigmas from (mmsba.plan.search.survey_pos)
SURVEY_POS_FROM = ("survey", "mission")
DEFAULT_STATIONS = ((-12, -7), (0, -8), (12, -7), (13, 0), (12, 7), (0, 8), (-12, 7), (-13, 0))


def station_ring(n: int, semi_e: float = 13.0, semi_n: float = 8.0) -> list[tuple[float, float]]:
    """``n`` stations on an ellipse (plan E, N m) around the field centre, the first at the south."""
    a = -np.pi / 2 + 2 * np.pi * np.arange(n) / n
    return [(float(semi_e * np.cos(t)), float(semi_n * np.sin(t))) for t in a]


@dataclass
class MissionSpec:
    """A planned calibration mission (SI inside: headings and attitude sigmas in rad)."""

    rounds: int = 3
    stations: list[tuple[float, float]] = field(
        default_factory=lambda: [tuple(map(float, s)) for s in DEFAULT_STATIONS])
    headings_rad: tuple[float, ...] = tuple(np.radians([0.0, 90.0, 180.0, 270.0]))
    settle_s: float = 2.0
    seed: int = 0
    pos_source: str = "nav"
    imu_grade: str = "navigation"
    imu_rate_hz: float = 100.0
    pos_model: str = "filter"
    noise_px: float = 0.5
    control_sigma_m: float | None = None
    distances_m: tuple[float, ...] = (3.0, 5.0, 7.0, 10.0, 15.0, 20.0)
    survey_pos_from: str = "survey"
    survey_pos_sigma_m: np.ndarray | None = None
    survey_att_sigma_rad: np.ndarray | None = None
    source: str = ""

    def with_rounds(self, rounds: int) -> MissionSpec:
        return replace(self, rounds=int(rounds))

    def with_station_count(self, n: int) -> MissionSpec:
        return replace(self, stations=station_ring(int(n)))

    def sim_options(self) -> dict:
        """Keyword arguments of :class:`mmsba.sim.scenario.SimOptions` for this mission."""
        return {"scenario": "calibration", "seed": self.seed, "noise_px": self.noise_px, "pos_source": self.pos_source,
                "sensors": {"imu_grade": self.imu_grade, "imu_rate_hz": self.imu_rate_hz},
                "mission_options": {"stations": [list(s) for s in self.stations], "rounds": self.rounds,
                            "headings_deg": tuple(np.degrees(self.headings_rad)), "settle_s": self.settle_s}}

    def describe(self) -> dict:
        return {"rounds": self.rounds, "stations": [list(s) for s in self.stations],
                "headings_deg": np.degrees(self.headings_rad).round(6).tolist(), "settle_s": self.settle_s,
                "seed": self.seed, "pos_source": self.pos_source, "imu_grade": self.imu_grade,
                "imu_rate_hz": self.imu_rate_hz, "pos_model": self.pos_model, "noise_px": self.noise_px,
                "control_sigma_m": self.control_sigma_m,
                "distances_m": list(self.distances_m), "survey_pos_from": self.survey_pos_from,
                "survey_pos_sigma_m": None if self.survey_pos_sigma_m is None else self.survey_pos_sigma_m.tolist(),
                "survey_att_sigma_deg": None if self.survey_att_sigma_rad is None
                else np.degrees(self.survey_att_sigma_rad).tolist(), "source": self.source}


_KEYS = {
    "mission": {"rounds", "stations", "station_count", "headings_deg", "settle_s", "seed"},
    "pos": {"source", "imu_grade", "imu_rate_hz", "model"},
    "images": {"noise_px"},
    "control": {"sigma_m"},
    "survey": {"distances_m", "pos_from", "pos_sigma_m", "att_sigma_deg"},
}


def read_mission(path: str | Path) -> MissionSpec:
    """Read mission.toml (module docstring); every problem names the file, line and key."""
    path = Path(path)
    data = load_toml(path)
    text = read_text(path)

    def err(msg: str, key: str) -> InputError:
        return InputError(path, msg, toml_key_line(text, key.split(".")[-1]), key)

    for sec, val in data.items():
        if sec not in _KEYS:
            raise InputError(path, f"unknown section [{sec}] (known: {', '.join(_KEYS)})", None, sec)
        if not isinstance(val, dict):
            raise err(f"'{sec}' must be a [{sec}] table", sec)
        for k in val:
            if k not in _KEYS[sec]:
                raise err(f"unknown key '{k}' in [{sec}] (known: {', '.join(sorted(_KEYS[sec]))})", f"{sec}.{k}")

    def get(sec: str, key: str, kind, default, check=None, what: str = ""):
        v = data.get(sec, {}).get(key, default)
        if v is default:
            return v
        name = f"{sec}.{key}"
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kind) or isinstance(v, bool):
            raise err(f"{name} must be {what or kind.__name__}, got {v!r}", name)
        if check is not None and not check(v):
            raise err(f"{name} must be {what}, got {v!r}", name)
        return v

    def numbers(sec: str, key: str, n: int | None, positive: bool = False):
        v = data.get(sec, {}).get(key)
        if v is None:
            return None
        name = f"{sec}.{key}"
        ok = isinstance(v, list) and (n is None or len(v) == n) and len(v) > 0 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and (x > 0 or not positive)
            for x in v)
        if not ok:
            what = f"{n} " if n else "a list of "
            raise err(f"{name} must be {what}finite{' positive' if positive else ''} numbers, got {v!r}", name)
        return np.asarray(v, float)

    spec = MissionSpec(source=str(path))
    spec.rounds = get("mission", "rounds", int, spec.rounds, lambda v: 1 <= v <= 50, "an integer in 1..50")
    st = data.get("mission", {}).get("stations")
    cnt = data.get("mission", {}).get("station_count")
    if st is not None and cnt is not None:
        raise err("give mission.stations or mission.station_count, not both", "mission.station_count")
    if st is not None:
        ok = isinstance(st, list) and len(st) >= 2 and all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                        and np.isfinite(x) for x in p) for p in st)
        if not ok:
            raise err(f"mission.stations must be a list of at least 2 [E, N] pairs (m), got {st!r}"[:200],
                      "mission.stations")
        spec.stations = [(float(p[0]), float(p[1])) for p in st]
    if cnt is not None:
        spec.stations = station_ring(get("mission", "station_count", int, None, lambda v: 2 <= v <= 64,
                                         "an integer in 2..64"))
    h = numbers("mission", "headings_deg", None)
    if h is not None:
        spec.headings_rad = tuple(np.radians(h))
    spec.settle_s = get("mission", "settle_s", float, spec.settle_s, lambda v: 0.2 <= v <= 600,
                        "a number in 0.2..600 s")
    spec.seed = get("mission", "seed", int, spec.seed, lambda v: v >= 0, "a non-negative integer")
    spec.pos_source = get("pos", "source", str, spec.pos_source, lambda v: v in POS_SOURCES, " | ".join(POS_SOURCES))
    spec.imu_grade = get("pos", "imu_grade", str, spec.imu_grade, lambda v: v in GRADES, " | ".join(GRADES))
    spec.imu_rate_hz = get("pos", "imu_rate_hz", float, spec.imu_rate_hz, lambda v: 10 <= v <= 2000,
                           "a number in 10..2000 Hz")
    spec.pos_model = get("pos", "model", str, spec.pos_model, lambda v: v in POS_MODELS, " | ".join(POS_MODELS))
    spec.noise_px = get("images", "noise_px", float, spec.noise_px, lambda v: 0 < v <= 20, "a number in (0, 20] px")
    spec.control_sigma_m = get("control", "sigma_m", float, None, lambda v: 0 < v <= 10, "a number in (0, 10] m")
    d = numbers("survey", "distances_m", None, positive=True)
    if d is not None:
        spec.distances_m = tuple(float(x) for x in d)
    spec.survey_pos_from = get("survey", "pos_from", str, spec.survey_pos_from, lambda v: v in SURVEY_POS_FROM,
                               " | ".join(SURVEY_POS_FROM))
    spec.survey_pos_sigma_m = numbers("survey", "pos_sigma_m", 3, positive=True)
    a = numbers("survey", "att_sigma_deg", 3, positive=True)
    spec.survey_att_sigma_rad = None if a is None else np.radians(a)
    return spec
