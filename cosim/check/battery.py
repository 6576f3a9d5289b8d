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

The XML rows run in this process (they load no binary). The binary rows run in the native probe
(:mod:`cosim.check.probe`, ``native/check/probe.c``): a C process per FMU that loads the binary with
dlopen as any C host does, so an undeclared dependency fails to load, and announces each FMI call
before making it, so a crash or a hang is a FAIL row naming the call and its arguments.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.model_description import ModelDescription
from fmpy.validation import validate_fmu

from cosim.check import probe
from cosim.master import archive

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
RULE_LOAD = ("FMI 2.0 §2.1, §2.3 (a binary loads in any C host: every library it needs linked into it or "
             "shipped, none assumed of the host)")
RULE_FUNCTIONS = ('FMI 2.0 §2.1 (the binary exports every fmi2 function of co-simulation; fmi2GetVersion "2.0", '
                  'fmi2GetTypesPlatform "default")')
RULE_INSTANTIATE = "FMI 2.0 §2.1.5 fmi2Instantiate (an instance for any visible and loggingOn; NULL only on failure)"
RULE_MEMORY = ("FMI 2.0 §2.1.5 fmi2FreeInstance (frees all the memory allocated by the functions of the FMU "
               "interface: every allocateMemory block back to freeMemory)")
RULE_LOGGER = "FMI 2.0 §2.1.5 fmi2CallbackFunctions (the logger gets the componentEnvironment given to fmi2Instantiate)"
RULE_CALLS = "FMI 2.0 §2.1.3, §4.2.4 (a valid calling sequence: every call returns fmi2OK or fmi2Warning)"
RULE_RESET = "FMI 2.0 §2.1.6 fmi2Reset (the instance as after fmi2Instantiate: a rerun equals a fresh instance's)"
RULE_WRONG_STATE = ("FMI 2.0 §4.2.4 (fmi2DoStep is allowed only in slaveInitialized: a call in another state is "
                    "not allowed, and an FMU should refuse it with fmi2Error; the standard does not require it)")
RULE_REFERENCE = ("FMI cross-check rules (fmpy.cross_check.validate_signal: at most 10 % of the samples outside "
                  "the band around <Model>_ref.csv)")
RULE_STATUS_WARNING = "FMI 2.0 §2.1.3 (fmi2Warning: legal, but the call did not go as asked)"
RULE_CRASH = "FMI 2.0 §2.1.3 (an FMI function returns a status, fmi2Fatal at worst; it does not end the host)"
RULE_STATE = "FMI 2.0 §2.1.8 (fmi2SetFMUstate restores the state saved by fmi2GetFMUstate, also serialized)"
RULE_RUN = "FMI 2.0 §4.2.2 (fmi2DoStep over the default experiment, finite Real outputs)"

#: The MA FMU Compliance Checker's defaults: the span when the DefaultExperiment has no stopTime (s),
#: and the number of steps when it has no stepSize.
DEFAULT_SPAN = 10.0
DEFAULT_STEPS = 100
#: Most doStep calls of the short run: a run stays ~10 ms for a cheap native FMU (stop time capped).
MAX_SHORT_RUN_STEPS = 1000
#: Most samples of a signal outside the cross-check band (a fraction), as fmpy.cross_check allows.
REFERENCE_OUTLIERS = 0.1
#: Names listed in one detail line before "and N more".
MAX_LISTED = 5
#: Time allowed to each binary row (s) before it counts as hung: the MA FMU Compliance Checker's
#: limit for a whole FMU, so an FMU that it runs in time runs here in time too.
DEFAULT_ROW_TIMEOUT = 60.0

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


@dataclass
class _Context:
    """What earlier checks found out about one FMU, for the later ones."""

    path: Path
    workdir: Path
    strict: bool = False
    md: ModelDescription | None = None
    inspection: archive.Inspection | None = None
    names: list[str] = field(default_factory=list)
    timeout_s: float = DEFAULT_ROW_TIMEOUT
    #: The probe's plan and what it said (set at the first binary row).
    plan: probe.Plan | None = None
    probed: probe.ProbeRun | None = None
    #: The Real values the short run records (``(valueReference, name)``), whether its steps were capped,
    #: and the FMU's reference result (``(where, table or None)``) if it ships one.
    recs: list[tuple[int, str]] = field(default_factory=list)
    capped: bool = False
    reference: tuple[str, dict[str, np.ndarray] | None] | None = None
    #: A row's time measured by the probe (s), used instead of the time of its check here.
    row_time: dict[str, float] = field(default_factory=dict)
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


def _experiment(md: ModelDescription) -> tuple[float, float, float]:
    """``(startTime, stepSize, stopTime)`` (s) from the DefaultExperiment, with the MA checker's defaults:
    stopTime startTime + DEFAULT_SPAN, stepSize (stopTime - startTime) / DEFAULT_STEPS."""
    ex = md.defaultExperiment
    start = _float_or(ex.startTime if ex else None, 0.0)
    step = _float_or(ex.stepSize if ex else None, None)
    stop = _float_or(ex.stopTime if ex else None, None)
    if stop is None or not stop > start:
        stop = start + DEFAULT_SPAN
    if step is None or not step > 0:
        step = (stop - start) / DEFAULT_STEPS
    return start, step, stop


def _real_outputs(md: ModelDescription) -> list[Any]:
    """Real outputs, or all Real variables when there is no Real output, for comparing runs."""
    reals = [v for v in md.modelVariables if v.type == "Real"]
    outputs = [v for v in reals if v.causality == "output"]
    return outputs or reals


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


#: FMI 2.0 §2.2.9's grammar of a structured name, quoted names (``'a b'``) left out: a name matching it is
#: legal, so fmpy's Earley parse of it (~7 ms a name: seconds for a few hundred) can be skipped.
_IDENT = r"[A-Za-z_][A-Za-z0-9_]*(?:\[\d+(?:,\d+)*\])?"
_PLAIN_NAME = re.compile(rf"(?:{_IDENT}(?:\.{_IDENT})*|der\({_IDENT}(?:\.{_IDENT})*(?:,\d+)?\))")


def _validate(path: Path, md: ModelDescription) -> list[str]:
    """fmpy.validation.validate_fmu's problems; when every name is plain (:data:`_PLAIN_NAME`), found
    with fmpy's own steps minus its name parse, which could find nothing in them."""
    if md.variableNamingConvention != "structured" or not all(_PLAIN_NAME.fullmatch(v.name)
                                                              for v in md.modelVariables):
        return validate_fmu(str(path))
    import zipfile

    from fmpy import read_model_description
    from fmpy.model_description import ValidationError

    with zipfile.ZipFile(path) as zf:
        problems = [f'The file path "{f.orig_filename}" contains a backslash.' for f in zf.filelist
                    if "\\" in f.orig_filename]
    try:
        read_model_description(str(path), validate=True, validate_variable_names=False,
                               validate_model_structure=True)
    except ValidationError as e:
        problems = e.problems
    except Exception as e:  # broad as in validate_fmu: any reading error is a problem found
        problems = [str(e)]
    return problems


def _check_schema(ctx: _Context) -> Outcome:
    """fmpy's validation: XML schema, variable names, start values, ModelStructure.

    An incomplete InitialUnknowns list alone is the project's policy (WARN, FAIL with strict);
    anything else fmpy finds is a FAIL.
    """
    problems = _validate(ctx.path, ctx.md)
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
        found.append((WARN, f"no DefaultExperiment: the battery runs {DEFAULT_SPAN:g} s in {DEFAULT_STEPS} steps",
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


def _find_table(ctx: _Context, suffix: str) -> tuple[str, Path] | None:
    """``<model>_ref.csv`` or ``_in.csv`` (``suffix``): in the archive's ``documentation/`` (named after
    modelName or modelIdentifier), else next to the .fmu file as in the FMI cross-check layout."""
    folder = ctx.unzipped("probe")
    for stem in dict.fromkeys([ctx.md.modelName, ctx.inspection.model_identifier]):
        member = f"documentation/{stem}{suffix}"
        if member in ctx.names and (folder / member).is_file():
            return member, folder / member
    beside = ctx.path.with_name(ctx.path.stem + suffix)
    return (beside.name, beside) if beside.is_file() else None


def _read_table(path: Path) -> dict[str, np.ndarray] | None:
    """A cross-check CSV (a header of names, time first; numbers only) as name -> column, or None if
    unreadable. numpy's C reader: fmpy's read_csv takes ~70 ms for 10 000 rows."""
    try:
        with open(path, encoding="utf-8") as f:
            names = [n.strip().strip('"') for n in f.readline().split(",")]
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError, UnicodeDecodeError):  # a third party's file: unreadable is reported, not raised
        return None
    if data.shape[0] < 2 or data.shape[1] != len(names):
        return None
    return {name: data[:, j] for j, name in enumerate(names)}


def _plan(ctx: _Context) -> probe.Plan:
    """The probe's plan for this FMU: its binary, the experiment, the variables compared and recorded."""
    md, cs = ctx.md, ctx.md.coSimulation
    folder = ctx.unzipped("probe")
    start, step, stop = _experiment(md)
    n_steps = max(1, round((stop - start) / step))
    ctx.capped = n_steps > MAX_SHORT_RUN_STEPS
    n_steps = min(n_steps, MAX_SHORT_RUN_STEPS)
    reals = [v for v in md.modelVariables if v.type == "Real"]
    by_name = {v.name: v for v in reals}
    outs = [(v.valueReference, v.name) for v in _real_outputs(md)]
    recs = [(v.valueReference, v.name) for v in reals if v.causality == "output"]
    found = _find_table(ctx, "_ref.csv")
    ctx.reference = None
    if found is not None:
        table = _read_table(found[1])
        ctx.reference = (found[0], table)
        if table is not None:
            recs += [(by_name[n].valueReference, n) for n in list(table)[1:]
                     if n in by_name and (by_name[n].valueReference, n) not in recs]
    inputs, rows = [], np.empty((0, 1))
    found = _find_table(ctx, "_in.csv")
    table = _read_table(found[1]) if found is not None else None
    if table is not None:
        columns = [n for n in list(table)[1:] if n in by_name and by_name[n].causality == "input"]
        inputs = [(by_name[n].valueReference, n) for n in columns]
        rows = np.column_stack([next(iter(table.values()))] + [table[n] for n in columns])
        # The rows the run reaches and one more (to interpolate to its end); the rest are not needed.
        rows = rows[:int(np.searchsorted(rows[:, 0], start + n_steps * step, side="right")) + 1]
    ctx.recs = recs
    binary = folder / archive.binary_member(ctx.inspection.model_identifier)
    return probe.Plan(library=binary, resource_uri=(folder / "resources").as_uri(), guid=md.guid, start=start,
                      step=step, n_steps=n_steps, can_get=bool(cs.canGetAndSetFMUstate),
                      can_serialize=bool(cs.canSerializeFMUstate), result=ctx.workdir / "short_run.f64",
                      outs=outs, recs=recs, needs_python=bool(cs.needsExecutionTool), inputs=inputs,
                      table=rows if inputs else None, table_path=ctx.workdir / "inputs.f64")


def _probe(ctx: _Context) -> probe.ProbeRun:
    """The probe's rows for this FMU, run once (at the first binary row) in one native process."""
    if ctx.probed is None:
        ctx.plan = _plan(ctx)
        ctx.probed = probe.run(ctx.plan, probe.ROWS, ctx.workdir / "plan.txt", ctx.timeout_s)
    return ctx.probed


#: The probe's rule keys -> the rules named.
_PROBE_RULES = {"": "", "load": RULE_LOAD, "functions": RULE_FUNCTIONS, "execution_tool": RULE_EXECUTION_TOOL,
                "calls": RULE_CALLS, "status_warning": RULE_STATUS_WARNING, "instantiate": RULE_INSTANTIATE,
                "reset": RULE_RESET, "state": RULE_STATE, "wrong_state": RULE_WRONG_STATE}


def _said(detail: str) -> str:
    """A detail whose FMU message is a Python traceback (pythonfmu) keeps its last line: the error itself."""
    head, sep, said = detail.partition("; FMU said: ")
    lines = [ln.strip() for ln in said.splitlines() if ln.strip()]
    return head + (f"; FMU said: {lines[-1]}" if sep and lines else "")


def _probe_row(name: str) -> Callable[[_Context], Outcome]:
    """The check of one probe row: its record, a crash in it, and for the short run the result's judgement."""

    def check(ctx: _Context) -> Outcome:
        run = _probe(ctx)
        if name in run.crashed:
            call, how = run.crashed[name]
            what = f"hung in {call}: {how}" if how.startswith("no answer") else f"crashed in {call} {how}"
            if name == "wrong state":
                return WARN, f"{what}: expected fmi2Error for a call not allowed in this state", RULE_WRONG_STATE
            return FAIL, f"{what}: expected it to return a status", RULE_CRASH
        rec = run.rows.get(name)
        if rec is None:
            return SKIP, "not run: the probe stopped before it"
        status, detail, rule = rec["status"], _said(rec["detail"]), _PROBE_RULES.get(rec["rule"], RULE_CALLS)
        if name == "load":  # the probe's path to the extracted binary: the member's name says it shorter
            detail = detail.replace(f"{ctx.unzipped('probe')}{os.sep}", "")
        else:  # the row's own time in the probe; the load row's includes starting the probe
            ctx.row_time[name] = rec["time_s"]
        if name == "short run" and status in USABLE:
            return _judge_short_run(ctx, (status, detail, rule))
        return (status, detail, rule) if status in (FAIL, WARN, INFO) else (status, detail)

    check.__doc__ = f"The probe's {name} row (native/check/probe.c)."
    return check


def _check_memory(ctx: _Context) -> Outcome:
    """Every block the FMU got from allocateMemory was given back by fmi2FreeInstance (over every instance)."""
    run = _probe(ctx)
    if run.leaked:
        return FAIL, (f"{_plural(run.leaked, 'block')} from allocateMemory not given back to freeMemory "
                      f"(first: {run.first_leak}): expected fmi2FreeInstance to free all of them"), RULE_MEMORY
    if not run.allocs:
        return PASS, "allocateMemory not used"
    return PASS, f"{_plural(run.allocs, 'block')} from allocateMemory, all freed by fmi2FreeInstance"


def _check_logger(ctx: _Context) -> Outcome:
    """Every logger call, over every instance the probe made, passed back the componentEnvironment."""
    run = _probe(ctx)
    if run.bad_env:
        return FAIL, (f"{run.bad_env} of {_plural(run.log_n, 'logger call')} passed componentEnvironment "
                      f"{run.first_bad}: expected the componentEnvironment given to fmi2Instantiate"), RULE_LOGGER
    if not run.log_n:
        return PASS, "no message logged"
    return PASS, f"{_plural(run.log_n, 'message')}, each with the componentEnvironment given to fmi2Instantiate"


def _reference_problem(ctx: _Context, data: np.ndarray) -> str | None:
    """The short run against the FMU's reference result by the cross-check rules, or None when it agrees."""
    from fmpy.cross_check import validate_signal

    label, ref = ctx.reference
    if ref is None:
        return f"{label}: not a readable CSV with a time column and two rows: expected a cross-check reference"
    t = data[:, 0]
    t_ref = next(iter(ref.values()))
    t_stop = min(t[-1], t_ref[-1])
    if t_stop <= t[0]:
        return None
    for j, (_, name) in enumerate(ctx.recs, start=1):
        if name not in ref or name == next(iter(ref)):
            continue
        y, y_ref = data[:, j], ref[name]
        _, y_min, y_max, out = validate_signal(t=t, y=y, t_ref=t_ref, y_ref=y_ref, t_start=t[0], t_stop=t_stop)
        if np.sum(out) / len(out) > REFERENCE_OUTLIERS:
            band = np.linspace(t[0], t_stop, len(y_min))
            k = int(np.argmax(out))
            lo, hi = np.interp(t[k], band, y_min), np.interp(t[k], band, y_max)
            off = y[k] - hi if y[k] > hi else lo - y[k]
            return (f"{name} outside the band of {label} at {_plural(int(np.sum(out)), 'sample')} of {len(out)}, "
                    f"first at t = {t[k]:g} s: {y[k]:.6g}, expected {lo:.6g} … {hi:.6g} (off by {off:.3g})")
    return None


def _judge_short_run(ctx: _Context, probe_outcome: tuple[str, str, str]) -> Outcome:
    """The short run's result: finite Real outputs and, when the FMU ships one, its reference result."""
    width = 1 + len(ctx.recs)
    path = ctx.plan.result
    data = np.fromfile(path, dtype="<f8") if path.is_file() else np.empty(0)
    if data.size == 0 or data.size % width:
        return FAIL, "the probe wrote no result: expected one row per communication point", RULE_RUN
    data = data.reshape(-1, width)
    outputs = {v.name for v in ctx.md.modelVariables if v.type == "Real" and v.causality == "output"}
    bad = [n for j, (_, n) in enumerate(ctx.recs, start=1) if n in outputs and not np.all(np.isfinite(data[:, j]))]
    if bad:
        return FAIL, f"non-finite values in {_listing(bad)}: expected finite Real outputs", RULE_RUN
    capped = f" (capped at {MAX_SHORT_RUN_STEPS} steps)" if ctx.capped else ""
    text = (f"{len(data) - 1} steps of {ctx.plan.step:g} s to t = {data[-1, 0]:g} s{capped}, "
            f"{_plural(len(outputs), 'Real output')} finite")
    if ctx.reference is not None:
        problem = _reference_problem(ctx, data)
        if problem:
            return FAIL, problem, RULE_REFERENCE
        text += f"; within the band of {ctx.reference[0]} (cross-check rules)"
    status, detail, rule = probe_outcome
    if status == WARN:
        return WARN, f"{detail}\n{text}", rule
    return PASS, f"{text}; {detail}" if detail else text


#: (name, check, names of the checks it needs to have passed), in running order. The rows from
#: load on are the probe's (one native process per FMU); the logger row sums up all its instances.
CHECKS: tuple[tuple[str, Callable[[_Context], Outcome], tuple[str, ...]], ...] = (
    ("zip", _check_zip, ()),
    ("modelDescription", _check_model_description, ("zip",)),
    ("schema", _check_schema, ("modelDescription",)),
    ("units", _check_units, ("modelDescription",)),
    ("metadata", _check_metadata, ("modelDescription",)),
    ("binary", _check_binary, ("modelDescription",)),
    ("load", _probe_row("load"), ("binary",)),
    ("instantiate", _probe_row("instantiate"), ("load",)),
    ("lifecycle", _probe_row("lifecycle"), ("instantiate",)),
    ("reset", _probe_row("reset"), ("lifecycle",)),
    ("state", _probe_row("state"), ("lifecycle",)),
    # Runs even after a schema FAIL: the binary loaded and stepped, so the run tells something.
    ("short run", _probe_row("short run"), ("lifecycle",)),
    # Last of the probe's rows: an FMU that does not refuse these calls may crash on them.
    ("wrong state", _probe_row("wrong state"), ("lifecycle",)),
    ("logger", _check_logger, ("load",)),
    ("memory", _check_memory, ("load",)),
)


#: The rule a check's unexpected exception is reported under.
_RULES = {"zip": RULE_ZIP, "modelDescription": RULE_MD, "schema": RULE_SCHEMA, "units": RULE_UNIT_DEFINED,
          "metadata": RULE_DESCRIPTION, "binary": RULE_BINARY, "load": RULE_LOAD, "instantiate": RULE_INSTANTIATE,
          "lifecycle": RULE_CALLS, "reset": RULE_RESET, "state": RULE_STATE, "short run": RULE_RUN,
          "wrong state": RULE_WRONG_STATE, "logger": RULE_LOGGER, "memory": RULE_MEMORY}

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
    elapsed = time.perf_counter() - t0 + ctx.row_time.pop(name, 0.0)
    return CheckResult(name, status, detail, rule[0] if rule else "", round(elapsed, 6))


def run_checks(path: str | Path, isolate: bool = True, timeout_s: float = DEFAULT_ROW_TIMEOUT,
               strict: bool = False) -> list[CheckResult]:
    """Run the whole battery on one FMU.

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.fmu`` file. A missing or unreadable file is a FAIL of the zip
        check, not an exception.
    isolate : bool, optional
        Kept for callers: the FMU's binary is always loaded in the native probe process (never
        in this one), so a crash or a hang is a FAIL row naming the FMI call; the XML rows, which
        load no binary, run here.
    timeout_s : float, optional
        Time allowed to each binary row (s; whole seconds, at least 1): a row that takes longer is
        a FAIL naming the call it hung in. The wrong-state row gets at most 5 s.
    strict : bool, optional
        The project's policies (units, complete InitialUnknowns, descriptions) are FAILs, not WARNs.

    Returns
    -------
    list of CheckResult
        One result per entry of :data:`CHECKS`, in order. A check whose
        prerequisite failed or was skipped is ``SKIP`` with the reason in its detail.
    """
    del isolate  # the binary rows are isolated in the probe whatever it says
    return run_battery(Path(path), strict=strict, timeout_s=timeout_s)


def run_battery(path: Path, report: Callable[[CheckResult], None] | None = None,
                workdir: str | Path | None = None, strict: bool = False,
                timeout_s: float = DEFAULT_ROW_TIMEOUT) -> list[CheckResult]:
    """The battery: the XML rows in this process, the binary rows in the native probe; ``report`` is
    called with each result as it is known.

    The FMU is extracted into ``workdir`` (left for its owner to remove), or into a temporary
    folder removed at the end. ``strict`` and ``timeout_s`` as in :func:`run_checks`.
    """
    results: list[CheckResult] = []
    # Check name -> the check whose failure stops everything that needs it.
    blocked_by: dict[str, str] = {}
    with contextlib.ExitStack() as stack:
        tmp = workdir if workdir is not None else stack.enter_context(
            tempfile.TemporaryDirectory(prefix="cosim-check-", ignore_cleanup_errors=True))
        ctx = _Context(path=Path(path), workdir=Path(tmp), strict=strict, timeout_s=timeout_s)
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


def check_many(paths: Sequence[str | Path], jobs: int = 1, strict: bool = False,
               timeout_s: float = DEFAULT_ROW_TIMEOUT):
    """Check FMUs ``jobs`` at a time; yields ``(path, results)`` in the order given.

    Each FMU's binary rows run in its own native probe process (:func:`run_checks`); ``jobs``
    threads make the XML rows (short) and wait on the probes, so N probes run at once.
    ``timeout_s`` as in :func:`run_checks`.
    """
    from concurrent.futures import ThreadPoolExecutor

    def one(path):
        return run_checks(path, strict=strict, timeout_s=timeout_s)

    if jobs <= 1:
        for path in paths:
            yield path, one(path)
        return
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        yield from zip(paths, pool.map(one, paths))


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
                                                   bool(getattr(args, "strict", False)),
                                                   float(getattr(args, "timeout", None) or DEFAULT_ROW_TIMEOUT))):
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
