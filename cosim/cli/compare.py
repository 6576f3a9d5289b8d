"""``python -m cosim compare``: the T–S PDC controller against an LQR baseline, side by side.

Both controllers run as FMUs (TSPDCController.fmu and LinearController.fmu) with the same
ArmPlant.fmu, our master, Gauss–Seidel, h = 1e-3 s, on the same scenarios: the paper's
(arm at 2° → 0) and set-point steps from rest (default θ_ref = 30° and 90°). Reported per
scenario and controller: settling time (2 % band of the initial error), peak |τ_in|, peak
|ω_arm|, actuator energy ∫|τ ωm| dt, and the outcome (settled / did not settle / diverged
at t = … / failed at t = …). A run that fails is a table entry, never a traceback.

The LQR (``control_design.lqr``) is designed at the nominal point Δ = 0, ω = 0 with
Q = I₆ and the T–S design's decay rate α; its input weight r is tuned so that its peak
|τ_in| on the paper scenario equals the T–S controller's there (the same effort where the
T–S design is certified). ``--lqr-q``, ``--lqr-r`` and ``--lqr-alpha`` override that.

Guarantees: the paper16 design's input bound μ (10 N·m by default) and its invariant
ellipsoid inside the operating region are certified only for initial errors with
V(e₀) = e₀ᵀ P e₀ ≤ 1, i.e. for the paper's x(0). For the 30° and 90° steps e₀ lies far
outside that ellipsoid: neither the torque bound nor staying in the region (and with it
the decay-rate guarantee) holds there. The table and compare.json say so per scenario.

Writes into ``--out`` (default results/compare): compare.json, compare.png (arm angle and
torque of both controllers per scenario) and one trajectory CSV per run.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Controllers compared, in table order: key -> label.
CONTROLLERS = {"tspdc": "T-S PDC", "lqr": "LQR"}
#: A state beyond these magnitudes counts as diverged (rad, rad/s).
DIVERGED_ANGLE = 100.0
DIVERGED_SPEED = 1e3
#: Relative difference below which two figures are a tie in the "better" column.
TIE = 0.01
#: Largest input weight r tried when matching the T-S peak torque (10**R_MAX_LOG10).
R_MAX_LOG10 = 4.0


@dataclass(frozen=True)
class Scenario:
    name: str
    label: str
    theta_arm_0: float  # rad, plant start
    theta_ref: float  # rad, controller set-point

    @property
    def e0(self) -> np.ndarray:
        """Initial error x(0) − x_ref (rad, rad/s)."""
        return np.array([-self.theta_ref, -self.theta_ref, self.theta_arm_0 - self.theta_ref, 0.0, 0.0, 0.0])

    def start_values(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {"plant": {}, "controller": {}}
        if self.theta_arm_0:
            out["plant"]["theta_arm_0"] = self.theta_arm_0
        if self.theta_ref:
            out["controller"]["theta_ref"] = self.theta_ref
        return out


def scenarios(step_degrees=(30.0, 90.0)) -> list[Scenario]:
    """The paper's scenario, then one set-point step from rest per entry of ``step_degrees``."""
    out = [Scenario("paper", "paper: arm 2 deg -> 0", math.radians(2.0), 0.0)]
    for deg in step_degrees:
        out.append(Scenario(f"step{deg:g}".replace(".", "p").replace("-", "m"), f"step 0 -> {deg:g} deg",
                            0.0, math.radians(deg)))
    return out


# --------------------------------------------------------------------------- one run


class _WallBudget:
    """progress() callback of the master that stops a run taking too long.

    A diverging loop makes the plant's error-controlled integrator crawl; raising
    FMUError here makes the master keep the rows so far and record the reason.
    """

    def __init__(self, seconds: float):
        self.seconds, self.start = seconds, time.perf_counter()

    def __call__(self, fraction: float) -> None:
        from cosim.master.fmu import FMUError

        if fraction < 1.0 and time.perf_counter() - self.start > self.seconds:
            raise FMUError(f"stopped: wall-time budget of {self.seconds:g} s exceeded "
                           f"(the plant integrator slowed down)")


class _Watchdog:
    """Row sink of the master that stops a run as soon as the plant's state diverges
    (beyond DIVERGED_ANGLE from the set-point or DIVERGED_SPEED, or non-finite): past that
    point the plant's integrator only slows down and nothing more is learnt."""

    def __init__(self, theta_ref: float):
        self.theta_ref = theta_ref
        self.angles: list[int] = []
        self.speeds: list[int] = []

    def header(self, columns: list[str]) -> None:
        self.angles = [columns.index(f"plant.{n}") for n in ("theta_motor", "theta_gear", "theta_arm")
                       if f"plant.{n}" in columns]
        self.speeds = [columns.index(f"plant.{n}") for n in ("omega_motor", "omega_gear", "omega_arm")
                       if f"plant.{n}" in columns]

    def row(self, values) -> None:
        ref = self.theta_ref
        if all(abs(values[i] - ref) <= DIVERGED_ANGLE for i in self.angles) and \
                all(abs(values[i]) <= DIVERGED_SPEED for i in self.speeds):
            return  # (a NaN fails both comparisons and lands below)
        from cosim.master.fmu import FMUError

        raise FMUError(f"stopped: the plant state diverged at t = {values[0]:g} s "
                       f"(|angle - theta_ref| > {DIVERGED_ANGLE:g} rad or |speed| > {DIVERGED_SPEED:g} rad/s)")


def run_scenario(system, scenario: Scenario, t_end: float, step: float, controller_values: dict,
                 max_wall_s: float):
    """Co-simulate one scenario; returns the master's Result or an error string."""
    from cosim.master.loop import run
    from cosim.master.system import SystemError_

    start = scenario.start_values()
    start["controller"].update(controller_values)
    try:
        return run(system, t_end, step, "gauss-seidel", start_values=start, progress=_WallBudget(max_wall_s),
                   sink=_Watchdog(scenario.theta_ref))
    except SystemError_ as e:
        return str(e)


def figures(result, scenario: Scenario) -> dict:
    """Figures of merit of a run and its outcome, from the trajectory (what compare.json holds)."""
    from cosim.analysis.metrics import settling_time
    from cosim.analysis.results import energy

    if isinstance(result, str):
        return {"outcome": f"failed before the first step: {result.splitlines()[0]}", "completed": False,
                "settled": False, "error": result}
    data = result.array() if result.rows else np.zeros((0, len(result.columns)))
    col = {name: result.columns.index(name) for name in result.columns}
    out: dict = {"error": result.error, "wall_time_s": result.wall_time_s, "rows": len(result.rows)}
    if len(data) < 2:
        out.update(outcome=f"failed at t = 0 s: {_first_line(result.error)}", completed=False, settled=False)
        return out
    t = data[:, 0]
    th_a = data[:, col["plant.theta_arm"]]
    w_a = data[:, col["plant.omega_arm"]]
    w_m = data[:, col["plant.omega_motor"]]
    tau = data[:, col["plant.tau_in"]]
    states = data[:, [col[f"plant.{n}"] for n in ("theta_motor", "theta_gear", "theta_arm")]]
    speeds = data[:, [col[f"plant.{n}"] for n in ("omega_motor", "omega_gear", "omega_arm")]]
    finite = np.all(np.isfinite(states), axis=1) & np.all(np.isfinite(speeds), axis=1)
    big = ~finite | np.any(np.abs(states - scenario.theta_ref) > DIVERGED_ANGLE, axis=1) | \
        np.any(np.abs(speeds) > DIVERGED_SPEED, axis=1)
    ok = np.isfinite(tau) & finite
    err = th_a - scenario.theta_ref
    ts = settling_time(t, err) if np.all(finite) else math.inf
    out.update({
        "t_last_s": float(t[-1]),
        "settling_time_s": ts if math.isfinite(ts) else None,
        "peak_torque_Nm": float(np.max(np.abs(tau[ok]))) if ok.any() else None,
        "peak_arm_velocity_rad_s": float(np.max(np.abs(w_a[ok]))) if ok.any() else None,
        "energy_J": energy(t[ok], tau[ok], w_m[ok]) if ok.any() else None,
        "final_arm_error_rad": float(err[-1]),
    })
    if "controller.in_region" in col:
        out["outside_region_fraction"] = float(np.mean(data[:, col["controller.in_region"]] < 0.5))
    completed = result.error is None and not big.any()
    out["completed"] = completed
    out["settled"] = completed and math.isfinite(ts)
    if big.any():
        out["outcome"] = f"diverged at t = {t[int(np.argmax(big))]:.3g} s"
    elif result.error:
        out["outcome"] = f"failed at t = {t[-1]:.3g} s: {_first_line(result.error)}"
    elif not math.isfinite(ts):
        out["outcome"] = f"did not settle in {t[-1]:g} s"
    else:
        out["outcome"] = "settled"
    out["partial"] = not completed
    return out


def _first_line(text: str | None) -> str:
    return (text or "no message").strip().splitlines()[0][:160]


# --------------------------------------------------------------------------- guarantee


def guarantee(design: dict | None, scenario: Scenario) -> dict:
    """Whether the T–S design's certificate covers the scenario's initial error e₀.

    The μ bound and region containment are proven for V(e₀) = e₀ᵀ P e₀ ≤ 1 (the ellipsoid
    through the design's x(0)); the error dynamics are shift-invariant (A(x)·x_ref = 0).
    """
    if design is None:
        return {"certified": None, "text": "unknown (the controller FMU carries no T-S design)"}
    opts = design.get("options", {})
    P = np.array(design["P"], dtype=float)
    V = float(scenario.e0 @ P @ scenario.e0)
    mu = opts.get("mu")
    has_ellipsoid = mu is not None or opts.get("contain_region", False)
    if not has_ellipsoid:
        return {"certified": None, "V_e0": V,
                "text": "no input bound or ellipsoid in the design: decay holds only while in the region"}
    what = (f"|tau| <= mu = {mu:g} N.m and " if mu is not None else "") + "staying in the region"
    if V <= 1.0 + 1e-9:
        return {"certified": True, "V_e0": V, "text": f"certified (V(e0) = {V:.6g} <= 1): {what}"}
    return {"certified": False, "V_e0": V,
            "text": f"NOT certified: V(e0) = {V:.3g} > 1, outside the ellipsoid of the design's x(0); "
                    f"{what} (hence the decay rate) are not guaranteed"}


# --------------------------------------------------------------------------- table


_METRICS = (
    ("settling_time_s", "settling time (2 %) [s]", True),
    ("peak_torque_Nm", "peak |tau_in| [N.m]", True),
    ("peak_arm_velocity_rad_s", "peak |omega_arm| [rad/s]", False),
    ("energy_J", "energy int|tau wm|dt [J]", True),
)


def _cell(fig: dict, key: str) -> str:
    if not fig.get("completed"):
        return "-"
    v = fig.get(key)
    if key == "settling_time_s" and v is None:
        return "not settled"
    return "-" if v is None else f"{v:.4g}"


def _better(a: dict, b: dict, key: str, lower_wins: bool) -> str:
    """Which controller wins one metric ("T-S PDC", "LQR", "tie" or "-")."""
    names = list(CONTROLLERS.values())
    if not lower_wins:
        return "-"
    if key == "settling_time_s":
        sa = a.get("settling_time_s") if a.get("settled") else None
        sb = b.get("settling_time_s") if b.get("settled") else None
        if sa is None and sb is None:
            return "-"
        if sa is None or sb is None:
            return names[1] if sa is None else names[0]
        va, vb = sa, sb
    else:
        if not (a.get("completed") and b.get("completed")):
            return "-"
        va, vb = a.get(key), b.get(key)
        if va is None or vb is None:
            return "-"
    if abs(va - vb) <= TIE * max(abs(va), abs(vb)):
        return "tie"
    return names[0] if va < vb else names[1]


def format_table(report: dict) -> str:
    """The side-by-side table of compare.json as text."""
    names = list(CONTROLLERS.values())
    w0, w1, wc = 24, 27, 14
    lines = [f"{'scenario':<{w0}}{'metric':<{w1}}{names[0]:>{wc}}{names[1]:>{wc}}   better"]
    lines.append("-" * (w0 + w1 + 2 * wc + 12))
    for sc in report["scenarios"]:
        a, b = (sc["controllers"][k] for k in CONTROLLERS)
        first = True
        for key, label, lower in _METRICS:
            head = sc["label"] if first else ""
            first = False
            lines.append(f"{head:<{w0}}{label:<{w1}}{_cell(a, key):>{wc}}{_cell(b, key):>{wc}}   "
                         f"{_better(a, b, key, lower)}")
        for k, name in CONTROLLERS.items():
            lines.append(f"{'':<{w0}}{'outcome ' + name:<{w1}}{sc['controllers'][k]['outcome']}")
        if a.get("outside_region_fraction"):
            lines.append(f"{'':<{w0}}{'T-S outside its region':<{w1}}"
                         f"{100 * a['outside_region_fraction']:.1f} % of the run (memberships clipped)")
        lines.append(f"{'':<{w0}}{'T-S guarantee':<{w1}}{sc['ts_guarantee']['text']}")
        lines.append("")
    return "\n".join(lines).rstrip()


# --------------------------------------------------------------------------- plot


def plot_compare(results: dict, scs: list[Scenario], path: Path) -> Path:
    """compare.png: arm angle (top) and motor torque (bottom) of both controllers, one column per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(scs), figsize=(4.6 * len(scs), 6.2), sharex=True, squeeze=False)
    for j, sc in enumerate(scs):
        top, bottom = axes[0, j], axes[1, j]
        sane: list[tuple[np.ndarray, np.ndarray]] = []  # (arm angle, torque) of the completed runs
        for k, (key, name) in enumerate(CONTROLLERS.items()):
            res = results[sc.name].get(key)
            if res is None or isinstance(res, str) or len(res.rows) < 2:
                top.plot([], [], color=f"C{k}", label=f"{name} (failed)")
                continue
            fig_k = figures(res, sc)
            t, arm, tau = res.column("time"), np.degrees(res.column("plant.theta_arm")), res.column("plant.tau_in")
            label = name if fig_k["completed"] else f"{name} ({fig_k['outcome']})"
            top.plot(t, arm, color=f"C{k}", label=label)
            bottom.plot(t, tau, color=f"C{k}", label=label)
            if fig_k["completed"]:
                sane.append((arm, tau))
        if sane and len(sane) < len(CONTROLLERS):  # keep a diverged run from squashing the others
            for ax, i in ((top, 0), (bottom, 1)):
                lo = min(float(np.min(v[i])) for v in sane)
                hi = max(float(np.max(v[i])) for v in sane)
                pad = 0.1 * (hi - lo) or 1.0
                ax.set_ylim(lo - pad, hi + pad)
        top.axhline(math.degrees(sc.theta_ref), color="k", ls="--", lw=0.8, label="set-point")
        top.set_title(sc.label)
        top.set_ylabel("arm angle θ_arm [deg]")
        bottom.set_ylabel("motor torque τ_in [N·m]")
        bottom.set_xlabel("time [s]")
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
        top.legend(fontsize=8)
    fig.suptitle("T-S PDC vs LQR (same plant FMU, Gauss-Seidel master)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the command


def _floats(text: str, what: str, n: int | None = None) -> tuple[float, ...]:
    from cosim.cli.main import CLIError

    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise CLIError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not values or (n is not None and len(values) != n) or not all(math.isfinite(v) for v in values):
        raise CLIError(f"{what} must be {n or 'one or more'} finite comma-separated numbers, got {text!r}")
    return values


def _controller_fmus(args, out: Path, say) -> tuple[Path, Path, dict | None]:
    """(plant, T–S controller, its design dict) as requested: --fmus, --design or built defaults."""
    from control_design.synthesis import design_to_dict, load_design
    from cosim.cli.main import CLIError, make_design
    from cosim.cli.run import controller_design

    fmu_dir = out / "fmus"
    design = load_design(args.design) if args.design else None  # a bad file fails before any build
    if args.fmus:
        src = Path(args.fmus)
        plant = src / "ArmPlant.fmu"
        if not plant.is_file():
            raise CLIError(f"--fmus {src}: no ArmPlant.fmu there")
    else:
        from cosim.build.pythonfmus import build_plant

        plant = build_plant(fmu_dir)
        say(f"wrote {plant}")
    if args.design or not args.fmus:
        from cosim.build.pythonfmus import build_controller

        if design is None:
            say("designing the T-S controller ...")
            design, wall = make_design(args, progress=say)
            say(f"designed {design.ts.structure} ({design.options.describe()}): verified in {wall:.2f} s")
        ts_fmu = build_controller(design_to_dict(design), fmu_dir)
        say(f"wrote {ts_fmu}")
    else:
        ts_fmu = Path(args.fmus) / "TSPDCController.fmu"
        if not ts_fmu.is_file():
            raise CLIError(f"--fmus {args.fmus}: no TSPDCController.fmu there")
    return plant, ts_fmu, controller_design(ts_fmu)


def cmd_compare(args) -> int:
    """Run both controllers on every scenario; print the table, write compare.json/png and CSVs.

    Returns 0 when the comparison was made (whatever its outcome, failed runs included);
    expected problems with the request raise CLIError (one ``error:`` line, exit 2).
    """
    import json
    import os

    from control_design import lqr as bl
    from controller_fmu.interface import gain_name
    from cosim.build.pythonfmus import LINEAR_FMU_NAME, build_linear_controller
    from cosim.cli.main import CLIError
    from cosim.master.rows import write_trajectory
    from cosim.master.system import System, connect_by_name
    from plant_fmu.model import ArmParams

    say = (lambda *a, **k: None) if args.quiet else print
    if not (math.isfinite(args.step) and args.step > 0 and math.isfinite(args.t_end) and args.t_end > args.step):
        raise CLIError(f"need --step > 0 and --t-end > --step, got {args.step!r}, {args.t_end!r}")
    if not (math.isfinite(args.tau_max) and args.tau_max >= 0):
        raise CLIError(f"--tau-max must be >= 0 N.m (0 = none), got {args.tau_max!r}")
    if not (math.isfinite(args.max_wall) and args.max_wall > 0):
        raise CLIError(f"--max-wall must be > 0 s, got {args.max_wall!r}")
    steps = _floats(args.steps, "--steps") if args.steps.strip() else ()
    q = _floats(args.lqr_q, "--lqr-q", 6) if args.lqr_q else bl.DEFAULT_Q
    if any(v < 0 for v in q):
        raise CLIError(f"--lqr-q weights must be >= 0, got {args.lqr_q!r}")
    scs = scenarios(steps)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CLIError(f"cannot create {out}: {e.strerror or e}") from None

    plant, ts_fmu, design = _controller_fmus(args, out, say)
    params = ArmParams(**design["params"]) if design else ArmParams()
    alpha = args.lqr_alpha if args.lqr_alpha is not None else \
        float(design["options"]["alpha"]) if design else bl.DEFAULT_ALPHA
    tau_max = {"tau_max": args.tau_max} if args.tau_max > 0 else {}

    def loop(controller: Path) -> System:
        comps = {"controller": controller, "plant": plant}
        return System(comps, connect_by_name(comps))

    results: dict[str, dict] = {sc.name: {} for sc in scs}
    notes: list[str] = []
    lqr_info: dict | None = None
    lin_fmu: Path | None = None

    def finish(partial: bool = False) -> dict:
        report = {
            "format": "ts-pdc-compare/1",
            "step_s": args.step, "t_end_s": args.t_end, "ordering": "gauss-seidel",
            "tau_max_Nm": args.tau_max or None,
            "fmus": {"plant": str(plant), "tspdc": str(ts_fmu), "lqr": str(lin_fmu) if lin_fmu else None},
            "tspdc_design": None if design is None else {
                "structure": design["structure"], "options": design["options"], "n_rules": len(design["gains"])},
            "lqr": lqr_info,
            "scenarios": [],
            "notes": notes + [
                "settling time: first time after which |theta_arm - theta_ref| stays within 2 % of its "
                "initial value; energy: sum of |tau_in * omega_motor| * h (held torque).",
                "T-S guarantee: the input bound mu and region containment are certified only for "
                "V(e0) = e0' P e0 <= 1 (the design's x(0), the paper's); larger steps are outside it.",
                f"diverged: a plant angle left |theta - theta_ref| <= {DIVERGED_ANGLE:g} rad or a speed "
                f"|omega| <= {DIVERGED_SPEED:g} rad/s (the run is stopped there; its figures are partial).",
            ],
            "partial": partial,
        }
        for sc in scs:
            entry = {"name": sc.name, "label": sc.label, "theta_arm_0_rad": sc.theta_arm_0,
                     "theta_ref_rad": sc.theta_ref, "ts_guarantee": guarantee(design, sc), "controllers": {}}
            for key in CONTROLLERS:
                if key not in results[sc.name]:
                    continue
                res = results[sc.name][key]
                fig = figures(res, sc)
                if not isinstance(res, str) and res.rows:
                    csv = write_trajectory(res, out / f"{sc.name}_{key}.csv")
                    fig["trajectory"] = csv.name
                entry["controllers"][key] = fig
            report["scenarios"].append(entry)
        (out / "compare.json").write_text(json.dumps(_clean(report), indent=2) + "\n")
        return report

    def run_all(key: str, system: System, values: dict) -> None:
        for sc in scs:
            res = run_scenario(system, sc, args.t_end, args.step, values, args.max_wall)
            results[sc.name][key] = res
            fig = figures(res, sc)
            say(f"  {sc.label:<24} {CONTROLLERS[key]:<8} {fig['outcome']}")
            if not isinstance(res, str) and res.error and "fatal" in res.error.lower():
                finish(partial=True)
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(1)  # an FMU that returned fmi2Fatal may have corrupted this process

    say(f"co-simulating {len(scs)} scenarios, {args.t_end:g} s at h = {args.step:g} s, Gauss-Seidel"
        + (f", |tau_in| <= {args.tau_max:g} N.m" if tau_max else ""))
    ts_system = loop(ts_fmu)
    run_all("tspdc", ts_system, tau_max)

    # -- the LQR: r matched to the T-S peak torque on the paper scenario (unsaturated) --------
    if args.lqr_r is not None:
        r, target, how = args.lqr_r, None, "given (--lqr-r)"
        if not (math.isfinite(r) and r > 0):
            raise CLIError(f"--lqr-r must be > 0, got {r!r}")
    else:
        paper = scs[0]
        ref_run = results[paper.name]["tspdc"] if not tau_max else \
            run_scenario(ts_system, paper, args.t_end, args.step, {}, args.max_wall)
        ref = figures(ref_run, paper)
        target = ref.get("peak_torque_Nm") if ref.get("completed") else None
        if target:
            try:
                r = bl.match_peak_r(target, params, q, alpha, log10_r=(-9.0, R_MAX_LOG10))
                how = f"tuned: LQR peak |tau_in| on the paper scenario = T-S peak {target:.4g} N.m (unsaturated)"
            except ValueError as e:
                r = 10.0 ** R_MAX_LOG10
                how = f"least-effort LQR tried (r = {r:g}): {e}"
                notes.append(f"LQR r: {how}")
            reached = bl.sampled_peak_torque(bl.linear_law(bl.lqr_gain(params, q, r, alpha)), params)
            if reached < (1 - TIE) * target:
                how = (f"at the sampled-loop stability limit: its peak {reached:.4g} N.m cannot reach the T-S "
                       f"peak {target:.4g} N.m with a stable loop at h = {args.step:g} s")
                notes.append(f"LQR r: {how}")
        else:
            r, how = bl.DEFAULT_R, f"default {bl.DEFAULT_R:g} (the T-S paper run did not complete)"
            notes.append(f"r not tuned: the T-S run on the paper scenario {ref['outcome']}")
    try:
        K = bl.lqr_gain(params, q, r, alpha)
    except ValueError as e:
        raise CLIError(f"LQR design failed: {e}") from None
    A, B = bl.nominal_linearization(params)
    poles = np.linalg.eigvals(A + B @ K[None, :])
    lqr_info = {"q": list(q), "r": r, "alpha": alpha, "r_choice": how, "target_peak_Nm": target,
                "K": K.tolist(), "nominal_poles_max_real": float(poles.real.max()),
                "sampled_loop_radius": bl.sampled_loop_radius(K, params, args.step)}
    if args.fmus and (Path(args.fmus) / LINEAR_FMU_NAME).is_file():
        lin_fmu = Path(args.fmus) / LINEAR_FMU_NAME
    else:
        lin_fmu = build_linear_controller(K, out / "fmus", {k: lqr_info[k] for k in ("q", "r", "alpha")})
        say(f"wrote {lin_fmu}")
    say(f"LQR: Q = diag({', '.join(f'{v:g}' for v in q)}), r = {r:.4g}, alpha = {alpha:g} 1/s ({how})")
    say(f"     K = [{', '.join(f'{v:.5g}' for v in K)}]")
    run_all("lqr", loop(lin_fmu), {**tau_max, **{gain_name(1, i + 1): float(k) for i, k in enumerate(K)}})

    report = finish()
    plot = plot_compare(results, scs, out / "compare.png")
    print()
    if design is not None:
        o = design["options"]
        print(f"T-S PDC: {design['structure']}, alpha = {o['alpha']:.4g} 1/s"
              + (f", mu = {o['mu']:g} N.m for x0 = paper's" if o.get("mu") is not None else ""))
    print(f"LQR:     Q = diag({', '.join(f'{v:g}' for v in q)}), r = {r:.4g}, alpha = {alpha:g} 1/s; {how}")
    print(f"h = {args.step:g} s, Gauss-Seidel, {args.t_end:g} s, "
          + (f"both saturated at |tau_in| <= {args.tau_max:g} N.m" if tau_max else "no torque saturation"))
    print()
    print(format_table(report))
    print(f"\nwrote {out / 'compare.json'}, {plot} and {2 * len(scs)} trajectory CSVs")
    return 0


def _clean(obj):
    """JSON-safe copy: non-finite floats become null."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def add_parser(subparsers) -> None:
    """Register ``compare`` on the subparsers of ``python -m cosim``."""
    from cosim.cli.main import add_design_arguments

    p = subparsers.add_parser(
        "compare", help="T-S PDC vs an LQR baseline on the paper's scenario and set-point steps",
        description="Co-simulate TSPDCController.fmu and LinearController.fmu (LQR at the nominal point "
        "Delta = 0, omega = 0; Q = I, the T-S decay rate alpha, r tuned so that its peak torque on the paper "
        "scenario equals the T-S one) with the same ArmPlant.fmu, Gauss-Seidel, on the paper's scenario (arm at "
        "2 deg -> 0) and set-point steps from rest. Prints settling time (2 % band), peak torque, peak arm "
        "velocity and energy side by side, and writes compare.json, compare.png and the trajectories into --out. "
        "A run that fails or diverges is reported in the table. Note: the T-S design's input bound mu and "
        "region containment are certified only for the paper's x(0); for the larger steps they do not hold.")
    g = p.add_argument_group("what to compare")
    g.add_argument("--fmus", metavar="DIR", help="use ArmPlant.fmu and TSPDCController.fmu (and LinearController.fmu "
                   "if present; its gains are set to the LQR's) from DIR instead of building them")
    g.add_argument("--design", metavar="FILE", help="build the T-S controller from this design file "
                   "(default: design it with the options below)")
    g.add_argument("--steps", default="30,90", metavar="DEG[,DEG...]",
                   help="set-point steps from rest, in degrees (default 30,90; '' for the paper scenario only)")
    g.add_argument("--tau-max", type=float, default=0.0,
                   help="saturate both controllers at |tau_in| <= TAU_MAX N.m (default 0 = none)")
    g.add_argument("--t-end", type=float, default=3.0, help="simulated time per run in s (default 3)")
    g.add_argument("--step", type=float, default=1e-3, help="communication step h in s (default 1e-3)")
    g.add_argument("--max-wall", type=float, default=120.0,
                   help="wall-time budget per run in s; a run exceeding it is stopped and reported (default 120)")
    g = p.add_argument_group("LQR baseline")
    g.add_argument("--lqr-q", metavar="Q1,...,Q6", help="diagonal of Q (default 1,1,1,1,1,1)")
    g.add_argument("--lqr-r", type=float, help="input weight r (default: tuned to the T-S peak torque "
                   "on the paper scenario)")
    g.add_argument("--lqr-alpha", type=float, help="prescribed degree of stability in 1/s "
                   "(default: the T-S design's alpha; 0 = plain LQR)")
    g = p.add_argument_group("output")
    g.add_argument("--out", default="results/compare", help="output folder (default results/compare)")
    g.add_argument("--quiet", action="store_true", help="print only the final table")
    add_design_arguments(p)
    p.set_defaults(func=cmd_compare)
