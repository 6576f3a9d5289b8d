"""Whether a T–S design's certificate covers a scenario: its initial error inside the ellipsoid.

The input bound μ and the region containment of a design (and with them its decay rate) are
proved for initial errors e₀ with V(e₀) = e₀ᵀ P e₀ ≤ 1, the ellipsoid through the design's x(0).
"""

from __future__ import annotations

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
