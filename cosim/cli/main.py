"""``python -m cosim {design,build,run,check,compare,simulate,sweep,optimize} …``: the parser and the small commands.

``run``, ``compare``, ``sweep`` and ``optimize`` have modules of their own (:mod:`cosim.cli.run`,
:mod:`cosim.cli.compare`, :mod:`cosim.cli.sweep`).
Every expected failure (bad parameters, infeasible options, bad files) ends with one ``error:``
line on stderr and exit status 2, never a traceback. Heavy packages (fmpy, cvxpy) are imported
by the command that needs them, not at start-up.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from control_design.scenario import PAPER_T_END
from cosim.build.metadata import PROJECT, project_version
from cosim.cli import compare, run, sweep, validate
from cosim.cli.design_args import add_design_arguments, design_from_args, fmu_folder_lock, make_design
from cosim.cli.errors import EXIT_USAGE, CLIError


def cmd_design(args) -> int:
    """Solve, verify and write one design."""
    from control_design.design import save_design

    validate.writable_file("--out", args.out)
    if args.certify_step is not None:  # before the design is solved
        validate.number_in("--certify-step", args.certify_step, 1e-6, 1.0, "s")
    design, wall = make_design(args)
    if args.certify_step is not None:
        design = certify_step(design, args.certify_step, args.ordering)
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
    if v.cost_bound is not None:
        print(f"guaranteed cost: J = int(x'Qx + R tau^2) dt <= {v.cost_bound:.6g} from x0")
    for note in design.notes:
        print(f"note: {note}")
    if design.sampled is not None:
        c = design.sampled
        print(f"sampled loop certified at h = {c.h:g} s, {c.ordering}: rho = {c.rho:.6g} per step "
              f"(decay {c.decay:.4g} 1/s), ellipsoid level {c.level:.4g} (x0 at {c.check.x0_level:.4g}), "
              f"solve {c.solve_time_s:.2f} s; scope: the polytopic ZOH model with weights frozen over each step")
    print(f"wrote {args.out}")
    return 0


def certify_step(design, h: float, ordering: str):
    """The design with the certificate of its sampled loop at step ``h`` (s) and ``ordering``
    (:func:`control_design.sampled.certify_sampled`); DesignError (one line) when it cannot be had."""
    from cosim.cli.design_args import certify_for

    return certify_for(design, h, ordering, say=lambda *a: None)  # cmd_design prints its own summary


def cmd_simulate(args) -> int:
    """Design (or load) and run the in-process reference simulation of the paper's scenario."""
    from atomicio.files import atomic_write_text
    from control_design.design import save_design
    from cosim.analysis.metrics import paper_comparison, summarize
    from cosim.analysis.plots import plot_trajectory
    from cosim.analysis.reference import simulate_continuous

    validate.number_in("--t-end", args.t_end, validate.SIMULATE_T_END_MIN, validate.SIMULATE_T_END_MAX, "s")
    out = validate.writable_folder("--out", args.out)
    design = design_from_args(args)
    out.mkdir(parents=True, exist_ok=True)
    save_design(design, out / "design.json")
    tr = simulate_continuous(design, design.options.x0, t_end=args.t_end)
    summary = summarize(tr.t, tr.x[:, 2], tr.x[:, 5], tr.tau)
    atomic_write_text(out / "reference_summary.json", json.dumps(summary, indent=2) + "\n")
    plot_trajectory(tr, out, title=f"{design.ts.structure}, {design.options.describe()}")
    print("\n".join(paper_comparison(summary)))
    print(f"wrote {out}/design.json, reference_summary.json and plots")
    return 0


def cmd_build(args) -> int:
    """Build the FMUs from a design file (or the default design), document them, and lay them out
    for the FMI cross-check when asked."""
    from control_design.design import design_to_dict
    from cosim.build.pythonfmus import build_controller, build_plant

    out = validate.writable_folder("--out", args.out)
    if args.cross_check:
        validate.writable_folder("--cross-check", args.cross_check)
    design = design_from_args(args)
    try:
        with fmu_folder_lock(out):
            plant = build_plant(out)
            print(f"wrote {plant}")
            controller = build_controller(design_to_dict(design), out)
            print(f"wrote {controller} ({design.ts.structure}, {design.ts.n_rules} rules)")
            built = [plant, controller]
            loop_plant, loop_controller = plant, controller  # inside ArmLoop.fmu: the C ones when they are built
            if args.c_plant:
                from cosim.build.native import build_c_plant

                loop_plant = build_c_plant(out, python_fmu=plant)
                built.append(loop_plant)
                print(f"wrote {loop_plant} (native C plant, same interface as ArmPlant)")
            if args.c_controller:
                from cosim.build.native import build_c_controller

                loop_controller = build_c_controller(design_to_dict(design), out, python_fmu=controller)
                built.append(loop_controller)
                print(f"wrote {loop_controller} (native C controller, same interface as TSPDCController)")
            if args.closed_loop:
                from cosim.build.closed_loop import build_closed_loop

                built.append(build_closed_loop(loop_plant, loop_controller, out))
                print(f"wrote {built[-1]} (closed loop: {loop_controller.name} then {loop_plant.name}, "
                      "one FMI 2.0 co-simulation FMU)")
            _document(built, plant, controller, args.cross_check)
    except OSError as e:
        raise CLIError(f"cannot write the FMUs into {out}: {e.strerror or e}") from None
    return 0


def _document(fmus: list, plant, controller, cross_check: str | None) -> None:
    """Give each FMU this build wrote its documentation/ and reference result (other FMUs in the
    folder are left as they are); lay them out for the FMI cross-check into ``cross_check`` when
    given, and validate that folder with fmpy."""
    from cosim.build.fmudoc import document_fmus, validate_cross_check, write_cross_check

    for d in document_fmus(fmus, plant, controller):
        print(f"documented {d.path} (+{(d.size_after - d.size_before) / 1024:.0f} kB: documentation/index.html, "
              f"the reference result and its plot)")
    if cross_check:
        folders = write_cross_check(fmus, cross_check)
        n, problems = validate_cross_check(cross_check)
        if problems:
            raise CLIError(f"the cross-check folder {cross_check} fails fmpy's validation: {problems[0]}")
        print(f"wrote {len(folders)} FMUs into {cross_check}/fmus/ (fmpy's cross-check validation: "
              f"{n} FMUs, no problem)")


def cmd_check(args) -> int:
    """The compliance battery (fmpy is imported here: only ``check`` needs it at once)."""
    from cosim.check.battery import cmd_check as check
    from cosim.check.probe import ProbeError, executable

    if args.junit:
        validate.writable_file("--junit", args.junit)
    try:
        executable()  # built once here, so a missing compiler is one error and not a FAIL on every FMU
    except ProbeError as e:
        raise CLIError(f"cosim check loads FMUs in a native probe and cannot build it: {e}; "
                       "install gcc (Debian: apt-get install gcc) or set CC") from None
    return check(args)


def invoked_name(argv0: str) -> str:
    """How the user started the command line, for usage and error lines.

    Parameters
    ----------
    argv0 : str
        ``sys.argv[0]``: the console script's path (``…/bin/ts-pdc-cosim``), or ``…/cosim/__main__.py``
        under ``python -m cosim``, or ``-c``.

    Returns
    -------
    str
        The script's name (``ts-pdc-cosim``, without a Windows ``.exe``), or ``python -m cosim``
        when Python ran a module, a ``.py`` file or ``-c``.
    """
    name = os.path.basename(argv0)
    if name.lower().endswith(".exe"):
        name = name[:-4]
    if not name or name == "-c" or name.endswith(".py"):
        return "python -m cosim"
    return name


class Parser(argparse.ArgumentParser):
    """argparse with the command line's own error form: one ``error:`` line (and exit status 2)."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"error: {message} (see '{self.prog} --help')\n")


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    parser = Parser(
        prog=prog or "python -m cosim",
        description="T-S fuzzy PDC control of a flexible-joint arm: LMI design, FMI 2.0 FMUs, co-simulation.",
    )
    parser.add_argument("--version", action="version", version=f"{PROJECT} {project_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("design", help="solve the PDC LMIs and write a verified design (JSON)",
                       description="Solve the PDC LMIs with cvxpy + Clarabel, verify the gains with numpy "
                       "and write design.json.")
    add_design_arguments(p)
    p.add_argument("--out", default="design.json", help="output file (default design.json)")
    p.add_argument("--ordering", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="the master's ordering the --certify-step certificate is for (default gauss-seidel; "
                   "jacobi: one step of delay, an augmented state)")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("build", help="build ArmPlant.fmu and TSPDCController.fmu (FMI 2.0 co-simulation)",
                       description="Build the plant and controller FMUs with pythonfmu and complete their "
                       "modelDescription.xml. Without --design, the default controller is designed first; "
                       "the design options below then apply.")
    p.add_argument("--design", help="verified design file written by 'design' (re-verified before use)")
    p.add_argument("--out", default="fmus", help="output folder (default fmus/)")
    p.add_argument("--c-plant", action="store_true",
                   help="also compile ArmPlantC.fmu, the plant in C (needs cmake and a C compiler)")
    p.add_argument("--c-controller", action="store_true",
                   help="also compile TSPDCControllerC.fmu, the controller of the same design in C "
                   "(needs cmake and a C compiler)")
    p.add_argument("--cross-check", metavar="DIR",
                   help="also lay the FMUs out in DIR as the FMI cross-check repository expects "
                   "(fmus/2.0/cs/<platform>/ts-pdc-cosim/<version>/<Model>/ with <Model>.fmu, _ref.csv, _ref.opt, "
                   "_in.csv and a ReadMe.md) and check DIR with fmpy's cross-check validation")
    p.add_argument("--closed-loop", action="store_true",
                   help="also build ArmLoop.fmu: controller and plant (the C ones with --c-plant, --c-controller) in "
                   "closed loop as one FMU, input theta_ref, outputs the six states and tau_in "
                   "(fmu-manipulation-toolbox)")
    add_design_arguments(p)
    p.set_defaults(func=cmd_build)

    run.add_parser(sub)

    p = sub.add_parser("simulate", help="reference simulation (scipy, no FMI) of the paper's scenario",
                       description="Design (or load --design) and simulate the nonlinear arm under the "
                       "continuous PDC law with solve_ivp; write the summary and plots.")
    add_design_arguments(p)
    p.add_argument("--design", help="use this design file instead of designing")
    p.add_argument("--t-end", type=float, default=PAPER_T_END, help=f"simulated time in s (default {PAPER_T_END:g})")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.set_defaults(func=cmd_simulate)

    compare.add_parser(sub)

    p = sub.add_parser("check", help="compliance battery for FMI 2.0 co-simulation FMUs",
                       description="Check each FMU (archive safety, modelDescription, schema, units, metadata, "
                       "binary: loaded in a native probe process as a C host does, instantiate variations, "
                       "lifecycle, reset, state round trip, short run against a shipped reference result, "
                       "wrong-state calls, logger componentEnvironment, memory given back) and print a table of "
                       "PASS/INFO/WARN/FAIL/SKIP rows: FAIL breaks a rule of the FMI 2.0 standard (named in the "
                       "row), WARN is legal but weak, INFO is a note; exit 1 only if a check failed.")
    p.add_argument("fmus", nargs="+", metavar="FMU", help="FMU files to check")
    p.add_argument("--quiet", action="store_true", help="list only the failed checks of each FMU")
    p.add_argument("--strict", action="store_true",
                   help="the project's policies (a unit on every Real, complete InitialUnknowns, a description "
                   "on every variable) are FAILs instead of WARNs")
    p.add_argument("--format", choices=("table", "json"), default="table",
                   help="table (default) or json: one record per row (fmu, check, status, rule, detail, time_s) "
                   "as a JSON array on stdout")
    p.add_argument("--junit", metavar="FILE", help="also write the rows as JUnit XML to FILE (one testcase a row)")
    p.add_argument("--jobs", type=validate.positive_int, default=1, metavar="N",
                   help="check N FMUs at once in parallel worker processes (default 1); output keeps the order given")
    p.add_argument("--timeout", type=validate.positive_int, default=60, metavar="S",
                   help="seconds each binary row may take before it is reported as hung in the FMI call it was "
                   "making (default 60; the wrong-state row gets at most 5)")
    p.set_defaults(func=cmd_check)

    sweep.add_parsers(sub)
    return parser


def main(argv=None) -> int:
    """Run one command; ``argv`` None means the process's command line (and its program name)."""
    from atomicio.files import LockBusy
    from control_design.errors import DesignError  # not control_design.synthesis: that imports cvxpy
    from cosim.build import BuildError

    parser = build_parser(invoked_name(sys.argv[0]) if argv is None else None)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CLIError, DesignError, BuildError, LockBusy) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as e:  # Ctrl-C, or cosim.master.isolated.Interrupted for SIGTERM and SIGHUP too
        print("interrupted", file=sys.stderr)
        return getattr(e, "exit_code", 130)
