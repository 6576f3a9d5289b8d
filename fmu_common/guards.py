"""Checks every slave makes around a step, and the words of its refusals (standard library only;
bundled in each FMU).

The texts are those of the native layer (native/fmi2/fmi2_layer.c), so that a C model and its
Python twin say the same about the same mistake. The controllers' torque limit is controller law:
``controller_fmu.saturation``.
"""

from __future__ import annotations

import math

#: A doStep's communication point may differ from the FMU's time by this much, relative to the
#: larger of |time| and the step size: rounding of t0 + k·h, of a running sum or of integer
#: nanoseconds, never a lost or repeated step.
TIME_TOLERANCE = 1e-9


def on_time(t: float, expected: float, step_size: float) -> bool:
    """Whether communication point ``t`` is the FMU's time ``expected`` (within rounding)."""
    a = abs(expected)
    return abs(t - expected) <= TIME_TOLERANCE * (a if a > step_size else step_size)


def step_refusal(who: str, refused: str, mode: str, step_size: float, t: float, expected: float) -> str | None:
    """Why a doStep must be discarded before it starts, or None.

    Parameters
    ----------
    who : str
        The model's name, which starts every message.
    refused : str
        Why exitInitializationMode refused ("" if it did not).
    mode : str
        "" when the instance is in step mode; else its mode, as the message names it.
    step_size, t, expected : float
        The communication step size and point asked for, and the FMU's time.
    """
    if refused:
        return refused
    if mode:
        return f"{who}: fmi2DoStep is not allowed when the instance is {mode}"
    if not (math.isfinite(step_size) and step_size > 0.0):
        return f"{who}: step size must be > 0 s, got {float(step_size)!r}"
    if not on_time(t, expected, step_size):
        return (f"{who}: fmi2DoStep from t = {float(t)!r} s, but the instance is at t = {float(expected)!r} s "
                "(the end of the last step, or the start time)")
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


def non_finite_output(names, values) -> str | None:
    """``output NAME is VALUE`` for the first NaN or ±inf among the outputs, or None."""
    for name, v in zip(names, values):
        if not math.isfinite(v):
            return f"output {name} is {v!r}"
    return None
