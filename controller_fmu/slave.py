"""TSPDCController: the T–S PDC law as an FMI 2.0 co-simulation slave (pythonfmu).

Bundled as ``tspdc_slave`` with its runtime under ``tspdc_rt`` (the build renames
the project imports) and the design in ``resources/tspdc_design.json``.

Timing: doStep(t_k, h) computes τ_in from the inputs set at t_k, so a master that
steps the controller before the plant (Gauss–Seidel) closes a zero-delay
sample-and-hold loop. Errors make doStep return False (fmi2Discard) after logging; other
refused calls log an error (fmu_common/slavebase.py).
A missing or broken design file makes exitInitializationMode refuse (logged error);
the variables it would have given (weights, gains, premise bounds) are then absent.
"""

from __future__ import annotations

import math
from dataclasses import asdict

from pythonfmu import Fmi2Variability

from controller_fmu import pdc, saturation
from controller_fmu.interface import add_measured_state_inputs, gain_name
from fmu_common.slavebase import SlaveBase, finite_number, finite_numbers, json_object
from plant_fmu import model

DESIGN_FILE = "tspdc_design.json"
_DISCRETE = Fmi2Variability.discrete


def read_design(data) -> tuple[str, list[list[float]], list[float], list[float], dict[str, float]]:
    """(structure, gains, z_min, z_max, params) of a design file's JSON; ValueError or KeyError
    saying what is wrong when it does not describe a design this controller can run."""
    data = json_object(data, "the design")
    structure = data["structure"]
    if structure not in pdc.STRUCTURES:
        raise ValueError(f"unknown T-S structure {structure!r}; known: {', '.join(pdc.STRUCTURES)}")
    names = pdc.STRUCTURES[structure]
    premises = data["premises"]
    if not isinstance(premises, list) or len(premises) != len(names):
        raise ValueError(f"structure {structure} has the premises {', '.join(names)}, "
                         f"got {len(premises) if isinstance(premises, list) else repr(premises)}")
    z_min, z_max = [], []
    for k, (premise, name) in enumerate(zip(premises, names), start=1):
        premise = json_object(premise, f"premise {k}")
        if premise.get("name", name) != name:
            raise ValueError(f"premise {k} of structure {structure} is {name}, got {premise['name']!r}")
        z_min.append(finite_number(premise["z_min"], f"z_min of premise {name}"))
        z_max.append(finite_number(premise["z_max"], f"z_max of premise {name}"))
    gains = data["gains"]
    n_rules = 2 ** len(names)
    if not isinstance(gains, list) or len(gains) != n_rules:
        raise ValueError(f"gains must be {n_rules} rows of 6 (one per rule), "
                         f"got {len(gains) if isinstance(gains, list) else repr(gains)}")
    K = [finite_numbers(row, f"gain row {j}", 6) for j, row in enumerate(gains, start=1)]
    params = json_object(data["params"], "params")
    par = {name: finite_number(params[name], f"params {name}") for name in model.PARAMETER_INFO}
    return structure, K, z_min, z_max, par


class TSPDCController(SlaveBase):
    """Takagi–Sugeno PDC state feedback u = Σ wⱼ(z) Kⱼ (x − x_ref)."""

    description = "Takagi-Sugeno PDC controller for the flexible-joint arm, gains from LMIs"
    state_attributes = ("tau_max", "tau_in", "w", "in_region", "K", "z_min", "z_max", "par")
    step_attributes = ("tau_in", "w", "in_region")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        design = self.read_resource(DESIGN_FILE, read_design)
        if design is None:  # refused at initialization: no rules, no premises
            design = ("", [], [], [], asdict(model.ArmParams()))
        self.structure, self.K, self.z_min, self.z_max, self.par = design
        n_rules = len(self.K)
        self.tau_max = 0.0
        self.tau_in = 0.0
        self.w = [1.0 / n_rules] * n_rules if n_rules else []
        self.in_region = True
        self._m = None  # model.bind(params) once initialized

        add_measured_state_inputs(self)  # self.inputs[0:6]
        self.add_input("theta_ref", "arm set-point", connected=False)  # self.inputs[6]
        self.add_output("tau_in", "commanded motor torque (held over the step)", _DISCRETE)
        for j in range(1, n_rules + 1):
            self.add_output(f"w[{j}]", f"normalized weight of rule {j}", _DISCRETE)
        self.add_flag_output("in_region", "premises inside the designed region")
        for j in range(n_rules):
            for i in range(6):
                self.add_item_parameter(gain_name(j + 1, i + 1), f"gain of rule {j + 1} on {model.STATE_NAMES[i]}",
                                        "K", j, i)
        self.add_parameter("tau_max", "torque saturation, 0 = none")
        for k, name in enumerate(pdc.STRUCTURES.get(self.structure, ())):
            for bound in ("min", "max"):
                self.add_item_parameter(f"z_{bound}[{k + 1}]", f"{bound} of premise {name} over the designed region",
                                        f"z_{bound}", k)
        for name, (_, text) in model.PARAMETER_INFO.items():
            self.add_item_parameter(name, f"{text} (for the premises)", "par", name)

    def output_values(self) -> list[float]:
        return [self.tau_in, *self.w]

    # -- lifecycle -------------------------------------------------------------------------------
    def check(self) -> str | None:
        problem = model.check_parameters(self.par)
        if problem:
            return problem
        for j, row in enumerate(self.K):
            for i, v in enumerate(row):
                if not math.isfinite(v):
                    return f"parameter {gain_name(j + 1, i + 1)} must be finite, got {v!r}"
        for k, (lo, hi) in enumerate(zip(self.z_min, self.z_max)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                return f"parameters z_min[{k + 1}] < z_max[{k + 1}] required, got {lo!r}, {hi!r}"
        return saturation.torque_limit_problem(self.tau_max)

    def start(self) -> None:
        self._m = model.bind(model.ArmParams(**self.par))
        if self.inputs_finite(self.time):  # the first output, from the initial inputs
            self.step(self.time, 0.0)

    def step(self, t: float, h: float) -> bool:
        u = self.inputs
        x = u[:6]
        z = pdc.premise_values(self.structure, self._m, x)
        inside = pdc.in_bounds(z, self.z_min, self.z_max)
        w = pdc.rule_weights(z, self.z_min, self.z_max)
        tau = pdc.pdc_torque(w, self.K, x, u[6])
        problem = saturation.torque_problem(tau, t)
        if problem:
            return self.fail(problem)
        if self.in_region and not inside:
            self.warn(f"premises left the designed region at t = {t:g} s (memberships clipped)")
        self.in_region, self.w = inside, w
        self.tau_in = saturation.saturate(tau, self.tau_max)
        return True

    def restored(self) -> None:
        self._m = model.bind(model.ArmParams(**self.par)) if self.initialized else None
