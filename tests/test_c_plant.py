"""ArmPlantC.fmu (native/armplant/model.c, cosim/build/native.py): the native C plant held to the Python plant FMU.

The Python plant FMU is the ``plant_path`` fixture (tests/conftest.py); the C one is built once
for this module. Run with ``-s`` to see the measured differences and timings.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmi_calls import status_of
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from twins import assert_same_interface
from zoh import fmu_zoh, rough_torque, scipy_zoh

from control_design.scenario import PAPER_X0
from cosim.analysis.reference import simulate_sampled
from cosim.build import BuildError
from cosim.build.native import NATIVE_DIR, build_c_plant
from cosim.master.fmu import Component, FMUError
from plant_fmu import model
from plant_fmu.model import STATE_NAMES, ArmParams

#: C plant against the Python plant FMU, on every angle (rad). Both implement the same
#: floating-point operations in the same order, so in practice they agree bit for bit.
TOL_C_VS_PYTHON = 1e-9
#: Either plant against solve_ivp (DOP853, rtol 1e-10, atol 1e-12) over the run (rad).
TOL_VS_SCIPY = 1e-8
FMI2_ERROR = 3


# --------------------------------------------------------------------------- fixtures, helpers


@pytest.fixture(scope="module")
def c_plant_path(tmp_path_factory) -> Path:
    """ArmPlantC.fmu, built once (with a fresh ArmPlant.fmu for its interface)."""
    t0 = time.perf_counter()
    path = build_c_plant(tmp_path_factory.mktemp("c_fmu"))
    print(f"\nArmPlantC.fmu built in {time.perf_counter() - t0:.2f} s (ArmPlant.fmu build included)")
    return path


@pytest.fixture(scope="module")
def paper_torque(default_design) -> np.ndarray:
    """Torque of the paper scenario (1 s at h = 1e-3) from the reference closed loop."""
    return simulate_sampled(default_design, PAPER_X0, t_end=1.0).tau[:-1]




def smooth_torque(n: int, h: float) -> np.ndarray:
    t = np.arange(n) * h
    return 0.6 * np.sin(2 * np.pi * 1.5 * t) + 0.25 * np.cos(2 * np.pi * 4.0 * t)






def start_values(x0, **extra) -> dict:
    return {**{f"{n}_0": v for n, v in zip(STATE_NAMES, x0)}, **extra}


def both(component, plant_path, c_plant_path, values: dict, torques, h: float = 1e-3):
    """The same run on the Python and on the C plant: two state trajectories."""
    runs = []
    for path, name in ((plant_path, "python"), (c_plant_path, "c")):
        plant = component(path, name)
        plant.initialize(values)
        runs.append(fmu_zoh(plant, torques, h))
    return runs


def angle_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a[:, :3] - b[:, :3]).max())


def errors_logged(plant: Component, since: int = 0) -> list[str]:
    return [m.text for m in plant.log[since:] if m.status == "ERROR"]


X0_ROUGH = (0.01, 0.0, 0.035, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- same dynamics


@pytest.mark.parametrize("case, h, n", [("rough", 1e-3, 1000), ("smooth", 1e-3, 1000), ("paper", 1e-3, 1000),
                                        ("rough", 4.7e-3, 200), ("smooth", 2.5e-4, 1200)])
def test_c_and_python_plants_agree_and_match_solve_ivp(component, plant_path, c_plant_path, paper_torque,
                                                       case, h, n):
    torques = {"rough": lambda: rough_torque(n), "smooth": lambda: smooth_torque(n, h),
               "paper": lambda: paper_torque[:n]}[case]()
    x0 = PAPER_X0 if case == "paper" else X0_ROUGH
    py, c = both(component, plant_path, c_plant_path, start_values(x0), torques, h)
    ref = scipy_zoh(ArmParams(), x0, torques, h)
    d_c_py, e_c, e_py = angle_diff(c, py), angle_diff(c, ref), angle_diff(py, ref)
    print(f"\n{case}, h = {h:g} s, {n} steps: |C - Python| = {d_c_py:.3g} rad "
          f"(all states {np.abs(c - py).max():.3g}), |C - scipy| = {e_c:.3g} rad, |Python - scipy| = {e_py:.3g} rad")
    assert d_c_py <= TOL_C_VS_PYTHON
    assert e_c < TOL_VS_SCIPY and e_py < TOL_VS_SCIPY


INTEGRATOR_OPTIONS = {
    "rtol": {"rtol": 1e-6},
    "atol": {"atol": 1e-7, "rtol": 1e-5},
    "atol_omega": {"atol_omega": 1e-6, "rtol": 1e-5},
    "max_substep": {"max_substep": 1e-4},
    "fixed_substeps": {"fixed_substeps": 3},
}
_CHANGES = {
    **{name: {name: 1.5 * getattr(ArmParams(), name)} for name in model.PARAMETER_INFO},
    "paper set": {"J_arm": 0.02, "k_gb3": 50.0, "F_s": 0.2},
    "initial state": start_values((0.1, -0.05, 0.3, 2.0, -0.5, 1.0)),
    **{name: value for name, value in INTEGRATOR_OPTIONS.items()},
}


@pytest.mark.parametrize("label", list(_CHANGES))
def test_changed_parameters_change_both_plants_alike(component, plant_path, c_plant_path, label):
    torques = rough_torque(200, seed=3)
    changed = {**start_values(X0_ROUGH), **_CHANGES[label]}
    py_default, c_default = both(component, plant_path, c_plant_path, start_values(X0_ROUGH), torques)
    py, c = both(component, plant_path, c_plant_path, changed, torques)
    effect = angle_diff(py, py_default)
    # a physical change is plainly visible; an integrator setting only moves the rounding-level error
    visible = 0.0 if label in INTEGRATOR_OPTIONS else 1e-6
    assert effect > visible, f"{label} does not change the Python plant"
    assert abs(angle_diff(c, c_default) - effect) <= 2 * TOL_C_VS_PYTHON  # the same change in C ...
    assert angle_diff(c, py) <= TOL_C_VS_PYTHON  # ... to the same trajectory


def test_changed_physics_match_solve_ivp(component, c_plant_path):
    changed = {"J_arm": 0.02, "k_gb3": 50.0, "F_s": 0.2}
    x0 = (0.1, 0.0, 0.0, 0.0, -0.5, 0.0)
    torques = rough_torque(300, seed=3)
    plant = component(c_plant_path)
    plant.initialize(start_values(x0, **changed))
    assert plant.get(["theta_motor", "omega_gear", "J_arm"]) == [0.1, -0.5, 0.02]
    got = fmu_zoh(plant, torques, 1e-3)
    assert angle_diff(got, scipy_zoh(ArmParams(**changed), x0, torques, 1e-3)) < TOL_VS_SCIPY
    assert angle_diff(got, scipy_zoh(ArmParams(), x0, torques, 1e-3)) > 1e-4


def test_drop_in_replacement_in_the_closed_loop(component, plant_path, c_plant_path, controller_path):
    """Controller FMU + plant FMU, Gauss-Seidel, paper scenario for 1 s: the same loop with either plant."""
    runs = []
    for path in (plant_path, c_plant_path):
        plant, ctrl = component(path, "plant"), component(controller_path, "controller")
        plant.initialize(start_values(PAPER_X0))
        ctrl.initialize(dict(zip(STATE_NAMES, PAPER_X0)))
        rows = []
        for k in range(1000):
            x = plant.get(STATE_NAMES)
            ctrl.set(dict(zip(STATE_NAMES, x)))
            ctrl.step(k * 1e-3, 1e-3)
            (tau,) = ctrl.get(["tau_in"])
            plant.set({"tau_in": tau})
            plant.step(k * 1e-3, 1e-3)
            rows.append([*x, tau])
        runs.append(np.array(rows))
    print(f"\nclosed loop, 1 s: |C - Python| = {np.abs(runs[0] - runs[1]).max():.3g} (states and torque)")
    assert np.abs(runs[0][:, :3] - runs[1][:, :3]).max() <= TOL_C_VS_PYTHON
    assert abs(runs[1][-1, 2]) < 0.2 * PAPER_X0[2]  # and it does regulate the arm


# --------------------------------------------------------------------------- the FMU as a file


def test_validates_and_runs_in_fmpy(c_plant_path, plant_path):
    assert validate_fmu(str(c_plant_path)) == []
    table = np.array([(0.0, 0.0), (0.2, 0.5), (0.4, -0.5)], dtype=[("time", float), ("tau_in", float)])
    kwargs = dict(stop_time=0.6, step_size=1e-3, input=table, validate=True,
                  output=["theta_motor", "theta_arm", "omega_motor", "y"])
    c = simulate_fmu(str(c_plant_path), **kwargs)
    py = simulate_fmu(str(plant_path), **kwargs)
    assert np.array_equal(c["y"], c["omega_motor"])
    assert c["omega_motor"][-1] != 0.0 and np.all(np.isfinite(c["theta_motor"]))
    for name in ("theta_motor", "theta_arm"):
        assert np.abs(c[name] - py[name]).max() <= TOL_C_VS_PYTHON



def test_model_description_has_the_variables_of_arm_plant(c_plant_path, plant_path):
    c, py = assert_same_interface(c_plant_path, plant_path)
    assert c.modelName == c.coSimulation.modelIdentifier == "ArmPlantC"
    assert c.guid != py.guid
    cs = c.coSimulation
    assert not cs.needsExecutionTool and cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert cs.canHandleVariableCommunicationStepSize and not cs.canBeInstantiatedOnlyOncePerProcess


def test_archive_layout_and_sources(c_plant_path):
    with zipfile.ZipFile(c_plant_path) as z:
        names = set(z.namelist())
        assert {"modelDescription.xml", "binaries/linux64/ArmPlantC.so", "sources/armplant/model.c",
                "sources/model_vars.h"} <= names
        assert z.read("sources/armplant/model.c") == (NATIVE_DIR / "armplant" / "model.c").read_bytes()
        header = z.read("sources/model_vars.h").decode()
    guid = read_model_description(str(c_plant_path)).guid
    assert f'#define MODEL_GUID "{guid}"' in header
    assert "#define START_J_motor 0.0063" in header and "#define VR_fixed_substeps 31u" in header


def test_declared_source_files_build_with_fmpy(component, c_plant_path, tmp_path):
    """<SourceFiles> is honest: fmpy's own CMake project and headers rebuild the binary from sources/."""
    build = pytest.importorskip("fmpy.build")
    from fmpy import extract

    unzip = Path(extract(str(c_plant_path), str(tmp_path / "fmu")))
    shutil.rmtree(unzip / "binaries")
    build.build_platform_binary(unzip)
    rebuilt = tmp_path / "rebuilt.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for f in sorted(unzip.rglob("*")):
            if f.is_file():
                z.write(f, f.relative_to(unzip).as_posix())
    torques = rough_torque(300, seed=8)
    runs = []
    for path in (c_plant_path, rebuilt):
        plant = component(path, path.stem)
        plant.initialize(start_values(X0_ROUGH))
        runs.append(fmu_zoh(plant, torques, 1e-3))
    assert np.array_equal(runs[0], runs[1])


def test_cosim_check_battery_has_no_failure(c_plant_path):
    check = pytest.importorskip("cosim.check.battery")
    results = check.run_checks(c_plant_path)
    print("\n" + check.format_table(c_plant_path, results))
    assert not [r for r in results if r.status == check.FAIL]
    assert {r.name for r in results if r.status == check.PASS} >= {"lifecycle", "state", "short run", "schema"}


# --------------------------------------------------------------------------- errors, reset, instances, state


def _run(plant: Component, n: int, t0: float, h: float = 1e-3, seed: int = 4) -> np.ndarray:
    return fmu_zoh(plant, rough_torque(n, seed), h, t0)


def _python_message(component, plant_path, values: dict, h: float | None = None, tau: float | None = None) -> str:
    """What the Python plant logs for the same mistake (its error texts are the contract)."""
    plant = component(plant_path, "python")
    try:
        plant.initialize(values)
        if tau is not None:
            plant.set({"tau_in": tau})
        plant.step(0.0, h if h is not None else 1e-3)
    except FMUError:
        pass
    return errors_logged(plant)[0]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_an_error_and_leaves_the_state(component, plant_path, c_plant_path, bad):
    python = _python_message(component, plant_path, {"theta_arm_0": 0.035}, tau=bad)
    plant = component(c_plant_path)  # created last: fmpy's logger proxy reports to the newest instance
    plant.initialize({"theta_arm_0": 0.035})
    _run(plant, 10, 0.0)
    before = plant.get(STATE_NAMES)
    plant.set({"tau_in": bad})
    n = len(plant.log)
    assert status_of(plant.slave.fmi2DoStep, plant.slave.component, 0.01, 1e-3, 1) == FMI2_ERROR
    (message,) = errors_logged(plant, n)
    assert "tau_in" in message and "t = 0.01 s" in message
    assert plant.get(STATE_NAMES) == before
    assert message.replace("t = 0.01", "t = 0") == python.replace("ArmPlant:", "ArmPlantC:")
    plant.set({"tau_in": 1.0})  # a finite input steps again from the unchanged state
    plant.step(0.01, 1e-3)
    assert all(math.isfinite(v) for v in plant.get(STATE_NAMES)) and plant.get(STATE_NAMES) != before


@pytest.mark.parametrize("name, value", [("J_motor", 0.0), ("J_arm", -0.013), ("d_gb", -1.0), ("F_c", -1e-3),
                                         ("v_s", 0.0), ("v_eps", 0.0), ("K_arm", math.nan), ("k_gb3", math.inf),
                                         ("theta_arm_0", math.inf), ("omega_gear_0", math.nan), ("rtol", 0.0),
                                         ("atol", math.nan), ("atol_omega", -1e-9), ("max_substep", -1e-3),
                                         ("fixed_substeps", -1), ("fixed_substeps", 2**31 - 1)])
def test_non_physical_parameters_refuse_to_initialize(component, plant_path, c_plant_path, name, value):
    python = _python_message(component, plant_path, {name: value})
    plant = component(c_plant_path)  # created last: fmpy's logger proxy reports to the newest instance
    plant.setup()
    plant.enter_initialization()
    plant.set({name: value})
    n = len(plant.log)
    assert status_of(plant.slave.fmi2ExitInitializationMode, plant.slave.component) == FMI2_ERROR
    (message,) = errors_logged(plant, n)
    assert name in message
    assert message == python.replace("ArmPlant ", "ArmPlantC ")
    with pytest.raises(FMUError, match="refuses to initialize"):  # and it stays refused
        plant.step(0.0, 1e-3)
    plant.reset()  # until reset
    plant.initialize({"theta_arm_0": 0.035})
    plant.step(0.0, 1e-3)


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan, math.inf])
def test_non_positive_step_size_is_an_error(component, plant_path, c_plant_path, h):
    python = _python_message(component, plant_path, {}, h=h)
    plant = component(c_plant_path)  # created last: fmpy's logger proxy reports to the newest instance
    plant.initialize({"theta_arm_0": 0.035})
    plant.set({"tau_in": 1.0})
    before = plant.get(STATE_NAMES)
    n = len(plant.log)
    assert status_of(plant.slave.fmi2DoStep, plant.slave.component, 0.0, h, 1) == FMI2_ERROR
    (message,) = errors_logged(plant, n)
    assert "step size" in message
    assert message == python.replace("ArmPlant:", "ArmPlantC:")
    assert plant.get(STATE_NAMES) == before


def test_reset_returns_to_the_state_after_instantiation(component, c_plant_path):
    plant = component(c_plant_path)
    fresh = plant.get(["J_arm", "rtol", "tau_in", "fixed_substeps", *STATE_NAMES])
    plant.initialize({"theta_arm_0": 0.035, "J_arm": 0.05, "fixed_substeps": 7})
    first = _run(plant, 100, 0.0)
    plant.reset()
    assert plant.get(["J_arm", "rtol", "tau_in", "fixed_substeps", *STATE_NAMES]) == fresh
    plant.initialize({"theta_arm_0": 0.035, "J_arm": 0.05, "fixed_substeps": 7})
    assert plant.get(STATE_NAMES) == [0.0, 0.0, 0.035, 0.0, 0.0, 0.0]
    assert np.array_equal(first, _run(plant, 100, 0.0))


def test_two_instances_are_independent(component, plant_path, c_plant_path):
    a, b = component(c_plant_path, "a"), component(c_plant_path, "b")
    a.initialize({"theta_arm_0": 0.035})
    b.initialize({"theta_arm_0": -0.2, "J_arm": 0.05, "max_substep": 2e-4})
    ua, ub = rough_torque(100, 6), rough_torque(100, 7)
    xa, xb = [], []
    for k in range(100):  # interleaved
        a.set({"tau_in": float(ua[k])})
        b.set({"tau_in": float(ub[k])})
        a.step(k * 1e-3, 1e-3)
        b.step(k * 1e-3, 1e-3)
        xa.append(a.get(STATE_NAMES))
        xb.append(b.get(STATE_NAMES))
    alone = component(c_plant_path, "alone")
    alone.initialize({"theta_arm_0": 0.035})
    assert np.array_equal(np.array(xa), fmu_zoh(alone, ua, 1e-3)[1:])
    python_b = component(plant_path, "python_b")
    python_b.initialize({"theta_arm_0": -0.2, "J_arm": 0.05, "max_substep": 2e-4})
    assert angle_diff(np.array(xb), fmu_zoh(python_b, ub, 1e-3)[1:]) <= TOL_C_VS_PYTHON


def test_fmu_state_round_trips_bit_for_bit(component, c_plant_path):
    plant = component(c_plant_path)
    plant.initialize({"theta_arm_0": 0.035})
    _run(plant, 50, 0.0, seed=5)
    state = plant.slave.getFMUstate()
    first = _run(plant, 100, 0.05)
    plant.slave.setFMUstate(state)
    assert np.array_equal(first, _run(plant, 100, 0.05))
    blob = plant.slave.serializeFMUstate(state)
    plant.slave.freeFMUstate(state)
    # the serialized state carries no pointer: another instance continues the same run
    other = component(c_plant_path, "other")
    restored = other.slave.deSerializeFMUstate(blob)
    other.slave.setFMUstate(restored)
    other.slave.freeFMUstate(restored)
    assert np.array_equal(first, _run(other, 100, 0.05))
    garbage = bytes(len(blob))
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        other.slave.deSerializeFMUstate(garbage)


def test_fmi_call_sequence_is_enforced(component, c_plant_path):
    plant = component(c_plant_path)
    with pytest.raises(FMUError, match="not allowed"):
        plant.step(0.0, 1e-3)  # before initialization
    plant.initialize({"theta_arm_0": 0.035})
    with pytest.raises(FMUError, match="J_arm is fixed"):
        plant.set({"J_arm": 0.05})
    with pytest.raises(FMUError, match="output"):
        plant.set({"theta_arm": 1.0})
    with pytest.raises(FMUError, match="value reference 99"):
        plant.call("getReal", plant.slave.getReal, [99])
    plant.step(0.0, 1e-3)
    plant.terminate()
    with pytest.raises(FMUError, match="terminated"):
        plant.step(1e-3, 1e-3)


def test_instantiate_checks_guid_and_type_and_unsupported_functions_fail(c_plant_path, tmp_path):
    from fmpy import extract

    md = read_model_description(str(c_plant_path))
    unzip = extract(str(c_plant_path), str(tmp_path / "x"))
    wrong = FMU2Slave(guid="{00000000-0000-0000-0000-000000000000}", unzipDirectory=unzip,
                      modelIdentifier="ArmPlantC", instanceName="wrong")
    with pytest.raises(Exception, match="instantiate"):
        wrong.instantiate()
    wrong.freeLibrary()
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="ArmPlantC", instanceName="ok")
    fmu.instantiate()
    lib = fmu.dll
    assert fmu.getVersion() == "2.0"
    lib.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert lib.fmi2GetTypesPlatform() == b"default"
    # Model Exchange functions and the unsupported co-simulation ones return fmi2Error
    lib.fmi2SetTime.argtypes = [ctypes.c_void_p, ctypes.c_double]
    assert lib.fmi2SetTime(fmu.component, 0.0) == FMI2_ERROR
    assert lib.fmi2EnterEventMode(ctypes.c_void_p(fmu.component)) == FMI2_ERROR
    assert lib.fmi2CancelStep(ctypes.c_void_p(fmu.component)) == FMI2_ERROR
    assert status_of(fmu.fmi2SetDebugLogging, fmu.component, 1, 1, (ctypes.c_char_p * 1)(b"logAll")) == 0
    categories = (ctypes.c_char_p * 1)(b"noSuchCategory")
    assert status_of(fmu.fmi2SetDebugLogging, fmu.component, 1, 1, categories) == FMI2_ERROR
    fmu.freeInstance()
    fmu.freeLibrary()


# --------------------------------------------------------------------------- build errors



def test_missing_cmake_is_a_one_line_build_error(tmp_path, monkeypatch, plant_path, path_with):
    monkeypatch.setenv("PATH", path_with())
    with pytest.raises(BuildError, match="cmake not found") as err:
        build_c_plant(tmp_path / "out", python_fmu=plant_path)
    assert "\n" not in str(err.value)


def test_missing_compiler_is_a_one_line_build_error(tmp_path, monkeypatch, plant_path, path_with):
    monkeypatch.setenv("PATH", path_with("cmake"))
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(BuildError, match="no C compiler") as err:
        build_c_plant(tmp_path / "out", python_fmu=plant_path)
    assert "\n" not in str(err.value)


def test_compile_error_reports_the_first_compiler_error(tmp_path, plant_path):
    src = tmp_path / "src"
    shutil.copytree(NATIVE_DIR, src)
    code = (src / "armplant" / "model.c").read_text()
    (src / "armplant" / "model.c").write_text(code.replace("dx[5] = t_arm / p->J_arm;", "dx[5] = t_arm / p->J_arm"))
    with pytest.raises(BuildError, match=r"compiling the C plant failed: armplant/model\.c:\d+:\d+: error: ") as err:
        build_c_plant(tmp_path / "out", python_fmu=plant_path, source_dir=src)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "out" / "ArmPlantC.fmu").exists()


# --------------------------------------------------------------------------- speed


def _us_per_step(path: Path, torques, h: float) -> float:
    plant = Component(path, "timing")
    try:
        plant.instantiate()
        plant.initialize(start_values(PAPER_X0))
        s, vr = plant.slave, [plant.vr("tau_in")]
        spent = 0.0
        for k, u in enumerate(torques):
            s.setReal(vr, [float(u)])
            t0 = time.perf_counter()
            s.doStep(k * h, h)
            spent += time.perf_counter() - t0
        return 1e6 * spent / len(torques)
    finally:
        plant.free()


def test_speed_against_the_python_plant(plant_path, c_plant_path, paper_torque):
    c_us, py_us = _us_per_step(c_plant_path, paper_torque, 1e-3), _us_per_step(plant_path, paper_torque, 1e-3)
    print(f"\ndoStep at h = 1e-3 s over the paper scenario torque (1 s): ArmPlantC {c_us:.1f} us, "
          f"ArmPlant {py_us:.1f} us ({py_us / c_us:.0f}x)")
    assert c_us < py_us / 2


def test_drop_in_with_cosim_run_plant_option(fmu_dir, c_plant_path, tmp_path):
    """`cosim run --plant ArmPlantC.fmu` gives the Python plant's trajectory (paper scenario, 3 s)."""
    import subprocess
    import sys

    def run(out, *extra):
        r = subprocess.run([sys.executable, "-m", "cosim", "run", "--fmus", str(fmu_dir), "--no-build", "--quiet",
                            "--out", str(tmp_path / out), *extra], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        return np.genfromtxt(tmp_path / out / "trajectory.csv", delimiter=",", names=True, deletechars="")

    py, c = run("py"), run("c", "--plant", str(c_plant_path))
    err = np.abs(py["plant.theta_arm"] - c["plant.theta_arm"]).max()
    print(f"cosim run, C plant vs Python plant: max |dtheta_arm| = {err:.3g} rad")
    assert err < 1e-6
