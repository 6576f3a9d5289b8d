"""Premise variables, memberships, rule weights and the PDC law (paper Eqs. 17–34).

Standard library only: this module runs inside the controller FMU. The premises
are computed from the plant physics in ``plant_fmu.model`` (written once).
"""

from __future__ import annotations

from plant_fmu import model

#: Premise names of each structure, in the order of the rule bits (first = MSB).
STRUCTURES = {
    "paper16": ("z1", "z2", "z3", "z4"),
    "reduced4": ("K_gb", "K_f"),
}


def premise_values(structure: str, m: model.BoundModel, x) -> tuple[float, ...]:
    """Premise variables of ``structure`` at state x (SI units) for the plant ``m = model.bind(params)``.

    ``paper16``: z₁ = −K_gb/J_m, z₂ = K_gb/J_m, z₃ = −(d_gb + K_f)/J_m,
    z₄ = −(K_gb + K_arm)/J_g (1/s², 1/s, 1/s²). ``reduced4``: K_gb (N·m/rad), K_f (N·m·s/rad).
    """
    K_gb = m.gearbox_stiffness(x[0] - x[1])
    K_f = m.friction_secant(x[3])
    p = m.params
    if structure == "paper16":
        return (
            -K_gb / p.J_motor,
            K_gb / p.J_motor,
            -(p.d_gb + K_f) / p.J_motor,
            -(K_gb + p.K_arm) / p.J_gear,
        )
    if structure == "reduced4":
        return (K_gb, K_f)
    raise ValueError(f"unknown T-S structure {structure!r}; known: {', '.join(STRUCTURES)}")


def big_membership(z: float, z_min: float, z_max: float) -> float:
    """Weight on z_max, L₁ = (z − z_min)/(z_max − z_min), clipped to [0, 1]."""
    if z_max <= z_min:
        return 1.0
    L1 = (z - z_min) / (z_max - z_min)
    return 0.0 if L1 < 0.0 else 1.0 if L1 > 1.0 else L1


def rule_weights(z, z_min, z_max) -> list[float]:
    """Normalized weights of the 2ⁿ corner rules in the paper's order.

    Rule j (0-based) has bit k of j (MSB first) = 1 for "premise k is Big".
    Weights are ≥ 0 and sum to 1 (memberships are clipped outside the bounds).
    Each weight is the product of its memberships taken in premise order, ((m₁·m₂)·m₃)·…,
    refined two premises at a time (one list per pair instead of one per premise).
    """
    memberships = []
    for zk, lo, hi in zip(z, z_min, z_max):
        big = big_membership(zk, lo, hi)
        memberships.append((1.0 - big, big))
    weights = [1.0]
    k, n = 0, len(memberships)
    while k + 1 < n:
        (small1, big1), (small2, big2) = memberships[k], memberships[k + 1]
        refined = []
        for w in weights:
            ws, wb = w * small1, w * big1
            refined += (ws * small2, ws * big2, wb * small2, wb * big2)
        weights = refined
        k += 2
    if k < n:
        small1, big1 = memberships[k]
        refined = []
        for w in weights:
            refined += (w * small1, w * big1)
        weights = refined
    return weights


def in_bounds(z, z_min, z_max) -> bool:
    """True when every premise lies within its designed bounds."""
    for zk, lo, hi in zip(z, z_min, z_max):
        if not lo <= zk <= hi:
            return False
    return True


def pdc_torque(weights, gains, x, theta_ref: float) -> float:
    """PDC law u = Σⱼ wⱼ Kⱼ (x − x_ref), x_ref = [θ_ref]*3 + [0]*3, in N·m.

    ``gains`` is a sequence of r rows of 6 gains (N·m/rad, N·m·s/rad).
    """
    x0, x1, x2, e3, e4, e5 = x
    e0, e1, e2 = x0 - theta_ref, x1 - theta_ref, x2 - theta_ref
    u = 0.0
    for w, (k0, k1, k2, k3, k4, k5) in zip(weights, gains):
        if w:
            u += w * (k0 * e0 + k1 * e1 + k2 * e2 + k3 * e3 + k4 * e4 + k5 * e5)
    return u
