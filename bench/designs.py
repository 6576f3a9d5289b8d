"""The designs table: each design certified (or not) for the 1 ms Gauss–Seidel loop, and run there.

For the default decay-rate design, the guaranteed-cost preset, the robust guaranteed-cost design(s)
over a parameter box (``--robust BOX``, repeatable) and the LQR drop-in of ``cosim compare``: the
objective, structure, region, whether the sampled loop at h = 1 ms Gauss–Seidel is certified
(``control_design.sampled.certify_sampled``, bisected on its decay; for the LQR its one gain on every
rule of the reduced4 T–S model, in the default region and in the cost preset's), the solve time
(design + certificate), and the 2 % settling time and peak |τ_in| of the paper scenario (arm at 2°,
3 s) co-simulated at h = 1 ms, Gauss–Seidel, with the Python FMUs (ArmPlant + TSPDCController or
LinearController; fmpy master).

    python -m bench.designs [--robust d_arm=20%] [--robust J_gear=20%,J_arm=20%,K_arm=20%,d_arm=20%,k_gb1=20%]

Prints the table and writes bench/results/designs.json.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from bench.common import table, write
from control_design import lqr, scenario
from control_design.conditions import DesignOptions
from control_design.errors import DesignError
from control_design.scenario import PAPER_STEP, PAPER_T_END, PAPER_THETA_ARM_0
from control_design.tsmodel import Region, build_ts_model
from cosim.analysis.metrics import settling_time

H = PAPER_STEP
#: The robust rows of the default run (docs/design.md, "Robust"): the box the sensitivity ranks first,
#: and the largest set of the parameters that matter that still settles every plant of the ±20 % box in < 1 s.
DEFAULT_ROBUST = ("d_arm=20%", "J_gear=20%,J_arm=20%,K_arm=20%,d_arm=20%,k_gb1=20%")
ROBUST_ALPHA = {"d_arm=20%": 3.0}


def certify(design) -> tuple[str, float, object]:
    """(the "h certified" cell, solve time (s), certificate or None) at h = 1 ms Gauss–Seidel."""
    from control_design.sampled import certify_sampled

    t = time.perf_counter()
    try:
        cert = certify_sampled(design, H, "gauss-seidel")
    except DesignError:
        return f"not certifiable at {H * 1e3:g} ms", time.perf_counter() - t, None
    return (f"{H * 1e3:g} ms GS, rho {cert.rho:.6f} ({cert.decay:.3g}/s)", time.perf_counter() - t, cert)


def cosim(controller: Path, plant: Path) -> tuple[float, float]:
    """(settling (s), peak |τ_in| (N·m)) of the paper scenario, fmpy master, h = 1 ms Gauss–Seidel."""
    from cosim.master.loop import run
    from cosim.master.system import System, connect_by_name

    comps = {"controller": controller, "plant": plant}
    result = run(System(comps, connect_by_name(comps)), PAPER_T_END, H, "gauss-seidel",
                 start_values={"plant": {"theta_arm_0": PAPER_THETA_ARM_0}})
    if result.error:
        return math.inf, math.inf
    t = result.column("time") if "time" in result.columns else np.arange(result.n_rows) * H
    theta = result.column("plant.theta_arm")
    tau = result.column("controller.tau_in") if "controller.tau_in" in result.columns else result.column("plant.tau_in")
    return settling_time(t, theta), float(np.max(np.abs(tau)))


def region_text(region: Region) -> str:
    return f"|D| <= {region.delta_max:.3g} rad, |wm| <= {region.omega_max:g} rad/s"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.designs", description=__doc__.splitlines()[0])
    ap.add_argument("--robust", action="append", metavar="BOX",
                    help="a robust guaranteed-cost row over this box (repeatable; default "
                    f"{' and '.join(DEFAULT_ROBUST)})")
    args = ap.parse_args(argv)

    from bench.robust import robust_design
    from control_design.design import design_to_dict
    from control_design.synthesis import synthesize
    from cosim.build.pythonfmus import build_controller, build_linear_controller, build_plant

    cost = {"objective": "cost", "Q": scenario.DEFAULT_COST_Q, "R": scenario.DEFAULT_COST_R}
    cost_region = Region(scenario.COST_DELTA_MAX, scenario.COST_OMEGA_MAX)
    makers = [
        ("default (decay)", lambda: synthesize(build_ts_model(), DesignOptions())),
        ("cost preset", lambda: synthesize(build_ts_model(structure="reduced4", region=cost_region),
                                           DesignOptions(alpha=3.0, mu=scenario.COST_MU, **cost))),
    ]
    for box in args.robust or DEFAULT_ROBUST:
        makers.append((f"robust cost, {box.replace('=20%', '').replace(',', ', ')} +/-20 %",
                       lambda box=box: robust_design(box, None, ROBUST_ALPHA.get(box, 1.0), "cost")))
    rows, figures = [], []
    with tempfile.TemporaryDirectory(prefix="bench_designs_") as tmp:
        plant = build_plant(Path(tmp) / "plant")
        for k, (name, make) in enumerate(makers):
            t = time.perf_counter()
            design = make()
            solve = time.perf_counter() - t
            cell, cert_s, cert = certify(design)
            d = design_to_dict(design)
            settle, peak = cosim(build_controller(d, Path(tmp) / f"d{k}"), plant)
            o = design.options
            what = (f"alpha {o.alpha:g}, mu {o.mu:g}" + (f", box {getattr(design.ts, 'n_corners', 1)} corners"
                                                        if hasattr(design.ts, "box") else ""))
            rec = {"design": name, "objective": o.objective, "structure": design.ts.structure,
                   "region": region_text(design.ts.region), "options": what, "certified": cell,
                   "rho": None if cert is None else cert.rho, "solve_s": solve, "certify_s": cert_s,
                   "settling_s": settle, "peak_Nm": peak}
            figures.append(rec)
            rows.append([name, o.objective, design.ts.structure, rec["region"], what, cell,
                         f"{solve:.1f} + {cert_s:.1f}", f"{settle:.3f}", f"{peak:.3f}"])
            print(f"  {rows[-1]}", flush=True)
        # the LQR drop-in of cosim compare: Q = I, r = 5.349e-3, alpha = 3 at the nominal point
        t = time.perf_counter()
        K = lqr.lqr_gain(None, lqr.DEFAULT_Q, lqr.DEFAULT_R, lqr.DEFAULT_ALPHA)
        solve = time.perf_counter() - t
        settle, peak = cosim(build_linear_controller(K, Path(tmp) / "lqr"), plant)
        for region in (Region(), cost_region):  # its one gain on every rule of the T-S model of this region
            ts = build_ts_model(structure="reduced4", region=region)
            cell, cert_s, cert = certify(SimpleNamespace(ts=ts, K=np.tile(K, (ts.n_rules, 1)),
                                                         options=DesignOptions(alpha=0.0, mu=None)))
            rec = {"design": "LQR drop-in", "objective": "LQR (Q = I, r = 5.349e-3, alpha 3)",
                   "structure": "linear", "region": f"certified on {region_text(region)}", "options": "-",
                   "certified": cell, "rho": None if cert is None else cert.rho, "solve_s": solve,
                   "certify_s": cert_s, "settling_s": settle, "peak_Nm": peak}
            figures.append(rec)
            rows.append(["LQR drop-in", "LQR", "linear", rec["region"], "Q = I, r = 5.349e-3, alpha 3", cell,
                         f"{solve:.3f} + {cert_s:.1f}", f"{settle:.3f}", f"{peak:.3f}"])
    print(table(rows, ["design", "objective", "structure", "region", "options", "h certified",
                       "solve + certify [s]", "settling [s]", "peak [N.m]"]))
    out = write("designs", {"h_s": H, "ordering": "gauss-seidel", "load_average": os.getloadavg(), "rows": figures})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
