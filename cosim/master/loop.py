"""Fixed-step co-simulation master on fmpy's FMU2Slave.

Gauss–Seidel steps the components one after the other in system order, each
reading the outputs its predecessors just produced (controller then plant: a
zero-delay sample-and-hold loop). Jacobi steps all of them with the values of the
previous exchange. The FMI 2.0 calling sequence is kept: start values and the
first exchange in initialization mode, and in step mode no output is read after
an input was set without a doStep in between.
"""

from __future__ import annotations

import bisect
import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from cosim.master import ORDERINGS, fastloop
from cosim.master.fmu import Component, FMUError
from cosim.master.system import System, SystemError_, check_system


@dataclass(frozen=True)
class Schedule:
    """Piecewise-constant values of inputs: at t the last row with time ≤ t applies.

    ``targets`` are ``component.variable`` names; ``values`` has shape (len(times), len(targets)).
    """

    times: tuple[float, ...]
    targets: tuple[str, ...]
    values: tuple[tuple[float, ...], ...]

    def at(self, t: float) -> tuple[float, ...] | None:
        k = bisect.bisect_right(self.times, t + 1e-12) - 1
        return self.values[k] if k >= 0 else None


@dataclass
class Result:
    """Trajectory (one row per communication point) and how the run went."""

    columns: list[str]
    rows: list[list[float]]
    ordering: str
    step: float
    wall_time_s: float = 0.0
    error: str | None = None
    warnings: list[str] = field(default_factory=list)
    #: wall time of the macro steps alone (s): no loading, instantiation, initialization, teardown
    loop_time_s: float = 0.0
    #: rows computed: ``len(rows)`` when they are kept, also when only streamed (``keep_rows=False``)
    n_rows: int = 0
    #: the last row computed (None before the first)
    last_row: list[float] | None = None

    def __post_init__(self):
        if self.rows and not self.n_rows:
            self.n_rows = len(self.rows)
        if self.rows and self.last_row is None:
            self.last_row = self.rows[-1]

    def array(self) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.columns))

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self.columns.index(name)]


class _Unit:
    """A component with its value references, arrays and FMI entry points resolved once.

    ``values`` holds the last outputs read (Reals, then Booleans as 0.0/1.0), in the order of
    ``real_out + bool_out``; ``sources`` says where each connected input takes its value from.
    """

    def __init__(self, name: str, comp: Component, system: System):
        self.name, self.comp = name, comp
        vs = comp.variables
        self.real_out = [n for n, v in vs.items() if v.causality == "output" and v.type == "Real"]
        self.bool_out = [n for n, v in vs.items() if v.causality == "output" and v.type == "Boolean"]
        self.inputs = [(c.start_element, c.start_connector, vs[c.end_connector].valueReference, c.end_connector)
                       for c in system.connections if c.end_element == name]
        self.values: list[float] = []
        self.sources: list[tuple[_Unit, int]] = []

    def bind(self, by_name: dict) -> None:
        """Resolve the FMI entry points (after instantiation) and the input sources."""
        vs = self.comp.variables
        self._read_real = self.comp.reader([vs[n].valueReference for n in self.real_out]) if self.real_out else None
        self._read_bool = (self.comp.reader([vs[n].valueReference for n in self.bool_out], "Boolean")
                           if self.bool_out else None)
        self._in_values, self._write = self.comp.writer([i[2] for i in self.inputs]) if self.inputs else (None, None)
        self.step = self.comp.stepper()
        names = {u: {n: k for k, n in enumerate(u.real_out + u.bool_out)} for u in by_name.values()}
        self.sources = [(by_name[src], names[by_name[src]][var]) for src, var, _, _ in self.inputs]

    def read_outputs(self) -> None:
        values = self._read_real()[:] if self._read_real is not None else []
        if self._read_bool is not None:
            values += map(float, self._read_bool()[:])  # a slice first: iterating ctypes arrays is slow
        self.values = values

    def set_inputs(self) -> list[float]:
        """Set every connected input to its source's last output; the values set."""
        if self._write is None:
            return []
        vals = [src.values[k] for src, k in self.sources]
        self._in_values[:] = vals
        self._write()
        return vals


def run(system: System, t_end: float, step: float, ordering: str = "gauss-seidel", t0: float = 0.0,
        start_values: dict[str, dict] | None = None, schedule: Schedule | None = None,
        progress=None, sink=None, workdir: str | None = None, keep_rows: bool = True,
        native: bool = True, components: dict[str, Component] | None = None,
        blocks: list | None = None) -> Result:
    """Co-simulate ``system`` from t0 to t_end with communication step ``step`` (s).

    ``start_values`` (component → {variable: value}) are set in initialization mode after
    the system's own parameter bindings. ``progress(fraction)`` is called now and then;
    ``sink``, if given, gets ``header(columns)`` once and ``row(values)`` per row as they
    are computed (so a crash of the process still leaves them on disk). The FMUs are extracted
    into subfolders of ``workdir`` (default: the system's temporary folder) and removed at the end.
    ``keep_rows=False`` keeps no row in ``Result.rows`` (memory stays flat however long the run:
    the rows go to ``sink`` only); ``Result.n_rows`` and ``Result.last_row`` still tell how far it got.
    A non-OK status stops the run: ``Result.error`` holds the FMU's message and the rows
    computed so far are kept. Problems found before any step raise SystemError_.
    When every component is a native FMU and there is no schedule, the macro steps run in a
    compiled routine (:mod:`cosim.master.fastloop`: the same calls, rows and errors, in
    blocks of steps); ``native=False`` keeps them in Python.
    ``components`` (name → a :class:`Component` of that component's FMU, loaded by the caller)
    runs on these instead of loading the FMUs anew: each is instantiated if it is not, else reset
    (fmi2Reset), and at the end terminated but not freed; the system's FMUs are not re-inspected
    (the caller checked them once) and the values are checked against the components' variables.
    A worker running many cases so loads each FMU once (:mod:`cosim.campaign.worker`).
    ``blocks`` (a list, with no ``sink`` and no ``progress``) receives the rows as float64 arrays
    instead, one per block of steps (shape (n, len(columns)), the final row last as a block of
    one), and ``Result.rows`` stays empty: no Python list per row for a caller that wants arrays.
    """
    if blocks is not None and (sink is not None or progress):
        raise SystemError_("blocks= takes the rows without a sink or progress")
    if ordering not in ORDERINGS:
        raise SystemError_(f"unknown ordering {ordering!r}; use one of {', '.join(ORDERINGS)}")
    if not (math.isfinite(step) and step > 0 and math.isfinite(t_end) and t_end > t0):
        raise SystemError_(f"need step > 0 and t_end > t0, got step={step!r}, t_end={t_end!r}")
    problems = check_system(system) if components is None else []
    values = {c: dict(v) for c, v in system.parameters.items()}
    for comp, vals in (start_values or {}).items():
        values.setdefault(comp, {}).update(vals)
    problems += _check_values(system, values, schedule, components)
    if problems:
        raise SystemError_("cannot run this system:\n  " + "\n  ".join(problems))

    n_steps = int(round((t_end - t0) / step))
    units: list[_Unit] = []
    result = Result([], [], ordering, step)
    last: list[float] = []  # the last row completed
    done = 0  # rows completed
    wall = time.perf_counter()
    try:
        for name, path in system.components.items():
            if components is not None:  # the caller's, loaded once: a fresh instance state
                comp = components[name]
                units.append(_Unit(name, comp, system))
                if comp.instantiated:
                    comp.reset()
                else:
                    comp.instantiate()
                continue
            comp = Component(path, name, workdir=workdir)
            units.append(_Unit(name, comp, system))
            comp.instantiate()
        by_name = {u.name: u for u in units}
        for u in units:
            u.bind(by_name)
        _initialize(units, by_name, values, schedule, t0)
        result.columns = ["time"] + [f"{u.name}.{n}" for u in units for n in u.real_out + u.bool_out] + \
                         [f"{u.name}.{i[3]}" for u in units for i in u.inputs] + \
                         list(schedule.targets if schedule else ())
        sched_targets = _schedule_targets(by_name, schedule)
        if sink is not None:
            sink.header(result.columns)
        last_report = loop_start = time.perf_counter()
        append = result.rows.append if keep_rows and blocks is None else None
        sink_row = sink.row if sink is not None else None
        step_all = _step_jacobi if ordering == "jacobi" else _step_gauss_seidel
        # The rows are many small lists that live until the end: pausing the cyclic garbage
        # collector over the loop spares its repeated scans of them (~4 % of a step); any cycle
        # made meanwhile is collected once it is enabled again.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        fast = None
        if native and schedule is None and fastloop.eligible(units):
            lib = fastloop.library()
            if lib is None:
                result.warnings.append(f"macro steps run in Python: {fastloop.why_not()}")
            else:
                fast = fastloop.Stepper(lib, units, ordering, t0, step, FMUError)

        def python_blocks():
            """The macro steps in Python, one row a block (the native loop's blocks hold up to 200)."""
            for k in range(n_steps):
                t = t0 + k * step
                row = [t]
                for u in units:
                    row += u.values
                if schedule is not None:
                    held = schedule.at(t) or ()
                    _apply_schedule(sched_targets, held or None)
                    row += step_all(units, t, step)
                    row += held
                else:
                    row += step_all(units, t, step)
                yield (row,)

        try:
            source = fast.blocks(n_steps, arrays=blocks is not None) if fast is not None else python_blocks()
            for rows in source:
                if blocks is not None:  # arrays for the caller: no per-row work
                    if len(rows):
                        rows = rows if isinstance(rows, np.ndarray) else np.array(rows, dtype=float)
                        blocks.append(rows)
                        last, done = rows[-1].tolist(), done + len(rows)
                    continue
                if sink_row is None and not progress:  # nothing to do per row: the block at once
                    if rows:
                        last, done = rows[-1], done + len(rows)
                        if append is not None:
                            result.rows += rows
                    continue
                for row in rows:
                    last = row
                    done += 1
                    if append is not None:
                        append(row)
                    if sink_row is not None:
                        sink_row(row)
                    if progress and time.perf_counter() - last_report > 0.5:
                        progress(done / n_steps)
                        last_report = time.perf_counter()
        finally:
            if gc_was_enabled:
                gc.enable()
        result.loop_time_s = time.perf_counter() - loop_start
        final = [t0 + n_steps * step]
        for u in units:
            final += u.values
        final += last[len(final):]  # the inputs (and schedule values) held over the last step
        last = final
        done += 1
        if append is not None:
            append(final)
        if blocks is not None:
            blocks.append(np.array([final], dtype=float))
        if sink is not None:
            sink.row(final)
        for u in units:
            u.comp.terminate()
    except FMUError as e:
        result.error = str(e)
    finally:
        result.n_rows, result.last_row = done, (list(last) if done else None)
        for u in units if components is None else ():  # the caller's are the caller's to free
            try:
                u.comp.free()
            except Exception:  # noqa: BLE001 - a broken FMU must not hide the run's own error
                pass
        result.wall_time_s = time.perf_counter() - wall
    if progress:
        progress(1.0)
    return result


def _check_values(system: System, values: dict, schedule: Schedule | None,
                  components: dict[str, Component] | None = None) -> list[str]:
    from cosim.master.system import describe_fmu

    problems = []
    targets = [tuple(t.split(".", 1)) for t in schedule.targets] if schedule else []
    for comp, var in [(c, v) for c, vs in values.items() for v in vs] + targets:
        if comp not in system.components:
            problems.append(f"{comp}.{var}: no component named {comp!r} (have {', '.join(system.components)})")
            continue
        if components is not None:
            names = components[comp].variables
        else:
            md, _ = describe_fmu(system.components[comp])
            names = {v.name for v in md.modelVariables} if md is not None else {var}
        if var not in names:
            problems.append(f"{comp}.{var}: {system.components[comp].name} has no variable {var!r}")
    return problems


def _initialize(units, by_name, values, schedule, t0) -> None:
    for u in units:
        u.comp.setup(t0)
        u.comp.enter_initialization()
        if values.get(u.name):
            u.comp.set(values[u.name])
    if schedule is not None:
        first = schedule.at(t0)
        if first is not None:
            _apply_schedule(_schedule_targets(by_name, schedule), first)
    # initialization exchange in system order: outputs known in initialization mode feed the inputs
    for u in units:
        u.read_outputs()
    for u in units:
        u.set_inputs()
    for u in units:
        u.comp.exit_initialization()
    for u in units:
        u.read_outputs()


def _schedule_targets(by_name, schedule):
    """One setter per schedule target: a Real through a preallocated writer, others by name."""
    if schedule is None:
        return []
    out = []
    for target in schedule.targets:
        name, var = target.split(".", 1)
        comp = by_name[name].comp
        v = comp.variables.get(var)
        if v is not None and v.type == "Real":
            values, write = comp.writer([v.valueReference], what="set Real")

            def setter(value, values=values, write=write):
                values[0] = value
                write()
        else:
            def setter(value, comp=comp, var=var):
                comp.set({var: value})
        out.append(setter)
    return out


def _apply_schedule(targets, values) -> None:
    if values is None:
        return
    for setter, value in zip(targets, values):
        setter(value)


def _step_gauss_seidel(units, t, h) -> list[float]:
    """Each component in turn: inputs from the latest outputs, doStep, read its outputs."""
    applied = []
    for u in units:
        applied += u.set_inputs()
        u.step(t, h)
        u.read_outputs()
    return applied


def _step_jacobi(units, t, h) -> list[float]:
    """All inputs from the previous exchange, then every component steps, then all are read."""
    applied = []
    for u in units:
        applied += u.set_inputs()
    for u in units:
        u.step(t, h)
    for u in units:
        u.read_outputs()
    return applied
