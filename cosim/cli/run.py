"""``python -m cosim run``: the main job, from command-line options to result files.

Builds the default FMUs when needed, assembles the system (SSD or by-name pair),
applies --set values and a --reference schedule, runs the master, and writes
trajectory.csv, summary.json and the plots.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import zipfile
from pathlib import Path

from cosim.master.loop import Schedule
from cosim.master.system import System, SystemError_, connect_by_name, read_system, write_ssd

PAPER_START = {"plant": {"theta_arm_0": math.radians(2.0)}}


class RunError(Exception):
    """A problem with the request, reported as one line (or a list) before any step."""


def parse_sets(items: list[str]) -> dict[str, dict[str, float]]:
    """``comp.var=value`` strings → {comp: {var: value}}; values are numbers or true/false."""
    out: dict[str, dict[str, float]] = {}
    for item in items or []:
        target, sep, text = item.partition("=")
        comp, dot, var = target.partition(".")
        if not (sep and dot and comp and var):
            raise RunError(f"--set needs COMPONENT.VARIABLE=VALUE, got {item!r}")
        low = text.strip().lower()
        if low in ("true", "false"):
            value: float = 1.0 if low == "true" else 0.0
        else:
            try:
                value = float(text)
            except ValueError:
                raise RunError(f"--set {target}: {text!r} is not a number") from None
        out.setdefault(comp, {})[var] = value
    return out


def read_schedule(path: str, system: System) -> Schedule:
    """A CSV of set-points: a ``time`` column (s) and one column per input (``theta_ref`` or
    ``controller.theta_ref``); each row holds from its time until the next."""
    from fmpy import read_model_description

    try:
        with open(path, newline="") as f:
            rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    except OSError as e:
        raise RunError(f"cannot read reference file {path}: {e.strerror or e}") from None
    if len(rows) < 2 or rows[0][0].strip() != "time":
        raise RunError(f"reference file {path}: first column must be 'time' with at least one data row")
    inputs = {name: {v.name for v in read_model_description(str(p)).modelVariables if v.causality == "input"}
              for name, p in system.components.items()}
    targets = []
    for col in (c.strip() for c in rows[0][1:]):
        if "." in col:
            targets.append(col)
            continue
        owners = [n for n, names in inputs.items() if col in names]
        if len(owners) != 1:
            raise RunError(f"reference file {path}: column {col!r} is an input of {len(owners)} components; "
                           f"write it as COMPONENT.{col}")
        targets.append(f"{owners[0]}.{col}")
    times, values = [], []
    for k, r in enumerate(rows[1:], start=2):
        try:
            nums = [float(v) for v in r]
        except ValueError:
            raise RunError(f"reference file {path}, line {k}: not a number in {r}") from None
        if len(nums) != len(targets) + 1 or not all(math.isfinite(v) for v in nums):
            raise RunError(f"reference file {path}, line {k}: need {len(targets) + 1} finite numbers")
        if not times and nums[0] > 0.0:
            raise RunError(f"reference file {path}, line {k}: the first row must be at time 0")
        if times and nums[0] <= times[-1]:
            raise RunError(f"reference file {path}, line {k}: times must increase")
        times.append(nums[0])
        values.append(tuple(nums[1:]))
    return Schedule(tuple(times), tuple(targets), tuple(values))


def has_variable(path: Path | None, name: str) -> bool:
    """True when the FMU at ``path`` is readable and declares variable ``name``."""
    from fmpy import read_model_description

    try:
        return path is not None and any(v.name == name for v in read_model_description(str(path)).modelVariables)
    except Exception:  # noqa: BLE001 - unreadable FMUs are reported by the system check
        return False


def controller_design(path: Path) -> dict | None:
    """The design bundled in one of our controller FMUs, or None for another FMU."""
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read("resources/tspdc_design.json"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError):
        return None


def assemble(args, say=print) -> System:
    """The system to run: --system, or the default pair (built if needed), with replacements."""
    fmus = Path(args.fmus)
    if args.system:
        try:
            system = read_system(args.system)
        except SystemError_ as e:
            raise RunError(str(e)) from None
    else:
        plant = Path(args.plant) if args.plant else fmus / "ArmPlant.fmu"
        controller = Path(args.controller) if args.controller else fmus / "TSPDCController.fmu"
        if not args.no_build and (not args.plant or not args.controller):
            _build_defaults(args, fmus, need_plant=not args.plant, need_controller=not args.controller, say=say)
        components = {"controller": controller, "plant": plant}
        # the paper's scenario, as a parameter binding so that the SSD written below reproduces it
        scenario = PAPER_START if has_variable(plant, "theta_arm_0") else {}
        system = System(components, connect_by_name(components), {c: dict(v) for c, v in scenario.items()})
        if not args.plant and not args.controller:
            ssd = write_ssd(system, fmus / "SystemStructure.ssd")
            say(f"wrote {ssd}")
        return system
    replaced = dict(system.components)
    for role, path in (("plant", args.plant), ("controller", args.controller)):
        if path:
            if role not in replaced:
                raise RunError(f"--{role}: the system has no component named {role!r} "
                               f"(it has {', '.join(replaced)})")
            replaced[role] = Path(path)
    return System(replaced, system.connections, system.parameters, system.name)


def _build_defaults(args, fmus: Path, need_plant: bool, need_controller: bool, say) -> None:
    from control_design.synthesis import design_to_dict, load_design
    from cosim.build.pythonfmus import build_controller, build_plant
    from cosim.cli.main import make_design

    if need_controller:
        if args.design:
            design = load_design(args.design)
        else:
            design, wall = make_design(args, progress=say)
            say(f"designed {design.ts.structure} ({design.options.describe()}): verified, "
                f"{design.verification.n_lmis} LMIs, solver {design.solver}, {wall:.2f} s")
        say(f"wrote {build_controller(design_to_dict(design), fmus)}")
    if need_plant:
        say(f"wrote {build_plant(fmus)}")


class Progress:
    """A one-line progress bar on stderr for runs that take more than a moment."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.shown = False

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        if fraction >= 1.0 and not self.shown:
            return
        n = int(30 * fraction)
        sys.stderr.write(f"\r  co-simulating [{'#' * n}{'.' * (30 - n)}] {100 * fraction:5.1f} %")
        if fraction >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
        self.shown = True
