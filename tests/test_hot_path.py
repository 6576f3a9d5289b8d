"""The per-step paths made fast (bench/cosim_throughput.py) give what the plain ones give.

The unrolled Dormand–Prince step against the textbook vector form, the PDC weights and torque
against their definitions, the slaves' direct get_real/set_real/get_boolean against pythonfmu's
generic ones, and cosim.master.fmu's raw channels (reader, writer, stepper) against fmpy's calls: bit for
bit, and with the same errors.
"""

from __future__ import annotations

import json
import math
import random
import time

import pytest
from pythonfmu import Fmi2Slave

from control_design.design import design_to_dict
from controller_fmu import pdc
from controller_fmu.slave import DESIGN_FILE, TSPDCController
from cosim.master.fmu import FMUError
from plant_fmu import integrator, model
from plant_fmu.slave import ArmPlant

# --------------------------------------------------------------------------- integrator


# Dormand & Prince (1980), as printed: the stages a_jm and the error weights e_j = b_j − b*_j.
DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
DP_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)


def _vector_dopri(p, x, u, h, h_try, rtol, atol, atol_omega, max_substep):
    """Dormand–Prince 5(4) written with lists over the state, as in the textbook."""
    A, E, f = DP_A, DP_E, model.derivatives
    t, n_evals, k1 = 0.0, 1, f(p, x, u)
    step, h_next = min(h_try, max_substep, h), None
    while h - t > 1e-15 * h:
        last = step >= h - t
        hh = h - t if last else step
        ks = [k1]
        for j in range(1, 7):
            y = [xi + hh * sum_in_order([A[j][m] * ks[m][i] for m in range(j) if A[j][m] != 0.0 or j < 6])
                 for i, xi in enumerate(x)]
            ks.append(f(p, y, u))
        x_new = y
        n_evals += 6
        e = [hh * sum_in_order([E[m] * ks[m][i] for m in range(7) if E[m] != 0.0]) for i in range(6)]
        s = 0.0
        for ei, a, b, abs_tol in zip(e, x, x_new, [atol] * 3 + [atol_omega] * 3):
            q = ei / (abs_tol + rtol * max(abs(a), abs(b)))
            s += q * q
        err = math.sqrt(s / 6.0)
        factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
        if err <= 1.0:
            t = h if last else t + hh
            x, k1 = x_new, ks[6]
            if h_next is None:
                h_next = min(hh * factor, max_substep)
            if not last or hh == step:
                step = min(hh * factor, max_substep)
        else:
            step = hh * max(factor, 0.2)
    return x, h_next, n_evals


def sum_in_order(terms):
    total = terms[0]
    for v in terms[1:]:
        total += v
    return total


def test_unrolled_dormand_prince_is_the_vector_form_bit_for_bit():
    rng = random.Random(7)
    p = model.ArmParams()
    for _ in range(300):
        x = [rng.gauss(0, 0.05), rng.gauss(0, 0.05), rng.gauss(0, 0.05), rng.gauss(0, 1), rng.gauss(0, 1),
             rng.gauss(0, 1)]
        u, h = rng.gauss(0, 2), rng.choice([1e-3, 1e-4, 4.7e-3, 2.5e-4])
        h_try = h * rng.choice([0.05, 0.3, 1.0, 7.0])
        tol = rng.choice([(1e-9, 1e-11, 1e-9), (1e-9, 1e-11, 3e-10), (1e-6, 1e-8, 1e-8), (1e-11, 1e-13, 1e-12),
                          (1e-9, 1e-10, 1e-12)])
        got = integrator.dopri_advance(model.bind(p), x, u, h, h_try, *tol, 1e-3)
        assert got == _vector_dopri(p, x, u, h, h_try, *tol, 1e-3)


def test_derivatives_are_velocities_then_accelerations():
    p, x = model.ArmParams(), [0.01, -0.02, 0.03, 0.4, -0.5, 0.6]
    assert model.derivatives(p, x, 1.5) == [0.4, -0.5, 0.6, *model.accelerations(p, *x, 1.5)]


# --------------------------------------------------------------------------- PDC law


def test_rule_weights_are_the_membership_products_in_premise_order():
    rng = random.Random(3)
    for n in range(1, 6):
        for _ in range(200):
            lo = [rng.uniform(-10, 0) for _ in range(n)]
            hi = [v + rng.uniform(0.1, 10) for v in lo]
            z = [a + (b - a) * rng.uniform(-0.3, 1.3) for a, b in zip(lo, hi)]
            big = [pdc.big_membership(*args) for args in zip(z, lo, hi)]
            expected = []
            for j in range(2 ** n):
                w = 1.0
                for k in range(n):
                    w = w * (big[k] if (j >> (n - 1 - k)) & 1 else 1.0 - big[k])
                expected.append(w)
            assert pdc.rule_weights(z, lo, hi) == expected


def test_pdc_torque_is_the_weighted_sum_of_the_rule_laws():
    rng = random.Random(4)
    for _ in range(500):
        gains = [[rng.gauss(0, 10) for _ in range(6)] for _ in range(16)]
        w = [rng.random() if rng.random() > 0.2 else 0.0 for _ in range(16)]
        x, r = [rng.gauss(0, 1) for _ in range(6)], rng.gauss(0, 0.1)
        e = [x[0] - r, x[1] - r, x[2] - r, x[3], x[4], x[5]]
        expected = 0.0
        for wj, K in zip(w, gains):
            if wj:
                expected += wj * (K[0] * e[0] + K[1] * e[1] + K[2] * e[2] + K[3] * e[3] + K[4] * e[4] + K[5] * e[5])
        assert pdc.pdc_torque(w, gains, x, r) == expected


# --------------------------------------------------------------------------- slaves


def _real_vrs(slave):
    return [vr for vr, v in slave.vars.items() if type(v).__name__ == "Real"]


def _same_get(slave, vrs):
    assert slave.get_real(vrs) == Fmi2Slave.get_real(slave, vrs)


@pytest.fixture
def plant_slave():
    return ArmPlant(instance_name="hot", resources=None)


@pytest.fixture
def controller_slave(tmp_path, default_design):
    (tmp_path / DESIGN_FILE).write_text(json.dumps(design_to_dict(default_design)))
    return TSPDCController(instance_name="hot", resources=str(tmp_path))


def test_plant_get_set_real_equal_pythonfmu(plant_slave):
    s = plant_slave
    vrs = _real_vrs(s)
    outputs = s._output_vrs
    for initialized in (False, True):
        s.x0[:] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
        if initialized:
            s.exit_initialization_mode()
            s.inputs[0] = 0.7  # tau_in
            s.do_step(0.0, 1e-3)
        for vr in vrs:
            _same_get(s, [vr])
        for mix in (outputs, outputs[::-1], [outputs[3], vrs[-1], outputs[0]], vrs, []):
            _same_get(s, list(mix))
    s, twin = ArmPlant(instance_name="ours", resources=None), ArmPlant(instance_name="twin", resources=None)
    s.set_real(s._input_vrs, [1.25])  # [tau_in]
    Fmi2Slave.set_real(twin, twin._input_vrs, [1.25])
    assert s.inputs == twin.inputs == [1.25]
    mixed = [s._input_vrs[0], vrs[-1], vrs[-4]]
    s.set_real(mixed, [2.0, 3e-4, 0.01])
    Fmi2Slave.set_real(twin, mixed, [2.0, 3e-4, 0.01])
    assert s._get_fmu_state()["inputs"] == twin._get_fmu_state()["inputs"] == [2.0]
    assert s.opt == twin.opt and s.par == twin.par and s.x0 == twin.x0


def _last_error(slave) -> str:
    (msg,) = [m.msg for m in slave.log_queue[-1:] if m.status.name == "error"]
    return msg


def test_plant_access_errors_are_logged_not_raised(plant_slave):
    """Where pythonfmu's generic paths raise (KeyError, TypeError: fmi2Fatal, then a crashed host),
    the base logs an error, refuses the values and changes nothing (tests/test_fmu_guards.py)."""
    s = plant_slave
    integer_vr = next(vr for vr, v in s.vars.items() if type(v).__name__ == "Integer")
    for vrs in ([integer_vr], [s._output_vrs[0], integer_vr]):
        with pytest.raises(TypeError):
            Fmi2Slave.get_real(s, vrs)
        got = s.get_real(vrs)
        assert len(got) == len(vrs) and math.isnan(got[-1])
        assert got[:-1] == Fmi2Slave.get_real(s, vrs[:-1])  # the values of the others are given
        assert _last_error(s) == f"ArmPlant: fmi2GetReal: value reference {integer_vr} (fixed_substeps) " \
                                 "is not of this type"
    assert math.isnan(s.get_real([10_000])[0])
    assert _last_error(s) == "ArmPlant: fmi2GetReal: no variable with value reference 10000"
    before = s._get_fmu_state()
    s.set_real([integer_vr], [1.0])
    assert "is not of this type" in _last_error(s)
    s.set_real([s._output_vrs[0]], [1.0])  # an output
    assert _last_error(s) == "ArmPlant: fmi2SetReal: theta_motor is an output and cannot be set"
    s.set_real([s._input_vrs[0], 10_000], [1.0, 1.0])  # the input is not set either
    assert s._get_fmu_state() == before


def test_controller_get_set_equal_pythonfmu(controller_slave, tmp_path):
    s = controller_slave
    twin = TSPDCController(instance_name="twin", resources=str(tmp_path))
    x = [0.01, 0.008, 0.03, 0.2, -0.1, 0.05]
    s.set_real(s._input_vrs, x)
    Fmi2Slave.set_real(twin, twin._input_vrs, x)
    assert s.inputs[:6] == twin.inputs[:6] == x
    theta_ref_vr = next(vr for vr, v in s.vars.items() if v.name == "theta_ref")
    mixed = [s._input_vrs[2], theta_ref_vr, s._input_vrs[0]]
    s.set_real(mixed, [0.5, 0.02, -0.5])
    Fmi2Slave.set_real(twin, mixed, [0.5, 0.02, -0.5])
    assert s.inputs == twin.inputs  # the six states, then theta_ref
    s.exit_initialization_mode()
    assert s.do_step(0.0, 1e-3)
    for vr in _real_vrs(s):
        _same_get(s, [vr])
    for mix in (s._output_vrs, s._output_vrs[::-1], [s._output_vrs[1], theta_ref_vr], []):
        _same_get(s, list(mix))
    assert s.get_boolean([s._flag_vr]) == Fmi2Slave.get_boolean(s, [s._flag_vr]) == [True]
    bool_and_real = [s._flag_vr, s._output_vrs[0]]
    with pytest.raises(TypeError):
        Fmi2Slave.get_boolean(s, bool_and_real)
    assert s.get_boolean(bool_and_real) == [True, False]  # refused (logged), not raised
    assert _last_error(s).endswith(f"value reference {s._output_vrs[0]} (tau_in) is not of this type")
    tau = s.tau_in
    Fmi2Slave.set_real(twin, twin._output_vrs[:1], [1.0])  # pythonfmu gives tau_in an attribute setter ...
    assert twin.tau_in == 1.0
    s.set_real(s._output_vrs[:1], [1.0])  # ... which the base never calls: an output cannot be set
    assert s.tau_in == tau and _last_error(s) == "TSPDCController: fmi2SetReal: tau_in is an output and cannot be set"
    with pytest.raises(TypeError):  # and the weights have no setter at all
        Fmi2Slave.set_real(twin, twin._output_vrs[1:2], [0.5])
    s.set_real(s._output_vrs[1:2], [0.5])
    assert _last_error(s) == "TSPDCController: fmi2SetReal: w[1] is an output and cannot be set"


def test_controller_reports_the_first_non_finite_input(controller_slave):
    s = controller_slave
    s.exit_initialization_mode()
    s.inputs[4] = math.inf  # omega_gear
    s.inputs[6] = math.nan  # theta_ref
    assert not s.do_step(0.0, 1e-3)
    assert "input omega_gear is inf" in s.log_queue[-1].msg
    # finite inputs whose sum overflows are not refused (angles and set-point together, so that the
    # torque stays finite: an overflowing torque is an error of its own, test_slavebase.py)
    s.inputs[:] = [1e308, 1e308, 1e308, 0.0, 0.0, 0.0, 1e308]
    logged = len(s.log_queue)
    assert s.do_step(0.0, 1e-3)  # from t = 0: the refused step did not advance the time
    assert len(s.log_queue) == logged


# --------------------------------------------------------------------------- raw FMI channels


def test_raw_channels_equal_fmpy_calls(component, plant_path, controller_path):
    plant, ref = component(plant_path, "raw"), component(plant_path, "fmpy")
    for c in (plant, ref):
        c.initialize({"theta_arm_0": 0.035})
    outputs = [v.valueReference for v in plant.md.modelVariables if v.causality == "output"]
    read, (tau, write), step = plant.reader(outputs), plant.writer([plant.vr("tau_in")]), plant.stepper()
    for k in range(50):
        u = math.sin(0.3 * k)
        tau[0] = u
        write()
        step(k * 1e-3, 1e-3)
        ref.set({"tau_in": u})
        ref.step(k * 1e-3, 1e-3)
        assert read()[:] == ref.slave.getReal(outputs)
    ctrl = component(controller_path, "ctrl")
    ctrl.initialize()
    flag = [v.valueReference for v in ctrl.md.modelVariables if v.name == "in_region"]
    assert ctrl.reader(flag, "Boolean")()[:] == ctrl.slave.getBoolean(flag) == [1]


def test_raw_channel_errors_are_worded_as_call(component, plant_path):
    a, b = component(plant_path, "plant"), component(plant_path, "plant")
    for c in (a, b):
        c.initialize({"theta_arm_0": 0.035})
    with pytest.raises(FMUError) as ours:
        a.stepper()(0.25, 0.0)
    with pytest.raises(FMUError) as theirs:
        b.step(0.25, 0.0)
    assert str(ours.value) == str(theirs.value)
    assert "doStep at t = 0.25 s failed" in str(ours.value) and "step size" in str(ours.value)


def test_master_reports_the_loop_time(fmu_dir):
    from cosim.master.loop import run
    from cosim.master.system import System, connect_by_name

    components = {"controller": fmu_dir / "TSPDCController.fmu", "plant": fmu_dir / "ArmPlant.fmu"}
    t = time.perf_counter()
    result = run(System(components, connect_by_name(components)), 0.2, 1e-3,
                 start_values={"plant": {"theta_arm_0": 0.035}})
    outside = time.perf_counter() - t
    assert result.error is None
    assert 0.0 < result.loop_time_s < result.wall_time_s <= outside


def test_the_outputs_checked_by_a_step_are_what_the_master_reads_next():
    """doStep hands the outputs it checked to the next read of all of them (once): never stale."""
    from fmu_common.slavebase import SlaveBase

    class Feedthrough(SlaveBase):  # an output that follows its input without a step
        state_attributes = ("n",)

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.n = 0
            self.add_input("u", "input")
            self.add_output("y", "3 u + steps")

        def output_values(self):
            return [3.0 * self.inputs[0] + self.n]

        def step(self, t, h):
            self.n += 1
            return True

    s = Feedthrough(instance_name="f", resources=None)
    s.exit_initialization_mode()
    s.set_real([0], [1.0])
    assert s.do_step(0.0, 1e-3)
    first = s.get_real([1])
    assert first == [4.0] and s.get_real([1]) == [4.0] and s.get_real([1]) is not first  # handed out once
    assert s.do_step(1e-3, 1e-3)
    s.set_real([0], [2.0])  # after the step, before the read
    assert s.get_real([1]) == [8.0]
    assert s.do_step(2e-3, 1e-3)
    state = s._get_fmu_state()
    assert s.do_step(3e-3, 1e-3)
    s._set_fmu_state(state)
    assert s.get_real([1]) == [9.0]
