"""What a co-simulation run means: the figures of merit (summary.json) and the plots, and the result
folder they land in.

The figures and plots are computed from arrays of the few columns they need, read in blocks from
the rows on disk (:class:`~cosim.master.rows.RowFile`), or from a Result that holds its rows.

The result folder (``--out``) holds one complete result at a time: a run writes into a staging
folder inside it (:func:`staging`) and :func:`commit_result` moves the files in, one atomic
rename each; a run that fails or is interrupted leaves the previous result as it was and puts
what it has into ``failed-run/`` beside it (:func:`keep_failed_run`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from atomicio.files import atomic_write_text
from cosim.analysis.metrics import settling_time, summarize
from cosim.master import trajectory
from cosim.master.isolated import deferred_signals
from cosim.master.loop import Result
from cosim.master.rows import RowFile, write_csv

#: The files of a result, in the order :func:`commit_result` moves them (the summary last).
RESULT_FILES = ("trajectory.csv", "arm.png", "torque.png", "weights.png", "summary.json")
#: The folder beside the result that holds the last failed or interrupted run.
FAILED_RUN = "failed-run"
#: Prefix of the staging folders inside the result folder.
STAGING_PREFIX = ".run-"
#: What earlier versions left in the result folder while a run was going (removed when found).
LEFTOVERS = ("trajectory.rows.bin", "trajectory.rows.bin.columns.json", "trajectory.status.json")


def find_column(columns: list[str], suffix: str, prefer: str | None = None) -> str | None:
    """The column named ``<component>.<suffix>``, preferring component ``prefer``."""
    hits = [c for c in columns if c.endswith("." + suffix)]
    if prefer and f"{prefer}.{suffix}" in hits:
        return f"{prefer}.{suffix}"
    return hits[0] if hits else None


def arm_columns(columns: list[str]) -> dict[str, str | None]:
    """Columns of arm angle, arm velocity, applied torque (the plant's input), set-point, rule weights."""
    arm = find_column(columns, "theta_arm")
    plant = arm.split(".")[0] if arm else None
    controllers = [c.split(".")[0] for c in columns if c.endswith(".tau_in") and not c.startswith(f"{plant}.")]
    return {
        "theta_arm": arm,
        "omega_arm": find_column(columns, "omega_arm", plant),
        "tau": f"{plant}.tau_in" if f"{plant}.tau_in" in columns else find_column(columns, "tau_in"),
        "theta_ref": find_column(columns, "theta_ref"),
        "controller": controllers[0] if controllers else None,
    }


class _Kept:
    """The reading interface of a RowFile over a Result that holds its rows."""

    def __init__(self, result: Result):
        self.columns, self._rows = result.columns, result.rows

    def __len__(self) -> int:
        return len(self._rows)

    def _array(self) -> np.ndarray:
        return np.array(self._rows, dtype=float).reshape(len(self._rows), len(self.columns))

    def last(self) -> np.ndarray | None:
        return np.array(self._rows[-1], dtype=float) if self._rows else None

    def read(self, names) -> np.ndarray:
        return self._array()[:, [self.columns.index(n) for n in names]]

    def take(self, indices) -> np.ndarray:
        return self._array()[np.asarray(indices, dtype=np.int64)]


def _source(result: Result, rows: RowFile | None):
    return rows if rows is not None else _Kept(result)


def _final_ref(src, cols: dict, theta_ref: float) -> float:
    """The set-point at the end of the run: its column's last value, else ``theta_ref``."""
    return float(src.last()[src.columns.index(cols["theta_ref"])]) if cols["theta_ref"] else theta_ref


def run_summary(result: Result, theta_ref: float = 0.0, rows: RowFile | None = None) -> dict:
    """summary.json content: the paper's figures of merit and how the run went.

    The rows are ``rows`` (on disk) or, without it, ``result.rows``; only the five columns the
    figures need are read (40 bytes a row).
    """
    src = _source(result, rows)
    cols = arm_columns(src.columns)
    summary: dict = {}
    n = len(src)
    if n and cols["theta_arm"] and cols["tau"] and cols["omega_arm"]:
        motor = find_column(src.columns, "omega_motor") or cols["omega_arm"]
        t, arm, omega, tau, w_m = src.read(["time", cols["theta_arm"], cols["omega_arm"], cols["tau"], motor]).T
        summary = summarize(t, arm, omega, tau, theta_ref=_final_ref(src, cols, theta_ref))
        summary["energy_J"] = energy(t, tau, w_m)
    steps = max(n - 1, 0)
    summary.update({
        "macro_step_s": result.step,
        "ordering": result.ordering,
        "master": "cosim (fmpy FMU2Slave)",
        "steps": steps,
        "wall_time_s": result.wall_time_s,
        "steps_per_s": steps / result.wall_time_s if result.wall_time_s > 0 else math.nan,
        "real_time_factor": (steps * result.step) / result.wall_time_s if result.wall_time_s > 0 else math.nan,
        # the macro steps alone (with the rows recorded): no loading, instantiation or teardown
        "loop_time_s": result.loop_time_s,
        "loop_real_time_factor": (steps * result.step) / result.loop_time_s if result.loop_time_s > 0 else math.nan,
        "error": result.error,
        "warnings": result.warnings,
    })
    return summary


def energy(t, tau, omega_motor) -> float:
    """Actuator energy ∫|τ·ωm| dt in J (held torque times the sampled motor speed)."""
    t, tau, w = map(np.asarray, (t, tau, omega_motor))
    if len(t) < 2:
        return 0.0
    return float(np.sum(np.abs(tau[:-1] * w[:-1]) * np.diff(t)))


def write_summary(summary: dict, path: Path) -> Path:
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in summary.items()}
    return atomic_write_text(path, json.dumps(clean, indent=2) + "\n")


def plot_result(result: Result, out: Path, title: str = "", theta_ref: float = 0.0,
                rows: RowFile | None = None) -> list[Path]:
    """arm.png (paper Fig. 2), torque.png (paper Fig. 3) and weights.png from a run.

    The rows are ``rows`` (on disk) or, without it, ``result.rows``. A long run is decimated to
    about :data:`~cosim.analysis.plots.MAX_PLOT_POINTS` points a curve, keeping every curve's
    extremes; the settling time marked is the one of all the rows.
    """
    from cosim.analysis.plots import decimation_indices, plot_trajectory

    src = _source(result, rows)
    cols = arm_columns(src.columns)
    if not len(src) or not cols["theta_arm"]:
        return []
    if cols["theta_ref"]:
        theta_ref = _final_ref(src, cols, theta_ref)
    t, arm, omega, tau = src.read(["time", cols["theta_arm"], cols["omega_arm"], cols["tau"]]).T
    e = arm - theta_ref
    settling = settling_time(t, e) if abs(e[0]) > 0 else None
    pattern = re.compile(rf"^{re.escape(cols['controller'] or '')}\.w\[(\d+)\]$")
    numbered = sorted((int(m.group(1)), c) for c in src.columns if (m := pattern.match(c)))
    wcols = [c for _, c in numbered]
    keep = decimation_indices([arm, omega, tau])
    if keep is not None:
        t, arm, omega, tau = t[keep], arm[keep], omega[keep], tau[keep]
    if not wcols:
        w = None
    elif keep is None:
        w = src.read(wcols)
    else:
        w = src.take(keep)[:, [src.columns.index(c) for c in wcols]]
    x = np.zeros((len(t), 6))
    x[:, 2], x[:, 5] = arm, omega
    tr = SimpleNamespace(t=t, x=x, tau=tau, w=w)
    return plot_trajectory(tr, out, title=title, theta_ref=theta_ref, settling=settling)


# -- the result folder --------------------------------------------------------------------------

@contextlib.contextmanager
def staging(out: Path) -> Iterator[Path]:
    """A new, empty staging folder inside the result folder ``out``, removed when the block ends.

    Call it with the lock on ``out`` held: staging folders and :data:`LEFTOVERS` found there are
    then leftovers of a run that was killed, and are removed first.
    """
    out = Path(out)
    for path in out.glob(f"{STAGING_PREFIX}*"):
        shutil.rmtree(path, ignore_errors=True)
    for name in LEFTOVERS:
        (out / name).unlink(missing_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def write_trajectory(path: Path, rows: RowFile, layout: trajectory.Layout | None = None) -> Path:
    """trajectory.csv from the master's rows: with ``layout`` (:mod:`cosim.master.trajectory`:
    one column per signal, inputs at the row of the step they acted on, Booleans 0/1, the
    columns and rows asked for), else the master's rows as they are."""
    if layout is None:
        return write_csv(path, rows.columns, rows.blocks())
    return trajectory.write(path, layout, rows.blocks(), len(rows))


def write_result(stage: Path, result: Result, rows: RowFile, theta_ref: float = 0.0,
                 title: str = "", layout: trajectory.Layout | None = None) -> tuple[list[str], dict]:
    """Write trajectory.csv (:func:`write_trajectory`), summary.json and the plots of a complete
    run into ``stage``; returns the names written and the summary. The summary and plots are
    computed from every row of the master, whatever ``layout`` selects."""
    write_trajectory(stage / "trajectory.csv", rows, layout)
    plots = plot_result(result, stage, title=title, theta_ref=theta_ref, rows=rows)
    summary = run_summary(result, theta_ref=theta_ref, rows=rows)
    write_summary(summary, stage / "summary.json")
    return ["trajectory.csv", *(p.name for p in plots), "summary.json"], summary


def commit_result(stage: Path, out: Path, names: list[str]) -> None:
    """Make the files ``names`` of ``stage`` the result in ``out``: one atomic rename each, the
    trajectory first and summary.json last; result files the new result does not have (a
    weights.png) are removed, and so is an older ``failed-run/``. SIGINT, SIGTERM and SIGHUP wait
    until it is done."""
    with deferred_signals():
        for name in sorted(names, key=lambda n: RESULT_FILES.index(n) if n in RESULT_FILES else -1):
            os.replace(stage / name, out / name)
        for name in RESULT_FILES:
            if name not in names:
                (out / name).unlink(missing_ok=True)
        _remove_tree(out / FAILED_RUN, stage)
        _sync(out)


def keep_failed_run(stage: Path, out: Path, result: Result, rows: RowFile, why: str,
                    theta_ref: float = 0.0, layout: trajectory.Layout | None = None) -> tuple[Path | None, str]:
    """Put a failed or interrupted run beside the result in ``out``: ``failed-run/`` with
    trajectory.partial.csv (the rows computed), summary.partial.json and error.txt, replacing an
    older one. Returns the folder (None when nothing could be written) and a note on what is in it.
    A write error (a full disk) drops the trajectory, then everything; the result in ``out`` is
    never touched. ``layout`` as in :func:`write_trajectory`."""
    folder = stage / FAILED_RUN
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    n = len(rows)
    last = rows.last()
    where = f"{n} rows, up to t = {last[0]:g} s" if last is not None else "no row"
    text = f"{why}\n\n{where}\n"
    note = f"this run's partial trajectory ({where}) and its error are"
    try:
        if rows.columns:
            write_trajectory(folder / "trajectory.partial.csv", rows, layout)
        write_summary(run_summary(result, theta_ref=theta_ref, rows=rows), folder / "summary.partial.json")
        atomic_write_text(folder / "error.txt", text)
    except OSError as e:
        shutil.rmtree(folder, ignore_errors=True)
        rows.path.unlink(missing_ok=True)  # room for the error at least
        folder.mkdir()
        note = f"this run's error (not its partial trajectory: {e.strerror or e}) is"
        try:
            atomic_write_text(folder / "error.txt", f"{text}\nthe partial trajectory could not be written: "
                              f"{e.strerror or e}\n")
        except OSError:
            with deferred_signals():
                _remove_tree(out / FAILED_RUN, stage)
            return None, f"nothing of this run could be kept ({e.strerror or e})"
    with deferred_signals():
        _remove_tree(out / FAILED_RUN, stage)
        os.replace(folder, out / FAILED_RUN)
        _sync(out)
    return out / FAILED_RUN, note


def _remove_tree(path: Path, stage: Path) -> None:
    """Remove the folder ``path`` (if any): renamed into ``stage`` first, so that it goes at once."""
    if path.is_dir():
        gone = stage / f"old-{path.name}"
        os.replace(path, gone)
        shutil.rmtree(gone, ignore_errors=True)


def _sync(folder: Path) -> None:
    """The renames in ``folder`` are on disk when this returns (where the platform allows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
