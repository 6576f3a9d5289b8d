"""``python -m bench.check_corpus DIR``: ``cosim check`` on a folder of other people's FMUs, against other tools.

For every ``.fmu`` under DIR (searched recursively) the table gives

- our verdict and failing rows: one ``python -m cosim check --format json`` run over all the FMUs
  (``--jobs N`` passed on); our time per FMU is the sum of its rows' ``time_s`` (the checks themselves,
  without the interpreter start-up shared by the whole run, whose wall time is printed too);
- fmpy's validation (``fmpy.validation.validate_fmu``) and ``fmpy.simulate_fmu`` over the default experiment
  as a co-simulation, each in a child process with a timeout (pass, or the error text); a crash of the
  child is reported with its signal;
- independent evidence of a defect, from the same child processes: the symbols that the dynamic loader
  cannot resolve in the FMU's binary (``ldd -r``, as a C host would load it, outside CPython), and an
  fmpy replay of ``fmi2GetFMUstate``/``fmi2SetFMUstate`` (and serialization) compared with the continuing
  run, where the capability flags allow it;
- the Modelica Association's FMU Compliance Checker (``--fmucheck PATH`` to its ``fmuCheck.linux64``; the
  column says "not run" without it), run once per FMU with its default stop time and step size
  (``-k cs``: the XML and the co-simulation run only), its summary parsed: errors, warnings, and whether it
  could load the binary.

Each FMU is then classed: *agree* (we FAIL and another tool finds a defect, or we PASS and none does),
*false alarm* (we FAIL, the MA checker and fmpy find nothing and there is no independent evidence),
*miss* (the MA checker reports an error and we PASS), *miss, by evidence* (we PASS, the MA checker does
not fail it, but the evidence above shows a defect), *ours only, confirmed* (we FAIL, the other tools
pass it, but the evidence above confirms a real defect) and *fmpy only* (we PASS, the MA checker passes
or did not run, fmpy's validation or simulation fails). The counts and the median time per FMU (ours and
the MA checker's) follow the table; ``--out FILE.md`` also writes them as markdown (atomically).

The bench only runs things on the folder it is given: it fetches and builds nothing. A corpus is
gathered by hand outside the repository, e.g. the Reference-FMUs built from source (FMI version 2), the
co-simulation linux64 FMUs of the FMI cross-check repository (with their ``<Model>_ref.csv``) and the test
FMUs that public co-simulation projects ship; the MA checker is built from its public source with its FMI
Library. Keep both out of the repository: they are other people's code and binaries.

``--repo DIR`` runs the ``cosim check`` of another checkout of this project (e.g. a branch's worktree)
instead of this one's; the bench itself always comes from here.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from atomicio.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
#: Wall-time limits (s) of the child processes.
SIM_TIMEOUT = 60.0
STATE_TIMEOUT = 30.0
FMUCHECK_TIMEOUT = 60.0
#: Steps taken before the state is saved, and after it (fmpy replay).
STATE_LEAD_STEPS = 3
STATE_REPLAY_STEPS = 5
CELL = 110  # characters of a table cell before it is cut

CLASSES = ("agree", "false alarm", "miss", "miss, by evidence", "ours only, confirmed", "fmpy only", "no verdict")


@dataclass
class Result:
    """Everything gathered on one FMU; the strings are table cells."""

    fmu: Path
    ours: str = "no verdict"  # PASS, FAIL or "no verdict"
    ours_rows: list[str] = field(default_factory=list)  # failing rows, "check: detail"
    ours_time: float | None = None  # s, sum of the rows' time_s
    validation: list[str] | None = None  # fmpy.validation problems; None: not run (child died)
    simulation: str | None = None  # None: OK, else the error text
    sim_detail: str = ""
    undefined: list[str] = field(default_factory=list)  # unresolved symbols of the binary (ldd -r)
    reset: str | None = None  # fmpy replays. None: not applicable / not run; "": equal; text: the difference
    state: str | None = None
    ma: str = "not run"  # OK / FAIL / cannot load / not run
    ma_errors: int | None = None
    ma_warnings: int | None = None
    ma_detail: str = ""
    ma_time: float | None = None  # s, wall time of the MA checker's process

    @property
    def fmpy_failed(self) -> bool:
        return bool(self.validation) or self.simulation is not None

    @property
    def ma_failed(self) -> bool:
        return self.ma in ("FAIL", "cannot load")

    @property
    def evidence(self) -> list[str]:
        """Independent evidence of a defect: unresolved symbols, a state restore that differs."""
        found = []
        if self.undefined:
            found.append("undefined symbol: " + ", ".join(self.undefined[:4])
                         + (f" and {len(self.undefined) - 4} more" if len(self.undefined) > 4 else ""))
        if self.reset:
            found.append(f"fmpy reset replay: {self.reset}")
        if self.state:
            found.append(f"fmpy state replay: {self.state}")
        return found

    @property
    def klass(self) -> str:
        if self.ours == "FAIL":
            if self.ma_failed or self.simulation is not None:
                return "agree"
            if self.evidence:  # before fmpy's validation: its problems may be other than ours
                return "ours only, confirmed"
            return "agree" if self.validation else "false alarm"
        if self.ours == "PASS":
            if self.ma_failed:
                return "miss"
            if self.evidence:  # no other tool fails it, but the loader or a replay shows a defect
                return "miss, by evidence"
            return "fmpy only" if self.fmpy_failed else "agree"
        return "no verdict"


# --------------------------------------------------------------------------------------------- ours

def run_ours(fmus: list[Path], repo: Path, jobs: int, timeout: float) -> tuple[dict[str, list[dict]], float, str]:
    """One ``cosim check --format json`` run over ``fmus`` with the checkout ``repo``.

    Returns the rows of each FMU (keyed by the path as given), the run's wall time (s) and its
    stderr's last line when it produced no JSON.
    """
    jobs_arg = ["--jobs", str(jobs)] if jobs > 1 else []
    cmd = [sys.executable, "-m", "cosim", "check", "--format", "json", *jobs_arg, *map(str, fmus)]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    t = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {}, time.perf_counter() - t, f"cosim check timed out after {timeout:g} s"
    wall = time.perf_counter() - t
    try:
        rows = json.loads(proc.stdout)
    except json.JSONDecodeError:
        tail = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}, no output"])[-1]
        return {}, wall, tail
    by_fmu: dict[str, list[dict]] = {}
    for row in rows:
        by_fmu.setdefault(str(row.get("fmu")), []).append(row)
    return by_fmu, wall, ""


def apply_ours(result: Result, rows: list[dict]) -> None:
    if not rows:
        return
    failed = [r for r in rows if r.get("status") == "FAIL"]
    result.ours = "FAIL" if failed else "PASS"
    result.ours_rows = [f"{r.get('check')}: {' '.join(str(r.get('detail', '')).split())}" for r in failed]
    times = [r["time_s"] for r in rows if isinstance(r.get("time_s"), (int, float))]
    result.ours_time = sum(times) if times else None


# --------------------------------------------------------------------------------------------- fmpy

def _emit(key: str, value) -> None:
    """One line of a child's report (the parent keeps what arrived if the child then dies)."""
    print(json.dumps({key: value}), flush=True)


def undefined_symbols(fmu: str, model_identifier: str) -> list[str]:
    """Symbols of the FMU's linux64 binary that ``ldd -r`` cannot resolve (empty without ldd)."""
    ldd = shutil.which("ldd")
    if ldd is None:
        return []
    member = f"binaries/linux64/{model_identifier}.so"
    with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(fmu) as z:
        if member not in z.namelist():
            return []
        # the whole folder: a binary may load libraries shipped beside it ($ORIGIN)
        z.extractall(tmp, [n for n in z.namelist() if n.startswith("binaries/linux64/")])
        proc = subprocess.run([ldd, "-r", str(Path(tmp, member))], capture_output=True, text=True, timeout=30)
    found = re.findall(r"undefined symbol: ([^\s,]+)", proc.stdout + proc.stderr)
    return sorted(set(found))


def validate_child(fmu: str) -> None:
    """Child process: fmpy's validation (a child too: it takes 40 s on some large modelDescriptions)."""
    from fmpy.validation import validate_fmu

    _emit("validation", [str(p) for p in validate_fmu(fmu)])


def sim_child(fmu: str) -> None:
    """Child process: the binary's unresolved symbols, then simulate_fmu over the default experiment."""
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(fmu, validate=False)
    if md.coSimulation is not None:
        missing = undefined_symbols(fmu, md.coSimulation.modelIdentifier)
        if md.coSimulation.needsExecutionTool:  # e.g. pythonfmu: libpython comes from the host, as declared
            missing = [s for s in missing if not re.match(r"_?Py", s)]
        _emit("undefined", missing)
    try:
        result = simulate_fmu(fmu, validate=False, fmi_type="CoSimulation")
    except Exception as e:  # noqa: BLE001 - any failure of the third-party FMU is the answer
        _emit("simulation", f"{type(e).__name__}: {_first_line(str(e))}")
        return
    stop = float(result["time"][-1]) if len(result) else math.nan
    _emit("simulation", None)
    _emit("sim_detail", f"{len(result)} rows to t={stop:g} s")


def state_child(fmu: str) -> None:
    """Child process: reset and state replays, each on its own instance; the Real outputs must repeat.

    reset: run, fmi2Reset, re-initialize, run again: the same outputs as the first (fresh) run.
    state: save the state, run on, restore it, run again (and through serialization where declared).
    Written apart from the ``reset`` and ``state`` rows of ``cosim check`` (its own step counts and
    step size: the DefaultExperiment's stepSize, else a 500th of its stop time as the MA checker
    does, else 1 ms).
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    try:
        md = read_model_description(fmu, validate=False)
    except Exception:  # noqa: BLE001 - no replay on an unreadable modelDescription: the validation says why
        return
    cs = md.coSimulation
    refs = [v.valueReference for v in md.modelVariables if v.type == "Real" and v.causality == "output"]
    names = [v.name for v in md.modelVariables if v.type == "Real" and v.causality == "output"]
    if cs is None or not refs:
        return
    exp = md.defaultExperiment
    start = float(exp.startTime) if exp is not None and exp.startTime else 0.0
    if exp is not None and exp.stepSize:
        h = float(exp.stepSize)
    elif exp is not None and exp.stopTime:
        h = (float(exp.stopTime) - start) / 500
    else:
        h = 1e-3
    unzipped = extract(fmu)
    try:
        for key, wanted in (("reset", True), ("state", cs.canGetAndSetFMUstate)):
            if not wanted:
                continue
            _emit("stage", key)
            try:
                slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=cs.modelIdentifier,
                                  instanceName=f"{key}-replay")
            except Exception as e:  # noqa: BLE001 - not loadable by fmpy: no replay (other columns say why)
                _emit("skipped", f"{type(e).__name__}: {_first_line(str(e))}")
                return
            try:
                if key == "reset":
                    _reset_replay(slave, start, h, refs, names)
                else:
                    _replay(slave, cs.canSerializeFMUstate, start, h, refs, names)
            except FMICallException as e:  # an FMI call of the replay returned fmi2Error or worse
                _emit(key, f"{e}")
            finally:
                slave.freeInstance()
    finally:
        shutil.rmtree(unzipped, ignore_errors=True)


def _initialized(slave, start: float) -> None:
    slave.setupExperiment(startTime=start)
    slave.enterInitializationMode()
    slave.exitInitializationMode()


def _reset_replay(slave, start: float, h: float, refs: list[int], names: list[str]) -> None:
    """Run STATE_REPLAY_STEPS steps, reset, run them again; emits the first difference ("" for none)."""
    import numpy as np

    def run() -> np.ndarray:
        for k in range(STATE_REPLAY_STEPS):
            slave.doStep(start + k * h, h)
        return np.array(slave.getReal(refs))

    slave.instantiate()
    _initialized(slave, start)
    fresh = run()
    slave.reset()
    _initialized(slave, start)
    _emit("reset", _difference("fmi2Reset and re-initialization", run(), fresh, names, "fresh run"))
    slave.terminate()


def _replay(slave, serialize: bool, start: float, h: float, refs: list[int], names: list[str]) -> None:
    """The round trips of ``state_child`` on a loaded slave; emits the first mismatch ("" for none)."""
    import numpy as np

    slave.instantiate()
    _initialized(slave, start)
    t = start
    for _ in range(STATE_LEAD_STEPS):
        slave.doStep(t, h)
        t += h
    saved_at, state = t, slave.getFMUstate()

    def run_from(t0: float) -> np.ndarray:
        for k in range(STATE_REPLAY_STEPS):
            slave.doStep(t0 + k * h, h)
        return np.array(slave.getReal(refs))

    reference = run_from(saved_at)
    slave.setFMUstate(state)
    mismatch = _difference("fmi2SetFMUstate", run_from(saved_at), reference, names)
    if not mismatch and serialize:
        _emit("stage", "state: the serialization round trip")  # a crash from here on is said to be there
        copy = slave.deSerializeFMUstate(slave.serializeFMUstate(state))
        slave.setFMUstate(copy)
        mismatch = _difference("the serialized state", run_from(saved_at), reference, names)
        slave.freeFMUstate(copy)
    slave.freeFMUstate(state)
    _emit("state", mismatch)
    slave.terminate()


def _difference(how: str, again, reference, names: list[str], other: str = "continuing run") -> str:
    """The Real output of ``again`` (after ``how``) farthest from ``reference`` (the ``other`` run's), or ""."""
    import numpy as np

    diff = np.abs(again - reference)
    if not (np.any(diff > 0) or np.any(np.isnan(again) != np.isnan(reference))):
        return ""
    i = int(np.nanargmax(diff)) if not np.all(np.isnan(diff)) else 0
    return (f"after {how}, {names[i]} = {again[i]:.17g}, {other} {reference[i]:.17g} "
            f"(max |diff| {np.nanmax(diff):.3g})")

def _child(kind: str, fmu: Path, timeout: float) -> tuple[dict, str | None]:
    """Run ``sim_child``/``state_child`` on ``fmu``: what it reported, and why it stopped early (or None)."""
    code = f"import sys; from bench.check_corpus import {kind}; {kind}(sys.argv[1])"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(fmu)], cwd=ROOT, env=env, capture_output=True,
                              text=True, timeout=timeout)
        out, rc, stderr = proc.stdout, proc.returncode, proc.stderr
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        rc, stderr = None, ""
    report: dict = {}
    for line in out.splitlines():
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            continue  # the FMU's own prints
        if isinstance(item, dict):
            report.update(item)
    if rc is None:
        return report, f"timed out after {timeout:g} s"
    if rc < 0:
        return report, f"crashed ({signal.Signals(-rc).name})"
    if rc:
        return report, _first_line((stderr.strip().splitlines() or [f"exit status {rc}"])[-1])
    return report, None


def run_fmpy(result: Result, sim_timeout: float, state_timeout: float) -> None:
    report, stopped = _child("validate_child", result.fmu, sim_timeout)
    result.validation = report.get("validation", [f"validation {stopped}"] if stopped else None)
    report, stopped = _child("sim_child", result.fmu, sim_timeout)
    result.undefined = report.get("undefined", [])
    if "simulation" in report:
        result.simulation = report["simulation"]
        result.sim_detail = report.get("sim_detail", "")
    else:
        result.simulation = stopped or "no result"
    report, stopped = _child("state_child", result.fmu, state_timeout)
    result.reset = report.get("reset")
    result.state = report.get("state")
    if stopped and "stage" in report:  # a crash or a hang, in the replay it had reached
        stage = report["stage"]
        text = f"replay {stopped} in {stage}"
        if stage.startswith("reset"):
            result.reset = text
        else:
            result.state = text


# ------------------------------------------------------------------------------------- MA checker

def parse_fmucheck(log: str, returncode: int | None) -> tuple[str, int | None, int | None, str]:
    """The MA checker's verdict from its log: (OK/FAIL/cannot load, errors, warnings, first problem)."""
    errors = re.search(r"(\d+) Error\(s\)", log)
    warnings = re.search(r"(\d+) Warning\(s\)", log)
    n_err = int(errors.group(1)) if errors else None
    n_warn = int(warnings.group(1)) if warnings else None
    problems = [line for line in log.splitlines() if line.startswith(("[ERROR]", "[FATAL]"))]
    first = _first_line(problems[0]) if problems else ""
    if any("Could not load" in line or "undefined symbol" in line for line in problems):
        return "cannot load", n_err, n_warn, first
    if returncode is None:
        return "FAIL", n_err, n_warn, first or "timed out"
    if returncode < 0:
        return "FAIL", n_err, n_warn, first or f"crashed ({signal.Signals(-returncode).name})"
    if returncode or n_err or problems or errors is None:
        return "FAIL", n_err, n_warn, first or f"exit status {returncode}, no summary"
    return "OK", n_err, n_warn, ""


def run_fmucheck(result: Result, fmucheck: Path, timeout: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        log_file = Path(tmp, "log.txt")
        cmd = [str(fmucheck), "-k", "cs", "-o", str(Path(tmp, "out.csv")), "-e", str(log_file), "-t", tmp,
               str(result.fmu)]
        t = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=tmp)
            rc, stderr = proc.returncode, proc.stderr
        except subprocess.TimeoutExpired:
            rc, stderr = None, ""
        result.ma_time = time.perf_counter() - t
        log = log_file.read_text(errors="replace") if log_file.exists() else ""
    # the summary goes to the log file; keep stderr too in case it did not get that far
    log = log + "\n" + stderr
    result.ma, result.ma_errors, result.ma_warnings, result.ma_detail = parse_fmucheck(log, rc)


# ----------------------------------------------------------------------------------------- report

def _first_line(text: str) -> str:
    return (text.strip().splitlines() or [""])[0]


def _cell(text: str) -> str:
    text = " ".join(text.split()).replace("|", "\\|")
    return text if len(text) <= CELL else text[: CELL - 1] + "…"


def _median(values: list[float | None]) -> float | None:
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def _ma_cell(r: Result) -> str:
    if r.ma == "not run":
        return "not run"
    errors, warnings = ("?" if n is None else n for n in (r.ma_errors, r.ma_warnings))
    counts = f"{errors} err, {warnings} warn"
    return f"{r.ma} ({counts})" + (f": {r.ma_detail}" if r.ma_detail else "")


def report(results: list[Result], base: Path, ours_wall: float, ours_error: str, ma_run: bool) -> str:
    """The markdown table, the counts and the medians."""
    lines = ["| FMU | ours | our failing rows | fmpy validation | fmpy simulate | MA checker | evidence | class "
             "| ours s | MA s |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        validation = ("not run" if r.validation is None else
                      "OK" if not r.validation else f"{len(r.validation)} problem(s): {r.validation[0]}")
        simulate = f"OK ({r.sim_detail})" if r.simulation is None else r.simulation
        cells = [str(r.fmu.relative_to(base)), r.ours, "; ".join(r.ours_rows) or "-", validation, simulate,
                 _ma_cell(r), "; ".join(r.evidence) or "-", r.klass,
                 *("-" if v is None else f"{v:.3f}" for v in (r.ours_time, r.ma_time))]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    counts = {k: sum(r.klass == k for r in results) for k in CLASSES}
    ours_median = _median([r.ours_time for r in results])
    ma_median = _median([r.ma_time for r in results])
    n = len(results)
    lines += ["", f"{n} FMUs: ours FAIL {sum(r.ours == 'FAIL' for r in results)}, "
              f"PASS {sum(r.ours == 'PASS' for r in results)}; "
              f"MA checker {'FAIL or cannot load ' + str(sum(r.ma_failed for r in results)) if ma_run else 'not run'}; "
              f"fmpy validation or simulation fails {sum(r.fmpy_failed for r in results)}.", ""]
    lines += [f"- {k}: {v}" for k, v in counts.items()]
    lines += ["", f"- median time per FMU, ours: {_fmt(ours_median)} (sum of its rows' time_s); "
              f"the whole `cosim check` run: {ours_wall:.2f} s wall, {ours_wall / max(n, 1):.3f} s per FMU",
              f"- median time per FMU, MA checker: {_fmt(ma_median) if ma_run else 'not run'} "
              "(wall time of its process, default stop time and step size, -k cs)"]
    if ours_error:
        lines += ["", f"`cosim check` gave no verdict: {ours_error}"]
    return "\n".join(lines) + "\n"


def _fmt(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.3f} s"


# ------------------------------------------------------------------------------------------- main

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m bench.check_corpus", description=__doc__.split("\n")[0])
    p.add_argument("dir", type=Path, metavar="DIR", help="folder searched recursively for .fmu files")
    p.add_argument("--fmucheck", type=Path, metavar="PATH", help="the MA FMU Compliance Checker's executable")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="FMUs checked at once (default 1)")
    p.add_argument("--out", type=Path, metavar="FILE.md", help="also write the report here")
    p.add_argument("--repo", type=Path, default=ROOT, metavar="DIR",
                   help="checkout whose `cosim check` runs (default: this one)")
    p.add_argument("--timeout", type=float, default=SIM_TIMEOUT, metavar="S",
                   help=f"limit of each fmpy simulation and MA checker run in s (default {SIM_TIMEOUT:g})")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    base = args.dir.resolve()
    fmus = sorted(base.rglob("*.fmu"))
    if not fmus:
        print(f"error: no .fmu file under {args.dir}", file=sys.stderr)
        return 2
    if args.fmucheck is not None and not os.access(args.fmucheck, os.X_OK):
        print(f"error: --fmucheck {args.fmucheck} is not an executable file", file=sys.stderr)
        return 2
    jobs = max(1, args.jobs)
    results = [Result(fmu) for fmu in fmus]
    rows, wall, ours_error = run_ours(fmus, args.repo.resolve(), jobs, timeout=120.0 + 30.0 * len(fmus))
    for r in results:
        apply_ours(r, rows.get(str(r.fmu), []))

    def others(r: Result) -> None:
        run_fmpy(r, args.timeout, STATE_TIMEOUT)
        if args.fmucheck is not None:
            run_fmucheck(r, args.fmucheck.resolve(), args.timeout)

    with ThreadPoolExecutor(jobs) as pool:
        list(pool.map(others, results))
    text = report(results, base, wall, ours_error, args.fmucheck is not None)
    print(text, end="")
    if args.out is not None:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
