"""Tests of ``python -m cosim check``: the FMU compliance battery in cosim/check.py.

The FMUs are built here with pythonfmu (once per module) or written as bare zips,
so the tests do not depend on the project's own FMUs.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import tempfile
import textwrap
import zipfile
from argparse import Namespace
from collections.abc import Callable
from pathlib import Path
from xml.etree import ElementTree

import fmpy
import pytest

from cosim.check.battery import (
    CHECKS,
    FAIL,
    INFO,
    PASS,
    SKIP,
    WARN,
    CheckResult,
    cmd_check,
    format_table,
    run_checks,
)

ROOT = Path(__file__).resolve().parents[1]
CHECK_NAMES = [name for name, _, _ in CHECKS]
#: The rows of a sound pythonfmu FMU that are not PASS: it needs the host's libpython (a note on the
#: binary and load rows), and pythonfmu does not refuse fmi2DoStep before initialization (a WARN).
PYTHONFMU = {"binary": INFO, "load": INFO, "wrong state": WARN}

# Module names are unique to this file: pythonfmu imports the slave script by name
# into the host interpreter, so a clash with another test's slave would mix them up.
PROBE_SLAVE = '''
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class ChkProbe(Fmi2Slave):
    """x' = gain * u, integrated with explicit Euler: its whole state is in registered variables."""

    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 1.0
        self.gain = 2.0
        self.x = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("gain", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.x += self.gain * self.u * step_size
        return True
'''

# Keeps a counter outside the registered variables, which pythonfmu's state
# handling does not save: the state round trip must catch that.
LEAKY_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class ChkLeaky(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._hidden_steps = 0
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self._hidden_steps += 1
        self.y = float(self._hidden_steps)
        return True
'''

# Get/set is right, but deserialization loses the value: only the serialized round trip sees it.
BAD_SERIALIZE_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class ChkBadSer(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y += 1.0
        return True

    @staticmethod
    def _fmu_state_from_bytes(state):
        return {"y": -1.0}
'''

CRASH_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class ChkCrash(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        raise RuntimeError("chk probe exploded")
'''

SEGFAULT_SLAVE = '''
import ctypes

from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class ChkSegv(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        ctypes.string_at(0)  # a real crash of the process, not a Python exception
        return True
'''

MD_FMI1 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="1.0" modelName="m" modelIdentifier="m" guid="{0}"
    numberOfContinuousStates="0" numberOfEventIndicators="0">
  <ModelVariables/>
</fmiModelDescription>
"""

MD_FMI3 = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="m" instantiationToken="{0}">
  <CoSimulation modelIdentifier="m"/>
  <ModelVariables/>
  <ModelStructure/>
</fmiModelDescription>
"""

MD_CS_MINIMAL = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{0}">
  <CoSimulation modelIdentifier="m"/>
  <UnitDefinitions><Unit name="s"><BaseUnit s="1"/></Unit></UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="p" valueReference="0" causality="parameter" variability="fixed">
      <Real start="1" unit="s"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>
"""

MD_ME_ONLY = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{0}">
  <ModelExchange modelIdentifier="m"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="local"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>
"""


# --------------------------------------------------------------------------- helpers


def statuses(results: list[CheckResult]) -> dict[str, str]:
    """Check name -> status."""
    return {r.name: r.status for r in results}


def detail(results: list[CheckResult], name: str) -> str:
    """The detail of one named check."""
    return next(r.detail for r in results if r.name == name)


def write_zip(path: Path, members: dict[str, bytes | str]) -> Path:
    """A zip with the given member names and contents, names stored exactly as given."""
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in members.items():
            zf.writestr(zipfile.ZipInfo(name), data)
    return path


def rewrite_fmu(src: Path, dest: Path, edit_xml: Callable[[ElementTree.Element], None] | None = None,
                keep: Callable[[str], bool] = lambda name: True) -> Path:
    """Copy an FMU, editing its modelDescription.xml in place and dropping members ``keep`` rejects."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for info in zin.infolist():
            if info.filename == "modelDescription.xml" or not keep(info.filename):
                continue
            zout.writestr(info, zin.read(info))
        root = ElementTree.fromstring(zin.read("modelDescription.xml"))
        if edit_xml is not None:
            edit_xml(root)
        xml = ElementTree.tostring(root, encoding="UTF-8", xml_declaration=True)
        zout.writestr("modelDescription.xml", xml)
    return dest


def complete_model_description(root: ElementTree.Element) -> None:
    """Add what pythonfmu leaves out: units on every Real, descriptions and the InitialUnknowns.

    UnitDefinitions go right after CoSimulation, the FMI 2.0 schema's order being
    CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, DefaultExperiment, ...
    """
    units = ElementTree.Element("UnitDefinitions")
    ElementTree.SubElement(ElementTree.SubElement(units, "Unit", name="m"), "BaseUnit", m="1")
    cs_index = list(root).index(root.find("CoSimulation"))
    root.insert(cs_index + 1, units)
    for real in root.iter("Real"):
        real.set("unit", "m")
    for sv in root.iter("ScalarVariable"):
        sv.set("description", f"the probe's {sv.get('name')}")
    # fmpy wants every output whose initial is not "exact" (pythonfmu writes none,
    # so "calculated") among the InitialUnknowns.
    structure = root.find("ModelStructure")
    initial = ElementTree.SubElement(structure, "InitialUnknowns")
    for index, sv in enumerate(root.find("ModelVariables"), start=1):
        if sv.get("causality") == "output" and sv.get("initial", "calculated") != "exact":
            ElementTree.SubElement(initial, "Unknown", index=str(index))


def build(script_dir: Path, module: str, source: str, **options: bool) -> Path:
    """Build a pythonfmu FMU from ``source`` saved as ``<module>.py``."""
    from pythonfmu.builder import FmuBuilder

    script = script_dir / f"{module}.py"
    script.write_text(textwrap.dedent(source))
    return Path(FmuBuilder.build_FMU(script, dest=script_dir, **options))


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """The pythonfmu FMUs, built once: plain and completed probe, and slaves broken in one way each."""
    d = tmp_path_factory.mktemp("check_fmus")
    state = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
    plain = build(d, "chk_probe_slave", PROBE_SLAVE, **state)
    return {
        "plain": plain,
        "good": rewrite_fmu(plain, d / "good.fmu", complete_model_description),
        "leaky": build(d, "chk_leaky_slave", LEAKY_SLAVE, **state),
        "bad_serialize": build(d, "chk_badser_slave", BAD_SERIALIZE_SLAVE, **state),
        "crash": build(d, "chk_crash_slave", CRASH_SLAVE),
        "segfault": build(d, "chk_segv_slave", SEGFAULT_SLAVE),
    }


@pytest.fixture(scope="module")
def good_results(built) -> list[CheckResult]:
    return run_checks(built["good"])


# --------------------------------------------------------------------------- complete FMU


def test_complete_fmu_passes_every_check(good_results):
    assert [r.name for r in good_results] == CHECK_NAMES
    # A pythonfmu FMU needs the host's libpython: a note on the binary row, nothing wrong.
    assert statuses(good_results) == {**{n: PASS for n in CHECK_NAMES}, **PYTHONFMU}, \
        format_table("good.fmu", good_results)
    binary = next(r for r in good_results if r.name == "binary")
    assert 'needsExecutionTool="true"' in binary.detail and "libpython" in binary.detail
    assert binary.rule.startswith("FMI 2.0 §")
    assert all(r.rule == "" for r in good_results if r.status == PASS)
    assert "returned fmi2OK: expected fmi2Error" in detail(good_results, "wrong state")
    assert all(r.time_s > 0 for r in good_results)


def test_complete_fmu_details_say_what_was_checked(good_results):
    assert detail(good_results, "binary").startswith(f"binaries/{fmpy.platform}/ChkProbe{fmpy.sharedLibraryExtension};")
    assert "serialize" in detail(good_results, "state")
    assert "units m" in detail(good_results, "units")
    # The whole DefaultExperiment: stopTime 1 s, stepSize 0.01 s.
    assert detail(good_results, "short run").startswith("100 steps of 0.01 s to t = 1 s")


def test_check_results_are_frozen(good_results):
    with pytest.raises(AttributeError):
        good_results[0].status = FAIL  # type: ignore[misc]


def test_cmd_check_returns_0_and_prints_table(built, capsys):
    assert cmd_check(Namespace(fmus=[str(built["good"])], quiet=False)) == 0
    out = capsys.readouterr().out
    for name in CHECK_NAMES:
        assert f"{name} " in out
    assert "FAIL" not in out
    assert "OK: 12 passed, 2 info, 1 warning, 0 failed, 0 skipped" in out


# --------------------------------------------------------------------------- FMUs that fail a check


def strip_units(root: ElementTree.Element) -> None:
    """The complete probe's description without a unit anywhere (units are optional in FMI 2.0)."""
    complete_model_description(root)
    root.remove(root.find("UnitDefinitions"))
    for real in root.iter("Real"):
        del real.attrib["unit"]


@pytest.fixture(scope="module")
def no_units(built, tmp_path_factory) -> Path:
    return rewrite_fmu(built["plain"], tmp_path_factory.mktemp("no_units") / "nounits.fmu", strip_units)


def test_an_fmu_without_units_warns_and_passes(no_units, capsys):
    results = run_checks(no_units)
    assert statuses(results) == {**{n: PASS for n in CHECK_NAMES}, **PYTHONFMU, "units": WARN}
    units = next(r for r in results if r.name == "units")
    assert units.detail == "no unit on 3 Real variables: u, gain, x"
    assert units.rule.startswith("project policy")
    assert cmd_check(Namespace(fmus=[str(no_units)], quiet=False)) == 0
    assert "units            | WARN   | no unit on 3 Real variables" in capsys.readouterr().out


def test_an_fmu_without_units_fails_under_strict(no_units, capsys):
    results = run_checks(no_units, strict=True)
    assert statuses(results) == {**{n: PASS for n in CHECK_NAMES}, **PYTHONFMU, "units": FAIL}
    assert cmd_check(Namespace(fmus=[str(no_units)], quiet=True, strict=True)) == 1
    out = capsys.readouterr().out
    assert "units            | FAIL   | no unit on 3 Real variables: u, gain, x" in out
    assert "rule: project policy: a unit on every Real" in out


def test_plain_pythonfmu_fmu_warns_on_the_project_policies(built):
    results = run_checks(built["plain"])
    s = statuses(results)
    assert s["units"] == WARN
    assert "no unit on 3 Real variables: u, gain, x" in detail(results, "units")
    # pythonfmu's ModelStructure lacks InitialUnknowns (fmpy's message is passed on), and descriptions.
    assert s["schema"] == WARN and "InitialUnknowns" in detail(results, "schema")
    assert s["metadata"] == WARN and "no description on 3 variables" in detail(results, "metadata")
    # Warnings block nothing: the short run is made.
    assert s["short run"] == PASS
    strict = statuses(run_checks(built["plain"], strict=True))
    assert [strict[n] for n in ("schema", "units", "metadata")] == [FAIL] * 3
    # A FAIL in schema does not stop the short run: the binary loads, so it is run.
    assert strict["short run"] == PASS


def test_every_fail_names_its_rule(built):
    for key in ("plain", "crash", "segfault", "leaky"):
        for r in run_checks(built[key], strict=True):
            if r.status == FAIL:
                assert r.rule.startswith(("FMI 2.0 §", "project policy")), (key, r)


def test_undefined_unit_fails(built, tmp_path):
    def undefined_unit(root):
        complete_model_description(root)
        next(root.iter("Real")).set("unit", "furlong")

    results = run_checks(rewrite_fmu(built["plain"], tmp_path / "u.fmu", undefined_unit))
    assert statuses(results)["units"] == FAIL
    assert "'furlong' (u)" in detail(results, "units")
    # A breach of the standard, not of a policy: FAIL without --strict too, and named so.
    assert next(r for r in results if r.name == "units").rule.startswith("FMI 2.0 §2.2.2")


def test_state_round_trip_catches_state_outside_the_variables(built):
    results = run_checks(built["leaky"])
    s = statuses(results)
    assert s["lifecycle"] == PASS
    assert s["state"] == FAIL
    # Saved after 2 steps (y = 2), the continuing run's next y is 3; the restored FMU's hidden count is at 7.
    assert detail(results, "state") == "after fmi2SetFMUstate, y at t = 0.3: expected 3.0, got 8.0 (the " \
                                       "continuing run's value)"


def test_serialized_round_trip_is_checked_too(built):
    results = run_checks(built["bad_serialize"])
    assert statuses(results)["lifecycle"] == PASS
    # Get/set passes; the deserialized state has y = -1, so the first step gives 0 instead of 3.
    assert detail(results, "state") == "after fmi2DeSerializeFMUstate and fmi2SetFMUstate, y at t = 0.3: " \
                                       "expected 3.0, got 0.0 (the continuing run's value)"


def test_state_check_skipped_without_capability(built, tmp_path):
    def no_state(root):
        root.find("CoSimulation").set("canGetAndSetFMUstate", "false")

    results = run_checks(rewrite_fmu(built["good"], tmp_path / "nostate.fmu", no_state))
    s = statuses(results)
    assert s["state"] == SKIP
    assert "canGetAndSetFMUstate" in detail(results, "state")
    assert s["short run"] == PASS


def test_crashing_slave_gives_a_table_not_an_exception(built, capsys):
    results = run_checks(built["crash"])
    s = statuses(results)
    assert s["lifecycle"] == FAIL
    # The failed call, and the slave's own exception as pythonfmu logged it.
    # No DefaultExperiment: 10 s in 100 steps, as the MA checker does.
    assert detail(results, "lifecycle").startswith("fmi2DoStep(currentCommunicationPoint=0.0, "
                                                   "communicationStepSize=0.1) returned fmi2Fatal: expected fmi2OK; "
                                                   "FMU said:")
    assert "chk probe exploded" in detail(results, "lifecycle")
    assert s["state"] == SKIP and s["short run"] == SKIP
    assert cmd_check(Namespace(fmus=[str(built["crash"])], quiet=False)) == 1
    assert "lifecycle        | FAIL" in capsys.readouterr().out


def test_missing_binary_fails_and_skips_what_needs_it(built, tmp_path):
    fmu = rewrite_fmu(built["good"], tmp_path / "nobin.fmu",
                      keep=lambda name: not name.startswith(f"binaries/{fmpy.platform}/"))
    results = run_checks(fmu)
    s = statuses(results)
    assert s["binary"] == FAIL
    assert "binaries for win64" in detail(results, "binary")
    for name in CHECK_NAMES[CHECK_NAMES.index("load"):]:
        assert s[name] == SKIP
        assert detail(results, name) == "needs a passing binary check"
    assert s["schema"] == PASS and s["units"] == PASS


def test_unloadable_binary_fails_lifecycle_and_keeps_cwd(tmp_path):
    path = write_zip(tmp_path / "m.fmu", {
        "modelDescription.xml": MD_CS_MINIMAL.format("{8c4e810f}"),
        f"binaries/{fmpy.platform}/m{fmpy.sharedLibraryExtension}": b"this is not a shared library",
    })
    cwd = os.getcwd()
    results = run_checks(path)
    s = statuses(results)
    assert [s[n] for n in ("zip", "modelDescription", "schema", "units", "binary")] == [PASS] * 5
    assert s["load"] == FAIL
    assert detail(results, "load").startswith(f"dlopen(RTLD_NOW) failed: binaries/{fmpy.platform}/m.so: ")
    assert all(s[n] == SKIP for n in CHECK_NAMES[CHECK_NAMES.index("load") + 1:])
    # fmpy leaves the process in binaries/<platform> when loading fails; the battery must not.
    assert os.getcwd() == cwd


# --------------------------------------------------------------------------- broken archives


def test_missing_file_is_a_fail_row(tmp_path):
    results = run_checks(tmp_path / "absent.fmu")
    zip_row = results[0]
    assert (zip_row.name, zip_row.status, zip_row.detail) == ("zip", FAIL, f"no such file: {tmp_path / 'absent.fmu'}")
    assert zip_row.rule.startswith("FMI 2.0 §2.3")
    assert all(r.status == SKIP for r in results[1:])


def _random_bytes(tmp_path: Path, good: Path) -> Path:
    path = tmp_path / "random.fmu"
    path.write_bytes(random.Random(1).randbytes(4096))
    return path


def _truncated(tmp_path: Path, good: Path) -> Path:
    data = good.read_bytes()
    path = tmp_path / "truncated.fmu"
    path.write_bytes(data[: len(data) // 2])
    return path


def _bad_crc(tmp_path: Path, good: Path) -> Path:
    # Stored (uncompressed) member: changing one payload byte leaves the zip readable but the CRC wrong.
    path = write_zip(tmp_path / "crc.fmu", {"modelDescription.xml": b"A" * 100})
    data = path.read_bytes()
    path.write_bytes(data.replace(b"A" * 10, b"A" * 9 + b"B", 1))
    return path


@pytest.mark.parametrize("make", [_random_bytes, _truncated, _bad_crc], ids=["random", "truncated", "crc"])
def test_corrupt_zip_fails_zip_check(make, built, tmp_path):
    path = make(tmp_path, built["good"])
    results = run_checks(path)
    assert results[0].name == "zip" and results[0].status == FAIL
    assert all(r.status == SKIP for r in results[1:])
    assert cmd_check(Namespace(fmus=[str(path)], quiet=True)) == 1


@pytest.mark.parametrize("name", ["../evil.txt", "sub/../../evil.txt", "/evil.txt", "..\\evil.txt",
                                  "C:/evil.txt"])
def test_unsafe_member_path_fails_before_anything_is_extracted(name, tmp_path, monkeypatch):
    extracted = []
    monkeypatch.setattr(fmpy, "extract", lambda *a, **k: extracted.append(a))
    parents = [tmp_path, tmp_path.parent, Path(tempfile.gettempdir())]
    assert not any((p / "evil.txt").exists() for p in parents)
    path = write_zip(tmp_path / "evil.fmu", {"modelDescription.xml": MD_ME_ONLY.format("g"), name: b"x"})
    results = run_checks(path)
    assert results[0].status == FAIL
    assert "unsafe member path" in results[0].detail and repr(name) in results[0].detail
    assert all(r.status == SKIP for r in results[1:])
    assert extracted == []
    assert not any((p / "evil.txt").exists() for p in parents)


# --------------------------------------------------------------------------- wrong kind of FMU


@pytest.mark.parametrize(("xml", "message"), [
    (MD_FMI1, "FMI version 1.0 is not supported (need 2.0)"),
    (MD_FMI3, "FMI version 3.0 is not supported (need 2.0)"),
    (MD_ME_ONLY, "not a co-simulation FMU (Model Exchange only)"),
    ("<fmiModelDescription fmiVersion='2.0'", "modelDescription.xml does not parse"),
])
def test_model_description_problems(xml, message, tmp_path):
    path = write_zip(tmp_path / "m.fmu", {"modelDescription.xml": xml.format("{8c4e810f-3df3-4a00-8276}")})
    results = run_checks(path)
    s = statuses(results)
    assert s["zip"] == PASS
    assert s["modelDescription"] == FAIL
    assert detail(results, "modelDescription").startswith(message)
    assert all(r.status == SKIP for r in results[2:])


def test_zip_without_model_description(tmp_path):
    results = run_checks(write_zip(tmp_path / "empty.fmu", {"resources/readme.txt": b"hi"}))
    assert statuses(results)["modelDescription"] == FAIL
    assert "no modelDescription.xml" in detail(results, "modelDescription")


# --------------------------------------------------------------------------- output and CLI


def test_format_table_continues_multiline_details_and_filters():
    results = [CheckResult("zip", PASS, "fine"), CheckResult("schema", FAIL, "2 problems:\nfirst\nsecond"),
               CheckResult("units", SKIP, "needs a passing schema check")]
    table = format_table("x.fmu", results)
    lines = table.splitlines()
    assert lines[0] == "== x.fmu"
    assert "schema | FAIL   | 2 problems:" in table
    assert "       |        |   second" in table
    assert lines[-1] == "FAIL: 1 passed, 0 info, 0 warnings, 1 failed, 1 skipped"
    quiet = format_table("x.fmu", results, failures_only=True)
    assert "zip" not in quiet and "units" not in quiet and "schema | FAIL" in quiet


def test_cmd_check_mixed_fmus_returns_1(built, tmp_path, capsys):
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    assert cmd_check(Namespace(fmus=[str(built["good"]), str(bad)], quiet=False)) == 1
    out = capsys.readouterr().out
    assert out.count("== ") == 2
    assert "OK: 12 passed, 2 info" in out and "FAIL: 0 passed, 0 info, 0 warnings, 1 failed, 14 skipped" in out


def _cosim(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=300)


def test_cli_bad_fmu_exits_nonzero_with_table_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"PK\x03\x04 truncated")
    proc = _cosim("check", str(bad))
    assert proc.returncode == 1, proc.stderr
    assert "zip              | FAIL" in proc.stdout
    assert "modelDescription | SKIP" in proc.stdout
    assert "Traceback" not in proc.stderr


def test_cli_quiet_lists_only_failures(tmp_path):
    proc = _cosim("check", "--quiet", str(tmp_path / "absent.fmu"))
    assert proc.returncode == 1
    assert "zip" in proc.stdout and "SKIP" not in proc.stdout.replace("skipped", "")
    assert "Traceback" not in proc.stderr


def test_cli_without_fmu_is_a_usage_error():
    proc = _cosim("check")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_an_fmu_that_crashes_the_process_is_a_fail_row(built):
    results = run_checks(built["segfault"])
    assert [r.name for r in results] == CHECK_NAMES
    lifecycle = next(r for r in results if r.name == "lifecycle")
    # The probe announced the call before making it: the row names it and the signal.
    assert lifecycle.status == FAIL
    assert lifecycle.detail == ("crashed in fmi2DoStep(currentCommunicationPoint=0.0, communicationStepSize=0.1) "
                                "with SIGSEGV: expected it to return a status")
    assert lifecycle.rule.startswith("FMI 2.0 §2.1.3")
    # Every row after it that needs an instance is skipped; logger and memory report the tallies so far.
    after = results[CHECK_NAMES.index("lifecycle") + 1:]
    assert all(r.status == SKIP for r in after if r.name not in ("logger", "memory"))
    assert all(r.status == PASS for r in after if r.name in ("logger", "memory"))


# --------------------------------------------------------------------------- output for machines, --jobs


def test_json_records_are_the_rows_of_the_table(built, no_units, tmp_path, capsys):
    fmus = [str(built["good"]), str(no_units), str(built["crash"]), str(tmp_path / "absent.fmu")]
    junit = tmp_path / "out" / "check.xml"
    junit.parent.mkdir()
    assert cmd_check(Namespace(fmus=fmus, format="json", junit=str(junit), jobs=2)) == 1
    records = json.loads(capsys.readouterr().out)
    assert len(records) == len(fmus) * len(CHECK_NAMES)
    # An independent run of each FMU (in this order, one at a time) gives the same rows.
    expected = [(f, r.name, r.status, r.rule, r.detail) for f in fmus for r in run_checks(f)]
    assert [(d["fmu"], d["check"], d["status"], d["rule"], d["detail"]) for d in records] == expected
    assert {d["status"] for d in records} == {PASS, INFO, WARN, FAIL, SKIP}
    assert all(isinstance(d["time_s"], float) and d["time_s"] >= 0 for d in records)

    # JUnit XML: one suite per FMU in the order given, one testcase per row.
    root = ElementTree.parse(junit).getroot()
    assert root.tag == "testsuites" and not list(tmp_path.glob("out/*.tmp*"))
    suites = root.findall("testsuite")
    assert [s.get("name") for s in suites] == fmus
    cases = [c for s in suites for c in s.findall("testcase")]
    assert [(c.get("classname"), c.get("name")) for c in cases] == [(Path(d["fmu"]).name, d["check"]) for d in records]
    for case, d in zip(cases, records, strict=True):
        failure, skipped, out = case.find("failure"), case.find("skipped"), case.find("system-out")
        assert (failure is not None) == (d["status"] == FAIL)
        assert (skipped is not None) == (d["status"] == SKIP)
        assert (out is not None) == (d["status"] in (WARN, INFO))
        if failure is not None:
            assert failure.get("type") == d["rule"] and failure.text == d["detail"]
        if out is not None:
            assert out.text.startswith(f"{d['status']}: {d['detail']}")
            props = {p.get("name"): p.get("value") for p in case.iter("property")}
            assert props == {"severity": d["status"], "rule": d["rule"]}
        assert float(case.get("time")) == pytest.approx(d["time_s"], abs=1e-6)
    assert int(root.get("tests")) == len(records)
    assert int(root.get("failures")) == sum(d["status"] == FAIL for d in records)
    assert int(root.get("skipped")) == sum(d["status"] == SKIP for d in records)


def test_jobs_keep_the_order_of_the_fmus(built, no_units, tmp_path, capsys):
    fmus = [str(built["crash"]), str(tmp_path / "absent.fmu"), str(built["good"]), str(no_units)]
    assert cmd_check(Namespace(fmus=fmus, jobs=3)) == 1
    parallel = capsys.readouterr().out
    assert cmd_check(Namespace(fmus=fmus, jobs=1)) == 1
    serial = capsys.readouterr().out
    assert [ln for ln in parallel.splitlines() if ln.startswith("== ")] == [f"== {f}" for f in fmus]
    assert parallel == serial


@pytest.mark.parametrize("jobs", ["0", "-1", "two"])
def test_cli_jobs_must_be_a_positive_integer(jobs, tmp_path):
    proc = _cosim("check", "--jobs", jobs, str(tmp_path / "absent.fmu"))
    assert proc.returncode == 2
    assert "error: argument --jobs: need an integer of at least 1" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_json_and_junit_of_a_bad_fmu(tmp_path):
    junit = tmp_path / "j.xml"
    proc = _cosim("check", "--format", "json", "--junit", str(junit), str(tmp_path / "absent.fmu"))
    assert proc.returncode == 1, proc.stderr
    records = json.loads(proc.stdout)
    assert [d["status"] for d in records] == [FAIL] + [SKIP] * (len(CHECK_NAMES) - 1)
    assert records[0]["rule"].startswith("FMI 2.0 §2.3")
    assert len(ElementTree.parse(junit).getroot().findall("testsuite/testcase/failure")) == 1


def test_cli_junit_file_that_is_a_folder_is_one_error_line(tmp_path):
    proc = _cosim("check", "--junit", str(tmp_path), str(tmp_path / "absent.fmu"))
    assert proc.returncode == 2 and proc.stderr.startswith("error: --junit") and "Traceback" not in proc.stderr
    assert proc.stdout == ""  # refused before any FMU is checked


def test_cli_junit_into_a_new_folder(tmp_path):
    junit = tmp_path / "reports" / "check.xml"
    assert _cosim("check", "--junit", str(junit), str(tmp_path / "absent.fmu")).returncode == 1
    assert ElementTree.parse(junit).getroot().get("failures") == "1"


def test_a_crashing_fmu_leaves_nothing_in_the_temporary_folder(built, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the parent makes the child's folder
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    results = run_checks(built["segfault"])  # the child dies at once: it can clean nothing up
    assert any(r.status == FAIL for r in results)
    assert list(tmp_path.iterdir()) == []
