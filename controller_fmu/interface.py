"""Names and units of the controller FMU's variables (docs/model.md §4).

Standard library only (bundled in the controller FMU).
"""

from __future__ import annotations

from plant_fmu.model import PARAMETER_INFO, STATE_NAMES, STATE_UNITS

#: Descriptions of a controller's six measured-state inputs, in STATE_NAMES order.
MEASURED_STATE_TEXT = ("measured motor angle", "measured gear angle", "measured arm angle",
                       "measured motor angular velocity", "measured gear angular velocity",
                       "measured arm angular velocity")

#: Units of each structure's premises, in rule-bit order.
PREMISE_UNITS = {
    "paper16": ("1/s2", "1/s2", "1/s", "1/s2"),
    "reduced4": ("N.m/rad", "N.m.s/rad"),
}


def gain_name(j: int, i: int) -> str:
    """FMI name of the gain of rule j on state i (both 1-based): ``K[j,i]``."""
    return f"K[{j},{i}]"


def gain_unit(i: int) -> str:
    """Unit of a gain on state i (1-based): torque per angle or per velocity."""
    return "N.m/rad" if i <= 3 else "N.m.s/rad"


def controller_units(structure: str, n_rules: int) -> dict[str, str]:
    """Unit of every Real variable of TSPDCController."""
    units = dict(zip(STATE_NAMES, STATE_UNITS))
    units.update({"theta_ref": "rad", "tau_in": "N.m", "tau_max": "N.m"})
    units.update({f"w[{j}]": "1" for j in range(1, n_rules + 1)})
    units.update({gain_name(j, i): gain_unit(i) for j in range(1, n_rules + 1) for i in range(1, 7)})
    for k, unit in enumerate(PREMISE_UNITS[structure], start=1):
        units[f"z_min[{k}]"] = unit
        units[f"z_max[{k}]"] = unit
    units.update({name: info[0] for name, info in PARAMETER_INFO.items()})
    return units


def add_measured_state_inputs(slave) -> None:
    """Add the six measured-state inputs to a controller slave (``slave.inputs[0:6]``, connected).

    ``slave`` is a ``fmu_common.slavebase.SlaveBase``; the inputs come first, as a master sets them.
    """
    for name, text in zip(STATE_NAMES, MEASURED_STATE_TEXT):
        slave.add_input(name, text)
