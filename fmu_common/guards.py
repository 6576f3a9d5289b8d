"""Checks every slave makes before a step, and the controllers' torque limit (standard library
only; bundled in each FMU)."""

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


def torque_limit_problem(tau_max: float) -> str | None:
    """Why ``tau_max`` (N·m, 0 = no limit) cannot be used, or None."""
    if not (math.isfinite(tau_max) and tau_max >= 0.0):
        return f"parameter tau_max must be >= 0 N.m, got {tau_max!r}"
    return None


def saturate(tau: float, tau_max: float) -> float:
    """τ clipped to ±tau_max (N·m); tau_max = 0 means no limit."""
    return min(max(tau, -tau_max), tau_max) if tau_max > 0.0 else tau
