"""Solver-independent check of a PDC design: numpy eigenvalues on P and the Kⱼ.

Every condition is checked in P-form on the closed loop Aᵢ + B Kⱼ and normalized
by P = L Lᵀ, so the numbers are rates in 1/s whatever the scaling of the state.
For the guaranteed-cost objective the check also computes, from P and the Kⱼ alone, the
smallest γ for which V = γ·xᵀPx satisfies V̇ + 2αV + xᵀQx + R·u² ≤ 0 on every vertex pair,
and so the certified bound J ≤ γ·x0ᵀPx0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_design.conditions import C_DELTA, C_OMEGA, DesignOptions, cost_blocks, pair_conditions, pair_terms
from control_design.tsmodel import TSModel


@dataclass(frozen=True)
class Verification:
    """Outcome of :func:`verify_design`.

    ``max_eig`` is the largest eigenvalue (1/s) over all stability LMIs, normalized
    by P; it must be < 0. ``n_lmis`` counts every matrix inequality checked.
    Cost objective: ``cost_level`` γ (units of J) is the smallest scale for which γP is a
    guaranteed-cost matrix on every pair, and ``cost_bound`` = γ·x0ᵀPx0 bounds
    J = ∫(xᵀQx + R·u²)dt from x0 (while the trajectory stays in the region).
    """

    verified: bool
    max_eig: float
    n_lmis: int
    x0_level: float | None = None
    max_input_bound: float | None = None
    max_pole_norm: float | None = None
    region_use: float | None = None
    failures: tuple[str, ...] = ()
    cost_level: float | None = None
    cost_bound: float | None = None

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def verify_design(ts: TSModel, options: DesignOptions, P: np.ndarray, K: np.ndarray) -> Verification:
    """Re-check every LMI of the design with numpy, independently of the solver."""
    failures: list[str] = []
    P = 0.5 * (P + P.T)
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return Verification(False, float("inf"), 0, failures=("P is not positive definite",))
    Li = np.linalg.inv(L)
    X = Li.T @ Li
    r = ts.n_rules
    sets = ts.vertex_sets()  # one (A, B) set per parameter corner; the nominal plant alone by default

    def H(i, j):
        return Acl[i][j].T @ P + P @ Acl[i][j] + 2.0 * options.alpha * P

    n_lmis = 1  # P > 0
    max_eig = -np.inf
    max_pole = 0.0 if options.pole_radius is not None else None
    worst = 0  # the corner of the largest stability eigenvalue
    corner_acls = []  # each corner's closed-loop matrices, for the cost level below
    for c, (A, B) in enumerate(sets):
        Acl = [[A[i] + B @ K[j : j + 1] for j in range(r)] for i in range(r)]
        corner_acls.append(Acl)
        for _, _, term in pair_conditions(r, options.relaxed, H):
            N = Li @ term @ Li.T
            eig = float(np.linalg.eigvalsh(0.5 * (N + N.T)).max())
            if eig > max_eig:
                max_eig, worst = eig, c
            n_lmis += 1
        if options.pole_radius is not None:
            for i, j in pair_terms(r, relaxed=False):
                Ac = Acl[i][i] if i == j else 0.5 * (Acl[i][j] + Acl[j][i])
                max_pole = max(max_pole, float(np.linalg.norm(L.T @ Ac @ Li.T, 2)))
                n_lmis += 1
    if not max_eig < 0.0:
        at = f" (parameter corner {worst + 1} of {len(sets)})" if len(sets) > 1 else ""
        failures.append(f"stability LMI violated: largest eigenvalue {max_eig:.3g} 1/s{at}")
    if options.pole_radius is not None and not max_pole < options.pole_radius:
        failures.append(f"pole disk violated: {max_pole:.4g} >= {options.pole_radius:g} 1/s")
    # One level for every corner: the bound holds for each plant of the box.
    cost_level = (max(_cost_level(ts, options, P, K, Acl) for Acl in corner_acls)
                  if options.objective == "cost" and max_eig < 0.0 else None)

    x0 = np.asarray(options.x0)
    x0_level = max_u = region_use = None
    if options.mu is not None or options.contain_region:
        x0_level = float(x0 @ P @ x0)
        n_lmis += 1
        if not x0_level <= 1.0:
            failures.append(f"x0 outside the invariant ellipsoid: x0'Px0 = {x0_level:.6g} > 1")
    if options.mu is not None:
        max_u = float(max(np.sqrt(K[j] @ X @ K[j]) for j in range(r)))
        n_lmis += r
        if not max_u <= options.mu:
            failures.append(f"input bound violated: max |K_j x| on the ellipsoid = {max_u:.6g} > mu")
    if options.contain_region:
        region_use = max(
            float(np.sqrt(C_DELTA @ X @ C_DELTA)) / ts.region.delta_max,
            float(np.sqrt(C_OMEGA @ X @ C_OMEGA)) / ts.region.omega_max,
        )
        n_lmis += 2
        if not region_use <= 1.0:
            failures.append(f"ellipsoid leaves the region: uses {region_use:.4g} of it")

    cost_bound = None
    if options.objective == "cost":
        if cost_level is None or not np.isfinite(cost_level):
            failures.append("no guaranteed-cost level: the cost LMIs do not hold for any scale of P")
            cost_level = None
        else:
            cost_bound = cost_level * float(x0 @ P @ x0)

    return Verification(
        not failures, max_eig, n_lmis, x0_level, max_u, max_pole, region_use, tuple(failures),
        cost_level, cost_bound,
    )


def _cost_level(ts: TSModel, options: DesignOptions, P: np.ndarray, K: np.ndarray, Acl) -> float:
    """Smallest γ with γ·G + W ⪯ 0 on every pair condition of the P-form cost blocks.

    The P-form of Ωᵢⱼ (congruence with diag(P, I, I)) at level 1 is
    [[Gᵢⱼ, Q^{1/2}, Kⱼᵀ], [·, −I, 0], [Kⱼ, 0, −R⁻¹]], Gᵢⱼ = He(P(Aᵢ + BKⱼ)) + 2αP; a pair
    condition N (conditions.pair_conditions) holds at level γ iff γ·N₁₁ + N₁₂(−N₂₂)⁻¹N₂₁ ⪯ 0
    (Schur complement; multiplied by γ it is V̇ + 2αV + xᵀQx + R·u² ≤ 0 with V = γxᵀPx).
    N₁₁ ≺ 0 (the stability check), so γ is the largest generalized eigenvalue of (W, −N₁₁).
    """
    Qh = options.q_sqrt
    k = Qh.shape[1]
    r = ts.n_rules

    def Om(i, j):
        G = Acl[i][j].T @ P + P @ Acl[i][j] + 2.0 * options.alpha * P
        return np.block(cost_blocks(G, Qh, K[j : j + 1].T, 1.0, 1.0 / options.R, k))

    gamma = 0.0
    for _, _, N in pair_conditions(r, options.relaxed, Om):
        N = 0.5 * (N + N.T)
        G, N12, N22 = N[:6, :6], N[:6, 6:], N[6:, 6:]
        W = N12 @ np.linalg.solve(-N22, N12.T)
        try:
            Lg = np.linalg.cholesky(-G)
        except np.linalg.LinAlgError:
            return float("inf")
        Lgi = np.linalg.inv(Lg)
        Z = Lgi @ W @ Lgi.T
        gamma = max(gamma, float(np.linalg.eigvalsh(0.5 * (Z + Z.T)).max()))
    return gamma
