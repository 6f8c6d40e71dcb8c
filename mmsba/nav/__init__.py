"""Navigation: strapdown INS mechanization, loosely coupled INS/GNSS error-state EKF and RTS smoother.

Data flow: raw IMU increments + GNSS antenna fixes (+ pose updates) -> :func:`run_navigation` ->
forward and smoothed :class:`NavSolution` -> ``trajectory.csv`` (:mod:`mmsba.nav.output`).
See docs/nav.md.
"""
