"""Results of a co-simulation run: trajectory.csv, summary.json and plots."""

from __future__ import annotations

import csv
import json
import math
import re
import struct
from pathlib import Path

import numpy as np

from cosim.master import Result
from cosim.metrics import summarize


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


def run_summary(result: Result, theta_ref: float = 0.0) -> dict:
    """summary.json content: the paper's figures of merit and how the run went."""
    cols = arm_columns(result.columns)
    summary: dict = {}
    if result.rows and cols["theta_arm"] and cols["tau"] and cols["omega_arm"]:
        data = result.array()
        t = data[:, 0]
        ref = data[-1, result.columns.index(cols["theta_ref"])] if cols["theta_ref"] else theta_ref
        summary = summarize(t, data[:, result.columns.index(cols["theta_arm"])],
                            data[:, result.columns.index(cols["omega_arm"])],
                            data[:, result.columns.index(cols["tau"])], theta_ref=ref)
        summary["energy_J"] = energy(t, data[:, result.columns.index(cols["tau"])],
                                     data[:, result.columns.index(find_column(result.columns, "omega_motor")
                                                                  or cols["omega_arm"])])
    steps = max(len(result.rows) - 1, 0)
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
    path.write_text(json.dumps(clean, indent=2) + "\n")
    return path


def plot_result(result: Result, out: Path, title: str = "", theta_ref: float = 0.0) -> list[Path]:
    """arm.png (paper Fig. 2), torque.png (paper Fig. 3) and weights.png from a run."""
    from cosim.plots import plot_trajectory
    from cosim.reference import Trajectory

    cols = arm_columns(result.columns)
    if not result.rows or not cols["theta_arm"]:
        return []
    data = result.array()
    idx = result.columns.index
    x = np.zeros((len(data), 6))
    x[:, 2] = data[:, idx(cols["theta_arm"])]
    x[:, 5] = data[:, idx(cols["omega_arm"])]
    pattern = re.compile(rf"^{re.escape(cols['controller'] or '')}\.w\[(\d+)\]$")
    wcols = sorted((int(m.group(1)), c) for c in result.columns if (m := pattern.match(c)))
    w = data[:, [idx(c) for _, c in wcols]] if wcols else None
    tr = Trajectory(data[:, 0], x, data[:, idx(cols["tau"])], w)
    if cols["theta_ref"]:
        theta_ref = float(data[-1, idx(cols["theta_ref"])])
    return plot_trajectory(tr, out, title=title, theta_ref=theta_ref)
