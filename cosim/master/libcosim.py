"""Run a system under OSP libcosim (``libcosimpy``), as an independent check of our master.

The system is loaded by libcosim's own SSP loader from the ``SystemStructure.ssd`` that
:func:`cosim.master.system.write_ssd` writes (``CosimExecution.from_ssp_file``): components,
connections and parameter bindings come from the SSD, not from our parser. Start values are
applied as libcosim initial values, and the trajectory is recorded by a time-series observer.

libcosim's ``fixed_step_algorithm`` is a Jacobi scheme: all simulators step in parallel from
the values of the previous exchange, then every connection is transferred. Its initialization
(N iterations of set-inputs/get-outputs in initialization mode, N = number of simulators, then
``exitInitializationMode`` and one more transfer) leaves on each input the output its source
had when leaving initialization, so on [0, h) the plant sees u(x0), the torque the controller
computed in ``exitInitializationMode`` from x0: the same first interval as ``cosim``'s
``ordering="jacobi"``. The result uses the columns and row convention of
:class:`cosim.master.loop.Result`.

libcosim counts time in integer nanoseconds and passes ``doStep`` the communication step
double(t_k+1) - double(t_k), which differs from h by a few ulps (up to 2.8e-16 s at
h = 5e-4 s): the plant's integrator then ends 1e-17 rad away from our master's, which passes
h itself. With those step sizes our Jacobi loop reproduces libcosim's trajectory bit for bit.

``libcosimpy`` is an optional (test) dependency; it is imported when :func:`run_libcosim` runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.master.fmu import release_loaded_pythonfmu_states
from cosim.master.system import SystemError_, read_system

NS_PER_S = 1_000_000_000


@dataclass
class LibcosimResult:
    """Trajectory of a libcosim run, in the layout of :class:`cosim.master.loop.Result`.

    Attributes
    ----------
    columns : list of str
        ``"time"``, then ``component.output`` for every Real output of every component (SSD
        order), then ``component.input`` for every connected Real input (connection order).
    rows : list of list of float
        One row per communication point t_k = k·h, k = 0..N. Outputs are the values at t_k;
        inputs are the values the component used on [t_k, t_k + h) (the last row repeats the
        previous one), as in our master.
    step : float
        Communication step (s).
    wall_time_s : float
        Wall time of the stepping alone (initialization included, loading and retrieval not).
    error : str or None
        libcosim's message when a step failed; the rows recorded until then are kept.
    warnings : list of str
        What was not recorded (Boolean and Integer outputs: see :func:`run_libcosim`).
    """

    columns: list[str]
    rows: list[list[float]]
    step: float
    wall_time_s: float = 0.0
    error: str | None = None
    warnings: list[str] = field(default_factory=list)
    ordering: str = "libcosim fixed-step (Jacobi)"

    def array(self) -> np.ndarray:
        """The rows as an array of shape (len(rows), len(columns))."""
        return np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.columns))

    def column(self, name: str) -> np.ndarray:
        """One column by name, e.g. ``"plant.theta_arm"``."""
        return self.array()[:, self.columns.index(name)]


def _ssd_file(ssd_path: Path) -> Path:
    return ssd_path / "SystemStructure.ssd" if ssd_path.is_dir() else ssd_path


def _step_ns(step: float) -> int:
    ns = int(round(step * NS_PER_S))
    if ns <= 0 or abs(ns - step * NS_PER_S) > 1e-9 * ns:
        raise SystemError_(f"libcosim counts time in integer nanoseconds: step {step!r} s is not a whole "
                           f"number of nanoseconds")
    return ns


def _samples(observer, slave: int, ref: int, n: int) -> dict[int, tuple[int, float]]:
    """Step number → (time point in ns, value) of one observed Real, for steps 0..n.

    libcosimpy 0.0.6 trims the returned arrays by counting step numbers equal to 0, which
    also drops one real sample when the range starts at step 0; so step 0 and steps 1..n are
    fetched separately and merged by step number.
    """
    out: dict[int, tuple[int, float]] = {}
    for first, count in ((0, 2), (1, n)):
        if count <= 0:
            continue
        times, steps, values = observer.time_series_real_samples(slave, ref, from_step=first, sample_count=count)
        for t, s, v in zip(times, steps, values):
            out.setdefault(int(s), (int(t), float(v)))
    return out


def run_libcosim(ssd_path: str | Path, t_end: float, step: float,
                 start_values: dict[str, dict[str, float]] | None = None,
                 log_level: str = "warning") -> LibcosimResult:
    """Co-simulate the system of an SSD with OSP libcosim from 0 to ``t_end``.

    Parameters
    ----------
    ssd_path : str or Path
        A ``SystemStructure.ssd`` (any file name) or the folder holding one, as written by
        :func:`cosim.master.system.write_ssd`, or an ``.ssp`` archive as written by
        :func:`cosim.master.system.write_ssp` (libcosim unpacks it itself); component sources are
        resolved by libcosim relative to the SSD.
    t_end : float
        End time (s); the run makes ``round(t_end / step)`` steps from t = 0.
    step : float
        Communication step (s), a whole number of nanoseconds.
    start_values : dict, optional
        ``{component: {variable: value}}`` set as libcosim initial values (after the SSD's
        parameter bindings, which they override), e.g. ``{"plant": {"theta_arm_0": 0.0349}}``.
        Real, Integer and Boolean variables are accepted.
    log_level : str, optional
        libcosim's (process-wide) log level: trace, debug, info, warning, error or fatal.

    Returns
    -------
    LibcosimResult
        The trajectory with the column names and row convention of our master. Only Real
        variables are recorded: libcosim's time-series observer takes Real and Integer
        variables, and our FMUs' only non-Real output is a Boolean (``in_region``).

    Raises
    ------
    SystemError_
        When the SSD is missing or not valid SSP 1.0 (our reader, for the column layout),
        libcosim cannot load it, or a start value names an unknown component or variable.
    ImportError
        When ``libcosimpy`` is not installed.
    """
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    ssd_path = Path(ssd_path)
    ssd_file = _ssd_file(ssd_path)
    system = read_system(ssd_file)  # the column layout: components in SSD order, connections
    if not (np.isfinite(t_end) and t_end > 0 and np.isfinite(step) and step > 0):
        raise SystemError_(f"need step > 0 and t_end > 0, got step={step!r}, t_end={t_end!r}")
    h_ns = _step_ns(step)
    n_steps = int(round(t_end / step))
    if n_steps < 1:
        raise SystemError_(f"t_end={t_end!r} is less than one step of {step!r} s")
    log_output_level(CosimLogLevel[log_level.upper()])

    try:
        execution = CosimExecution.from_ssp_file(str(ssd_file), step_size=h_ns)
    except AssertionError:
        from libcosimpy._internal import get_last_error_message

        raise SystemError_(f"libcosim cannot load {ssd_file}: {get_last_error_message()}") from None
    index = {info.name.decode(): info.index for info in execution.slave_infos()}
    variables = {name: {v.name.decode(): v for v in execution.slave_variables(i)} for name, i in index.items()}

    setters = {CosimVariableType.REAL: execution.real_initial_value,
               CosimVariableType.INTEGER: lambda s, r, v: execution.integer_initial_value(s, r, int(v)),
               CosimVariableType.BOOLEAN: lambda s, r, v: execution.boolean_initial_value(s, r, bool(v))}
    problems = []
    for comp, values in (start_values or {}).items():
        if comp not in index:
            problems.append(f"{comp}: no component named {comp!r} (have {', '.join(index)})")
            continue
        for var, value in values.items():
            v = variables[comp].get(var)
            setter = setters.get(CosimVariableType(v.type)) if v is not None else None
            if v is None:
                problems.append(f"{comp}.{var}: no such variable")
            elif setter is None or not setter(index[comp], v.reference, value):
                problems.append(f"{comp}.{var}: libcosim refused the initial value {value!r}")
    if problems:
        raise SystemError_("cannot run this system:\n  " + "\n  ".join(problems))

    outputs, skipped = [], []
    for comp in system.components:
        for name, v in variables[comp].items():
            if CosimVariableCausality(v.causality) is CosimVariableCausality.OUTPUT:
                if CosimVariableType(v.type) is CosimVariableType.REAL:
                    outputs.append((comp, name))
                else:
                    skipped.append(f"{comp}.{name}")
    inputs = []
    for comp in system.components:
        for c in system.connections:
            if c.end_element == comp:
                v = variables[comp][c.end_connector]
                if CosimVariableType(v.type) is CosimVariableType.REAL:
                    inputs.append((comp, c.end_connector))
                else:
                    skipped.append(f"{comp}.{c.end_connector}")
    # sized for the whole run: the default buffer keeps only the latest samples, and a long
    # run then came back without its first rows
    observer = CosimObserver.create_time_series(buffer_size=n_steps + 2)
    execution.add_observer(observer)
    for comp, name in outputs + inputs:
        observer.start_time_series(index[comp], variables[comp][name].reference, CosimVariableType.REAL)

    result = LibcosimResult(["time"] + [f"{c}.{n}" for c, n in outputs + inputs], [], step)
    if skipped:
        result.warnings.append(f"not recorded (libcosim's time-series observer takes Real and Integer "
                               f"variables; only Reals are recorded): {', '.join(skipped)}")
    wall = time.perf_counter()
    ok = execution.step(n_steps)
    result.wall_time_s = time.perf_counter() - wall
    done = n_steps
    if not ok:
        from libcosimpy._internal import get_last_error_message

        result.error = get_last_error_message() or f"step failed ({execution.status()})"
        done = int(execution.status().current_time // h_ns)

    series = [_samples(observer, index[c], variables[c][n].reference, done) for c, n in outputs + inputs]
    n_rows = next((k for k in range(done + 1) if not all(k in s for s in series)), done + 1)
    n_out = len(outputs)
    for k in range(n_rows):
        t_ns = series[0][k][0] if series else k * h_ns
        row = [t_ns / NS_PER_S] + [s[k][1] for s in series[:n_out]]
        if k + 1 < n_rows:  # an input observed at step k+1 is the value used on [t_k, t_k+1)
            row += [s[k + 1][1] for s in series[n_out:]]
        else:  # the last row repeats the previous inputs, as our master's does
            row += result.rows[-1][1 + n_out:] if result.rows else [s[k][1] for s in series[n_out:]]
        result.rows.append(row)
    # libcosim loaded its own copies of the FMUs' binaries: the pythonfmu ones need the same
    # exit-time guard as ours (cosim.master.fmu.release_pythonfmu_state)
    release_loaded_pythonfmu_states()
    return result
