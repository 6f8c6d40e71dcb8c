"""Solving: Ceres Levenberg–Marquardt with pycolmap's choice of linear solver for the problem's size."""

from __future__ import annotations

from dataclasses import dataclass

import pyceres

from mmsba.adjust.blocks import PoseProblem

#: Ceres' own default (function, gradient, parameter) tolerances: on a field BA and on BAL 49-7776 they reach the
#: cost of a 1e-10 run to < 1e-6 relative in about half the iterations (benchmarks/field_ba.py prints both).
CERES_TOLERANCES = (1e-6, 1e-10, 1e-8)

#: initial trust-region radius of a warm start (a solution that changed only by a few removed measurements):
#: the first steps are then Gauss–Newton steps instead of Ceres' cautious default (1e4), which took 5–7
#: iterations per snooping round where 2 reach the same cost.
WARM_TRUST_REGION_RADIUS = 1e12


@dataclass
class SolveOptions:
    """max_iterations; tolerance: Ceres' function, gradient and parameter tolerance (one value for the three,
    a (function, gradient, parameter) triple, or None for pycolmap's defaults); num_threads (None: pycolmap's
    choice); initial_trust_region_radius (None: Ceres' default); sparse_solver: a Ceres linear solver type
    (e.g. "SPARSE_NORMAL_CHOLESKY") used where pycolmap would choose SPARSE_SCHUR (None: keep it)."""

    max_iterations: int = 100
    tolerance: float | tuple[float, float, float] | None = CERES_TOLERANCES
    num_threads: int | None = 1
    initial_trust_region_radius: float | None = None
    sparse_solver: str | None = None


def solver_options(pp: PoseProblem, options: SolveOptions) -> pyceres.SolverOptions:
    so = pp.ba_options.ceres.create_solver_options(pp.config, pp.problem)
    so.max_num_iterations = options.max_iterations
    if options.tolerance is not None:
        tol = options.tolerance
        ftol, gtol, ptol = (tol, tol, tol) if isinstance(tol, int | float) else tol
        so.function_tolerance = ftol
        so.gradient_tolerance = gtol
        so.parameter_tolerance = ptol
    if options.num_threads is not None:
        so.num_threads = options.num_threads
    if options.initial_trust_region_radius is not None:
        so.initial_trust_region_radius = options.initial_trust_region_radius
    if options.sparse_solver is not None and so.linear_solver_type == pyceres.LinearSolverType.SPARSE_SCHUR:
        so.linear_solver_type = getattr(pyceres.LinearSolverType, options.sparse_solver)
    so.minimizer_progress_to_stdout = False
    return so


def solve(pp: PoseProblem, options: SolveOptions) -> pyceres.SolverSummary:
    """Run Ceres to convergence (or ``max_iterations``)."""
    summary = pyceres.SolverSummary()
    pyceres.solve(solver_options(pp, options), pp.problem, summary)
    return summary
