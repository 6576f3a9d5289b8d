"""The native probe of the battery: ``native/check/probe.c``, compiled on first use and cached per user.

The probe is a C program linked with libc and libdl only. It loads an FMU's binary with
``dlopen(RTLD_NOW | RTLD_LOCAL)``, as any C host does, so a dependency the binary does not
declare (libm, say) fails to load here as it would there, and runs the binary rows of the
battery on it in one process. It announces every FMI call (function and arguments) on its
output before making it, so when it dies by a signal or hangs, the parent knows the call.

This module writes the probe's plan, runs it (again, on the rows left, after a crash or an
fmi2Fatal) and turns its output into :class:`ProbeRun`; :mod:`cosim.check.battery` judges it.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import sysconfig
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import fmpy
import numpy as np

import native
from cosim.master.fastloop import cached_build, compiler

#: The probe's C source (package data of ``native``).
SOURCE = Path(native.__file__).resolve().parent / "check" / "probe.c"
#: The rows the probe runs, in its order; load, instantiate and lifecycle gate the others.
ROWS = ("load", "instantiate", "lifecycle", "reset", "state", "short run", "wrong state")
GATES = ("load", "instantiate", "lifecycle")
#: The most the wrong-state row may take (s): an FMU refuses such a call at once, or hangs in it
#: (probe.c's WRONG_STATE_LIMIT).
WRONG_STATE_LIMIT = 5
#: The probe's exit status when a row ran out of its time (its own alarm).
HUNG_EXIT = 124

_EXE: Path | None = None


class ProbeError(Exception):
    """The probe cannot be built (no C compiler, or it does not compile)."""


def executable() -> Path:
    """The compiled probe (built on first use into the per-user cache, written atomically).

    Linked with libc and libdl only, never libm: a host that has libm loaded already would hide
    an FMU's undeclared use of it.
    """
    global _EXE
    if _EXE is not None:
        return _EXE
    cc = compiler()
    if cc is None:
        raise ProbeError("no C compiler (cc, gcc, clang or $CC) to build the native probe")
    include = Path(fmpy.__file__).resolve().parent / "c-code"  # the FMI 2.0 headers fmpy ships
    try:
        _EXE = cached_build(cc, "cosim_check_probe", SOURCE.read_text(), "", ["-O2", "-I", str(include)],
                            ["-ldl"])
    except (OSError, subprocess.SubprocessError) as e:
        text = (getattr(e, "stderr", None) or str(e)).strip()
        raise ProbeError(f"cannot build the native probe: {text.splitlines()[0] if text else e}") from e
    return _EXE


def _find_libpython() -> str | None:
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    if not libdir or not name or not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    path = Path(libdir) / name
    return str(path) if path.is_file() else None


# Looked up once, at import: sysconfig fills its variables lazily and not thread-safely (Python 3.11),
# so `--jobs` threads asking at once could see LIBDIR as None and leave libpython out of a plan.
_LIBPYTHON = _find_libpython()


def libpython() -> str | None:
    """The host's shared libpython (sysconfig LIBDIR + INSTSONAME), for needsExecutionTool FMUs; None if static."""
    return _LIBPYTHON


@dataclass
class Plan:
    """What the probe is told: the binary, the instance, the experiment and the variables.

    Times in s; ``outs``/``recs``/``inputs`` are ``(valueReference, name)`` pairs: the Real values
    compared between runs, the ones recorded by the short run, the Real inputs of ``table``
    (shape (n, 1 + len(inputs)): time, then one column per input; handed over in ``table_path``).
    """

    library: Path
    resource_uri: str
    guid: str
    start: float
    step: float
    n_steps: int
    can_get: bool
    can_serialize: bool
    result: Path
    outs: Sequence[tuple[int, str]]
    recs: Sequence[tuple[int, str]]
    needs_python: bool = False
    inputs: Sequence[tuple[int, str]] = ()
    table: np.ndarray | None = None
    table_path: Path | None = None
    name: str = "cosim_check"

    def text(self, rows: Sequence[str]) -> str:
        """The plan file for ``rows``: one ``key<TAB>value`` a line (floats as repr: read back exactly)."""
        lines = [f"lib\t{self.library}", f"uri\t{self.resource_uri}", f"guid\t{self.guid}", f"name\t{self.name}",
                 f"start\t{self.start!r}", f"step\t{self.step!r}", f"nsteps\t{self.n_steps}",
                 f"get\t{int(self.can_get)}", f"ser\t{int(self.can_serialize)}", f"result\t{self.result}"]
        if self.needs_python and (lib := libpython()):
            lines.append(f"libpython\t{lib}")
        lines += [f"out\t{vr}\t{n}" for vr, n in self.outs] + [f"rec\t{vr}\t{n}" for vr, n in self.recs]
        lines += [f"inp\t{vr}\t{n}" for vr, n in self.inputs]
        if self.inputs and self.table is not None and self.table_path is not None:
            # Binary float64, row by row: exact, and no text to format for a long table.
            np.ascontiguousarray(self.table, dtype="<f8").tofile(self.table_path)
            lines.append(f"intable\t{len(self.table)}\t{self.table_path}")
        lines += [f"row\t{r}" for r in rows]
        return "\n".join(lines) + "\n"


@dataclass
class ProbeRun:
    """What the probe runs of one FMU said.

    ``rows``: row name -> the probe's record (status, rule key, detail); ``crashed``: row name ->
    ``(call, how)`` for a row the probe died or hung in; ``log_n``/``bad_env``/``first_bad``: the
    logger's tally over every run; ``allocs``/``leaked``/``first_leak``: allocateMemory's (blocks
    still allocated after fmi2FreeInstance); ``runs``: probe processes started.
    """

    rows: dict[str, dict] = field(default_factory=dict)
    crashed: dict[str, tuple[str, str]] = field(default_factory=dict)
    log_n: int = 0
    bad_env: int = 0
    first_bad: str = ""
    allocs: int = 0
    leaked: int = 0
    first_leak: str = ""
    runs: int = 0


def _env(plan: Plan) -> dict[str, str]:
    """The probe's environment: for a pythonfmu FMU, where the embedded interpreter finds its modules."""
    env = dict(os.environ)
    if plan.needs_python:
        env["PYTHONHOME"] = sys.base_prefix
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    return env


def _how(code: int) -> str:
    if code < 0:
        try:
            return f"with {signal.Signals(-code).name}"
        except ValueError:
            return f"with signal {-code}"
    return f"with exit status {code}"


def run(plan: Plan, rows: Sequence[str], plan_path: Path, timeout_s: float) -> ProbeRun:
    """Run ``rows`` (names of :data:`ROWS`) on the FMU of ``plan``; one probe process, more after a crash.

    A row the probe dies in (signal, exit) or hangs in (more than ``timeout_s``, the probe's own
    alarm; the wrong-state row at most :data:`WRONG_STATE_LIMIT`) is recorded
    in ``crashed`` with the last call announced; the rows after it are run by a new probe, unless it
    was one of :data:`GATES`. After an fmi2Fatal, likewise (that process may make no more calls).
    """
    exe = executable()
    out = ProbeRun()
    pending = list(rows)
    while pending:
        limit = max(1, math.ceil(timeout_s))  # alarm(2) counts whole seconds
        plan_path.write_text(plan.text(pending) + f"limit\t{limit}\n")
        out.runs += 1
        try:
            # The probe times each row itself; this backstop is for a probe whose alarm cannot fire.
            proc = subprocess.run([str(exe), str(plan_path)], capture_output=True,
                                  timeout=limit * len(pending) + 30, env=_env(plan))
            text, code = proc.stdout.decode(errors="replace"), proc.returncode
            hung = code == HUNG_EXIT and '{"hung"' in text
        except subprocess.TimeoutExpired as e:
            text, code, hung = (e.stdout or b"").decode(errors="replace"), None, True
        done, call, fatal = [], "", False
        log, memory = (0, 0, ""), (0, 0, "")
        for line in text.splitlines():
            if line.startswith('{"call"'):
                call = line  # parsed only if it turns out to be the last
            elif line.startswith('{"row"'):
                rec = json.loads(line)
                out.rows[rec["row"]] = rec
                done.append(rec["row"])
                call = ""
            elif line.startswith('{"log"'):
                rec = json.loads(line)
                log = (rec["log"], rec["bad_env"], rec["first_bad"])
                memory = (rec["allocs"], rec["leaked"], rec["first_leak"])
            elif line.startswith('{"fatal"'):
                fatal = True
        out.log_n += log[0]
        if log[1] and not out.bad_env:
            out.first_bad = log[2]
        out.bad_env += log[1]
        out.allocs += memory[0]
        if memory[1] and not out.leaked:
            out.first_leak = memory[2]
        out.leaked += memory[1]
        rest = pending[len(done):]
        if not hung and code == 0 and (not fatal or done[-1] in GATES):
            break  # rows left out were stopped by a failed gate: the battery skips them
        if hung or code != 0:
            if not rest:
                break
            last = json.loads(call)["call"] if call else "loading the binary (no FMI call yet)"
            row_limit = min(limit, WRONG_STATE_LIMIT) if rest[0] == "wrong state" else limit
            how = f"no answer within {row_limit:g} s" if hung else _how(code)
            out.crashed[rest[0]] = (last, how)
            if rest[0] in GATES:
                break
            rest = rest[1:]
        pending = rest
    return out
