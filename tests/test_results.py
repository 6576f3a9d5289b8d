"""The row stream of a run (RowSink, read_rows) and trajectory.csv (write_trajectory)."""

from __future__ import annotations

import csv
import io
import math
import random

from cosim.master.loop import Result
from cosim.master.rows import RowSink, columns_path, read_rows, write_trajectory


def _rows(n: int, width: int, seed: int = 0) -> list[list[float]]:
    rng = random.Random(seed)
    specials = [0.0, -0.0, math.inf, -math.inf, 5e-324, 1e308, 0.1]
    return [[k * 1e-3] + [rng.gauss(0, 1) * 10 ** rng.randint(-12, 3) if rng.random() > 0.1 else rng.choice(specials)
                          for _ in range(width - 1)] for k in range(n)]


def test_rows_come_back_bit_for_bit(tmp_path):
    columns, rows = ["time", "a.x", "b.y[1]"], _rows(1000, 3)
    sink = RowSink(tmp_path / "r.bin", flush_every=7)
    sink.header(columns)
    for r in rows:
        sink.row(r)
    sink.close()
    got_columns, got = read_rows(tmp_path / "r.bin")
    assert got_columns == columns
    assert [[v.hex() for v in r] for r in got] == [[v.hex() for v in r] for r in rows]  # -0.0 kept too


def test_a_cut_row_is_dropped_and_flushed_rows_survive_an_unclosed_sink(tmp_path):
    path = tmp_path / "r.bin"
    sink = RowSink(path, flush_every=10)
    sink.header(["time", "x"])
    rows = _rows(25, 2, seed=1)
    for r in rows:
        sink.row(r)
    # not closed (a crashed child): the rows up to the last flush are on disk
    assert read_rows(path)[1] == rows[:20]
    sink.close()
    with open(path, "ab") as f:
        f.write(b"\x00" * 12)  # a row cut in the middle
    assert read_rows(path)[1] == rows


def test_nothing_streamed_reads_as_nothing(tmp_path):
    assert read_rows(tmp_path / "none.bin") == ([], [])
    sink = RowSink(tmp_path / "r.bin")
    sink.header(["time"])
    sink.close()
    assert read_rows(tmp_path / "r.bin") == (["time"], [])
    assert columns_path(tmp_path / "r.bin").exists()


def test_trajectory_csv_is_what_the_csv_module_writes(tmp_path):
    result = Result(["time", "plant.theta_arm", "controller.w[1]"], _rows(500, 3, seed=2), "gauss-seidel", 1e-3)
    text = write_trajectory(result, tmp_path / "t.csv").read_text()
    expected = io.StringIO()
    w = csv.writer(expected, quoting=csv.QUOTE_NONNUMERIC, lineterminator="\n")
    w.writerow(result.columns)
    w.writerows(result.rows)
    assert text == expected.getvalue()
    back = list(csv.reader(io.StringIO(text), quoting=csv.QUOTE_NONNUMERIC))
    assert back[0] == result.columns and [[float(v) for v in r] for r in back[1:]] == result.rows
