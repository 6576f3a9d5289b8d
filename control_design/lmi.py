"""PDC design LMIs (paper Eqs. 35–37 and the options of Tanaka & Wang) with cvxpy.

The problem is posed in scaled coordinates x = S·x̃, t = t_s·τ, u = u_s·ũ, which
takes its entries from 1e-2…1e5 to order one; gains and P are mapped back to SI.
It is posed as a phase-I problem: maximize the margin s (capped) with which every
negativity LMI holds, so an infeasible request is a clean non-positive optimum,
not a solver failure, and a feasible one has a margin to show. The guaranteed-cost
objective instead minimizes the cost level ℓ with every negativity LMI held at a fixed
margin :data:`COST_MARGIN`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from control_design.conditions import C_DELTA, C_OMEGA, DesignOptions, cost_blocks, pair_conditions, pair_terms
from control_design.tsmodel import TSModel


@dataclass(frozen=True)
class Scaling:
    """x = S x̃ with S = diag(θ_s·[1,1,1], θ_s·w·[1,1,1]), t = τ/w, u = u_s·ũ."""

    theta_s: float
    w: float
    u_s: float

    @property
    def S(self) -> np.ndarray:
        return np.diag([self.theta_s] * 3 + [self.theta_s * self.w] * 3)


def default_scaling(ts: TSModel, options: DesignOptions, stretch: float = 1.0) -> Scaling:
    """Scaling from the problem's own magnitudes.

    θ_s is the size of x0 (or a tenth of the deflection bound), w a characteristic
    frequency of the stiffest vertex (√ of its largest entry), times ``stretch``
    for retries, and u_s the torque that accelerates the motor by θ_s·w².
    """
    x0 = np.asarray(options.x0)
    theta_s = float(np.max(np.abs(x0[:3]))) or 0.1 * ts.region.delta_max
    w = stretch * math.sqrt(float(np.max(np.abs(ts.A))))
    w = max(w, 1.0)
    u_s = options.mu if options.mu is not None else ts.params.J_motor * theta_s * w * w
    return Scaling(theta_s, w, u_s)


@dataclass
class LMIProblem:
    """A compiled cvxpy problem with α as a parameter (reused by bisection)."""

    problem: cp.Problem
    alpha: cp.Parameter
    X: cp.Variable
    M: list
    s: cp.Variable
    scaling: Scaling
    n_lmis: int
    labels: list = field(default_factory=list)
    #: cost objective: the level ℓ (J ≤ cost_scale·ℓ, J in SI units) and that scale
    level: cp.Variable | None = None
    cost_scale: float = 1.0


SMARGIN_CAP = 1
X_CAP = 100.0  # normalization X ≤ X_CAP·I in scaled units; x0 has scaled size 1
HARD_MARGIN = 1e-6  # relative slack kept on the bound LMIs so that solver tolerance cannot break them
#: The tighter slack of a retry whose answer missed a bound (synthesis._attempts)
TIGHT_MARGIN = 1e-4
#: Cost objective: every negativity LMI ⪯ −COST_MARGIN·I (scaled units), so that the strict
#: inequalities the check needs hold by more than the solver's tolerance (~1e-8).
COST_MARGIN = 1e-5


def build_problem(ts: TSModel, options: DesignOptions, scaling: Scaling,
                  hard_margin: float = HARD_MARGIN, level_cap: float | None = None) -> LMIProblem:
    """Pose the PDC LMIs for ``ts`` and ``options`` in scaled coordinates.

    ``hard_margin`` is the relative slack kept on the x0, input-bound and region LMIs.
    ``level_cap`` (cost objective, units of J): instead of minimizing the cost level, keep it
    ≤ level_cap and maximize the margin of the negativity LMIs (phase I again), which gives a
    well-centred answer near an optimum the solver reached only inaccurately.
    """
    S = scaling.S
    Si = np.linalg.inv(S)
    t_s = 1.0 / scaling.w
    # one (A, B) set per parameter corner (the nominal plant alone unless a box is given)
    sets = [([t_s * Si @ Aj @ S for Aj in As], t_s * scaling.u_s * Si @ Bs) for As, Bs in ts.vertex_sets()]
    A, B = sets[0]
    r, n = len(A), 6
    I = np.eye(n)

    alpha = cp.Parameter(nonneg=True, name="alpha_scaled")
    alpha.value = options.alpha * t_s
    X = cp.Variable((n, n), symmetric=True, name="X")
    M = [cp.Variable((1, n), name=f"M{j + 1}") for j in range(r)]
    cost = options.objective == "cost"
    centred = cost and level_cap is not None
    if cost and not centred:
        s = cp.Parameter(nonneg=True, value=COST_MARGIN, name="margin")
    else:
        s = cp.Variable(name="margin")

    def Y(i, j):  # G_ij + 2αX, the decay-shifted closed-loop term
        return A[i] @ X + X @ A[i].T + B @ M[j] + M[j].T @ B.T + 2 * alpha * X

    level, cost_scale = None, 1.0
    if cost:
        # J = ∫(xᵀQx + R u²)dt = cost_scale·∫(x̃ᵀQ̃x̃ + R̃ũ²)dτ, Q̃ and R̃ normalized to order one
        Qt = t_s * (S @ np.diag(options.Q) @ S)
        Rt = t_s * scaling.u_s ** 2 * options.R
        cost_scale = max(float(np.max(np.diag(Qt))), Rt)
        Qt, Rt = Qt / cost_scale, Rt / cost_scale
        q = np.diag(Qt)
        Qh = np.diag(np.sqrt(q))[:, q > 0.0]
        k = Qh.shape[1]
        level = cp.Variable(nonneg=True, name="level")

        def Omega(i, j):  # Ωᵢⱼ of conditions.cost_blocks on the normalized X (ellipsoid {xᵀPx ≤ 1})
            return cp.bmat(cost_blocks(Y(i, j), X @ Qh, M[j].T, level, 1.0 / Rt, k))

        cons = [X >> 1e-6 * I]
        if centred:
            cons += [level <= level_cap / cost_scale, s <= SMARGIN_CAP]
    else:
        cons = [X >> 1e-6 * I, X << X_CAP * I, s <= SMARGIN_CAP]
    labels = []
    for c, (A, B) in enumerate(sets):  # Y (and Omega) read A, B of this corner
        corner = f" corner {c + 1}" if len(sets) > 1 else ""
        if cost:
            for i, j, term in pair_conditions(r, options.relaxed, Omega):
                cons.append(term << -s * np.eye(n + k + 1))
                labels.append(f"cost ({i + 1},{j + 1}){corner}")
        else:
            for i, j, term in pair_conditions(r, options.relaxed, Y):
                cons.append(term << -s * I)
                labels.append(f"stability ({i + 1},{j + 1}){corner}")

        if options.pole_radius is not None:
            rho = options.pole_radius * t_s
            for i, j in pair_terms(r, relaxed=False):
                AX = A[i] @ X + B @ M[j] if i == j else 0.5 * (A[i] @ X + B @ M[j] + A[j] @ X + B @ M[i])
                cons.append(cp.bmat([[-rho * X, AX], [AX.T, -rho * X]]) << -s * np.eye(2 * n))
                labels.append(f"pole disk ({i + 1},{j + 1}){corner}")

    x0 = Si @ np.asarray(options.x0)
    if options.mu is not None or options.contain_region or cost:
        cons.append(cp.bmat([[(1 - hard_margin) * np.ones((1, 1)), x0.reshape(1, n)], [x0.reshape(n, 1), X]]) >> 0)
        labels.append("x0 in ellipsoid")
    if options.mu is not None:
        mu2 = (1 - hard_margin) * (options.mu / scaling.u_s) ** 2
        for j in range(r):
            cons.append(cp.bmat([[X, M[j].T], [M[j], mu2 * np.ones((1, 1))]]) >> 0)
            labels.append(f"input bound rule {j + 1}")
    if options.contain_region:
        for c, b in ((C_DELTA, ts.region.delta_max), (C_OMEGA, ts.region.omega_max)):
            cs = S.T @ c
            cons.append(cs @ X @ cs <= (1 - hard_margin) * b * b)
            labels.append("ellipsoid in region")

    problem = cp.Problem(cp.Minimize(level) if cost and not centred else cp.Maximize(s), cons)
    return LMIProblem(problem, alpha, X, M, s, scaling, len(labels), labels, level, cost_scale)


def unscale(lp: LMIProblem) -> tuple[np.ndarray, np.ndarray]:
    """(P, K) in SI units from the solved scaled variables; K has shape (r, 6)."""
    S = lp.scaling.S
    Si = np.linalg.inv(S)
    Xs = 0.5 * (lp.X.value + lp.X.value.T)
    X = S @ Xs @ S
    K = np.vstack([lp.scaling.u_s * (Mj.value @ np.linalg.inv(Xs)) @ Si for Mj in lp.M])
    P = np.linalg.inv(X)
    return 0.5 * (P + P.T), K
