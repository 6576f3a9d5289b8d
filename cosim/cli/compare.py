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

The scenarios and their runs are :mod:`cosim.analysis.scenarios`, the certificate check
:mod:`cosim.analysis.certificate`, the table and plot :mod:`cosim.analysis.report`. Writes into
``--out`` (default results/compare): compare.json, compare.png (arm angle and
torque of both controllers per scenario) and one trajectory CSV per run.
"""

from __future__ import annotations

import math
from pathlib import Path

from cosim.cli import validate
from cosim.cli.design_args import add_design_arguments, design_from_args, fmu_folder_lock
from cosim.cli.errors import CLIError

#: Largest input weight r tried when matching the T-S peak torque (10**R_MAX_LOG10).
R_MAX_LOG10 = 4.0


def _floats(text: str, what: str, n: int | None = None) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise CLIError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not values or (n is not None and len(values) != n) or not all(math.isfinite(v) for v in values):
        raise CLIError(f"{what} must be {n or 'one or more'} finite comma-separated numbers, got {text!r}")
    return values


def _controller_fmus(args, out: Path, say) -> tuple[Path, Path, dict | None]:
    """(plant, T–S controller, its design dict) as requested: --fmus, --design or built defaults."""
    from control_design.design import design_to_dict
    from cosim.build.pythonfmus import build_controller, build_plant, bundled_design

    fmu_dir = out / "fmus"
    build_ts = args.design or not args.fmus
    design = design_from_args(args, say) if build_ts else None  # a bad design file fails before any build
    if args.fmus:
        plant = Path(args.fmus) / "ArmPlant.fmu"
        if not plant.is_file():
            raise CLIError(f"--fmus {args.fmus}: no ArmPlant.fmu there")
    else:
        with fmu_folder_lock(fmu_dir):
            plant = build_plant(fmu_dir)
        say(f"wrote {plant}")
    if build_ts:
        with fmu_folder_lock(fmu_dir):
            ts_fmu = build_controller(design_to_dict(design), fmu_dir)
        say(f"wrote {ts_fmu}")
    else:
        ts_fmu = Path(args.fmus) / "TSPDCController.fmu"
        if not ts_fmu.is_file():
            raise CLIError(f"--fmus {args.fmus}: no TSPDCController.fmu there")
    return plant, ts_fmu, bundled_design(ts_fmu)


def cmd_compare(args) -> int:
    """Run both controllers on every scenario; print the table, write compare.json/png and CSVs.

    Returns 0 when the comparison was made (whatever its outcome, failed runs included);
    expected problems with the request raise CLIError (one ``error:`` line, exit 2).
    """
    import json
    import tempfile

    import numpy as np

    from atomicio.files import atomic_write_text
    from control_design import lqr
    from controller_fmu.interface import gain_name
    from cosim.analysis.certificate import guarantee
    from cosim.analysis.report import CONTROLLERS, TIE, format_table, json_safe, plot_compare
    from cosim.analysis.scenarios import DIVERGED_ANGLE, DIVERGED_SPEED, figures, run_scenario, scenarios
    from cosim.build.pythonfmus import LINEAR_FMU_NAME, build_linear_controller
    from cosim.master.system import System, check_system, connect_by_name, loop_problem
    from plant_fmu.model import ArmParams

    say = (lambda *a, **k: None) if args.quiet else print
    validate.steps(args.step, args.t_end)
    validate.number_in("--tau-max", args.tau_max, 0.0, validate.MU_RANGE[1], "N.m (0 = none)")
    validate.number_in("--max-wall", args.max_wall, 0.0, 1e6, "s", open_lo=True)
    if args.lqr_alpha is not None:
        validate.number_in("--lqr-alpha", args.lqr_alpha, 0.0, validate.ALPHA_MAX, "1/s")
    if args.lqr_r is not None:
        validate.number_in("--lqr-r", args.lqr_r, 0.0, 1e12, "1/(N.m)^2", open_lo=True)
    steps = _floats(args.steps, "--steps") if args.steps.strip() else ()
    for deg in steps:
        validate.number_in("--steps entries", deg, -3600.0, 3600.0, "deg")
    q = _floats(args.lqr_q, "--lqr-q", 6) if args.lqr_q else lqr.DEFAULT_Q
    for v in q:
        validate.number_in("--lqr-q weights", v, 0.0, 1e12)
    validate.writable_folder("--out", args.out)
    if args.fmus and not args.design:  # no design is made, so nothing else checks the design options
        validate.design_options(args)
    scs = scenarios(steps)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CLIError(f"cannot create {out}: {e.strerror or e}") from None

    plant, ts_fmu, design = _controller_fmus(args, out, say)
    params = ArmParams(**design["params"]) if design else ArmParams()
    alpha = args.lqr_alpha if args.lqr_alpha is not None else \
        float(design["options"]["alpha"]) if design else lqr.DEFAULT_ALPHA
    tau_max = {"tau_max": args.tau_max} if args.tau_max > 0 else {}

    def loop(controller: Path) -> System:
        """The pair connected by name; refused (one error line) for an unsafe or unusable FMU, or
        when the names leave a connection of the loop out."""
        comps = {"controller": controller, "plant": plant}
        problems = check_system(System(comps, ()))  # the FMUs themselves, before their variables are read
        system = System(comps, connect_by_name(comps)) if not problems else None
        problems = problems or check_system(system)
        if problems:
            raise CLIError("cannot run this system: " + "; ".join(problems))
        open_loop = loop_problem(system)
        if open_loop:
            raise CLIError(f"plant {plant} with controller {controller}: {open_loop}")
        return system

    results: dict[str, dict] = {sc.name: {} for sc in scs}
    notes: list[str] = []
    lqr_info: dict | None = None
    lin_fmu: Path | None = None

    def finish() -> dict:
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
            "partial": False,  # kept for readers of format 1: every run now ends in its own process
        }
        for sc in scs:
            entry = {"name": sc.name, "label": sc.label, "theta_arm_0_rad": sc.theta_arm_0,
                     "theta_ref_rad": sc.theta_ref, "ts_guarantee": guarantee(design, sc), "controllers": {}}
            for key in CONTROLLERS:
                if key not in results[sc.name]:
                    continue
                fig = figures(results[sc.name][key], sc)
                if trajectory(sc.name, key).is_file():
                    fig["trajectory"] = trajectory(sc.name, key).name
                entry["controllers"][key] = fig
            report["scenarios"].append(entry)
        atomic_write_text(out / "compare.json", json.dumps(json_safe(report), indent=2) + "\n")
        return report

    def trajectory(scenario: str, key: str) -> Path:
        return out / f"{scenario}_{key}.csv"

    def run_all(key: str, system: System, values: dict) -> None:
        for sc in scs:
            res = run_scenario(system, sc, args.t_end, args.step, values, args.max_wall, trajectory(sc.name, key))
            results[sc.name][key] = res
            say(f"  {sc.label:<24} {CONTROLLERS[key]:<8} {figures(res, sc)['outcome']}")

    say(f"co-simulating {len(scs)} scenarios, {args.t_end:g} s at h = {args.step:g} s, Gauss-Seidel"
        + (f", |tau_in| <= {args.tau_max:g} N.m" if tau_max else ""))
    ts_system = loop(ts_fmu)
    run_all("tspdc", ts_system, tau_max)

    # -- the LQR: r matched to the T-S peak torque on the paper scenario (unsaturated) --------
    if args.lqr_r is not None:
        r, target, how = args.lqr_r, None, "given (--lqr-r)"
    else:
        paper = scs[0]
        if not tau_max:
            ref_run = results[paper.name]["tspdc"]
        else:
            with tempfile.TemporaryDirectory(prefix="compare_") as tmp:
                ref_run = run_scenario(ts_system, paper, args.t_end, args.step, {}, args.max_wall,
                                       Path(tmp) / "unsaturated.csv")
        ref = figures(ref_run, paper)
        target = ref.get("peak_torque_Nm") if ref.get("completed") else None
        if target:
            try:
                r = lqr.match_peak_r(target, params, q, alpha, log10_r=(-9.0, R_MAX_LOG10))
                how = f"tuned: LQR peak |tau_in| on the paper scenario = T-S peak {target:.4g} N.m (unsaturated)"
            except ValueError as e:
                r = 10.0 ** R_MAX_LOG10
                how = f"least-effort LQR tried (r = {r:g}): {e}"
                notes.append(f"LQR r: {how}")
            reached = lqr.sampled_peak_torque(lqr.linear_law(lqr.lqr_gain(params, q, r, alpha)), params)
            if reached < (1 - TIE) * target:
                how = (f"at the sampled-loop stability limit: its peak {reached:.4g} N.m cannot reach the T-S "
                       f"peak {target:.4g} N.m with a stable loop at h = {args.step:g} s")
                notes.append(f"LQR r: {how}")
        else:
            r, how = lqr.DEFAULT_R, f"default {lqr.DEFAULT_R:g} (the T-S paper run did not complete)"
            notes.append(f"r not tuned: the T-S run on the paper scenario {ref['outcome']}")
    try:
        K = lqr.lqr_gain(params, q, r, alpha)
    except ValueError as e:
        raise CLIError(f"LQR design failed: {e}") from None
    A, B = lqr.nominal_linearization(params)
    poles = np.linalg.eigvals(A + B @ K[None, :])
    lqr_info = {"q": list(q), "r": r, "alpha": alpha, "r_choice": how, "target_peak_Nm": target,
                "K": K.tolist(), "nominal_poles_max_real": float(poles.real.max()),
                "sampled_loop_radius": lqr.sampled_loop_radius(K, params, args.step)}
    if args.fmus and (Path(args.fmus) / LINEAR_FMU_NAME).is_file():
        lin_fmu = Path(args.fmus) / LINEAR_FMU_NAME
    else:
        with fmu_folder_lock(out / "fmus"):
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


def add_parser(subparsers) -> None:
    """Register ``compare`` on the subparsers of ``python -m cosim``."""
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
