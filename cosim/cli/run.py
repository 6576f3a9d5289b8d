"""``python -m cosim run``: the main job, from command-line options to result files.

Builds the default FMUs when needed, assembles the system (SSD or by-name pair),
applies --set values and a --reference schedule, runs the master in a child process, and
writes trajectory.csv, summary.json and the plots. fmpy and the master are imported when
the command runs, not when the parser is built.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

from control_design.scenario import PAPER_START, PAPER_STEP, PAPER_T_END
from cosim.cli import validate
from cosim.cli.design_args import add_design_arguments, design_from_args, fmu_folder_lock
from cosim.cli.errors import CLIError
from cosim.master import ORDERINGS

#: --step-timeout's default (s); cosim.master.isolated.DEFAULT_STEP_TIMEOUT, not imported with the parser
DEFAULT_STEP_TIMEOUT = 60.0


def add_parser(subparsers) -> None:
    """Register ``run`` on the subparsers of ``python -m cosim``."""
    p = subparsers.add_parser(
        "run", help="the main job: co-simulate plant and controller FMUs, write results and plots",
        description="Co-simulate the plant and controller FMUs with a fixed-step fmpy master. By default: "
        "design the default controller, build both FMUs into fmus/, write fmus/SystemStructure.ssd and .ssp, run the "
        "paper's scenario (arm at 2 deg, 0-3 s) and write trajectory.csv, summary.json and plots into results/.")
    g = p.add_argument_group("system")
    g.add_argument("--system", help="SSP 1.0 system: a SystemStructure.ssd (sources relative to it) or a "
                   "self-contained .ssp archive (SSD and resources/) naming the components and connections")
    g.add_argument("--plant", help="use this FMU as the plant (same interface as ArmPlant)")
    g.add_argument("--controller", help="use this FMU as the controller (same interface as TSPDCController)")
    g.add_argument("--fmus", default="fmus", help="folder of the default FMUs (default fmus/)")
    g.add_argument("--no-build", action="store_true", help="use the FMUs in --fmus as they are")
    g.add_argument("--design", help="build the controller from this design file instead of designing")
    g = p.add_argument_group("run")
    g.add_argument("--step", type=float, default=PAPER_STEP, help=f"communication step h in s (default {PAPER_STEP:g})")
    g.add_argument("--t-end", type=float, default=PAPER_T_END, help=f"stop time in s (default {PAPER_T_END:g})")
    g.add_argument("--ordering", choices=ORDERINGS, default=ORDERINGS[0],
                   help="gauss-seidel: controller then plant, zero-delay sample and hold (default); "
                   "jacobi: both from the previous exchange, one step of delay")
    g.add_argument("--set", action="append", metavar="COMP.VAR=VALUE",
                   help="parameter or start value, e.g. --set plant.J_arm=0.02 --set controller.theta_ref=1.57 "
                   "(repeatable; the paper's plant.theta_arm_0 = 2 deg is the default)")
    g.add_argument("--reference", metavar="CSV", help="set-point schedule: columns time, theta_ref (rad)")
    g.add_argument("--out", default="results", help="output folder (default results/); a run replaces its "
                   "trajectory.csv, summary.json and plots only once it is complete, and puts a failed or "
                   "interrupted one into failed-run/ inside it")
    g.add_argument("--step-timeout", type=float, default=DEFAULT_STEP_TIMEOUT, metavar="SECONDS",
                   help=f"stop the run as hung when no new row came for SECONDS (default {DEFAULT_STEP_TIMEOUT:g}; "
                   "0 = wait for ever)")
    g = p.add_argument_group("trajectory.csv (docs/cosim.md; summary.json and the plots always use every step)")
    g.add_argument("--output", nargs="+", metavar="VAR",
                   help="write only these columns after time, e.g. plant.theta_arm controller.tau_in "
                   "(a bare name such as theta_arm is the output of that name)")
    g.add_argument("--output-interval", type=float, metavar="DT",
                   help="a row every DT s (a whole multiple of --step) and at --t-end; default every step")
    g.add_argument("--quiet", action="store_true", help="print only warnings and errors")
    add_design_arguments(p)
    p.set_defaults(func=cmd_run)


def cmd_run(args) -> int:
    """The main job: co-simulate, write results, print the paper comparison."""
    from control_design.sampling import step_warning
    from cosim.build.pythonfmus import bundled_design

    say = (lambda *a, **k: None) if args.quiet else print
    start, reference = check_request(args)
    system = assemble(args, say)
    schedule = schedule_for(system, args.reference, reference) if reference else None
    design = bundled_design(system.components["controller"]) if "controller" in system.components else None
    warnings = []
    certificate = None
    if design is not None:
        w = step_warning(design, args.step, args.ordering)
        if w:
            warnings.append(w)
            print(f"warning: {w}", file=sys.stderr)
        certificate, more = certificate_statement(design, args, system, start, schedule)
        if certificate["sampled"]["certified"] is not False:  # not certified: a warning below says so
            say(f"sampled-loop certificate: {certificate['sampled']['text']}")
        for w in more:
            warnings.append(w)
            print(f"warning: {w}", file=sys.stderr)
    layout = trajectory_layout(args, system, schedule)
    say(f"co-simulating {', '.join(f'{n} = {p.name}' for n, p in system.components.items())}: "
        f"{args.t_end:g} s at h = {args.step:g} s, {args.ordering}")
    return run_into(args, system, start, schedule, warnings, say, layout=layout, certificate=certificate)


def certificate_statement(design: dict, args, system, start: dict, schedule) -> tuple[dict, list[str]]:
    """What the design's certificates say about this run, and the warnings when they do not cover it.

    The run's initial errors are x(0) − x_ref for each set-point (--set controller.theta_ref, the
    --reference schedule) and each set-point change (:func:`cosim.analysis.certificate.setpoint_errors`).
    The sampled-loop certificate must name this step and ordering and hold every one of them in its
    ellipsoid; the continuous one must hold them in its ellipsoid and region (which condition fails is said).
    Warnings: a loop that is not certified (no sampled certificate, or one that does not cover the
    run; one line), and each initial error outside the continuous certificate.
    """
    from cosim.analysis.certificate import continuous_conditions, sampled_guarantee, setpoint_errors
    from plant_fmu.model import STATE_NAMES

    def value(comp: str, var: str, default: float = 0.0) -> float:
        return float(start.get(comp, {}).get(var, system.parameters.get(comp, {}).get(var, default)))

    x0 = [value("plant", f"{name}_0") for name in STATE_NAMES]
    refs = [value("controller", "theta_ref")]
    if schedule is not None and "controller.theta_ref" in schedule.targets:
        k = schedule.targets.index("controller.theta_ref")
        refs += [row[k] for row in schedule.values]
    errors = setpoint_errors(x0, refs)
    sampled = sampled_guarantee(design, args.step, args.ordering, errors)
    # the run warns when the loop it runs is not certified, with or without a sampled certificate
    warnings = [f"the sampled loop is {sampled['text']}"] if sampled["certified"] is False else []
    continuous = []
    for label, e in errors:
        failing = continuous_conditions(design, e)
        if failing:
            continuous.append({"initial_error": label, "failing": failing})
            warnings.append(f"the design's certificate does not hold for {label}: {'; '.join(failing)}")
    return {"sampled": sampled, "continuous_failures": continuous}, warnings


def trajectory_layout(args, system, schedule):
    """trajectory.csv's layout (:mod:`cosim.master.trajectory`) of this run, with --output and
    --output-interval checked against it before anything runs (CLIError: one line)."""
    from cosim.master import trajectory

    columns = trajectory.master_columns(system, schedule.targets if schedule is not None else ())
    layout = trajectory.layout(columns, system, args.ordering)
    try:
        if args.output:
            trajectory.select(layout, args.output)
        trajectory.with_interval(layout, args.output_interval, args.step)
    except trajectory.LayoutError as e:
        raise CLIError(str(e)) from None
    return layout


def run_into(args, system, start: dict, schedule, warnings: list[str], say, layout=None,
             certificate: dict | None = None) -> int:
    """Run ``system`` in a child process and replace the result in ``--out`` once it is complete.

    The run holds a lock on --out (a second run into it is refused, exit 2) and writes into a
    staging folder there; the previous result stays as it was until the new one is complete,
    and is kept when the run fails (exit 1) or is interrupted (SIGINT 130, SIGTERM 143, SIGHUP
    129): that run's partial trajectory and its error go to --out/failed-run/. ``layout``: the
    trajectory's (:func:`trajectory_layout`); None writes the master's rows as they are.
    ``certificate``: :func:`certificate_statement`'s, recorded in summary.json and the report.
    """
    from atomicio.files import LockBusy, locked
    from cosim.analysis import results as res
    from cosim.master.isolated import Interrupted, deferred_signals, run_streamed, stop_signals
    from cosim.master.loop import Result
    from cosim.master.rows import RowFile
    from cosim.master.system import SystemError_

    timeout = args.step_timeout  # checked by check_request
    out = Path(args.out)
    theta_ref = start.get("controller", {}).get("theta_ref", 0.0)
    progress = Progress(not args.quiet)
    result = Result([], [], args.ordering, args.step)

    def final(rows: RowFile):
        """The layout trajectory.csv is written with, from the rows of this run (--output and
        --output-interval were checked before the run)."""
        if layout is None:
            return None
        from cosim.master import trajectory

        return trajectory.final(layout, rows.blocks(), args.output, args.output_interval, args.step)

    def failed(stage: Path, rows: RowFile, why: str) -> str:
        """Keep the failed run beside the result; the sentence saying where everything is."""
        kept = _kept(out)
        try:
            folder, note = res.keep_failed_run(stage, out, result, rows, why, theta_ref=theta_ref,
                                               layout=final(rows))
        except OSError as e:
            return f"{kept}; nothing of this run could be kept ({e.strerror or e})"
        return f"{kept}; {note} in {folder}/" if folder else f"{kept}; {note}"

    try:
        with stop_signals(), locked(out, f"--out {out}/"), res.staging(out) as stage:
            rows_path = stage / "rows.bin"
            try:
                result = run_streamed(system, args.t_end, args.step, args.ordering, rows_path, start_values=start,
                                      schedule=schedule, step_timeout=timeout or None, report=progress)
            except SystemError_ as e:
                progress.end()
                raise CLIError(str(e)) from None
            except Interrupted as e:
                progress.end()
                rows = RowFile(rows_path)
                where = _where(rows)
                result.error = f"interrupted by {e.name} {where}"
                print(f"interrupted by {e.name} {where}: {failed(stage, rows, result.error)}", file=sys.stderr)
                return e.exit_code
            progress.end(1.0 if result.error is None else None)
            result.warnings += warnings
            rows = RowFile(rows_path)
            if result.error:
                print(f"error: the run stopped {_where(rows)}: {result.error}", file=sys.stderr)
                print(failed(stage, rows, result.error), file=sys.stderr)
                return 1
            committed = False
            try:
                names, summary = res.write_result(stage, result, rows, theta_ref=theta_ref,
                                                  title=f"{args.ordering}, h = {args.step:g} s",
                                                  layout=final(rows))
                if certificate is not None:
                    summary["certificate"] = certificate
                    res.write_summary(summary, stage / "summary.json")
                with deferred_signals():  # a signal now is taken once the result is in place
                    res.commit_result(stage, out, names)
                    committed = True
            except OSError as e:
                result.error = f"cannot write the results into {out}/: {e.strerror or e}"
                print(f"error: {result.error}", file=sys.stderr)
                print(failed(stage, rows, result.error), file=sys.stderr)
                return 1
            except Interrupted as e:
                if committed:
                    print(f"interrupted by {e.name} after the run was complete: its results are in {out}/",
                          file=sys.stderr)
                    return e.exit_code
                result.error = f"interrupted by {e.name} while the results were written"
                print(f"{result.error}: {failed(stage, rows, result.error)}", file=sys.stderr)
                return e.exit_code
    except LockBusy as e:
        raise CLIError(str(e)) from None
    except Interrupted as e:  # a second signal, while a failed run was being kept
        print(f"interrupted by {e.name}: {_kept(out)}", file=sys.stderr)
        return e.exit_code
    except OSError as e:  # --out itself: not a folder, not writable
        raise CLIError(f"cannot write into {out}/: {e.strerror or e}") from None
    _report(say, out, len(rows), names, summary)
    if certificate is not None:
        say(f"sampled-loop certificate: {certificate['sampled']['text']}")
    return 0


def _kept(out: Path) -> str:
    """What became of the result in ``out`` when a run did not replace it."""
    from cosim.analysis.results import RESULT_FILES

    if any((out / name).exists() for name in RESULT_FILES):
        return f"the previous results in {out}/ are kept"
    return f"nothing in {out}/ was replaced"


def _where(rows) -> str:
    last = rows.last()
    return f"at t = {last[0]:g} s" if last is not None else "before the first step"


def _report(say, out: Path, n_rows: int, names: list[str], summary: dict) -> None:
    from cosim.analysis.metrics import paper_comparison

    plots = [n for n in names if n.endswith(".png")]
    say(f"wrote {out}/trajectory.csv ({n_rows} rows), summary.json" + (f" and {', '.join(plots)}" if plots else ""))
    if "settling_time_s" in summary:
        say("\n" + "\n".join(paper_comparison(summary)))
        say(f"{'wall time [s]':28s}{'':>12s}{summary['wall_time_s']:12.3g}"
            f"   (loading and stepping the FMUs, {summary['real_time_factor']:.1f} x real time)")
        say(f"{'  of which the steps [s]':28s}{'':>12s}{summary['loop_time_s']:12.3g}"
            f"   ({summary['loop_real_time_factor']:.1f} x real time, the rows streamed to disk as they go)")


def check_request(args):
    """Everything about the request that can be checked before a design or a build:
    ``(start values, reference table or None)``; CLIError with one line otherwise."""
    validate.steps(args.step, args.t_end)
    validate.number_in("--step-timeout", args.step_timeout, 0.0, 1e6, "s (0 = wait for ever)")
    if args.output_interval is not None:
        validate.number_in("--output-interval", args.output_interval, args.step, args.t_end, "s")
        from cosim.master.trajectory import LayoutError, interval_steps

        try:
            interval_steps(args.output_interval, args.step)
        except LayoutError as e:
            raise CLIError(str(e)) from None
    validate.writable_folder("--out", args.out)
    if args.no_build:
        validate.readable_folder("--fmus", args.fmus)
    elif not (args.plant and args.controller) and not args.system:
        validate.writable_folder("--fmus", args.fmus)
    start = parse_sets(args.set)  # applied after the system's parameter bindings (the paper's scenario by default)
    reference = read_reference(args.reference) if args.reference else None
    # the design options are checked where a design is made, which is before anything is built
    return start, reference


def parse_sets(items: list[str]) -> dict[str, dict[str, float]]:
    """``comp.var=value`` strings → {comp: {var: value}}; values are numbers or true/false."""
    out: dict[str, dict[str, float]] = {}
    for item in items or []:
        target, sep, text = item.partition("=")
        comp, dot, var = target.partition(".")
        if not (sep and dot and comp and var):
            raise CLIError(f"--set needs COMPONENT.VARIABLE=VALUE, got {item!r}")
        low = text.strip().lower()
        if low in ("true", "false"):
            value: float = 1.0 if low == "true" else 0.0
        else:
            try:
                value = float(text)
            except ValueError:
                raise CLIError(f"--set {target}: {text!r} is not a number") from None
            if not math.isfinite(value):
                raise CLIError(f"--set {target}: {text!r} is not a finite number")
        out.setdefault(comp, {})[var] = value
    return out


def read_reference(path: str) -> tuple[list[str], list[float], list[tuple[float, ...]]]:
    """A CSV of set-points, read and checked before anything is built: ``(columns, times, rows)``.

    A ``time`` column (s) first, then one column per input (``theta_ref`` or
    ``controller.theta_ref``); each row holds from its time until the next. UTF-8 (a byte-order
    mark is allowed), ``#`` comment lines skipped.
    """
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except OSError as e:
        raise CLIError(f"cannot read reference file {path}: {e.strerror or e}") from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise CLIError(f"reference file {path} is not a UTF-8 CSV file: {e}") from None
    if len(rows) < 2 or rows[0][0].strip() != "time":
        raise CLIError(f"reference file {path}: first column must be 'time' with at least one data row")
    columns = [c.strip() for c in rows[0][1:]]
    if not columns or len(set(columns)) != len(columns) or not all(columns):
        raise CLIError(f"reference file {path}: need one or more distinct input columns after 'time'")
    times: list[float] = []
    values: list[tuple[float, ...]] = []
    for k, r in enumerate(rows[1:], start=2):
        try:
            nums = [float(v) for v in r]
        except ValueError:
            raise CLIError(f"reference file {path}, line {k}: not a number in {r}") from None
        if len(nums) != len(columns) + 1 or not all(math.isfinite(v) for v in nums):
            raise CLIError(f"reference file {path}, line {k}: need {len(columns) + 1} finite numbers")
        if not times and nums[0] != 0.0:
            raise CLIError(f"reference file {path}, line {k}: the first row must be at time 0")
        if times and nums[0] <= times[-1]:
            raise CLIError(f"reference file {path}, line {k}: times must increase")
        times.append(nums[0])
        values.append(tuple(nums[1:]))
    return columns, times, values


def schedule_for(system, path: str, reference) -> object:
    """The :class:`~cosim.master.loop.Schedule` of a :func:`read_reference` table for ``system``:
    each column names an input that no connection feeds (``COMPONENT.`` may be left out when one
    component has it)."""
    from fmpy import read_model_description

    from cosim.master.loop import Schedule

    columns, times, values = reference
    fed = {(c.end_element, c.end_connector) for c in system.connections}
    inputs = {name: {v.name for v in read_model_description(str(p)).modelVariables if v.causality == "input"}
              for name, p in system.components.items()}
    targets = []
    for col in columns:
        if "." in col:
            comp, var = col.split(".", 1)
            owners = [comp] if var in inputs.get(comp, ()) else []
        else:
            var = col
            owners = [n for n, names in inputs.items() if col in names]
        if len(owners) != 1:
            raise CLIError(f"reference file {path}: column {col!r} is not an input of exactly one component "
                           f"(it is one of {len(owners)}); write it as COMPONENT.INPUT")
        if (owners[0], var) in fed:
            raise CLIError(f"reference file {path}: column {col!r} is an input fed by a connection")
        targets.append(f"{owners[0]}.{var}")
    return Schedule(tuple(times), tuple(targets), tuple(values))


def has_variable(path: Path | None, name: str) -> bool:
    """True when the FMU at ``path`` is readable and declares variable ``name``."""
    from fmpy import read_model_description

    try:
        return path is not None and any(v.name == name for v in read_model_description(str(path)).modelVariables)
    except Exception:  # noqa: BLE001 - unreadable FMUs are reported by the system check
        return False


def assemble(args, say=print):
    """The :class:`System` to run: --system, or the default pair (built if needed), with replacements.

    Refused here (CLIError, before any FMU is extracted, loaded or read for its design) when an FMU
    breaks a rule of :func:`cosim.master.system.check_system` (:mod:`cosim.master.archive`'s among
    them), or when a pair connected by name lacks a connection of the plant-controller loop.
    """
    from cosim.master.system import (
        System,
        SystemError_,
        check_system,
        connect_by_name,
        loop_problem,
        read_system,
        write_ssd,
        write_ssp,
    )

    def refuse(problems: list[str]) -> None:
        """One ``error:`` line for one problem; a heading and one indented line each for several."""
        if len(problems) == 1:
            raise CLIError(f"cannot run this system: {problems[0]}")
        if problems:
            raise CLIError("cannot run this system:\n  " + "\n  ".join(problems))

    fmus = Path(args.fmus)
    if args.system:
        try:
            system = read_system(args.system)
        except SystemError_ as e:
            raise CLIError(str(e)) from None
    else:
        plant = Path(args.plant) if args.plant else fmus / "ArmPlant.fmu"
        controller = Path(args.controller) if args.controller else fmus / "TSPDCController.fmu"
        if not args.no_build and (not args.plant or not args.controller):
            _build_defaults(args, fmus, need_plant=not args.plant, need_controller=not args.controller, say=say)
        components = {"controller": controller, "plant": plant}
        refuse(check_system(System(components, ())))  # the FMUs themselves, before their variables are read
        # the paper's scenario, as a parameter binding so that the SSD written below reproduces it
        start = PAPER_START if has_variable(plant, "theta_arm_0") else {}
        system = System(components, connect_by_name(components), {c: dict(v) for c, v in start.items()})
        refuse(check_system(system))
        open_loop = loop_problem(system)  # connected by name: other names would leave the loop open
        if open_loop:
            given = [f"--{role} {p}" for role, p in (("plant", args.plant), ("controller", args.controller)) if p]
            raise CLIError(f"{' with '.join(given) or f'the FMUs in {fmus}'}: {open_loop}")
        if not args.plant and not args.controller and not args.no_build:  # --no-build writes nothing in --fmus
            # the .ssd next to the FMUs it names, and the same system as a self-contained .ssp
            # (SSD + resources/) that fmpy.ssp, libcosim and --system read (docs/cosim.md)
            ssd = write_ssd(system, fmus / "SystemStructure.ssd", stop_time=args.t_end)
            ssp = write_ssp(system, fmus / "SystemStructure.ssp", stop_time=args.t_end)
            say(f"wrote {ssd} and {ssp}")
        return system
    replaced = dict(system.components)
    for role, path in (("plant", args.plant), ("controller", args.controller)):
        if path:
            if role not in replaced:
                raise CLIError(f"--{role}: the system has no component named {role!r} "
                               f"(it has {', '.join(replaced)})")
            replaced[role] = Path(path)
    system = System(replaced, system.connections, system.parameters, system.name)
    refuse(check_system(system))  # an SSD keeps its own connections, judged as they are
    return system


def _build_defaults(args, fmus: Path, need_plant: bool, need_controller: bool, say) -> None:
    from control_design.design import design_to_dict
    from cosim.build.pythonfmus import build_controller, build_plant

    design = design_from_args(args, say) if need_controller else None
    with fmu_folder_lock(fmus):
        if design is not None:
            say(f"wrote {build_controller(design_to_dict(design), fmus)}")
        if need_plant:
            say(f"wrote {build_plant(fmus)}")


class Progress:
    """A one-line progress bar on stderr for runs that take more than a moment (drawn by the
    parent process from the rows the child has written)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.shown = False

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        n = int(30 * fraction)
        sys.stderr.write(f"\r  co-simulating [{'#' * n}{'.' * (30 - n)}] {100 * fraction:5.1f} %")
        sys.stderr.flush()
        self.shown = True

    def end(self, fraction: float | None = None) -> None:
        """Finish the bar's line, if one was drawn (at ``fraction``, when given)."""
        if self.shown:
            if fraction is not None:
                self(fraction)
            sys.stderr.write("\n")
            sys.stderr.flush()
            self.shown = False
