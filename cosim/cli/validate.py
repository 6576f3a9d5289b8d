"""Every option checked before any work: ranges that exclude overflow and degenerate requests,
folders that can be written, and the design options before the LMIs are posed.

Each check raises :class:`~cosim.cli.errors.CLIError` with one line naming the option, the
range and the value; the commands call these first, so that a bad request costs nothing and
touches no file. Standard library only.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

from control_design import scenario
from cosim.cli.errors import CLIError

#: Communication step (s): below this the run cannot finish in any useful time, above it the
#: sampled loop is meaningless for this plant.
STEP_RANGE = (1e-7, 1.0)
#: Simulated time (s) and the most macro steps a run may take.
T_END_MAX = 1e5
MAX_STEPS = 10**8
#: Simulated time of the in-process reference (s): solve_ivp keeps every point.
SIMULATE_T_END_MAX = 1e3
#: The shortest reference simulation (s): a shorter one (1e-300 s) says nothing and its solver
#: steps underflow.
SIMULATE_T_END_MIN = 1e-3
#: Design options: decay rate (1/s), input bound (N·m), region bounds (rad, rad/s), pole radius (1/s),
#: initial-state entries (rad, rad/s).
ALPHA_MAX = 1e3
MU_RANGE = (1e-6, 1e6)
DELTA_MAX_MAX = 100.0
OMEGA_MAX_MAX = 1e4
POLE_RADIUS_MAX = 1e7
X0_MAX = 1e3


def positive_int(text: str) -> int:
    """An argparse type: an integer ≥ 1 (``--jobs``, ``--workers``; anything else is a usage error)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"need an integer of at least 1, got {text!r}")
    return value


def load_params(path: str | None):
    """Plant parameters from a JSON file of name: value (SI units) over the defaults."""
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


def parse_x0(text: str | None) -> tuple[float, ...]:
    """``--x0`` as 6 numbers (rad, rad/s); the paper's x(0) when not given."""
    if text is None:
        from control_design.scenario import PAPER_X0

        return PAPER_X0
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CLIError(f"--x0 must be 6 comma-separated numbers (rad, rad/s), got {text!r}") from None
    if len(values) != 6:
        raise CLIError(f"--x0 must have 6 entries, got {len(values)}")
    return values


def number_in(option: str, value: float, lo: float, hi: float, unit: str = "", *, open_lo: bool = False) -> float:
    """``value`` if it is finite and in [lo, hi] (or (lo, hi] with ``open_lo``), else CLIError."""
    ok = math.isfinite(value) and (value > lo if open_lo else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if open_lo else "["
        raise CLIError(f"{option} must be in {bracket}{lo:g}, {hi:g}]{' ' + unit if unit else ''}, got {value!r}")
    return value


def steps(step: float, t_end: float, say=None) -> int:
    """The number of macro steps of a run; checks --step and --t-end (and warns on a fraction)."""
    number_in("--step", step, *STEP_RANGE, "s")
    number_in("--t-end", t_end, step, T_END_MAX, "s (at least one step)")
    n = round(t_end / step)
    if n > MAX_STEPS:
        raise CLIError(f"--t-end / --step = {t_end / step:.3g} steps; at most {MAX_STEPS:g} are allowed")
    if abs(n * step - t_end) > 1e-9 * t_end:
        print(f"warning: --t-end {t_end:g} s is not a whole number of steps of {step:g} s: "
              f"the run ends at {n * step:.12g} s", file=sys.stderr)
    return n


def writable_folder(option: str, path: str | Path) -> Path:
    """A folder that exists and can be written, or can be created; CLIError otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CLIError(f"{option} {path}: exists and is not a folder")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise CLIError(f"{option} {path}: cannot write there ({probe} is not a writable folder)")
    return path


def writable_file(option: str, path: str | Path) -> Path:
    """A file path whose folder can be written (the file may exist, but not as a folder)."""
    path = Path(path)
    if path.is_dir():
        raise CLIError(f"{option} {path}: is a folder, need a file name")
    writable_folder(option, path.parent if str(path.parent) else ".")
    return path


def readable_folder(option: str, path: str | Path) -> Path:
    """A folder that exists and can be read; CLIError otherwise."""
    path = Path(path)
    if not path.is_dir() or not os.access(path, os.R_OK | os.X_OK):
        raise CLIError(f"{option} {path}: not a readable folder")
    return path


def objective_defaults(args) -> None:
    """Fill --mu, --delta-max and --omega-max left unset with the defaults of --objective:
    the decay design's, or the guaranteed-cost preset's (control_design.scenario)."""
    cost = getattr(args, "objective", "decay") == "cost"
    for name, decay, cost_value in (("mu", scenario.DEFAULT_MU, scenario.COST_MU),
                                    ("delta_max", scenario.DEFAULT_DELTA_MAX, scenario.COST_DELTA_MAX),
                                    ("omega_max", scenario.DEFAULT_OMEGA_MAX, scenario.COST_OMEGA_MAX)):
        if getattr(args, name, None) is None:
            setattr(args, name, cost_value if cost else decay)


def design_options(args, params=None) -> None:
    """The design options of :func:`cosim.cli.design_args.add_design_arguments`, before any design;
    ``params`` are the plant parameters of ``--params`` if already read (else read here).
    Fills the unset --mu / --delta-max / --omega-max first (:func:`objective_defaults`)."""
    objective_defaults(args)
    number_in("--alpha", args.alpha, 0.0, ALPHA_MAX, "1/s")
    if args.mu != 0:
        number_in("--mu", args.mu, *MU_RANGE, "N.m (0 = no bound)")
    number_in("--delta-max", args.delta_max, 0.0, DELTA_MAX_MAX, "rad", open_lo=True)
    number_in("--omega-max", args.omega_max, 0.0, OMEGA_MAX_MAX, "rad/s", open_lo=True)
    if args.pole_radius is not None:
        number_in("--pole-radius", args.pole_radius, 0.0, POLE_RADIUS_MAX, "1/s", open_lo=True)
    if args.x0 is not None:
        for v in parse_x0(args.x0):
            number_in("--x0 entries", v, -X0_MAX, X0_MAX, "rad, rad/s")
    if getattr(args, "params", None) is not None:
        from control_design.tsmodel import design_range_problem

        problem = design_range_problem(params if params is not None else load_params(args.params))
        if problem:
            raise CLIError(f"--params {args.params}: {problem}")
