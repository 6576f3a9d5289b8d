"""Whether a T–S design's certificate covers a scenario: its initial error inside the ellipsoid.

The input bound μ and the region containment of a design (and with them its decay rate) are
proved for initial errors e₀ with V(e₀) = e₀ᵀ P e₀ ≤ 1, the ellipsoid through the design's x(0).
"""

from __future__ import annotations

import math

import numpy as np

from cosim.analysis.scenarios import Scenario


def guarantee(design: dict | None, scenario: Scenario) -> dict:
    """Whether the T–S design's certificate covers the scenario's initial error e₀.

    The μ bound and region containment are proven for V(e₀) = e₀ᵀ P e₀ ≤ 1 (the ellipsoid
    through the design's x(0)); the error dynamics are shift-invariant (A(x)·x_ref = 0).
    """
    if design is None:
        return {"certified": None, "text": "unknown (the controller FMU carries no T-S design)"}
    opts = design.get("options", {})
    P = np.array(design["P"], dtype=float)
    V = float(scenario.e0 @ P @ scenario.e0)
    mu = opts.get("mu")
    has_ellipsoid = mu is not None or opts.get("contain_region", False)
    if not has_ellipsoid:
        return {"certified": None, "V_e0": V,
                "text": "no input bound or ellipsoid in the design: decay holds only while in the region"}
    what = (f"|tau| <= mu = {mu:g} N.m and " if mu is not None else "") + "staying in the region"
    if V <= 1.0 + 1e-9:
        return {"certified": True, "V_e0": V, "text": f"certified (V(e0) = {V:.6g} <= 1): {what}"}
    return {"certified": False, "V_e0": V,
            "text": f"NOT certified: V(e0) = {V:.3g} > 1, outside the ellipsoid of the design's x(0); "
                    f"{what} (hence the decay rate) are not guaranteed"}


def reference_state(theta_ref: float) -> np.ndarray:
    """x_ref = [θ_ref]*3 + [0]*3 (rad, rad/s), the state the PDC law regulates to."""
    return np.array([theta_ref] * 3 + [0.0] * 3)


def setpoint_errors(x0, theta_refs) -> list[tuple[str, np.ndarray]]:
    """``(label, e0)`` for every set-point of a run: x(0) − x_ref(r) for each set-point r, and for
    each change r → r' the error x_ref(r) − x_ref(r') it starts from once r was reached."""
    x0 = np.asarray(x0, dtype=float)
    out, seen = [], set()
    refs = list(theta_refs)
    for r in refs:
        if r not in seen:
            seen.add(r)
            out.append((f"x(0) to set-point {r:.6g} rad ({np.degrees(r):.4g} deg)", x0 - reference_state(r)))
    for a, b in zip(refs, refs[1:]):
        if a != b:
            out.append((f"set-point step {a:.6g} -> {b:.6g} rad", reference_state(a) - reference_state(b)))
    return out


def continuous_conditions(design: dict, e0) -> list[str]:
    """Which conditions of the design's (continuous-time) certificate fail for the initial error e0:
    the region (e0 itself outside the operating region, where the T–S model is not exact) and the
    ellipsoid (V(e0) > 1; then what the ellipsoid through e0 would break: the region, the input bound)."""
    e0 = np.asarray(e0, dtype=float)
    region = design.get("region", {})
    failing = []
    d_max, w_max = region.get("delta_max", np.inf), region.get("omega_max", np.inf)
    if abs(e0[0] - e0[1]) > d_max or abs(e0[3]) > w_max:
        failing.append(f"the region: e0 is outside it (|delta| = {abs(e0[0] - e0[1]):.3g} rad, "
                       f"|omega_m| = {abs(e0[3]):.3g} rad/s)")
    V = float(e0 @ np.array(design["P"], dtype=float) @ e0)
    if V > 1.0 + 1e-9:
        ver = design.get("verification", {})
        grow = float(np.sqrt(V))
        what = [f"the ellipsoid: V(e0) = {V:.4g} > 1"]
        if ver.get("region_use") is not None and grow * ver["region_use"] > 1.0:
            what.append(f"the ellipsoid through e0 leaves the region (uses {grow * ver['region_use']:.3g} of it)")
        mu = design.get("options", {}).get("mu")
        if mu is not None and ver.get("max_input_bound") is not None and grow * ver["max_input_bound"] > mu:
            what.append(f"the input bound (|tau| up to {grow * ver['max_input_bound']:.3g} N.m > mu = {mu:g})")
        failing.append("; ".join(what))
    return failing


def sampled_guarantee(design: dict | None, h: float, ordering: str, errors) -> dict:
    """Whether the sampled loop a run steps is the one the design certifies: the same step h and
    ordering, and every initial error of ``errors`` (:func:`setpoint_errors`) in the certified set
    {ξᵀPξ ≤ level} (ξ = e, or (e, u0) for Jacobi with u0 = K(z(e)) e, the controller's first output).

    ``{"certified": True/False/None, "text": one line, "scope": what the certificate proves}``.
    """
    from control_design.sampled import SCOPE
    from controller_fmu import pdc
    from plant_fmu import model

    if design is None:
        return {"certified": None, "text": "unknown (the controller FMU carries no T-S design)"}
    cert = design.get("sampled")
    if not cert:
        return {"certified": False, "text": "NOT certified: the design has no sampled-loop certificate (its "
                "certificate is continuous-time; --certify-step H adds one)"}
    scope = cert.get("scope", SCOPE)
    head = f"the design certifies h = {cert['h']:g} s, {cert['ordering']}"
    if not math.isclose(h, float(cert["h"]), rel_tol=1e-9, abs_tol=0.0):
        return {"certified": False, "scope": scope, "text": f"NOT certified: step {h:g} s, but {head}"}
    if ordering != cert["ordering"]:
        return {"certified": False, "scope": scope, "text": f"NOT certified: {ordering} ordering, but {head}"}
    P = np.array(cert["P"], dtype=float)
    level = float(cert["level"])
    K = np.array(design["gains"], dtype=float)
    bound = model.bind(model.ArmParams(**design["params"]))
    z_min = [p["z_min"] for p in design["premises"]]
    z_max = [p["z_max"] for p in design["premises"]]
    worst, outside = 0.0, []
    for label, e in errors:
        xi = np.asarray(e, dtype=float)
        if cert["ordering"] == "jacobi":
            w = np.array(pdc.rule_weights(pdc.premise_values(design["structure"], bound, xi), z_min, z_max))
            xi = np.append(xi, float(w @ K @ xi))
        V = float(xi @ P @ xi)
        worst = max(worst, V / level)
        if V > level:
            outside.append(f"{label}: V = {V:.4g} > level {level:.4g}")
    rate = -math.log(float(cert["rho"])) / float(cert["h"])
    if outside:
        return {"certified": False, "scope": scope, "worst_level_use": worst,
                "text": f"NOT certified: outside the certified ellipsoid ({'; '.join(outside)})"}
    return {"certified": True, "scope": scope, "worst_level_use": worst, "rho": float(cert["rho"]),
            "text": f"certified at h = {h:g} s, {ordering}: rho = {float(cert['rho']):.6g} per step "
                    f"(decay {rate:.4g} 1/s), initial errors inside the ellipsoid (up to {worst:.3g} of its level); "
                    f"scope: the polytopic ZOH model with weights frozen over each step"}
