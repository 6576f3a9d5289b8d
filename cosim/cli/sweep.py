"""``python -m cosim sweep SPEC.toml --out DIR`` and ``python -m cosim optimize SPEC.toml --out DIR``.

The campaign itself is :mod:`cosim.campaign`; this module is its command line: options, the
messages, and :class:`~cosim.campaign.spec.CampaignError` as one ``error:`` line (exit 2).
"""

from __future__ import annotations

import sys
from pathlib import Path

from cosim.cli import validate
from cosim.cli.errors import CLIError


def _common(p) -> None:
    p.add_argument("spec", metavar="SPEC.toml", help="the campaign spec (docs/cosim.md, Campaigns)")
    p.add_argument("--out", required=True, metavar="DIR", help="campaign folder: results store, FMUs, report")
    p.add_argument("--workers", type=validate.positive_int, metavar="N",
                   help="local worker processes (default: one per CPU)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the cases on this Dask distributed scheduler instead of local processes")
    p.add_argument("--insecure", action="store_true",
                   help="allow a remote scheduler without TLS (tcp:// to a host other than this one)")
    p.add_argument("--python-fmus", action="store_true", help="run the pythonfmu pair instead of the native C pair")
    p.add_argument("--fmus", metavar="FOLDER", help="where the FMUs are built once and kept (default DIR/fmus; "
                   "campaigns may share one)")
    p.add_argument("--quiet", action="store_true", help="no progress bar, only the summary")


def add_parsers(subparsers) -> None:
    """Register ``sweep`` and ``optimize`` on the subparsers of ``python -m cosim``."""
    p = subparsers.add_parser(
        "sweep", help="robustness campaign: many co-simulations from a TOML spec, results in a SQLite store",
        description="Run every case of SPEC.toml (plant parameters, initial states, set-points, steps, orderings) "
        "that DIR has no result of, on local worker processes or a Dask cluster, committing each as it finishes; "
        "then write DIR/cases.csv, cases.parquet, report.md and plots. Run it again to resume.")
    _common(p)
    p.add_argument("--no-plots", action="store_true", help="write the tables and report.md only")
    p.set_defaults(func=cmd_sweep)
    p = subparsers.add_parser(
        "optimize", help="search region bounds, structure and design options by differential evolution",
        description="Minimize the worst settling time over the spec's tuning cases (peak torque limit and "
        "verified designs as penalties) with scipy's differential_evolution; compare the best design with the "
        "default on held-out cases.")
    _common(p)
    p.set_defaults(func=cmd_optimize)


def _spec(args):
    from cosim.campaign.spec import read_spec

    validate.writable_folder("--out", args.out)
    return read_spec(args.spec, "python" if args.python_fmus else None)


def cmd_sweep(args) -> int:
    """Run the missing cases, then write the report."""
    from cosim.campaign.executors import sweep
    from cosim.campaign.spec import CampaignError

    say = (lambda *a, **k: None) if args.quiet else print
    try:
        spec = _spec(args)
        outcome = sweep(spec, args.out, workers=args.workers, scheduler=args.scheduler, insecure=args.insecure,
                        say=say, progress=not args.quiet, fmus=_fmus(args))
        if outcome.interrupted:
            print(f"interrupted: {outcome.skipped + outcome.ran} of {outcome.total} cases are in {args.out}/"
                  f"campaign.sqlite; run the same command to resume", file=sys.stderr)
            return 130
        # the summary line is printed with --quiet too (it is what --quiet keeps)
        print(f"{outcome.total} cases: {outcome.skipped} already done, {outcome.ran} run now "
              f"({outcome.failed} failed) in {outcome.wall_s:.1f} s")
        names = write_sweep_report(spec, Path(args.out), plots=not args.no_plots, fmus=_fmus(args))
        say(f"wrote {', '.join(f'{args.out}/{n}' for n in names)}")
    except CampaignError as e:
        raise CLIError(str(e)) from None
    return 0


def _fmus(args) -> Path | None:
    if args.fmus is None:
        return None
    return validate.writable_folder("--fmus", args.fmus)


def write_sweep_report(spec, out: Path, plots: bool = True, fmus: Path | None = None) -> list[str]:
    """The report of ``out`` (the worst case that ran is re-run in this process for its trajectory)."""
    from cosim.campaign import report
    from cosim.campaign.executors import prepare
    from cosim.campaign.spec import make_cases
    from cosim.campaign.store import Store
    from cosim.campaign.worker import Worker

    db = Store(out, spec)
    try:
        rows = db.rows()
        params = db.params
    finally:
        db.close()
    trajectory = None
    ran = [r for r in rows if r["status"] == "ok"]
    if plots and ran:
        worst = report.worst(ran, 1)[0]
        case = next(c for c in make_cases(spec) if c.id == worst["id"])
        worker = Worker(prepare(spec, out, say=lambda *a: None, fmus=fmus))
        try:
            again = worker.run(case, trajectory=True)
        finally:
            worker.close()
        if again["status"] == "ok":
            trajectory = (case.id, again["columns"], again["rows"])
    return report.write_report(out, rows, params, spec.settling_max_s, spec.peak_torque_max_Nm,
                               title=str(spec.path.name), trajectory=trajectory, plots=plots)


def cmd_optimize(args) -> int:
    """Differential evolution over the design, then the held-out comparison."""
    from cosim.campaign.optimize import optimize
    from cosim.campaign.spec import CampaignError

    say = (lambda *a, **k: None) if args.quiet else print
    try:
        spec = _spec(args)
        summary = optimize(spec, Path(args.out), workers=args.workers, scheduler=args.scheduler,
                           insecure=args.insecure, say=say, fmus=_fmus(args))
    except CampaignError as e:
        raise CLIError(str(e)) from None
    print(summary)  # the summary, with --quiet too
    return 0
