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
are logged with status error and doStep returns False; a missing or broken gain file makes
exitInitializationMode refuse.
"""

from __future__ import annotations

import math

from pythonfmu import Fmi2Variability

from controller_fmu import saturation
from controller_fmu.interface import add_measured_state_inputs, gain_name
from fmu_common.slavebase import SlaveBase, finite_numbers, json_object
from plant_fmu import model

GAIN_FILE = "linctl_gain.json"


def read_gain(data) -> list[float]:
    """The gain row K (6 finite numbers) of a gain file's JSON; ValueError or KeyError otherwise."""
    return finite_numbers(json_object(data, "the gain file")["K"], "K", 6)


class LinearController(SlaveBase):
    """Linear state feedback u = K (x − x_ref), optionally saturated at ±tau_max."""

    description = "Linear state-feedback controller (LQR at the nominal point) for the flexible-joint arm"
    state_attributes = ("tau_max", "tau_in", "K")
    step_attributes = ("tau_in",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.K = self.read_resource(GAIN_FILE, read_gain) or [0.0] * 6  # refused at initialization if unread
        self.tau_max = 0.0
        self.tau_in = 0.0

        add_measured_state_inputs(self)  # self.inputs[0:6]
        self.add_input("theta_ref", "arm set-point", connected=False)  # self.inputs[6]
        self.add_output("tau_in", "commanded motor torque (held over the step)", Fmi2Variability.discrete)
        for i in range(6):
            self.add_item_parameter(gain_name(1, i + 1), f"feedback gain on {model.STATE_NAMES[i]}", "K", i)
        self.add_parameter("tau_max", "torque saturation, 0 = none")

    def output_values(self) -> list[float]:
        return [self.tau_in]

    # -- lifecycle -------------------------------------------------------------------------------
    def check(self) -> str | None:
        for i, v in enumerate(self.K):
            if not math.isfinite(v):
                return f"parameter {gain_name(1, i + 1)} must be finite, got {v!r}"
        return saturation.torque_limit_problem(self.tau_max)

    def start(self) -> None:
        if self.inputs_finite(self.time):  # the first output, from the initial inputs
            self.step(self.time, 0.0)

    def step(self, t: float, h: float) -> bool:
        u = self.inputs
        r = u[6]
        tau = 0.0
        for k, e in zip(self.K, (u[0] - r, u[1] - r, u[2] - r, u[3], u[4], u[5])):
            tau += k * e
        problem = saturation.torque_problem(tau, t)
        if problem:
            return self.fail(problem)
        self.tau_in = saturation.saturate(tau, self.tau_max)
        return True
