"""Guaranteed-cost PDC designs against the decay-rate design on the paper's scenario.

For each design of a modest grid (objective, structure, weights Q and R, decay α, input bound μ,
operating region): solve and verify it, then run the paper's scenario (arm at 2°, 0–1.5 s) as the
Gauss–Seidel master does at h = 1 ms — the PDC law sampled at t_k and held, the nonlinear plant
(``plant_fmu.model``) integrated over each step with 8 RK4 substeps — and report the 2 % settling
time, the peak |τ_in|, and for cost designs the certified bound on J = ∫(xᵀQx + R·τ²)dt against
the J measured on that run. A design whose sampled vertex loops are unstable at 1 ms
(``control_design.sampling``) is not run. ``python -m cosim run --design FILE`` on the winners
gives the co-simulation figures (docs/design.md).

    python -m bench.cost [--quick] [--out-dir DIR]

``--out-dir`` writes the design file of every row that settles (``cost-<row>.json``).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from bench.common import table, write
from control_design.conditions import DesignOptions
from control_design.design import Design, save_design
from control_design.errors import DesignError, InfeasibleError
from control_design.sampling import sampled_vertex_radius
from control_design.scenario import (
    COST_DELTA_MAX,
    COST_MU,
    COST_OMEGA_MAX,
    DEFAULT_COST_Q,
    DEFAULT_COST_R,
    PAPER_STEP,
    PAPER_X0,
)
from control_design.synthesis import synthesize
from control_design.tsmodel import Region, build_ts_model
from cosim.analysis.metrics import settling_time
from cosim.analysis.reference import pdc_law
from plant_fmu import model

DEFAULT_REGION = (Region().delta_max, Region().omega_max)

COST_REGION = (COST_DELTA_MAX, COST_OMEGA_MAX)

#: (objective, structure, (delta_max, omega_max), alpha, mu, Q, R); the first row is the default design.
GRID = [
    ("decay", "paper16", DEFAULT_REGION, 3.0, 10.0, None, None),
    ("decay", "reduced4", DEFAULT_REGION, 3.0, 10.0, None, None),
    ("decay", "reduced4", COST_REGION, 3.0, 5.0, None, None),
    ("decay", "reduced4", COST_REGION, 5.0, 5.0, None, None),
]
for _region in (DEFAULT_REGION, COST_REGION):
    for _Q, _R in (((1.0,) * 6, 5.349e-3), (DEFAULT_COST_Q, DEFAULT_COST_R), ((0.0, 0.0, 100.0, 0.0, 0.0, 0.0), 1e-4)):
        for _alpha in (0.0, 3.0):
            GRID.append(("cost", "reduced4", _region, _alpha, COST_MU, _Q, _R))
GRID += [
    ("cost", "reduced4", (0.5, 5.0), 0.0, COST_MU, DEFAULT_COST_Q, DEFAULT_COST_R),
    ("cost", "reduced4", COST_REGION, 3.0, 10.0, DEFAULT_COST_Q, DEFAULT_COST_R),
    ("cost", "reduced4", COST_REGION, 3.0, 3.0, DEFAULT_COST_Q, DEFAULT_COST_R),
    ("cost", "reduced4", COST_REGION, 3.0, COST_MU, DEFAULT_COST_Q, 1e-2),
    ("cost", "paper16", COST_REGION, 3.0, COST_MU, DEFAULT_COST_Q, DEFAULT_COST_R),
    ("cost", "paper16", DEFAULT_REGION, 3.0, 10.0, DEFAULT_COST_Q, DEFAULT_COST_R),
]
QUICK = [g for g in GRID if g[1] == "reduced4"][:6]


def sampled_run(design: Design, x0=PAPER_X0, t_end: float = 1.5, h: float = PAPER_STEP, substeps: int = 8):
    """(t, x, tau) of the Gauss–Seidel sample-and-hold loop; None when it diverges (|x| > 1e3)."""
    u, _ = pdc_law(design)
    p = design.ts.params
    n = int(round(t_end / h))
    X = np.empty((n + 1, 6))
    tau = np.empty(n + 1)
    x = [float(v) for v in x0]
    for k in range(n):
        X[k], tau[k] = x, u(x)
        for _ in range(substeps):
            x = model.rk4_step(p, x, tau[k], h / substeps)
        if not all(math.isfinite(v) and abs(v) < 1e3 for v in x):
            return None
    X[n], tau[n] = x, u(x)
    return np.arange(n + 1) * h, X, tau


def measured_cost(t, X, tau, Q, R, h: float = PAPER_STEP) -> float:
    """J = ∫(xᵀQx + R·τ²)dt of a run: trapezoid on xᵀQx, the held τ exactly (h·Σ τ_k²)."""
    xq = (X * X) @ np.asarray(Q)
    return float(np.trapezoid(xq, t) + R * h * np.sum(tau[:-1] ** 2))


def evaluate(row, out_dir: Path | None = None, index: int = 0) -> dict:
    objective, structure, (dmax, wmax), alpha, mu, Q, R = row
    rec = {"objective": objective, "structure": structure, "delta_max": dmax, "omega_max": wmax,
           "alpha": alpha, "mu": mu, "Q": Q, "R": R}
    ts = build_ts_model(structure=structure, region=Region(dmax, wmax))
    t = time.perf_counter()
    try:
        d = synthesize(ts, DesignOptions(alpha=alpha, mu=mu, objective=objective, Q=Q, R=R))
    except InfeasibleError:
        return {**rec, "error": "infeasible"}
    except DesignError:
        return {**rec, "error": "no verified design"}
    rec["solve_s"] = time.perf_counter() - t
    rec["J_bound"] = d.verification.cost_bound
    rec["sampled_radius"] = sampled_vertex_radius(ts.A, ts.B, d.K, PAPER_STEP, 0)
    if rec["sampled_radius"] >= 1.0:
        return {**rec, "error": "sampled loop unstable at 1 ms"}
    run = sampled_run(d)
    if run is None:
        return {**rec, "error": "diverged"}
    tt, X, tau = run
    rec["settling_s"] = settling_time(tt, X[:, 2])
    rec["peak_Nm"] = float(np.max(np.abs(tau)))
    if objective == "cost":
        rec["J_measured"] = measured_cost(tt, X, tau, d.options.Q, d.options.R)
    if out_dir is not None and math.isfinite(rec["settling_s"]):
        out_dir.mkdir(parents=True, exist_ok=True)
        rec["file"] = str(out_dir / f"cost-{index}.json")
        save_design(d, rec["file"])
    return rec


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.cost", description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="only the first few reduced4 rows")
    ap.add_argument("--out-dir", type=Path, help="write the design file of every row that settles here")
    args = ap.parse_args(argv)
    rows, figures = [], []
    for k, row in enumerate(QUICK if args.quick else GRID):
        rec = evaluate(row, args.out_dir, k)
        figures.append(rec)
        weights = "-" if rec["Q"] is None else f"Q={','.join(f'{q:g}' for q in rec['Q'])} R={rec['R']:g}"
        rows.append([k, rec["objective"], rec["structure"], f"{rec['delta_max']:.3g},{rec['omega_max']:g}",
                     f"{rec['alpha']:g}", f"{rec['mu']:g}", weights, _fmt(rec.get("solve_s"), ".2f"),
                     rec.get("error") or _fmt(rec.get("settling_s"), ".3f"), _fmt(rec.get("peak_Nm"), ".3f"),
                     _fmt(rec.get("J_bound"), ".4g"), _fmt(rec.get("J_measured"), ".4g")])
        print(f"  {k}: {rows[-1]}", flush=True)
    print(table(rows, ["#", "objective", "structure", "region d,w", "alpha", "mu", "weights", "solve s",
                       "settle s", "peak N.m", "J bound", "J meas"]))
    print(f"wrote {write('cost', {'h_s': PAPER_STEP, 'ordering': 'gauss-seidel', 'cases': figures})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
