"""trajectory.csv: which of the master's columns it holds, how its rows line up, how it is written.

The master's rows (:func:`cosim.master.loop.run`, streamed by :class:`~cosim.master.rows.RowSink`)
hold at row k the outputs read at t_k and the inputs set for the step [t_k, t_k + h]. The CSV
follows what fmpy's ``simulate_fmu`` records for a co-simulation FMU (and what it records for a
container of the same FMUs): the row at t_k holds

* every output as read after the doStep that ended at t_k (row 0: after initialization);
* every input with the value it held over the step that ended at t_k, [t_(k-1), t_k]: the
  master's row k - 1 (row 0: the value set for the first step, at t_0, as fmpy records the
  input it applied at t_0).

So the torque the controller computes from x(t_k) and the plant holds over [t_k, t_k + h] is at
row t_(k+1), beside the controller's output that produced it. An input that then equals its source
in every row (in Gauss–Seidel: an input fed by a component earlier in the order, the torque) is
not a column of its own. Booleans are written 0 or 1.
"""

from __future__ import annotations

import csv
import difflib
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from atomicio.files import atomic_path
from cosim.master.system import System, describe_fmu


class LayoutError(ValueError):
    """A request for trajectory.csv's columns or rows that cannot be met; one line."""


@dataclass(frozen=True)
class Layout:
    """How trajectory.csv is made from the master's rows.

    ``names`` is the header ("time" first); column j comes from the master's column
    ``index[j]``, one row late when ``lagged[j]`` (an input), written 0/1 when ``boolean[j]``.
    ``every``: a row every that many steps, and the last row. ``dropped``: the inputs left out,
    each with the (master's) column it equals.
    """

    names: tuple[str, ...]
    index: tuple[int, ...]
    lagged: tuple[bool, ...]
    boolean: tuple[bool, ...]
    every: int = 1
    dropped: dict[str, str] = field(default_factory=dict)
    #: every signal the run records (the master's columns), for --output's checks
    signals: tuple[str, ...] = ()


def master_columns(system: System, schedule_targets: Iterable[str] = ()) -> list[str]:
    """The columns of :func:`cosim.master.loop.run`'s rows for ``system``, known before the run:
    "time", each component's Real then Boolean outputs, the connected inputs, the schedule's targets."""
    variables = {}
    for name, path in system.components.items():
        md, _ = describe_fmu(path)
        variables[name] = list(md.modelVariables) if md is not None else []
    columns = ["time"]
    for name, vs in variables.items():
        outputs = [v for v in vs if v.causality == "output"]
        columns += [f"{name}.{v.name}" for t in ("Real", "Boolean") for v in outputs if v.type == t]
    columns += [f"{name}.{c.end_connector}" for name in variables for c in system.connections if c.end_element == name]
    return columns + list(schedule_targets)


def final(lay: Layout, blocks: Iterable[np.ndarray], output: Iterable[str] | None, interval: float | None,
          step: float) -> Layout:
    """The layout trajectory.csv is written with: :func:`verified` on the master's rows
    ``blocks``, then the ``output`` columns (None: all) and the rows every ``interval`` s."""
    lay = verified(lay, blocks)
    if output:
        lay = select(lay, output)
    return with_interval(lay, interval, step)


def layout(columns: list[str], system: System, ordering: str) -> Layout:
    """The trajectory.csv layout of a run of ``system`` whose master's rows have ``columns``.

    An input fed, in Gauss–Seidel, by a component earlier in the system order is set from the
    output its source just produced and holds it over the step, so with the row convention above
    it equals its source's column: it is dropped (:func:`verified` puts it back if the data say
    otherwise).
    """
    variables = {}
    for name, path in system.components.items():
        md, _ = describe_fmu(path)
        variables[name] = {v.name: v for v in md.modelVariables} if md is not None else {}
    order = list(system.components)
    feeds = {f"{c.end_element}.{c.end_connector}": c for c in system.connections}
    names, index, lagged, boolean, dropped = ["time"], [0], [False], [False], {}
    for k, col in enumerate(columns[1:], start=1):
        comp, _, var = col.partition(".")
        v = variables.get(comp, {}).get(var)
        is_input = v is not None and v.causality == "input"
        c = feeds.get(col)
        if (c is not None and ordering == "gauss-seidel" and c.start_element in order and comp in order
                and order.index(c.start_element) < order.index(comp)
                and f"{c.start_element}.{c.start_connector}" in columns):
            dropped[col] = f"{c.start_element}.{c.start_connector}"
            continue
        names.append(col)
        index.append(k)
        lagged.append(is_input)
        boolean.append(v is not None and v.type == "Boolean")
    return Layout(tuple(names), tuple(index), tuple(lagged), tuple(boolean), 1, dropped, tuple(columns))


def select(lay: Layout, wanted: Iterable[str]) -> Layout:
    """Only the columns ``wanted`` (after "time", in the order given): CSV names such as
    ``plant.theta_arm``, or a bare variable name (``theta_arm``) that one component outputs, or
    that one column ends with. LayoutError with one line otherwise, naming close matches."""
    picked: list[int] = []
    for name in wanted:
        j = _resolve(lay, name)
        if j not in picked and j != 0:
            picked.append(j)
    keep = [0] + picked
    return replace(lay, names=tuple(lay.names[j] for j in keep), index=tuple(lay.index[j] for j in keep),
                   lagged=tuple(lay.lagged[j] for j in keep), boolean=tuple(lay.boolean[j] for j in keep))


def _resolve(lay: Layout, name: str) -> int:
    if name in lay.names:
        return lay.names.index(name)
    if name in lay.dropped:
        raise LayoutError(f"--output {name}: not a column of its own, it equals {lay.dropped[name]} in every row "
                          f"(docs/cosim.md, trajectory.csv)")
    if "." not in name:
        hits = [j for j, n in enumerate(lay.names) if n.endswith("." + name)]
        if len(hits) > 1:
            lagged = [j for j in hits if not lay.lagged[j]]  # the output, not the inputs it feeds
            hits = lagged if len(lagged) == 1 else hits
        if len(hits) == 1:
            return hits[0]
        if hits:
            raise LayoutError(f"--output {name}: ambiguous, write one of {', '.join(lay.names[j] for j in hits)}")
    close = difflib.get_close_matches(name, lay.names[1:] + tuple(n.split(".", 1)[-1] for n in lay.names[1:]),
                                      n=4, cutoff=0.6)
    close = list(dict.fromkeys(close))
    hint = f"; close matches: {', '.join(close)}" if close else f"; the columns are {', '.join(lay.names[1:6])}, ..."
    raise LayoutError(f"--output {name}: no such variable in this run{hint}")


def interval_steps(interval: float, step: float) -> int:
    """The steps in ``interval`` s, a whole multiple of ``step`` (LayoutError otherwise)."""
    ratio = interval / step
    every = round(ratio) if math.isfinite(ratio) else 0
    if not (every >= 1 and abs(ratio - every) <= 1e-9 * ratio):
        raise LayoutError(f"--output-interval {interval:g} must be a whole multiple of --step {step:g} "
                          f"(e.g. {max(every, 1) * step:g})")
    return int(every)


def with_interval(lay: Layout, interval: float | None, step: float) -> Layout:
    """Rows every ``interval`` s (a whole multiple of ``step``) and the last row; None: every step."""
    return lay if interval is None else replace(lay, every=interval_steps(interval, step))


def verified(lay: Layout, blocks: Iterable[np.ndarray]) -> Layout:
    """``lay`` with every dropped input put back (as a column) whose values, one row late, are not
    those of its source in every row (NaN equals NaN). ``blocks``: the master's rows, in order."""
    if not lay.dropped:
        return lay
    cols = list(lay.signals)
    pairs = {d: (cols.index(d), cols.index(s)) for d, s in lay.dropped.items()}
    equal = dict.fromkeys(pairs, True)
    for block, shifted in _with_previous(blocks):
        for d, (i, s) in pairs.items():
            if equal[d] and not np.array_equal(shifted[:, i], block[:, s], equal_nan=True):
                equal[d] = False
    differ = [d for d in lay.dropped if not equal[d]]
    if not differ:
        return lay
    return replace(lay, names=lay.names + tuple(differ), index=lay.index + tuple(pairs[d][0] for d in differ),
                   lagged=lay.lagged + (True,) * len(differ), boolean=lay.boolean + (False,) * len(differ),
                   dropped={d: s for d, s in lay.dropped.items() if equal[d]})


def _with_previous(blocks: Iterable[np.ndarray]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Each block of rows with the rows one earlier (the first row stands for the one before it)."""
    prev = None
    for block in blocks:
        if not len(block):
            continue
        first = block[:1] if prev is None else prev
        yield block, np.concatenate([first, block[:-1]])
        prev = block[-1:]


def csv_blocks(lay: Layout, blocks: Iterable[np.ndarray], n_rows: int) -> Iterator[list[list]]:
    """The rows of trajectory.csv, block by block, from the master's ``blocks`` (``n_rows`` in all)."""
    index = np.array(lay.index, dtype=np.int64)
    lag = np.flatnonzero(lay.lagged)
    flags = np.flatnonzero(lay.boolean)
    start = 0
    for block, shifted in _with_previous(blocks):
        out = block[:, index]
        out[:, lag] = shifted[:, index[lag]]
        rows = np.arange(start, start + len(block))
        keep = (rows % lay.every == 0) | (rows == n_rows - 1)
        start += len(block)
        out = out[keep] if lay.every > 1 else out
        if len(flags):
            obj = out.astype(object)
            obj[:, flags] = (out[:, flags] != 0).astype(np.int64)
            yield obj.tolist()
        else:
            yield out.tolist()


def write(path: Path, lay: Layout, blocks: Iterable[np.ndarray], n_rows: int) -> Path:
    """Write trajectory.csv (FMI cross-check style: "time" first, quoted names, numbers as
    Python's repr, Booleans 0/1) atomically: ``path`` is the old file or the complete new one."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        csv.writer(f, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n").writerow(lay.names)
        for rows in csv_blocks(lay, blocks, n_rows):
            f.writelines(",".join(map(repr, row)) + "\n" for row in rows)
    return Path(path)
