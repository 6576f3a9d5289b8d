"""Zero-order-hold runs shared by the plant tests: scipy reference, FMU stepping, torques."""

from __future__ import annotations

import numpy as np

from cosim.analysis.reference import hold_response as scipy_zoh  # noqa: F401 - solve_ivp over each hold interval
from plant_fmu.model import STATE_NAMES


def fmu_zoh(plant, torques, h: float, t0: float = 0.0) -> np.ndarray:
    """States of a plant Component stepped with the held torques."""
    out = [plant.get(STATE_NAMES)]
    for k, u in enumerate(torques):
        plant.set({"tau_in": float(u)})
        plant.step(t0 + k * h, h)
        out.append(plant.get(STATE_NAMES))
    return np.array(out)


def rough_torque(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 2.0 * np.sin(np.arange(n) * 8e-3) + rng.normal(0.0, 1.0, n)
