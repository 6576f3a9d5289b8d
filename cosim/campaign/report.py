"""The report of a campaign folder: cases.csv, cases.parquet, report.md and the plots, from its store.

Every file is written atomically. The plots (matplotlib, Agg): histograms of the settling time and
the peak torque, the settling time against the two plant parameters that influence it most (ranked
by |Spearman ρ|, scipy.stats.spearmanr, over the cases that settled), and the worst case's trajectory
(that case run again with its rows kept).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from atomicio.files import atomic_path, atomic_write_text
from cosim.campaign.store import METRICS

#: The columns of cases.csv after the plant parameters.
TAIL = ("theta_ref", "step", "ordering", *METRICS, "certified", "status", "error", "wall_time_s")


def passed(row: dict, settling_max_s: float, peak_max: float) -> bool:
    """A case passes when it ran, settled within ``settling_max_s`` and kept |τ_in| ≤ ``peak_max``."""
    s, p = row.get("settling_time_s"), row.get("peak_torque_Nm")
    return row["status"] == "ok" and s is not None and s <= settling_max_s and p is not None and p <= peak_max


def write_csv(rows: list[dict], params: list[str], path: Path) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = ["id", "idx", *params, *TAIL]
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else r.get(c) for c in cols])
    return atomic_write_text(path, buf.getvalue())


def write_parquet(rows: list[dict], params: list[str], path: Path) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = ["id", "idx", *params, *TAIL, "inputs"]
    table = pa.table({c: [r.get(c) for r in rows] for c in cols})
    with atomic_path(path) as partial:
        pq.write_table(table, str(partial))
    return path


def spearman_ranking(rows: list[dict], params: list[str]) -> list[tuple[str, float]]:
    """Plant parameters by |Spearman ρ| of the settling time against them (cases that settled)."""
    import numpy as np
    from scipy.stats import spearmanr

    ok = [r for r in rows if r["status"] == "ok" and r["settling_time_s"] is not None
          and math.isfinite(r["settling_time_s"])]
    out = []
    if len(ok) < 3:
        return out
    s = np.array([r["settling_time_s"] for r in ok])
    for p in params:
        x = np.array([r[p] for r in ok])
        if np.ptp(x) == 0 or np.ptp(s) == 0:
            continue
        rho = float(spearmanr(x, s).statistic)
        if math.isfinite(rho):
            out.append((p, rho))
    return sorted(out, key=lambda pr: -abs(pr[1]))


def worst(rows: list[dict], n: int = 10) -> list[dict]:
    """The failed cases first, then by settling time, then by peak torque (largest first)."""
    def key(r):
        s = r.get("settling_time_s")
        return (r["status"] == "ok", -(s if s is not None else math.inf), -(r.get("peak_torque_Nm") or 0.0))
    return sorted(rows, key=key)[:n]


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def report_text(rows: list[dict], params: list[str], settling_max_s: float, peak_max: float,
                ranking: list[tuple[str, float]], title: str) -> str:
    """report.md: the counts, the pass rate, the settling-time figures, the worst cases."""
    n = len(rows)
    ok = [r for r in rows if r["status"] == "ok"]
    npass = sum(passed(r, settling_max_s, peak_max) for r in rows)
    settle = [r["settling_time_s"] for r in ok if r["settling_time_s"] is not None]
    peaks = [r["peak_torque_Nm"] for r in ok if r["peak_torque_Nm"] is not None]
    lines = [f"# Campaign report: {title}", "",
             f"- cases: {n} ({len(ok)} ran, {n - len(ok)} failed)",
             f"- pass rate: {npass}/{n} = {100 * npass / n if n else 0:.1f} % (settled within {settling_max_s:g} s"
             + (f", peak |tau_in| <= {peak_max:g} N.m" if math.isfinite(peak_max) else "") + ")",
             f"- settled in < 1.0 s: {sum(s < 1.0 for s in settle)}; in < 1.5 s: {sum(s < 1.5 for s in settle)}",
             f"- worst settling time: {_fmt(max(settle) if settle else None)} s; "
             f"worst peak torque: {_fmt(max(peaks) if peaks else None)} N.m",
             f"- certified by the design's certificate: {sum(r.get('certified') is True for r in rows)}, "
             f"not: {sum(r.get('certified') is False for r in rows)}, unknown: "
             f"{sum(r.get('certified') is None for r in rows)}"]
    if ranking:
        lines.append("- most influential on the settling time (Spearman rho): "
                     + ", ".join(f"{p} {rho:+.2f}" for p, rho in ranking[:4]))
    varied = [p for p in params if len({r[p] for r in rows}) > 1]
    cols = ["id", *varied, "theta_ref", "step", "ordering", *METRICS, "status", "error"]
    lines += ["", "## Worst cases", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in worst(rows):
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def plot_all(rows: list[dict], ranking: list[tuple[str, float]], out: Path, trajectory=None) -> list[str]:
    """The PNG plots into ``out``; ``trajectory`` is ``(case id, columns, rows)`` of the worst case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if r["status"] == "ok"]
    written = []

    def save(fig, name):
        with atomic_path(out / name) as partial:
            fig.savefig(partial, format="png", dpi=100)
        plt.close(fig)
        written.append(name)

    settle = np.array([r["settling_time_s"] for r in ok if r["settling_time_s"] is not None], dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    finite = settle[np.isfinite(settle)]
    axes[0].hist(finite, bins=30)
    axes[0].set(xlabel="settling time (2 %) [s]", ylabel="cases",
                title=f"settling time ({len(settle) - len(finite)} did not settle)")
    axes[1].hist([r["peak_torque_Nm"] for r in ok], bins=30)
    axes[1].set(xlabel="peak |tau_in| [N.m]", ylabel="cases", title="peak motor torque")
    fig.tight_layout()
    save(fig, "histograms.png")
    if ranking:
        top = ranking[:2]
        fig, axes = plt.subplots(1, len(top), figsize=(5 * len(top), 4), squeeze=False)
        for ax, (p, rho) in zip(axes[0], top):
            xs = [r[p] for r in ok if r["settling_time_s"] is not None and math.isfinite(r["settling_time_s"])]
            ys = [r["settling_time_s"] for r in ok if r["settling_time_s"] is not None
                  and math.isfinite(r["settling_time_s"])]
            ax.scatter(xs, ys, s=8)
            ax.set(xlabel=p, ylabel="settling time [s]", title=f"Spearman rho = {rho:+.2f}")
        fig.tight_layout()
        save(fig, "settling_vs_parameters.png")
    if trajectory is not None:
        cid, columns, trows = trajectory
        a = np.array(trows, dtype=float)
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        axes[0].plot(a[:, 0], a[:, columns.index("plant.theta_arm")])
        axes[0].set(ylabel="theta_arm [rad]", title=f"worst case {cid}")
        axes[1].plot(a[:, 0], a[:, columns.index("controller.tau_in")])
        axes[1].set(xlabel="time [s]", ylabel="tau_in [N.m]")
        fig.tight_layout()
        save(fig, "worst_trajectory.png")
    return written


def write_report(out: Path, rows: list[dict], params: list[str], settling_max_s: float, peak_max: float,
                 title: str, trajectory=None, plots: bool = True) -> list[str]:
    """cases.csv, cases.parquet, report.md and (``plots``) the PNGs into ``out``; the names written."""
    ranking = spearman_ranking(rows, params)
    write_csv(rows, params, out / "cases.csv")
    write_parquet(rows, params, out / "cases.parquet")
    atomic_write_text(out / "report.md", report_text(rows, params, settling_max_s, peak_max, ranking, title))
    names = ["cases.csv", "cases.parquet", "report.md"]
    if plots and rows:
        names += plot_all(rows, ranking, out, trajectory)
    return names
