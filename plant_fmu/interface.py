"""Names, units and descriptions of the FMU interfaces (docs/model.md §4), and the
SI definitions of every unit they use. Standard library only (bundled in the FMUs).
"""

from __future__ import annotations

from plant_fmu.model import PARAMETER_INFO, STATE_NAMES, STATE_UNITS

#: unit name -> SI base-unit exponents (FMI 2.0 <BaseUnit>); "1" is dimensionless.
UNIT_DEFINITIONS = {
    "1": {},
    "s": {"s": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m/rad3": {"kg": 1, "m": 2, "s": -2, "rad": -3},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
}

STATE_DESCRIPTIONS = (
    "motor angle", "gear angle", "arm angle",
    "motor angular velocity", "gear angular velocity", "arm angular velocity",
)

#: Integrator settings of the plant FMU: name -> (unit, default, description).
INTEGRATOR_PARAMETERS = {
    "rtol": ("1", 1e-9, "relative tolerance of the error-controlled Dormand-Prince 5(4) integrator"),
    "atol": ("rad", 1e-11, "absolute tolerance of the integrator on the angles"),
    "atol_omega": ("rad/s", 1e-9, "absolute tolerance of the integrator on the angular velocities"),
    "max_substep": ("s", 1e-3, "largest internal integration step"),
}


def plant_units() -> dict[str, str]:
    """Unit of every Real variable of ArmPlant."""
    units = {"tau_in": "N.m", "y": "rad/s"}
    units.update(zip(STATE_NAMES, STATE_UNITS))
    units.update({name: info[0] for name, info in PARAMETER_INFO.items()})
    units.update({f"{name}_0": unit for name, unit in zip(STATE_NAMES, STATE_UNITS)})
    units.update({name: info[0] for name, info in INTEGRATOR_PARAMETERS.items()})
    return units
