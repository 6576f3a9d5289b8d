"""Solver-independent check of a PDC design: numpy eigenvalues on P and the Kⱼ.

Every condition is checked in P-form on the closed loop Aᵢ + B Kⱼ and normalized
by P = L Lᵀ, so the numbers are rates in 1/s whatever the scaling of the state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_design.conditions import C_DELTA, C_OMEGA, DesignOptions, pair_conditions, pair_terms
from control_design.tsmodel import TSModel


@dataclass(frozen=True)
class Verification:
    """Outcome of :func:`verify_design`.

    ``max_eig`` is the largest eigenvalue (1/s) over all stability LMIs, normalized
    by P; it must be < 0. ``n_lmis`` counts every matrix inequality checked.
    """

    verified: bool
    max_eig: float
    n_lmis: int
    x0_level: float | None = None
    max_input_bound: float | None = None
    max_pole_norm: float | None = None
    region_use: float | None = None
    failures: tuple[str, ...] = ()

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
    for c, (A, B) in enumerate(sets):
        Acl = [[A[i] + B @ K[j : j + 1] for j in range(r)] for i in range(r)]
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

    return Verification(
        not failures, max_eig, n_lmis, x0_level, max_u, max_pole, region_use, tuple(failures)
    )
