"""The rows of a run on disk: streamed as raw float64 while it runs, written as CSV after it.

:class:`RowSink` survives a crash of the process that writes it (every flushed row can be read
back); :class:`RowFile` reads them back in blocks, so that a long run never has to fit in memory
as Python lists; :func:`write_csv` and :func:`write_trajectory` write ``trajectory.csv``.
"""

from __future__ import annotations

import csv
import json
import mmap
import os
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from atomicio.files import atomic_path, atomic_write_text
from cosim.master.loop import Result

#: Rows per block when a :class:`RowFile` is read or written as CSV (a few MB at ~30 columns).
BLOCK_ROWS = 8192


class RowSink:
    """Streams the rows of a run as raw float64 to ``path``, flushed now and then, for runs that
    may crash: what is left is every row up to the last flush (:class:`RowFile`).

    About 0.5 µs a row where formatting CSV costs ~35 µs; the CSV is written once, after the run.
    The column names go to ``path`` + ``.columns.json`` at :meth:`header`. ``beat``, if given, is
    the path of a :class:`Heartbeat` file: the sink counts the rows there as they are written, for
    a watcher in another process (one 8-byte store a row).
    """

    def __init__(self, path: Path, flush_every: int = 200, beat: Path | None = None):
        self.path = Path(path)
        self.f = open(self.path, "wb")
        self.n, self.flush_every, self._pack = 0, flush_every, None
        self.beat = Heartbeat(beat) if beat is not None else None
        self._count = self.beat.counters if self.beat is not None else None

    def header(self, columns) -> None:
        atomic_write_text(columns_path(self.path), json.dumps(list(columns)))
        self._pack = struct.Struct(f"<{len(columns)}d").pack
        if self.beat is not None:
            self.beat.event()

    def row(self, values) -> None:
        self.f.write(self._pack(*values))
        self.n += 1
        if self._count is not None:
            self._count[0] = self.n
        if self.n % self.flush_every == 0:
            self.f.flush()

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        try:
            self.f.close()
        finally:
            if self.beat is not None:
                self._count = None
                self.beat.close()


class Heartbeat:
    """Two int64 counters in a small shared file: rows written and other events (a phase reached).

    The process that runs the master writes them (:class:`RowSink` does, a row at a time); the one
    that waits for it reads them to show progress and to notice a run that no longer moves.
    """

    SIZE = 16

    def __init__(self, path: Path, create: bool = False):
        self.path = Path(path)
        if create:
            atomic_write_text(self.path, "\0" * self.SIZE)
        fd = os.open(self.path, os.O_RDWR)
        try:
            self._map = mmap.mmap(fd, self.SIZE)
        finally:
            os.close(fd)
        #: ``counters[0]``: rows written; ``counters[1]``: other events
        self.counters = memoryview(self._map).cast("q")

    def event(self) -> None:
        """Count one event that is not a row (the process started, the FMUs are initialized)."""
        self.counters[1] += 1

    def read(self) -> tuple[int, int]:
        """(rows written, events)."""
        return self.counters[0], self.counters[1]

    def close(self) -> None:
        self.counters.release()
        self._map.close()


def columns_path(path: Path) -> Path:
    return path.with_name(path.name + ".columns.json")


class RowFile:
    """The complete rows a :class:`RowSink` wrote to ``path`` (a crash may cut the last one), read
    back in blocks of numpy arrays: the file is never loaded whole unless asked to
    (:meth:`rows`). Its size is taken when the object is made."""

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            self.columns: list[str] = json.loads(columns_path(self.path).read_text())
        except (OSError, ValueError):
            self.columns = []
        self.width = len(self.columns)
        try:
            size = self.path.stat().st_size
        except OSError:
            size = 0
        self.n = size // (8 * self.width) if self.width else 0

    def __len__(self) -> int:
        return self.n

    def blocks(self, rows: int = BLOCK_ROWS, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
        """Rows ``start`` to ``stop`` as arrays of shape (≤ rows, width), in order.

        The file is open only while a block is read, not between blocks: an iteration given up
        half-way (a full disk while writing them elsewhere) holds nothing open.
        """
        stop = self.n if stop is None else min(stop, self.n)
        k = start
        while k < stop:
            m = min(rows, stop - k)
            with open(self.path, "rb") as f:
                f.seek(k * 8 * self.width)
                block = np.fromfile(f, dtype="<f8", count=m * self.width)
            if len(block) < m * self.width:  # the file shrank meanwhile: what is complete
                m = len(block) // self.width
                if m:
                    yield block[:m * self.width].reshape(m, self.width)
                return
            yield block.reshape(m, self.width)
            k += m

    def last(self) -> np.ndarray | None:
        """The last complete row, or None."""
        block = next(self.blocks(1, self.n - 1), None) if self.n else None
        return block[0] if block is not None else None

    def read(self, names: Iterable[str]) -> np.ndarray:
        """The named columns, all rows: an array of shape (n, len(names))."""
        idx = [self.columns.index(name) for name in names]
        out = np.empty((self.n, len(idx)))
        k = 0
        for block in self.blocks():
            out[k:k + len(block)] = block[:, idx]
            k += len(block)
        return out[:k]

    def take(self, indices: np.ndarray) -> np.ndarray:
        """The rows at the increasing ``indices`` (all columns), read in one pass."""
        indices = np.asarray(indices, dtype=np.int64)
        out = np.empty((len(indices), self.width))
        k = start = 0
        for block in self.blocks():
            stop = start + len(block)
            j = np.searchsorted(indices, stop)
            out[k:j] = block[indices[k:j] - start]
            k, start = j, stop
        return out[:k]

    def rows(self) -> list[list[float]]:
        """Every row as a list of floats (for short runs: ~0.8 KB a row of 30 columns)."""
        out: list[list[float]] = []
        for block in self.blocks():
            out += block.tolist()
        return out


def read_rows(path: Path) -> tuple[list[str], list[list[float]]]:
    """Columns and complete rows written by a :class:`RowSink` (a crash may cut the last row)."""
    rows = RowFile(path)
    return rows.columns, rows.rows()


def write_csv(path: Path, columns: list[str], blocks: Iterable) -> Path:
    """CSV in the FMI cross-check style: "time" first, quoted names, one row per communication point;
    ``blocks`` are arrays (or lists) of rows. Written atomically: ``path`` is the old file or the
    complete new one, never a part (a full disk leaves the old one)."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        csv.writer(f, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n").writerow(columns)
        for block in blocks:
            rows = block.tolist() if isinstance(block, np.ndarray) else block
            # what csv.writer writes for floats under QUOTE_NONNUMERIC (their repr), at 2/3 of its cost
            f.writelines(",".join(map(repr, row)) + "\n" for row in rows)
    return Path(path)


def write_trajectory(result: Result, path: Path) -> Path:
    """:func:`write_csv` of a Result that holds its rows."""
    return write_csv(path, result.columns, [result.rows])
