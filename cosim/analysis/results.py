"""What a co-simulation run means: the figures of merit (summary.json) and the plots."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from cosim.analysis.metrics import summarize
from cosim.master.loop import Result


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
    from cosim.analysis.plots import plot_trajectory
    from cosim.analysis.reference import Trajectory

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
