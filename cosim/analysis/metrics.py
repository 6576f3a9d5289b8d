"""Figures of merit of an arm trajectory (the paper's Sec. 7 quantities)."""

from __future__ import annotations

import numpy as np

from control_design.scenario import PAPER_RESULTS

#: The figures compared with the paper's, in table order: summary key -> label.
PAPER_FIGURES = (("settling_time_s", "settling time (2 %) [s]"),
                 ("peak_arm_velocity_rad_s", "peak arm velocity [rad/s]"),
                 ("peak_torque_Nm", "peak motor torque [N.m]"))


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


def paper_comparison(summary: dict) -> list[str]:
    """The lines of the "paper vs this run" table of a :func:`summarize` result."""
    lines = [f"{'':28s}{'paper':>12s}{'this run':>12s}"]
    lines += [f"{label:28s}{PAPER_RESULTS[key]:12.4g}{summary[key]:12.4g}" for key, label in PAPER_FIGURES]
    return lines
