"""ArmPlant: the nonlinear arm as an FMI 2.0 co-simulation slave (pythonfmu).

Bundled as ``armplant_slave`` with the physics under ``armplant_rt`` (the build
renames the ``plant_fmu`` imports), so it shares no module name with another FMU.
Errors: a bad input, step size or communication point, or a doStep outside step mode,
makes doStep return False, which pythonfmu maps to fmi2Discard, after logging the reason;
the state is left unchanged. Other refused calls (fmu_common/slavebase.py) log an error.
"""

from __future__ import annotations

import math

from fmu_common.slavebase import SlaveBase
from plant_fmu import integrator, model
from plant_fmu.interface import INTEGRATOR_PARAMETERS, STATE_DESCRIPTIONS


class ArmPlant(SlaveBase):
    """Motor–gear–arm chain with cubic gearbox spring and Stribeck friction."""

    description = "Flexible-joint arm of Al-Darraji et al. (CMC 2022), nonlinear plant, SI units"
    state_attributes = ("x", "x0", "par", "opt", "fixed_substeps", "h_next")
    step_attributes = ("x", "h_next")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        defaults = model.ArmParams()
        self.par = {name: getattr(defaults, name) for name in model.PARAMETER_INFO}
        self.opt = {name: info[1] for name, info in INTEGRATOR_PARAMETERS.items()}
        self.fixed_substeps = 0
        self.x0 = [0.0] * 6
        self.x = [0.0] * 6
        self.h_next = 0.0
        self._m = model.bind(defaults)

        self.add_input("tau_in", "motor torque")  # self.inputs[0]
        for name, text in zip(model.STATE_NAMES, STATE_DESCRIPTIONS):
            self.add_output(name, text)
        self.add_output("y", "paper output y = omega_motor")
        for name, (_, text) in model.PARAMETER_INFO.items():
            self.add_item_parameter(name, text, "par", name)
        for i, (name, text) in enumerate(zip(model.STATE_NAMES, STATE_DESCRIPTIONS)):
            self.add_item_parameter(f"{name}_0", f"initial {text}", "x0", i)
        for name, (_, _, text) in INTEGRATOR_PARAMETERS.items():
            self.add_item_parameter(name, text, "opt", name)
        self.add_parameter("fixed_substeps", "0: error-controlled integration; N > 0: N fixed RK4 "
                           "substeps per communication step", integer=True)

    def output_values(self) -> list[float]:
        x = self.x if self.initialized else self.x0  # the outputs show the initial state until then
        return [x[0], x[1], x[2], x[3], x[4], x[5], x[3]]  # y = omega_motor

    # -- lifecycle -------------------------------------------------------------------------------
    def check(self) -> str | None:
        problem = model.check_parameters(self.par)
        if problem:
            return problem
        for i, v in enumerate(self.x0):
            if not math.isfinite(v):
                return f"parameter {model.STATE_NAMES[i]}_0 must be finite, got {v!r}"
        for name, v in self.opt.items():
            if not (math.isfinite(v) and v > 0.0):
                return f"parameter {name} must be > 0, got {v!r}"
        if not 0 <= self.fixed_substeps <= integrator.MAX_ATTEMPTS:
            return (f"parameter fixed_substeps must be in [0, {integrator.MAX_ATTEMPTS}], "
                    f"got {self.fixed_substeps}")
        return None

    def start(self) -> None:
        self._m = model.bind(model.ArmParams(**self.par))
        self.x = list(self.x0)
        self.h_next = self.opt["max_substep"]

    def step(self, t: float, h: float) -> bool:
        tau = self.inputs[0]
        try:
            if self.fixed_substeps > 0:
                x, h_next = integrator.rk4_advance(self._m, self.x, tau, h, self.fixed_substeps), self.h_next
            else:
                opt = self.opt
                x, h_next, _ = integrator.dopri_advance(self._m, self.x, tau, h, self.h_next, opt["rtol"],
                                                        opt["atol"], opt["atol_omega"], opt["max_substep"])
        except (ArithmeticError, ValueError) as e:
            return self.fail(f"integration failed at t = {t:g} s: {e}")
        if not math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5]) and not all(map(math.isfinite, x)):
            return self.fail(f"state became non-finite at t = {t:g} s")
        self.x, self.h_next = x, h_next
        return True

    def restored(self) -> None:
        if self.initialized:  # the bound model is derived from par, not part of the state
            self._m = model.bind(model.ArmParams(**self.par))
