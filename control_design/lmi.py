"""PDC design LMIs (paper Eqs. 35–37 and the options of Tanaka & Wang) with cvxpy.

The problem is posed in scaled coordinates x = S·x̃, t = t_s·τ, u = u_s·ũ, which
takes its entries from 1e-2…1e5 to order one; gains and P are mapped back to SI.
It is posed as a phase-I problem: maximize the margin s (capped) with which every
negativity LMI holds, so an infeasible request is a clean non-positive optimum,
not a solver failure, and a feasible one has a margin to show.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from control_design.tsmodel import TSModel

#: The paper's initial state (Sec. 6): arm at 2°, everything else at rest.
PAPER_X0 = (0.0, 0.0, math.radians(2.0), 0.0, 0.0, 0.0)

#: Unit vectors c of the region slabs |cᵀx| ≤ b: Δ = θm − θg and ωm.
_C_DELTA = np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
_C_OMEGA = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])


@dataclass(frozen=True)
class DesignOptions:
    """What the design must guarantee.

    Parameters
    ----------
    alpha : float
        Decay rate (1/s): V̇ ≤ −2αV. 0 gives the paper's Eqs. 35–37.
    mu : float or None
        Bound on |τ_in| (N·m) for trajectories from ``x0`` (Tanaka & Wang, Thm. 11).
    x0 : tuple of 6 floats
        Initial state (rad, rad/s) for the input bound and the ellipsoid.
    relaxed : bool
        Use the relaxed conditions of Tuan et al. (2001) instead of Eq. 36.
    pole_radius : float or None
        Closed-loop poles of every vertex pair inside the disk |λ| < r (1/s).
    contain_region : bool
        Keep the invariant ellipsoid {xᵀPx ≤ 1} inside the operating region
        (needs ``x0``; makes the T–S model, and so the guarantee, valid on it).
    """

    alpha: float = 3.0
    mu: float | None = 10.0
    x0: tuple[float, ...] = PAPER_X0
    relaxed: bool = False
    pole_radius: float | None = None
    contain_region: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.alpha) and self.alpha >= 0.0):
            raise ValueError(f"alpha must be >= 0 (1/s), got {self.alpha!r}")
        if self.mu is not None and not (math.isfinite(self.mu) and self.mu > 0.0):
            raise ValueError(f"mu must be > 0 (N.m), got {self.mu!r}")
        if self.pole_radius is not None and not (math.isfinite(self.pole_radius) and self.pole_radius > 0):
            raise ValueError(f"pole radius must be > 0 (1/s), got {self.pole_radius!r}")
        if len(self.x0) != 6 or not all(math.isfinite(v) for v in self.x0):
            raise ValueError(f"x0 must be 6 finite numbers, got {self.x0!r}")

    def describe(self) -> str:
        parts = [f"alpha={self.alpha:g}"]
        if self.mu is not None:
            parts.append(f"mu={self.mu:g} N.m")
        if self.relaxed:
            parts.append("relaxed")
        if self.pole_radius is not None:
            parts.append(f"pole radius={self.pole_radius:g}")
        if self.contain_region:
            parts.append("ellipsoid in region")
        return ", ".join(parts)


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


def pair_terms(r: int, relaxed: bool):
    """Index pairs of the negativity conditions.

    Basic (Eqs. 35–36): (i, i) for all i and (i, j) for i < j, with Gᵢⱼ + Gⱼᵢ.
    Relaxed (Tuan et al. 2001): (i, i), and for i ≠ j, 2/(r−1)·Gᵢᵢ + Gᵢⱼ + Gⱼᵢ.
    """
    pairs = [(i, i) for i in range(r)]
    if relaxed:
        pairs += [(i, j) for i in range(r) for j in range(r) if i != j]
    else:
        pairs += [(i, j) for i in range(r) for j in range(i + 1, r)]
    return pairs


SMARGIN_CAP = 1
X_CAP = 100.0  # normalization X ≤ X_CAP·I in scaled units; x0 has scaled size 1
HARD_MARGIN = 1e-6  # relative slack kept on the bound LMIs so that solver tolerance cannot break them


def build_problem(ts: TSModel, options: DesignOptions, scaling: Scaling) -> LMIProblem:
    """Pose the PDC LMIs for ``ts`` and ``options`` in scaled coordinates."""
    S = scaling.S
    Si = np.linalg.inv(S)
    t_s = 1.0 / scaling.w
    A = [t_s * Si @ Aj @ S for Aj in ts.A]
    B = t_s * scaling.u_s * Si @ ts.B
    r, n = len(A), 6
    I = np.eye(n)

    alpha = cp.Parameter(nonneg=True, name="alpha_scaled")
    alpha.value = options.alpha * t_s
    X = cp.Variable((n, n), symmetric=True, name="X")
    M = [cp.Variable((1, n), name=f"M{j + 1}") for j in range(r)]
    s = cp.Variable(name="margin")

    def Y(i, j):  # G_ij + 2αX, the decay-shifted closed-loop term
        return A[i] @ X + X @ A[i].T + B @ M[j] + M[j].T @ B.T + 2 * alpha * X

    cons = [X >> 1e-6 * I, X << X_CAP * I, s <= SMARGIN_CAP]
    labels = []
    for i, j in pair_terms(r, options.relaxed):
        if i == j:
            term = Y(i, i)
        elif options.relaxed:
            term = (2.0 / (r - 1)) * Y(i, i) + Y(i, j) + Y(j, i)
        else:
            term = Y(i, j) + Y(j, i)
        cons.append(term << -s * I)
        labels.append(f"stability ({i + 1},{j + 1})")

    if options.pole_radius is not None:
        rho = options.pole_radius * t_s
        for i, j in pair_terms(r, relaxed=False):
            AX = A[i] @ X + B @ M[j] if i == j else 0.5 * (A[i] @ X + B @ M[j] + A[j] @ X + B @ M[i])
            cons.append(cp.bmat([[-rho * X, AX], [AX.T, -rho * X]]) << -s * np.eye(2 * n))
            labels.append(f"pole disk ({i + 1},{j + 1})")

    x0 = Si @ np.asarray(options.x0)
    if options.mu is not None or options.contain_region:
        cons.append(cp.bmat([[(1 - HARD_MARGIN) * np.ones((1, 1)), x0.reshape(1, n)], [x0.reshape(n, 1), X]]) >> 0)
        labels.append("x0 in ellipsoid")
    if options.mu is not None:
        mu2 = (1 - HARD_MARGIN) * (options.mu / scaling.u_s) ** 2
        for j in range(r):
            cons.append(cp.bmat([[X, M[j].T], [M[j], mu2 * np.ones((1, 1))]]) >> 0)
            labels.append(f"input bound rule {j + 1}")
    if options.contain_region:
        for c, b in ((_C_DELTA, ts.region.delta_max), (_C_OMEGA, ts.region.omega_max)):
            cs = S.T @ c
            cons.append(cs @ X @ cs <= (1 - HARD_MARGIN) * b * b)
            labels.append("ellipsoid in region")

    problem = cp.Problem(cp.Maximize(s), cons)
    return LMIProblem(problem, alpha, X, M, s, scaling, len(labels), labels)


def unscale(lp: LMIProblem) -> tuple[np.ndarray, np.ndarray]:
    """(P, K) in SI units from the solved scaled variables; K has shape (r, 6)."""
    S = lp.scaling.S
    Si = np.linalg.inv(S)
    Xs = 0.5 * (lp.X.value + lp.X.value.T)
    X = S @ Xs @ S
    K = np.vstack([lp.scaling.u_s * (Mj.value @ np.linalg.inv(Xs)) @ Si for Mj in lp.M])
    P = np.linalg.inv(X)
    return 0.5 * (P + P.T), K
