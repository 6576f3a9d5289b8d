"""ArmPlant: the nonlinear arm as an FMI 2.0 co-simulation slave (pythonfmu).

Bundled as ``armplant_slave`` with the physics under ``armplant_rt`` (the build
renames the ``plant_fmu`` imports), so it shares no module name with another FMU.
Errors: a bad input or step size makes doStep return False, which pythonfmu maps
to fmi2Discard, after logging the reason; the state is left unchanged.
"""

from __future__ import annotations

import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from fmu_common import guards
from plant_fmu import integrator, model
from plant_fmu.interface import INTEGRATOR_PARAMETERS, STATE_DESCRIPTIONS

_PARAM = {"causality": Fmi2Causality.parameter, "variability": Fmi2Variability.fixed}


class ArmPlant(Fmi2Slave):
    """Motor–gear–arm chain with cubic gearbox spring and Stribeck friction."""

    author = "ts-pdc-cosim"
    description = "Flexible-joint arm of Al-Darraji et al. (CMC 2022), nonlinear plant, SI units"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=3.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.refused = ""
        defaults = model.ArmParams()
        self.par = {name: getattr(defaults, name) for name in model.PARAMETER_INFO}
        self.opt = {name: info[1] for name, info in INTEGRATOR_PARAMETERS.items()}
        self.fixed_substeps = 0
        self.x0 = [0.0] * 6
        self.x = [0.0] * 6
        self.tau_in = 0.0
        self.h_next = 0.0
        self.initialized = False
        self._m = model.bind(defaults)

        tau = Real("tau_in", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                   description="motor torque", getter=lambda: self.tau_in, setter=self._set_tau)
        self.register_variable(tau)
        self._tau_vr = tau.value_reference
        #: value reference of each output -> index of the state it shows (for get_real)
        self._output_index = {}
        for i, (name, text) in enumerate(zip(model.STATE_NAMES, STATE_DESCRIPTIONS)):
            var = Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                       description=text, getter=lambda i=i: self._state(i))
            self.register_variable(var)
            self._output_index[var.value_reference] = i
        y = Real("y", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                 description="paper output y = omega_motor", getter=lambda: self._state(3))
        self.register_variable(y)
        self._output_index[y.value_reference] = 3
        #: the outputs in their order (the six states, then y): what a master reads every step
        self._output_vrs = list(self._output_index)
        for name, (_, text) in model.PARAMETER_INFO.items():
            self.register_variable(Real(name, description=text, **_PARAM,
                                        getter=lambda n=name: self.par[n],
                                        setter=lambda v, n=name: self.par.__setitem__(n, v)))
        for i, (name, text) in enumerate(zip(model.STATE_NAMES, STATE_DESCRIPTIONS)):
            self.register_variable(Real(f"{name}_0", description=f"initial {text}", **_PARAM,
                                        getter=lambda i=i: self.x0[i],
                                        setter=lambda v, i=i: self.x0.__setitem__(i, v)))
        for name, (_, _, text) in INTEGRATOR_PARAMETERS.items():
            self.register_variable(Real(name, description=text, **_PARAM,
                                        getter=lambda n=name: self.opt[n],
                                        setter=lambda v, n=name: self.opt.__setitem__(n, v)))
        self.register_variable(Integer("fixed_substeps", **_PARAM,
                                       description="0: error-controlled integration; N > 0: N fixed RK4 "
                                       "substeps per communication step"))

    # -- variable access -------------------------------------------------------------------------
    # pythonfmu's get_real/set_real look every value reference up, check its type and call its
    # getter or setter. The master's per-step calls (the outputs, tau_in) take a direct path with
    # the same result; anything else goes the generic way, with its errors (KeyError for an
    # unknown value reference, TypeError for a non-Real one).
    def get_real(self, vrs):
        x = self.x if self.initialized else self.x0
        if vrs == self._output_vrs:
            return [x[0], x[1], x[2], x[3], x[4], x[5], x[3]]  # y = omega_motor
        index = self._output_index
        try:
            return [x[index[vr]] for vr in vrs]
        except KeyError:
            return super().get_real(vrs)

    def set_real(self, vrs, values):
        if len(vrs) == 1 and vrs[0] == self._tau_vr:
            self.tau_in = values[0]
        else:
            super().set_real(vrs, values)

    def _state(self, i: int) -> float:
        return self.x[i] if self.initialized else self.x0[i]

    def _set_tau(self, value: float) -> None:
        self.tau_in = value

    # -- lifecycle -------------------------------------------------------------------------------
    def exit_initialization_mode(self):
        problem = model.check_parameters(self.par) or self._check_options()
        if problem:
            # Raising here would give fmi2Fatal, but pythonfmu 0.7's exception path corrupts a
            # Python host's reference counts; so log the error and discard every doStep.
            self.refused = f"ArmPlant refuses to initialize: {problem}"
            self.log(self.refused, status=Fmi2Status.error)
            return
        self._m = model.bind(model.ArmParams(**self.par))
        self.x = list(self.x0)
        self.h_next = self.opt["max_substep"]
        self.initialized = True

    def _check_options(self) -> str | None:
        for i, v in enumerate(self.x0):
            if not math.isfinite(v):
                return f"parameter {model.STATE_NAMES[i]}_0 must be finite, got {v!r}"
        for name, v in self.opt.items():
            if not (math.isfinite(v) and v > 0.0):
                return f"parameter {name} must be > 0, got {v!r}"
        if self.fixed_substeps < 0:
            return f"parameter fixed_substeps must be >= 0, got {self.fixed_substeps}"
        return None

    def do_step(self, current_time: float, step_size: float) -> bool:
        problem = guards.step_refusal("ArmPlant", self.refused, step_size)
        if problem is None and (bad := guards.non_finite_input(("tau_in",), (self.tau_in,))):
            problem = f"ArmPlant: {bad} at t = {current_time:g} s"
        if problem:
            self.log(problem, status=Fmi2Status.error)
            return False
        try:
            if self.fixed_substeps > 0:
                x, h_next = integrator.rk4_advance(self._m, self.x, self.tau_in, step_size,
                                                   self.fixed_substeps), self.h_next
            else:
                opt = self.opt
                x, h_next, _ = integrator.dopri_advance(
                    self._m, self.x, self.tau_in, step_size, self.h_next,
                    opt["rtol"], opt["atol"], opt["atol_omega"], opt["max_substep"])
        except (ArithmeticError, ValueError) as e:
            self.log(f"ArmPlant: integration failed at t = {current_time:g} s: {e}", status=Fmi2Status.error)
            return False
        if not math.isfinite(x[0] + x[1] + x[2] + x[3] + x[4] + x[5]) and not all(map(math.isfinite, x)):
            self.log(f"ArmPlant: state became non-finite at t = {current_time:g} s", status=Fmi2Status.error)
            return False
        self.x, self.h_next = x, h_next
        return True

    # -- FMU state: everything that the next doStep depends on -----------------------------------
    def _get_fmu_state(self):
        return {"x": list(self.x), "x0": list(self.x0), "par": dict(self.par), "opt": dict(self.opt),
                "fixed_substeps": self.fixed_substeps, "tau_in": self.tau_in, "h_next": self.h_next,
                "initialized": self.initialized, "refused": self.refused}

    def _set_fmu_state(self, state):
        self.x, self.x0 = list(state["x"]), list(state["x0"])
        self.par, self.opt = dict(state["par"]), dict(state["opt"])
        self.fixed_substeps, self.tau_in = int(state["fixed_substeps"]), float(state["tau_in"])
        self.h_next, self.initialized = float(state["h_next"]), bool(state["initialized"])
        self.refused = str(state["refused"])
        if self.initialized:
            self._m = model.bind(model.ArmParams(**self.par))
