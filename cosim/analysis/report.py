"""The report of ``cosim compare``: the side-by-side table, compare.png and JSON-safe records.

Knows nothing of how the runs were made: it reads :func:`cosim.analysis.scenarios.figures`
records (and, for the plot, the master's Results).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from atomicio.files import atomic_path
from cosim.analysis.scenarios import Scenario, figures

#: Controllers compared, in table order: key -> label.
CONTROLLERS = {"tspdc": "T-S PDC", "lqr": "LQR"}
#: Relative difference below which two figures are a tie in the "better" column.
TIE = 0.01


METRICS = (
    ("settling_time_s", "settling time (2 %) [s]", True),
    ("peak_torque_Nm", "peak |tau_in| [N.m]", True),
    ("peak_arm_velocity_rad_s", "peak |omega_arm| [rad/s]", False),
    ("energy_J", "energy int|tau wm|dt [J]", True),
)


def _cell(fig: dict, key: str) -> str:
    if not fig.get("completed"):
        return "-"
    v = fig.get(key)
    if key == "settling_time_s" and v is None:
        return "not settled"
    return "-" if v is None else f"{v:.4g}"


def _better(a: dict, b: dict, key: str, lower_wins: bool) -> str:
    """Which controller wins one metric ("T-S PDC", "LQR", "tie" or "-")."""
    names = list(CONTROLLERS.values())
    if not lower_wins:
        return "-"
    if key == "settling_time_s":
        sa = a.get("settling_time_s") if a.get("settled") else None
        sb = b.get("settling_time_s") if b.get("settled") else None
        if sa is None and sb is None:
            return "-"
        if sa is None or sb is None:
            return names[1] if sa is None else names[0]
        va, vb = sa, sb
    else:
        if not (a.get("completed") and b.get("completed")):
            return "-"
        va, vb = a.get(key), b.get(key)
        if va is None or vb is None:
            return "-"
    if abs(va - vb) <= TIE * max(abs(va), abs(vb)):
        return "tie"
    return names[0] if va < vb else names[1]


def format_table(report: dict) -> str:
    """The side-by-side table of compare.json as text."""
    names = list(CONTROLLERS.values())
    w0, w1, wc = 24, 27, 14
    lines = [f"{'scenario':<{w0}}{'metric':<{w1}}{names[0]:>{wc}}{names[1]:>{wc}}   better"]
    lines.append("-" * (w0 + w1 + 2 * wc + 12))
    for sc in report["scenarios"]:
        a, b = (sc["controllers"][k] for k in CONTROLLERS)
        first = True
        for key, label, lower in METRICS:
            head = sc["label"] if first else ""
            first = False
            lines.append(f"{head:<{w0}}{label:<{w1}}{_cell(a, key):>{wc}}{_cell(b, key):>{wc}}   "
                         f"{_better(a, b, key, lower)}")
        for k, name in CONTROLLERS.items():
            lines.append(f"{'':<{w0}}{'outcome ' + name:<{w1}}{sc['controllers'][k]['outcome']}")
        if a.get("outside_region_fraction"):
            lines.append(f"{'':<{w0}}{'T-S outside its region':<{w1}}"
                         f"{100 * a['outside_region_fraction']:.1f} % of the run (memberships clipped)")
        lines.append(f"{'':<{w0}}{'T-S guarantee':<{w1}}{sc['ts_guarantee']['text']}")
        lines.append("")
    return "\n".join(lines).rstrip()


def plot_compare(results: dict, scs: list[Scenario], path: Path) -> Path:
    """compare.png: arm angle (top) and motor torque (bottom) of both controllers, one column per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(scs), figsize=(4.6 * len(scs), 6.2), sharex=True, squeeze=False)
    for j, sc in enumerate(scs):
        top, bottom = axes[0, j], axes[1, j]
        sane: list[tuple[np.ndarray, np.ndarray]] = []  # (arm angle, torque) of the completed runs
        for k, (key, name) in enumerate(CONTROLLERS.items()):
            res = results[sc.name].get(key)
            if res is None or isinstance(res, str) or len(res.rows) < 2:
                top.plot([], [], color=f"C{k}", label=f"{name} (failed)")
                continue
            fig_k = figures(res, sc)
            t, arm, tau = res.column("time"), np.degrees(res.column("plant.theta_arm")), res.column("plant.tau_in")
            label = name if fig_k["completed"] else f"{name} ({fig_k['outcome']})"
            top.plot(t, arm, color=f"C{k}", label=label)
            bottom.plot(t, tau, color=f"C{k}", label=label)
            if fig_k["completed"]:
                sane.append((arm, tau))
        if sane and len(sane) < len(CONTROLLERS):  # keep a diverged run from squashing the others
            for ax, i in ((top, 0), (bottom, 1)):
                lo = min(float(np.min(v[i])) for v in sane)
                hi = max(float(np.max(v[i])) for v in sane)
                pad = 0.1 * (hi - lo) or 1.0
                ax.set_ylim(lo - pad, hi + pad)
        top.axhline(math.degrees(sc.theta_ref), color="k", ls="--", lw=0.8, label="set-point")
        top.set_title(sc.label)
        top.set_ylabel("arm angle θ_arm [deg]")
        bottom.set_ylabel("motor torque τ_in [N·m]")
        bottom.set_xlabel("time [s]")
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
        top.legend(fontsize=8)
    fig.suptitle("T-S PDC vs LQR (same plant FMU, Gauss-Seidel master)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def json_safe(obj):
    """JSON-safe copy: non-finite floats become null."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
