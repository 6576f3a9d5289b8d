"""The controllers' torque limit: one check of ``tau_max`` and one saturation, shared by both
controller FMUs and the in-process reference (standard library only; bundled in both controllers).
"""

from __future__ import annotations

import math


def torque_limit_problem(tau_max: float) -> str | None:
    """Why ``tau_max`` (N·m, 0 = no limit) cannot be used, or None."""
    if not (math.isfinite(tau_max) and tau_max >= 0.0):
        return f"parameter tau_max must be >= 0 N.m, got {tau_max!r}"
    return None


def saturate(tau: float, tau_max: float) -> float:
    """τ clipped to ±tau_max (N·m); tau_max = 0 means no limit."""
    return min(max(tau, -tau_max), tau_max) if tau_max > 0.0 else tau



def torque_problem(tau: float, t: float) -> str | None:
    """``torque is VALUE at t = T s (overflow)`` when the law's torque is not finite, or None.

    Finite inputs can still overflow the law (huge gains or states); such a torque is never
    held as the output.
    """
    if math.isfinite(tau):
        return None
    return f"torque is {tau!r} at t = {t:g} s (overflow)"
