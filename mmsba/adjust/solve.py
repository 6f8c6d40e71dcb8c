"""Solving: Ceres Levenberg–Marquardt with pycolmap's choice of linear solver for the problem's size."""

from __future__ import annotations

from dataclasses import dataclass

import pyceres

from mmsba.adjust.blocks import PoseProblem


@dataclass
class SolveOptions:
    """max_iterations; tolerance: Ceres' function, gradient and parameter tolerance (None: pycolmap's
    defaults); num_threads (None: pycolmap's choice)."""

    max_iterations: int = 100
    tolerance: float | None = 1e-10
    num_threads: int | None = 1


def solver_options(pp: PoseProblem, options: SolveOptions) -> pyceres.SolverOptions:
    so = pp.ba_options.ceres.create_solver_options(pp.config, pp.problem)
    so.max_num_iterations = options.max_iterations
    if options.tolerance is not None:
        so.function_tolerance = options.tolerance
        so.gradient_tolerance = options.tolerance
        so.parameter_tolerance = options.tolerance
    if options.num_threads is not None:
        so.num_threads = options.num_threads
    so.minimizer_progress_to_stdout = False
    return so


def solve(pp: PoseProblem, options: SolveOptions) -> pyceres.SolverSummary:
    """Run Ceres to convergence (or ``max_iterations``)."""
    summary = pyceres.SolverSummary()
    pyceres.solve(solver_options(pp, options), pp.problem, summary)
    return summary
