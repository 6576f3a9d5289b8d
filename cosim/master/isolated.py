"""Run the master in a child process, so that a crashing FMU cannot take the caller down.

An FMU is native code in our address space: a segfault, or a pythonfmu slave raising
(its exception path corrupts the hosting interpreter), would otherwise kill `cosim run`
before it could say what happened. The child streams the rows (binary, cheap) as it goes and
writes a status file at the end; the parent rebuilds the Result from both and writes
trajectory.csv, also after a crash.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
from pathlib import Path

from cosim.master.loop import Result, Schedule, run
from cosim.master.rows import RowSink, columns_path, read_rows, write_trajectory
from cosim.master.system import System, SystemError_, check_system


def run_isolated(system: System, t_end: float, step: float, ordering: str, csv_path: Path,
                 start_values: dict | None = None, schedule: Schedule | None = None,
                 progress=None, watch=None) -> Result:
    """Like :func:`cosim.master.loop.run`, in a child process; the trajectory lands in ``csv_path``
    (the rows computed, whatever became of the child).

    ``progress`` and ``watch`` run in the child, so they must be picklable: ``progress(fraction)``
    as in :func:`~cosim.master.loop.run`, and ``watch``, an object with ``header(columns)`` and
    ``row(values)`` that sees every row as it is computed; either may raise
    :class:`~cosim.master.fmu.FMUError` to stop the run with its message (the rows so far are kept).
    """
    problems = check_system(system)  # refuse here, with the full list, before any process starts
    if problems:
        raise SystemError_("cannot run this system:\n  " + "\n  ".join(problems))
    status_path, rows_path = csv_path.with_suffix(".status.json"), csv_path.with_suffix(".rows.bin")
    for path in (csv_path, status_path, rows_path, columns_path(rows_path)):  # nothing stale is left
        path.unlink(missing_ok=True)
    ctx = multiprocessing.get_context("spawn")
    child = ctx.Process(target=_child, args=(system, t_end, step, ordering, start_values, schedule, progress,
                                             watch, str(rows_path), str(status_path)))
    child.start()
    child.join()
    result = Result(*read_rows(rows_path), ordering, step)
    for path in (rows_path, columns_path(rows_path)):
        path.unlink(missing_ok=True)
    if result.columns:
        write_trajectory(result, csv_path)
    if status_path.exists():
        status = json.loads(status_path.read_text())
        status_path.unlink()
        if status.get("refused"):
            raise SystemError_(status["refused"])
        result.error, result.wall_time_s = status["error"], status["wall_time_s"]
        result.loop_time_s = status["loop_time_s"]
    else:
        last = f"after t = {result.rows[-1][0]:g} s" if result.rows else "before the first step"
        result.error = (f"the co-simulation process crashed ({_exit_text(child.exitcode)}) {last}; an FMU "
                        f"crashed it (a pythonfmu slave that raises corrupts the interpreter hosting it)")
    return result


class _Tee:
    """A row sink that writes the rows and shows them to a watcher; the rows are written first, so a
    watcher that stops the run leaves the row it stopped at on disk."""

    def __init__(self, sink: RowSink, watch):
        self.sink, self.watch = sink, watch

    def header(self, columns) -> None:
        self.sink.header(columns)
        self.watch.header(columns)

    def row(self, values) -> None:
        self.sink.row(values)
        self.watch.row(values)


def _child(system, t_end, step, ordering, start_values, schedule, progress, watch, rows_path, status_path) -> None:
    import gc

    gc.disable()  # a corrupted interpreter crashes in the cycle collector first; this child is short-lived
    rows = RowSink(Path(rows_path))
    sink = rows if watch is None else _Tee(rows, watch)
    try:
        result = run(system, t_end, step, ordering, start_values=start_values, schedule=schedule,
                     progress=progress, sink=sink)
        status = {"error": result.error, "wall_time_s": result.wall_time_s, "loop_time_s": result.loop_time_s}
    except SystemError_ as e:
        status = {"refused": str(e)}
    rows.close()
    Path(status_path).write_text(json.dumps(status))
    os._exit(0)  # no interpreter teardown: an FMU may have left it corrupted


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit status {code}"
