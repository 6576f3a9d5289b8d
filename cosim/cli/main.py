"""Command line: ``python -m cosim {design,build,run,check,compare,simulate} …``.

Every expected failure (bad parameters, infeasible options, bad files) ends with
one ``error:`` line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

EXIT_USAGE = 2


class CLIError(Exception):
    """An expected failure, reported as one line."""


def _load_params(path: str | None):
    from plant_fmu.model import ArmParams

    if path is None:
        return ArmParams()
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CLIError(f"parameter file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CLIError(f"parameter file {path} is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise CLIError(f"parameter file {path} must hold a JSON object of name: value")
    try:
        return ArmParams.from_dict(data)
    except (TypeError, ValueError) as e:
        raise CLIError(f"parameter file {path}: {e}") from None


def _x0(text: str | None):
    from control_design.lmi import PAPER_X0

    if text is None:
        return PAPER_X0
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CLIError(f"--x0 must be 6 comma-separated numbers (rad, rad/s), got {text!r}") from None
    if len(values) != 6:
        raise CLIError(f"--x0 must have 6 entries, got {len(values)}")
    return values


def make_design(args, progress=print):
    """Design from parsed ``design`` options (shared by ``design`` and ``build``)."""
    from control_design.lmi import DesignOptions
    from control_design.synthesis import max_alpha, synthesize
    from control_design.tsmodel import Region, build_ts_model

    params = _load_params(args.params)
    try:
        region = Region(args.delta_max, args.omega_max)
        options = DesignOptions(alpha=args.alpha, mu=None if args.mu == 0 else args.mu, x0=_x0(args.x0),
                                relaxed=args.relaxed, pole_radius=args.pole_radius,
                                contain_region=args.contain_region)
    except ValueError as e:
        raise CLIError(str(e)) from None
    t = time.perf_counter()
    ts = build_ts_model(params, args.structure, region)
    if args.max_alpha:
        def step(alpha, status, margin):
            progress(f"  alpha = {alpha:8.4f} 1/s: {'feasible' if margin and margin > 0 else 'infeasible'}")
        progress(f"bisecting on alpha for {args.structure} ({options.describe()}) ...")
        design = max_alpha(ts, options, solver=args.solver, progress=step)
    else:
        design = synthesize(ts, options, solver=args.solver)
    return design, time.perf_counter() - t


def add_design_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("design options")
    g.add_argument("--structure", choices=("paper16", "reduced4"), default="paper16",
                   help="T-S structure: the paper's 16 rules (z1..z4) or 4 rules on K_gb, K_f (default paper16)")
    g.add_argument("--alpha", type=float, default=3.0, help="decay rate alpha in 1/s (default 3)")
    g.add_argument("--max-alpha", action="store_true", help="find the largest feasible alpha by bisection")
    g.add_argument("--mu", type=float, default=10.0,
                   help="bound on |tau_in| in N.m for trajectories from x0; 0 = none (default 10)")
    g.add_argument("--x0", help="initial state 'th_m,th_g,th_a,w_m,w_g,w_a' in rad, rad/s "
                   "(default: the paper's, arm at 2 deg)")
    g.add_argument("--relaxed", action="store_true", help="relaxed conditions of Tuan et al. (2001)")
    g.add_argument("--pole-radius", type=float, help="closed-loop poles inside |s| < R (1/s)")
    g.add_argument("--no-contain-region", dest="contain_region", action="store_false",
                   help="do not require the invariant ellipsoid to stay in the operating region")
    g.add_argument("--delta-max", type=float, default=2 * math.pi,
                   help="region bound on the gearbox deflection |theta_m - theta_g| in rad (default 2*pi)")
    g.add_argument("--omega-max", type=float, default=10.0,
                   help="region bound on the motor speed |omega_m| in rad/s (default 10)")
    g.add_argument("--params", help="JSON file of plant parameters (name: value, SI units) overriding defaults")
    g.add_argument("--solver", default="CLARABEL", help="cvxpy SDP solver (default CLARABEL; SCS for comparison)")


def cmd_design(args) -> int:
    from control_design.synthesis import save_design

    design, wall = make_design(args)
    try:
        save_design(design, args.out)
    except OSError as e:
        raise CLIError(f"cannot write {args.out}: {e.strerror or e}") from None
    v = design.verification
    print(f"{design.ts.structure}: {design.ts.n_rules} rules, {design.options.describe()}")
    print(f"solver {design.solver}: build {design.build_time_s:.3f} s, solve {design.solve_time_s:.3f} s, "
          f"total {wall:.3f} s")
    print(f"verified: {v.verified} ({v.n_lmis} LMIs, largest eigenvalue {v.max_eig:.3g} 1/s"
          + (f", max |u| bound {v.max_input_bound:.4g} N.m" if v.max_input_bound is not None else "") + ")")
    for note in design.notes:
        print(f"note: {note}")
    print(f"wrote {args.out}")
    return 0


def cmd_simulate(args) -> int:
    """Design (or load) and run the in-process reference simulation of the paper's scenario."""
    from control_design.synthesis import load_design, save_design
    from cosim.analysis.metrics import PAPER_RESULTS, summarize
    from cosim.analysis.reference import simulate_continuous

    if args.design:
        design = load_design(args.design)
    else:
        design, _ = make_design(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    save_design(design, out / "design.json")
    tr = simulate_continuous(design, design.options.x0, t_end=args.t_end)
    summary = summarize(tr.t, tr.x[:, 2], tr.x[:, 5], tr.tau)
    (out / "reference_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    from cosim.analysis.plots import plot_trajectory

    plot_trajectory(tr, out, title=f"{design.ts.structure}, {design.options.describe()}")
    print(f"{'':28s}{'paper':>12s}{'this run':>12s}")
    for key, label in (("settling_time_s", "settling time (2 %) [s]"),
                       ("peak_arm_velocity_rad_s", "peak arm velocity [rad/s]"),
                       ("peak_torque_Nm", "peak motor torque [N.m]")):
        print(f"{label:28s}{PAPER_RESULTS[key]:12.4g}{summary[key]:12.4g}")
    print(f"wrote {out}/design.json, reference_summary.json and plots")
    return 0


def cmd_build(args) -> int:
    """Build both FMUs from a design file (or the default design)."""
    from control_design.synthesis import design_to_dict, load_design
    from cosim.build.pythonfmus import build_controller, build_plant

    if args.design:
        design = load_design(args.design)
    else:
        print("no --design given: designing the default controller (paper16, alpha=3, mu=10 N.m) ...")
        design, wall = make_design(args)
        print(f"designed and verified in {wall:.2f} s")
    out = Path(args.out)
    try:
        plant = build_plant(out)
        controller = build_controller(design_to_dict(design), out)
    except OSError as e:
        raise CLIError(f"cannot write the FMUs into {out}: {e}") from None
    print(f"wrote {plant}")
    print(f"wrote {controller} ({design.ts.structure}, {design.ts.n_rules} rules)")
    if args.c_plant:
        from cosim.build.native import build_c_plant

        print(f"wrote {build_c_plant(out, python_fmu=plant)} (native C plant, same interface as ArmPlant)")
    return 0


def cmd_run(args) -> int:
    """The main job: co-simulate, write results, print the paper comparison."""
    from control_design.sampling import step_warning
    from cosim.analysis.metrics import PAPER_RESULTS
    from cosim.analysis.results import plot_result, run_summary, write_summary
    from cosim.cli import run as runner
    from cosim.master.isolated import run_isolated
    from cosim.master.system import SystemError_

    say = (lambda *a, **k: None) if args.quiet else print
    if not (math.isfinite(args.step) and args.step > 0 and math.isfinite(args.t_end) and args.t_end > 0):
        raise CLIError(f"need --step > 0 and --t-end > 0 (s), got {args.step:g} and {args.t_end:g}")
    try:
        system = runner.assemble(args, say)
        sets = runner.parse_sets(args.set)
        start = sets  # applied after the system's parameter bindings (the paper's scenario by default)
        schedule = runner.read_schedule(args.reference, system) if args.reference else None
    except runner.RunError as e:
        raise CLIError(str(e)) from None
    design = runner.controller_design(system.components["controller"]) if "controller" in system.components else None
    warnings = []
    if design is not None:
        w = step_warning(design, args.step, args.ordering)
        if w:
            warnings.append(w)
            print(f"warning: {w}", file=sys.stderr)
    say(f"co-simulating {', '.join(f'{n} = {p.name}' for n, p in system.components.items())}: "
        f"{args.t_end:g} s at h = {args.step:g} s, {args.ordering}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        result = run_isolated(system, args.t_end, args.step, args.ordering, out / "trajectory.csv",
                              start_values=start, schedule=schedule, progress=runner.Progress(not args.quiet))
    except SystemError_ as e:
        raise CLIError(str(e)) from None
    result.warnings += warnings
    theta_ref = start.get("controller", {}).get("theta_ref", 0.0)
    summary = run_summary(result, theta_ref=theta_ref)
    write_summary(summary, out / "summary.json")
    plots = plot_result(result, out, title=f"{args.ordering}, h = {args.step:g} s", theta_ref=theta_ref)
    say(f"wrote {out}/trajectory.csv ({len(result.rows)} rows), summary.json"
        + (f" and {', '.join(p.name for p in plots)}" if plots else ""))
    if "settling_time_s" in summary:
        say(f"\n{'':28s}{'paper':>12s}{'this run':>12s}")
        for key, label in (("settling_time_s", "settling time (2 %) [s]"),
                           ("peak_arm_velocity_rad_s", "peak arm velocity [rad/s]"),
                           ("peak_torque_Nm", "peak motor torque [N.m]")):
            say(f"{label:28s}{PAPER_RESULTS[key]:12.4g}{summary[key]:12.4g}")
        say(f"{'wall time [s]':28s}{'':>12s}{summary['wall_time_s']:12.3g}"
            f"   (loading and stepping the FMUs, {summary['real_time_factor']:.1f} x real time)")
        say(f"{'  of which the steps [s]':28s}{'':>12s}{summary['loop_time_s']:12.3g}"
            f"   ({summary['loop_real_time_factor']:.1f} x real time, the rows streamed to disk as they go)")
    if result.error:
        print(f"error: the run stopped at t = {result.rows[-1][0] if result.rows else 0:g} s: {result.error}",
              file=sys.stderr)
        print(f"partial results kept in {out}/", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m cosim",
        description="T-S fuzzy PDC control of a flexible-joint arm: LMI design, FMI 2.0 FMUs, co-simulation.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("design", help="solve the PDC LMIs and write a verified design (JSON)",
                       description="Solve the PDC LMIs with cvxpy + Clarabel, verify the gains with numpy "
                       "and write design.json.")
    add_design_arguments(p)
    p.add_argument("--out", default="design.json", help="output file (default design.json)")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("build", help="build ArmPlant.fmu and TSPDCController.fmu (FMI 2.0 co-simulation)",
                       description="Build the plant and controller FMUs with pythonfmu and complete their "
                       "modelDescription.xml. Without --design, the default controller is designed first; "
                       "the design options below then apply.")
    p.add_argument("--design", help="verified design file written by 'design' (re-verified before use)")
    p.add_argument("--out", default="fmus", help="output folder (default fmus/)")
    p.add_argument("--c-plant", action="store_true",
                   help="also compile ArmPlantC.fmu, the plant in C (needs cmake and a C compiler)")
    add_design_arguments(p)
    p.set_defaults(func=cmd_build)

    p = sub.add_parser("run", help="the main job: co-simulate plant and controller FMUs, write results and plots",
                       description="Co-simulate the plant and controller FMUs with a fixed-step fmpy master. "
                       "By default: design the default controller, build both FMUs into fmus/, write "
                       "fmus/SystemStructure.ssd, run the paper's scenario (arm at 2 deg, 0-3 s) and write "
                       "trajectory.csv, summary.json and plots into results/.")
    g = p.add_argument_group("system")
    g.add_argument("--system", help="SSP 1.0 SystemStructure.ssd (or .ssp) naming the components and connections")
    g.add_argument("--plant", help="use this FMU as the plant (same interface as ArmPlant)")
    g.add_argument("--controller", help="use this FMU as the controller (same interface as TSPDCController)")
    g.add_argument("--fmus", default="fmus", help="folder of the default FMUs (default fmus/)")
    g.add_argument("--no-build", action="store_true", help="use the FMUs in --fmus as they are")
    g.add_argument("--design", help="build the controller from this design file instead of designing")
    g = p.add_argument_group("run")
    g.add_argument("--step", type=float, default=1e-3, help="communication step h in s (default 1e-3)")
    g.add_argument("--t-end", type=float, default=3.0, help="stop time in s (default 3)")
    g.add_argument("--ordering", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="gauss-seidel: controller then plant, zero-delay sample and hold (default); "
                   "jacobi: both from the previous exchange, one step of delay")
    g.add_argument("--set", action="append", metavar="COMP.VAR=VALUE",
                   help="parameter or start value, e.g. --set plant.J_arm=0.02 --set controller.theta_ref=1.57 "
                   "(repeatable; the paper's plant.theta_arm_0 = 2 deg is the default)")
    g.add_argument("--reference", metavar="CSV", help="set-point schedule: columns time, theta_ref (rad)")
    g.add_argument("--out", default="results", help="output folder (default results/)")
    g.add_argument("--quiet", action="store_true", help="print only warnings and errors")
    add_design_arguments(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("simulate", help="reference simulation (scipy, no FMI) of the paper's scenario",
                       description="Design (or load --design) and simulate the nonlinear arm under the "
                       "continuous PDC law with solve_ivp; write the summary and plots.")
    add_design_arguments(p)
    p.add_argument("--design", help="use this design file instead of designing")
    p.add_argument("--t-end", type=float, default=3.0, help="simulated time in s (default 3)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.set_defaults(func=cmd_simulate)

    from cosim.cli.compare import add_parser as add_compare_parser

    add_compare_parser(sub)

    def cmd_check(args) -> int:
        from cosim.check.battery import cmd_check  # lazily: importing fmpy is slow and only ``check`` needs it

        return cmd_check(args)

    p = sub.add_parser("check", help="compliance battery for FMI 2.0 co-simulation FMUs",
                       description="Check each FMU (archive safety, modelDescription, schema, units, binary, "
                       "lifecycle, state round trip, short run) and print a PASS/FAIL/SKIP table; "
                       "exit 1 if any check failed.")
    p.add_argument("fmus", nargs="+", metavar="FMU", help="FMU files to check")
    p.add_argument("--quiet", action="store_true", help="list only the failed checks of each FMU")
    p.set_defaults(func=cmd_check)
    return parser


def main(argv=None) -> int:
    from control_design.errors import DesignError  # not control_design.synthesis: that imports cvxpy
    from cosim.build.pythonfmus import BuildError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CLIError, DesignError, BuildError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
