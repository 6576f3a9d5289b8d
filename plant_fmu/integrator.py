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
#: The nonzero coefficients in the order dopri_advance unpacks them: a21 … a65, a71 a73 … a76, e1 e3 … e7.
_TABLEAU = (*_A[1], *_A[2], *_A[3], *_A[4], *_A[5], _A[6][0], *_A[6][2:], _E[0], *_E[2:])
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 5.0
#: Attempted steps allowed in one call: a diverging loop would otherwise grind on ever smaller steps.
MAX_ATTEMPTS = 20000


def rk4_advance(m: model.BoundModel, x: list[float], tau_in: float, h: float, n_substeps: int) -> list[float]:
    """Advance x by h (s) with ``n_substeps`` equal RK4 substeps at constant torque."""
    hs = h / n_substeps
    for _ in range(n_substeps):
        x = model.rk4_step(m.params, x, tau_in, hs)
    return x


def dopri_advance(
    m: model.BoundModel,
    x: list[float],
    tau_in: float,
    h: float,
    h_try: float,
    rtol: float,
    atol: float,
    atol_omega: float,
    max_substep: float = math.inf,
) -> tuple[list[float], float, int]:
    """Advance x by h (s) at constant torque with error control.

    Parameters
    ----------
    m : plant_fmu.model.BoundModel
        The plant, ``model.bind(params)``.
    h_try : float
        First internal step to try (s), normally the one returned by the previous call.
    rtol : float
        Relative tolerance of the mixed error norm (per state entry).
    atol, atol_omega : float
        Absolute tolerances on the three angles (rad) and on the three angular velocities (rad/s).
    max_substep : float
        Upper bound on an internal step (s).

    Returns
    -------
    x_new, h_next, n_evals : list of 6 floats, float, int
        State at the end of the step, step size to try first in the next call (the proposal
        after this call's first accepted step), derivative evaluations.

    Notes
    -----
    Unrolled over the six scalar states (no list per stage): the rates of the angles are the
    velocities of the stage state, those of the velocities come from
    ``m.accelerations``. Every entry is computed with the floating-point
    operations, in the order, of the textbook vector form (stage k_j, state entry i):
    ``y_i = x_i + h·(a_j1·k1_i + a_j2·k2_i + …)``, error ``h·Σ e_j·k_j,i``, and the RMS norm
    ``sqrt(Σ_i q_i·q_i / 6)`` with ``q_i = err_i / (atol_i + rtol·max(|x_i|, |x_new,i|))`` summed
    for i = 0…5 (atol_i = atol for the angles, atol_omega for the velocities);
    native/armplant/model.c does the same operations.

    Why a separate velocity tolerance: near rest the friction curve is stiff (≈ −1270 1/s for
    |ωm| < v_eps) and a tight absolute bound on the velocities forces steps far shorter than
    the angles need; docs/fmus.md has the measured trade-off.
    """
    # the tableau as locals (LOAD_FAST in the hot loop)
    (A21, A31, A32, A41, A42, A43, A51, A52, A53, A54, A61, A62, A63, A64, A65, A71, A73, A74, A75, A76,
     E1, E3, E4, E5, E6, E7) = _TABLEAU
    acc = m.accelerations
    x0, x1, x2, x3, x4, x5 = x
    u = tau_in
    # k1 = f(x): (x3, x4, x5, a1, b1, c1); after an accepted step k1 = k7 (FSAL), whose angle
    # rates are the velocities of the new x again.
    a1, b1, c1 = acc(x0, x1, x2, x3, x4, x5, u)
    t, n_evals = 0.0, 1
    step = min(h_try, max_substep, h)
    attempts = 0
    # The step proposed after the first accepted step is the one returned: every call starts
    # at a torque jump, which stirs up the fast friction mode, so the next call's first step
    # meets the same transient (the proposal at the end, after it has decayed, fails there on
    # about one call in five).
    h_next = None
    while h - t > 1e-15 * h:
        attempts += 1
        if attempts > MAX_ATTEMPTS:
            raise ArithmeticError(f"more than {MAX_ATTEMPTS} integrator steps in one communication step "
                                  f"(the state is diverging or too stiff)")
        last = step >= h - t
        hh = h - t if last else step
        # stage 2
        p20 = x0 + hh * (A21 * x3)
        p21 = x1 + hh * (A21 * x4)
        p22 = x2 + hh * (A21 * x5)
        v20 = x3 + hh * (A21 * a1)
        v21 = x4 + hh * (A21 * b1)
        v22 = x5 + hh * (A21 * c1)
        a2, b2, c2 = acc(p20, p21, p22, v20, v21, v22, u)
        # stage 3
        p30 = x0 + hh * (A31 * x3 + A32 * v20)
        p31 = x1 + hh * (A31 * x4 + A32 * v21)
        p32 = x2 + hh * (A31 * x5 + A32 * v22)
        v30 = x3 + hh * (A31 * a1 + A32 * a2)
        v31 = x4 + hh * (A31 * b1 + A32 * b2)
        v32 = x5 + hh * (A31 * c1 + A32 * c2)
        a3, b3, c3 = acc(p30, p31, p32, v30, v31, v32, u)
        # stage 4
        p40 = x0 + hh * (A41 * x3 + A42 * v20 + A43 * v30)
        p41 = x1 + hh * (A41 * x4 + A42 * v21 + A43 * v31)
        p42 = x2 + hh * (A41 * x5 + A42 * v22 + A43 * v32)
        v40 = x3 + hh * (A41 * a1 + A42 * a2 + A43 * a3)
        v41 = x4 + hh * (A41 * b1 + A42 * b2 + A43 * b3)
        v42 = x5 + hh * (A41 * c1 + A42 * c2 + A43 * c3)
        a4, b4, c4 = acc(p40, p41, p42, v40, v41, v42, u)
        # stage 5
        p50 = x0 + hh * (A51 * x3 + A52 * v20 + A53 * v30 + A54 * v40)
        p51 = x1 + hh * (A51 * x4 + A52 * v21 + A53 * v31 + A54 * v41)
        p52 = x2 + hh * (A51 * x5 + A52 * v22 + A53 * v32 + A54 * v42)
        v50 = x3 + hh * (A51 * a1 + A52 * a2 + A53 * a3 + A54 * a4)
        v51 = x4 + hh * (A51 * b1 + A52 * b2 + A53 * b3 + A54 * b4)
        v52 = x5 + hh * (A51 * c1 + A52 * c2 + A53 * c3 + A54 * c4)
        a5, b5, c5 = acc(p50, p51, p52, v50, v51, v52, u)
        # stage 6
        p60 = x0 + hh * (A61 * x3 + A62 * v20 + A63 * v30 + A64 * v40 + A65 * v50)
        p61 = x1 + hh * (A61 * x4 + A62 * v21 + A63 * v31 + A64 * v41 + A65 * v51)
        p62 = x2 + hh * (A61 * x5 + A62 * v22 + A63 * v32 + A64 * v42 + A65 * v52)
        v60 = x3 + hh * (A61 * a1 + A62 * a2 + A63 * a3 + A64 * a4 + A65 * a5)
        v61 = x4 + hh * (A61 * b1 + A62 * b2 + A63 * b3 + A64 * b4 + A65 * b5)
        v62 = x5 + hh * (A61 * c1 + A62 * c2 + A63 * c3 + A64 * c4 + A65 * c5)
        a6, b6, c6 = acc(p60, p61, p62, v60, v61, v62, u)
        # stage 7: the 5th-order solution (b = a7, so its rates are the next k1)
        n0 = x0 + hh * (A71 * x3 + A73 * v30 + A74 * v40 + A75 * v50 + A76 * v60)
        n1 = x1 + hh * (A71 * x4 + A73 * v31 + A74 * v41 + A75 * v51 + A76 * v61)
        n2 = x2 + hh * (A71 * x5 + A73 * v32 + A74 * v42 + A75 * v52 + A76 * v62)
        n3 = x3 + hh * (A71 * a1 + A73 * a3 + A74 * a4 + A75 * a5 + A76 * a6)
        n4 = x4 + hh * (A71 * b1 + A73 * b3 + A74 * b4 + A75 * b5 + A76 * b6)
        n5 = x5 + hh * (A71 * c1 + A73 * c3 + A74 * c4 + A75 * c5 + A76 * c6)
        a7, b7, c7 = acc(n0, n1, n2, n3, n4, n5, u)
        n_evals += 6
        # local error estimate per entry, scaled, summed in entry order
        e = hh * (E1 * x3 + E3 * v30 + E4 * v40 + E5 * v50 + E6 * v60 + E7 * n3)
        a = x0 if x0 >= 0.0 else -x0
        b = n0 if n0 >= 0.0 else -n0
        q = e / (atol + rtol * (b if b > a else a))
        s = q * q
        e = hh * (E1 * x4 + E3 * v31 + E4 * v41 + E5 * v51 + E6 * v61 + E7 * n4)
        a = x1 if x1 >= 0.0 else -x1
        b = n1 if n1 >= 0.0 else -n1
        q = e / (atol + rtol * (b if b > a else a))
        s += q * q
        e = hh * (E1 * x5 + E3 * v32 + E4 * v42 + E5 * v52 + E6 * v62 + E7 * n5)
        a = x2 if x2 >= 0.0 else -x2
        b = n2 if n2 >= 0.0 else -n2
        q = e / (atol + rtol * (b if b > a else a))
        s += q * q
        e = hh * (E1 * a1 + E3 * a3 + E4 * a4 + E5 * a5 + E6 * a6 + E7 * a7)
        a = x3 if x3 >= 0.0 else -x3
        b = n3 if n3 >= 0.0 else -n3
        q = e / (atol_omega + rtol * (b if b > a else a))
        s += q * q
        e = hh * (E1 * b1 + E3 * b3 + E4 * b4 + E5 * b5 + E6 * b6 + E7 * b7)
        a = x4 if x4 >= 0.0 else -x4
        b = n4 if n4 >= 0.0 else -n4
        q = e / (atol_omega + rtol * (b if b > a else a))
        s += q * q
        e = hh * (E1 * c1 + E3 * c3 + E4 * c4 + E5 * c5 + E6 * c6 + E7 * c7)
        a = x5 if x5 >= 0.0 else -x5
        b = n5 if n5 >= 0.0 else -n5
        q = e / (atol_omega + rtol * (b if b > a else a))
        s += q * q
        err = math.sqrt(s / 6.0)
        factor = _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, max(_MIN_FACTOR, _SAFETY * err ** -0.2))
        if err <= 1.0:
            t = h if last else t + hh
            x0, x1, x2, x3, x4, x5 = n0, n1, n2, n3, n4, n5
            a1, b1, c1 = a7, b7, c7
            proposal = min(hh * factor, max_substep)
            if not last or hh == step:
                step = proposal
            if h_next is None:
                h_next = proposal
        else:
            step = hh * max(factor, _MIN_FACTOR)
            if step < 1e-14:
                raise ArithmeticError("integrator step size underflow")
    return [x0, x1, x2, x3, x4, x5], step if h_next is None else h_next, n_evals
