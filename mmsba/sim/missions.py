"""Cart missions: the truth trajectory, exposure times and GNSS outage windows.

- ``calibration_mission``: the cart visits stations inside the courtyard field and, at each, turns
  to several headings, exposing all cameras once the cart stands still (static exposures).
- ``kinematic_calibration_mission``: the cart driven round the field's stations with curves, speed
  changes, stops and turns on the spot, exposing at a set interval (a camera–IMU time offset is
  observable only from such a mission).
- ``survey_mission``: a route from outdoors (a street between facades) into a building, a loop of
  corridors driven for about ``indoor_minutes`` (the GNSS outage), and back out, with exposures at a
  set interval; control and check points on the walls along the route.
Times are GPS seconds from ``t0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mmsba.sim.trajectory import MissionBuilder, SplineTrajectory
from mmsba.sim.world import Scene, Wall, targets_on_wall

T0 = 1_420_000_000.0  # GPS seconds (late 2024)


@dataclass
class Mission:
    """A simulated mission: truth trajectory, exposure times (s) and GNSS outage windows [(t0, t1)]."""

    name: str
    trajectory: SplineTrajectory
    exposure_times: np.ndarray
    outages: list[tuple[float, float]] = field(default_factory=list)
    stops: list[tuple[float, float]] = field(default_factory=list)
    scene: Scene | None = None


def calibration_mission(seed: int = 0, stations=None, headings_deg=(0.0, 90.0, 180.0, 270.0), rounds: int = 3,
                        settle_s: float = 2.0, t0: float = T0) -> Mission:
    """Static exposures at ``stations`` (plan E, N in m) for each heading (deg, NED).

    The stations are visited ``rounds`` times (back and forth), each round with the headings turned
    by a further 90 / rounds degrees, so that every camera sees every facade and the POS errors,
    correlated over tens of seconds, average out over a longer mission.
    """
    if stations is None:
        stations = [(-12, -7), (0, -8), (12, -7), (13, 0), (12, 7), (0, 8), (-12, 7), (-13, 0)]
    stations = np.asarray(stations, float)
    b = MissionBuilder(tuple(stations[0]), np.radians(headings_deg[0]), t0=t0, seed=seed)
    b.stop(30.0)  # initial static period (alignment)
    times = []
    for rnd in range(rounds):
        order = stations if rnd % 2 == 0 else stations[::-1]
        offset = rnd * 90.0 / rounds
        for st in order:
            if np.linalg.norm(st - b.position) > 0.01:
                b.drive([st], speed=0.8)
            for h in headings_deg:
                b.turn_to(np.radians(h + offset))
                b.stop(settle_s)
                times.append(b.now)
                b.stop(settle_s)
    b.stop(30.0)
    return Mission("calibration", b.build(), np.asarray(times), [], b.stops)


def kinematic_calibration_mission(seed: int = 0, exposure_interval_s: float = 3.0, loops: int = 2,
                                  speeds=(0.6, 1.2, 1.8), t0: float = T0) -> Mission:
    """The cart driven through the calibration field, exposing every ``exposure_interval_s`` while it
    moves: ``loops`` rounds of the stations' ring (each round the other way), each side at the next speed
    of ``speeds`` (m/s) with its corners driven as curves, a stop with a turn on the spot (30°/s) at
    every other station and a full stop between the rounds. A camera–IMU time offset shows as
    ``speed × δ`` along track (inseparable from the lever arm x on straight legs at one speed) and as
    ``rate × δ`` in attitude while turning, so the exposures in turns and at changing speeds are what
    determine it. Exposures also fall in the stops (where δ does nothing)."""
    ring = [(-12.0, -7.0), (12.0, -7.0), (13.0, 0.0), (12.0, 7.0), (-12.0, 7.0), (-13.0, 0.0)]
    b = MissionBuilder(ring[0], np.radians(90.0), t0=t0, seed=seed)
    b.stop(30.0)  # initial static period (alignment)
    t_first = b.now
    leg = 0
    for rnd in range(loops):
        order = ring[1:] + ring[:1] if rnd % 2 == 0 else ring[::-1][:-1] + ring[:1]
        for k, st in enumerate(order):
            speed = speeds[leg % len(speeds)]
            leg += 1
            b.drive([st], speed=speed)
            if k % 2 == 1:  # a stop and a turn on the spot, and back
                b.stop(2.0)
                h = b._heading
                b.turn_to(h + np.radians(90.0 if (k + rnd) % 4 == 1 else -90.0))
                b.stop(1.0)
                b.turn_to(h)
        b.stop(5.0)
    t_last = b.now
    b.stop(30.0)
    times = np.arange(t_first + 0.5, t_last, exposure_interval_s)
    return Mission("kinematic", b.build(), times, [], b.stops)


def _corridor_walls(points, half_width: float, height: float) -> list[Wall]:
    """Walls on both sides of a polyline corridor (targets facing the corridor)."""
    walls = []
    pts = np.asarray(points, float)
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        d = (b - a) / np.linalg.norm(b - a)
        left = np.array([-d[1], d[0]])
        walls.append(Wall(a + left * half_width - d * half_width, b + left * half_width + d * half_width,
                          height, inward_left=False))
        walls.append(Wall(a - left * half_width - d * half_width, b - left * half_width + d * half_width,
                          height, inward_left=True))
    return walls


def survey_mission(seed: int = 0, indoor_minutes: float = 10.0, speed: float = 1.0,
                   exposure_interval_s: float = 2.0, street_length: float = 100.0,
                   half_width: float = 6.0, t0: float = T0, control_spacing_m: float = 20.0,
                   control_layout: str = "groups") -> Mission:
    """Outdoors along a street, into a building (GNSS outage) around a corridor loop, and back.

    ``indoor_minutes = 0`` gives an open-sky survey (the cart turns at the street's end).
    Object distances are about ``half_width`` m. Control points stand in groups of four every
    ~``control_spacing_m`` m along each wall (enough for single-image resection; the paper: ~20 m),
    check points between them. ``control_layout = "indoor-corners"`` instead gives only four single control
    points, one at each outer corner of the indoor loop (2 m along the wall from the corner, 1-3 m high), and
    none on the street (GNSS is there); the check points are the same as with the groups.
    """
    if control_layout not in ("groups", "indoor-corners"):
        raise ValueError(f"survey mission: control_layout must be 'groups' or 'indoor-corners', not {control_layout!r}")
    rng = np.random.default_rng(seed + 7919)
    b = MissionBuilder((-street_length, 0.0), np.radians(90.0), t0=t0, seed=seed)
    b.stop(60.0)  # static initial alignment under open sky
    street = [(-street_length, 0.0), (0.0, 0.0)]
    b.drive([street[1]], speed)
    outages = []
    loop = [(0.0, 0.0), (60.0, 0.0), (60.0, 40.0), (0.0, 40.0), (0.0, 0.0)]
    if indoor_minutes > 0:
        t_in = b.now
        duration = indoor_minutes * 60.0
        while True:  # whole corridor loops while another one still fits, then wait at the door
            start = b.now
            for corner in loop[1:]:
                b.drive([corner], speed)
                b.stop(5.0)
            if b.now + (b.now - start) > t_in + duration:
                break
        if b.now < t_in + duration:
            b.stop(t_in + duration - b.now)
        outages.append((t_in, b.now))
    b.turn_to(np.radians(-90.0))
    b.drive([street[0]], speed)
    b.stop(60.0)
    traj = b.build()
    # exposures at a fixed interval while the cart is out of the initial/final static periods
    times = np.arange(t0 + 60.0, traj.t_end - 60.0, exposure_interval_s)
    walls = _corridor_walls(street, half_width, 10.0)
    if indoor_minutes > 0:
        walls += _corridor_walls(loop, half_width, 4.0)
    scene = Scene(walls)
    n_cp = n_ck = 0
    for k, w in enumerate(walls):
        length = np.linalg.norm(w.b - w.a)
        groups = max(1, int(round(length / control_spacing_m)))
        for g in range(groups):
            centre = (g + 0.5) / groups
            seg = Wall(w.a + (w.b - w.a) * (centre - 2.5 / length), w.a + (w.b - w.a) * (centre + 2.5 / length),
                       w.height, w.inward_left)
            xyz = targets_on_wall(rng, seg, 4, (0.5, 3.5), margin=0.2)  # drawn for either layout (same checks)
            if control_layout == "groups":
                scene.add([f"C{n_cp + i + 1:03d}" for i in range(4)], xyz, np.tile(w.normal, (4, 1)), "control", k)
                n_cp += 4
        ck = targets_on_wall(rng, w, max(1, int(length // 12)), (0.5, 3.0), margin=1.0)
        scene.add([f"K{n_ck + i + 1:03d}" for i in range(len(ck))], ck, np.tile(w.normal, (len(ck), 1)),
                  "check", k)
        n_ck += len(ck)
    if control_layout == "indoor-corners" and indoor_minutes > 0:
        rc = np.random.default_rng(seed + 104729)
        first = len(walls) - 2 * (len(loop) - 1)  # the loop's walls come last; its outer ones face inward-left
        outer = [k for k in range(first, len(walls)) if walls[k].inward_left]
        for n, k in enumerate(outer, 1):
            w = walls[k]
            u = (w.b - w.a) / np.linalg.norm(w.b - w.a)
            scene.add([f"C{n:03d}"], np.array([[*(w.a + 2.0 * u), rc.uniform(1.0, 3.0)]]), w.normal[None], "control", k)
    return Mission("survey", traj, times, outages, b.stops, scene)
