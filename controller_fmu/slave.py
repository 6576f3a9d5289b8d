"""TSPDCController: the T–S PDC law as an FMI 2.0 co-simulation slave (pythonfmu).

Bundled as ``tspdc_slave`` with its runtime under ``tspdc_rt`` (the build renames
the project imports) and the design in ``resources/tspdc_design.json``.

Timing: doStep(t_k, h) computes τ_in from the inputs set at t_k, so a master that
steps the controller before the plant (Gauss–Seidel) closes a zero-delay
sample-and-hold loop. Errors make doStep return False (fmi2Discard) after logging.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from controller_fmu import pdc, saturation
from controller_fmu.interface import gain_name
from fmu_common import guards
from plant_fmu import model

DESIGN_FILE = "tspdc_design.json"
_PARAM = {"causality": Fmi2Causality.parameter, "variability": Fmi2Variability.fixed}
_INPUT_TEXT = ("measured motor angle", "measured gear angle", "measured arm angle",
               "measured motor angular velocity", "measured gear angular velocity",
               "measured arm angular velocity")
_INPUT_NAMES = (*model.STATE_NAMES, "theta_ref")


class TSPDCController(Fmi2Slave):
    """Takagi–Sugeno PDC state feedback u = Σ wⱼ(z) Kⱼ (x − x_ref)."""

    author = "ts-pdc-cosim"
    description = "Takagi-Sugeno PDC controller for the flexible-joint arm, gains from LMIs"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=3.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.refused = ""
        design = json.loads((Path(self.resources) / DESIGN_FILE).read_text())
        self.structure = design["structure"]
        self.n_rules = len(design["gains"])
        self.K = [list(map(float, row)) for row in design["gains"]]
        self.z_min = [float(p["z_min"]) for p in design["premises"]]
        self.z_max = [float(p["z_max"]) for p in design["premises"]]
        self.par = {name: float(design["params"][name]) for name in model.PARAMETER_INFO}
        self.x = [0.0] * 6
        self.theta_ref = 0.0
        self.tau_max = 0.0
        self.tau_in = 0.0
        self.w = [1.0 / self.n_rules] * self.n_rules
        self.in_region = True
        self._m = None  # model.bind(params) once initialized

        #: value reference -> index in self.x of the state inputs; of the outputs in [tau_in, *w]
        self._input_index, self._output_index = {}, {}
        for i, (name, text) in enumerate(zip(model.STATE_NAMES, _INPUT_TEXT)):
            var = Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                       description=text, getter=lambda i=i: self.x[i], setter=lambda v, i=i: self.x.__setitem__(i, v))
            self.register_variable(var)
            self._input_index[var.value_reference] = i
        self.register_variable(Real("theta_ref", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous, description="arm set-point"))
        var = Real("tau_in", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                   description="commanded motor torque (held over the step)", getter=lambda: self.tau_in, setter=None)
        self.register_variable(var)
        self._output_index[var.value_reference] = 0
        for j in range(self.n_rules):
            var = Real(f"w[{j + 1}]", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                       description=f"normalized weight of rule {j + 1}", getter=lambda j=j: self.w[j], setter=None)
            self.register_variable(var)
            self._output_index[var.value_reference] = j + 1
        self._input_vrs, self._output_vrs = list(self._input_index), list(self._output_index)
        var = Boolean("in_region", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                      description="premises inside the designed region", getter=lambda: self.in_region, setter=None)
        self.register_variable(var)
        self._in_region_vr = var.value_reference
        for j in range(self.n_rules):
            for i in range(6):
                self.register_variable(Real(gain_name(j + 1, i + 1), **_PARAM,
                                            description=f"gain of rule {j + 1} on {model.STATE_NAMES[i]}",
                                            getter=lambda j=j, i=i: self.K[j][i],
                                            setter=lambda v, j=j, i=i: self.K[j].__setitem__(i, v)))
        self.register_variable(Real("tau_max", **_PARAM, description="torque saturation, 0 = none"))
        for k, name in enumerate(pdc.STRUCTURES[self.structure]):
            for bound, values in (("min", self.z_min), ("max", self.z_max)):
                self.register_variable(Real(f"z_{bound}[{k + 1}]", **_PARAM,
                                            description=f"{bound} of premise {name} over the designed region",
                                            getter=lambda k=k, v=values: v[k],
                                            setter=lambda val, k=k, v=values: v.__setitem__(k, val)))
        for name, (_, text) in model.PARAMETER_INFO.items():
            self.register_variable(Real(name, description=f"{text} (for the premises)", **_PARAM,
                                        getter=lambda n=name: self.par[n],
                                        setter=lambda v, n=name: self.par.__setitem__(n, v)))

    # -- variable access -------------------------------------------------------------------------
    # Direct paths for the master's per-step calls (the state inputs, the outputs), with the
    # results of pythonfmu's generic get_real/set_real/get_boolean; anything else goes the generic
    # way, with its errors (KeyError for an unknown value reference, TypeError for a wrong type).
    def get_real(self, vrs):
        if vrs == self._output_vrs:  # what the master reads every step
            return [self.tau_in, *self.w]
        out = [self.tau_in, *self.w]
        index = self._output_index
        try:
            return [out[index[vr]] for vr in vrs]
        except KeyError:
            return super().get_real(vrs)

    def set_real(self, vrs, values):
        if vrs == self._input_vrs:  # what the master sets every step
            self.x[:] = values
            return
        x, index = self.x, self._input_index
        try:
            for vr, v in zip(vrs, values):
                x[index[vr]] = v
        except KeyError:  # not only state inputs: all of them again, the generic way (same values)
            super().set_real(vrs, values)

    def get_boolean(self, vrs):
        if len(vrs) == 1 and vrs[0] == self._in_region_vr:
            return [bool(self.in_region)]
        return super().get_boolean(vrs)

    # -- lifecycle -------------------------------------------------------------------------------
    def exit_initialization_mode(self):
        problem = model.check_parameters(self.par) or self._check_design()
        if problem:
            # Raising here would give fmi2Fatal, but pythonfmu 0.7's exception path corrupts a
            # Python host's reference counts; so log the error and discard every doStep.
            self.refused = f"TSPDCController refuses to initialize: {problem}"
            self.log(self.refused, status=Fmi2Status.error)
            return
        self._m = model.bind(model.ArmParams(**self.par))
        self._compute(0.0)

    def _check_design(self) -> str | None:
        for j, row in enumerate(self.K):
            for i, v in enumerate(row):
                if not math.isfinite(v):
                    return f"parameter {gain_name(j + 1, i + 1)} must be finite, got {v!r}"
        for k, (lo, hi) in enumerate(zip(self.z_min, self.z_max)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                return f"parameters z_min[{k + 1}] < z_max[{k + 1}] required, got {lo!r}, {hi!r}"
        return saturation.torque_limit_problem(self.tau_max)

    def do_step(self, current_time: float, step_size: float) -> bool:
        problem = guards.step_refusal("TSPDCController", self.refused, step_size)
        if problem:
            self.log(problem, status=Fmi2Status.error)
            return False
        return self._compute(current_time)

    def _compute(self, t: float) -> bool:
        x, theta_ref = self.x, self.theta_ref
        bad = guards.non_finite_input(_INPUT_NAMES, (*x, theta_ref))
        if bad:
            self.log(f"TSPDCController: {bad} at t = {t:g} s", status=Fmi2Status.error)
            return False
        z = pdc.premise_values(self.structure, self._m, x)
        inside = pdc.in_bounds(z, self.z_min, self.z_max)
        if self.in_region and not inside:
            self.log(f"TSPDCController: premises left the designed region at t = {t:g} s "
                     f"(memberships clipped)", status=Fmi2Status.warning)
        self.in_region = inside
        self.w = w = pdc.rule_weights(z, self.z_min, self.z_max)
        self.tau_in = saturation.saturate(pdc.pdc_torque(w, self.K, x, theta_ref), self.tau_max)
        return True

    # -- FMU state -------------------------------------------------------------------------------
    def _get_fmu_state(self):
        return {"x": list(self.x), "theta_ref": self.theta_ref, "tau_max": self.tau_max, "tau_in": self.tau_in,
                "w": list(self.w), "in_region": self.in_region, "K": [list(r) for r in self.K],
                "z_min": list(self.z_min), "z_max": list(self.z_max), "par": dict(self.par),
                "initialized": self._m is not None, "refused": self.refused}

    def _set_fmu_state(self, state):
        self.x, self.theta_ref = list(state["x"]), float(state["theta_ref"])
        self.tau_max, self.tau_in = float(state["tau_max"]), float(state["tau_in"])
        self.w, self.in_region = list(state["w"]), bool(state["in_region"])
        self.K = [list(r) for r in state["K"]]
        self.z_min[:], self.z_max[:] = state["z_min"], state["z_max"]
        self.par, self.refused = dict(state["par"]), str(state["refused"])
        self._m = model.bind(model.ArmParams(**self.par)) if state["initialized"] else None
