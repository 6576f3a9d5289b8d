"""A campaign spec (TOML): what varies from case to case, read, checked and expanded into cases.

Every problem is a :class:`CampaignError` of one line naming the file, the line and the key
(tomllib gives no line numbers: :func:`line_of` finds the key's line in the text). The cases are
a pure function of the spec: the cartesian product of every grid and list variation, times
``cases`` seeded uniform draws of the random ones; each has an id, the hash of its inputs, that
does not depend on its position (see docs/cosim.md, "Campaigns", for the keys).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from control_design.scenario import PAPER_STEP, PAPER_T_END, PAPER_THETA_ARM_0
from plant_fmu.model import STATE_NAMES, ArmParams, check_parameters

ORDERINGS = ("gauss-seidel", "jacobi")  # cosim.master.ORDERINGS, without importing fmpy with the spec
SAMPLES = ("uniform", "grid")
FMU_KINDS = ("native", "python")
#: Plant start values a spec may vary: theta_motor_0 … omega_arm_0 (rad, rad/s).
INITIAL_NAMES = tuple(f"{s}_0" for s in STATE_NAMES)
#: The design keys besides DesignOptions' fields (the T–S model and the solver).
DESIGN_MODEL_KEYS = ("structure", "delta_max", "omega_max", "solver")
#: The spec's tables and their keys (the tables of [controller], [optimize] are checked where they are read).
TOP_KEYS = {"sweep", "parameters", "initial", "setpoints", "controller", "criteria", "optimize", "executor"}
SWEEP_KEYS = {"cases", "seed", "t_end", "step", "ordering", "fmus"}
VARIATION_KEYS = {"percent", "range", "values", "sample", "points"}


class CampaignError(Exception):
    """An expected failure of a campaign (bad spec, refused folder, unreachable scheduler): one line."""


def line_of(text: str, path: tuple[str, ...]) -> int | None:
    """The 1-based line of the TOML key ``path`` (table names, then the key) in ``text``, or None.

    Looks for the deepest ``[table]`` header that is a prefix of ``path``, then for the next key
    assigned in that table's section (``key = …``), then for the key after it on that line (an
    inline table ``{ percent = 20 }``).
    """
    lines = text.splitlines()

    def norm(name: str) -> str:
        return ".".join(p.strip().strip('"').strip("'") for p in name.split("."))

    headers = []  # (line index, table path)
    for i, line in enumerate(lines):
        m = re.match(r"\s*\[\[?([^\]]+)\]\]?", line)
        if m:
            headers.append((i, tuple(norm(m.group(1)).split("."))))
    for depth in range(len(path), -1, -1):
        table = tuple(path[:depth])
        starts = [i for i, t in headers if t == table] if depth else [-1]
        for start in starts:
            if depth == len(path):
                return start + 1
            end = next((i for i, _ in headers if i > start), len(lines))
            key = re.escape(path[depth])
            for i in range(start + 1, end):
                if re.match(rf"\s*[\"']?{key}[\"']?\s*[=.]", lines[i]):
                    return i + 1  # a deeper key (an inline table's) is on this line too
    return None


@dataclass(frozen=True)
class Variation:
    """How one input varies: ``kind`` "uniform" (between lo and hi), "grid" or "values" (the listed values)."""

    name: str
    kind: str
    values: tuple[float, ...] = ()
    lo: float = 0.0
    hi: float = 0.0


@dataclass(frozen=True)
class Case:
    """One co-simulation: plant parameters, start values, set-point rows, step and ordering.

    ``params`` has every plant parameter (SI units), ``initial`` the plant start values (rad,
    rad/s), ``setpoints`` the rows (time s, theta_ref rad) of the set-point schedule (one row:
    a constant set-point).
    """

    id: str
    index: int
    params: dict[str, float]
    initial: dict[str, float]
    setpoints: tuple[tuple[float, float], ...]
    step: float
    ordering: str
    t_end: float

    def inputs(self) -> dict:
        """The case's inputs as JSON-able data (what its id is the hash of)."""
        return {"params": self.params, "initial": self.initial, "setpoints": [list(r) for r in self.setpoints],
                "step": self.step, "ordering": self.ordering, "t_end": self.t_end}

    @property
    def theta_ref(self) -> float:
        """The final set-point (rad)."""
        return self.setpoints[-1][1]


def case_id(inputs: dict) -> str:
    """16 hex digits of the SHA-256 of the canonical JSON of ``inputs``."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Spec:
    """A checked campaign spec. ``digest`` is the hash of what determines the cases and their results
    (everything but [executor]); ``design`` holds the design options (generic: any DesignOptions field)."""

    path: Path
    text: str
    data: dict
    digest: str
    t_end: float
    steps: tuple[float, ...]
    orderings: tuple[str, ...]
    seed: int
    draws: int
    parameters: tuple[Variation, ...]
    initial: tuple[Variation, ...]
    schedules: tuple[tuple[tuple[float, float], ...], ...]
    theta_ref: Variation | None
    fmus: str
    design_file: Path | None
    design: dict = field(default_factory=dict)
    redesign: bool = False
    settling_max_s: float = 1.5
    peak_torque_max_Nm: float = math.inf
    executor: dict = field(default_factory=dict)

    def error(self, path: tuple[str, ...], message: str) -> CampaignError:
        """A CampaignError naming the file, the line of ``path`` and the key."""
        return _error(self.path, self.text, path, message)


def _error(file: Path, text: str, path: tuple[str, ...], message: str) -> CampaignError:
    line = line_of(text, path)
    where = f"{file}, line {line}" if line else f"{file}"
    return CampaignError(f"{where}: {'.'.join(path)}: {message}")


def canonical_digest(data: dict, fmus: str) -> str:
    """The hash of a spec's content that decides its results: all but [executor], and the FMU kind."""
    kept = {k: v for k, v in data.items() if k != "executor"}
    kept.setdefault("sweep", {})
    kept = {**kept, "sweep": {**kept["sweep"], "fmus": fmus}}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode()).hexdigest()


def read_spec(path: str | Path, fmus: str | None = None) -> Spec:
    """Read and check the spec file; ``fmus`` ("native"/"python") overrides its [sweep] fmus.

    Raises
    ------
    CampaignError
        One line: an unreadable file, TOML syntax, an unknown key or parameter, a variation that is
        empty or makes a parameter non-physical, a bad number.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise CampaignError(f"cannot read the spec {path}: {getattr(e, 'strerror', None) or e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"{path}: not valid TOML: {e}") from None
    return parse_spec(data, text, path, fmus)


def parse_spec(data: dict, text: str, path: Path, fmus: str | None = None) -> Spec:
    """The :class:`Spec` of parsed TOML ``data`` (``text`` locates the keys for the errors)."""

    def err(keys: tuple[str, ...], message: str) -> CampaignError:
        return _error(path, text, keys, message)

    for key in data:
        if key not in TOP_KEYS:
            raise err((key,), f"unknown table; use {', '.join(sorted(TOP_KEYS))}")
    sweep = _table(data, ("sweep",), err)
    _known(sweep, ("sweep",), SWEEP_KEYS, err)
    t_end = _number(sweep.get("t_end", PAPER_T_END), ("sweep", "t_end"), err, lo=0.0, open_lo=True, hi=1e5)
    steps = tuple(_number(v, ("sweep", "step"), err, lo=1e-7, hi=1.0)
                  for v in _listed(sweep.get("step", PAPER_STEP), ("sweep", "step"), err))
    for h in steps:
        if h > t_end:
            raise err(("sweep", "step"), f"step {h:g} s is longer than t_end = {t_end:g} s")
    orderings = tuple(_listed(sweep.get("ordering", ORDERINGS[0]), ("sweep", "ordering"), err))
    for o in orderings:
        if o not in ORDERINGS:
            raise err(("sweep", "ordering"), f"unknown ordering {o!r}; use {', '.join(ORDERINGS)}")
    seed = sweep.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise err(("sweep", "seed"), f"need an integer >= 0, got {seed!r}")
    draws = sweep.get("cases", 1)
    if not isinstance(draws, int) or isinstance(draws, bool) or not 1 <= draws <= 10**7:
        raise err(("sweep", "cases"), f"need an integer in [1, 1e7], got {draws!r}")
    kind = fmus or sweep.get("fmus", FMU_KINDS[0])
    if kind not in FMU_KINDS:
        raise err(("sweep", "fmus"), f"unknown FMU kind {kind!r}; use {', '.join(FMU_KINDS)}")

    nominal = dataclasses.asdict(ArmParams())
    params_table = _table(data, ("parameters",), err)
    parameters = []
    every = params_table.get("all")
    for name in params_table:
        if name != "all" and name not in nominal:
            raise err(("parameters", name), f"unknown plant parameter; known: all, {', '.join(nominal)}")
    for name, value in nominal.items():
        raw = params_table.get(name, every)
        if raw is None:
            continue
        keys = ("parameters", name if name in params_table else "all")
        v = _variation(name, raw, keys, err, nominal=value)
        for x in (v.values if v.kind != "uniform" else (v.lo, v.hi)):
            problem = check_parameters({name: x})
            if problem:
                raise err(keys, f"makes {name} non-physical: {problem}")
        parameters.append(v)

    initial_table = _table(data, ("initial",), err)
    initial = []
    for name, raw in initial_table.items():
        if name not in INITIAL_NAMES:
            raise err(("initial", name), f"unknown initial state; known: {', '.join(INITIAL_NAMES)}")
        initial.append(_variation(name, raw, ("initial", name), err, nominal=None))

    sp = _table(data, ("setpoints",), err)
    _known(sp, ("setpoints",), {"theta_ref", "schedules"}, err)
    if "theta_ref" in sp and "schedules" in sp:
        raise err(("setpoints", "schedules"), "give theta_ref or schedules, not both")
    theta_ref = _variation("theta_ref", sp["theta_ref"], ("setpoints", "theta_ref"), err, nominal=None) \
        if "theta_ref" in sp else None
    schedules = tuple(_schedule(s, ("setpoints", "schedules"), err, t_end)
                      for s in _listed(sp.get("schedules", []), ("setpoints", "schedules"), err, allow_empty=True)) \
        if "schedules" in sp else ()
    if "schedules" in sp and not schedules:
        raise err(("setpoints", "schedules"), "empty variation: no schedule listed")

    ctrl = _table(data, ("controller",), err)
    _known(ctrl, ("controller",), {"design", "redesign"}, err)
    design_file, design = None, {}
    if isinstance(ctrl.get("design"), str):
        design_file = (path.parent / ctrl["design"]).resolve()
        if not design_file.is_file():
            raise err(("controller", "design"), f"no design file {design_file}")
    elif "design" in ctrl:
        design = _design_options(_table(ctrl, ("design",), lambda k, m: err(("controller",) + k, m)),
                                 ("controller", "design"), err)
    redesign = ctrl.get("redesign", False)
    if not isinstance(redesign, bool):
        raise err(("controller", "redesign"), f"need true or false, got {redesign!r}")
    if redesign and design_file is not None:
        raise err(("controller", "redesign"), "a design file is fixed: give design options to redesign per case")

    crit = _table(data, ("criteria",), err)
    _known(crit, ("criteria",), {"settling_max_s", "peak_torque_max_Nm"}, err)
    settling_max = _number(crit.get("settling_max_s", 1.5), ("criteria", "settling_max_s"), err, lo=0.0, hi=1e5)
    peak_max = _number(crit.get("peak_torque_max_Nm", math.inf), ("criteria", "peak_torque_max_Nm"), err,
                       lo=0.0, hi=math.inf)
    executor = _table(data, ("executor",), err)
    _known(executor, ("executor",), {"scheduler", "workers", "insecure", "timeout_s"}, err)
    return Spec(path=path, text=text, data=data, digest=canonical_digest(data, kind), t_end=t_end, steps=steps,
                orderings=orderings, seed=seed, draws=draws, parameters=tuple(parameters), initial=tuple(initial),
                schedules=schedules, theta_ref=theta_ref, fmus=kind, design_file=design_file, design=design,
                redesign=redesign, settling_max_s=settling_max, peak_torque_max_Nm=peak_max, executor=executor)


def _table(data: dict, keys: tuple[str, ...], err) -> dict:
    value = data.get(keys[-1], {})
    if not isinstance(value, dict):
        raise err(keys, f"must be a table, got {value!r}")
    return value


def _known(table: dict, keys: tuple[str, ...], allowed, err) -> None:
    for k in table:
        if k not in allowed:
            raise err(keys + (k,), f"unknown key; use {', '.join(sorted(allowed))}")


def _number(value, keys, err, lo: float, hi: float, open_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) or value == hi):
        raise err(keys, f"need a number, got {value!r}")
    if (value <= lo if open_lo else value < lo) or value > hi:
        raise err(keys, f"must be in {'(' if open_lo else '['}{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _listed(value, keys, err, allow_empty: bool = False) -> list:
    out = value if isinstance(value, list) else [value]
    if not out and not allow_empty:
        raise err(keys, "empty variation: the list has no value")
    return out


def _variation(name: str, raw, keys, err, nominal: float | None) -> Variation:
    """A variation: a bare number or list, or a table with one of percent (of the nominal), range, values."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        raw = {"values": [raw]}
    elif isinstance(raw, list):
        raw = {"values": raw}
    if not isinstance(raw, dict):
        raise err(keys, f"need a number, a list or a table {{ percent | range | values }}, got {raw!r}")
    _known(raw, keys, VARIATION_KEYS, err)
    given = [k for k in ("percent", "range", "values") if k in raw]
    if len(given) != 1:
        raise err(keys, "give exactly one of percent, range, values")
    if "values" in raw:
        values = raw["values"] if isinstance(raw["values"], list) else [raw["values"]]
        if not values:
            raise err(keys + ("values",), "empty variation: no value listed")
        return Variation(name, "values", tuple(_number(v, keys + ("values",), err, -1e6, 1e6) for v in values))
    if "percent" in raw:
        if nominal is None:
            raise err(keys + ("percent",), "percent needs a nominal value (plant parameters only); use range")
        pct = _number(raw["percent"], keys + ("percent",), err, lo=0.0, hi=1e4)
        lo, hi = nominal * (1 - pct / 100), nominal * (1 + pct / 100)
    else:
        r = raw["range"]
        if not (isinstance(r, list) and len(r) == 2):
            raise err(keys + ("range",), f"need [low, high], got {r!r}")
        lo, hi = (_number(v, keys + ("range",), err, -1e6, 1e6) for v in r)
        if lo > hi:
            raise err(keys + ("range",), f"empty variation: low {lo:g} > high {hi:g}")
    sample = raw.get("sample", "uniform")
    if sample not in SAMPLES:
        raise err(keys + ("sample",), f"unknown sample {sample!r}; use {', '.join(SAMPLES)}")
    if sample == "uniform":
        if "points" in raw:
            raise err(keys + ("points",), "points are for sample = \"grid\" (uniform draws: [sweep] cases)")
        return Variation(name, "uniform", lo=lo, hi=hi)
    points = raw.get("points", 3)
    if not isinstance(points, int) or isinstance(points, bool) or points < 1:
        raise err(keys + ("points",), f"empty variation: need an integer >= 1, got {points!r}")
    if points == 1:
        return Variation(name, "grid", ((lo + hi) / 2,))
    return Variation(name, "grid", tuple(lo + (hi - lo) * k / (points - 1) for k in range(points)))


def _schedule(raw, keys, err, t_end: float) -> tuple[tuple[float, float], ...]:
    if not (isinstance(raw, list) and raw and all(isinstance(r, list) and len(r) == 2 for r in raw)):
        raise err(keys, f"a schedule is a list of [time, theta_ref] rows, got {raw!r}")
    rows = tuple((_number(t, keys, err, 0.0, t_end), _number(v, keys, err, -1e3, 1e3)) for t, v in raw)
    if rows[0][0] != 0.0 or any(b[0] <= a[0] for a, b in zip(rows, rows[1:])):
        raise err(keys, "a schedule's times start at 0 and increase")
    return rows


def _design_options(table: dict, keys, err) -> dict:
    """Design options: the T–S model keys and any field of control_design's DesignOptions."""
    from control_design.conditions import DesignOptions

    fields = {f.name for f in dataclasses.fields(DesignOptions)}
    for k in table:
        if k not in fields and k not in DESIGN_MODEL_KEYS:
            raise err(keys + (k,), f"unknown design option; use {', '.join(sorted(fields | set(DESIGN_MODEL_KEYS)))}")
    try:
        design_inputs(table)
    except (TypeError, ValueError) as e:
        bad = next((k for k in table if k in str(e)), None)
        raise err(keys + ((bad,) if bad else ()), str(e)) from None
    return dict(table)


def design_inputs(options: dict):
    """``(structure, Region, DesignOptions, solver)`` of design options (ValueError if one is bad)."""
    from control_design import scenario
    from control_design.conditions import DesignOptions
    from control_design.tsmodel import Region
    from controller_fmu.pdc import STRUCTURES

    opts = dict(options)
    structure = opts.pop("structure", scenario.DEFAULT_STRUCTURE)
    if structure not in STRUCTURES:
        raise ValueError(f"structure: unknown T-S structure {structure!r}; use {', '.join(STRUCTURES)}")
    region = Region(opts.pop("delta_max", scenario.DEFAULT_DELTA_MAX),
                    opts.pop("omega_max", scenario.DEFAULT_OMEGA_MAX))
    if not (region.delta_max > 0 and region.omega_max > 0):
        raise ValueError(f"delta_max and omega_max must be > 0, got {region.delta_max!r}, {region.omega_max!r}")
    solver = opts.pop("solver", scenario.DEFAULT_SOLVER)
    if "x0" in opts:
        opts["x0"] = tuple(float(v) for v in opts["x0"])
    if opts.get("mu") == 0:
        opts["mu"] = None
    return structure, region, DesignOptions(**opts), solver


def make_cases(spec: Spec) -> list[Case]:
    """The spec's cases, in a fixed order: grid and list variations crossed, then ``cases`` uniform
    draws per grid point (numpy's default_rng(seed), drawn in the order of the spec's variations)."""
    import numpy as np

    nominal = dataclasses.asdict(ArmParams())
    grid_dims: list[tuple[str, str, tuple]] = []  # (group, name, values)
    random_dims: list[tuple[str, Variation]] = []
    for group, variations in (("params", spec.parameters), ("initial", spec.initial)):
        for v in variations:
            if v.kind == "uniform":
                random_dims.append((group, v))
            else:
                grid_dims.append((group, v.name, v.values))
    if spec.theta_ref is not None:
        if spec.theta_ref.kind == "uniform":
            random_dims.append(("theta_ref", spec.theta_ref))
        else:
            grid_dims.append(("theta_ref", "theta_ref", spec.theta_ref.values))
    grid_dims.append(("schedule", "schedule", spec.schedules or (((0.0, 0.0),),)))
    grid_dims.append(("step", "step", spec.steps))
    grid_dims.append(("ordering", "ordering", spec.orderings))
    draws = spec.draws if random_dims else 1
    rng = np.random.default_rng(spec.seed)
    drawn = rng.uniform(0.0, 1.0, size=(len(list(itertools.product(*(d[2] for d in grid_dims)))) * draws,
                                         len(random_dims)))
    cases, k = [], 0
    for point in itertools.product(*(d[2] for d in grid_dims)):
        for _ in range(draws):
            params = dict(nominal)
            initial = {"theta_arm_0": PAPER_THETA_ARM_0} if not spec.initial else {}
            schedule, step, ordering, ref = ((0.0, 0.0),), spec.steps[0], spec.orderings[0], None
            for (group, name, _), value in zip(grid_dims, point):
                if group == "params":
                    params[name] = float(value)
                elif group == "initial":
                    initial[name] = float(value)
                elif group == "theta_ref":
                    ref = float(value)
                elif group == "schedule":
                    schedule = value
                elif group == "step":
                    step = float(value)
                else:
                    ordering = value
            for (group, v), u in zip(random_dims, drawn[k]):
                x = float(v.lo + (v.hi - v.lo) * u)
                if group == "params":
                    params[v.name] = x
                elif group == "initial":
                    initial[v.name] = x
                else:
                    ref = x
            if ref is not None:
                schedule = ((0.0, ref),)
            inputs = {"params": params, "initial": dict(sorted(initial.items())),
                      "setpoints": [list(r) for r in schedule], "step": step, "ordering": ordering,
                      "t_end": spec.t_end}
            cases.append(Case(case_id(inputs), k, params, inputs["initial"], tuple(tuple(r) for r in schedule),
                              step, ordering, spec.t_end))
            k += 1
    return cases
