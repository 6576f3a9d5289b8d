"""Figures of merit of an arm trajectory (the paper's Sec. 7 quantities)."""

from __future__ import annotations

import numpy as np

#: The paper's reported results (Sec. 7, Figs. 2–3).
PAPER_RESULTS = {"settling_time_s": 1.5, "peak_torque_Nm": 7880.0, "peak_arm_velocity_rad_s": 7.8}


def settling_time(t, error, band: float = 0.02) -> float:
    """First time after which |error| stays within ``band``·|error[0]| (s).

    Returns inf when the error is still outside the band at the last sample.
    """
    t = np.asarray(t)
    e = np.abs(np.asarray(error))
    tol = band * e[0] if e[0] > 0 else band
    outside = np.nonzero(e > tol)[0]
    if len(outside) == 0:
        return float(t[0])
    k = outside[-1]
    return float("inf") if k == len(t) - 1 else float(t[k + 1])


def summarize(t, theta_arm, omega_arm, tau, theta_ref: float = 0.0) -> dict:
    """Settling time (2 % band), peak |τ_in|, peak |ω_arm| and the final arm error."""
    err = np.asarray(theta_arm) - theta_ref
    return {
        "settling_time_s": settling_time(t, err),
        "peak_torque_Nm": float(np.max(np.abs(tau))),
        "peak_arm_velocity_rad_s": float(np.max(np.abs(omega_arm))),
        "final_arm_error_rad": float(err[-1]),
    }
