"""Smooth truth trajectories of the IMU body in the mapping frame.

A :class:`SplineTrajectory` is quintic (C4) in time: position of the body origin in the mapping
frame (ENU, m) and attitude as roll, pitch, heading (rad) of the FRD body relative to the NED frame
*of the mapping frame* (NED at the origin, not at the body), so that

    world_from_body(t) = ENU_FROM_NED @ Rz(heading) @ Ry(pitch) @ Rx(roll).

Derivatives are analytic, so velocity, acceleration and angular rate are exact; this is what raw
IMU simulation (inverse mechanization) and exposure poses are built from.
:class:`MissionBuilder` makes cart-like trajectories: drives along smoothed paths that start and
end at rest, stops, and turns on the spot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline, splev, splprep

from mmsba.geometry.rotations import ENU_FROM_NED, rpy_to_matrix


class SplineTrajectory:
    """Quintic-spline truth trajectory sampled at times ``t`` (s, GPS time)."""

    def __init__(self, t, position, rpy):
        t = np.asarray(t, dtype=float)
        position = np.asarray(position, dtype=float)
        rpy = np.asarray(rpy, dtype=float).copy()
        rpy[:, 2] = np.unwrap(rpy[:, 2])
        self._pos = make_interp_spline(t, position, k=5)
        self._rpy = make_interp_spline(t, rpy, k=5)
        self.t_start = float(t[0])
        self.t_end = float(t[-1])
        self.knot_times = t

    def position(self, t) -> np.ndarray:
        """Body origin in the mapping frame (..., 3), m."""
        return self._pos(np.asarray(t, dtype=float))

    def velocity(self, t) -> np.ndarray:
        """d/dt position (..., 3), m/s, mapping frame."""
        return self._pos(np.asarray(t, dtype=float), 1)

    def acceleration(self, t) -> np.ndarray:
        """d²/dt² position (..., 3), m/s², mapping frame."""
        return self._pos(np.asarray(t, dtype=float), 2)

    def rpy_world(self, t) -> np.ndarray:
        """Roll, pitch, heading (rad) vs the mapping frame's NED (heading unwrapped)."""
        return self._rpy(np.asarray(t, dtype=float))

    def world_from_body(self, t) -> np.ndarray:
        """R_world_from_body (..., 3, 3)."""
        a = self.rpy_world(t)
        return ENU_FROM_NED @ rpy_to_matrix(a[..., 0], a[..., 1], a[..., 2])

    def angular_rate_body(self, t) -> np.ndarray:
        """Angular rate of the body relative to the mapping frame, in body axes (..., 3), rad/s."""
        a = self.rpy_world(t)
        d = self._rpy(np.asarray(t, dtype=float), 1)
        r, p = a[..., 0], a[..., 1]
        dr, dp, dh = d[..., 0], d[..., 1], d[..., 2]
        return np.stack([
            dr - dh * np.sin(p),
            dp * np.cos(r) + dh * np.sin(r) * np.cos(p),
            -dp * np.sin(r) + dh * np.cos(r) * np.cos(p),
        ], axis=-1)


def _smoothstep(x):
    """C2 ramp 0→1 on [0, 1] (quintic), with zero slope and curvature at both ends."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x**2)


@dataclass
class MissionBuilder:
    """Builds a cart mission leg by leg; every leg starts and ends at rest.

    Positions are the body origin in the mapping frame (m); ``height`` is its U coordinate.
    Small roll/pitch vibrations (rad) are added while driving, as a cart on a paved surface has.
    """

    start_xy: tuple[float, float]
    start_heading: float = 0.0
    t0: float = 0.0
    height: float = 1.0
    rate_hz: float = 20.0
    vibration_rad: float = np.radians(0.3)
    seed: int = 0
    _t: list = field(default_factory=list)
    _p: list = field(default_factory=list)
    _a: list = field(default_factory=list)
    stops: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._now = self.t0
        self._xy = np.asarray(self.start_xy, float)
        self._heading = float(self.start_heading)
        self._emit(np.array([self.t0]), self._xy[None], np.array([self._heading]))

    def _emit(self, t, xy, heading, vib=None) -> None:
        if vib is None:
            vib = np.zeros((len(t), 2))
        for k in range(len(t)):
            self._t.append(t[k])
            self._p.append([xy[k, 0], xy[k, 1], self.height])
            self._a.append([vib[k, 0], vib[k, 1], heading[k]])

    def _samples(self, duration: float) -> np.ndarray:
        n = max(2, int(np.ceil(duration * self.rate_hz)))
        return np.linspace(0.0, duration, n + 1)[1:]

    def stop(self, duration: float) -> MissionBuilder:
        """Stand still for ``duration`` s (records the interval in :attr:`stops`)."""
        s = self._samples(duration)
        self._emit(self._now + s, np.repeat(self._xy[None], len(s), 0), np.full(len(s), self._heading))
        self.stops.append((self._now, self._now + duration))
        self._now += duration
        return self

    def turn_to(self, heading: float, rate: float = np.radians(30.0)) -> MissionBuilder:
        """Turn on the spot to ``heading`` (rad, NED), the short way round, at about ``rate`` rad/s."""
        delta = (heading - self._heading + np.pi) % (2 * np.pi) - np.pi
        if abs(delta) < 1e-9:
            return self
        duration = max(2.0, 1.9 * abs(delta) / rate)
        s = self._samples(duration)
        h = self._heading + delta * _smoothstep(s / duration)
        self._emit(self._now + s, np.repeat(self._xy[None], len(s), 0), h)
        self._now += duration
        self._heading = self._heading + delta
        return self

    def drive(self, waypoints, speed: float = 1.0, corner_smoothing: float = 0.5) -> MissionBuilder:
        """Drive from the current position through ``waypoints`` (K, 2) at ``speed`` m/s.

        The path is a smoothing quintic B-spline through the densified polyline; the cart first
        turns on the spot to the path's initial direction, accelerates smoothly, and stops at the end.
        """
        pts = np.vstack([self._xy[None], np.asarray(waypoints, float).reshape(-1, 2)])
        dense = [pts[0]]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.5)))
            dense.extend(a + (b - a) * f for f in np.linspace(0, 1, n + 1)[1:])
        dense = np.asarray(dense)
        tck, _ = splprep(dense.T, k=5, s=corner_smoothing * len(dense) * 0.01)
        u = np.linspace(0, 1, 20 * len(dense))
        xy = np.stack(splev(u, tck), axis=-1)
        xy[0] = pts[0]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        length = arc[-1]
        tangent = np.stack(splev(u, tck, der=1), axis=-1)
        tang_heading = np.unwrap(np.arctan2(tangent[:, 0], tangent[:, 1]))  # NED heading from ENU
        start_heading = tang_heading[0]
        self.turn_to(start_heading)
        tang_heading += self._heading - start_heading
        ramp = min(3.0, length / speed / 2)
        duration = length / speed + ramp  # trapezoid-like speed with smooth ramps
        s = self._samples(duration)
        # distance covered: integral of speed * w(t), w = smoothstep ramps up and down
        tt = np.linspace(0, duration, 4000)
        w = _smoothstep(tt / ramp) * _smoothstep((duration - tt) / ramp)
        dist = np.concatenate([[0.0], np.cumsum((w[1:] + w[:-1]) / 2 * np.diff(tt))])
        dist *= length / dist[-1]
        d = np.interp(s, tt, dist)
        xs = np.interp(d, arc, xy[:, 0])
        ys = np.interp(d, arc, xy[:, 1])
        hs = np.interp(d, arc, tang_heading)
        ws = np.interp(s, tt, w)
        phase = self._rng.uniform(0, 2 * np.pi, 4)
        vib = self.vibration_rad * ws[:, None] * np.stack([
            np.sin(2 * np.pi * 0.7 * s + phase[0]) * 0.6 + np.sin(2 * np.pi * 0.23 * s + phase[1]) * 0.4,
            np.sin(2 * np.pi * 0.5 * s + phase[2]) * 0.6 + np.sin(2 * np.pi * 0.17 * s + phase[3]) * 0.4,
        ], axis=-1)
        self._emit(self._now + s, np.stack([xs, ys], -1), hs, vib)
        self._now += duration
        self._xy = np.array([xs[-1], ys[-1]])
        self._heading = float(hs[-1])
        return self

    @property
    def position(self) -> np.ndarray:
        """Current plan position (E, N), m."""
        return self._xy.copy()

    @property
    def now(self) -> float:
        return self._now

    def build(self) -> SplineTrajectory:
        return SplineTrajectory(np.asarray(self._t), np.asarray(self._p), np.asarray(self._a))
