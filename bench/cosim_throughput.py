"""Co-simulation throughput on the paper scenario (θ_arm(0) = 2°, 3 s): macro steps per second
and real-time factor of

    (a) cosim, both Python FMUs (Gauss–Seidel, cosim's default ordering)
    (b) cosim, the C plant FMU (ArmPlantC) with the Python controller FMU
    (c) OSP libcosim with the same FMUs (Jacobi only), next to cosim's Jacobi at the same step
    (d) the same sampled-data loop in-process without FMI: plain calls of the plant integrator
        (plant_fmu.integrator) and the PDC law (controller_fmu.pdc), rows recorded as cosim does
    (e) cosim, the native pair (ArmPlantC + TSPDCControllerC, Gauss–Seidel): both FMUs native, so
        the master steps them in its compiled routine (cosim.master.fastloop)
    (f) ArmLoop.fmu (the two C FMUs in one fmu-manipulation-toolbox container) as cosim's one
        component, and (f') the same FMU under fmpy.simulate_fmu (its whole run as "loop")

at h = 1e-3 s and h = 1e-4 s. The default design's one-step-delay (Jacobi) loop is unstable at
h = 1e-3 s, so (c) runs at h = 5e-4 s and 1e-4 s; at 1e-3 s it is timed from rest only (x0 = 0:
the controller outputs 0 and the plant takes one internal step per macro step), which measures the
per-step call overhead of the two masters and nothing else.

Times are medians of --repeat runs, made round robin (every case once per round, so that a change
of machine load hits all cases alike; the load average is recorded). "loop" is the macro-step loop alone (cosim's
Result.loop_time_s; libcosim's execution.step(), which includes its initialization; the whole loop
for (d)); "run" adds loading, instantiation, initialization and teardown (cosim.master.loop.run's
wall time). The real-time factor is simulated time / loop time.

    python -m bench.cosim_throughput [--repeat N] [--fmus DIR] [--quick]
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import shutil
import statistics
import tempfile
import time
from functools import partial
from pathlib import Path

from bench.common import table, write
from control_design.scenario import PAPER_START
from cosim.master.loop import run
from cosim.master.system import System, connect_by_name, write_ssd

T_END = 3.0
X0_PAPER = {"plant": {"theta_arm_0": PAPER_START["plant"]["theta_arm_0"]}}
#: The FMU's per-step target (issue): at least 25x real time at h = 1e-3 s for the Python pair.
TARGET_RTF = 25.0
#: The native pair's target (issue): at least 150x real time at h = 1e-3 s under cosim's master.
TARGET_NATIVE_RTF = 150.0


def build_fmus(out: Path) -> Path:
    """The default design, ArmPlant.fmu, TSPDCController.fmu, ArmPlantC.fmu, TSPDCControllerC.fmu
    and ArmLoop.fmu (the two C FMUs in a container) into ``out``."""
    from control_design.conditions import DesignOptions
    from control_design.design import design_to_dict
    from control_design.synthesis import synthesize
    from control_design.tsmodel import build_ts_model
    from cosim.build.closed_loop import build_closed_loop
    from cosim.build.native import build_c_controller, build_c_plant
    from cosim.build.pythonfmus import build_controller, build_plant

    design = design_to_dict(synthesize(build_ts_model(), DesignOptions()))
    plant = build_plant(out)
    controller = build_controller(design, out)
    c_plant = build_c_plant(out, python_fmu=plant)
    c_controller = build_c_controller(design, out, python_fmu=controller)
    build_closed_loop(c_plant, c_controller, out)
    return out


def _system(fmus: Path, plant: str, controller: str = "TSPDCController.fmu") -> System:
    components = {"controller": fmus / controller, "plant": fmus / plant}
    return System(components, connect_by_name(components))


def once_loop_fmu(fmus: Path, h: float) -> dict:
    """(f): ArmLoop.fmu as the one component of a cosim run (its input theta_ref left at 0)."""
    system = System({"loop": fmus / "ArmLoop.fmu"}, [])
    result = run(system, T_END, h, start_values={"loop": dict(X0_PAPER["plant"])})
    if result.error:
        raise RuntimeError(f"cosim run of ArmLoop.fmu failed: {result.error}")
    return {"loop_s": result.loop_time_s, "run_s": result.wall_time_s,
            "theta_arm_end": result.column("loop.theta_arm")[-1]}


def once_loop_fmpy(fmus: Path, h: float) -> dict:
    """(f'): ArmLoop.fmu under fmpy.simulate_fmu (no split of its run: loop_s is all of it)."""
    from fmpy import simulate_fmu

    t = time.perf_counter()
    r = simulate_fmu(str(fmus / "ArmLoop.fmu"), stop_time=T_END, step_size=h, output_interval=h,
                     start_values=dict(X0_PAPER["plant"]), output=["theta_arm"])
    wall = time.perf_counter() - t
    return {"loop_s": wall, "run_s": wall, "theta_arm_end": float(r["theta_arm"][-1])}


def once_cosim(system: System, h: float, ordering: str, start: dict) -> dict:
    result = run(system, T_END, h, ordering, start_values={c: dict(v) for c, v in start.items()})
    if result.error:
        raise RuntimeError(f"cosim run failed: {result.error}")
    return {"loop_s": result.loop_time_s, "run_s": result.wall_time_s,
            "theta_arm_end": result.column("plant.theta_arm")[-1]}


def libcosim_ssd(system: System, folder: Path) -> Path:
    """The system's SystemStructure.ssd next to copies of its FMUs (as libcosim loads it)."""
    folder.mkdir(parents=True)
    for path in system.components.values():
        shutil.copy(path, folder / path.name)
    local = {name: folder / path.name for name, path in system.components.items()}
    return write_ssd(System(local, system.connections), folder / "SystemStructure.ssd")


def once_libcosim(ssd: Path, h: float, start: dict) -> dict:
    from cosim.master.libcosim import run_libcosim

    t = time.perf_counter()
    result = run_libcosim(ssd, T_END, h, start_values={c: dict(v) for c, v in start.items()})
    wall = time.perf_counter() - t
    if result.error:
        raise RuntimeError(f"libcosim run failed: {result.error}")
    return {"loop_s": result.wall_time_s, "run_s": wall, "theta_arm_end": result.column("plant.theta_arm")[-1]}


def in_process_loop(fmus: Path, h: float, x0: list[float]) -> tuple[float, list[list[float]], list[float]]:
    """(d): the Gauss–Seidel sampled-data loop of cosim with the FMUs' own code, without FMI.

    The controller's law at t_k from x(t_k) (premises, memberships, weights, torque), then the
    plant's integrator over [t_k, t_k + h) with that torque; one row per step as cosim records
    (time, outputs, inputs). Returns the loop's wall time, the rows and the final state.
    """
    import json
    import zipfile

    from controller_fmu import pdc
    from plant_fmu import integrator, model
    from plant_fmu.interface import INTEGRATOR_PARAMETERS

    with zipfile.ZipFile(fmus / "TSPDCController.fmu") as z:
        design = json.loads(z.read("resources/tspdc_design.json"))
    structure = design["structure"]
    gains = [list(map(float, row)) for row in design["gains"]]
    z_min = [float(p["z_min"]) for p in design["premises"]]
    z_max = [float(p["z_max"]) for p in design["premises"]]
    m_ctrl = model.bind(model.ArmParams(**design["params"]))
    m_plant = model.bind(model.ArmParams())
    tolerances = [INTEGRATOR_PARAMETERS[k][1] for k in ("rtol", "atol", "atol_omega", "max_substep")]
    max_substep = tolerances[-1]
    premise_values, in_bounds, rule_weights, pdc_torque = (pdc.premise_values, pdc.in_bounds, pdc.rule_weights,
                                                           pdc.pdc_torque)
    advance = integrator.dopri_advance
    n = round(T_END / h)
    rows: list[list[float]] = []
    theta_ref, x, h_next = 0.0, list(x0), max_substep
    # the controller FMU computes its law once when it leaves initialization
    z = premise_values(structure, m_ctrl, x)
    inside, w = in_bounds(z, z_min, z_max), rule_weights(z, z_min, z_max)
    tau = pdc_torque(w, gains, x, theta_ref)
    gc.disable()  # as cosim.master.loop.run does over its loop
    start = time.perf_counter()
    for k in range(n):
        row = [k * h, tau, *w, float(inside), *x, x[3]]  # outputs at t_k, as cosim records them
        z = premise_values(structure, m_ctrl, x)
        inside = in_bounds(z, z_min, z_max)
        w = rule_weights(z, z_min, z_max)
        tau = pdc_torque(w, gains, x, theta_ref)
        row += x  # the inputs used on [t_k, t_k+1): the controller's, then the plant's
        row.append(tau)
        rows.append(row)
        x, h_next, _ = advance(m_plant, x, tau, h, h_next, *tolerances)
    loop = time.perf_counter() - start
    gc.enable()
    rows.append([n * h, tau, *w, float(inside), *x, x[3], *rows[-1][-7:]])
    return loop, rows, x


def once_in_process(fmus: Path, h: float) -> dict:
    loop, _, x = in_process_loop(fmus, h, [0.0, 0.0, X0_PAPER["plant"]["theta_arm_0"], 0.0, 0.0, 0.0])
    return {"loop_s": loop, "run_s": None, "theta_arm_end": x[2]}


def plant_accuracy(fmus: Path, values: dict) -> float:
    """Max angle error of ArmPlant.fmu over 1 s of the paper torque vs solve_ivp (rtol 1e-10), rad."""
    import numpy as np

    from cosim.analysis.reference import hold_response
    from cosim.master.fmu import Component
    from plant_fmu import model

    x0 = [0.0, 0.0, X0_PAPER["plant"]["theta_arm_0"], 0.0, 0.0, 0.0]
    _, rows, _ = in_process_loop(fmus, 1e-3, x0)
    torques = [r[-1] for r in rows[:1000]]
    plant = Component(fmus / "ArmPlant.fmu", "accuracy")
    try:
        plant.instantiate()
        plant.initialize({"theta_arm_0": x0[2], **values})
        names = list(model.STATE_NAMES[:3])
        got = [plant.get(names)]
        for k, u in enumerate(torques):
            plant.set({"tau_in": u})
            plant.step(k * 1e-3, 1e-3)
            got.append(plant.get(names))
    finally:
        plant.free()
    ref = hold_response(model.ArmParams(), x0, torques, 1e-3)[:, :3]
    return float(np.abs(np.array(got) - ref).max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="runs per case (median), default 5")
    ap.add_argument("--fmus", help="folder with ArmPlant.fmu, ArmPlantC.fmu, TSPDCController.fmu, "
                    "TSPDCControllerC.fmu, ArmLoop.fmu (default: build)")
    ap.add_argument("--quick", action="store_true", help="h = 1e-3 s cases only, no libcosim, no accuracy")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_fmus_") as tmp:
        fmus = Path(args.fmus) if args.fmus else build_fmus(Path(tmp))
        return _run(fmus, args)


def _run(fmus: Path, args) -> int:
    python, c_plant = _system(fmus, "ArmPlant.fmu"), _system(fmus, "ArmPlantC.fmu")
    native = _system(fmus, "ArmPlantC.fmu", "TSPDCControllerC.fmu")
    steps = (1e-3,) if args.quick else (1e-3, 1e-4)
    # tighter velocity tolerances: 3e-10 rad/s, and as tight as the angles' (before atol_omega existed)
    variants = ({"atol_omega": 3e-10}, {"atol_omega": 1e-11})
    specs = []  # (label, key, h, one run)
    for h in steps:
        gs = "gauss-seidel"
        specs += [("(a) cosim, Python FMUs, Gauss-Seidel", "a", h, partial(once_cosim, python, h, gs, X0_PAPER)),
                  ("(b) cosim, C plant FMU, Gauss-Seidel", "b", h, partial(once_cosim, c_plant, h, gs, X0_PAPER)),
                  ("(d) in-process, no FMI, Gauss-Seidel", "d", h, partial(once_in_process, fmus, h)),
                  ("(e) cosim, native pair (C plant + C controller), Gauss-Seidel", "e", h,
                   partial(once_cosim, native, h, gs, X0_PAPER))]
    specs += [("(f) ArmLoop.fmu (all C), our master as one component", "f", 1e-3, partial(once_loop_fmu, fmus, 1e-3)),
              ("(f') ArmLoop.fmu under fmpy.simulate_fmu", "f'", 1e-3, partial(once_loop_fmpy, fmus, 1e-3))]
    for variant in variants:
        specs.append((f"(a') as (a), plant atol_omega={variant['atol_omega']:g} rad/s", "a'", 1e-3,
                      partial(once_cosim, python, 1e-3, "gauss-seidel", {"plant": {**X0_PAPER["plant"], **variant}})))
    with tempfile.TemporaryDirectory(prefix="bench_libcosim_") as tmp:
        have_libcosim = False
        if not args.quick:
            try:
                import libcosimpy  # noqa: F401
                have_libcosim = True
            except ImportError:
                pass
            ssd = {"py": libcosim_ssd(python, Path(tmp) / "py"), "c": libcosim_ssd(c_plant, Path(tmp) / "c")}
            rest = {"plant": {"theta_arm_0": 0.0}}
            for h, start, what in ((5e-4, X0_PAPER, ""), (1e-4, X0_PAPER, ""),
                                   (1e-3, rest, ", from rest (call overhead)")):
                for system, plant, key in ((python, "py", "c"), (c_plant, "c", "c-C")):
                    kind = "Python FMUs" if plant == "py" else "C plant FMU"
                    specs.append((f"(c) libcosim, {kind}, Jacobi{what}", key, h,
                                  partial(once_libcosim, ssd[plant], h, start) if have_libcosim else None))
                    specs.append((f"(c) cosim, {kind}, Jacobi{what}", f"cosim-{key}", h,
                                  partial(once_cosim, system, h, "jacobi", start)))
        # round robin: every case once per round, so that a change of machine load hits all alike
        runs: dict[int, list[dict]] = {i: [] for i in range(len(specs))}
        for _ in range(args.repeat):
            for i, (_, _, _, once) in enumerate(specs):
                if once is not None:
                    runs[i].append(once())
    cases = []
    for i, (label, key, h, once) in enumerate(specs):
        if once is None:
            cases.append((label, key, h, None))
            continue
        rs = runs[i]
        fig = {"loop_s": statistics.median(r["loop_s"] for r in rs), "loop_runs_s": [r["loop_s"] for r in rs],
               "steps": round(T_END / h), "theta_arm_end": rs[-1]["theta_arm_end"]}
        if rs[-1]["run_s"] is not None:
            fig.update({"run_s": statistics.median(r["run_s"] for r in rs), "run_runs_s": [r["run_s"] for r in rs]})
        if key.startswith("c") and "libcosim" in label:
            fig["note"] = ("loop_s is execution.step() (libcosim's initialization included); run_s adds loading "
                           "the SSD and reading back the observer's time series")
        cases.append((label, key, h, fig))

    rows, figures = [], []
    for label, key, h, fig in cases:
        if fig is None:
            rows.append([label, f"{h:g}", "libcosimpy not installed", "", "", "", ""])
            continue
        us = 1e6 * fig["loop_s"] / fig["steps"]
        rtf = T_END / fig["loop_s"]
        fig.update({"case": label, "key": key, "h": h, "us_per_step": us, "steps_per_s": fig["steps"] / fig["loop_s"],
                    "real_time_factor": rtf,
                    "real_time_factor_run": T_END / fig["run_s"] if "run_s" in fig else None})
        figures.append(fig)
        rows.append([label, f"{h:g}", f"{us:.1f}", f"{fig['steps_per_s']:.0f}", f"{rtf:.1f}",
                     f"{fig['run_s']:.3f}" if "run_s" in fig else "-", f"{fig['theta_arm_end']:.12g}"])
    print(table(rows, ["case", "h s", "us/step", "steps/s", "x real time", "run s", "theta_arm(3 s) rad"]))

    def us(key, h):
        return next((f["us_per_step"] for f in figures if f["key"] == key and f["h"] == h), math.nan)

    ratios = []
    for h in steps:
        ratios.append({"h": h, "a_over_d": us("a", h) / us("d", h), "b_over_a": us("b", h) / us("a", h),
                       "throughput_b_over_a": us("a", h) / us("b", h),
                       "throughput_e_over_a": us("a", h) / us("e", h)})
    print()
    print(table([[f"{r['h']:g}", f"{r['a_over_d']:.2f}", f"{r['b_over_a']:.2f}", f"{r['throughput_b_over_a']:.2f}",
                  f"{r['throughput_e_over_a']:.1f}"] for r in ratios],
                ["h s", "time (a)/(d): FMI layer", "time (b)/(a): C plant", "throughput (b)/(a)",
                 "(e)/(a) throughput"]))
    same = all(f["theta_arm_end"] == next(g["theta_arm_end"] for g in figures if g["key"] == "d" and g["h"] == f["h"])
               for f in figures if f["key"] == "a")
    print(f"\n(a) and (d) end at the same theta_arm bit for bit: {'yes' if same else 'NO'}")
    same_e = all(f["theta_arm_end"] == next(g["theta_arm_end"] for g in figures if g["key"] == "a" and g["h"] == f["h"])
                 for f in figures if f["key"] in ("e", "f", "f'"))
    print(f"(e), (f) and (f') end at the theta_arm of (a) bit for bit: {'yes' if same_e else 'NO'}")
    accuracy = None
    if not args.quick:
        accuracy = {"default": plant_accuracy(fmus, {})}
        for variant in variants:
            accuracy[", ".join(f"{k}={v:g}" for k, v in variant.items())] = plant_accuracy(fmus, variant)
        print("ArmPlant.fmu max angle error over 1 s of the paper torque vs solve_ivp (rtol 1e-10): "
              + ", ".join(f"{k}: {v:.3g} rad" for k, v in accuracy.items()) + " (bound 1e-8 rad)")
    rtf_a = T_END / (us("a", 1e-3) * 1e-6 * round(T_END / 1e-3))
    rtf_e = T_END / (us("e", 1e-3) * 1e-6 * round(T_END / 1e-3))
    target = {"python_pair_rtf_h1e-3": rtf_a, "target_rtf": TARGET_RTF, "met": rtf_a >= TARGET_RTF,
              "c_plant_throughput_ratio": ratios[0]["throughput_b_over_a"], "target_c_ratio": 2.0,
              "c_met": ratios[0]["throughput_b_over_a"] >= 2.0,
              "native_pair_rtf_h1e-3": rtf_e, "target_native_rtf": TARGET_NATIVE_RTF,
              "native_met": rtf_e >= TARGET_NATIVE_RTF}
    print(f"target (a) at h = 1e-3 s >= {TARGET_RTF:g}x real time: {rtf_a:.1f}x "
          f"({'met' if target['met'] else f'missed by {100 * (1 - rtf_a / TARGET_RTF):.0f} %'}); "
          f"(b) >= 2x the throughput of (a): {ratios[0]['throughput_b_over_a']:.2f}x "
          f"({'met' if target['c_met'] else 'missed'}); "
          f"(e) at h = 1e-3 s >= {TARGET_NATIVE_RTF:g}x real time: {rtf_e:.1f}x "
          f"({'met' if target['native_met'] else f'missed by {100 * (1 - rtf_e / TARGET_NATIVE_RTF):.0f} %'})")
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    path = write("cosim_throughput", {"t_end_s": T_END, "repeat": args.repeat, "load_average": load,
                                      "cases": figures, "ratios": ratios, "plant_accuracy_rad": accuracy,
                                      "targets": target})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
