"""The design options of the command line and "load a design or make one", written once.

Shared by ``design``, ``build``, ``run``, ``simulate`` and ``compare``. cvxpy is imported
only when a design is actually solved.
"""

from __future__ import annotations

import argparse
import time

from control_design import scenario
from controller_fmu.pdc import STRUCTURES
from cosim.cli.errors import CLIError
from cosim.cli.validate import design_options as check_design_options
from cosim.cli.validate import load_params, number_in, parse_x0


def make_design(args, progress=print):
    """Solve and verify the design the parsed design options ask for; ``(design, seconds)``."""
    Q, R = cost_weights(args)  # before cvxpy is imported: a bad weight is refused at once
    from control_design.conditions import DesignOptions
    from control_design.synthesis import max_alpha, solver_problem, synthesize
    from control_design.tsmodel import Region, build_ts_model

    params = load_params(args.params)
    check_design_options(args, params)  # fills the objective's defaults of --mu and the region first
    try:
        region = Region(args.delta_max, args.omega_max)
        options = DesignOptions(alpha=args.alpha, mu=None if args.mu == 0 else args.mu, x0=parse_x0(args.x0),
                                relaxed=args.relaxed, pole_radius=args.pole_radius,
                                contain_region=args.contain_region, objective=args.objective, Q=Q, R=R)
        t = time.perf_counter()
        ts = build_ts_model(params, args.structure, region)
        if getattr(args, "uncertain", None):  # the rules × the corners of the parameter box
            from control_design.uncertain import build_uncertain_model, parse_uncertain

            ts = build_uncertain_model(params, args.structure, region, parse_uncertain(args.uncertain, params))
            box = ", ".join(f"{n} +/-{100 * r:.3g} %" for n, r in ts.box.spreads)
            progress(f"certifying the parameter box {box} ({ts.n_corners} corners x {ts.n_rules} rules)")
    except ValueError as e:
        raise CLIError(str(e)) from None
    problem = solver_problem(args.solver)
    if problem:
        raise CLIError(f"--solver {args.solver}: {problem}")
    if args.max_alpha:
        def step(alpha, outcome):
            progress(f"  alpha = {alpha:8.4f} 1/s: {outcome}")
        progress(f"bisecting on alpha for {args.structure} ({options.describe()}) ...")
        design = max_alpha(ts, options, solver=args.solver, progress=step)
    else:
        design = synthesize(ts, options, solver=args.solver)
    return design, time.perf_counter() - t


#: Largest weight --Q / --R take (the LMIs are scaled by them; beyond, the numbers lose meaning).
WEIGHT_MAX = 1e9


def cost_weights(args) -> tuple[tuple[float, ...] | None, float | None]:
    """(Q diagonal, R) of --Q / --R, checked; (None, None) for the decay objective."""
    objective = getattr(args, "objective", "decay")
    q_text, r = getattr(args, "Q", None), getattr(args, "R", None)
    if objective != "cost":
        if q_text is not None or r is not None:
            raise CLIError("--Q and --R are weights of --objective cost")
        return None, None
    if q_text is None:
        Q = scenario.DEFAULT_COST_Q
    elif q_text in scenario.COST_Q_PRESETS:
        Q = scenario.COST_Q_PRESETS[q_text]
    else:
        try:
            Q = tuple(float(v) for v in q_text.split(","))
        except ValueError:
            Q = ()
        if len(Q) != 6:
            raise CLIError(f"--Q must be 6 comma-separated diagonal weights or one of "
                           f"{', '.join(scenario.COST_Q_PRESETS)}, got {q_text!r}")
    for q in Q:
        number_in("--Q entries", q, 0.0, WEIGHT_MAX, "(diagonal of Q, >= 0)")
    if not any(q > 0.0 for q in Q):
        raise CLIError("--Q must weight at least one state")
    R = scenario.DEFAULT_COST_R if r is None else r
    number_in("--R", R, 0.0, WEIGHT_MAX, "(input weight per (N.m)^2, > 0)", open_lo=True)
    return Q, R


def design_from_args(args, say=print):
    """The design of ``--design FILE`` (read and re-verified), or one made from the design options."""
    from control_design.design import load_design

    h = getattr(args, "certify_step", None)
    if h is not None:  # before the design is solved
        number_in("--certify-step", h, 1e-6, 1.0, "s")
    if getattr(args, "design", None):
        design = load_design(args.design)
    else:
        say(f"designing the controller ({args.structure}) ...")
        design, wall = make_design(args, progress=say)
        say(f"designed {design.ts.structure} ({design.options.describe()}): verified, "
            f"{design.verification.n_lmis} LMIs, solver {design.solver}, {wall:.2f} s")
    if h is not None:
        design = certify_for(design, h, getattr(args, "ordering", None) or "gauss-seidel", say)
    return design


def certify_for(design, h: float, ordering: str, say=print):
    """``design`` with the certificate of its sampled loop at step ``h`` (s) and ``ordering``
    (:func:`control_design.sampled.certify_sampled`, over every corner of a box design);
    DesignError (one line) when it cannot be had."""
    from dataclasses import replace

    from control_design.sampled import certify_sampled

    cert = certify_sampled(design, h, ordering)
    say(f"sampled loop certified at h = {h:g} s, {ordering}: rho = {cert.rho:.6g} per step "
        f"(decay {cert.decay:.4g} 1/s), solve {cert.solve_time_s:.2f} s")
    return replace(design, sampled=cert)


def add_design_arguments(p: argparse.ArgumentParser) -> None:
    """The design options, as an argument group of ``p``."""
    g = p.add_argument_group("design options")
    g.add_argument("--structure", choices=tuple(STRUCTURES), default=scenario.DEFAULT_STRUCTURE,
                   help="T-S structure: the paper's 16 rules (z1..z4) or 4 rules on K_gb, K_f "
                   f"(default {scenario.DEFAULT_STRUCTURE})")
    g.add_argument("--alpha", type=float, default=scenario.DEFAULT_ALPHA,
                   help=f"decay rate alpha in 1/s (default {scenario.DEFAULT_ALPHA:g})")
    g.add_argument("--max-alpha", action="store_true", help="find the largest feasible alpha by bisection")
    g.add_argument("--mu", type=float,
                   help="bound on |tau_in| in N.m for trajectories from x0; 0 = none "
                   f"(default {scenario.DEFAULT_MU:g}; {scenario.COST_MU:g} with --objective cost)")
    g.add_argument("--x0", help="initial state 'th_m,th_g,th_a,w_m,w_g,w_a' in rad, rad/s "
                   "(default: the paper's, arm at 2 deg)")
    g.add_argument("--relaxed", action="store_true", help="relaxed conditions of Tuan et al. (2001)")
    g.add_argument("--pole-radius", type=float, help="closed-loop poles inside |s| < R (1/s)")
    g.add_argument("--no-contain-region", dest="contain_region", action="store_false",
                   help="do not require the invariant ellipsoid to stay in the operating region")
    g.add_argument("--delta-max", type=float,
                   help="region bound on the gearbox deflection |theta_m - theta_g| in rad (default 2*pi; "
                   f"{scenario.COST_DELTA_MAX:g} with --objective cost)")
    g.add_argument("--omega-max", type=float,
                   help=f"region bound on the motor speed |omega_m| in rad/s (default {scenario.DEFAULT_OMEGA_MAX:g}; "
                   f"{scenario.COST_OMEGA_MAX:g} with --objective cost)")
    g.add_argument("--objective", choices=("decay", "cost"), default="decay",
                   help="decay: any design meeting alpha, mu and the region (default); cost: the guaranteed-cost "
                   "PDC, minimizing a certified bound on J = int(x'Qx + R tau^2) dt from x0")
    g.add_argument("--Q", help="cost: the 6 diagonal state weights 'q_th_m,q_th_g,q_th_a,q_w_m,q_w_g,q_w_a' or a "
                   f"preset ({', '.join(scenario.COST_Q_PRESETS)}; default fast = "
                   f"{','.join(f'{q:g}' for q in scenario.DEFAULT_COST_Q)})")
    g.add_argument("--R", type=float, help=f"cost: input weight per (N.m)^2 (default {scenario.DEFAULT_COST_R:g})")
    g.add_argument("--uncertain", metavar="NAME=PCT%,...",
                   help="certify every plant of a parameter box, e.g. J_arm=20%%,K_arm=20%% (+/- percent of the "
                   "nominal value; needs --structure reduced4): one P over the rules x the box corners")
    g.add_argument("--certify-step", type=float, metavar="H",
                   help="also certify the sampled loop at communication step H s (ZOH vertex models, the gains "
                   "fixed; the --ordering of the run, gauss-seidel where there is none) and record it in the "
                   "design; an error when it cannot be certified (default: off)")
    g.add_argument("--params", help="JSON file of plant parameters (name: value, SI units) overriding defaults")
    g.add_argument("--solver", default=scenario.DEFAULT_SOLVER,
                   help=f"cvxpy SDP solver (default {scenario.DEFAULT_SOLVER}; SCS for comparison)")


#: How long a build waits for another one into the same folder before it gives up (s).
BUILD_LOCK_WAIT_S = 300.0


def fmu_folder_lock(folder):
    """Hold the FMU folder while building into it: a concurrent build waits (up to
    :data:`BUILD_LOCK_WAIT_S`), then is refused with one line (``atomicio.files.LockBusy``)."""
    from atomicio.files import locked

    return locked(folder, f"the FMU folder {folder}", wait_s=BUILD_LOCK_WAIT_S)
