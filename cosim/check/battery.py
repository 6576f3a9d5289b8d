"""Compliance battery for FMI 2.0 co-simulation FMUs: ``python -m cosim check FMU [FMU...]``.

Each FMU goes through a fixed list of checks, from the archive itself up to a
short simulation, and gets one table row per check with a severity and a short detail:

- FAIL: breaks a rule of the FMI 2.0 standard; the row's ``rule`` names the section.
- WARN: legal but weak (no units, no descriptions, no DefaultExperiment, an fmi2Warning).
- INFO: worth knowing, nothing wrong (needsExecutionTool="true": needs the host's libpython).
- PASS, or SKIP when a check it needs failed (or a capability is not declared).

With ``strict`` the project's own policies (a unit on every Real, complete
InitialUnknowns, a description on every variable) are FAILs instead of WARNs.
A check that depends on one that failed or was skipped is skipped rather than
run, so one root cause gives one FAIL and not a cascade of them.

The battery runs in a child Python process that loads the FMU's binary, so a
binary that crashes or hangs, or a pythonfmu slave whose exception corrupts the
interpreter, becomes a FAIL row instead of taking the checker down. Python-level
failures (a slave raising, an FMI call returning a non-OK status) are FAIL rows too.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import tempfile
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2False,
    fmi2Fatal,
    fmi2OK,
    fmi2True,
)
from fmpy.model_description import ModelDescription
from fmpy.validation import validate_fmu

from cosim.master import archive
from cosim.master.fmu import Component, MessageLog, status_name

PASS = "PASS"
FAIL = "FAIL"
WARN = "WARN"
INFO = "INFO"
SKIP = "SKIP"
#: Every status, in the order of the summary line.
STATUSES = (PASS, INFO, WARN, FAIL, SKIP)
#: Statuses a later check may build on (everything but FAIL and SKIP).
USABLE = (PASS, INFO, WARN)

# The rules the FAIL rows name (FMI 2.0.x specification sections), and the policies of this project.
RULE_ZIP = "FMI 2.0 §2.3 (an FMU is a zip file with modelDescription.xml at its root)"
RULE_MD = "FMI 2.0 §2.2.1 (fmiModelDescription: fmiVersion 2.0, guid, a CoSimulation element with modelIdentifier)"
RULE_SCHEMA = "FMI 2.0 §2.2 (fmi2ModelDescription.xsd and the rules of §2.2.7 variables, §2.2.8 ModelStructure)"
RULE_INITIAL_UNKNOWNS = "FMI 2.0 §2.2.8 ModelStructure/InitialUnknowns (project policy: complete)"
RULE_UNIT_DEFINED = "FMI 2.0 §2.2.2 (a unit or displayUnit used must be defined in UnitDefinitions)"
RULE_UNIT_POLICY = "project policy: a unit on every Real (optional in FMI 2.0 §2.2.3, §2.2.7)"
RULE_DESCRIPTION = "project policy: a description on every variable (optional in FMI 2.0 §2.2.7)"
RULE_EXPERIMENT = "FMI 2.0 §2.2.5 DefaultExperiment (optional; without it a tool must guess)"
RULE_BINARY = "FMI 2.0 §2.3 (binaries/<platform>/<modelIdentifier>.<ext> for the platform used)"
RULE_EXECUTION_TOOL = "FMI 2.0 §4.3.1 needsExecutionTool"
RULE_CALLS = "FMI 2.0 §2.1.3, §4.2.4 (a valid calling sequence: every call returns fmi2OK or fmi2Warning)"
RULE_STATUS_WARNING = "FMI 2.0 §2.1.3 (fmi2Warning: legal, but the call did not go as asked)"
RULE_CRASH = "FMI 2.0 §2.1.3 (an FMI function returns a status, fmi2Fatal at worst; it does not end the host)"
RULE_STATE = "FMI 2.0 §2.1.8 (fmi2SetFMUstate restores the state saved by fmi2GetFMUstate, also serialized)"
RULE_RUN = "FMI 2.0 §4.2.2 (fmi2DoStep over the default experiment, finite Real outputs)"

#: Communication step used when the FMU's DefaultExperiment gives none (s).
DEFAULT_STEP_SIZE = 1e-3
#: doStep calls in the first run of the lifecycle check.
LIFECYCLE_STEPS = 3
#: doStep calls between getting and setting a state in the round-trip check.
STATE_STEPS = 5
#: Longest simulated time of the short run (s): enough to exercise stepping, cheap for any FMU.
SHORT_RUN_MAX_TIME = 0.1
#: Names listed in one detail line before "and N more".
MAX_LISTED = 5

#: Instances left behind after fmi2Fatal. They may not be freed, yet their C side keeps
#: a pointer to the logger callbacks: holding the Python objects for the life of the
#: process stops those pointers from dangling if the FMU ever logs again.
_ABANDONED: list[Component] = []


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one check on one FMU.

    Attributes
    ----------
    name : str
        Check name, e.g. ``"zip"`` or ``"lifecycle"``.
    status : str
        ``"PASS"``, ``"INFO"``, ``"WARN"``, ``"FAIL"`` or ``"SKIP"``.
    detail : str
        Short explanation; may hold several lines (one problem a line).
    rule : str
        For FAIL, WARN and INFO: the FMI 2.0 section broken (or the project policy); else empty.
    time_s : float
        Wall time of the check (s).
    """

    name: str
    status: str
    detail: str = ""
    rule: str = ""
    time_s: float = 0.0


class _StatusError(Exception):
    """An FMI call returned a status other than fmi2OK that fmpy let through (a warning)."""


@dataclass
class _Context:
    """What earlier checks found out about one FMU, for the later ones."""

    path: Path
    workdir: Path
    strict: bool = False
    md: ModelDescription | None = None
    inspection: archive.Inspection | None = None
    names: list[str] = field(default_factory=list)
    _unzipped: dict[str, Path] = field(default_factory=dict)

    def unzipped(self, purpose: str) -> Path:
        """Extract the FMU once per ``purpose``; only reached after the zip check passed.

        Separate copies give each run its own binary path, so the dynamic loader
        hands out a fresh library instead of reusing one an earlier run loaded. The
        extraction is the master's (the same rules again, this platform's binaries only).
        """
        if purpose not in self._unzipped:
            self._unzipped[purpose] = archive.extract_fmu(self.path, self.workdir / purpose)
        return self._unzipped[purpose]


#: ``(status, detail)`` or ``(status, detail, rule)``.
Outcome = tuple[str, ...]


# --------------------------------------------------------------------------- helpers


def _policy(ctx: _Context) -> str:
    """The status of a broken project policy: FAIL with ``strict``, else WARN."""
    return FAIL if ctx.strict else WARN


def _worst(*outcomes: tuple[str, str, str]) -> Outcome:
    """One row from several ``(status, detail, rule)`` findings: the worst status, every line and rule."""
    rank = {PASS: 0, INFO: 1, WARN: 2, FAIL: 3}
    found = [o for o in outcomes if o[0] != PASS]
    if not found:
        return PASS, "\n".join(o[1] for o in outcomes if o[1])
    status = max((o[0] for o in found), key=rank.__getitem__)
    return status, "\n".join(o[1] for o in found), "; ".join(dict.fromkeys(o[2] for o in found))


def _plural(n: int, word: str) -> str:
    """``1 variable``, ``3 variables``."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def _listing(items: Sequence[str]) -> str:
    """``a, b, c`` with at most MAX_LISTED items, so a detail stays one readable line."""
    shown = ", ".join(items[:MAX_LISTED])
    more = len(items) - MAX_LISTED
    return shown + (f" and {more} more" if more > 0 else "")


def _float_or(text: Any, default: float | None) -> float | None:
    """A DefaultExperiment attribute (fmpy keeps them as strings) as float, or ``default``."""
    try:
        return float(text) if text is not None else default
    except (TypeError, ValueError):
        return default


def _experiment(md: ModelDescription) -> tuple[float, float, float | None]:
    """``(startTime, stepSize, stopTime)`` from the DefaultExperiment, with this module's defaults."""
    ex = md.defaultExperiment
    start = _float_or(ex.startTime if ex else None, 0.0)
    step = _float_or(ex.stepSize if ex else None, None)
    stop = _float_or(ex.stopTime if ex else None, None)
    if step is None or not step > 0:
        step = DEFAULT_STEP_SIZE
    return start, step, stop


def _real_outputs(md: ModelDescription) -> list[Any]:
    """Real outputs, or all Real variables when there is no Real output, for comparing runs."""
    reals = [v for v in md.modelVariables if v.type == "Real"]
    outputs = [v for v in reals if v.causality == "output"]
    return outputs or reals


def _call_failure(error: Exception, log: MessageLog) -> str:
    """The failed call and, when the FMU logged why, its reason: one detail line."""
    detail = str(error).rstrip(".")
    problem = log.last_problem()
    if problem is not None:
        lines = [ln for ln in problem.text.strip().splitlines() if ln.strip()]
        # A Python traceback ends with the useful line.
        detail += f"; FMU {problem.status.capitalize()}: {lines[-1].strip() if lines else ''}"
    return detail


def _ok(function: str, status: int) -> None:
    """Insist on fmi2OK: fmpy raises for discard and worse but lets warnings through."""
    if status != fmi2OK:
        raise _StatusError(f"{function} returned fmi2{status_name(status).capitalize()}")


@contextmanager
def _slave(ctx: _Context, log: MessageLog, purpose: str):
    """An instantiated FMU (its FMU2Slave), freed on exit.

    freeInstance is part of what is checked, so an error in it propagates on a
    normal exit; after another error it is attempted quietly -- except after
    fmi2Fatal, where the FMI standard allows no further call at all.
    """
    # The checker judges every returned status itself: a logged error alone is not a failed call.
    comp = Component(ctx.path, f"check_{purpose}", unzip_dir=str(ctx.unzipped(purpose)), md=ctx.md,
                     messages=log, errors_from_log=False)
    try:
        comp.instantiate(logging_on=True)
    except Exception:
        comp.free(unload=True)
        raise
    try:
        yield comp.slave
    except FMICallException as e:
        if e.status == fmi2Fatal:
            _ABANDONED.append(comp)
        else:
            _free_quietly(comp)
        raise
    except BaseException:
        _free_quietly(comp)
        raise
    else:
        comp.free(unload=True)


def _free_quietly(comp: Component) -> None:
    """Free an instance during error handling, where a second error would hide the first."""
    try:
        comp.free(unload=True)
    except Exception:  # broad on purpose: the original error is the one to report
        pass


def _initialize(fmu: FMU2Slave, start: float) -> None:
    """setupExperiment + enter/exitInitializationMode, each required to return fmi2OK."""
    _ok("fmi2SetupExperiment", fmu.setupExperiment(startTime=start))
    _ok("fmi2EnterInitializationMode", fmu.enterInitializationMode())
    _ok("fmi2ExitInitializationMode", fmu.exitInitializationMode())


def _steps(fmu: FMU2Slave, t0: float, h: float, n: int, state_may_be_set: bool = False) -> float:
    """``n`` doSteps of ``h`` from ``t0``; returns the end time.

    The FMI call is made directly because fmpy's ``doStep`` drops the status,
    and a warning has to be seen. Times are ``t0 + k*h`` rather than a running
    sum so that two runs from the same state ask for exactly the same points.
    """
    flag = fmi2False if state_may_be_set else fmi2True
    for k in range(n):
        _ok("fmi2DoStep", fmu.fmi2DoStep(fmu.component, t0 + k * h, h, flag))
    return t0 + n * h


def _bits(values: Sequence[float]) -> bytes:
    """IEEE-754 bytes of the values: equality here is bit for bit, NaN payloads included."""
    return struct.pack(f"<{len(values)}d", *values)


def _first_difference(names: Sequence[str], a: Sequence[float], b: Sequence[float]) -> str:
    """``name: expected x, got y`` for the first value that differs, for the FAIL detail."""
    for name, x, y in zip(names, a, b, strict=True):
        if _bits([x]) != _bits([y]):
            return f"{name}: expected {x!r}, got {y!r}"
    return "no difference"


# --------------------------------------------------------------------------- the checks


def _check_zip(ctx: _Context) -> Outcome:
    """The archive rules of :mod:`cosim.master.archive`: a zip file, safe to unpack, every CRC right.

    Decided on the central directory before anything is read (names, links, sizes, ratios), then
    on each member read once in memory; nothing is extracted. The later rows use what was found.
    """
    ctx.inspection = inspection = archive.inspect(ctx.path)
    if inspection.archive:
        # A file problem (missing, a folder) says which path, as this row always has.
        return (FAIL, "\n".join(f"{p.text}: {ctx.path}" if p.rule == "file" else p.text for p in inspection.archive),
                RULE_ZIP)
    ctx.names = [i.filename for i in inspection.infos]
    unpacked = inspection.unpacked_bytes / 1024**2
    return PASS, f"{_plural(len(ctx.names), 'member')} ({unpacked:.1f} MiB unpacked), all paths safe, CRCs OK"


def _check_model_description(ctx: _Context) -> Outcome:
    """modelDescription.xml is present, parses, says FMI 2.0, has a guid and a CoSimulation
    element with a modelIdentifier (:mod:`cosim.master.archive`'s rules); fmpy reads it."""
    problems = ctx.inspection.description
    if problems:
        return FAIL, "\n".join(p.text for p in problems), RULE_MD
    md = ctx.md = ctx.inspection.md
    return PASS, f"{md.modelName}: FMI 2.0 co-simulation, {_plural(len(md.modelVariables), 'variable')}"


def _check_schema(ctx: _Context) -> Outcome:
    """fmpy's validation: XML schema, variable names, start values, ModelStructure.

    An incomplete InitialUnknowns list alone is the project's policy (WARN, FAIL with strict);
    anything else fmpy finds is a FAIL.
    """
    problems = validate_fmu(str(ctx.path))
    if not problems:
        return PASS, "fmpy.validation: no problems"
    policy = [p for p in problems if "InitialUnknowns" in p]
    breaches = [p for p in problems if "InitialUnknowns" not in p]

    def lines(found: list[str]) -> str:
        shown = found[:10]
        more = [f"... and {len(found) - len(shown)} more"] if len(found) > len(shown) else []
        return "\n".join([f"{_plural(len(found), 'problem')}:", *shown, *more])

    return _worst((FAIL, lines(breaches), RULE_SCHEMA) if breaches else (PASS, "", ""),
                  (_policy(ctx), lines(policy), RULE_INITIAL_UNKNOWNS) if policy else (PASS, "", ""))


def _check_units(ctx: _Context) -> Outcome:
    """Every Real has a unit (its own or its declaredType's) and every unit used is defined."""
    md = ctx.md
    defined = {u.name: {d.name for d in u.displayUnits} for u in md.unitDefinitions}
    missing: list[str] = []
    undefined: dict[str, list[str]] = {}
    bad_display: list[str] = []
    reals = [v for v in md.modelVariables if v.type == "Real"]
    for v in reals:
        declared = v.declaredType
        unit = v.unit or (declared.unit if declared is not None else None)
        display = v.displayUnit or (declared.displayUnit if declared is not None else None)
        if unit is None:
            missing.append(v.name)
        elif unit not in defined:
            undefined.setdefault(unit, []).append(v.name)
        elif display is not None and display not in defined[unit]:
            bad_display.append(f"{display!r} ({v.name})")
    # A type's unit counts as used even if no variable refers to the type.
    for t in md.typeDefinitions:
        if t.unit is not None and t.unit not in defined:
            undefined.setdefault(t.unit, []).append(f"type {t.name}")
    found = []
    if missing:
        found.append((_policy(ctx), f"no unit on {_plural(len(missing), 'Real variable')}: {_listing(missing)}",
                      RULE_UNIT_POLICY))
    if undefined:
        found.append((FAIL, "not in UnitDefinitions: "
                      + _listing([f"{u!r} ({_listing(users)})" for u, users in undefined.items()]), RULE_UNIT_DEFINED))
    if bad_display:
        found.append((FAIL, f"undefined display units: {_listing(bad_display)}", RULE_UNIT_DEFINED))
    if found:
        return _worst(*found)
    if not reals:
        return PASS, "no Real variables"
    used = sorted({v.unit or v.declaredType.unit for v in reals})
    return PASS, f"{_plural(len(reals), 'Real variable')}, units {_listing(used)}"


def _check_metadata(ctx: _Context) -> Outcome:
    """A description on every variable (project policy) and a DefaultExperiment (WARN only)."""
    md = ctx.md
    undescribed = [v.name for v in md.modelVariables if not (v.description or "").strip()]
    found = []
    if undescribed:
        found.append((_policy(ctx), f"no description on {_plural(len(undescribed), 'variable')}: "
                      f"{_listing(undescribed)}", RULE_DESCRIPTION))
    if md.defaultExperiment is None:
        found.append((WARN, f"no DefaultExperiment: the battery uses a step of {DEFAULT_STEP_SIZE:g} s",
                      RULE_EXPERIMENT))
    if found:
        return _worst(*found)
    return PASS, f"{_plural(len(md.modelVariables), 'variable')} described, DefaultExperiment given"


def _check_binary(ctx: _Context) -> Outcome:
    """The archive holds ``binaries/<platform>/<modelIdentifier><ext>`` for this machine."""
    problems = ctx.inspection.binary
    if problems:
        return FAIL, "\n".join(p.text for p in problems), RULE_BINARY
    member = archive.binary_member(ctx.inspection.model_identifier)
    if ctx.md.coSimulation.needsExecutionTool:
        return INFO, f'{member}; needsExecutionTool="true": needs the host\'s libpython (pythonfmu) or its tool', \
            RULE_EXECUTION_TOOL
    return PASS, member


def _check_lifecycle(ctx: _Context) -> Outcome:
    """instantiate, initialize, step, reset, initialize, step, terminate, freeInstance: all fmi2OK."""
    start, h, _ = _experiment(ctx.md)
    log = MessageLog(format_messages=True)
    try:
        with _slave(ctx, log, "lifecycle") as fmu:
            _initialize(fmu, start)
            _steps(fmu, start, h, LIFECYCLE_STEPS)
            _ok("fmi2Reset", fmu.reset())
            _initialize(fmu, start)
            _steps(fmu, start, h, 1)
            _ok("fmi2Terminate", fmu.terminate())
    except FMICallException as e:
        return FAIL, _call_failure(e, log), RULE_CALLS
    except _StatusError as e:
        return WARN, _call_failure(e, log) + " (the rest of the sequence not run)", RULE_STATUS_WARNING
    return PASS, f"{LIFECYCLE_STEPS} steps of {h:g} s, reset, re-initialized, stepped, terminated, freed"


def _read(fmu: FMU2Slave, refs: Sequence[int]) -> list[float]:
    """getReal of ``refs`` (none is allowed: some FMUs have no Real variable at all)."""
    return fmu.getReal(list(refs)) if refs else []


def _replay(fmu: FMU2Slave, state: Any, t: float, h: float, refs: Sequence[int]) -> list[float]:
    """Set ``state`` (saved at time ``t``), take STATE_STEPS steps and read ``refs``."""
    fmu.setFMUstate(state)
    _steps(fmu, t, h, STATE_STEPS, state_may_be_set=True)
    return _read(fmu, refs)


def _state_mismatch(fmu: FMU2Slave, serialize: bool, start: float, h: float,
                    variables: Sequence[Any]) -> str | None:
    """Run the round trips on an initialized slave; describe the first mismatch, or None.

    Both saved states are freed whatever happens, as the FMI standard requires.
    """
    names = [v.name for v in variables]
    refs = [v.valueReference for v in variables]
    # Leave the initial point first, so the saved state is not just the start values.
    t_saved = _steps(fmu, start, h, 2, state_may_be_set=True)
    state = fmu.getFMUstate()
    try:
        _steps(fmu, t_saved, h, STATE_STEPS, state_may_be_set=True)
        reference = _read(fmu, refs)
        again = _replay(fmu, state, t_saved, h, refs)
        if _bits(again) != _bits(reference):
            return f"after set state: {_first_difference(names, reference, again)}"
        if not serialize:
            return None
        copy = fmu.deSerializeFMUstate(fmu.serializeFMUstate(state))
        try:
            again = _replay(fmu, copy, t_saved, h, refs)
        finally:
            fmu.freeFMUstate(copy)
        if _bits(again) != _bits(reference):
            return f"after (de)serialize: {_first_difference(names, reference, again)}"
        return None
    finally:
        fmu.freeFMUstate(state)


def _check_state(ctx: _Context) -> Outcome:
    """get state, step, set state, step again: same outputs bit for bit; also via serialization."""
    cs = ctx.md.coSimulation
    if not cs.canGetAndSetFMUstate:
        return SKIP, 'canGetAndSetFMUstate is not "true"'
    start, h, _ = _experiment(ctx.md)
    variables = _real_outputs(ctx.md)
    log = MessageLog(format_messages=True)
    try:
        with _slave(ctx, log, "state") as fmu:
            _initialize(fmu, start)
            mismatch = _state_mismatch(fmu, cs.canSerializeFMUstate, start, h, variables)
            _ok("fmi2Terminate", fmu.terminate())
    except FMICallException as e:
        return FAIL, _call_failure(e, log), RULE_STATE
    except _StatusError as e:
        return WARN, _call_failure(e, log) + " (the round trip not finished)", RULE_STATUS_WARNING
    if mismatch:
        return FAIL, mismatch, RULE_STATE
    how = "get/set and serialize/deserialize" if cs.canSerializeFMUstate else "get/set (no serialization)"
    return PASS, f"{how}: {_plural(len(variables), 'Real value')} equal bit for bit after {STATE_STEPS} steps"


def _check_short_run(ctx: _Context) -> Outcome:
    """fmpy.simulate_fmu with default inputs for at most SHORT_RUN_MAX_TIME: finite Real outputs."""
    start, _, stop = _experiment(ctx.md)
    # The brief's min(stopTime or 1, 0.1), measured from startTime so a late start still runs forward.
    span = stop - start if stop is not None and stop > start else 1.0
    stop_time = start + min(span, SHORT_RUN_MAX_TIME)
    log = MessageLog(format_messages=True)
    # Our own, already vetted extraction: fmpy leaves its temporary copy behind when a run raises.
    try:
        # Not validate=True: the schema row has judged the description, and its WARNs must not stop the run.
        result = fmpy.simulate_fmu(str(ctx.unzipped("short-run")), validate=False, fmi_type="CoSimulation",
                                   start_time=start, stop_time=stop_time, logger=log.record,
                                   debug_logging=True)
    except FMICallException as e:
        return FAIL, _call_failure(e, log), RULE_RUN
    outputs = [v.name for v in ctx.md.modelVariables if v.type == "Real" and v.causality == "output"]
    if len(result) == 0:
        return FAIL, "simulate_fmu returned no samples", RULE_RUN
    bad = [n for n in outputs if n in result.dtype.names and not np.all(np.isfinite(result[n]))]
    absent = [n for n in outputs if n not in result.dtype.names]
    if bad:
        return FAIL, f"non-finite values in {_listing(bad)}", RULE_RUN
    if absent:
        return FAIL, f"outputs missing from the result: {_listing(absent)}", RULE_RUN
    return PASS, f"{_plural(len(result), 'sample')} to t = {result['time'][-1]:g} s, " \
                 f"{_plural(len(outputs), 'Real output')} finite"


#: (name, check, names of the checks it needs to have passed), in running order.
CHECKS: tuple[tuple[str, Callable[[_Context], Outcome], tuple[str, ...]], ...] = (
    ("zip", _check_zip, ()),
    ("modelDescription", _check_model_description, ("zip",)),
    ("schema", _check_schema, ("modelDescription",)),
    ("units", _check_units, ("modelDescription",)),
    ("metadata", _check_metadata, ("modelDescription",)),
    ("binary", _check_binary, ("modelDescription",)),
    ("lifecycle", _check_lifecycle, ("binary",)),
    ("state", _check_state, ("lifecycle",)),
    # Needs schema (a FAIL there: fmpy may not read the FMU right) and lifecycle, which drives
    # the same calls: a FAIL there would just repeat.
    ("short run", _check_short_run, ("schema", "lifecycle")),
)


#: The rule a check's unexpected exception is reported under.
_RULES = {"zip": RULE_ZIP, "modelDescription": RULE_MD, "schema": RULE_SCHEMA, "units": RULE_UNIT_DEFINED,
          "metadata": RULE_DESCRIPTION, "binary": RULE_BINARY, "lifecycle": RULE_CALLS, "state": RULE_STATE,
          "short run": RULE_RUN}

# --------------------------------------------------------------------------- public API


def _run_one(name: str, check: Callable[[_Context], Outcome], ctx: _Context) -> CheckResult:
    """Run one check; any exception, from the checker or the FMU's code, is that check's FAIL."""
    cwd = os.getcwd()
    t0 = time.perf_counter()
    try:
        status, detail, *rule = check(ctx)
    except Exception as e:  # broad on purpose: one broken FMU must still give a full table
        # The last line: for a relayed Python traceback that is the error itself.
        lines = str(e).strip().splitlines()
        status, detail, rule = FAIL, type(e).__name__ + (f": {lines[-1]}" if lines else ""), [_RULES[name]]
    finally:
        # fmpy chdirs into binaries/<platform> to load a library and, if loading raises,
        # stays there: relative paths of the next FMU would then point elsewhere.
        os.chdir(cwd)
    return CheckResult(name, status, detail, rule[0] if rule else "", round(time.perf_counter() - t0, 6))


def run_checks(path: str | Path, isolate: bool = True, timeout_s: float = 300.0,
               strict: bool = False) -> list[CheckResult]:
    """Run the whole battery on one FMU.

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.fmu`` file. A missing or unreadable file is a FAIL of the zip
        check, not an exception.
    isolate : bool, optional
        Run the battery in a child Python process (default). The FMU's binary is
        loaded there, so a crash, a hang or a corrupted interpreter (pythonfmu's
        exception path can corrupt a Python host) becomes a FAIL row here.
    timeout_s : float, optional
        Time allowed to the child process.
    strict : bool, optional
        The project's policies (units, complete InitialUnknowns, descriptions) are FAILs, not WARNs.

    Returns
    -------
    list of CheckResult
        One result per entry of :data:`CHECKS`, in order. A check whose
        prerequisite failed or was skipped is ``SKIP`` with the reason in its detail.
    """
    if isolate:
        return _run_isolated(Path(path), timeout_s, strict)
    return run_battery(Path(path), strict=strict)


def _run_isolated(path: Path, timeout_s: float, strict: bool) -> list[CheckResult]:
    import subprocess
    import sys

    # The folder the child extracts into is made and removed here, so that a child that crashes
    # or hangs leaves nothing behind.
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="cosim-check-", ignore_cleanup_errors=True) as workdir:
        command = [sys.executable, "-m", "cosim.check", str(path), workdir, *(["--strict"] if strict else [])]
        try:
            proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
            out, code = proc.stdout, proc.returncode
            why = f"the FMU crashed the checking process ({_exit_text(code)})"
        except subprocess.TimeoutExpired as e:
            out, code = (e.stdout.decode() if isinstance(e.stdout, bytes) else e.stdout) or "", None
            why = f"the FMU hung: no answer within {timeout_s:g} s"
    results = [CheckResult(**json.loads(line)) for line in out.splitlines() if line.startswith("{")]
    if code == 0 and len(results) == len(CHECKS):
        return results
    names = [name for name, _, _ in CHECKS]
    crashed = names[len(results)]
    lost = max(0.0, time.perf_counter() - t0 - sum(r.time_s for r in results))
    results.append(CheckResult(crashed, FAIL, why, RULE_CRASH, round(lost, 6)))
    results += [CheckResult(n, SKIP, f"needs a passing {crashed} check") for n in names[len(results):]]
    return results


def _exit_text(code: int) -> str:
    import signal

    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit status {code}"


def run_battery(path: Path, report: Callable[[CheckResult], None] | None = None,
                workdir: str | Path | None = None, strict: bool = False) -> list[CheckResult]:
    """The battery in this process; ``report`` is called with each result as it is known.

    The FMU is extracted into ``workdir`` (left for its owner to remove), or into a temporary
    folder removed at the end. ``strict`` as in :func:`run_checks`.
    """
    results: list[CheckResult] = []
    # Check name -> the check whose failure stops everything that needs it.
    blocked_by: dict[str, str] = {}
    with contextlib.ExitStack() as stack:
        tmp = workdir if workdir is not None else stack.enter_context(
            tempfile.TemporaryDirectory(prefix="cosim-check-", ignore_cleanup_errors=True))
        ctx = _Context(path=Path(path), workdir=Path(tmp), strict=strict)
        for name, check, needs in CHECKS:
            root = next((blocked_by[n] for n in needs if n in blocked_by), None)
            if root is not None:
                result = CheckResult(name, SKIP, f"needs a passing {root} check")
                blocked_by[name] = root
            else:
                result = _run_one(name, check, ctx)
                if result.status not in USABLE:
                    blocked_by[name] = name
            results.append(result)
            if report:
                report(result)
    return results


def summary_line(results: Sequence[CheckResult]) -> str:
    """``OK: 7 passed, 1 info, 0 warnings, 0 failed, 0 skipped`` (FAIL first when one failed)."""
    n = {s: sum(r.status == s for r in results) for s in STATUSES}
    verdict = "FAIL" if n[FAIL] else "OK"
    return (f"{verdict}: {n[PASS]} passed, {n[INFO]} info, {_plural(n[WARN], 'warning')}, {n[FAIL]} failed, "
            f"{n[SKIP]} skipped")


def format_table(path: str | Path, results: Sequence[CheckResult], failures_only: bool = False) -> str:
    """Render the results for one FMU as a plain-text table with a summary line.

    Parameters
    ----------
    path : str or pathlib.Path
        The FMU, named in the heading.
    results : sequence of CheckResult
        As returned by :func:`run_checks`.
    failures_only : bool, optional
        List only the FAIL rows (the heading and summary are always there).

    Returns
    -------
    str
        The table, without a trailing newline. Multi-line details continue on
        following lines under the detail column; a FAIL, WARN or INFO row ends
        with its rule (``rule: FMI 2.0 §…``).
    """
    rows = [r for r in results if r.status == FAIL] if failures_only else list(results)
    width = max([len("check"), *(len(r.name) for r in results)])
    lines = [f"== {path}"]
    if rows:
        lines.append(f"{'check':<{width}} | result | detail")
        lines.append(f"{'-' * width}-+--------+-{'-' * 40}")
    for r in rows:
        first, *rest = r.detail.splitlines() or [""]
        if r.rule:
            rest.append(f"rule: {r.rule}")
        lines.append(f"{r.name:<{width}} | {r.status:<6} | {first}")
        lines.extend(f"{'':<{width}} | {'':<6} |   {more}" for more in rest)
    lines.append(summary_line(results))
    return "\n".join(lines)


def records(path: str | Path, results: Sequence[CheckResult]) -> list[dict[str, Any]]:
    """The rows of one FMU for ``--format json``: fmu, check, status, rule, detail, time_s (s)."""
    return [{"fmu": str(path), "check": r.name, "status": r.status, "rule": r.rule, "detail": r.detail,
             "time_s": r.time_s} for r in results]


def junit_xml(checked: Sequence[tuple[str | Path, Sequence[CheckResult]]]) -> bytes:
    """JUnit XML of the results: one testsuite per FMU, one testcase per row.

    FAIL is a ``<failure>`` (message: the detail's first line, type: the rule), SKIP a
    ``<skipped>``; WARN and INFO rows pass, with the note in ``<system-out>`` and properties
    ``severity`` and ``rule``.

    Parameters
    ----------
    checked : sequence of (path, results)
        Each FMU and its results, in the order to write them.

    Returns
    -------
    bytes
        The UTF-8 document, with its XML declaration.
    """
    from xml.etree import ElementTree as ET

    root = ET.Element("testsuites", name="cosim check")
    total = {"tests": 0, "failures": 0, "skipped": 0}
    elapsed = 0.0
    for path, results in checked:
        n_fail = sum(r.status == FAIL for r in results)
        n_skip = sum(r.status == SKIP for r in results)
        seconds = sum(r.time_s for r in results)
        suite = ET.SubElement(root, "testsuite", name=str(path), tests=str(len(results)), failures=str(n_fail),
                              errors="0", skipped=str(n_skip), time=f"{seconds:.6f}")
        for r in results:
            case = ET.SubElement(suite, "testcase", classname=Path(path).name, name=r.name, time=f"{r.time_s:.6f}")
            first = (r.detail.splitlines() or [""])[0]
            if r.status == FAIL:
                ET.SubElement(case, "failure", message=first, type=r.rule).text = r.detail
            elif r.status == SKIP:
                ET.SubElement(case, "skipped", message=first)
            elif r.status in (WARN, INFO):
                props = ET.SubElement(case, "properties")
                ET.SubElement(props, "property", name="severity", value=r.status)
                ET.SubElement(props, "property", name="rule", value=r.rule)
                ET.SubElement(case, "system-out").text = f"{r.status}: {r.detail}\n({r.rule})"
        total["tests"] += len(results)
        total["failures"] += n_fail
        total["skipped"] += n_skip
        elapsed += seconds
    for key, value in total.items():
        root.set(key, str(value))
    root.set("errors", "0")
    root.set("time", f"{elapsed:.6f}")
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def check_many(paths: Sequence[str | Path], jobs: int = 1, strict: bool = False):
    """Check FMUs in ``jobs`` parallel child processes; yields ``(path, results)`` in the order given.

    Each FMU already gets its own child process (:func:`run_checks`); ``jobs`` threads only wait
    on them, so N checks run at once in N worker processes.
    """
    from concurrent.futures import ThreadPoolExecutor

    if jobs <= 1:
        for path in paths:
            yield path, run_checks(path, strict=strict)
        return
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        yield from zip(paths, pool.map(lambda p: run_checks(p, strict=strict), paths))


def cmd_check(args: Any) -> int:
    """``python -m cosim check``: a table per FMU, or JSON records; optionally a JUnit XML file.

    Parameters
    ----------
    args : argparse.Namespace
        ``fmus`` (list of paths) and optionally ``quiet`` (only FAIL rows), ``strict``,
        ``format`` (``"table"`` or ``"json"``), ``junit`` (a file to write), ``jobs`` (≥ 1).

    Returns
    -------
    int
        0 when no check failed (WARN and INFO rows do not count) for any FMU, 1 otherwise.
    """
    from atomicio.files import atomic_write_bytes

    quiet = bool(getattr(args, "quiet", False))
    as_json = getattr(args, "format", "table") == "json"
    junit = getattr(args, "junit", None)
    checked = []
    for i, (path, results) in enumerate(check_many(args.fmus, int(getattr(args, "jobs", 1) or 1),
                                                   bool(getattr(args, "strict", False)))):
        checked.append((path, results))
        if not as_json:
            print(("\n" if i else "") + format_table(path, results, failures_only=quiet), flush=True)
    if as_json:
        rows = [rec for path, results in checked for rec in records(path, results)
                if not quiet or rec["status"] == FAIL]
        print(json.dumps(rows, indent=1, ensure_ascii=False), flush=True)
    if junit:
        Path(junit).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(junit, junit_xml(checked))
    return 1 if any(r.status == FAIL for _, results in checked for r in results) else 0


__all__ = ["CHECKS", "FAIL", "INFO", "PASS", "SKIP", "STATUSES", "WARN", "CheckResult", "check_many", "cmd_check",
           "format_table", "junit_xml", "records", "run_checks", "summary_line"]
