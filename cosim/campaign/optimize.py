"""``cosim optimize``: the design (region bounds, structure, design options) that minimizes the worst
settling time over a spec's cases, by scipy's differential evolution on the campaign executors.

The spec's cases are split (seeded) into tuning cases and held-out ones ([optimize] holdout). A
candidate is design options: the spec's [controller.design] with the searched ones replaced
([optimize] bounds: ``delta_max``, ``omega_max`` and any numeric DesignOptions field such as
``alpha``, ``mu`` or, once they exist, objective weights; [optimize] structures adds the T–S
structure, and [optimize] choices any other design option with a list of values, such as an
``objective``, each as an integer variable). Its cost, computed in a worker (the design is solved there and
the tuning cases run on the worker's FMUs): the worst settling time over the tuning cases (a case
that fails or does not settle counts 2·t_end), plus :data:`PEAK_PENALTY` when a peak |τ_in|
exceeds the limit; a design that cannot be made or verified costs :data:`DESIGN_PENALTY`.
differential_evolution's ``workers`` is the executor's map, so the population of a generation is
evaluated in parallel, locally or on the Dask cluster.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

from cosim.campaign.spec import Case, Spec, make_cases
from cosim.campaign.worker import current_worker, make_design

#: Added to the cost of a candidate whose peak |τ_in| exceeds the limit on a tuning case (s).
PEAK_PENALTY = 10.0
#: The cost of a candidate whose design cannot be made or is not verified (s).
DESIGN_PENALTY = 100.0
OPTIMIZE_KEYS = {"bounds", "structures", "choices", "holdout", "popsize", "maxiter", "seed", "peak_limit_Nm", "tol"}


def cost(rows: list[dict], t_end: float, peak_limit: float) -> float:
    """The cost of a candidate's rows: worst settling time (failed or unsettled: 2·t_end) plus the peak penalty."""
    worst = 0.0
    over = False
    for r in rows:
        s = r.get("settling_time_s") if r["status"] == "ok" else None
        worst = max(worst, s if s is not None and math.isfinite(s) else 2 * t_end)
        over = over or r["status"] != "ok" or (r.get("peak_torque_Nm") or 0.0) > peak_limit
    return worst + (PEAK_PENALTY if over else 0.0)


@dataclass(frozen=True)
class Objective:
    """The cost of a vector of searched values (picklable: it is sent to the workers)."""

    base: dict
    names: tuple[str, ...]
    structures: tuple[str, ...]
    params: dict
    cases: tuple[Case, ...]
    t_end: float
    peak_limit: float
    #: other design options with a list of values each (an integer variable each, after the structure's)
    choices: tuple[tuple[str, tuple], ...] = ()

    def options(self, x) -> dict:
        """The design options of ``x``: the searched values in ``names`` order, then the structure
        index (when there are several), then one index per choice."""
        opts = dict(self.base)
        opts.update({n: float(v) for n, v in zip(self.names, x)})
        k = len(self.names)
        categorical = ((("structure", self.structures),) if self.structures else ()) + self.choices
        for name, values in categorical:
            if len(values) > 1:
                opts[name] = values[min(int(x[k]), len(values) - 1)]
                k += 1
            else:
                opts[name] = values[0]
        return opts

    def __call__(self, x) -> float:
        try:
            design = make_design(self.params, self.options(x))
        except Exception:  # noqa: BLE001 - infeasible, unverified, a solver failure: the penalty
            return DESIGN_PENALTY
        worker = current_worker()
        return cost([worker.run(c, design) for c in self.cases], self.t_end, self.peak_limit)


def split(cases: list[Case], holdout: float, seed: int) -> tuple[list[Case], list[Case]]:
    """``(tuning, held_out)``: a seeded shuffle, ``holdout`` of them (at least one each) held out."""
    import numpy as np

    order = np.random.default_rng(seed).permutation(len(cases))
    n_out = min(len(cases) - 1, max(1, round(holdout * len(cases))))
    shuffled = [cases[k] for k in order]
    return shuffled[n_out:], shuffled[:n_out]


def read_settings(spec: Spec) -> dict:
    """[optimize] checked: bounds, structures, holdout, popsize, maxiter, seed, peak limit, tol."""
    from control_design.conditions import DesignOptions
    from controller_fmu.pdc import STRUCTURES

    table = spec.data.get("optimize", {})
    for k in table:
        if k not in OPTIMIZE_KEYS:
            raise spec.error(("optimize", k), f"unknown key; use {', '.join(sorted(OPTIMIZE_KEYS))}")
    numeric = {f.name for f in dataclasses.fields(DesignOptions)} | {"delta_max", "omega_max"}
    bounds = table.get("bounds", {"delta_max": [3.0, 6.3], "omega_max": [8.0, 20.0]})
    if not isinstance(bounds, dict) or not bounds:
        raise spec.error(("optimize", "bounds"), "need a table of option = [low, high]")
    checked = {}
    for name, b in bounds.items():
        if name not in numeric:
            raise spec.error(("optimize", "bounds", name),
                             f"not a numeric design option; use {', '.join(sorted(numeric))}")
        if not (isinstance(b, list) and len(b) == 2 and all(isinstance(v, (int, float)) for v in b) and b[0] < b[1]):
            raise spec.error(("optimize", "bounds", name), f"need [low, high] with low < high, got {b!r}")
        checked[name] = (float(b[0]), float(b[1]))
    structures = table.get("structures", [spec.design.get("structure", "paper16")])
    if not isinstance(structures, list) or not structures or any(s not in STRUCTURES for s in structures):
        raise spec.error(("optimize", "structures"), f"need a list of {', '.join(STRUCTURES)}")
    choices = table.get("choices", {})
    if not isinstance(choices, dict) or any(not isinstance(v, list) or not v for v in choices.values()):
        raise spec.error(("optimize", "choices"), "need a table of option = [value, ...] (at least one value)")
    for name in choices:
        if name in checked or name in ("structure", "delta_max", "omega_max"):
            raise spec.error(("optimize", "choices", name), "searched already (bounds or structures)")
        if name not in numeric:
            raise spec.error(("optimize", "choices", name), f"unknown design option; use {', '.join(sorted(numeric))}")
    out = {"bounds": checked, "structures": tuple(structures),
           "choices": tuple((n, tuple(v)) for n, v in choices.items())}
    for key, default, lo, hi in (("holdout", 0.5, 0.01, 0.99), ("popsize", 5, 1, 1000), ("maxiter", 10, 0, 10**5),
                                 ("seed", spec.seed, 0, 2**32 - 1), ("tol", 0.01, 0.0, 1.0),
                                 ("peak_limit_Nm", spec.peak_torque_max_Nm, 0.0, math.inf)):
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise spec.error(("optimize", key), f"need a number in [{lo:g}, {hi:g}], got {v!r}")
        out[key] = v
    return out


def optimize(spec: Spec, out: Path, *, workers: int | None = None, scheduler: str | None = None,
             insecure: bool = False, say=print, fmus: Path | None = None) -> str:
    """Run the search; write ``best_design.json``, ``convergence.png``, ``optimize.json`` and
    ``optimize.md`` into ``out``; the summary (best vs default on the held-out cases) as text."""
    from scipy.optimize import differential_evolution

    from atomicio.files import atomic_write_text
    from cosim.campaign.executors import executor_for, prepare

    settings = read_settings(spec)
    cases = make_cases(spec)
    if len(cases) < 2:
        raise spec.error(("sweep",), "optimize needs at least 2 cases (tuning and held-out)")
    tuning, held = split(cases, settings["holdout"], settings["seed"])
    config = prepare(spec, out, say, structures=list(settings["structures"]), fmus=fmus)
    executor = executor_for(config, spec, workers, scheduler, insecure, designs=True)
    names = tuple(settings["bounds"])
    bounds = [settings["bounds"][n] for n in names]
    for _, values in (("structure", settings["structures"]), *settings["choices"]):
        if len(values) > 1:
            bounds.append((0.0, float(len(values))))
    nominal = config.design["params"]
    objective = Objective(dict(spec.design), names, settings["structures"], nominal, tuple(tuning), spec.t_end,
                          settings["peak_limit_Nm"], settings["choices"])
    history: list[float] = []
    say(f"optimizing {', '.join(names)}" + (f", structure in {list(settings['structures'])}"
                                            if len(settings["structures"]) > 1 else "")
        + f" over {len(tuning)} tuning cases ({len(held)} held out) on {executor.workers} workers ...")

    def mapper(fn, xs):
        """differential_evolution's ``workers``: one call per generation (the initial population
        first), its candidates evaluated in parallel on the executor."""
        costs = executor.map(fn, list(xs))
        # with deferred updating the population's best is the best candidate evaluated so far
        history.append(min([*history, *costs]))
        return costs

    try:
        res = differential_evolution(objective, bounds, popsize=int(settings["popsize"]),
                                     maxiter=int(settings["maxiter"]), seed=int(settings["seed"]),
                                     tol=float(settings["tol"]), polish=False, updating="deferred",
                                     workers=mapper)
        best_options = objective.options(res.x)
        best = make_design(nominal, best_options)
        atomic_write_text(out / "best_design.json", json.dumps(best, indent=2) + "\n")
        default = config.design
        rows_best = list(executor.run(held, best))
        rows_default = list(executor.run(held, None))
    finally:
        executor.close()
    limit = settings["peak_limit_Nm"]
    summary = {"best_options": best_options, "tuning_cost_s": float(res.fun), "evaluations": int(res.nfev),
               "generations": len(history), "history": history,
               "held_out": {"cases": len(held),
                            "best_cost_s": cost(rows_best, spec.t_end, limit),
                            "default_cost_s": cost(rows_default, spec.t_end, limit),
                            "best_worst_settling_s": max_settling(rows_best),
                            "default_worst_settling_s": max_settling(rows_default)},
               "default_options": {k: default["options"].get(k) for k in ("alpha", "mu")} | {
                   "structure": default["structure"], **default["region"]}}
    atomic_write_text(out / "optimize.json", json.dumps(summary, indent=2, default=str) + "\n")
    _plot(history, out / "convergence.png")
    h = summary["held_out"]
    text = (f"best design options: {best_options} (tuning cost {res.fun:.4g} s, {res.nfev} evaluations)\n"
            f"held-out cases ({h['cases']}): cost best {h['best_cost_s']:.4g} s vs default {h['default_cost_s']:.4g} s "
            f"(worst settling {h['best_worst_settling_s']:.4g} s vs {h['default_worst_settling_s']:.4g} s)\n"
            f"wrote {out}/best_design.json, convergence.png, optimize.json, optimize.md")
    atomic_write_text(out / "optimize.md", "# Optimization\n\n" + "\n".join(f"- {line}" for line in text.splitlines())
                      + "\n")
    return text


def max_settling(rows: list[dict]) -> float:
    values = [r["settling_time_s"] if r["status"] == "ok" and r.get("settling_time_s") is not None else math.inf
              for r in rows]
    return max(values) if values else math.nan


def _plot(history: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from atomicio.files import atomic_path

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(range(1, len(history) + 1), history, marker="o")
    ax.set(xlabel="generation", ylabel="best cost [s]", title="differential evolution")
    fig.tight_layout()
    with atomic_path(path) as partial:
        fig.savefig(partial, format="png", dpi=100)
    plt.close(fig)
