"""PDC synthesis: solve the LMIs, verify the result, retry on numerical trouble.

``synthesize`` returns only verified designs; it raises ``InfeasibleError`` when
the options cannot be met and ``SolverFailure`` when no solver could tell.
``max_alpha`` bisects on the decay rate over one compiled problem.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace

import cvxpy as cp
import numpy as np

from control_design import lmi
from control_design.conditions import DesignOptions
from control_design.design import Design
from control_design.errors import DesignError, InfeasibleError, SolverFailure
from control_design.lmi import LMIProblem
from control_design.scenario import DEFAULT_SOLVER
from control_design.tsmodel import TSModel
from control_design.verify import verify_design

__all__ = ["max_alpha", "solve_problem", "solver_problem", "synthesize"]


def _check_x0_in_region(ts: TSModel, options: DesignOptions) -> None:
    if (options.mu is not None or options.contain_region) and not ts.region.contains(options.x0):
        x0 = options.x0
        raise DesignError(
            f"the initial state is outside the operating region: |Δ| = {abs(x0[0] - x0[1]):.4g} rad "
            f"(bound {ts.region.delta_max:.4g}), |ωm| = {abs(x0[3]):.4g} rad/s (bound {ts.region.omega_max:.4g})"
        )


#: Solvers of cvxpy that take the semidefinite constraints of the LMIs.
SDP_SOLVERS = ("CLARABEL", "SCS", "CVXOPT", "MOSEK", "COPT")


def solver_problem(name: str) -> str | None:
    """Why ``name`` cannot solve the LMIs here (not an SDP solver, or not installed), or None."""
    installed = [s for s in SDP_SOLVERS if s in cp.installed_solvers()]
    if name.upper() not in installed:
        return f"not an installed SDP solver (installed: {', '.join(installed)})"
    return None


def solve_problem(lp: LMIProblem, solver: str) -> tuple[str, float | None, float]:
    """Solve in place; return (status, margin, seconds). Never raises on solver trouble."""
    t = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            lp.problem.solve(solver=solver)
        status = lp.problem.status
    except cp.error.SolverError:
        status = "solver_error"
    margin = float(lp.s.value) if lp.s.value is not None else None
    return status, margin, time.perf_counter() - t


def _attempts(ts: TSModel, options: DesignOptions, solver: str):
    """The first try, then one with another scaling, then another solver."""
    other = "SCS" if solver != "SCS" else "CLARABEL"
    yield solver, lmi.default_scaling(ts, options), None
    yield solver, lmi.default_scaling(ts, options, stretch=0.3), f"retried {solver} with another scaling"
    yield other, lmi.default_scaling(ts, options), f"retried with {other}"


def _margin_is_positive(margin: float | None) -> bool:
    return margin is not None and margin > 1e-6 * lmi.SMARGIN_CAP


def synthesize(ts: TSModel, options: DesignOptions, solver: str = DEFAULT_SOLVER) -> Design:
    """Solve the PDC LMIs for ``ts`` and ``options`` and return a verified design."""
    _check_x0_in_region(ts, options)
    notes: list[str] = []
    for name, scaling, note in _attempts(ts, options, solver):
        if note:
            notes.append(note)
        t = time.perf_counter()
        lp = lmi.build_problem(ts, options, scaling)
        build = time.perf_counter() - t
        status, margin, solve = solve_problem(lp, name)
        design = _accept(ts, options, lp, name, status, margin, build, solve, notes)
        if design is not None:
            return design
        if status == "infeasible" or (status == "optimal" and not _margin_is_positive(margin)):
            raise InfeasibleError(f"infeasible for these options ({options.describe()}) "
                                  f"with structure {ts.structure}")
        notes.append(f"{name}: {status}" + (f", margin {margin:.3g}" if margin is not None else ""))
    raise SolverFailure("no solver found a verified design for these options "
                        f"({options.describe()}): " + "; ".join(notes))


def _accept(ts, options, lp, name, status, margin, build, solve, notes) -> Design | None:
    if status not in ("optimal", "optimal_inaccurate") or not _margin_is_positive(margin):
        return None
    P, K = lmi.unscale(lp)
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(K))):
        return None
    check = verify_design(ts, replace(options, alpha=float(lp.alpha.value) * lp.scaling.w), P, K)
    if not check.verified:
        notes.append(f"{name} answer failed verification: {'; '.join(check.failures)}")
        return None
    return Design(ts, replace(options, alpha=float(lp.alpha.value) * lp.scaling.w), P, K, name,
                  build, solve, check, tuple(notes))


def max_alpha(ts: TSModel, options: DesignOptions, solver: str = DEFAULT_SOLVER,
              rel_tol: float = 0.02, alpha_cap: float = 1e4, progress=None) -> Design:
    """Largest decay rate α (1/s) meeting the other options, by bisection.

    The problem is compiled once with α as a cvxpy parameter; each step only
    re-solves. Returns the verified design at the best α found.
    """
    _check_x0_in_region(ts, options)
    t = time.perf_counter()
    lp = lmi.build_problem(ts, replace(options, alpha=0.0), lmi.default_scaling(ts, options))
    build = time.perf_counter() - t
    solve_total = 0.0

    def feasible(alpha: float) -> Design | None:
        nonlocal solve_total
        lp.alpha.value = alpha / lp.scaling.w
        status, margin, solve = solve_problem(lp, solver)
        solve_total += solve
        if progress:
            progress(alpha, status, margin)
        return _accept(ts, replace(options, alpha=alpha), lp, solver, status, margin, build, solve, [])

    best = feasible(0.0)
    if best is None:
        raise InfeasibleError(f"infeasible even with alpha = 0 ({options.describe()}) "
                              f"with structure {ts.structure}")
    lo, hi = 0.0, max(options.alpha, 1.0)
    while hi < alpha_cap:
        d = feasible(hi)
        if d is None:
            break
        best, lo, hi = d, hi, 2.0 * hi
    while hi - lo > rel_tol * max(lo, 1e-3):
        mid = 0.5 * (lo + hi)
        d = feasible(mid)
        if d is None:
            hi = mid
        else:
            best, lo = d, mid
    return replace(best, build_time_s=build, solve_time_s=solve_total,
                   notes=best.notes + (f"max-alpha bisection: alpha in [{lo:.4g}, {hi:.4g}) 1/s",))
