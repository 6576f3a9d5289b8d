"""PDC synthesis: solve the LMIs, verify the result, retry on numerical trouble.

``synthesize`` returns only verified designs; it raises ``InfeasibleError`` when
the options cannot be met and ``SolverFailure`` when no solver could tell.
``max_alpha`` bisects on the decay rate over one compiled problem.

An answer that solves but misses the x0 / input-bound / region checks by rounding is first
repaired by rescaling P (:func:`_rescaled`), which leaves every Lyapunov, decay, pole and cost
condition as it is, and re-verified; only then is it retried (another scaling, tighter bound
margins, the other solver). A retried answer is never taken as a proof of infeasibility.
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
    """(solver, scaling, bound margin, note): the first try, another scaling, tighter margins
    on the bound LMIs, then the other solver if it is installed."""
    other = "SCS" if solver != "SCS" else "CLARABEL"
    yield solver, lmi.default_scaling(ts, options), lmi.HARD_MARGIN, None
    yield (solver, lmi.default_scaling(ts, options, stretch=0.3), lmi.HARD_MARGIN,
           f"retried {solver} with another scaling")
    yield (solver, lmi.default_scaling(ts, options), lmi.TIGHT_MARGIN,
           f"retried {solver} with bound margins {lmi.TIGHT_MARGIN:g}")
    if other in cp.installed_solvers():
        yield other, lmi.default_scaling(ts, options), lmi.HARD_MARGIN, f"retried with {other}"


def _margin_is_positive(margin: float | None) -> bool:
    return margin is not None and margin > 1e-6 * lmi.SMARGIN_CAP


def synthesize(ts: TSModel, options: DesignOptions, solver: str = DEFAULT_SOLVER) -> Design:
    """Solve the PDC LMIs for ``ts`` and ``options`` and return a verified design."""
    _check_x0_in_region(ts, options)
    notes: list[str] = []
    centred = False  # cost objective: the centred retry is made once, after the first stalled attempt
    for name, scaling, margin_b, note in _attempts(ts, options, solver):
        if note:
            notes.append(note)
        t = time.perf_counter()
        lp = lmi.build_problem(ts, options, scaling, hard_margin=margin_b)
        build = time.perf_counter() - t
        status, margin, solve = solve_problem(lp, name)
        design = _accept(ts, options, lp, name, status, margin, build, solve, notes)
        if design is not None:
            return design
        if status == "infeasible" or (status == "optimal" and not _margin_is_positive(margin)):
            raise InfeasibleError(f"infeasible for these options ({options.describe()}) "
                                  f"with structure {ts.structure}")
        notes.append(f"{name}: {status}" + (f", margin {margin:.3g}" if margin is not None else ""))
        level = lp.level.value if lp.level is not None else None
        if not centred and level is not None and np.isfinite(level):
            # centre the answer below a slightly relaxed level, as a phase-I problem
            centred = True
            cap = CENTRE_RELAX * float(level) * lp.cost_scale
            notes.append(f"retried {name} centred, cost level <= {cap:.6g}")
            t = time.perf_counter()
            lp = lmi.build_problem(ts, options, scaling, hard_margin=margin_b, level_cap=cap)
            build = time.perf_counter() - t
            status, margin, solve = solve_problem(lp, name)
            design = _accept(ts, options, lp, name, status, margin, build, solve, notes)
            if design is not None:
                return design
            notes.append(f"{name}: {status}" + (f", margin {margin:.3g}" if margin is not None else ""))
    raise SolverFailure("no solver found a verified design for these options "
                        f"({options.describe()}): " + "; ".join(notes))


#: Cost objective, centred retry: the level cap, relative to the level a stalled attempt reached.
CENTRE_RELAX = 1.02

#: Relative slack the rescaling repair leaves on the bound it fixes (well above float rounding).
RESCALE_SLACK = 1e-6


def _rescaled(ts: TSModel, options: DesignOptions, P: np.ndarray, K: np.ndarray, check):
    """Repair an answer that misses only the x0 / input / region checks by rounding: P ← cP.

    The Lyapunov, decay and pole conditions are homogeneous in P and the cost check finds its own
    scale γ (verify._cost_level), so only x0ᵀPx0 ≤ 1 (grows with c) and max KⱼP⁻¹Kⱼᵀ ≤ μ²,
    cᵀP⁻¹c ≤ b² (shrink as 1/c) move. They all hold iff b ≤ c ≤ 1/ℓ (ℓ = x0ᵀPx0, b the largest
    of (max|u|/μ)² and region_use²). c is the one nearest 1 that clears the missed side by
    :data:`RESCALE_SLACK` (relative), or √(b/ℓ) when the window is narrower than that. Returns
    (P, check, c) re-verified, or None when the answer cannot be repaired so.
    """
    if check.x0_level is None or not check.max_eig < 0.0:
        return None
    if options.pole_radius is not None and not check.max_pole_norm < options.pole_radius:
        return None
    b = max(((check.max_input_bound or 0.0) / options.mu) ** 2 if options.mu is not None else 0.0,
            (check.region_use or 0.0) ** 2)
    level = check.x0_level
    if not (b > 0.0 and level > 0.0 and b * level < 1.0):
        return None
    c_lo, c_hi = b, 1.0 / level
    c = min(max(1.0, c_lo * (1.0 + RESCALE_SLACK)), c_hi * (1.0 - RESCALE_SLACK))
    if not c_lo < c < c_hi:
        c = float(np.sqrt(c_lo * c_hi))
    again = verify_design(ts, options, c * P, K)
    return (c * P, again, c) if again.verified else None


def _accept(ts, options, lp, name, status, margin, build, solve, notes) -> Design | None:
    if status not in ("optimal", "optimal_inaccurate") or not _margin_is_positive(margin):
        return None
    P, K = lmi.unscale(lp)
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(K))):
        return None
    options = replace(options, alpha=float(lp.alpha.value) * lp.scaling.w)
    check = verify_design(ts, options, P, K)
    if not check.verified:
        fixed = _rescaled(ts, options, P, K, check)
        if fixed is None:
            notes.append(f"{name} answer failed verification: {'; '.join(check.failures)}")
            return None
        missed = "; ".join(check.failures)
        P, check, c = fixed
        notes = [*notes, f"{name} answer missed a bound by rounding ({missed}): P rescaled by {c:.9g}, re-verified"]
    return Design(ts, options, P, K, name, build, solve, check, tuple(notes))


def max_alpha(ts: TSModel, options: DesignOptions, solver: str = DEFAULT_SOLVER,
              rel_tol: float = 0.02, alpha_cap: float = 1e4, progress=None) -> Design:
    """Largest decay rate α (1/s) meeting the other options, by bisection.

    The problem is compiled once with α as a cvxpy parameter; each step only
    re-solves. A probe whose answer solves but does not verify (even after the rescaling
    repair) is retried as :func:`synthesize` retries; if no retry verifies it is "solved, not
    verified": the LMIs hold there by the solver's word, so the bisection moves up, but the
    design returned is always the verified one at the best α found. ``progress(alpha, outcome)``
    is called per probe with outcome "verified", "verified after retry", "infeasible",
    "solved, not verified" or "solver failed (…)".
    """
    _check_x0_in_region(ts, options)
    t = time.perf_counter()
    lp = lmi.build_problem(ts, replace(options, alpha=0.0), lmi.default_scaling(ts, options))
    build = time.perf_counter() - t
    solve_total = 0.0
    unverified: list[float] = []

    def probe(alpha: float) -> tuple[str, Design | None]:
        nonlocal solve_total
        lp.alpha.value = alpha / lp.scaling.w
        status, margin, solve = solve_problem(lp, solver)
        solve_total += solve
        if status == "infeasible" or (status in ("optimal", "optimal_inaccurate")
                                      and not _margin_is_positive(margin)):
            return "infeasible", None
        notes: list[str] = []
        d = _accept(ts, replace(options, alpha=alpha), lp, solver, status, margin, build, solve, notes)
        if d is not None:
            return "verified", d
        solved = status in ("optimal", "optimal_inaccurate")
        for name, scaling, margin_b, note in list(_attempts(ts, options, solver))[1:]:
            notes.append(note)
            retry = lmi.build_problem(ts, replace(options, alpha=alpha), scaling, hard_margin=margin_b)
            st, m, sec = solve_problem(retry, name)
            solve_total += sec
            d = _accept(ts, replace(options, alpha=alpha), retry, name, st, m, build, sec, notes)
            if d is not None:
                return "verified after retry", d
            solved = solved or (st in ("optimal", "optimal_inaccurate") and _margin_is_positive(m))
        if solved:
            unverified.append(alpha)
            return "solved, not verified", None
        return f"solver failed ({status})", None

    def step(alpha: float) -> tuple[str, Design | None]:
        outcome, d = probe(alpha)
        if progress:
            progress(alpha, outcome)
        return outcome, d

    outcome, best = step(0.0)
    if best is None:
        if outcome == "infeasible":
            raise InfeasibleError(f"infeasible even with alpha = 0 ({options.describe()}) "
                                  f"with structure {ts.structure}")
        raise SolverFailure(f"no solver found a verified design with alpha = 0 ({options.describe()}): {outcome}")

    def moves_up(outcome: str) -> bool:  # the LMIs hold at this α: verified, or solved by the solver's word
        return outcome.startswith("verified") or outcome == "solved, not verified"

    lo, hi = 0.0, max(options.alpha, 1.0)
    while hi < alpha_cap:
        outcome, d = step(hi)
        if not moves_up(outcome):
            break
        best = d or best
        lo, hi = hi, 2.0 * hi
    while hi - lo > rel_tol * max(lo, 1e-3):
        mid = 0.5 * (lo + hi)
        outcome, d = step(mid)
        if moves_up(outcome):
            best = d or best
            lo = mid
        else:
            hi = mid
    notes = best.notes + (f"max-alpha bisection: alpha in [{lo:.4g}, {hi:.4g}) 1/s",)
    if unverified:
        notes += (f"solved but not verified at alpha = {', '.join(f'{a:.4g}' for a in unverified)} 1/s; "
                  f"the verified design is the one at alpha = {best.options.alpha:.4g}",)
    return replace(best, build_time_s=build, solve_time_s=solve_total, notes=notes)
