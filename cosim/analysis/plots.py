"""PNG plots of a closed-loop run (paper Figs. 2–3 and the rule weights)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from atomicio.files import atomic_path  # noqa: E402

#: Points drawn per curve at most (about): longer runs are decimated by :func:`decimation_indices`.
MAX_PLOT_POINTS = 20_000


def decimation_indices(series, max_points: int = MAX_PLOT_POINTS) -> np.ndarray | None:
    """The samples to draw of curves sharing one time axis, at most about ``max_points`` a curve.

    The samples are cut into equal buckets; each curve keeps its smallest and largest value in
    every bucket (and all keep the first and last sample), so the envelope of every curve is
    drawn as it is: no peak is lost. Returns increasing indices, or None when the curves are
    short enough to draw whole.
    """
    n = len(series[0])
    if n <= max_points:
        return None
    buckets = max(max_points // (2 * len(series)), 1)
    size = math.ceil(n / buckets)
    m = (n // size) * size
    base = np.arange(m // size) * size
    picks = [np.array([0, n - 1])]
    for y in series:
        y = np.asarray(y)
        body = y[:m].reshape(-1, size)
        picks += [base + np.argmin(body, axis=1), base + np.argmax(body, axis=1)]
        if m < n:
            picks += [np.array([m + np.argmin(y[m:]), m + np.argmax(y[m:])])]
    return np.unique(np.concatenate(picks))


def plot_trajectory(tr, out: Path, title: str = "", theta_ref: float = 0.0,
                    settling: float | None = None) -> list[Path]:
    """Write arm.png (position, velocity), torque.png and, when ``tr.w`` has rule weights,
    weights.png into ``out`` (each atomically). ``settling`` is the settling time to mark, when
    known from more samples than ``tr`` holds (a decimated trajectory); by default it is
    computed from ``tr``."""
    out = Path(out)
    files = []
    from cosim.analysis.metrics import settling_time

    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    a1.plot(tr.t, np.degrees(tr.x[:, 2]), label="θ_arm")
    band = 0.02 * abs(tr.x[0, 2] - theta_ref)
    if band > 0:
        for sign in (-1, 1):
            a1.axhline(np.degrees(theta_ref + sign * band), color="0.5", lw=0.8, ls="--")
        ts = settling_time(tr.t, tr.x[:, 2] - theta_ref) if settling is None else settling
        if np.isfinite(ts):
            a1.axvline(ts, color="C2", lw=0.8)
            a1.annotate(f"in the 2 % band from {ts:.3g} s", (ts, np.degrees(theta_ref + band)),
                        xytext=(5, 8), textcoords="offset points", color="C2", fontsize=8)
    a1.set_ylabel("arm position θ_arm [deg]")
    a2.plot(tr.t, tr.x[:, 5], color="C1")
    a2.set_ylabel("arm velocity ω_arm [rad/s]")
    a2.set_xlabel("time [s]")
    a1.set_title(f"Arm response (paper Fig. 2) — {title}")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    files.append(_save(fig, out / "arm.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(tr.t, tr.tau, color="C3")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("motor torque τ_in [N·m]")
    ax.set_title(f"Motor torque (paper Fig. 3) — peak {np.max(np.abs(tr.tau)):.3g} N·m")
    ax.grid(True, alpha=0.3)
    files.append(_save(fig, out / "torque.png"))

    if tr.w is None or not np.size(tr.w):
        return files
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.stackplot(tr.t, tr.w.T, labels=[f"w[{j + 1}]" for j in range(tr.w.shape[1])])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("rule weight [1]")
    ax.set_ylim(0, 1)
    ax.set_title("Normalized rule weights (stacked)")
    ax.legend(ncol=8, fontsize=6, loc="upper right")
    files.append(_save(fig, out / "weights.png"))
    return files


def _save(fig, path: Path) -> Path:
    try:
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path
