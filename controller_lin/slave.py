"""LinearController: linear state feedback u = K (x − x_ref) as an FMI 2.0 co-simulation slave.

A drop-in for TSPDCController in the loop: the same six measured-state inputs and
``theta_ref`` (rad, rad/s), the same output ``tau_in`` (N.m), one gain row ``K[1,1..6]``
and the saturation ``tau_max`` (0 = none). x_ref = [θ_ref, θ_ref, θ_ref, 0, 0, 0].

Bundled as ``linctl_slave`` with its runtime under ``linctl_rt`` (the build renames the
project imports) and the default gain in ``resources/linctl_gain.json``. Standard library
only at run time.

Timing: doStep(t_k, h) computes τ_in from the inputs set at t_k (as TSPDCController), so a
Gauss–Seidel master closes a zero-delay sample-and-hold loop. Errors never raise (pythonfmu
0.7 maps an exception to fmi2Fatal and its exception path corrupts a Python host): they
are logged with status error and doStep returns False.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from controller_fmu import saturation
from controller_fmu.interface import gain_name
from fmu_common import guards
from plant_fmu import model

GAIN_FILE = "linctl_gain.json"
_PARAM = {"causality": Fmi2Causality.parameter, "variability": Fmi2Variability.fixed}
_INPUT_TEXT = ("measured motor angle", "measured gear angle", "measured arm angle",
               "measured motor angular velocity", "measured gear angular velocity",
               "measured arm angular velocity")


class LinearController(Fmi2Slave):
    """Linear state feedback u = K (x − x_ref), optionally saturated at ±tau_max."""

    author = "ts-pdc-cosim"
    description = "Linear state-feedback controller (LQR at the nominal point) for the flexible-joint arm"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=3.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.refused = ""
        self.load_problem = ""
        self.K = [0.0] * 6
        try:
            gains = json.loads((Path(self.resources) / GAIN_FILE).read_text())["K"]
            self.K = [float(v) for v in gains]
            if len(self.K) != 6:
                raise ValueError(f"need 6 gains, got {len(self.K)}")
        except Exception as e:  # noqa: BLE001 - never raise in a slave: refuse to initialize instead
            self.K = [0.0] * 6
            self.load_problem = f"cannot read resources/{GAIN_FILE}: {e}"
        self.x = [0.0] * 6
        self.theta_ref = 0.0
        self.tau_max = 0.0
        self.tau_in = 0.0
        self.initialized = False

        for i, (name, text) in enumerate(zip(model.STATE_NAMES, _INPUT_TEXT)):
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                        description=text, getter=lambda i=i: self.x[i],
                                        setter=lambda v, i=i: self.x.__setitem__(i, v)))
        self.register_variable(Real("theta_ref", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous, description="arm set-point"))
        self.register_variable(Real("tau_in", causality=Fmi2Causality.output, variability=Fmi2Variability.discrete,
                                    description="commanded motor torque (held over the step)",
                                    getter=lambda: self.tau_in, setter=None))
        for i in range(6):
            self.register_variable(Real(gain_name(1, i + 1), **_PARAM,
                                        description=f"feedback gain on {model.STATE_NAMES[i]}",
                                        getter=lambda i=i: self.K[i],
                                        setter=lambda v, i=i: self.K.__setitem__(i, v)))
        self.register_variable(Real("tau_max", **_PARAM, description="torque saturation, 0 = none"))

    # -- lifecycle -------------------------------------------------------------------------------
    def exit_initialization_mode(self):
        problem = self.load_problem or self._check_parameters()
        self.refused = f"LinearController refuses to initialize: {problem}" if problem else ""
        if problem:
            self.log(self.refused, status=Fmi2Status.error)
            return
        self.initialized = True
        self._compute(0.0)

    def _check_parameters(self) -> str | None:
        for i, v in enumerate(self.K):
            if not math.isfinite(v):
                return f"parameter {gain_name(1, i + 1)} must be finite, got {v!r}"
        return saturation.torque_limit_problem(self.tau_max)

    def do_step(self, current_time: float, step_size: float) -> bool:
        problem = guards.step_refusal("LinearController", self.refused, step_size)
        if problem:
            self.log(problem, status=Fmi2Status.error)
            return False
        return self._compute(current_time)

    def _compute(self, t: float) -> bool:
        bad = guards.non_finite_input(model.STATE_NAMES + ("theta_ref",), (*self.x, self.theta_ref))
        if bad:
            self.log(f"LinearController: {bad} at t = {t:g} s", status=Fmi2Status.error)
            return False
        r = self.theta_ref
        e = (self.x[0] - r, self.x[1] - r, self.x[2] - r, self.x[3], self.x[4], self.x[5])
        tau = 0.0
        for k, ek in zip(self.K, e):
            tau += k * ek
        if not math.isfinite(tau):
            self.log(f"LinearController: torque is {tau!r} at t = {t:g} s (overflow)", status=Fmi2Status.error)
            return False
        self.tau_in = saturation.saturate(tau, self.tau_max)
        return True

    # -- FMU state -------------------------------------------------------------------------------
    def _get_fmu_state(self):
        return {"x": list(self.x), "theta_ref": self.theta_ref, "tau_max": self.tau_max, "tau_in": self.tau_in,
                "K": list(self.K), "initialized": self.initialized, "refused": self.refused}

    def _set_fmu_state(self, state):
        self.x, self.theta_ref = [float(v) for v in state["x"]], float(state["theta_ref"])
        self.tau_max, self.tau_in = float(state["tau_max"]), float(state["tau_in"])
        self.K = [float(v) for v in state["K"]]
        self.initialized, self.refused = bool(state["initialized"]), str(state["refused"])
