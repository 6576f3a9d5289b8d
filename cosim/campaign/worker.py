"""Running cases: one FMU pair loaded once per worker process, reset for each case.

A :class:`Worker` holds the plant FMU and one controller FMU per T–S structure as
:class:`cosim.master.fmu.Component` objects, extracted and loaded once; each case is a
:func:`cosim.master.loop.run` on them (fmi2Reset, the case's start values in initialization
mode, the macro steps), so the cost of a case is its simulation. The controller's gains, premise
bounds and plant parameters are parameters of both controller FMUs: a case sets those of its
design, so one controller FMU per structure serves a fixed design, a design made per case and the
designs of an optimization alike. A case that fails (an FMI error, a design that is infeasible)
gives a row with its error; the FMUs are then loaded afresh for the next case.

``COSIM_CAMPAIGN_TRACE=FILE`` makes each worker append ``<pid> start|done <case id>`` lines to FILE
(the tests count the runs with it).
"""

from __future__ import annotations

import functools
import gc
import hashlib
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

from cosim.campaign.spec import Case, design_inputs

#: The master's columns the figures of a case are computed from.
STATE_COLUMNS = ("plant.theta_arm", "controller.tau_in", "controller.in_region")


@dataclass(frozen=True)
class WorkerConfig:
    """What a worker needs: the FMUs (path by role; ``controllers`` by structure), how a case gets its
    design (``design``: the fixed design's JSON dict; or ``redesign`` with ``design_options``), and
    the FMU files' bytes when the worker cannot read the paths (a remote Dask worker)."""

    plant: str
    controllers: dict[str, str]
    design: dict | None = None
    design_options: dict = field(default_factory=dict)
    redesign: bool = False
    #: the controller FMU of the design's structure was built from ``design`` (its start values)
    built_in: bool = False
    blobs: dict[str, bytes] | None = None

    @functools.cached_property
    def key(self) -> str:
        """Identifies the FMUs (a worker keeps the pair of the last key it ran)."""
        h = hashlib.sha256(repr((self.plant, sorted(self.controllers.items()))).encode())
        for name in sorted(self.blobs or {}):
            h.update(hashlib.sha256(self.blobs[name]).digest())
        return h.hexdigest()


def design_values(design: dict) -> dict[str, float]:
    """The controller FMU's parameter values of a design: gains K[j,i], premise bounds, plant parameters."""
    values = {}
    for j, row in enumerate(design["gains"], start=1):
        for i, k in enumerate(row, start=1):
            values[f"K[{j},{i}]"] = float(k)
    for k, premise in enumerate(design["premises"], start=1):
        values[f"z_min[{k}]"] = float(premise["z_min"])
        values[f"z_max[{k}]"] = float(premise["z_max"])
    values.update({name: float(v) for name, v in design["params"].items()})
    return values


def make_design(params: dict[str, float], options: dict) -> dict:
    """Solve and verify a design for plant ``params`` and design ``options`` (structure, region,
    any DesignOptions field); its JSON dict. control_design's errors (infeasible …) propagate."""
    from control_design.design import design_to_dict
    from control_design.synthesis import synthesize
    from control_design.tsmodel import build_ts_model
    from plant_fmu.model import ArmParams

    structure, region, opts, solver = design_inputs(options)
    return design_to_dict(synthesize(build_ts_model(ArmParams(**params), structure, region), opts, solver=solver))


def case_metrics(case: Case, columns: list[str], rows) -> dict:
    """Settling time (2 % band, after the last set-point change, s), peak |τ_in| (N·m), final arm
    error (rad) and the fraction of the steps with the premises in the designed region, from the
    rows (array-like, shape (n, len(columns)))."""
    import numpy as np

    from cosim.analysis.metrics import settling_time

    a = np.asarray(rows, dtype=float)
    ia, it, ir = (columns.index(c) for c in STATE_COLUMNS)
    t, theta, tau, region = a[:, 0], a[:, ia], a[:, it], a[:, ir]
    times = np.array([s[0] for s in case.setpoints])
    refs = np.array([s[1] for s in case.setpoints])
    ref = refs[np.searchsorted(times, t + 1e-12, side="right") - 1]
    err = theta - ref
    t_last = case.setpoints[-1][0]
    k0 = int(np.searchsorted(t, t_last - 1e-12))
    settle = settling_time(t[k0:], err[k0:]) - t_last if k0 < len(t) else math.inf
    finite = bool(np.all(np.isfinite(theta)))
    return {"settling_time_s": float(settle) if finite else math.inf,
            "peak_torque_Nm": float(np.max(np.abs(tau))),
            "final_error_rad": float(err[-1]),
            "in_region_fraction": float(np.mean(region[:-1] if len(region) > 1 else region))}


def certified(design: dict, case: Case) -> bool | None:
    """Whether the design's certificate covers the case; None when it proves nothing for it.

    The plant must be the design's, or inside the parameter box it certifies (``uncertain``); the
    case one set-point; its initial error in the design's ellipsoid
    (:func:`cosim.analysis.certificate.guarantee`) and, when the design also certifies a sampled
    loop, the case's step and ordering that loop's with the error in its set
    (:func:`cosim.analysis.certificate.sampled_guarantee`).
    """
    import numpy as np

    from control_design.uncertain import box_of
    from cosim.analysis.certificate import guarantee, sampled_guarantee, setpoint_errors
    from plant_fmu.model import ArmParams

    if "uncertain" in design:
        plant = ArmParams.from_dict({**design["params"], **case.params})
        covered = box_of(design["params"], design["uncertain"]).contains(plant)
    else:
        covered = all(math.isclose(design["params"][k], v, rel_tol=1e-12) for k, v in case.params.items())
    if not covered or len(case.setpoints) > 1:
        return None
    x0 = np.array([case.initial.get(f"{s}_0", 0.0) for s in
                   ("theta_motor", "theta_gear", "theta_arm", "omega_motor", "omega_gear", "omega_arm")])
    r = case.theta_ref
    ok = guarantee(design, SimpleNamespace(e0=x0 - np.array([r, r, r, 0.0, 0.0, 0.0])))["certified"]
    if ok and "sampled" in design:
        ok = sampled_guarantee(design, case.step, case.ordering, setpoint_errors(x0, [r]))["certified"]
    return ok


class Worker:
    """The FMUs of a :class:`WorkerConfig`, loaded on first use and kept for every later case."""

    def __init__(self, config: WorkerConfig):
        self.config = config
        self._tmp = tempfile.mkdtemp(prefix="cosim_campaign_")
        self._paths = self._materialize(config)
        self._plant = None
        self._controllers: dict = {}
        self._systems: dict = {}
        self._trace = os.environ.get("COSIM_CAMPAIGN_TRACE")
        self._last_values: tuple[dict, dict] | None = None
        #: the native pair: fmi2Reset restores their start values
        self.native = self._paths["plant"].name == "ArmPlantC.fmu"

    def _materialize(self, config: WorkerConfig) -> dict[str, Path]:
        """Role → FMU path: the config's paths, or its bytes written once into the worker's folder."""
        roles = {"plant": config.plant, **{f"controller:{s}": p for s, p in config.controllers.items()}}
        if not config.blobs:
            return {r: Path(p) for r, p in roles.items()}
        out = {}
        for role, p in roles.items():
            target = Path(self._tmp) / role.replace(":", "_") / Path(p).name
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(config.blobs[Path(p).name])
            out[role] = target
        return out

    def _components(self, structure: str):
        from cosim.master.fmu import Component
        from cosim.master.system import System, check_system, connect_by_name

        role = f"controller:{structure}"
        if role not in self._paths:
            raise ValueError(f"no controller FMU of structure {structure!r} in this campaign")
        if structure not in self._systems:
            comps = {"controller": self._paths[role], "plant": self._paths["plant"]}
            system = System(comps, connect_by_name(comps))
            problems = check_system(system)  # once per FMU pair, not per case
            if problems:
                raise ValueError("; ".join(problems))
            self._systems[structure] = system
        if self._plant is None:
            self._plant = Component(self._paths["plant"], "plant", workdir=self._tmp)
        if structure not in self._controllers:
            self._controllers[structure] = Component(self._paths[role], "controller", workdir=self._tmp)
        return self._systems[structure], {"controller": self._controllers[structure], "plant": self._plant}

    def _drop(self) -> None:
        """Free every FMU (after a failed case: the next one starts from freshly loaded FMUs)."""
        for comp in [self._plant, *self._controllers.values()]:
            if comp is not None:
                try:
                    comp.free()
                except Exception:  # noqa: BLE001 - a broken instance must not stop the next case
                    pass
        self._plant, self._controllers = None, {}

    def close(self) -> None:
        self._drop()
        shutil.rmtree(self._tmp, ignore_errors=True)


    def _values(self, design: dict) -> dict[str, float]:
        """design_values of ``design``, kept for the next case of the same design."""
        if self._last_values is None or self._last_values[0] is not design:
            self._last_values = (design, design_values(design))
        return dict(self._last_values[1])

    def _log(self, what: str, case: Case) -> None:
        if self._trace:
            fd = os.open(self._trace, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, f"{os.getpid()} {what} {case.id}\n".encode())
            finally:
                os.close(fd)

    def run(self, case: Case, design: dict | None = None, trajectory: bool = False) -> dict:
        """Run one case; its row (id, metrics, certified, status, error, wall time). ``design``
        overrides the config's (an optimizer's candidate); ``trajectory`` adds the rows and columns."""
        self._log("start", case)
        wall = time.perf_counter()
        # No cyclic collection over a case: its ~10^5 row objects are freed by reference counting
        # when it ends, and a collection meanwhile would scan them all (~20 % of a native case).
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            row = self._run(case, design, trajectory)
        finally:
            if gc_was_enabled:
                gc.enable()
        row["wall_time_s"] = time.perf_counter() - wall
        self._log("done", case)
        return row

    def _run(self, case: Case, design: dict | None, trajectory: bool) -> dict:
        import numpy as np

        from cosim.master.loop import Schedule, run

        row = {"id": case.id, "status": "failed", "error": None, "settling_time_s": None, "peak_torque_Nm": None,
               "final_error_rad": None, "in_region_fraction": None, "certified": None}
        try:
            if design is None:
                design = make_design(case.params, self.config.design_options) if self.config.redesign \
                    else self.config.design
            system, comps = self._components(design["structure"])
            # after fmi2Reset a native controller holds the design it was built from (its start values)
            built_in = design is self.config.design and self.config.built_in and self.native
            start = {"plant": {**case.params, **case.initial}, "controller": {} if built_in else self._values(design)}
            schedule = None
            if len(case.setpoints) == 1:  # a constant set-point: a start value (the native loop runs)
                start["controller"]["theta_ref"] = case.setpoints[0][1]
            else:
                schedule = Schedule(tuple(r[0] for r in case.setpoints), ("controller.theta_ref",),
                                    tuple((r[1],) for r in case.setpoints))
            blocks: list = []
            result = run(system, case.t_end, case.step, case.ordering, start_values=start, schedule=schedule,
                         components=comps, blocks=blocks)
            if result.error:
                row["error"] = result.error
                self._drop()
            else:
                rows = np.concatenate(blocks)
                row.update(case_metrics(case, result.columns, rows), status="ok")
                row["certified"] = certified(design, case)
                row["loop_time_s"] = result.loop_time_s
                if trajectory:
                    row["columns"], row["rows"] = result.columns, rows.tolist()
        except Exception as e:  # noqa: BLE001 - a failing case is a row with its error; the sweep goes on
            row["error"] = f"{type(e).__name__}: {e}".splitlines()[0] if str(e) else type(e).__name__
            self._drop()
        return row


# -- the worker of this process (ProcessPoolExecutor's initializer, a Dask worker's tasks) -----------
_WORKER: Worker | None = None


def init_process(config: WorkerConfig) -> None:
    """ProcessPoolExecutor's initializer: this process's worker (FMUs loaded at its first case)."""
    global _WORKER
    _WORKER = Worker(config)


def run_in_process(case: Case, design: dict | None = None, trajectory: bool = False) -> dict:
    """Run ``case`` on this process's worker (set by :func:`init_process`)."""
    assert _WORKER is not None, "init_process was not called in this worker process"
    return _WORKER.run(case, design, trajectory)


def run_chunk_in_process(cases, design: dict | None = None, trajectory: bool = False) -> list[dict]:
    """:func:`run_in_process` for each of ``cases``, in order: a local task of several cases."""
    return [run_in_process(case, design, trajectory) for case in cases]


def run_with(config: WorkerConfig, case: Case, design: dict | None = None, trajectory: bool = False) -> dict:
    """Run ``case`` on this process's worker for ``config``, made (and the FMUs loaded) the first
    time the process sees this config: a Dask worker's task."""
    return _worker_for(config).run(case, design, trajectory)


def _worker_for(config: WorkerConfig) -> Worker:
    """This process's worker, made anew when it is not one of ``config``."""
    global _WORKER
    if _WORKER is None or _WORKER.config.key != config.key:
        if _WORKER is not None:
            _WORKER.close()
        _WORKER = Worker(config)
    return _WORKER


def run_chunk(config: WorkerConfig, cases: list[Case], design: dict | None = None,
              trajectory: bool = False) -> list[dict]:
    """:func:`run_with` for each of ``cases``, in order: a Dask task of several cases."""
    return [run_with(config, case, design, trajectory) for case in cases]


def current_worker() -> Worker:
    """This process's worker (a local pool's, or a Dask worker's after :func:`call_with`)."""
    assert _WORKER is not None, "no campaign worker in this process"
    return _WORKER


def call_with(config: WorkerConfig, fn, item):
    """``fn(item)`` in this process with its worker for ``config`` made first (a Dask task of a map)."""
    _worker_for(config)
    return fn(item)
