"""ArmPlant.fmu: accuracy against scipy, parameters, FMU state, reset, bad input, compliance."""

from __future__ import annotations

import ast
import math
import sys

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu
from zoh import fmu_zoh, rough_torque, scipy_zoh

from control_design.scenario import PAPER_X0
from cosim.analysis.reference import simulate_sampled
from cosim.build.pythonfmus import runtime_sources
from cosim.master.fmu import FMUError
from plant_fmu import model
from plant_fmu.model import STATE_NAMES, ArmParams


@pytest.fixture(scope="module")
def closed_loop_torque(default_design):
    """The torque sequence of the paper scenario (1 s at h = 1e-3), from the reference loop."""
    return simulate_sampled(default_design, PAPER_X0, t_end=1.0).tau[:-1]




@pytest.mark.parametrize("which", ["closed_loop", "rough"])
def test_accuracy_against_solve_ivp_over_one_second(component, plant_path, closed_loop_torque, which):
    torques = closed_loop_torque if which == "closed_loop" else rough_torque(1000)
    x0 = PAPER_X0 if which == "closed_loop" else (0.01, 0.0, 0.035, 0.0, 0.0, 0.0)
    plant = component(plant_path)
    plant.initialize({f"{n}_0": v for n, v in zip(STATE_NAMES, x0)})
    got = fmu_zoh(plant, torques, 1e-3)
    ref = scipy_zoh(ArmParams(), x0, torques, 1e-3)
    err = np.abs(got[:, :3] - ref[:, :3]).max()
    print(f"{which}: max angle error {err:.3g} rad over 1 s")
    assert err < 1e-8


@pytest.mark.parametrize("h", [2.5e-4, 4.7e-3])
def test_any_communication_step_size(component, plant_path, h):
    n = int(0.3 / h)
    torques = rough_torque(n, seed=1)
    plant = component(plant_path)
    plant.initialize({"theta_arm_0": 0.035})
    err = np.abs(fmu_zoh(plant, torques, h)[:, :3] - scipy_zoh(ArmParams(), (0, 0, 0.035, 0, 0, 0), torques, h)[:, :3])
    assert err.max() < 1e-8


def test_fixed_rk4_substeps_option(component, plant_path):
    torques = rough_torque(200, seed=2)
    plant = component(plant_path)
    plant.initialize({"theta_arm_0": 0.035, "fixed_substeps": 100})
    got = fmu_zoh(plant, torques, 1e-3)
    ref = scipy_zoh(ArmParams(), (0, 0, 0.035, 0, 0, 0), torques, 1e-3)
    assert np.abs(got[:, :3] - ref[:, :3]).max() < 1e-8
    coarse = component(plant_path, "coarse")
    coarse.initialize({"theta_arm_0": 0.035, "fixed_substeps": 1})
    # one RK4 step per ms is visibly worse: the option really changes the integrator
    assert np.abs(fmu_zoh(coarse, torques, 1e-3)[:, :3] - ref[:, :3]).max() > 1e-6


def test_parameters_change_the_dynamics(component, plant_path):
    torques = rough_torque(300, seed=3)
    changed = {"J_arm": 0.02, "k_gb3": 50.0, "F_s": 0.2}
    plant = component(plant_path)
    plant.initialize({**changed, "theta_motor_0": 0.1, "omega_gear_0": -0.5})
    assert plant.get(["theta_motor", "omega_gear", "J_arm"]) == [0.1, -0.5, 0.02]
    got = fmu_zoh(plant, torques, 1e-3)
    x0 = (0.1, 0, 0, 0, -0.5, 0)
    ref = scipy_zoh(ArmParams(**changed), x0, torques, 1e-3)
    default = scipy_zoh(ArmParams(), x0, torques, 1e-3)
    assert np.abs(got[:, :3] - ref[:, :3]).max() < 1e-8
    assert np.abs(got[:, :3] - default[:, :3]).max() > 1e-4


def _run(plant, n, t0, h=1e-3, seed=4):
    return fmu_zoh(plant, rough_torque(n, seed), h, t0)


def test_get_set_state_reproduces_bit_for_bit(component, plant_path):
    plant = component(plant_path)
    plant.initialize({"theta_arm_0": 0.035})
    _run(plant, 50, 0.0, seed=5)
    state = plant.slave.getFMUstate()
    first = _run(plant, 100, 0.05)
    plant.slave.setFMUstate(state)
    second = _run(plant, 100, 0.05)
    assert np.array_equal(first, second)
    blob = plant.slave.serializeFMUstate(state)
    plant.slave.freeFMUstate(state)
    restored = plant.slave.deSerializeFMUstate(blob)
    plant.slave.setFMUstate(restored)
    third = _run(plant, 100, 0.05)
    plant.slave.freeFMUstate(restored)
    assert np.array_equal(first, third)


def test_reset_returns_to_the_initial_state(component, plant_path):
    plant = component(plant_path)
    plant.initialize({"theta_arm_0": 0.035})
    first = _run(plant, 100, 0.0)
    plant.reset()
    plant.initialize({"theta_arm_0": 0.035})
    assert plant.get(STATE_NAMES) == [0.0, 0.0, 0.035, 0.0, 0.0, 0.0]
    assert np.array_equal(first, _run(plant, 100, 0.0))


def test_two_instances_are_independent(component, plant_path):
    a, b = component(plant_path, "a"), component(plant_path, "b")
    a.initialize({"theta_arm_0": 0.035})
    b.initialize({"theta_arm_0": -0.2, "J_arm": 0.05})
    ua, ub = rough_torque(100, 6), rough_torque(100, 7)
    xa, xb = [], []
    for k in range(100):  # interleaved
        a.set({"tau_in": float(ua[k])})
        b.set({"tau_in": float(ub[k])})
        a.step(k * 1e-3, 1e-3)
        b.step(k * 1e-3, 1e-3)
        xa.append(a.get(STATE_NAMES))
        xb.append(b.get(STATE_NAMES))
    alone = component(plant_path, "alone")
    alone.initialize({"theta_arm_0": 0.035})
    assert np.array_equal(np.array(xa), fmu_zoh(alone, ua, 1e-3)[1:])
    ref_b = scipy_zoh(ArmParams(J_arm=0.05), (0, 0, -0.2, 0, 0, 0), ub, 1e-3)[1:]
    assert np.abs(np.array(xb)[:, :3] - ref_b[:, :3]).max() < 1e-8


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_an_error_and_leaves_the_state(component, plant_path, bad):
    plant = component(plant_path)
    plant.initialize({"theta_arm_0": 0.035})
    _run(plant, 10, 0.0)
    before = plant.get(STATE_NAMES)
    plant.set({"tau_in": bad})
    with pytest.raises(FMUError, match="tau_in"):
        plant.step(0.01, 1e-3)
    assert plant.get(STATE_NAMES) == before
    plant.reset()
    plant.initialize({"theta_arm_0": 0.035})
    plant.set({"tau_in": 1.0})
    plant.step(0.0, 1e-3)
    assert all(math.isfinite(v) for v in plant.get(STATE_NAMES))


@pytest.mark.parametrize("name, value", [("J_motor", 0.0), ("J_arm", -0.013), ("d_gb", -1.0),
                                         ("v_eps", 0.0), ("K_arm", math.nan), ("rtol", 0.0)])
def test_non_physical_parameters_refuse_to_initialize(component, plant_path, name, value):
    plant = component(plant_path)
    with pytest.raises(FMUError, match=name):
        plant.initialize({name: value})
    with pytest.raises(FMUError, match="refuses to initialize"):  # and it stays refused
        plant.step(0.0, 1e-3)


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan])
def test_non_positive_step_size_is_an_error(component, plant_path, h):
    plant = component(plant_path)
    plant.initialize({"theta_arm_0": 0.035})
    plant.set({"tau_in": 1.0})
    before = plant.get(STATE_NAMES)
    with pytest.raises(FMUError, match="step size"):
        plant.step(0.0, h)
    assert plant.get(STATE_NAMES) == before


def test_validates_and_runs_alone_in_fmpy(plant_path):
    assert validate_fmu(str(plant_path)) == []
    table = np.array([(0.0, 0.0), (0.2, 0.5), (0.4, -0.5)], dtype=[("time", float), ("tau_in", float)])
    result = simulate_fmu(str(plant_path), stop_time=0.6, step_size=1e-3, input=table, validate=True,
                          output=["theta_motor", "omega_motor", "y"])
    assert np.array_equal(result["y"], result["omega_motor"])
    assert result["omega_motor"][-1] != 0.0 and np.all(np.isfinite(result["theta_motor"]))


def test_units_and_descriptions_on_every_variable(plant_path):
    from fmpy import read_model_description

    md = read_model_description(str(plant_path))
    defined = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in defined, v.name
        if v.causality == "parameter":
            assert v.variability == "fixed", v.name
    assert {v.name for v in md.modelVariables} >= {"tau_in", "y", *STATE_NAMES, *model.PARAMETER_INFO}
    assert md.defaultExperiment.stopTime == "3.0" and float(md.defaultExperiment.stepSize) == 1e-3


def _imports(source: str) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_runtime_imports_only_stdlib_and_own_modules(plant_path, controller_path):
    packages = {}
    for path, own in ((plant_path, {"armplant_slave", "armplant_rt"}),
                      (controller_path, {"tspdc_slave", "tspdc_rt"})):
        sources = runtime_sources(path)
        assert sources
        for name, src in sources.items():
            foreign = _imports(src) - set(sys.stdlib_module_names) - own - {"pythonfmu", "__future__"}
            assert not foreign, f"{path.name}:{name} imports {foreign}"
        packages[path.name] = {n.split("/")[1].removesuffix(".py") for n in sources}
    assert not packages["ArmPlant.fmu"] & packages["TSPDCController.fmu"]


def test_a_diverging_state_is_an_error_not_a_hang(component, plant_path):
    """A huge deflection makes the cubic spring stiff beyond reason: the step fails in bounded work."""
    import time

    plant = component(plant_path)
    plant.initialize({"theta_motor_0": 3e4})
    t = time.perf_counter()
    with pytest.raises(FMUError, match="diverging or too stiff"):
        plant.step(0.0, 1e-3)
    assert time.perf_counter() - t < 60.0
