"""Checks every slave makes before a step (standard library only; bundled in each FMU).

The controllers' torque limit is controller law: ``controller_fmu.saturation``.
"""

from __future__ import annotations

import math


def step_refusal(who: str, refused: str, step_size: float) -> str | None:
    """Why a doStep must be discarded before it starts (a refused initialization or a
    non-positive step), or None."""
    if refused:
        return refused
    if not (math.isfinite(step_size) and step_size > 0.0):
        return f"{who}: step size must be > 0 s, got {step_size!r}"
    return None


def non_finite_input(names, values) -> str | None:
    """``input NAME is VALUE`` for the first NaN or ±inf among the inputs, or None."""
    # one sum is finite exactly when every term is (or, rarely, when finite terms overflow it)
    if math.isfinite(sum(values)):
        return None
    for name, v in zip(names, values):
        if not math.isfinite(v):
            return f"input {name} is {v!r}"
    return None

