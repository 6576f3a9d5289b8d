"""Integrators for one communication step of the plant (standard library only).

``dopri_advance`` is an error-controlled Dormand–Prince 5(4) with FSAL; its step
size controller is deterministic and its only memory is the last step size, so a
saved-and-restored FMU state reproduces a run bit for bit. ``rk4_advance`` takes
a fixed number of classical RK4 substeps.
"""

from __future__ import annotations

import math

from plant_fmu import model

# Dormand & Prince (1980) coefficients.
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 5.0
#: Attempted steps allowed in one call: a diverging loop would otherwise grind on ever smaller steps.
MAX_ATTEMPTS = 20000


def rk4_advance(p: model.ArmParams, x: list[float], tau_in: float, h: float, n_substeps: int) -> list[float]:
    """Advance x by h (s) with ``n_substeps`` equal RK4 substeps at constant torque."""
    hs = h / n_substeps
    for _ in range(n_substeps):
        x = model.rk4_step(p, x, tau_in, hs)
    return x


def dopri_advance(
    p: model.ArmParams,
    x: list[float],
    tau_in: float,
    h: float,
    h_try: float,
    rtol: float = 1e-10,
    atol: float = 1e-12,
    max_substep: float = math.inf,
) -> tuple[list[float], float, int]:
    """Advance x by h (s) at constant torque with error control.

    Parameters
    ----------
    h_try : float
        First internal step to try (s), normally the one returned by the previous call.
    rtol, atol : float
        Tolerances of the mixed error norm per state entry (atol in rad, rad/s).
    max_substep : float
        Upper bound on an internal step (s).

    Returns
    -------
    x_new, h_next, n_evals : list of 6 floats, float, int
        State at the end of the step, step size to try next, derivative evaluations.
    """
    f = model.derivatives
    t, n_evals = 0.0, 1
    k1 = f(p, x, tau_in)
    step = min(h_try, max_substep, h)
    attempts = 0
    while h - t > 1e-15 * h:
        attempts += 1
        if attempts > MAX_ATTEMPTS:
            raise ArithmeticError(f"more than {MAX_ATTEMPTS} integrator steps in one communication step "
                                  f"(the state is diverging or too stiff)")
        last = step >= h - t
        hh = h - t if last else step
        k7, x_new, e = _dopri_stages(f, p, x, tau_in, hh, k1)
        n_evals += 6
        err = math.sqrt(sum((ei / (atol + rtol * max(abs(a), abs(b)))) ** 2
                            for ei, a, b in zip(e, x, x_new)) / 6.0)
        factor = _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, max(_MIN_FACTOR, _SAFETY * err ** -0.2))
        if err <= 1.0:
            t = h if last else t + hh
            x, k1 = x_new, k7
            if not last or hh == step:
                step = min(hh * factor, max_substep)
        else:
            step = hh * max(factor, _MIN_FACTOR)
            if step < 1e-14:
                raise ArithmeticError("integrator step size underflow")
    return x, step, n_evals


def _dopri_stages(f, p, x, u, h, k1):
    """The six further stages of one Dormand–Prince step, unrolled for speed.

    Returns the last stage derivative k7 (the next k1, FSAL), the 5th-order
    solution (the last stage point) and the local error estimate per state entry.
    """
    a2, a3, a4, a5, a6, a7 = _A[1:]
    x2 = [xi + h * (a2[0] * q1) for xi, q1 in zip(x, k1)]
    k2 = f(p, x2, u)
    x3 = [xi + h * (a3[0] * q1 + a3[1] * q2) for xi, q1, q2 in zip(x, k1, k2)]
    k3 = f(p, x3, u)
    x4 = [xi + h * (a4[0] * q1 + a4[1] * q2 + a4[2] * q3) for xi, q1, q2, q3 in zip(x, k1, k2, k3)]
    k4 = f(p, x4, u)
    x5 = [xi + h * (a5[0] * q1 + a5[1] * q2 + a5[2] * q3 + a5[3] * q4)
          for xi, q1, q2, q3, q4 in zip(x, k1, k2, k3, k4)]
    k5 = f(p, x5, u)
    x6 = [xi + h * (a6[0] * q1 + a6[1] * q2 + a6[2] * q3 + a6[3] * q4 + a6[4] * q5)
          for xi, q1, q2, q3, q4, q5 in zip(x, k1, k2, k3, k4, k5)]
    k6 = f(p, x6, u)
    x7 = [xi + h * (a7[0] * q1 + a7[2] * q3 + a7[3] * q4 + a7[4] * q5 + a7[5] * q6)
          for xi, q1, q3, q4, q5, q6 in zip(x, k1, k3, k4, k5, k6)]
    k7 = f(p, x7, u)
    e1, _, e3, e4, e5, e6, e7 = _E
    err = [h * (e1 * q1 + e3 * q3 + e4 * q4 + e5 * q5 + e6 * q6 + e7 * q7)
           for q1, q3, q4, q5, q6, q7 in zip(k1, k3, k4, k5, k6, k7)]
    return k7, x7, err
