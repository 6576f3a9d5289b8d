"""The rows of a run on disk: streamed as raw float64 while it runs, written as CSV after it.

:class:`RowSink` survives a crash of the process that writes it (every flushed row can be read
back with :func:`read_rows`); :func:`write_trajectory` writes ``trajectory.csv``.
"""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import numpy as np

from cosim.master.loop import Result


class RowSink:
    """Streams the rows of a run as raw float64 to ``path``, flushed now and then, for runs that
    may crash: what is left is every row up to the last flush (:func:`read_rows`).

    About 0.5 µs a row where formatting CSV costs ~35 µs; the CSV is written once, after the run.
    The column names go to ``path`` + ``.columns.json`` at :meth:`header`.
    """

    def __init__(self, path: Path, flush_every: int = 200):
        self.path = Path(path)
        self.f = open(self.path, "wb")
        self.n, self.flush_every, self._pack = 0, flush_every, None

    def header(self, columns) -> None:
        columns_path(self.path).write_text(json.dumps(list(columns)))
        self._pack = struct.Struct(f"<{len(columns)}d").pack

    def row(self, values) -> None:
        self.f.write(self._pack(*values))
        self.n += 1
        if self.n % self.flush_every == 0:
            self.f.flush()

    def close(self) -> None:
        self.f.close()


def columns_path(path: Path) -> Path:
    return path.with_name(path.name + ".columns.json")


def read_rows(path: Path) -> tuple[list[str], list[list[float]]]:
    """Columns and complete rows written by a :class:`RowSink` (a crash may cut the last row)."""
    try:
        columns = json.loads(columns_path(path).read_text())
    except (OSError, ValueError):
        return [], []
    data = np.fromfile(path, dtype="<f8") if path.exists() else np.zeros(0)
    n = len(data) // len(columns) if columns else 0
    return columns, data[:n * len(columns)].reshape(n, len(columns)).tolist()


def write_trajectory(result: Result, path: Path) -> Path:
    """CSV in the FMI cross-check style: "time" first, quoted names, one row per communication point."""
    with open(path, "w", newline="") as f:
        csv.writer(f, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n").writerow(result.columns)
        # what csv.writer writes for floats under QUOTE_NONNUMERIC (their repr), at 2/3 of its cost
        f.writelines(",".join(map(repr, row)) + "\n" for row in result.rows)
    return path
