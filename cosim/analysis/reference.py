"""In-process reference simulations with scipy ``solve_ivp`` (no FMI).

The plant is ``plant_fmu.model.derivatives`` and the law ``controller_fmu.pdc``:
the same code the FMUs bundle, so a mismatch with the FMUs is a co-simulation
error, not a modeling one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from control_design.design import Design
from controller_fmu import pdc, saturation
from plant_fmu import model


@dataclass(frozen=True)
class Trajectory:
    """Sampled closed-loop trajectory: t (s), x (N×6, rad, rad/s), tau (N, N·m), w (N×r)."""

    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    w: np.ndarray


def pdc_law(design: Design, theta_ref: float = 0.0, tau_max: float = 0.0):
    """Return u(x) and w(x) of the design's PDC law (optionally saturated at ±tau_max)."""
    ts = design.ts
    gains, m = design.K.tolist(), model.bind(ts.params)

    def weights(x):
        return pdc.rule_weights(pdc.premise_values(ts.structure, m, x), ts.z_min, ts.z_max)

    def u(x):
        return saturation.saturate(pdc.pdc_torque(weights(x), gains, x, theta_ref), tau_max)

    return u, weights


def simulate_continuous(design: Design, x0, t_end: float = 3.0, theta_ref: float = 0.0,
                        n_out: int = 3001, rtol: float = 1e-10, atol: float = 1e-12) -> Trajectory:
    """Nonlinear plant under the continuous-time PDC law, from x0 over [0, t_end] s."""
    p = design.ts.params
    u, weights = pdc_law(design, theta_ref)
    t_eval = np.linspace(0.0, t_end, n_out)
    sol = solve_ivp(lambda t, x: model.derivatives(p, x, u(x)), (0.0, t_end), list(x0),
                    method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"reference simulation failed: {sol.message}")
    X = sol.y.T
    return Trajectory(sol.t, X, np.array([u(x) for x in X]), np.array([weights(x) for x in X]))


def simulate_sampled(design: Design, x0, t_end: float = 3.0, h: float = 1e-3, theta_ref: float = 0.0,
                     delay_steps: int = 0, tau_max: float = 0.0, rtol: float = 1e-10,
                     atol: float = 1e-12) -> Trajectory:
    """Nonlinear plant under the PDC law sampled every h s with a zero-order hold.

    ``delay_steps = 0`` applies u(x(t_k)) on [t_k, t_k+1) (Gauss–Seidel master);
    ``delay_steps = 1`` applies u(x(t_k−1)) (Jacobi master), and u(x(t_0)) on the first
    interval: the controller FMU computes u(x(t_0)) when it leaves initialization.
    """
    p = design.ts.params
    u, weights = pdc_law(design, theta_ref, tau_max)
    n = int(round(t_end / h))
    X = np.empty((n + 1, 6))
    tau = np.zeros(n + 1)
    X[0] = x0
    pending = [u(X[0])] * delay_steps
    for k in range(n):
        pending.append(u(X[k]))
        tau[k] = pending.pop(0)
        sol = solve_ivp(lambda t, x, uk=tau[k]: model.derivatives(p, x, uk), (k * h, (k + 1) * h), X[k],
                        method="DOP853", rtol=rtol, atol=atol)
        X[k + 1] = sol.y[:, -1]
    pending.append(u(X[n]))
    tau[n] = pending.pop(0)
    return Trajectory(np.arange(n + 1) * h, X, tau, np.array([weights(x) for x in X]))


def hold_response(p: model.ArmParams, x0, torques, h: float, rtol: float = 1e-10, atol: float = 1e-12) -> np.ndarray:
    """States of the open-loop plant under the held torques (N·m), one per hold interval of h s.

    solve_ivp (DOP853) over each interval from the state the previous one ended in, as an FMU
    is stepped; shape (len(torques) + 1, 6), x0 first.
    """
    x = np.array(x0, dtype=float)
    out = [x]
    for u in torques:
        x = solve_ivp(lambda t, y, u=u: model.derivatives(p, y, u), (0.0, h), x, method="DOP853",
                      rtol=rtol, atol=atol).y[:, -1]
        out.append(x)
    return np.array(out)
