"""Run the master in a child process, so that a crashing or hanging FMU cannot take the caller down.

An FMU is native code in our address space: a segfault, or a pythonfmu slave raising
(its exception path corrupts the hosting interpreter), would otherwise kill `cosim run`
before it could say what happened. The child streams the rows (binary, cheap) as it goes and
writes a status file at the end; the parent rebuilds the Result from both.

The parent owns everything the run needs on disk: the folder the FMUs are extracted into (a
locked folder in the temporary folder, removed on every path, a crashed or killed child
included; one left by a parent that was itself killed is removed by the next run), and the rows
file (where the caller says). The child never outlives the parent (Linux: PR_SET_PDEATHSIG),
ignores SIGINT and SIGHUP (a Ctrl-C in a terminal reaches the whole process group: the parent
alone handles it), and leaves on SIGTERM after flushing its rows. The parent waits for it,
stops it when no new row came for ``step_timeout`` seconds (a hung FMU), and turns SIGINT,
SIGTERM and SIGHUP into :class:`Interrupted` after stopping it.

:func:`run_streamed` leaves the rows on disk (long runs: nothing is held in memory);
:func:`run_isolated` returns them in the Result and writes them as CSV (short runs, ``compare``).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from pathlib import Path

from atomicio.files import LockBusy, atomic_write_text, locked
from cosim.master.loop import Result, Schedule, run
from cosim.master.rows import Heartbeat, RowFile, RowSink, write_csv
from cosim.master.system import System, SystemError_, check_system

#: Seconds without a new row (or, before the first, without the child getting on) after which a
#: run counts as hung and is stopped.
DEFAULT_STEP_TIMEOUT = 60.0
#: Seconds a child gets to leave after SIGTERM before it is killed.
STOP_GRACE_S = 2.0
#: Prefix of the folders a run owns in the temporary folder.
TEMP_PREFIX = "cosim-run-"
#: The signals that stop a run (and raise :class:`Interrupted` in the parent).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: Exit status of a child that left on SIGTERM (its rows flushed).
EXIT_STOPPED = 143
#: Exit status of a child whose parent was gone before it could be tied to it.
EXIT_ORPHANED = 70
_POLL_S = 0.1
#: Seconds the child may take to start (spawn a Python, import numpy and fmpy) whatever the step timeout.
_START_S = 30.0
_PR_SET_PDEATHSIG = 1


class Interrupted(KeyboardInterrupt):
    """A signal (SIGINT, SIGTERM, SIGHUP) stopped the run; the child is gone when this is raised.

    A KeyboardInterrupt, so that callers that handle Ctrl-C handle the others the same way;
    ``exit_code`` is the conventional 128 + signal number (130 for SIGINT, 143 for SIGTERM).
    """

    def __init__(self, signum: int):
        self.signum = signum
        self.name = _signal_name(signum)
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {self.name}")


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """Make SIGINT, SIGTERM and SIGHUP raise :class:`Interrupted` while the block runs.

    Only in the main thread (where Python runs signal handlers); elsewhere nothing changes.
    The handlers in place before are restored at the end.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Interrupted(signum)

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP pending over the block (they are delivered after it): for
    steps that must not be cut in the middle (starting or stopping the child, renaming results)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def owned_tempdir(prefix: str = TEMP_PREFIX) -> Iterator[Path]:
    """A new folder in the temporary folder, locked by this process and removed when the block ends,
    whatever happens in it. Folders with this prefix that nobody holds any more (their process
    was killed) are removed first: the lock is taken before the folder gets its name, so a folder
    with the name and no holder is always a leftover."""
    sweep_tempdirs(prefix)
    base = Path(tempfile.mkdtemp(prefix=f".{prefix}"))
    path = base
    try:
        with locked(base, f"the folder {base}"):
            path = base.with_name(f"{prefix}{base.name[len(prefix) + 1:]}")
            os.rename(base, path)  # the lock file's descriptor follows it
            yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def sweep_tempdirs(prefix: str = TEMP_PREFIX) -> list[Path]:
    """Remove the folders ``prefix*`` of the temporary folder that no process holds; returns them."""
    removed = []
    root = Path(tempfile.gettempdir())
    try:
        candidates = [p for p in root.iterdir() if p.name.startswith(prefix) and p.is_dir()]
    except OSError:
        return removed
    for path in candidates:
        if not (path / ".lock").exists():
            continue  # not one of ours (or not yet): leave it
        try:
            with locked(path, str(path)):
                shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
        except (LockBusy, OSError):
            continue
    return removed


def run_streamed(system: System, t_end: float, step: float, ordering: str, rows_path: Path,
                 start_values: dict | None = None, schedule: Schedule | None = None,
                 progress=None, watch=None, step_timeout: float | None = DEFAULT_STEP_TIMEOUT,
                 report=None) -> Result:
    """Like :func:`cosim.master.loop.run`, in a child process; the rows stay on disk.

    The rows land in ``rows_path`` (raw float64, the column names in ``rows_path.columns.json``;
    read them with :class:`~cosim.master.rows.RowFile`), also when the child crashes, is
    stopped or the parent is interrupted: the caller owns and removes them. The Result holds no
    rows (``n_rows`` and ``last_row`` say how far the run got); an FMU's failure, a crash of the
    child, a hang (no new row for ``step_timeout`` s; None or 0: wait for ever) or a write error
    is ``Result.error``. A system refused before any step raises SystemError_; SIGINT, SIGTERM
    and SIGHUP (main thread) stop the child and raise :class:`Interrupted`.

    ``progress`` and ``watch`` run in the child, so they must be picklable: ``progress(fraction)``
    as in :func:`~cosim.master.loop.run`, and ``watch``, an object with ``header(columns)`` and
    ``row(values)`` that sees every row as it is computed; either may raise
    :class:`~cosim.master.fmu.FMUError` to stop the run with its message (the rows so far are kept).
    ``report(fraction)`` runs here, about twice a second, with the fraction of the rows written.

    The child is tied to the thread that calls this (PR_SET_PDEATHSIG): call it from a thread
    that lives as long as the run, the main thread best.
    """
    problems = check_system(system)  # refuse here, with the full list, before any process starts
    if problems:
        raise SystemError_("cannot run this system:\n  " + "\n  ".join(problems))
    rows_path = Path(rows_path)
    for path in (rows_path, rows_path.with_name(rows_path.name + ".columns.json")):
        path.unlink(missing_ok=True)
    expected = max(int(round(t_end / step)), 0) + 1
    ctx = multiprocessing.get_context("spawn")
    with stop_signals(), owned_tempdir() as workdir:
        beat = Heartbeat(workdir / "heartbeat", create=True)
        status_path = workdir / "status.json"
        child = ctx.Process(target=_child, daemon=True, name="cosim-master",
                            args=(os.getpid(), system, t_end, step, ordering, start_values, schedule, progress,
                                  watch, str(rows_path), str(status_path), str(beat.path), str(workdir)))
        hung = None
        try:
            with deferred_signals():  # the child starts with them blocked, and ignores SIGINT from birth
                child.start()
            hung = _wait(child, beat, step_timeout, expected, report)
        finally:
            with deferred_signals():  # a second Ctrl-C waits until the child is gone
                _stop(child)
                beat.close()
        status = _read_status(status_path)
    rows = RowFile(rows_path)
    last = rows.last()
    result = Result(rows.columns, [], ordering, step, n_rows=len(rows),
                    last_row=last.tolist() if last is not None else None)
    if status is not None and hung is None:
        if status.get("refused"):
            raise SystemError_(status["refused"])
        result.error, result.wall_time_s = status["error"], status["wall_time_s"]
        result.loop_time_s = status["loop_time_s"]
        result.warnings += status.get("warnings", [])
        return result
    where = f"after t = {last[0]:g} s" if last is not None else "before the first step"
    if hung is not None:
        result.error = hung
    elif child.exitcode == EXIT_STOPPED:
        result.error = f"the co-simulation process was stopped (SIGTERM) {where}"
    elif child.exitcode == -signal.SIGKILL:
        result.error = (f"the co-simulation process was killed (SIGKILL: out of memory, or by a user) {where}")
    else:
        result.error = (f"the co-simulation process crashed ({_exit_text(child.exitcode)}) {where}; an FMU "
                        f"crashed it (a pythonfmu slave that raises corrupts the interpreter hosting it)")
    return result


def run_isolated(system: System, t_end: float, step: float, ordering: str, csv_path: Path,
                 start_values: dict | None = None, schedule: Schedule | None = None,
                 progress=None, watch=None, step_timeout: float | None = DEFAULT_STEP_TIMEOUT) -> Result:
    """:func:`run_streamed` for short runs: the Result holds the rows, and the trajectory is written
    to ``csv_path`` (atomically: the rows computed, whatever became of the child; no file when
    there is not even a header). The rows live in a temporary folder of the parent meanwhile."""
    with owned_tempdir() as tmp:
        rows_path = tmp / "rows.bin"
        result = run_streamed(system, t_end, step, ordering, rows_path, start_values=start_values,
                              schedule=schedule, progress=progress, watch=watch, step_timeout=step_timeout)
        rows = RowFile(rows_path)
        result.rows = rows.rows()
        if rows.columns:
            write_csv(csv_path, rows.columns, rows.blocks())
        else:
            Path(csv_path).unlink(missing_ok=True)
    return result


def _wait(child, beat: Heartbeat, step_timeout: float | None, expected: int, report) -> str | None:
    """Wait for the child to end; stop waiting (and say why) when it made no progress for
    ``step_timeout`` s."""
    seen, since = beat.read(), time.monotonic()
    reported = since
    while True:
        child.join(_POLL_S)
        if child.exitcode is not None:
            return None
        now, state = time.monotonic(), beat.read()
        if state != seen:
            seen, since = state, now
        elif step_timeout and now - since > (limit := step_timeout if state[1] else max(step_timeout, _START_S)):
            if not state[1]:
                return f"the co-simulation process did not start within {limit:g} s; it was stopped"
            what = "no new row" if state[1] >= 2 else "the FMUs not loaded and initialized"
            return (f"{what} for {limit:g} s (step timeout {step_timeout:g} s): an FMU hung "
                    f"(a doStep or another call that did not return); the run was stopped")
        if report is not None and now - reported >= 0.5:
            report(min(state[0] / expected, 1.0))
            reported = now


def _stop(child) -> None:
    """End the child: SIGTERM (it flushes its rows and leaves), then SIGKILL after STOP_GRACE_S."""
    if child.pid is None:
        return  # never started
    if child.exitcode is None:
        try:
            os.kill(child.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        child.join(STOP_GRACE_S)
    if child.exitcode is None:
        child.kill()
        child.join()


def _read_status(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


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


def _die_with_parent(parent_pid: int) -> None:
    """Have the kernel kill this process when its parent dies (Linux), and leave if it already has."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the line above: nobody is waiting
        os._exit(EXIT_ORPHANED)


def _child(parent_pid, system, t_end, step, ordering, start_values, schedule, progress, watch, rows_path,
           status_path, beat_path, workdir) -> None:
    import gc

    _die_with_parent(parent_pid)
    for s in (signal.SIGINT, signal.SIGHUP):  # the parent decides; it stops this process with SIGTERM
        signal.signal(s, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)  # blocked by the parent over the start
    gc.disable()  # a corrupted interpreter crashes in the cycle collector first; this child is short-lived
    rows = None
    try:
        rows = RowSink(Path(rows_path), beat=Path(beat_path))
        rows.beat.event()  # started

        def leave(signum, frame):
            try:
                rows.flush()
            finally:
                os._exit(EXIT_STOPPED)

        signal.signal(signal.SIGTERM, leave)
        sink = rows if watch is None else _Tee(rows, watch)
        result = run(system, t_end, step, ordering, start_values=start_values, schedule=schedule,
                     progress=progress, sink=sink, workdir=workdir, keep_rows=False)
        status = {"error": result.error, "wall_time_s": result.wall_time_s, "loop_time_s": result.loop_time_s}
    except SystemError_ as e:
        status = {"refused": str(e)}
    except OSError as e:
        what = f"write {e.filename}" if e.filename else "write the rows"
        status = {"error": f"cannot {what}: {e.strerror or e}", "wall_time_s": 0.0, "loop_time_s": 0.0}
    except Exception as e:  # noqa: BLE001 - reported by the parent; the traceback goes with the warnings
        status = {"error": f"the master failed: {type(e).__name__}: {e}", "wall_time_s": 0.0, "loop_time_s": 0.0,
                  "warnings": [f"the master's failure:\n{traceback.format_exc()}"]}
    if rows is not None:
        try:
            rows.close()
        except OSError as e:
            if not status.get("error") and "refused" not in status:
                status["error"] = f"cannot write the rows: {e.strerror or e}"
    try:
        atomic_write_text(status_path, json.dumps(status))
    except OSError:
        os._exit(1)  # the parent reports a child that ended without a status
    os._exit(0)  # no interpreter teardown: an FMU may have left it corrupted


def _signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def _exit_text(code: int | None) -> str:
    if code is not None and code < 0:
        return f"signal {_signal_name(-code)}"
    return f"exit status {code}"
