"""Accuracy against cost of the plant integrator's tolerances (rtol, atol, atol_omega).

For each setting, the plant's own integrator (plant_fmu.integrator.dopri_advance, the code the
ArmPlant FMU runs) steps four zero-order-hold runs of the FMU accuracy tests — the paper's
closed-loop torque (1 s at 1 ms), a rough random torque (1 s at 1 ms), and rough torques at
h = 2.5e-4 s and 4.7e-3 s — and is compared with solve_ivp (DOP853, rtol 1e-13, atol 1e-15) over
the same hold intervals: max angle error (rad) and derivative evaluations per millisecond. The
last column is the evaluations per macro step over the 3 s paper scenario. The issue's bound is
1e-8 rad; solve_ivp at rtol 1e-10 (the tests' reference) is itself off by the figure in the first
row.

    python -m bench.tolerances
"""

from __future__ import annotations

import argparse

import numpy as np

from bench.common import table, write
from control_design.conditions import DesignOptions
from control_design.synthesis import synthesize
from control_design.tsmodel import build_ts_model
from controller_fmu import pdc
from cosim.analysis.reference import hold_response
from plant_fmu import integrator, model
from plant_fmu.interface import INTEGRATOR_PARAMETERS

DEFAULT = {k: INTEGRATOR_PARAMETERS[k][1] for k in ("rtol", "atol", "atol_omega")}
SETTINGS = (
    DEFAULT,
    {**DEFAULT, "atol_omega": 3e-10},
    {**DEFAULT, "atol_omega": DEFAULT["atol"]},
    {"rtol": 1e-8, "atol": 1e-10, "atol_omega": 1e-10},
    {"rtol": 1e-7, "atol": 1e-9, "atol_omega": 1e-9},
)
X0_PAPER = [0.0, 0.0, 0.0349066, 0.0, 0.0, 0.0]
MAX_SUBSTEP = INTEGRATOR_PARAMETERS["max_substep"][1]


def rough_torque(n: int, seed: int) -> np.ndarray:
    """The FMU tests' rough torque: a slow sine plus white noise (N·m)."""
    rng = np.random.default_rng(seed)
    return 2.0 * np.sin(np.arange(n) * 8e-3) + rng.normal(0.0, 1.0, n)


def paper_controller() -> tuple[str, list, list[float], list[float]]:
    """The default design: structure, gains and premise bounds as the controller FMU holds them."""
    ts = build_ts_model()
    design = synthesize(ts, DesignOptions())
    return ts.structure, design.K.tolist(), list(map(float, ts.z_min)), list(map(float, ts.z_max))


def closed_loop(p: model.ArmParams, controller, n: int, tol: dict) -> tuple[list[float], int]:
    """Torques of the paper scenario (Gauss–Seidel at 1 ms) and the plant's derivative evaluations."""
    structure, gains, z_min, z_max = controller
    m = model.bind(p)
    x, h_next, torques, evals = list(X0_PAPER), MAX_SUBSTEP, [], 0
    for _ in range(n):
        w = pdc.rule_weights(pdc.premise_values(structure, m, x), z_min, z_max)
        torques.append(pdc.pdc_torque(w, gains, x, 0.0))
        x, h_next, k = integrator.dopri_advance(m, x, torques[-1], 1e-3, h_next, tol["rtol"], tol["atol"],
                                                tol["atol_omega"], MAX_SUBSTEP)
        evals += k
    return torques, evals


def zoh_plant(p, x0, torques, h, tol: dict) -> tuple[np.ndarray, int]:
    x, h_next, out, evals = list(x0), MAX_SUBSTEP, [list(x0)], 0
    for u in torques:
        x, h_next, k = integrator.dopri_advance(model.bind(p), x, float(u), h, h_next, tol["rtol"], tol["atol"],
                                                tol["atol_omega"], MAX_SUBSTEP)
        out.append(x)
        evals += k
    return np.array(out), evals


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.parse_args(argv)
    p = model.ArmParams()
    tight = {"rtol": 1e-12, "atol": 1e-14, "atol_omega": 1e-14}
    controller = paper_controller()
    paper, _ = closed_loop(p, controller, 1000, tight)
    cases = [("closed loop, h=1e-3", X0_PAPER, paper, 1e-3),
             ("rough, h=1e-3", [0.0] * 6, rough_torque(1000, 0), 1e-3),
             ("rough, h=2.5e-4", [0.0] * 6, rough_torque(4000, 1), 2.5e-4),
             ("rough, h=4.7e-3", [0.0] * 6, rough_torque(213, 1), 4.7e-3)]
    print(f"references: solve_ivp over {sum(len(c[2]) for c in cases)} hold intervals ...", flush=True)
    refs = [hold_response(p, x0, u, h, rtol=1e-13, atol=1e-15) for _, x0, u, h in cases]
    loose = [np.abs(hold_response(p, x0, u, h, 1e-10, 1e-12)[:, :3] - r[:, :3]).max()
             for (_, x0, u, h), r in zip(cases, refs)]
    rows = [["solve_ivp rtol 1e-10, atol 1e-12", *[f"{e:.1e}" for e in loose], ""]]
    figures = {"reference_rtol_1e-10_error_rad": dict(zip([c[0] for c in cases], loose)), "settings": []}
    for tol in SETTINGS:
        cells, fig = [], {"tolerances": tol, "cases": []}
        for (name, x0, u, h), ref in zip(cases, refs):
            got, evals = zoh_plant(p, x0, u, h, tol)
            err, per_ms = float(np.abs(got[:, :3] - ref[:, :3]).max()), evals / (len(u) * h * 1e3)
            cells.append(f"{err:.1e} ({per_ms:.1f})")
            fig["cases"].append({"case": name, "max_angle_error_rad": err, "evals_per_ms": per_ms})
        _, evals = closed_loop(p, controller, 3000, tol)
        fig["paper_3s_evals_per_step"] = evals / 3000
        figures["settings"].append(fig)
        label = ", ".join(f"{k} {v:g}" for k, v in tol.items()) + (" (default)" if tol == DEFAULT else "")
        rows.append([label, *cells, f"{evals / 3000:.1f}"])
    print(table(rows, ["plant tolerances", *[f"{c[0]}: rad (evals/ms)" for c in cases], "paper 3 s: evals/step"]))
    print(f"wrote {write('tolerances', figures)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
