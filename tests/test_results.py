"""The row stream of a run (RowSink, read_rows) and trajectory.csv (write_trajectory)."""

from __future__ import annotations

import csv
import io
import math
import random

import numpy as np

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


def test_the_csv_written_block_by_block_from_the_rows_on_disk_is_the_same(tmp_path):
    """`cosim run` writes trajectory.csv from the rows file in blocks; the bytes are write_trajectory's."""
    from cosim.master.rows import RowFile, write_csv

    columns, rows = ["time", "a.x", "b.y[1]"], _rows(2500, 3, seed=3)
    sink = RowSink(tmp_path / "r.bin")
    sink.header(columns)
    for r in rows:
        sink.row(r)
    sink.close()
    whole = write_trajectory(Result(columns, rows, "gauss-seidel", 1e-3), tmp_path / "whole.csv").read_bytes()
    on_disk = RowFile(tmp_path / "r.bin")
    assert len(on_disk) == 2500 and on_disk.last().tolist() == rows[-1]
    for block_rows in (1, 7, 1000, 10_000):
        path = write_csv(tmp_path / f"blocks{block_rows}.csv", on_disk.columns, on_disk.blocks(block_rows))
        assert path.read_bytes() == whole
    assert on_disk.read(["b.y[1]", "time"]).tolist() == [[r[2], r[0]] for r in rows]
    picks = [0, 5, 1999, 2499]
    assert on_disk.take(picks).tolist() == [rows[k] for k in picks]
    assert sorted(p.name for p in tmp_path.iterdir()) == \
        sorted(["blocks1.csv", "blocks7.csv", "blocks1000.csv", "blocks10000.csv", "r.bin", "r.bin.columns.json",
                "whole.csv"])


def test_a_failed_csv_write_leaves_the_old_file(tmp_path):
    from cosim.master.rows import write_csv

    path = write_csv(tmp_path / "t.csv", ["time"], [[[0.0]]])
    old = path.read_bytes()

    def blocks():
        yield [[1.0]]
        raise OSError(28, "No space left on device")

    try:
        write_csv(path, ["time"], blocks())
    except OSError:
        pass
    assert path.read_bytes() == old and [p.name for p in tmp_path.iterdir()] == ["t.csv"]


def test_decimation_keeps_every_curves_extremes():
    import numpy as np

    from cosim.analysis.plots import decimation_indices

    assert decimation_indices([np.zeros(20_000)]) is None  # short enough: drawn whole
    rng = np.random.default_rng(0)
    n = 600_001
    a, b = np.cumsum(rng.normal(size=n)), rng.normal(size=n)
    b[123_457], b[400_001] = 50.0, -50.0  # single-sample spikes
    keep = decimation_indices([a, b], max_points=20_000)
    assert len(keep) <= 20_010 and np.all(np.diff(keep) > 0) and keep[0] == 0 and keep[-1] == n - 1
    for y in (a, b):
        assert y[keep].max() == y.max() and y[keep].min() == y.min()
    assert {123_457, 400_001} <= set(keep.tolist())


def test_rule_colours_are_distinct_and_the_torque_zoom_skips_the_first_spike():
    from cosim.analysis.plots import rule_colours, torque_zoom_limits

    colours = rule_colours(16)
    assert len(set(colours)) == 16
    t = np.arange(3001) * 1e-3
    tau = 0.05 * np.sin(2 * np.pi * t)
    tau[0], tau[1] = -4.7, 1.9  # the first samples' spike
    lo, hi = torque_zoom_limits(t, tau)
    rest = tau[t >= 0.010]
    assert lo < np.percentile(rest, 1) and hi > np.percentile(rest, 99) and hi - lo < 0.2
    assert not (lo <= tau[0] <= hi)  # the peak is clipped (and marked) in the zoomed panel


def test_the_weights_legend_is_outside_the_axes():
    import matplotlib.pyplot as plt

    from cosim.analysis.plots import weights_figure

    t = np.linspace(0, 1, 200)
    w = np.abs(np.random.default_rng(0).normal(size=(200, 16)))
    fig = weights_figure(t, w / w.sum(axis=1, keepdims=True))
    try:
        fig.tight_layout()
        fig.canvas.draw()
        ax = fig.axes[0]
        box, axes_box = ax.get_legend().get_window_extent(), ax.get_window_extent()
        assert box.x0 >= axes_box.x1 and box.x1 <= fig.bbox.x1  # right of the axes (over no curve), in the figure
        assert len(ax.get_legend().get_texts()) == 16
    finally:
        plt.close(fig)
