"""The native fast path of the master (cosim.master.fastloop) against its Python loop.

Two instances of a small C FMU built here from the layer's Gain model (tests/test_c_layer.py),
with a step hook that can warn, fail or abort at a chosen step, in a loop (a.y -> b.u, b.y -> a.u): the rows,
errors, progress, streamed rows and crash leftovers of ``run(..., native=True)`` must be those of
``run(..., native=False)``, bit for bit. (ArmPlantC + TSPDCControllerC, which take the fast path,
are held to the Python pair, which does not, by test_c_controller.py's closed-loop test.)
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import pytest
from test_c_layer import GAIN_C, write_gain

from cosim.build.native import build_c_fmu
from cosim.master import fastloop, loop
from cosim.master.isolated import run_streamed
from cosim.master.rows import RowFile, RowSink
from cosim.master.system import Connection, System

#: Gain with a say over its steps, from the environment (read at every step, so that a test can
#: change it, and inherited by the master's child process): u starts at 1 (so that a loop of two
#: moves); every $GAIN_WARN_EVERY-th step warns (fmi2OK with a logged warning), step $GAIN_FAIL_AT
#: fails (where the sign of k is that of $GAIN_FAIL_SIGN), step $GAIN_ABORT_AT aborts the process.
HOOK = r"""
    if (m->n_steps % env_int("GAIN_WARN_EVERY", 1000000) == 0) {
        snprintf(msg, n, "step %d: only a warning", (int)m->n_steps);
        return MODEL_WARNING;
    }
    if (m->n_steps == env_int("GAIN_FAIL_AT", -1) && m->k * env_int("GAIN_FAIL_SIGN", 1) > 0) {
        snprintf(msg, n, "refused step %d at t = %g s", (int)m->n_steps, t);
        return 1;
    }
    if (m->n_steps == env_int("GAIN_ABORT_AT", -1)) abort();
    return 0;
}
"""

ENV_INT = r"""#include <stdlib.h>
static int env_int(const char *name, int otherwise)
{
    const char *s = getenv(name);
    return s != NULL ? atoi(s) : otherwise;
}
"""


@pytest.fixture(scope="module")
def gain(tmp_path_factory) -> Path:
    """GainC.fmu with the step hook above."""
    head, tail = GAIN_C.rsplit("    return 0;\n}\n", 1)
    assert tail.strip() == ""
    root = tmp_path_factory.mktemp("gain")
    code = ENV_INT + head.replace("m->u = START_u;", "m->u = 1.0;") + HOOK
    return build_c_fmu(write_gain(root, code), root / "out")


@pytest.fixture
def gains(gain, monkeypatch):
    """Set the hook's behaviour: ``gains(warn_every=…, fail_at=…, abort_at=…)`` gives the FMU."""
    for name in ("GAIN_WARN_EVERY", "GAIN_FAIL_AT", "GAIN_ABORT_AT"):
        monkeypatch.delenv(name, raising=False)

    def make(**kw):
        for key, value in kw.items():
            monkeypatch.setenv(f"GAIN_{key.upper()}", str(value))
        return gain

    return make


def _pair(a: Path, b: Path) -> System:
    return System({"a": a, "b": b}, [Connection("a", "y", "b", "u"), Connection("b", "y", "a", "u")])


START = {"a": {"k": 0.999}, "b": {"k": -1.0005}}


def _both(system: System, t_end: float = 1.0, step: float = 1e-3, **kw):
    assert fastloop.library() is not None, fastloop.why_not()
    fast = loop.run(system, t_end, step, start_values=START, native=True, **kw)
    slow = loop.run(system, t_end, step, start_values=START, native=False, **kw)
    return fast, slow


def _same(fast: loop.Result, slow: loop.Result) -> None:
    assert fast.columns == slow.columns
    assert fast.rows == slow.rows  # floats compared exactly
    assert (fast.error, fast.n_rows, fast.last_row, fast.warnings) == \
           (slow.error, slow.n_rows, slow.last_row, slow.warnings)


def test_the_compiled_routine_is_cached_and_the_fmus_qualify(gains, component):
    lib = fastloop.library()
    assert lib is not None and Path(lib._name).parent == fastloop.cache_dir()
    unit = SimpleNamespace(comp=component(gains(), "a"))  # what eligible looks at of a loop unit
    assert fastloop.eligible([unit])
    assert not unit.comp.md.coSimulation.needsExecutionTool


@pytest.mark.parametrize("ordering", ["gauss-seidel", "jacobi"])
def test_rows_equal_the_python_loop_bit_for_bit(gains, ordering):
    fast, slow = _both(_pair(gains(), gains()), t_end=0.7, ordering=ordering)
    _same(fast, slow)
    assert len(fast.rows) == 701 and fast.error is None
    # the loop really moved, and each row's inputs are the outputs its step read (Gauss–Seidel: b
    # reads a's output of the same step)
    col = {c: i for i, c in enumerate(fast.columns)}
    assert fast.rows[-1][col["a.y"]] != fast.rows[0][col["a.y"]]
    r0, r1 = fast.rows[10], fast.rows[11]
    assert r0[col["a.u"]] == r0[col["b.y"]]
    assert r0[col["b.u"]] == (r1[col["a.y"]] if ordering == "gauss-seidel" else r0[col["a.y"]])


def test_a_step_that_only_warns_goes_on_as_in_python(gains):
    fast, slow = _both(_pair(gains(warn_every=7), gains()))
    _same(fast, slow)
    assert fast.error is None and fast.n_rows == 1001


@pytest.mark.parametrize("which", ["a", "b"])
def test_a_failed_step_stops_with_the_same_message_and_rows(gain, gains, which):
    gains(fail_at=450, fail_sign=1 if START[which]["k"] > 0 else -1)  # a's k > 0, b's k < 0
    fast, slow = _both(_pair(gain, gain))
    _same(fast, slow)
    assert fast.error.startswith(f"{which}: doStep at t = 0.449 s failed") and "refused step 450" in fast.error
    assert fast.n_rows == len(fast.rows) == 449  # the rows of the steps before the failed one


def test_an_output_that_overflows_is_refused_as_in_python(gains):
    # the layer's own check (no model error): y grows tenfold a step until it is inf
    system = _pair(gains(), gains())
    start = {c: {"k": 10.0, "limit": math.inf} for c in ("a", "b")}
    fast = loop.run(system, 1.0, 1e-3, start_values=start, native=True)
    slow = loop.run(system, 1.0, 1e-3, start_values=start, native=False)
    _same(fast, slow)
    assert "output y is inf after the step" in fast.error and 100 < fast.n_rows < 200


def test_progress_sink_and_no_kept_rows_as_in_python(gains, tmp_path, monkeypatch):
    class Clock:  # every reading a second later: progress is due at every row
        t = 0.0

        @classmethod
        def perf_counter(cls):
            cls.t += 1.0
            return cls.t

    monkeypatch.setattr(loop, "time", Clock)
    system = _pair(gains(), gains())
    seen = {}
    for native in (True, False):
        fractions = []
        sink = RowSink(tmp_path / f"rows_{native}.bin")
        r = loop.run(system, 0.5, 1e-3, start_values=START, progress=fractions.append, sink=sink,
                     keep_rows=False, native=native)
        sink.close()
        seen[native] = (fractions, RowFile(tmp_path / f"rows_{native}.bin").rows(), r.n_rows, r.last_row, r.rows)
    assert seen[True] == seen[False]
    fractions, rows, n_rows, last_row, kept = seen[True]
    assert kept == [] and n_rows == len(rows) == 501 and last_row == rows[-1]
    assert fractions[-1] == 1.0 and fractions == sorted(fractions) and len(fractions) > 400


def test_a_crash_in_the_native_loop_leaves_the_rows_of_the_python_loop(gain, gains, tmp_path, monkeypatch):
    # The Python loop hands every row to RowSink, which flushes every 200: an abort in step 450
    # leaves rows 0 … 399. The native loop, a block of 200 steps at a time, must leave the same.
    # (Its Python loop cannot run the aborting FMU in this process: the rows before step 450 are
    # those of the variant that fails at step 450.)
    r = run_streamed(_pair(gains(abort_at=450), gain), 1.0, 1e-3, "gauss-seidel", tmp_path / "rows.bin",
                     start_values=START)
    assert "crashed" in r.error and r.n_rows == 400
    monkeypatch.delenv("GAIN_ABORT_AT")
    slow = loop.run(_pair(gains(fail_at=450), gain), 1.0, 1e-3, start_values=START, native=False)
    assert RowFile(tmp_path / "rows.bin").rows() == slow.rows[:400]


def test_no_compiler_falls_back_to_python_with_a_note(gains, monkeypatch):
    monkeypatch.setattr(fastloop, "_LIB", None)
    monkeypatch.setattr(fastloop, "_WHY_NOT", None)
    monkeypatch.setattr(fastloop, "_compiler", lambda: None)
    system = _pair(gains(), gains())
    r = loop.run(system, 0.1, 1e-3, start_values=START)
    slow = loop.run(system, 0.1, 1e-3, start_values=START, native=False)
    assert r.rows == slow.rows
    assert r.warnings == ["macro steps run in Python: no C compiler (cc, gcc, clang or $CC) to build the native "
                          "stepping routine"]


def test_the_header_lists_the_real_inputs_and_outputs_the_layer_checks(gain):
    # model_vars.h's per-causality lists (what doStep checks for NaN/inf instead of a scan of every
    # variable) against fmpy's reading of the FMU's modelDescription.xml
    import re
    import zipfile

    from fmpy import read_model_description

    header = zipfile.ZipFile(gain).read("sources/model_vars.h").decode()
    md = read_model_description(str(gain))
    for what, causality in (("INPUTS", "input"), ("OUTPUTS", "output")):
        want = sorted(v.valueReference for v in md.modelVariables if v.type == "Real" and v.causality == causality)
        n = int(re.search(rf"#define MODEL_N_REAL_{what} (\d+)", header).group(1))
        listed = re.search(rf"MODEL_REAL_{what}\[MODEL_N_REAL_{what} \+ 1\] = {{([^}}]*)}};", header).group(1)
        assert n == len(want) and [int(x.strip().rstrip("u")) for x in listed.split(",")][:n] == want
    assert want == [3, 4]  # y and t_step; n_steps is an Integer
