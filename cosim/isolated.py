"""Run the master in a child process, so that a crashing FMU cannot take the caller down.

An FMU is native code in our address space: a segfault, or a pythonfmu slave raising
(its exception path corrupts the hosting interpreter), would otherwise kill `cosim run`
before it could say what happened. The child streams trajectory.csv as it goes and
writes a status file at the end; the parent rebuilds the Result from both.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
from pathlib import Path

from cosim.master import Result, Schedule, run
from cosim.results import CsvSink, read_trajectory
from cosim.system import System, SystemError_, check_system


def run_isolated(system: System, t_end: float, step: float, ordering: str, csv_path: Path,
                 start_values: dict | None = None, schedule: Schedule | None = None,
                 progress=None) -> Result:
    """Like :func:`cosim.master.run`, in a child process; the trajectory lands in ``csv_path``."""
    problems = check_system(system)  # refuse here, with the full list, before any process starts
    if problems:
        raise SystemError_("cannot run this system:\n  " + "\n  ".join(problems))
    status_path = csv_path.with_suffix(".status.json")
    status_path.unlink(missing_ok=True)
    ctx = multiprocessing.get_context("spawn")
    child = ctx.Process(target=_child, args=(system, t_end, step, ordering, start_values, schedule, progress,
                                             str(csv_path), str(status_path)))
    child.start()
    child.join()
    columns, rows = read_trajectory(csv_path) if csv_path.exists() else ([], [])
    result = Result(columns, rows, ordering, step)
    if status_path.exists():
        status = json.loads(status_path.read_text())
        status_path.unlink()
        if status.get("refused"):
            raise SystemError_(status["refused"])
        result.error, result.wall_time_s = status["error"], status["wall_time_s"]
    else:
        last = f"after t = {rows[-1][0]:g} s" if rows else "before the first step"
        result.error = (f"the co-simulation process crashed ({_exit_text(child.exitcode)}) {last}; an FMU "
                        f"crashed it (a pythonfmu slave that raises corrupts the interpreter hosting it)")
    return result


def _child(system, t_end, step, ordering, start_values, schedule, progress, csv_path, status_path) -> None:
    import gc

    gc.disable()  # a corrupted interpreter crashes in the cycle collector first; this child is short-lived
    sink = CsvSink(Path(csv_path))
    try:
        result = run(system, t_end, step, ordering, start_values=start_values, schedule=schedule,
                     progress=progress, sink=sink)
        status = {"error": result.error, "wall_time_s": result.wall_time_s}
    except SystemError_ as e:
        status = {"refused": str(e)}
    sink.close()
    Path(status_path).write_text(json.dumps(status))
    os._exit(0)  # no interpreter teardown: an FMU may have left it corrupted


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit status {code}"
