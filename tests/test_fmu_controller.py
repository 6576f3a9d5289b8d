"""TSPDCController.fmu: the PDC law against an independent numpy computation, gains as
parameters, timing, region excursions, bad input, compliance, and a loop with the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from control_design.scenario import PAPER_X0
from controller_fmu.interface import gain_name
from cosim.analysis.reference import simulate_sampled
from cosim.master.fmu import FMUError
from plant_fmu.model import STATE_NAMES

R = 16


def numpy_pdc(design, x, theta_ref=0.0):
    """Independent PDC law: premises from the modeling.md formulas, memberships, product weights."""
    p = design.ts.params
    delta, wm = x[0] - x[1], x[3]
    K_gb = p.k_gb1 + p.k_gb3 * delta**2
    tau_f = (p.F_c + (p.F_s - p.F_c) * np.exp(-(wm / p.v_s) ** 2)) * np.tanh(wm / p.v_eps) + p.F_v * wm
    K_f = tau_f / wm if wm != 0 else p.F_s / p.v_eps + p.F_v
    z = np.array([-K_gb / p.J_motor, K_gb / p.J_motor, -(p.d_gb + K_f) / p.J_motor, -(K_gb + p.K_arm) / p.J_gear])
    lo, hi = np.array(design.ts.z_min), np.array(design.ts.z_max)
    big = np.clip((z - lo) / (hi - lo), 0.0, 1.0)
    w = np.array([np.prod([big[k] if (j >> (3 - k)) & 1 else 1 - big[k] for k in range(4)]) for j in range(R)])
    e = np.array(x, dtype=float) - np.array([theta_ref] * 3 + [0.0] * 3)
    return float(w @ design.K @ e), w


def step_with(ctrl, x, t=0.0, h=1e-3, theta_ref=0.0):
    ctrl.set({**dict(zip(STATE_NAMES, map(float, x))), "theta_ref": theta_ref})
    ctrl.step(t, h)
    return ctrl.get(["tau_in", *[f"w[{j}]" for j in range(1, R + 1)], "in_region"])


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 6)) * [1.0, 1.0, 1.0, 3.0, 3.0, 3.0]
    x[::5, 3] = rng.uniform(-0.02, 0.02, len(x[::5]))  # the Stribeck/stiction region
    return x


def test_law_matches_independent_numpy(component, controller_path, default_design):
    ctrl = component(controller_path)
    ctrl.initialize()
    for k, x in enumerate(random_states(300)):
        got = step_with(ctrl, x, t=k * 1e-3, theta_ref=0.3 * math.sin(k))
        tau, w = numpy_pdc(default_design, x, theta_ref=0.3 * math.sin(k))
        assert got[0] == pytest.approx(tau, rel=1e-11, abs=1e-9)
        assert np.allclose(got[1:R + 1], w, rtol=1e-11, atol=1e-14)
        assert sum(got[1:R + 1]) == pytest.approx(1.0, abs=1e-12)


def test_torque_is_computed_from_the_inputs_set_at_t_k(component, controller_path, default_design):
    ctrl = component(controller_path)
    ctrl.initialize()
    x1, x2 = random_states(2, seed=1)
    step_with(ctrl, x1, t=0.0)
    tau2 = step_with(ctrl, x2, t=1e-3)[0]
    assert tau2 == pytest.approx(numpy_pdc(default_design, x2)[0], rel=1e-11)
    assert tau2 != pytest.approx(numpy_pdc(default_design, x1)[0], rel=1e-3)


def test_initial_outputs_follow_the_initial_inputs(component, controller_path, default_design):
    ctrl = component(controller_path)
    ctrl.initialize(dict(zip(STATE_NAMES, PAPER_X0)))
    assert ctrl.get(["tau_in"])[0] == pytest.approx(numpy_pdc(default_design, PAPER_X0)[0], rel=1e-11)


def test_gains_are_parameters_with_the_design_as_start(component, controller_path, default_design):
    md = read_model_description(str(controller_path))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.name.startswith("K[")}
    assert len(starts) == R * 6
    assert all(starts[gain_name(j + 1, i + 1)] == default_design.K[j, i] for j in range(R) for i in range(6))
    K = np.array([-40.0, 30.0, -2.0, -1.0, -0.5, -0.2])  # one linear feedback in every rule
    ctrl = component(controller_path)
    ctrl.initialize({gain_name(j, i): float(K[i - 1]) for j in range(1, R + 1) for i in range(1, 7)})
    for k, x in enumerate(random_states(20, seed=2)):
        assert step_with(ctrl, x, t=k * 1e-3, theta_ref=0.1)[0] == pytest.approx(K @ (x - [0.1, 0.1, 0.1, 0, 0, 0]),
                                                                             rel=1e-12)


def test_saturation(component, controller_path, default_design):
    ctrl = component(controller_path)
    ctrl.initialize({"tau_max": 2.0})
    for k, x in enumerate(random_states(50, seed=3)):
        tau = numpy_pdc(default_design, x)[0]
        assert step_with(ctrl, x, t=k * 1e-3)[0] == pytest.approx(max(-2.0, min(2.0, tau)), rel=1e-12)


def test_leaving_the_region_warns_once_per_excursion(component, controller_path, default_design):
    ctrl = component(controller_path)
    ctrl.initialize()
    inside = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    outside = [7.0, 0.0, 0.0, 1.0, 0.0, 0.0]  # |Δ| = 7 rad > 2π

    def warnings():
        return [m for m in ctrl.log if m.status == "WARNING" and "left the designed region" in m.text]

    assert step_with(ctrl, inside)[-1]
    for k in range(3):
        out = step_with(ctrl, outside, t=(k + 1) * 1e-3)
        assert not out[-1] and math.isfinite(out[0])
    assert len(warnings()) == 1
    step_with(ctrl, inside, t=0.004)
    step_with(ctrl, [0.0, 0.0, 0.0, 12.0, 0.0, 0.0], t=0.005)  # |ωm| > 10 rad/s
    assert len(warnings()) == 2
    # memberships are clipped: outside it is the corner law of the nearest vertex
    tau, w = numpy_pdc(default_design, outside)
    assert step_with(ctrl, outside, t=0.006)[0] == pytest.approx(tau, rel=1e-11)


@pytest.mark.parametrize("name", [*STATE_NAMES, "theta_ref"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_is_an_error_naming_it(component, controller_path, name, bad):
    ctrl = component(controller_path)
    ctrl.initialize()
    step_with(ctrl, [0.01] * 6)
    before = ctrl.get(["tau_in"])
    ctrl.set({name: bad})
    with pytest.raises(FMUError, match=f"input {name} is"):
        ctrl.step(1e-3, 1e-3)
    assert ctrl.get(["tau_in"]) == before
    ctrl.reset()
    ctrl.initialize()
    assert math.isfinite(step_with(ctrl, [0.01] * 6)[0])


@pytest.mark.parametrize("name, value", [("J_motor", -1.0), ("v_eps", 0.0), ("d_gb", -0.1),
                                         ("tau_max", -1.0), ("K[3,2]", math.inf), ("z_min[1]", 1e9)])
def test_bad_parameters_refuse_to_initialize(component, controller_path, name, value):
    ctrl = component(controller_path)
    with pytest.raises(FMUError, match=re_escape(name)):
        ctrl.initialize({name: value})


def re_escape(s):
    import re

    return re.escape(s)


@pytest.mark.parametrize("h", [0.0, -1e-3])
def test_non_positive_step_size_is_an_error(component, controller_path, h):
    ctrl = component(controller_path)
    ctrl.initialize()
    with pytest.raises(FMUError, match="step size"):
        ctrl.step(0.0, h)


def test_state_round_trip(component, controller_path):
    ctrl = component(controller_path)
    ctrl.initialize({"tau_max": 5.0})
    xs = random_states(20, seed=4)
    step_with(ctrl, xs[0])

    def run():  # from t = 1 ms, where the state was saved (the FMU's time is part of it)
        return [step_with(ctrl, x, t=k * 1e-3) for k, x in enumerate(xs[1:], start=1)]

    state = ctrl.slave.getFMUstate()
    first = run()
    blob = ctrl.slave.serializeFMUstate(state)
    ctrl.slave.setFMUstate(state)
    assert run() == first
    ctrl.slave.freeFMUstate(state)
    restored = ctrl.slave.deSerializeFMUstate(blob)
    ctrl.slave.setFMUstate(restored)
    ctrl.slave.freeFMUstate(restored)
    assert run() == first


def test_validates_and_runs_alone_in_fmpy(controller_path, default_design):
    assert validate_fmu(str(controller_path)) == []
    x = [0.01, 0.0, 0.03, 0.5, 0.0, 0.0]
    table = np.array([(0.0, *x, 0.0)], dtype=[("time", float), *[(n, float) for n in STATE_NAMES],
                                               ("theta_ref", float)])
    result = simulate_fmu(str(controller_path), stop_time=0.01, step_size=1e-3, input=table, validate=True,
                          output=["tau_in", "w[1]", "in_region"])
    assert result["tau_in"][-1] == pytest.approx(numpy_pdc(default_design, x)[0], rel=1e-11)
    assert bool(result["in_region"][-1])


def test_closed_loop_with_the_plant_fmu_in_one_process(component, plant_path, controller_path, default_design):
    """Both pythonfmu FMUs share one interpreter; stepped controller-then-plant they must give the
    zero-delay sample-and-hold loop of the in-process reference."""
    plant, ctrl = component(plant_path, "plant"), component(controller_path, "controller")
    plant.initialize({f"{n}_0": v for n, v in zip(STATE_NAMES, PAPER_X0)})
    ctrl.initialize(dict(zip(STATE_NAMES, PAPER_X0)))
    h, n = 1e-3, 500
    arm = [PAPER_X0[2]]
    for k in range(n):
        x = plant.get(STATE_NAMES)
        ctrl.set(dict(zip(STATE_NAMES, x)))
        ctrl.step(k * h, h)
        plant.set({"tau_in": ctrl.get(["tau_in"])[0]})
        plant.step(k * h, h)
        arm.append(plant.get(["theta_arm"])[0])
    ref = simulate_sampled(default_design, PAPER_X0, t_end=n * h, h=h)
    assert np.abs(np.array(arm) - ref.x[:, 2]).max() < 1e-6
