"""The sampled loop: zero-order-hold discretization, and whether a design's loop is stable at the master's step."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization x⁺ = Φx + Γu of ẋ = Ax + Bu over a step of h (s).

    A is n×n, B is n×m; returns Φ = e^{Ah} (n×n) and Γ = ∫₀ʰ e^{As} ds B (n×m), both from one
    matrix exponential of the augmented system.
    """
    n, m = B.shape
    M = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
    return M[:n, :n], M[:n, n:]


def sampled_vertex_radius(A: np.ndarray, B: np.ndarray, K: np.ndarray, h: float, delay_steps: int) -> float:
    """Largest spectral radius over the vertices of the ZOH-sampled loop x⁺ = Φx + Γu.

    ``delay_steps`` 0: u_k = K x_k (Gauss–Seidel); 1: u_k = K x_{k−1} (Jacobi). A value ≥ 1 means
    that at least one local loop is unstable at this step (necessary, not sufficient, for the
    fuzzy loop).
    """
    m = B.shape[1]
    worst = 0.0
    for Aj, Kj in zip(A, K):
        Phi, Gam = zoh(Aj, B, h)
        Kj = np.atleast_2d(Kj)
        if delay_steps == 0:
            closed = Phi + Gam @ Kj
        else:
            closed = np.block([[Phi, Gam], [Kj, np.zeros((m, m))]])
        worst = max(worst, float(np.abs(np.linalg.eigvals(closed)).max()))
    return worst


def step_warning(design: dict, h: float, ordering: str) -> str | None:
    """A warning when the design's closed-loop poles are too fast for the sampled loop at step h."""
    from control_design.tsmodel import Region, build_ts_model
    from plant_fmu.model import ArmParams

    ts = build_ts_model(ArmParams(**design["params"]), design["structure"], Region(**design["region"]))
    K = np.array(design["gains"])
    delay = 1 if ordering == "jacobi" else 0
    radius = sampled_vertex_radius(ts.A, ts.B, K, h, delay)
    rho_h = float(design.get("closed_loop_radius", np.nan)) * h
    if radius >= 1.0:
        return (f"the sampled loop is unstable at step {h:g} s with {ordering} ordering: a vertex loop has "
                f"spectral radius {radius:.4f} >= 1 (closed-loop pole radius x h = {rho_h:.3g}); use a smaller "
                f"--step or a design with --pole-radius")
    if rho_h > 2.0:
        return (f"closed-loop pole radius x h = {rho_h:.3g} > 2 at step {h:g} s: the sampled loop is stable at "
                f"the vertices (radius {radius:.4f}) but close to its Nyquist band")
    return None
