"""One fixed controller against a box of plants: which parameters matter, and the worst of N random plants.

The paper scenario (θ_arm(0) = 2°, set-point 0, 3 s) co-simulated at h = 1 ms, Gauss–Seidel, with the
native FMUs (ArmPlantC + TSPDCControllerC, stepped by cosim's compiled loop); each plant is the C plant
with its parameters set, the controller fixed (it knows only the nominal parameters).

1. Sensitivity: one parameter at a time at ±``--spread`` (default 20 %), the default design's 2 % settling
   time and peak torque.
2. Monte Carlo: ``--n`` plants (default 200, seeded ``--seed``) uniform in the ±``--spread`` box on ALL
   parameters, each run with the default design and with the robust design (``--uncertain``, ``--mu``,
   ``--alpha``, reduced4, a common P over the rules × the corners of that box): worst settling and peak torque.

   ``--objective cost`` (with ``--Q``, ``--R``; the cost preset's region |Δ| ≤ 0.5, |ωm| ≤ 2 and μ = 5
   unless given) makes it a robust guaranteed-cost design; ``--certify-step H`` adds the sampled-loop
   certificate of its h, Gauss–Seidel loop over every corner; ``--design FILE`` takes a design file instead.

    python -m bench.robust [--n 200] [--seed 13] [--spread 0.2] [--uncertain d_arm=20%,...] [--mu 10] [--alpha 4.75]
                           [--objective cost [--Q fast] [--R 1e-3]] [--certify-step 1e-3] [--design FILE]

Prints the tables and writes bench/results/robust.json.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.common import table, write
from control_design.scenario import PAPER_STEP, PAPER_T_END, PAPER_THETA_ARM_0
from cosim.analysis.metrics import settling_time
from cosim.master.loop import run
from cosim.master.system import System, connect_by_name
from plant_fmu.model import ArmParams

#: The robust design of the default run: ±20 % on d_arm, the parameter the sensitivity ranks first, at
#: the largest α that max-alpha found for μ = 10 N·m (boxes with J_arm and K_arm too only certify
#: α ≤ 2 and settle slower: docs/design.md, "Robust (parameter box)").
DEFAULT_UNCERTAIN = "d_arm=20%"
DEFAULT_ROBUST_MU = 10.0
DEFAULT_ROBUST_ALPHA = 4.75


def build_pair(design: dict, out: Path) -> System:
    """ArmPlantC.fmu and TSPDCControllerC.fmu for ``design`` (its JSON dict) in ``out``, as a system."""
    from cosim.build.native import build_c_controller, build_c_plant
    from cosim.build.pythonfmus import build_controller, build_plant

    out.mkdir(parents=True, exist_ok=True)
    plant = build_c_plant(out, python_fmu=build_plant(out))
    controller = build_c_controller(design, out, python_fmu=build_controller(design, out))
    components = {"controller": controller, "plant": plant}
    return System(components, connect_by_name(components))


def simulate(system: System, params: ArmParams) -> dict:
    """The paper scenario with the plant's parameters set to ``params``: settling (s) and peak |τ| (N·m)."""
    start = {"plant": {**asdict(params), "theta_arm_0": PAPER_THETA_ARM_0}}
    result = run(system, PAPER_T_END, PAPER_STEP, "gauss-seidel", start_values=start)
    if result.error:
        return {"settling_time_s": math.inf, "peak_torque_Nm": math.inf, "error": result.error}
    t = result.column("time") if "time" in result.columns else np.arange(result.n_rows) * PAPER_STEP
    theta = result.column("plant.theta_arm")
    tau = result.column("controller.tau_in") if "controller.tau_in" in result.columns else result.column("plant.tau_in")
    ok = np.all(np.isfinite(theta))
    return {"settling_time_s": settling_time(t, theta) if ok else math.inf,
            "peak_torque_Nm": float(np.max(np.abs(tau))) if ok else math.inf}


def random_plants(n: int, spread: float, seed: int, nominal: ArmParams) -> list[ArmParams]:
    """``n`` plants uniform in the ±spread box on every parameter (seeded)."""
    rng = np.random.default_rng(seed)
    base = asdict(nominal)
    return [ArmParams(**{k: v * (1.0 + spread * rng.uniform(-1.0, 1.0)) for k, v in base.items()})
            for _ in range(n)]


def robust_design(uncertain: str, mu: float | None, alpha: float, objective: str = "decay",
                  Q: tuple[float, ...] | None = None, R: float | None = None, certify_step: float | None = None):
    """The robust reduced4 design for the box ``uncertain``: the largest α at ``mu`` (or ``alpha``).

    ``objective`` "cost": the guaranteed-cost design with weights Q (diagonal), R (None: the preset's),
    in the cost preset's region, μ = ``mu`` or the preset's 5 N·m. ``certify_step`` h (s): with the
    sampled-loop certificate of the h, Gauss–Seidel loop over every corner (DesignError if none)."""
    from dataclasses import replace

    from control_design import scenario
    from control_design.conditions import DesignOptions
    from control_design.sampled import certify_sampled
    from control_design.synthesis import max_alpha, synthesize
    from control_design.tsmodel import Region
    from control_design.uncertain import build_uncertain_model, parse_uncertain

    cost = objective == "cost"
    region = Region(scenario.COST_DELTA_MAX, scenario.COST_OMEGA_MAX) if cost else None
    ts = build_uncertain_model(ArmParams(), "reduced4", region, parse_uncertain(uncertain, ArmParams()))
    extra = {"objective": "cost", "Q": Q or scenario.DEFAULT_COST_Q,
             "R": scenario.DEFAULT_COST_R if R is None else R} if cost else {}
    mu = (scenario.COST_MU if cost else DEFAULT_ROBUST_MU) if mu is None else mu
    if not alpha:
        design = max_alpha(ts, DesignOptions(alpha=1.0, mu=mu, **extra))
    else:
        design = synthesize(ts, DesignOptions(alpha=alpha, mu=mu, **extra))
    if certify_step:
        design = replace(design, sampled=certify_sampled(design, certify_step, "gauss-seidel"))
    return design


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="random plants (default 200)")
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--spread", type=float, default=0.2, help="relative half-width of the box (default 0.2)")
    ap.add_argument("--uncertain", default=DEFAULT_UNCERTAIN, help=f"box of the robust design ({DEFAULT_UNCERTAIN})")
    ap.add_argument("--mu", type=float, help=f"input bound of the robust design (N.m; default {DEFAULT_ROBUST_MU:g}, "
                    "5 with --objective cost)")
    ap.add_argument("--alpha", type=float, default=DEFAULT_ROBUST_ALPHA,
                    help=f"decay rate of the robust design (default {DEFAULT_ROBUST_ALPHA:g}; "
                    "0 = the largest, by bisection)")
    ap.add_argument("--objective", choices=("decay", "cost"), default="decay", help="of the robust design")
    ap.add_argument("--Q", help="cost: the 6 diagonal state weights, comma-separated, or a preset (default fast)")
    ap.add_argument("--R", type=float, help="cost: input weight per (N.m)^2 (default 1e-3)")
    ap.add_argument("--certify-step", type=float, metavar="H",
                    help="certify the robust design's h = H s Gauss-Seidel loop over every corner")
    ap.add_argument("--design", help="a design file to use as the robust design (instead of the options above)")
    ap.add_argument("--skip-sensitivity", action="store_true")
    ap.add_argument("--skip-default", action="store_true",
                    help="run the random plants with the robust design only (the default's are the same per seed)")
    args = ap.parse_args(argv)
    from control_design import scenario

    Q = scenario.COST_Q_PRESETS.get(args.Q) or (tuple(float(v) for v in args.Q.split(",")) if args.Q else None)

    from control_design.conditions import DesignOptions
    from control_design.design import design_to_dict
    from control_design.synthesis import synthesize
    from control_design.tsmodel import build_ts_model

    nominal = ArmParams()
    t = time.perf_counter()
    default = synthesize(build_ts_model(), DesignOptions())
    if args.design:
        from control_design.design import load_design

        robust = load_design(args.design)
        box = robust.ts.box if hasattr(robust.ts, "box") else None
        args.uncertain = ",".join(f"{n}={100 * r:g}%" for n, r in box.spreads) if box else "none (nominal)"
    else:
        robust = robust_design(args.uncertain, args.mu, args.alpha, args.objective, Q, args.R, args.certify_step)
    corners = getattr(robust.ts, "n_corners", 1)
    print(f"default design: {default.ts.structure}, {default.options.describe()}")
    print(f"robust design: {robust.ts.structure} over {args.uncertain} ({corners} corners, "
          f"{robust.verification.n_lmis} LMIs), {robust.options.describe()}, solve {robust.solve_time_s:.2f} s")
    if robust.sampled is not None:
        c = robust.sampled
        print(f"robust design's sampled loop certified at h = {c.h:g} s, {c.ordering}: rho = {c.rho:.6f} per step "
              f"({c.decay:.3g} 1/s), solve {c.solve_time_s:.1f} s")
    figures: dict = {"n": args.n, "seed": args.seed, "spread": args.spread, "uncertain": args.uncertain,
                     "robust_options": asdict(robust.options), "robust_solve_s": robust.solve_time_s,
                     "robust_sampled": None if robust.sampled is None else
                     {"h": robust.sampled.h, "ordering": robust.sampled.ordering, "rho": robust.sampled.rho},
                     "load_average": os.getloadavg()}
    with tempfile.TemporaryDirectory(prefix="bench_robust_") as tmp:
        systems = {"default": build_pair(design_to_dict(default), Path(tmp) / "default"),
                   "robust": build_pair(design_to_dict(robust), Path(tmp) / "robust")}
        print(f"designs and FMUs: {time.perf_counter() - t:.1f} s")

        if not args.skip_sensitivity:
            rows, sens = [], {}
            base = simulate(systems["default"], nominal)
            for name, value in asdict(nominal).items():
                cells = [name]
                for sign in (-1.0, 1.0):
                    s = simulate(systems["default"], ArmParams(**{**asdict(nominal),
                                                                 name: value * (1.0 + sign * args.spread)}))
                    sens[f"{name}{'-' if sign < 0 else '+'}"] = s
                    cells += [f"{s['settling_time_s']:.3f}", f"{s['peak_torque_Nm']:.2f}"]
                rows.append(cells)
            rows.sort(key=lambda c: -max(float(c[1]), float(c[3])))
            print(f"\nsensitivity of the default design (nominal: settling {base['settling_time_s']:.3f} s, "
                  f"peak {base['peak_torque_Nm']:.2f} N.m), one parameter at -/+{args.spread:.0%}:")
            print(table(rows, ["parameter", "settle -", "peak -", "settle +", "peak +"]))
            figures["sensitivity"] = {"nominal": base, **sens}

        plants = random_plants(args.n, args.spread, args.seed, nominal)
        rows, mc = [], {}
        for name, system in systems.items():
            if name == "default" and args.skip_default:
                continue
            t = time.perf_counter()
            out = [simulate(system, p) for p in plants]
            settle = np.array([o["settling_time_s"] for o in out])
            peak = np.array([o["peak_torque_Nm"] for o in out])
            k = int(np.argmax(settle))
            mc[name] = {"worst_settling_s": float(settle.max()), "median_settling_s": float(np.median(settle)),
                        "worst_peak_torque_Nm": float(peak.max()), "n_over_1s": int(np.sum(settle >= 1.0)),
                        "worst_plant": asdict(plants[k]), "wall_s": time.perf_counter() - t}
            rows.append([name, f"{settle.max():.3f}", f"{np.median(settle):.3f}", f"{peak.max():.2f}",
                         f"{int(np.sum(settle >= 1.0))}/{args.n}", f"{mc[name]['wall_s']:.1f}"])
        print(f"\n{args.n} random plants, every parameter uniform in +/-{args.spread:.0%} (seed {args.seed}), "
              f"h = {PAPER_STEP * 1e3:g} ms Gauss-Seidel:")
        print(table(rows, ["design", "worst settle [s]", "median [s]", "worst peak [N.m]", ">= 1 s", "wall [s]"]))
        figures["monte_carlo"] = mc
    print(f"\nwrote {write('robust', figures)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
