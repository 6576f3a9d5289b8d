"""What a PDC design must satisfy, written once for the LMIs (cvxpy) and their check (numpy).

:class:`DesignOptions` (the guarantees asked for), the index pairs of the negativity
conditions and the rule that combines the closed-loop terms of a pair, and the slabs of the
operating region. ``control_design.lmi`` poses these conditions on the unknowns X, Mⱼ;
``control_design.verify`` re-checks them on the numbers P, Kⱼ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from control_design.scenario import DEFAULT_ALPHA, DEFAULT_COST_Q, DEFAULT_COST_R, DEFAULT_MU, PAPER_X0

#: Unit vectors c of the region slabs |cᵀx| ≤ b: Δ = θm − θg and ωm.
C_DELTA = np.array([1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
C_OMEGA = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])

#: What a design optimizes: the phase-I margin at a given decay rate, or a bound on the LQ cost.
OBJECTIVES = ("decay", "cost")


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
    objective : {"decay", "cost"}
        ``decay``: any design meeting the options (phase-I margin). ``cost``: the guaranteed-cost
        PDC, minimizing a bound on J = ∫(xᵀQx + R·u²)dt from ``x0`` (Tanaka & Wang 2001, Ch. 4).
    Q : tuple of 6 floats or None
        Diagonal of the state weight (Q ⪰ 0; units of J per rad², rad²/s² and s), cost only;
        None there means :data:`~control_design.scenario.DEFAULT_COST_Q`.
    R : float or None
        Input weight (> 0, per (N·m)²·s), cost only; None there means ``DEFAULT_COST_R``.
    """

    alpha: float = DEFAULT_ALPHA
    mu: float | None = DEFAULT_MU
    x0: tuple[float, ...] = PAPER_X0
    relaxed: bool = False
    pole_radius: float | None = None
    contain_region: bool = True
    objective: str = "decay"
    Q: tuple[float, ...] | None = None
    R: float | None = None

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if self.objective == "cost":
            # frozen: fill the weights' defaults once, so the options (and the JSON) name them
            object.__setattr__(self, "Q", tuple(float(q) for q in (DEFAULT_COST_Q if self.Q is None else self.Q)))
            object.__setattr__(self, "R", float(DEFAULT_COST_R if self.R is None else self.R))
            if len(self.Q) != 6 or not all(math.isfinite(q) and q >= 0.0 for q in self.Q):
                raise ValueError(f"Q must be 6 finite diagonal entries >= 0, got {self.Q!r}")
            if not (math.isfinite(self.R) and self.R > 0.0):
                raise ValueError(f"R must be > 0, got {self.R!r}")
        elif self.Q is not None or self.R is not None:
            raise ValueError("the weights Q and R need objective 'cost'")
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
        if self.objective == "cost":
            parts.append(f"cost Q=diag({','.join(f'{q:g}' for q in self.Q)}) R={self.R:g}")
        return ", ".join(parts)

    @property
    def q_sqrt(self) -> np.ndarray:
        """Q^{1/2} without its zero columns, shape (6, k): Q = Q^{1/2}Q^{1/2}ᵀ also for a singular Q."""
        q = np.asarray(self.Q, dtype=float)
        return np.diag(np.sqrt(q))[:, q > 0.0]


def cost_blocks(stab, xq, mt, level, r_inv: float, k: int):
    """Block rows of the guaranteed-cost condition Ωᵢⱼ (for ``cp.bmat`` or ``np.block``).

    Ω = [[stab, xq, mt], [xqᵀ, −level·I_k, 0], [mtᵀ, 0, −level·R⁻¹]] with ``stab`` = He(AᵢX + BMⱼ) + 2αX
    (6×6), ``xq`` = X·Q^{1/2} (6×k), ``mt`` = Mⱼᵀ (6×1). Its Schur complement is the closed-loop
    He(…) + (X Q X + Mᵀ R M)/level ⪯ 0, i.e. with P = level·X⁻¹, V̇ + 2αV + xᵀQx + uᵀRu ≤ 0.
    Without a state weight (k = 0) the middle row and column are left out.
    """
    last = [mt.T, -level * r_inv * np.ones((1, 1))]
    if k == 0:
        return [[stab, mt], last]
    return [[stab, xq, mt], [xq.T, -level * np.eye(k), np.zeros((k, 1))],
            [last[0], np.zeros((1, k)), last[1]]]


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


def pair_conditions(r: int, relaxed: bool, term):
    """``(i, j, condition)`` for every pair of :func:`pair_terms`, the condition made of ``term``.

    ``term(i, j)`` is the decay-shifted closed-loop term of rule pair (i, j) — a cvxpy
    expression in the LMIs, a 6×6 array in the check — and the condition, which must be
    negative definite, is ``term(i, i)``; ``2/(r−1)·term(i, i) + term(i, j) + term(j, i)``
    (relaxed); or ``term(i, j) + term(j, i)`` (basic).
    """
    for i, j in pair_terms(r, relaxed):
        if i == j:
            yield i, j, term(i, i)
        elif relaxed:
            yield i, j, (2.0 / (r - 1)) * term(i, i) + term(i, j) + term(j, i)
        else:
            yield i, j, term(i, j) + term(j, i)
