"""FMU guards in every slave: bad calls are refused, never a crash of the host.

The four FMUs (ArmPlant, TSPDCController, LinearController: pythonfmu; ArmPlantC: the native
layer) refuse an unknown value reference, a wrong type, an output or a fixed parameter set after
initialization, a doStep in the wrong mode or from the wrong communication point, and never end a
step with a non-finite output. What a refusal returns depends on what the FMU's wrapper allows
(fmu_common/slavebase.py, module docstring):

- ArmPlantC: fmi2Error for every refused call;
- the pythonfmu FMUs: fmi2Discard for a refused doStep; fmi2OK for any other refused call, which
  pythonfmu 0.7 cannot make anything but fmi2OK or fmi2Fatal (an exception, which corrupts a Python
  host): the refusal is the error logged, and nothing changes.

Either way an ERROR is logged, saying the same thing in the same words (the model's name aside).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fmi_calls import status_of

from controller_fmu.slave import DESIGN_FILE, TSPDCController
from controller_lin.slave import GAIN_FILE, LinearController
from cosim.build.native import build_c_plant
from cosim.build.pythonfmus import build_linear_controller
from cosim.master.fmu import FMUError
from fmu_common.slavebase import SlaveBase
from plant_fmu.slave import ArmPlant

LINEAR_K = [-40.5, 30.25, -2.0, -1.0, -0.5, -0.2]
NAMES = ["ArmPlant", "TSPDCController", "LinearController", "ArmPlantC"]
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
#: What a refused get/set (and state call) returns, and what a refused doStep returns.
REFUSED_ACCESS = {"ArmPlant": OK, "TSPDCController": OK, "LinearController": OK, "ArmPlantC": ERROR}
REFUSED_STEP = {"ArmPlant": DISCARD, "TSPDCController": DISCARD, "LinearController": DISCARD, "ArmPlantC": ERROR}
#: A fixed parameter of each FMU, with a value that initialization accepts.
FIXED = {"ArmPlant": ("J_arm", 0.02), "TSPDCController": ("tau_max", 4.0), "LinearController": ("K[1,1]", -30.0),
         "ArmPlantC": ("J_arm", 0.02)}
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fmus(plant_path, controller_path, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("guards")
    return {"ArmPlant": plant_path, "TSPDCController": controller_path,
            "LinearController": build_linear_controller(LINEAR_K, out / "lin"),
            "ArmPlantC": build_c_plant(out / "c", python_fmu=plant_path)}


def errors(comp, since: int) -> list[str]:
    """The ERROR messages logged since message ``since``, the model's name replaced by X."""
    name = comp.md.modelName
    return [m.text.replace(f"{name}:", "X:").replace(f"{name} ", "X ") for m in comp.log[since:]
            if m.status == "ERROR"]


def refused(comp, which: str, status: int, since: int, step: bool = False) -> str:
    """Assert a refusal (its status and one ERROR logged); returns the message."""
    assert status == (REFUSED_STEP if step else REFUSED_ACCESS)[which]
    (message,) = errors(comp, since)
    assert not any(m.status == "FATAL" for m in comp.log[since:])
    return message


def real_vrs(comp, causality: str) -> list[int]:
    return [v.valueReference for v in comp.md.modelVariables if v.type == "Real" and v.causality == causality]


# --------------------------------------------------------------------------- the crash test, in a host process

#: A host process: 2 x 23 calls with an unknown value reference or a wrong type, in the
#: instantiated mode and in step mode, then ordinary calls; prints what each call returned and logged.
HOST = r"""
import json, sys
from fmpy.fmi1 import FMICallException
from cosim.master.fmu import Component, MessageLog

log = MessageLog()
comp = Component(sys.argv[1], "host", messages=log, errors_from_log=False)
comp.instantiate(logging_on=True)
s, variables = comp.slave, comp.md.modelVariables
real_out = next(v.valueReference for v in variables if v.type == "Real" and v.causality == "output")
real_in = next(v.valueReference for v in variables if v.type == "Real" and v.causality == "input")
unused = max(v.valueReference for v in variables) + 1
# an Integer or a Boolean (LinearController has neither: one more unknown value reference)
other = next((v.valueReference for v in variables if v.type != "Real"), unused + 1)
results = []

def call(label, fn, *args):
    n = len(log.messages)
    values = None
    try:
        values = fn(*args)
        status = 0
    except FMICallException as e:
        status = e.status
    results.append({"call": label, "status": status, "log": [[m.status, m.text] for m in log.messages[n:]],
                    "values": list(values) if "getReal" in label and values is not None else None})

def bad_calls(phase):
    for vr in (99999, unused, 2**32 - 1):
        call(f"{phase}: getReal [{vr}]", s.getReal, [vr])
        call(f"{phase}: setReal [{vr}]", s.setReal, [vr], [1.0])
    call(f"{phase}: getReal [{other}] (no Real)", s.getReal, [other])
    call(f"{phase}: setReal [{other}] (no Real)", s.setReal, [other], [1.0])
    call(f"{phase}: getReal [output, 99999]", s.getReal, [real_out, 99999])
    call(f"{phase}: setReal [input, 99999]", s.setReal, [real_in, 99999], [0.25, 1.0])
    call(f"{phase}: setReal [output]", s.setReal, [real_out], [1.0])
    for vr in (99999, real_out):
        call(f"{phase}: getInteger [{vr}]", s.getInteger, [vr])
        call(f"{phase}: setInteger [{vr}]", s.setInteger, [vr], [1])
        call(f"{phase}: getBoolean [{vr}]", s.getBoolean, [vr])
        call(f"{phase}: setBoolean [{vr}]", s.setBoolean, [vr], [True])
        call(f"{phase}: getString [{vr}]", s.getString, [vr])
        call(f"{phase}: setString [{vr}]", s.setString, [vr], ["x"])

bad_calls("instantiated")
call("ok: setupExperiment", s.setupExperiment, None, 0.0)
call("ok: enterInitializationMode", s.enterInitializationMode)
call("ok: exitInitializationMode", s.exitInitializationMode)
bad_calls("step mode")
call("ok: getReal [input, output]", s.getReal, [real_in, real_out])
call("ok: doStep", s.doStep, 0.0, 1e-3)
call("ok: doStep", s.doStep, 1e-3, 1e-3)
call("ok: terminate", s.terminate)
comp.free(unload=True)
print(json.dumps(results))
"""


@pytest.mark.parametrize("which", NAMES)
def test_bad_value_references_and_types_never_crash_the_host(which, fmus, tmp_path):
    script = tmp_path / "host.py"
    script.write_text(HOST)
    run = subprocess.run([sys.executable, str(script), str(fmus[which])], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert run.returncode == 0, f"host exited with {run.returncode}: {run.stderr[-2000:]}"  # < 0: a signal
    results = json.loads(run.stdout.splitlines()[-1])
    bad = [r for r in results if not r["call"].startswith("ok:")]
    assert len(bad) == 2 * 23
    for r in bad:
        assert r["status"] == REFUSED_ACCESS[which], r
        said = [text for status, text in r["log"] if status == "ERROR"]
        assert len(said) == 1 and not any(status == "FATAL" for status, _ in r["log"]), r
        assert any(words in said[0] for words in ("no variable with value reference",
                                                  "is not of this type", "is an output")), r
    for r in results:
        if r["call"].startswith("ok:"):
            assert r["status"] == OK and not any(status in ("ERROR", "FATAL") for status, _ in r["log"]), r
    # the refused setReal [input, 99999] changed nothing: the input is still 0
    (read,) = [r for r in results if r["call"] == "ok: getReal [input, output]"]
    assert read["values"][0] == 0.0
    if which != "ArmPlantC":  # pythonfmu returns the values, NaN for those refused
        for r in bad:
            if r["call"].endswith("getReal [99999]"):
                assert math.isnan(r["values"][0]) and len(r["values"]) == 1
            if r["call"].endswith("getReal [output, 99999]"):
                assert math.isfinite(r["values"][0]) and math.isnan(r["values"][1])


# --------------------------------------------------------------------------- the call sequence


@pytest.mark.parametrize("which", NAMES)
def test_do_step_outside_step_mode_is_refused_not_fatal(which, fmus, component):
    c = component(fmus[which])
    said = []
    for prepare in (lambda: None, lambda: (c.setup(), c.enter_initialization()), c.exit_initialization,
                    c.terminate):
        prepare()
        n = len(c.log)
        status = status_of(c.slave.fmi2DoStep, c.slave.component, 0.0, 1e-3, 1)
        if prepare == c.exit_initialization:
            assert status == OK
            continue
        said.append(refused(c, which, status, n, step=True))
    assert said == [f"X: fmi2DoStep is not allowed when the instance is {mode}"
                    for mode in ("instantiated", "initialization mode", "terminated")]


@pytest.mark.parametrize("which", NAMES)
def test_fixed_parameters_are_refused_after_initialization(which, fmus, component):
    name, value = FIXED[which]
    c = component(fmus[which])
    vr = c.vr(name)
    c.setup()
    c.enter_initialization()
    assert status_of(c.slave.setReal, [vr], [value]) == OK  # before exitInitializationMode it may be set
    c.exit_initialization()
    messages = []
    for bad in (-1.0, math.nan, 2 * value):
        n = len(c.log)
        messages.append(refused(c, which, status_of(c.slave.setReal, [vr], [bad]), n))
        assert c.slave.getReal([vr]) == [value]  # unchanged
    assert messages == [f"X: fmi2SetReal: parameter {name} is fixed and can only be set before "
                        "fmi2ExitInitializationMode (the instance is step mode)"] * 3
    with pytest.raises(FMUError, match=re.escape(f"parameter {name} is fixed")):  # a master sees the refusal
        c.set({name: 1.0})
    if which in ("ArmPlant", "ArmPlantC"):  # the Integer parameter too
        n = len(c.log)
        assert "fixed_substeps is fixed" in refused(c, which, status_of(c.slave.setInteger, [c.vr("fixed_substeps")],
                                                                         [3]), n)
        assert c.get(["fixed_substeps"]) == [0]
    # inputs stay settable in step mode (there are no tunable parameters)
    assert not [v for v in c.md.modelVariables if v.variability == "tunable"]
    inputs = real_vrs(c, "input")
    c.slave.setReal(inputs, [0.001] * len(inputs))
    assert c.slave.getReal(inputs) == [0.001] * len(inputs)
    c.step(0.0, 1e-3)
    c.terminate()  # after fmi2Terminate they are not
    n = len(c.log)
    assert refused(c, which, status_of(c.slave.setReal, inputs[:1], [0.5]), n).endswith(
        "cannot be set when the instance is terminated")
    assert c.slave.getReal(inputs[:1]) == [0.001]


@pytest.mark.parametrize("which", NAMES)
def test_an_output_cannot_be_set(which, fmus, component):
    c = component(fmus[which])
    c.initialize()
    out = real_vrs(c, "output")[0]
    before = c.slave.getReal([out])
    n = len(c.log)
    message = refused(c, which, status_of(c.slave.setReal, [out], [1.5]), n)
    assert message.endswith("is an output and cannot be set") and c.slave.getReal([out]) == before


def test_the_refusals_read_alike_in_c_and_python(fmus, component):
    """The same mistakes, the same words: ArmPlant and ArmPlantC."""
    said = {}
    for which in ("ArmPlant", "ArmPlantC"):
        c = component(fmus[which], which)
        n = len(c.log)
        status_of(c.slave.fmi2DoStep, c.slave.component, 0.0, 1e-3, 1)
        c.initialize(start_time=0.25)
        calls = [(c.slave.getReal, [99999]), (c.slave.getReal, [c.vr("fixed_substeps")]),
                 (c.slave.setReal, [c.vr("theta_arm")], [1.0]), (c.slave.setReal, [c.vr("J_arm")], [1.0]),
                 (c.slave.setInteger, [c.vr("fixed_substeps")], [2]), (c.slave.getInteger, [c.vr("y")]),
                 (c.slave.fmi2DoStep, c.slave.component, 0.0, 1e-3, 1),
                 (c.slave.fmi2DoStep, c.slave.component, 0.25, 0.0, 1),
                 (c.slave.fmi2DoStep, c.slave.component, math.nan, 1e-3, 1)]
        for fn, *args in calls:
            status_of(fn, *args)
        said[which] = errors(c, n)
    assert len(said["ArmPlant"]) == 10
    assert said["ArmPlant"] == said["ArmPlantC"]


# --------------------------------------------------------------------------- communication points


@pytest.mark.parametrize("which", NAMES)
def test_do_step_must_start_at_the_fmus_time(which, fmus, component):
    c = component(fmus[which])
    c.initialize(start_time=0.5)
    h = 1e-3

    def step(t):
        n = len(c.log)
        return status_of(c.slave.fmi2DoStep, c.slave.component, t, h, 1), n

    said = []
    for t in (0.0, 0.5 + h, 0.5 - h, math.nan, math.inf, -math.inf, 0.5 + 1e-8):
        status, n = step(t)
        said.append(refused(c, which, status, n, step=True))
    assert said[0] == ("X: fmi2DoStep from t = 0.0 s, but the instance is at t = 0.5 s "
                       "(the end of the last step, or the start time)")
    assert all("but the instance is at t = 0.5 s" in m for m in said)
    assert step(0.5)[0] == OK  # the start time of setupExperiment
    assert step(0.5)[0] == REFUSED_STEP[which]  # the same step again
    assert step(0.5 + h + 4e-10)[0] == OK  # within rounding (1e-9 of max(|t|, h))
    assert step(0.5 + 2 * h + 2e-9)[0] == REFUSED_STEP[which]  # beyond it
    assert step(0.5 + 2 * h)[0] == OK


@pytest.mark.parametrize("which", NAMES)
def test_the_grids_of_the_masters_are_accepted(which, fmus, component):
    """t0 + k·h (cosim, the checker), a running sum (fmpy's loop), integer nanoseconds (libcosim)."""
    for name, t0, h, times in (
            ("t0 + k h", 0.1, 1e-3, [0.1 + k * 1e-3 for k in range(1000)]),
            ("running sum", 0.1, 1e-3, [0.1 + sum([1e-3] * k) for k in range(300)]),
            ("nanoseconds", 0.0, 1e-4, [k * 100_000 / 1e9 for k in range(1000)])):
        c = component(fmus[which], name)
        c.initialize(start_time=t0)
        step = c.stepper()
        for t in times:
            step(t, h)


@pytest.mark.parametrize("which", NAMES)
def test_the_time_is_part_of_the_fmu_state(which, fmus, component):
    c = component(fmus[which], "a")
    c.initialize()
    h = 1e-3
    for k in range(3):
        c.step(k * h, h)
    state = c.slave.getFMUstate()  # at t = 3 ms
    c.step(3 * h, h)
    c.step(4 * h, h)
    c.slave.setFMUstate(state)
    n = len(c.log)
    message = refused(c, which, status_of(c.slave.fmi2DoStep, c.slave.component, 5 * h, h, 1), n, step=True)
    assert "but the instance is at t = 0.003 s" in message
    c.step(3 * h, h)
    blob = c.slave.serializeFMUstate(state)
    c.slave.freeFMUstate(state)
    other = component(fmus[which], "b")  # never initialized: the state brings its time along
    restored = other.slave.deSerializeFMUstate(blob)
    other.slave.setFMUstate(restored)
    other.slave.freeFMUstate(restored)
    n = len(other.log)
    refused(other, which, status_of(other.slave.fmi2DoStep, other.slave.component, 0.0, h, 1), n, step=True)
    other.step(3 * h, h)
    other.step(4 * h, h)
    # fmi2Reset and setupExperiment set the time again
    other.reset()
    other.initialize(start_time=2.0)
    other.step(2.0, h)
    other.reset()
    other.initialize()
    other.step(0.0, h)


@pytest.mark.parametrize("which", NAMES)
def test_a_state_that_is_not_one_is_refused(which, fmus, component):
    c = component(fmus[which])
    c.initialize()
    c.step(0.0, 1e-3)
    state = c.slave.getFMUstate()
    blob = c.slave.serializeFMUstate(state)
    c.slave.freeFMUstate(state)
    before = c.slave.getReal(real_vrs(c, "output"))
    for garbage in (bytes(len(blob)), b"{not json", blob[: len(blob) // 2]):
        n = len(c.log)
        if which == "ArmPlantC":  # refused as it is deserialized
            assert refused(c, which, status_of(c.slave.deSerializeFMUstate, garbage), n).startswith(
                "X: fmi2DeSerializeFMUstate")
            continue
        state = c.slave.deSerializeFMUstate(garbage)  # pythonfmu: refused when it is set
        assert len(c.log) == n
        assert refused(c, which, status_of(c.slave.setFMUstate, state), n).startswith("X: fmi2SetFMUstate: ")
        c.slave.freeFMUstate(state)
    assert c.slave.getReal(real_vrs(c, "output")) == before
    c.step(1e-3, 1e-3)  # nothing changed: the instance goes on from t = 1 ms


def test_a_state_of_another_pythonfmu_fmu_is_refused(fmus, component):
    """All pythonfmu FMUs of a process share one interpreter: a state is a Python object any of them takes."""
    ctrl, lin = component(fmus["TSPDCController"], "ctrl"), component(fmus["LinearController"], "lin")
    for c in (ctrl, lin):
        c.initialize()
    lin.step(0.0, 1e-3)
    state = ctrl.slave.getFMUstate()
    n = len(lin.log)
    message = refused(lin, "LinearController", status_of(lin.slave.setFMUstate, state), n)
    assert message.startswith("X: fmi2SetFMUstate: not a state of this FMU (it is of 'TSPDCController/")
    ctrl.slave.freeFMUstate(state)
    lin.step(1e-3, 1e-3)


# --------------------------------------------------------------------------- non-finite outputs


@pytest.mark.parametrize("which", NAMES)
def test_huge_inputs_never_give_a_non_finite_output_with_ok(which, fmus, component):
    c = component(fmus[which])
    c.initialize()
    inputs, outputs = real_vrs(c, "input"), real_vrs(c, "output")
    h, t, oks = 1e-3, 0.0, 0
    cases = [[s * 1e308 if i == j else 0.0 for i in range(len(inputs))] for j in range(len(inputs)) for s in (1, -1)]
    cases += [[1e308] * len(inputs), [-1e308] * len(inputs), [(-1) ** i * 1e308 for i in range(len(inputs))],
              [1e154 * (i + 1) for i in range(len(inputs))]]
    for u in cases:
        c.slave.setReal(inputs, u)
        before = c.slave.getReal(outputs)
        status = status_of(c.slave.fmi2DoStep, c.slave.component, t, h, 1)
        values = c.slave.getReal(outputs)
        if status == OK:
            oks += 1
            t += h
            assert all(map(math.isfinite, values)), (u, values)
        else:
            assert status == REFUSED_STEP[which] and values == before, u
        c.slave.setReal(inputs, [0.0] * len(inputs))
    assert oks < len(cases)  # some are refused (torque overflow, a diverging plant), none gives inf with OK


class _Doubler(SlaveBase):
    """y = 2 u, without a check of its own: the base's check of the outputs is the only one."""

    state_attributes = ("y", "steps")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y, self.steps = 0.0, 0
        self.add_input("u", "input")
        self.add_output("y", "output")

    def output_values(self):
        return [self.y]

    def step(self, t, h):
        self.y, self.steps = 2.0 * self.inputs[0], self.steps + 1
        return True


def test_the_base_undoes_a_step_that_ends_with_a_non_finite_output():
    s = _Doubler(instance_name="d", resources=None)
    s.exit_initialization_mode()
    s.set_real([0], [1.5])
    assert s.do_step(0.0, 1e-3) and s.y == 3.0 and s.steps == 1
    s.set_real([0], [1e308])
    assert not s.do_step(1e-3, 1e-3)
    assert s.log_queue[-1].msg == "_Doubler: output y is inf after the step at t = 0.001 s"
    assert (s.y, s.steps, s.time) == (3.0, 1, 1e-3)  # as it was
    s.set_real([0], [2.0])
    assert s.do_step(1e-3, 1e-3) and s.y == 4.0


def test_a_non_finite_initial_output_refuses_initialization():
    s = _Doubler(instance_name="d", resources=None)
    s.y = math.nan
    s.exit_initialization_mode()
    assert s.refused == "_Doubler refuses to initialize: output y is nan" and not s.initialized
    assert not s.do_step(0.0, 1e-3)


# --------------------------------------------------------------------------- in process: nothing raises


@pytest.fixture
def slaves(tmp_path, default_design):
    from control_design.design import design_to_dict

    (tmp_path / DESIGN_FILE).write_text(json.dumps(design_to_dict(default_design)))
    (tmp_path / GAIN_FILE).write_text(json.dumps({"K": LINEAR_K}))
    return [ArmPlant(instance_name="p", resources=None), TSPDCController(instance_name="c", resources=str(tmp_path)),
            LinearController(instance_name="l", resources=str(tmp_path))]


def _misuse(s):
    """Every entry point pythonfmu calls, with what no host should pass."""
    real = next(vr for vr, v in s.vars.items() if type(v).__name__ == "Real")
    junk_vrs = ([99999], [-1], [None], ["a"], [[1]], [real, 99999], [1.5])
    for vrs in junk_vrs:
        for get in (s.get_real, s.get_integer, s.get_boolean, s.get_string):
            yield get, (vrs,)
        for put, v in ((s.set_real, 1.0), (s.set_integer, 1), (s.set_boolean, True), (s.set_string, "x")):
            yield put, (vrs, [v] * len(vrs))
    yield s.get_real, (None,)
    yield s.set_real, ([real], [])
    yield s.set_real, ([real, real], ["text", "text"])  # (the fast path of the inputs trusts pythonfmu's floats)
    yield s.set_real, ([real], None)
    for args in ((None, 1e-3), (0.0, None), ("0", 1e-3), (math.nan, 1e-3), (0.0, math.nan), (0.0, -1.0)):
        yield s.do_step, args
    yield s.setup_experiment, (math.inf, None, None)
    yield s.terminate, ()  # before initialization
    for state in (None, [], {}, {"fmu": "other"}, {"invalid_state": "why"}, "text"):
        yield s._set_fmu_state, (state,)


def test_no_entry_point_raises(slaves):
    for s in slaves:
        for fn, args in _misuse(s):
            n = len(s.log_queue)
            fn(*args)  # must not raise
            assert [m.status.name for m in s.log_queue[n:]] == ["error"], (type(s).__name__, fn.__name__, args)
        assert type(s)._fmu_state_from_bytes(b"\xff\xfe")["invalid_state"]
        assert type(s)._fmu_state_from_bytes(b"[1, 2]")["invalid_state"]
        assert type(s)._fmu_state_to_bytes(s._get_fmu_state())  # and a sound state still serializes
        s.exit_initialization_mode()
        assert s.initialized and s.do_step(0.0, 1e-3)  # the misuse left it usable
        for args in ((None, 1e-3), (1e-3, None), ("0", 1e-3), (1e-3, "h")):  # in step mode
            n = len(s.log_queue)
            assert s.do_step(*args) is False
            assert [m.status.name for m in s.log_queue[n:]] == ["error"], args
        assert s.do_step(1e-3, 1e-3)
        n = len(s.log_queue)
        s.exit_initialization_mode()  # a second time
        s.enter_initialization_mode()
        assert [m.msg for m in s.log_queue[n:]] == [
            f"{s.modelName}: fmi2ExitInitializationMode is not allowed when the instance is step mode",
            f"{s.modelName}: fmi2EnterInitializationMode is not allowed when the instance is step mode"]
