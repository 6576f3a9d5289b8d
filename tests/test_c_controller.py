"""TSPDCControllerC.fmu (native/tspdc/model.c, cosim/build/native.py): the native C controller held to
the Python controller TSPDCController.fmu of the same design, for both T–S structures.

The paper16 design and its Python FMUs are the session fixtures of tests/conftest.py; the reduced4
design is solved once here (0.2 s). Each C FMU is built once for this module. Run with ``-s`` to see
the measured differences and timings.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_calls import status_of
from fmpy import extract
from fmpy.validation import validate_fmu
from twins import assert_same_interface, variable_table

from control_design.conditions import DesignOptions
from control_design.design import design_to_dict, save_design
from control_design.scenario import PAPER_START, PAPER_STEP, PAPER_T_END
from control_design.synthesis import synthesize
from control_design.tsmodel import build_ts_model
from cosim.build import BuildError
from cosim.build.native import (
    CONTROLLER_IDENTIFIER,
    NATIVE_DIR,
    build_c_controller,
    build_c_plant,
    c_name,
    generate_header,
)
from cosim.build.pythonfmus import build_controller
from cosim.master.fmu import Component, FMUError
from cosim.master.loop import run
from cosim.master.system import System, connect_by_name
from plant_fmu.model import STATE_NAMES

#: τ and every w[j], C against Python, relative to the larger magnitude. The two compute the
#: same floating-point operations in the same order: in practice they agree bit for bit.
TOL_REL = 1e-12
#: θ_arm of the closed loop with the C controller against the Python pair (rad).
TOL_THETA = 1e-9
FMI2_ERROR = 3
STRUCTURES = ("paper16", "reduced4")


# --------------------------------------------------------------------------- fixtures, helpers


@pytest.fixture(scope="module")
def designs(default_design) -> dict[str, dict]:
    """Design JSON dicts of both structures: the session's paper16 one and a reduced4 one."""
    reduced = synthesize(build_ts_model(structure="reduced4"), DesignOptions())
    return {"paper16": design_to_dict(default_design), "reduced4": design_to_dict(reduced)}


@pytest.fixture(scope="module")
def python_controllers(designs, controller_path, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("py_reduced4")
    return {"paper16": controller_path, "reduced4": build_controller(designs["reduced4"], out)}


@pytest.fixture(scope="module")
def c_controllers(designs, python_controllers, tmp_path_factory) -> dict[str, Path]:
    """TSPDCControllerC.fmu of both designs: paper16 with its Python twin built afresh, reduced4 from
    the Python FMU already built."""
    built = {}
    t0 = time.perf_counter()
    built["paper16"] = build_c_controller(designs["paper16"], tmp_path_factory.mktemp("c_paper16"))
    t1 = time.perf_counter()
    built["reduced4"] = build_c_controller(designs["reduced4"], tmp_path_factory.mktemp("c_reduced4"),
                                           python_fmu=python_controllers["reduced4"])
    t2 = time.perf_counter()
    print(f"\nTSPDCControllerC.fmu built in {t1 - t0:.2f} s (paper16, TSPDCController.fmu build included), "
          f"{t2 - t1:.2f} s (reduced4, from the Python FMU)")
    return built


@pytest.fixture(scope="module")
def c_plant_path(plant_path, tmp_path_factory) -> Path:
    return build_c_plant(tmp_path_factory.mktemp("c_plant"), python_fmu=plant_path)


def output_names(n_rules: int) -> list[str]:
    return ["tau_in", *(f"w[{j}]" for j in range(1, n_rules + 1))]


def random_states(n: int, seed: int) -> np.ndarray:
    """States (rad, rad/s) and set-points: half small (mostly inside the region), half large (outside),
    a few with omega_motor at or near 0 (the series branch of friction_secant)."""
    rng = np.random.default_rng(seed)
    scale = np.array([0.3, 0.3, 1.0, 30.0, 10.0, 10.0, 0.2])
    x = rng.normal(size=(n, 7)) * scale * np.where(np.arange(n) % 2, 3.0, 0.3)[:, None]
    x[::17, 3] = 0.0
    x[5::17, 3] = 1e-7 * rng.normal(size=len(x[5::17]))
    return x


def relative_difference(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(a), np.abs(b))
    d = np.where(a == b, 0.0, np.abs(a - b) / np.where(scale > 0, scale, 1.0))
    return float(d.max())


def warnings_logged(c: Component, since: int = 0) -> list[str]:
    return [m.text for m in c.log[since:] if m.status == "WARNING"]


def errors_logged(c: Component, since: int = 0) -> list[str]:
    return [m.text for m in c.log[since:] if m.status == "ERROR"]


def as_python(message: str) -> str:
    """A C controller's message in the Python controller's words (its model name)."""
    return message.replace(CONTROLLER_IDENTIFIER, "TSPDCController")


# --------------------------------------------------------------------------- the same law


@pytest.mark.parametrize("structure", STRUCTURES)
def test_torque_weights_and_flag_equal_python_inside_and_outside_the_region(component, python_controllers,
                                                                            c_controllers, designs, structure):
    n_rules = len(designs[structure]["gains"])
    names, states = output_names(n_rules), random_states(400, seed=11 if structure == "paper16" else 12)
    py, c = component(python_controllers[structure], "python"), component(c_controllers[structure], "c")
    out = {"python": [], "c": []}
    flags = {"python": [], "c": []}
    for ctrl, key in ((py, "python"), (c, "c")):
        ctrl.initialize({})
        for k, row in enumerate(states):
            ctrl.set({**dict(zip(STATE_NAMES, map(float, row[:6]))), "theta_ref": float(row[6])})
            ctrl.step(k * 1e-3, 1e-3)
            out[key].append(ctrl.get(names))
            flags[key].append(ctrl.get(["in_region"])[0])
    a, b = np.array(out["python"]), np.array(out["c"])
    d_tau, d_w = relative_difference(a[:, 0], b[:, 0]), relative_difference(a[:, 1:], b[:, 1:])
    inside = sum(flags["python"])
    print(f"\n{structure}: {len(states)} states ({inside} inside the region): max relative |C - Python| "
          f"tau {d_tau:.3g}, w {d_w:.3g}; bit-equal: {np.array_equal(a, b)}")
    assert d_tau <= TOL_REL and d_w <= TOL_REL
    assert flags["c"] == flags["python"]
    assert 50 < inside < len(states) - 50  # both sides of the region were visited
    assert np.allclose(b[:, 1:].sum(axis=1), 1.0, rtol=0, atol=1e-12)  # and the weights are a partition
    assert [as_python(w) for w in warnings_logged(c)] == warnings_logged(py)  # "premises left the region"
    assert len(warnings_logged(py)) > 10


def test_warning_at_initialization_names_the_start_time(component, python_controllers, c_controllers):
    outside = {"theta_motor": 0.9, "theta_gear": -0.9, "omega_motor": 40.0}  # a large gearbox deflection
    got = {}
    for key in ("python", "c"):
        ctrl = component({"python": python_controllers, "c": c_controllers}[key]["paper16"], key)
        ctrl.initialize(outside, start_time=0.25)
        got[key] = (warnings_logged(ctrl), ctrl.get(["in_region", "tau_in"]))
    assert got["c"][1] == got["python"][1] and not got["c"][1][0]
    assert [as_python(w) for w in got["c"][0]] == got["python"][0] == [
        "TSPDCController: premises left the designed region at t = 0.25 s (memberships clipped)"]


# --------------------------------------------------------------------------- the paper scenario, closed loop


def _loop(controller: Path, plant: Path):
    comps = {"controller": controller, "plant": plant}
    result = run(System(comps, connect_by_name(comps)), PAPER_T_END, PAPER_STEP, start_values=PAPER_START)
    assert result.error is None
    return result


def test_paper_scenario_closed_loop_equals_the_python_pair(controller_path, plant_path, c_controllers, c_plant_path):
    py = _loop(controller_path, plant_path)
    runs = {"C controller + ArmPlant": _loop(c_controllers["paper16"], plant_path),
            "C controller + ArmPlantC": _loop(c_controllers["paper16"], c_plant_path)}
    theta = py.column("plant.theta_arm")
    for label, r in runs.items():
        d = float(np.abs(r.column("plant.theta_arm") - theta).max())
        d_tau = float(np.abs(r.column("plant.tau_in") - py.column("plant.tau_in")).max())
        print(f"\npaper scenario {PAPER_T_END:g} s, {label} vs the Python pair: max |dtheta_arm| = {d:.3g} rad, "
              f"max |dtau| = {d_tau:.3g} N.m (loop {r.loop_time_s:.2f} s, Python pair {py.loop_time_s:.2f} s)")
        assert r.columns == py.columns
        assert d <= TOL_THETA
    assert abs(theta[-1]) < 0.05 * theta[0]  # and the loop does regulate the arm


# --------------------------------------------------------------------------- interface



@pytest.mark.parametrize("structure", STRUCTURES)
def test_model_description_has_the_variables_of_the_python_controller(python_controllers, c_controllers, structure):
    c_path, py_path = c_controllers[structure], python_controllers[structure]
    c, py = assert_same_interface(c_path, py_path)
    assert c.modelName == c.coSimulation.modelIdentifier == CONTROLLER_IDENTIFIER
    assert not c.coSimulation.needsExecutionTool and py.coSimulation.needsExecutionTool
    assert c.coSimulation.canGetAndSetFMUstate and c.coSimulation.canSerializeFMUstate
    assert validate_fmu(str(c_path)) == []


def test_archive_holds_the_sources_and_the_structure(c_controllers, designs):
    for structure, path in c_controllers.items():
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            assert {"modelDescription.xml", f"binaries/linux64/{CONTROLLER_IDENTIFIER}.so", "sources/tspdc/model.c",
                    "sources/fmi2/fmi2_layer.c", "sources/model_vars.h"} <= names
            assert z.read("sources/tspdc/model.c") == (NATIVE_DIR / "tspdc" / "model.c").read_bytes()
            header = z.read("sources/model_vars.h").decode()
        n = 4 if structure == "paper16" else 2
        assert f"#define TSPDC_STRUCTURE_{structure.upper()} 1" in header
        assert f"#define TSPDC_N_PREMISES {n}\n#define TSPDC_N_RULES {2 ** n}\n" in header
        k12 = designs[structure]["gains"][0][1]
        assert f"#define START_K_1_2 {k12!r}" in header and '{"K[1,2]", \'R\', \'p\', \'f\'}' in header
        assert '{"in_region", \'B\', \'o\', \'d\'}' in header


def test_starts_are_the_design_and_outputs_before_initialization_are_the_twins(component, python_controllers,
                                                                               c_controllers, designs):
    d = designs["reduced4"]
    names = ["K[1,1]", "K[4,6]", "z_min[1]", "z_max[2]", "tau_max", "J_motor", "k_gb3", "theta_ref",
             *output_names(4), "in_region"]
    got = [component(p["reduced4"], key).get(names) for key, p in (("python", python_controllers),
                                                                    ("c", c_controllers))]
    assert got[1] == got[0]
    assert got[1][:4] == [d["gains"][0][0], d["gains"][3][5], d["premises"][0]["z_min"], d["premises"][1]["z_max"]]


# --------------------------------------------------------------------------- parameters


_CHANGES = {
    "tau_max": {"tau_max": 2.5},
    "gains": {"K[1,1]": -900.0, "K[6,4]": -3.0, "K[16,6]": 1.5, "K[9,2]": 700.0},
    "premise bounds": {"z_min[1]": -20000.0, "z_max[3]": -1.0},
    "plant parameters": {"k_gb3": 50.0, "J_motor": 7e-3, "F_s": 0.2},
}


@pytest.mark.parametrize("label", list(_CHANGES))
def test_parameters_change_both_controllers_alike(component, python_controllers, c_controllers, label):
    names, states = output_names(16), random_states(60, seed=5)
    runs = {}
    for key, values in (("default", {}), ("changed", _CHANGES[label])):
        for impl, paths in (("python", python_controllers), ("c", c_controllers)):
            ctrl = component(paths["paper16"], f"{impl}_{key}")
            ctrl.initialize(values)
            assert ctrl.get(list(values)) == list(values.values())
            rows = []
            for k, row in enumerate(states):
                ctrl.set(dict(zip(STATE_NAMES, map(float, row[:6]))))
                ctrl.step(k * 1e-3, 1e-3)
                rows.append(ctrl.get([*names, "in_region"]))
            runs[impl, key] = np.array(rows, dtype=float)
    assert np.abs(runs["python", "changed"] - runs["python", "default"]).max() > 1e-3  # a visible change ...
    assert relative_difference(runs["c", "changed"], runs["python", "changed"]) <= TOL_REL  # ... made alike
    if label == "tau_max":
        assert np.abs(runs["c", "changed"][:, 0]).max() == 2.5


def test_parameters_are_fixed_after_initialization_like_the_twin(component, c_controllers):
    c = component(c_controllers["paper16"])
    c.initialize({"tau_max": 1.0})
    for name in ("tau_max", "K[2,3]", "z_min[4]", "J_arm"):
        with pytest.raises(FMUError, match=rf"parameter {re.escape(name)} is fixed"):
            c.set({name: 1.0})
    with pytest.raises(FMUError, match="tau_in is an output"):
        c.set({"tau_in": 1.0})
    with pytest.raises(FMUError, match="in_region is an output"):
        c.set({"in_region": False})
    assert status_of(c.slave.getBoolean, [c.vr("tau_in")]) == FMI2_ERROR  # a Real, not a Boolean


# --------------------------------------------------------------------------- refusals


def _python_failure(component, path: Path, values: dict, inputs: dict | None = None) -> str:
    """The error the Python controller logs for the same mistake (its texts are the contract)."""
    ctrl = component(path, "python")
    try:
        ctrl.initialize(values)
        if inputs:
            ctrl.set(inputs)
            ctrl.step(0.0, 1e-3)
    except FMUError:
        pass
    return errors_logged(ctrl)[0]


@pytest.mark.parametrize("name, value", [("tau_max", -1.0), ("tau_max", math.nan), ("tau_max", math.inf),
                                         ("K[3,5]", math.inf), ("z_min[2]", 1e9), ("z_max[1]", math.nan),
                                         ("J_motor", 0.0), ("F_c", -1e-3)])
def test_bad_parameters_refuse_to_initialize_as_in_python(component, controller_path, c_controllers, name, value):
    python = _python_failure(component, controller_path, {name: value})
    c = component(c_controllers["paper16"])  # created last: fmpy's logger proxy reports to the newest instance
    c.setup()
    c.enter_initialization()
    c.set({name: value})
    n = len(c.log)
    assert status_of(c.slave.fmi2ExitInitializationMode, c.slave.component) == FMI2_ERROR
    (message,) = errors_logged(c, n)
    assert name in message and as_python(message) == python
    with pytest.raises(FMUError, match="refuses to initialize"):
        c.step(0.0, 1e-3)
    c.reset()
    c.initialize({})
    c.step(0.0, 1e-3)


def test_non_finite_torque_refuses_the_step_as_in_python(component, controller_path, c_controllers):
    huge = {"theta_motor": 1e306, "theta_gear": -1e306}  # finite inputs, a torque beyond the doubles
    python = _python_failure(component, controller_path, {}, huge)
    c = component(c_controllers["paper16"])
    c.initialize({"theta_arm": 0.03})
    c.step(0.0, 1e-3)
    before = c.get([*output_names(16), "in_region"])
    c.set(huge)
    n = len(c.log)
    assert status_of(c.slave.fmi2DoStep, c.slave.component, 1e-3, 1e-3, 1) == FMI2_ERROR  # Python: fmi2Discard
    (message,) = errors_logged(c, n)
    assert "(overflow)" in message
    assert as_python(message).replace("t = 0.001 s", "t = 0 s") == python
    assert c.get([*output_names(16), "in_region"]) == before  # never held as the output
    c.set({"theta_motor": 0.01, "theta_gear": 0.0})
    c.step(1e-3, 1e-3)
    assert math.isfinite(c.get(["tau_in"])[0])


def test_non_finite_initial_input_is_an_error_as_in_python(component, controller_path, c_controllers):
    python = _python_failure(component, controller_path, {"omega_gear": math.nan})
    c = component(c_controllers["paper16"])
    with pytest.raises(FMUError, match="refuses to initialize: input omega_gear is nan at t = 0 s"):
        c.initialize({"omega_gear": math.nan})
    assert python == "TSPDCController: input omega_gear is nan at t = 0 s"  # Python logs it, the C refuses


# --------------------------------------------------------------------------- FMU state


def _steps(ctrl: Component, states: np.ndarray, k0: int) -> np.ndarray:
    rows = []
    for k, row in enumerate(states, start=k0):
        ctrl.set(dict(zip(STATE_NAMES, map(float, row[:6]))))
        ctrl.step(k * 1e-3, 1e-3)
        rows.append(ctrl.get([*output_names(16), "in_region"]))
    return np.array(rows, dtype=float)


def test_fmu_state_round_trips_bit_for_bit(component, c_controllers):
    states = random_states(80, seed=9)
    c = component(c_controllers["paper16"])
    c.initialize({"tau_max": 30.0})
    _steps(c, states[:20], 0)
    state = c.slave.getFMUstate()
    first = _steps(c, states[20:], 20)
    c.slave.setFMUstate(state)
    assert np.array_equal(first, _steps(c, states[20:], 20))
    blob = c.slave.serializeFMUstate(state)
    c.slave.freeFMUstate(state)
    other = component(c_controllers["paper16"], "other")  # never initialized: the state brings it all
    restored = other.slave.deSerializeFMUstate(blob)
    other.slave.setFMUstate(restored)
    other.slave.freeFMUstate(restored)
    assert other.get(["tau_max"]) == [30.0]
    assert np.array_equal(first, _steps(other, states[20:], 20))
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        other.slave.deSerializeFMUstate(bytes(len(blob)))


# --------------------------------------------------------------------------- the FMU as a file


def _rebuilt_with_fmpy(fmu: Path, tmp_path: Path) -> Path:
    """``fmpy compile``: fmpy's own CMake project builds the binary from the <SourceFiles> of sources/."""
    from fmpy.build import build_platform_binary  # what `fmpy compile` runs (fmpy 0.3.x)

    unzip = Path(extract(str(fmu), str(tmp_path / fmu.stem)))
    shutil.rmtree(unzip / "binaries")
    build_platform_binary(unzip)
    rebuilt = tmp_path / f"rebuilt_{fmu.stem}" / fmu.name
    rebuilt.parent.mkdir()
    with zipfile.ZipFile(rebuilt, "w") as z:
        for f in sorted(unzip.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(unzip).as_posix())
    return rebuilt


def test_both_c_fmus_rebuild_from_their_sources_with_fmpy_compile(c_controllers, c_plant_path, tmp_path):
    t0 = time.perf_counter()
    controller, plant = (_rebuilt_with_fmpy(c_controllers["paper16"], tmp_path),
                         _rebuilt_with_fmpy(c_plant_path, tmp_path))
    print(f"\nfmpy rebuilt TSPDCControllerC and ArmPlantC from sources/ in {time.perf_counter() - t0:.2f} s")
    original = _loop(c_controllers["paper16"], c_plant_path)
    pairs = {"rebuilt controller": (controller, c_plant_path), "rebuilt plant": (c_controllers["paper16"], plant),
             "both rebuilt": (controller, plant)}
    for label, pair in pairs.items():
        r = _loop(*pair)
        d = float(np.abs(r.array() - original.array()).max())
        print(f"{label}: max difference over the paper scenario {d:.3g}")
        assert d <= TOL_THETA


def test_cosim_check_battery_has_no_failure(c_controllers):
    check = pytest.importorskip("cosim.check.battery")
    for path in c_controllers.values():
        results = check.run_checks(path)
        assert not [r for r in results if r.status == check.FAIL], check.format_table(path, results)
        assert {r.name for r in results if r.status == check.PASS} >= {"lifecycle", "state", "short run", "schema"}


# --------------------------------------------------------------------------- generator, build errors, CLI


def test_structured_names_become_c_macro_names():
    assert [c_name(n) for n in ("K[1,2]", "w[16]", "z_min[1]", "tau_in")] == ["K_1_2", "w_16", "z_min_1", "tau_in"]
    for bad in ("der(x)", "K[1,2", "a.b", "2x", "w[]"):
        with pytest.raises(BuildError, match="no C macro name"):
            c_name(bad)


def _md(*variables: str) -> bytes:
    body = "".join(f'<ScalarVariable name="{n}" valueReference="{i}" causality="{c}" variability="{v}"><{t}/>'
                   "</ScalarVariable>" for i, (n, c, v, t) in enumerate(v.split() for v in variables))
    return (f'<fmiModelDescription fmiVersion="2.0" modelName="M" guid="x"><ModelVariables>{body}'
            "</ModelVariables></fmiModelDescription>").encode()


def test_generator_refuses_clashing_names_and_boolean_inputs():
    with pytest.raises(BuildError, match=r"variables w_1 and w\[1\] have the same C macro name w_1"):
        generate_header(_md("w_1 output discrete Real", "w[1] output discrete Real"), "g", "M")
    with pytest.raises(BuildError, match="a Boolean input is not supported"):
        generate_header(_md("on input discrete Boolean"), "g", "M")
    with pytest.raises(BuildError, match="cannot be a C macro"):
        generate_header(_md("y output discrete Real"), "g", "M", defines=(("N", "4; x"),))
    header = generate_header(_md("flag output discrete Boolean"), "g", "M", defines=(("N_RULES", "4"),))
    assert "#define N_RULES 4\n" in header and "#define VR_flag 0u" in header


@pytest.mark.parametrize("change, words", [
    (lambda d: d.update(gains=d["gains"][:3]), "gains must be 16 rows of 6"),
    (lambda d: d["gains"][2].pop(), "gain row 3 must be a list of 6 finite numbers"),
    (lambda d: d.update(structure="paper8"), "unknown T-S structure 'paper8'"),
    (lambda d: d.pop("premises"), "no 'premises' entry"),
    (lambda d: d["premises"].pop(), "structure paper16 has the premises z1, z2, z3, z4, got 3"),
    (lambda d: d["params"].pop("J_arm"), "no 'J_arm' entry"),
])
def test_a_design_of_the_wrong_shape_is_a_one_line_build_error(designs, tmp_path, change, words):
    d = json.loads(json.dumps(designs["paper16"]))
    change(d)
    for design in (d, tmp_path / "bad.json"):
        (tmp_path / "bad.json").write_text(json.dumps(d))
        with pytest.raises(BuildError, match=re.escape(words)) as err:
            build_c_controller(design, tmp_path / "out")
        assert "\n" not in str(err.value) and "TSPDCControllerC.fmu" in str(err.value)
    assert not (tmp_path / "out").exists()  # refused before anything was built


def test_a_python_fmu_of_another_design_is_refused(designs, python_controllers, tmp_path):
    with pytest.raises(BuildError, match="not a TSPDCController.fmu of this design"):
        build_c_controller(designs["paper16"], tmp_path, python_fmu=python_controllers["reduced4"])



def test_missing_compiler_or_cmake_says_how_to_install_it(designs, tmp_path, monkeypatch, path_with):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", path_with("cmake"))
    with pytest.raises(BuildError, match=r"no C compiler found .*install gcc \(Debian: apt-get install gcc\) "
                                         r"or set CC") as err:
        build_c_controller(designs["reduced4"], tmp_path / "out")
    assert "\n" not in str(err.value)
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    with pytest.raises(BuildError, match=r"cmake not found on PATH; install CMake .*apt-get install cmake") as err:
        build_c_controller(designs["reduced4"], tmp_path / "out")
    assert "\n" not in str(err.value)


def test_cosim_build_c_controller(default_design, tmp_path, monkeypatch, capsys, path_with):
    from cosim.cli.main import main

    design = tmp_path / "design.json"
    save_design(default_design, design)
    argv = ["build", "--design", str(design), "--out", str(tmp_path / "fmus"), "--c-controller"]
    assert main(argv) == 0
    fmu = tmp_path / "fmus" / f"{CONTROLLER_IDENTIFIER}.fmu"
    assert f"wrote {fmu} (native C controller" in capsys.readouterr().out
    assert variable_table(fmu) == variable_table(tmp_path / "fmus" / "TSPDCController.fmu")
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", path_with("cmake"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no C compiler found") and err.count("\n") == 1


# --------------------------------------------------------------------------- speed


def _us_per_step(path: Path, states: np.ndarray) -> float:
    ctrl = Component(path, "timing")
    try:
        ctrl.instantiate()
        ctrl.initialize({})
        s, vrs = ctrl.slave, [ctrl.vr(n) for n in STATE_NAMES]
        spent = 0.0
        for k, row in enumerate(states):
            s.setReal(vrs, [float(v) for v in row[:6]])
            t0 = time.perf_counter()
            s.doStep(k * 1e-3, 1e-3)
            spent += time.perf_counter() - t0
        return 1e6 * spent / len(states)
    finally:
        ctrl.free()


def test_speed_against_the_python_controller(controller_path, c_controllers):
    states = random_states(1000, seed=2)
    c_us, py_us = _us_per_step(c_controllers["paper16"], states), _us_per_step(controller_path, states)
    print(f"\ndoStep, paper16: TSPDCControllerC {c_us:.2f} us, TSPDCController {py_us:.1f} us ({py_us / c_us:.0f}x)")
    assert c_us < py_us / 2
