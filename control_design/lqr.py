"""LQR gain at the nominal operating point: the baseline of ``LinearController.fmu``.

The linear controller is the baseline the T–S PDC design is compared with
(``python -m cosim compare``). Its gain is an LQR on the plant linearized at the
nominal operating point Δ = 0, ω = 0 (docs/model.md §1: K_gb = k_gb1, K_f = F_s/v_eps + F_v),

    A0 = A(K_gb(0), K_f(0)),   B = e₄/J_m,   u = K (x − x_ref),   K = −R⁻¹ Bᵀ P,

with P from ``scipy.linalg.solve_continuous_are``. ``alpha`` > 0 asks for a prescribed
degree of stability (Anderson & Moore): the CARE is solved for A0 + αI, which minimizes
∫ e^{2αt} (eᵀ Q e + r u²) dt and puts every nominal closed-loop pole left of −α.

Default weights, chosen for a fair comparison with the default T–S design
(paper16, α = 3 s⁻¹, μ = 10 N·m):

* Q = I₆ (SI units: rad and rad/s weighted alike; no state singled out),
* α = 3 s⁻¹, the decay rate the T–S design guarantees, so both meet the same
  nominal speed specification,
* r tuned (:func:`match_peak_r`) so that the LQR's peak |τ_in| on the paper's
  scenario (arm at 2°, h = 1e-3 s, zero-order hold) equals the T–S design's
  (≈ 4.73 N·m): the same actuator effort where the T–S design is certified.
  :data:`DEFAULT_R` is that value for the default design and plant.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_continuous_are

from control_design.sampling import zoh
from control_design.scenario import DEFAULT_ALPHA, PAPER_X0
from plant_fmu import model
from plant_fmu.model import ArmParams

#: Default state weights (diagonal of Q); the decay-rate shift is the T–S default α (see the module docstring).
DEFAULT_Q = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
#: r (1/(N·m)²) that matches the default T–S design's peak torque on the paper scenario.
DEFAULT_R = 5.349e-3


def nominal_linearization(params: ArmParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A0, B) of the plant at Δ = 0, ω = 0: A0 is 6×6 (1/s, 1/s²), B has shape (6, 1)."""
    p = params or ArmParams()
    A = np.array(model.state_matrix(p, model.gearbox_stiffness(p, 0.0), model.friction_secant(p, 0.0)))
    B = np.array(model.input_vector(p)).reshape(6, 1)
    return A, B


def lqr_gain(params: ArmParams | None = None, q=DEFAULT_Q, r: float = DEFAULT_R,
             alpha: float = DEFAULT_ALPHA) -> np.ndarray:
    """LQR gain row K (6,) for u = K (x − x_ref) at the nominal operating point.

    ``q``: the 6 diagonal weights of Q (or a 6×6 symmetric positive semi-definite matrix);
    ``r`` > 0: the input weight (1/(N·m)²); ``alpha`` ≥ 0: prescribed degree of stability
    (1/s). Raises ValueError for weights the Riccati equation cannot take.
    """
    A, B = nominal_linearization(params)
    Q = np.diag(np.asarray(q, dtype=float)) if np.ndim(q) == 1 else np.asarray(q, dtype=float)
    if Q.shape != (6, 6) or not np.all(np.isfinite(Q)) or np.any(np.linalg.eigvalsh(0.5 * (Q + Q.T)) < -1e-12):
        raise ValueError("Q must be 6 non-negative diagonal weights or a 6x6 positive semi-definite matrix")
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"r must be > 0, got {r!r}")
    if not (math.isfinite(alpha) and alpha >= 0.0):
        raise ValueError(f"alpha must be >= 0 1/s, got {alpha!r}")
    try:
        P = solve_continuous_are(A + alpha * np.eye(6), B, 0.5 * (Q + Q.T), np.array([[r]]))
    except (np.linalg.LinAlgError, ValueError) as e:
        raise ValueError(f"no stabilizing Riccati solution for these weights: {e}") from None
    K = -(B.T @ P).ravel() / r
    if not np.all(np.isfinite(K)):
        raise ValueError("the Riccati solution gives a non-finite gain")
    return K


def sampled_peak_torque(law, params: ArmParams | None = None, x0=PAPER_X0, t_end: float = 0.5, h: float = 1e-3,
                        substeps: int = 4, stop_above: float = math.inf) -> float:
    """Peak |τ| of the nonlinear plant under ``law(x) -> τ`` sampled every h s (zero-order hold,
    as the Gauss–Seidel master), RK4 with ``substeps`` per step. Returns inf on divergence and
    as soon as |τ| > ``stop_above`` (a bisection only needs to know that)."""
    p = params or ArmParams()
    x = [float(v) for v in x0]
    peak = 0.0
    for _ in range(int(round(t_end / h))):
        tau = float(law(x))
        if not math.isfinite(tau):
            return math.inf
        peak = max(peak, abs(tau))
        if peak > stop_above:
            return math.inf
        for _ in range(substeps):
            x = model.rk4_step(p, x, tau, h / substeps)
        if not all(math.isfinite(v) and abs(v) < 1e6 for v in x):
            return math.inf
    return peak


def linear_law(K, theta_ref: float = 0.0):
    """u(x) = K (x − x_ref) as a Python function."""
    k = [float(v) for v in K]
    ref = (theta_ref,) * 3 + (0.0,) * 3
    return lambda x: sum(a * (b - c) for a, b, c in zip(k, x, ref))


def sampled_loop_radius(K, params: ArmParams | None = None, h: float = 1e-3, omega_max: float = 10.0) -> float:
    """Largest |z| of the zero-order-hold loop x⁺ = (Ad + Bd K) x of the plant linearized at
    Δ = 0 with the friction secant at ω = 0 and at ``omega_max`` (the two ends of its range).
    ≥ 1 means that the sampled loop (communication step h) is unstable there."""
    p = params or ArmParams()
    k = np.asarray(K, dtype=float).reshape(1, 6)
    B = np.array(model.input_vector(p)).reshape(6, 1)
    radius = 0.0
    for K_f in (model.friction_secant(p, 0.0), model.friction_secant(p, omega_max)):
        A = np.array(model.state_matrix(p, model.gearbox_stiffness(p, 0.0), K_f))
        Phi, Gam = zoh(A, B, h)
        radius = max(radius, float(np.abs(np.linalg.eigvals(Phi + Gam @ k)).max()))
    return radius


def match_peak_r(target_peak: float, params: ArmParams | None = None, q=DEFAULT_Q, alpha: float = DEFAULT_ALPHA,
                 x0=PAPER_X0, log10_r=(-9.0, 2.0), iterations: int = 22) -> float:
    """r such that the LQR's peak |τ| on the scenario x0 → 0 equals ``target_peak`` (N·m).

    Bisection on log10 r (the peak falls as r grows); the peak is that of
    :func:`sampled_peak_torque` over the first 0.5 s. A gain whose sampled loop is unstable
    (:func:`sampled_loop_radius` ≥ 1) counts as too aggressive, so when the target cannot be
    reached with a stable sampled loop the answer is the stability limit and its peak is
    below the target (check with :func:`sampled_peak_torque`). Raises ValueError when no r
    in ``log10_r`` brings the peak down to the target.
    """
    if not (math.isfinite(target_peak) and target_peak > 0.0):
        raise ValueError(f"target peak torque must be > 0 N.m, got {target_peak!r}")

    def too_big(lr: float) -> bool:
        K = lqr_gain(params, q, 10.0 ** lr, alpha)
        if sampled_loop_radius(K, params) >= 1.0:
            return True
        return sampled_peak_torque(linear_law(K), params, x0, stop_above=target_peak) > target_peak

    lo, hi = log10_r
    if too_big(hi):
        raise ValueError(f"even r = 1e{hi:g} gives a peak torque above {target_peak:.4g} N.m")
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if too_big(mid):
            lo = mid
        else:
            hi = mid
    return float(10.0 ** hi)
