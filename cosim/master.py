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
import math
import time
from dataclasses import dataclass, field

import numpy as np

from cosim.fmu import Component, FMUError
from cosim.system import System, SystemError_, check_system

ORDERINGS = ("gauss-seidel", "jacobi")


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

    def array(self) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.columns))

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self.columns.index(name)]


class _Unit:
    """A component with its value references resolved once."""

    def __init__(self, name: str, comp: Component, system: System):
        self.name, self.comp = name, comp
        vs = comp.variables
        self.real_out = [n for n, v in vs.items() if v.causality == "output" and v.type == "Real"]
        self.bool_out = [n for n, v in vs.items() if v.causality == "output" and v.type == "Boolean"]
        self.real_out_vr = [vs[n].valueReference for n in self.real_out]
        self.bool_out_vr = [vs[n].valueReference for n in self.bool_out]
        self.inputs = [(c.start_element, c.start_connector, vs[c.end_connector].valueReference, c.end_connector)
                       for c in system.connections if c.end_element == name]
        self.outputs: dict[str, float] = {}

    def read_outputs(self) -> None:
        s = self.comp.slave
        if self.real_out_vr:
            self.outputs.update(zip(self.real_out, self.comp.call("getReal", s.getReal, self.real_out_vr)))
        if self.bool_out_vr:
            self.outputs.update(zip(self.bool_out, map(float, self.comp.call("getBoolean", s.getBoolean,
                                                                               self.bool_out_vr))))


def run(system: System, t_end: float, step: float, ordering: str = "gauss-seidel", t0: float = 0.0,
        start_values: dict[str, dict] | None = None, schedule: Schedule | None = None,
        progress=None, sink=None) -> Result:
    """Co-simulate ``system`` from t0 to t_end with communication step ``step`` (s).

    ``start_values`` (component → {variable: value}) are set in initialization mode after
    the system's own parameter bindings. ``progress(fraction)`` is called now and then;
    ``sink``, if given, gets ``header(columns)`` once and ``row(values)`` per row as they
    are computed (so a crash of the process still leaves them on disk).
    A non-OK status stops the run: ``Result.error`` holds the FMU's message and the rows
    computed so far are kept. Problems found before any step raise SystemError_.
    """
    if ordering not in ORDERINGS:
        raise SystemError_(f"unknown ordering {ordering!r}; use one of {', '.join(ORDERINGS)}")
    if not (math.isfinite(step) and step > 0 and math.isfinite(t_end) and t_end > t0):
        raise SystemError_(f"need step > 0 and t_end > t0, got step={step!r}, t_end={t_end!r}")
    problems = check_system(system)
    values = {c: dict(v) for c, v in system.parameters.items()}
    for comp, vals in (start_values or {}).items():
        values.setdefault(comp, {}).update(vals)
    problems += _check_values(system, values, schedule)
    if problems:
        raise SystemError_("cannot run this system:\n  " + "\n  ".join(problems))

    n_steps = int(round((t_end - t0) / step))
    units: list[_Unit] = []
    result = Result([], [], ordering, step)
    wall = time.perf_counter()
    try:
        for name, path in system.components.items():
            comp = Component(path, name)
            units.append(_Unit(name, comp, system))
            comp.instantiate()
        by_name = {u.name: u for u in units}
        _initialize(units, by_name, values, schedule, t0)
        result.columns = ["time"] + [f"{u.name}.{n}" for u in units for n in u.real_out + u.bool_out] + \
                         [f"{u.name}.{i[3]}" for u in units for i in u.inputs] + \
                         list(schedule.targets if schedule else ())
        sched_targets = _schedule_targets(by_name, schedule)
        if sink is not None:
            sink.header(result.columns)
        last_report = time.perf_counter()
        for k in range(n_steps):
            t = t0 + k * step
            row = [t] + [u.outputs[n] for u in units for n in u.real_out + u.bool_out]
            held = ()
            if schedule is not None:
                held = schedule.at(t) or ()
                _apply_schedule(sched_targets, held or None)
            applied = _step_all(units, by_name, t, step, ordering)
            result.rows.append(row + applied + list(held))
            if sink is not None:
                sink.row(result.rows[-1])
            if progress and time.perf_counter() - last_report > 0.5:
                progress((k + 1) / n_steps)
                last_report = time.perf_counter()
        final = [t0 + n_steps * step] + [u.outputs[n] for u in units for n in u.real_out + u.bool_out]
        result.rows.append(final + (result.rows[-1][len(final):] if result.rows else []))
        if sink is not None:
            sink.row(result.rows[-1])
        for u in units:
            u.comp.terminate()
    except FMUError as e:
        result.error = str(e)
    finally:
        for u in units:
            try:
                u.comp.free()
            except Exception:  # noqa: BLE001 - a broken FMU must not hide the run's own error
                pass
        result.wall_time_s = time.perf_counter() - wall
    if progress:
        progress(1.0)
    return result


def _check_values(system: System, values: dict, schedule: Schedule | None) -> list[str]:
    from cosim.system import _describe

    problems = []
    targets = [tuple(t.split(".", 1)) for t in schedule.targets] if schedule else []
    for comp, var in [(c, v) for c, vs in values.items() for v in vs] + targets:
        if comp not in system.components:
            problems.append(f"{comp}.{var}: no component named {comp!r} (have {', '.join(system.components)})")
            continue
        md, _ = _describe(system.components[comp])
        if md is not None and var not in {v.name for v in md.modelVariables}:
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
        if u.inputs:
            u.comp.call("setReal", u.comp.slave.setReal, [i[2] for i in u.inputs],
                        [by_name[src].outputs[var] for src, var, _, _ in u.inputs])
    for u in units:
        u.comp.exit_initialization()
    for u in units:
        u.read_outputs()


def _schedule_targets(by_name, schedule):
    if schedule is None:
        return []
    out = []
    for target in schedule.targets:
        comp, var = target.split(".", 1)
        out.append((by_name[comp].comp, var))
    return out


def _apply_schedule(targets, values) -> None:
    if values is None:
        return
    for (comp, var), value in zip(targets, values):
        comp.set({var: value})


def _step_all(units, by_name, t, h, ordering) -> list[float]:
    applied = []
    if ordering == "jacobi":
        for u in units:  # all inputs from the previous exchange ...
            applied += _set_inputs(u, by_name)
        for u in units:  # ... then every component steps
            _do_step(u, t, h)
        for u in units:
            u.read_outputs()
    else:
        per_unit = {}
        for u in units:
            per_unit[u.name] = _set_inputs(u, by_name)
            _do_step(u, t, h)
            u.read_outputs()
        applied = [v for u in units for v in per_unit[u.name]]
    return applied


def _set_inputs(u: _Unit, by_name) -> list[float]:
    if not u.inputs:
        return []
    vals = [by_name[src].outputs[var] for src, var, _, _ in u.inputs]
    u.comp.call("setReal", u.comp.slave.setReal, [i[2] for i in u.inputs], vals)
    return vals


def _do_step(u: _Unit, t: float, h: float) -> None:
    u.comp.step(t, h)
