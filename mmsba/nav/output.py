"""Navigation output: a :class:`~mmsba.io.trajectory.TrajectoryTable` from a :class:`NavSolution`
(geodetic position of the body/IMU origin, attitude of the FRD body vs the local NED at its position,
sigmas), written as ``trajectory.csv`` by mmsba.io so the calibration and DG stages read it unchanged.
"""

from __future__ import annotations

from pathlib import Path

from mmsba.io.atomic import write_json
from mmsba.io.trajectory import COLUMNS, SIGMA_ATT, SIGMA_POS, TrajectoryTable, write_trajectory
from mmsba.nav.smoother import NavSolution

HEADER = COLUMNS + SIGMA_POS + SIGMA_ATT


def trajectory_table(sol: NavSolution) -> TrajectoryTable:
    """The solution as a trajectory table (geodetic position, local-level attitude, sigmas)."""
    lat, lon, h, rpy, sig_enu, sig_rpy = sol.local_level()
    return TrajectoryTable(sol.t.copy(), lat, lon, h, rpy, sig_enu, sig_rpy)


def write_trajectory_csv(path: str | Path, table: TrajectoryTable) -> None:
    """Write ``trajectory.csv`` (atomic, mmsba.io's format)."""
    write_trajectory(path, table)


def write_trajectory_cov(path: str | Path, sol: NavSolution, source: str = "") -> None:
    """Write the smoothed solution's error chain as ``trajectory_cov.npz`` (mmsba.io.trajectory_cov)."""
    from mmsba.io.trajectory_cov import TrajectoryCovariance
    from mmsba.io.trajectory_cov import write_trajectory_cov as write

    if sol.chain is None:
        raise ValueError("the solution has no error chain (run the smoother with chain epochs)")
    c = sol.chain
    shared = None
    if c.shared_sens is not None:
        from mmsba.io.trajectory_cov import SharedPart

        shared = SharedPart(c.shared_sens, c.theta_cov, list(c.shared.names), dict(c.shared.calibration))
    write(path, TrajectoryCovariance(c.t, c.P, c.B, c.r_ecef, source=source, shared=shared))


def write_json_summary(path: str | Path, summary: dict) -> None:
    """Write a JSON summary atomically (numpy values converted)."""
    write_json(path, summary)
