"""The binary rows of ``cosim check`` in the native probe (native/check/probe.c), on tiny C FMUs.

One C source (tests/data/tiny_fmu.c) is compiled once per defect (a -D macro) in a session
fixture; the modelDescription.xml is written here. Results are held to independent tools where
there is one: fmpy's own simulation of the same FMU for the short run, ``nm -D`` and ``ldd`` for
the undefined symbol, Euler's formula for the values a broken state restore gives.
"""

from __future__ import annotations

import shutil
import subprocess
import time
import zipfile
from argparse import Namespace
from pathlib import Path

import fmpy
import numpy as np
import pytest

from cosim.check import probe
from cosim.check.battery import CHECKS, FAIL, PASS, SKIP, WARN, cmd_check, run_checks

CHECK_NAMES = [name for name, _, _ in CHECKS]
SOURCE = Path(__file__).parent / "data" / "tiny_fmu.c"
STEP, STOP = 0.01, 2.0

MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{5d1e2c1a-tiny-{name}}}" description="tiny test FMU"
    generationTool="tests/test_check_native.py" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"
      canGetAndSetFMUstate="{get}" canSerializeFMUstate="{ser}"/>
  {units}
  <DefaultExperiment startTime="0" stopTime="{stop}" stepSize="{step}"/>
  <ModelVariables>
    <ScalarVariable name="y" valueReference="0" causality="output" variability="continuous" initial="calculated"
        description="the output, x"><Real{u}/></ScalarVariable>
    <ScalarVariable name="u" valueReference="1" causality="input" variability="continuous"
        description="the input"><Real start="0"{u}/></ScalarVariable>
    <ScalarVariable name="x" valueReference="2" causality="local" variability="continuous" initial="exact"
        description="the state, x' = 1 + u - x"><Real start="0"{u}/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs><InitialUnknowns><Unknown index="1"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""

#: variant -> (-D macros, link with -lm); the FMUs below reuse these binaries with other descriptions.
BINARIES = {
    "tiny": ((), False),
    "tiny_libm": (("USE_LIBM",), True),
    "tiny_nolibm": (("USE_LIBM",), False),
    "tiny_nullenv": (("NULL_ENV_LOGGER",), False),
    "tiny_crashdeser": (("CRASH_IN_DESERIALIZE",), False),
    "tiny_crashreset": (("CRASH_IN_RESET",), False),
    "tiny_hangreset": (("HANG_IN_RESET",), False),
    "tiny_badstate": (("BROKEN_SET_STATE",), False),
    "tiny_norefuse": (("NO_REFUSE",), False),
    "tiny_hangwrong": (("HANG_WRONG_STATE",), False),
    "tiny_leak": (("LEAK_IN_FREE",), False),
}


def statuses(results) -> dict[str, str]:
    return {r.name: r.status for r in results}


def row(results, name):
    return next(r for r in results if r.name == name)


def all_pass(**others: str) -> dict[str, str]:
    return {**{n: PASS for n in CHECK_NAMES}, **others}


def write_fmu(path: Path, so: Path, name: str, units: bool = True, get: bool = True, ser: bool = True,
              extra: dict[str, bytes] | None = None) -> Path:
    """An FMU of the binary ``so`` (built for model identifier ``name``) with a written modelDescription."""
    u = ' unit="m"' if units else ""
    unit_defs = '<UnitDefinitions><Unit name="m"><BaseUnit m="1"/></Unit></UnitDefinitions>' if units else ""
    xml = MD.format(name=name, get=str(get).lower(), ser=str(ser).lower(), units=unit_defs, u=u, stop=STOP,
                    step=STEP)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", xml)
        z.write(so, f"binaries/{fmpy.platform}/{name}{fmpy.sharedLibraryExtension}")
        for member, data in (extra or {}).items():
            z.writestr(member, data)
    return path


@pytest.fixture(scope="session")
def tiny(tmp_path_factory) -> dict[str, Path]:
    """The tiny FMUs, each binary compiled once: variant name -> .fmu (and ``<name>.so`` beside it)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None or not fmpy.platform.startswith("linux"):
        pytest.skip("needs a C compiler and linux (dlopen, nm, ldd)")
    out = tmp_path_factory.mktemp("tiny_fmus")
    include = Path(fmpy.__file__).parent / "c-code"
    fmus = {}
    for name, (macros, libm) in BINARIES.items():
        so = out / f"{name}.so"
        subprocess.run([cc, "-shared", "-fPIC", "-O1", "-I", str(include), *[f"-D{m}" for m in macros],
                        str(SOURCE), "-o", str(so), *(["-lm"] if libm else [])], check=True)
        fmus[name] = write_fmu(out / f"{name}.fmu", so, name)
    so = out / "tiny.so"
    fmus["nounits"] = write_fmu(out / "nounits.fmu", so, "tiny", units=False)
    fmus["nostate"] = write_fmu(out / "nostate.fmu", so, "tiny", get=False, ser=False)
    fmus["noser"] = write_fmu(out / "noser.fmu", so, "tiny", ser=False)
    return fmus


def fmpy_run(fmu: Path, **kwargs) -> np.ndarray:
    """fmpy's own simulation of the FMU over its DefaultExperiment: the independent master."""
    return fmpy.simulate_fmu(str(fmu), fmi_type="CoSimulation", output_interval=STEP, stop_time=STOP,
                             output=["y"], **kwargs)


def csv_text(names, columns) -> str:
    rows = [",".join(names)] + [",".join(repr(float(v)) for v in r) for r in zip(*columns)]
    return "\n".join(rows) + "\n"


# --------------------------------------------------------------------------- a sound FMU


def test_tiny_fmu_passes_every_row_in_one_probe(tiny, capsys):
    results = run_checks(tiny["tiny"])
    assert statuses(results) == all_pass(), results
    assert "dlopen(RTLD_NOW|RTLD_LOCAL)" in row(results, "load").detail
    assert "4 instances" in row(results, "instantiate").detail
    assert row(results, "state").detail.startswith("get/set and serialize/deserialize (28 bytes)")
    # DefaultExperiment 0 .. 2 s in steps of 0.01 s: the whole experiment, no cap.
    assert row(results, "short run").detail.startswith("200 steps of 0.01 s to t = 2 s")
    assert "both refused with fmi2Error" in row(results, "wrong state").detail
    assert "each with the componentEnvironment" in row(results, "logger").detail
    assert cmd_check(Namespace(fmus=[str(tiny["tiny"])], strict=True)) == 0
    assert "OK: 15 passed" in capsys.readouterr().out


def test_probe_short_run_equals_fmpy_simulation(tiny, tmp_path):
    """The probe's short run, read from its result file, against fmpy stepping the same FMU."""
    folder = tmp_path / "x"
    with zipfile.ZipFile(tiny["tiny"]) as z:
        z.extractall(folder)
    plan = probe.Plan(library=folder / "binaries" / fmpy.platform / "tiny.so", resource_uri=folder.as_uri(),
                      guid="{5d1e2c1a-tiny-tiny}", start=0.0, step=STEP, n_steps=round(STOP / STEP), can_get=True,
                      can_serialize=True, result=tmp_path / "r.f64", outs=[(0, "y")], recs=[(0, "y"), (2, "x")])
    run = probe.run(plan, ["load", "short run"], tmp_path / "plan.txt", timeout_s=60)
    assert run.runs == 1 and run.crashed == {}
    assert [run.rows[n]["status"] for n in ("load", "short run")] == [PASS, PASS]
    ours = np.fromfile(tmp_path / "r.f64").reshape(-1, 3)
    ref = fmpy_run(tiny["tiny"])
    assert np.array_equal(ours[:, 0], ref["time"])
    # fmpy takes each step as the difference of two communication points, which differs from h in the
    # last bit now and then: the same run up to that rounding.
    assert np.max(np.abs(ours[:, 1] - ref["y"])) <= 1e-15
    assert np.array_equal(ours[:, 1], ours[:, 2])  # y = x


# --------------------------------------------------------------------------- libm


def test_undeclared_libm_fails_to_load_naming_the_symbol(tiny):
    results = run_checks(tiny["tiny_nolibm"])
    assert statuses(results) == {**{n: PASS for n in CHECK_NAMES[:6]}, "load": FAIL,
                                 **{n: SKIP for n in CHECK_NAMES[7:]}}
    load = row(results, "load")
    assert load.detail == (f"dlopen(RTLD_NOW) failed: binaries/{fmpy.platform}/tiny_nolibm.so: undefined symbol: "
                           "acos")
    assert load.rule.startswith("FMI 2.0 §2.1, §2.3")
    # Independently: nm lists acos as undefined, ldd finds no libm among the needed libraries.
    so = tiny["tiny_nolibm"].with_suffix(".so")
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(so)], capture_output=True, text=True).stdout
    assert any(line.split()[-1].startswith("acos") for line in undefined.splitlines())
    assert "libm." not in subprocess.run(["ldd", str(so)], capture_output=True, text=True).stdout
    # The probe itself has no libm that could hide it.
    assert "libm." not in subprocess.run(["ldd", str(probe.executable())], capture_output=True, text=True).stdout


def test_the_same_fmu_linked_with_libm_passes(tiny):
    assert statuses(run_checks(tiny["tiny_libm"])) == all_pass()
    assert "libm." in subprocess.run(["ldd", str(tiny["tiny_libm"].with_suffix(".so"))], capture_output=True,
                                     text=True).stdout


# --------------------------------------------------------------------------- logger, crashes, state


def test_logger_without_component_environment_fails(tiny):
    results = run_checks(tiny["tiny_nullenv"])
    assert statuses(results) == all_pass(logger=FAIL)
    logger = row(results, "logger")
    # Every message of the FMU (one per instantiation with loggingOn, one per refused call) is wrong.
    assert logger.detail.startswith("9 of 9 logger calls passed componentEnvironment (nil) instead of 0x")
    assert "in fmi2Instantiate(" in logger.detail and "expected the componentEnvironment given" in logger.detail
    assert logger.rule.startswith("FMI 2.0 §2.1.5")


def test_crash_in_deserialize_names_the_call_and_the_rest_still_runs(tiny):
    results = run_checks(tiny["tiny_crashdeser"])
    assert statuses(results) == all_pass(state=FAIL)
    state = row(results, "state")
    assert state.detail == "crashed in fmi2DeSerializeFMUstate(size=28) with SIGSEGV: expected it to return a status"
    assert state.rule.startswith("FMI 2.0 §2.1.3")


def test_crash_in_reset(tiny):
    results = run_checks(tiny["tiny_crashreset"])
    assert statuses(results) == all_pass(reset=FAIL)
    assert row(results, "reset").detail.startswith("crashed in fmi2Reset() with SIGSEGV")


def test_a_hang_is_a_fail_naming_the_call(tiny):
    results = run_checks(tiny["tiny_hangreset"], timeout_s=1.0)
    assert statuses(results) == all_pass(reset=FAIL)
    assert row(results, "reset").detail == "hung in fmi2Reset(): no answer within 1 s: expected it to return a status"


def test_a_hang_in_a_wrong_state_call_costs_at_most_the_rows_limit(tiny):
    t0 = time.perf_counter()
    results = run_checks(tiny["tiny_hangwrong"])  # the default limit of a row: 60 s, 5 s for this one
    took = time.perf_counter() - t0
    assert statuses(results) == all_pass(**{"wrong state": WARN})
    assert row(results, "wrong state").detail.startswith(
        "hung in fmi2DoStep(currentCommunicationPoint=0.0, communicationStepSize=0.01): no answer within 5 s")
    assert 5.0 <= took < 30.0


def test_a_block_not_given_back_by_free_instance_is_a_memory_fail(tiny):
    sound, leaky = run_checks(tiny["tiny"]), run_checks(tiny["tiny_leak"])
    # Each instance takes one block from allocateMemory: the sound FMU gives every one back, the
    # leaky one none, so the leaked count is the number of instances the probe made (≥ 4: the
    # instantiate row alone makes four).
    detail = row(sound, "memory").detail
    assert detail.endswith(" blocks from allocateMemory, all freed by fmi2FreeInstance")
    n = int(detail.split()[0])
    assert n >= 4
    assert statuses(leaky) == all_pass(memory=FAIL)
    assert row(leaky, "memory").detail.startswith(
        f"{n} blocks from allocateMemory not given back to freeMemory (first: 1 after fmi2FreeInstance of the "
        "instantiate row's instance)")
    assert "fmi2FreeInstance" in row(leaky, "memory").rule


def test_without_a_c_compiler_the_binary_rows_say_why(tiny, monkeypatch):
    def no_compiler():
        raise probe.ProbeError("no C compiler (cc, gcc, clang or $CC) to build the native probe")

    monkeypatch.setattr(probe, "executable", no_compiler)
    results = run_checks(tiny["tiny"])
    assert statuses(results) == {**{n: PASS for n in CHECK_NAMES[:6]}, "load": FAIL,
                                 **{n: SKIP for n in CHECK_NAMES[7:]}}
    assert row(results, "load").detail == "ProbeError: no C compiler (cc, gcc, clang or $CC) to build the native probe"


def test_broken_state_restore_fails_with_the_values(tiny):
    results = run_checks(tiny["tiny_badstate"])
    assert statuses(results) == all_pass(state=FAIL)
    # Saved after 2 Euler steps of x' = 1 - x; the first value after it: x3 = 1 - (1 - h)^3; restored
    # as x + 1 the FMU gives x2 + 1 + h (1 - x2 - 1).
    x2 = 1 - (1 - STEP) ** 2
    expected, got = 1 - (1 - STEP) ** 3, (x2 + 1) + STEP * (1 - (x2 + 1))
    detail = row(results, "state").detail
    assert detail.startswith("after fmi2SetFMUstate, y at t = 0.03: expected ")
    text_expected, text_got = detail.split("expected ")[1].split(" (")[0].split(", got ")
    assert float(text_expected) == pytest.approx(expected, rel=1e-12)
    assert float(text_got) == pytest.approx(got, rel=1e-12)


def test_state_rows_follow_the_capability_flags(tiny):
    results = run_checks(tiny["nostate"])
    assert statuses(results) == all_pass(state=SKIP)
    assert row(results, "state").detail == 'canGetAndSetFMUstate is not "true"'
    noser = row(run_checks(tiny["noser"]), "state")
    assert noser.status == PASS and 'canSerializeFMUstate is not "true": serialization not tried' in noser.detail


def test_a_call_in_the_wrong_state_accepted_is_a_warning(tiny, capsys):
    results = run_checks(tiny["tiny_norefuse"])
    assert statuses(results) == all_pass(**{"wrong state": WARN})
    wrong = row(results, "wrong state")
    assert wrong.detail.startswith("fmi2DoStep(currentCommunicationPoint=0.0, communicationStepSize=0.01) before "
                                   "initialization (instantiated state) returned fmi2OK: expected fmi2Error")
    assert wrong.rule.startswith("FMI 2.0 §4.2.4")
    assert cmd_check(Namespace(fmus=[str(tiny["tiny_norefuse"])])) == 0
    capsys.readouterr()


# --------------------------------------------------------------------------- units


def test_no_units_warns_and_fails_under_strict(tiny, capsys):
    results = run_checks(tiny["nounits"])
    assert statuses(results) == all_pass(units=WARN)
    assert row(results, "units").detail == "no unit on 3 Real variables: y, u, x"
    assert cmd_check(Namespace(fmus=[str(tiny["nounits"])])) == 0
    assert cmd_check(Namespace(fmus=[str(tiny["nounits"])], strict=True)) == 1
    assert "units            | FAIL   | no unit on 3 Real variables" in capsys.readouterr().out


# --------------------------------------------------------------------------- the reference result


def test_reference_in_the_archive_checked_by_the_cross_check_rules(tiny, tmp_path):
    ref = fmpy_run(tiny["tiny"])
    so = tiny["tiny"].with_suffix(".so")
    good = write_fmu(tmp_path / "good.fmu", so, "tiny",
                     extra={"documentation/tiny_ref.csv": csv_text(["time", "y"], [ref["time"], ref["y"]])})
    results = run_checks(good)
    assert statuses(results) == all_pass()
    assert "within the band of documentation/tiny_ref.csv" in row(results, "short run").detail
    # The reference off by 50 % from t = 1 s on: far outside fmpy's band (10 % of the signal's range).
    y_wrong = np.where(ref["time"] >= 1.0, 1.5 * ref["y"], ref["y"])
    bad = write_fmu(tmp_path / "bad.fmu", so, "tiny",
                    extra={"documentation/tiny_ref.csv": csv_text(["time", "y"], [ref["time"], y_wrong])})
    short = row(run_checks(bad), "short run")
    assert short.status == FAIL
    assert short.detail.startswith("y outside the band of documentation/tiny_ref.csv at ")
    assert "first at t = 1.1" in short.detail or "first at t = 1.0" in short.detail
    assert short.rule.startswith("FMI cross-check rules")


def test_reference_beside_the_fmu_with_its_inputs(tiny, tmp_path):
    """The cross-check layout: <Model>_ref.csv and <Model>_in.csv next to <Model>.fmu; u = 1 is applied."""
    folder = tmp_path / "tiny"
    folder.mkdir()
    fmu = shutil.copy(tiny["tiny"], folder / "tiny.fmu")
    t_in = np.linspace(0.0, STOP, 3)
    inputs = np.array([(t, 1.0) for t in t_in], dtype=[("time", float), ("u", float)])
    ref = fmpy_run(tiny["tiny"], input=inputs)
    assert ref["y"][-1] > 1.5  # x -> 2 with u = 1; without it x -> 1
    (folder / "tiny_ref.csv").write_text(csv_text(["time", "y"], [ref["time"], ref["y"]]))
    (folder / "tiny_in.csv").write_text(csv_text(["time", "u"], [t_in, np.ones(3)]))
    short = row(run_checks(fmu), "short run")
    assert short.status == PASS and "within the band of tiny_ref.csv" in short.detail, short
    (folder / "tiny_in.csv").unlink()  # the same reference without the inputs: out of the band
    assert row(run_checks(fmu), "short run").status == FAIL


def test_the_cli_without_a_c_compiler_is_one_error_line(tiny, monkeypatch, capsys):
    from cosim.cli.main import main

    def no_compiler():
        raise probe.ProbeError("no C compiler (cc, gcc, clang or $CC) to build the native probe")

    monkeypatch.setattr(probe, "executable", no_compiler)
    assert main(["check", str(tiny["tiny"])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: cosim check loads FMUs in a native probe")
    assert "install gcc" in err[0]
