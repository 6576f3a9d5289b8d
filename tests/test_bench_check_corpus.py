"""bench.check_corpus on the two FMUs that ``cosim build`` makes, without the MA checker; its parsers on
the summaries the MA checker prints, and the classing of disagreements."""

from __future__ import annotations

import contextlib
import io
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy.validation import validate_fmu

from bench.check_corpus import Result, main, parse_fmucheck

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, plant_path, controller_path):
    """A corpus folder holding the plant and controller FMUs, one of them in a sub-folder."""
    base = tmp_path_factory.mktemp("corpus")
    shutil.copy(plant_path, base / plant_path.name)
    (base / "sub").mkdir()
    shutil.copy(controller_path, base / "sub" / controller_path.name)
    return base


@pytest.fixture(scope="module")
def bench_run(corpus, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "corpus.md"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main([str(corpus), "--jobs", "2", "--out", str(out)])
    return status, printed.getvalue(), out


def _row(text: str, name: str) -> list[str]:
    rows = [line for line in text.splitlines() if line.startswith(f"| {name} ")]
    assert len(rows) == 1, text
    return [c.strip() for c in rows[0].strip("|").split(" | ")]


def test_every_fmu_gets_a_row_and_the_report_file_holds_what_was_printed(bench_run):
    status, text, out = bench_run
    assert status == 0
    assert out.read_text() == text
    _row(text, "ArmPlant.fmu")
    _row(text, "sub/TSPDCController.fmu")
    assert "2 FMUs:" in text


def test_our_verdict_is_the_exit_status_of_cosim_check(bench_run, corpus):
    _, text, _ = bench_run
    names = ("ArmPlant.fmu", "sub/TSPDCController.fmu")
    run = subprocess.run([sys.executable, "-m", "cosim", "check", "--quiet", *(str(corpus / n) for n in names)],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode in (0, 1), run.stderr
    verdicts = {_row(text, n)[1] for n in names}
    # On a mismatch, say which rows each run failed (the bench's row, the direct run's table).
    why = f"bench rows: {[_row(text, n)[:3] for n in names]}\ndirect run (exit {run.returncode}):\n{run.stdout}"
    assert (verdicts == {"PASS"}) if run.returncode == 0 else ("FAIL" in verdicts), why


def test_fmpy_columns_match_fmpy_and_the_ma_checker_says_not_run(bench_run, corpus):
    _, text, _ = bench_run
    for name in ("ArmPlant.fmu", "sub/TSPDCController.fmu"):
        cells = _row(text, name)
        problems = validate_fmu(str(corpus / name))
        assert cells[3] == "OK" if not problems else cells[3].startswith(f"{len(problems)} problem(s): ")
        assert cells[4].startswith("OK ("), cells[4]  # simulate_fmu over the default experiment
        assert cells[5] == "not run"
        # pythonfmu FMUs declare needsExecutionTool: libpython's symbols are not counted against them,
        # and our state round trip holds under fmpy's independent replay
        assert cells[6] == "-"
    assert "MA checker: not run" in text


def test_the_ma_checker_summary_is_parsed():
    ok = "[INFO][FMUCHK] Simulation finished successfully at time 3\nFMU check summary:\nFMU reported:\n" \
         "\t0 warning(s) and error(s)\nChecker reported:\n\t2 Warning(s)\n\t0 Error(s)\n"
    assert parse_fmucheck(ok, 0) == ("OK", 0, 2, "")
    unloadable = ("[FATAL][FMICAPI] Could not load the DLL: /tmp/x/binaries/linux64/M.so: undefined symbol: acos\n"
                  "FMU check summary:\nChecker reported:\n\t0 Warning(s)\n\t1 Error(s)\n"
                  "\t1 Fatal error(s) occurred during processing\n")
    verdict, errors, warnings, first = parse_fmucheck(unloadable, 1)
    assert (verdict, errors, warnings) == ("cannot load", 1, 0)
    assert "undefined symbol: acos" in first
    bad = "[ERROR][FMI2XML] Attribute 'causality' not valid\nChecker reported:\n\t0 Warning(s)\n\t1 Error(s)\n"
    assert parse_fmucheck(bad, 0)[0] == "FAIL"
    assert parse_fmucheck("", -11) == ("FAIL", None, None, "crashed (SIGSEGV)")


@pytest.mark.parametrize(("ours", "ma", "validation", "simulation", "replays", "expected"), [
    ("FAIL", "OK", [], None, {}, "false alarm"),
    ("FAIL", "OK", [], None, {"state": "after fmi2SetFMUstate, y = 1, continuing run 2"}, "ours only, confirmed"),
    ("FAIL", "OK", ["InitialUnknowns incomplete"], None, {"reset": "after fmi2Reset, y = 1, fresh run 2"},
     "ours only, confirmed"),
    ("FAIL", "OK", [], None, {"undefined": ["acos"]}, "ours only, confirmed"),
    ("FAIL", "OK", ["InitialUnknowns incomplete"], None, {}, "agree"),
    ("FAIL", "cannot load", [], None, {}, "agree"),
    ("PASS", "FAIL", [], None, {}, "miss"),
    ("PASS", "not run", [], "FMICallException: fmi2DoStep failed", {}, "fmpy only"),
    ("PASS", "OK", [], None, {"state": "", "reset": ""}, "agree"),
    ("PASS", "OK", ["InitialUnknowns incomplete"], None, {"reset": "after fmi2Reset, y = 1, fresh run 2"},
     "miss, by evidence"),
])
def test_disagreements_are_classed(ours, ma, validation, simulation, replays, expected):
    r = Result(Path("m.fmu"), ours=ours, ma=ma, validation=validation, simulation=simulation, **replays)
    assert r.klass == expected
