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

    files.append(_torque_plot(tr.t, tr.tau, out / "torque.png"))

    if tr.w is None or not np.size(tr.w):
        return files
    files.append(_save(weights_figure(tr.t, tr.w), out / "weights.png"))
    return files


def weights_figure(t, w):
    """The stacked rule weights ``w`` (shape (len(t), rules)) against ``t`` (s), one colour a rule
    (:func:`rule_colours`) and the legend right of the axes, where it hides no curve."""
    n_rules = w.shape[1]
    fig, ax = plt.subplots(figsize=(8.2, 3.8))
    ax.stackplot(t, w.T, labels=[f"w[{j + 1}]" for j in range(n_rules)], colors=rule_colours(n_rules))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("rule weight [1]")
    ax.set_ylim(0, 1)
    ax.set_xlim(t[0], t[-1])
    ax.set_title("Normalized rule weights (stacked)")
    handles, labels = ax.get_legend_handles_labels()  # reversed: w[1] at the bottom, as it is stacked
    ax.legend(handles[::-1], labels[::-1], loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
              ncol=1 if n_rules <= 16 else 2, frameon=False, borderaxespad=0.0)
    return fig


def rule_colours(n: int) -> list:
    """``n`` distinguishable colours: tab20 in the order dark/light of each hue (tab10's hues
    first), tab20 with tab20b beyond 20."""
    cmap = plt.get_cmap("tab20")
    order = list(range(0, 20, 2)) + list(range(1, 20, 2))  # the 10 strong hues, then their light twins
    colours = [cmap(i) for i in order]
    if n > 20:
        extra = plt.get_cmap("tab20b")
        colours += [extra(i % 20) for i in range(n - 20)]
    return colours[:n]


#: Time (s) after which the torque's zoomed panel takes its limits: past the first sample's spike.
ZOOM_AFTER_S = 0.010


def torque_zoom_limits(t, tau, after: float = ZOOM_AFTER_S) -> tuple[float, float] | None:
    """y-limits of the torque's zoomed panel: the 1st–99th percentile of τ after ``after`` s,
    padded by 10 % (and never empty); None when there is nothing after ``after``."""
    t, tau = np.asarray(t), np.asarray(tau)
    rest = tau[(t >= t[0] + after) & np.isfinite(tau)] if len(t) else tau[:0]
    if not len(rest):
        return None
    lo, hi = np.percentile(rest, [1, 99])
    pad = 0.1 * (hi - lo) or 0.1 * max(abs(hi), 1e-12)
    return float(lo - pad), float(hi + pad)


def _torque_plot(t, tau, path: Path) -> Path:
    """torque.png: the whole run on top, and below it a panel zoomed on the 1st–99th percentile
    after the first 10 ms, where the first sample's spike would flatten everything; the peak,
    clipped there, is marked at its time and value."""
    t, tau = np.asarray(t), np.asarray(tau)
    peak = int(np.nanargmax(np.abs(tau))) if len(tau) else 0
    limits = torque_zoom_limits(t, tau)
    rows = 2 if limits is not None else 1
    fig, axes = plt.subplots(rows, 1, sharex=True, figsize=(7, 2.6 + 2.2 * rows), squeeze=False,
                             gridspec_kw={"height_ratios": [1, 1.6][:rows]})
    whole = axes[0, 0]
    whole.plot(t, tau, color="C3", lw=1.0)
    whole.set_ylabel("τ_in [N·m]")
    whole.set_title(f"Motor torque (paper Fig. 3) — peak {abs(tau[peak]) if len(tau) else 0:.3g} N·m "
                    f"at t = {t[peak] if len(t) else 0:.3g} s")
    if len(tau):
        whole.plot([t[peak]], [tau[peak]], "o", color="k", ms=4)
    if limits is not None:
        zoom = axes[1, 0]
        zoom.plot(t, tau, color="C3", lw=1.0)
        zoom.set_ylim(*limits)
        zoom.set_ylabel("τ_in [N·m], zoomed")
        clipped = not (limits[0] <= tau[peak] <= limits[1])
        if clipped:  # an arrow at the edge where the peak leaves the panel
            edge = limits[1] if tau[peak] > limits[1] else limits[0]
            zoom.annotate(f"peak {tau[peak]:.3g} N·m at t = {t[peak]:.3g} s (clipped)", xy=(t[peak], edge),
                          xytext=(40, -25 if edge == limits[1] else 25), textcoords="offset points", fontsize=8,
                          arrowprops={"arrowstyle": "->", "color": "k", "lw": 0.8}, va="center")
        zoom.set_title(f"zoom: 1st–99th percentile after the first {ZOOM_AFTER_S * 1e3:g} ms", fontsize=9)
    axes[-1, 0].set_xlabel("time [s]")
    for a in axes[:, 0]:
        a.grid(True, alpha=0.3)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    try:
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
    return path
