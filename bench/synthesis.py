"""Synthesis benchmark: problem construction, solve and verification, Clarabel vs SCS (and
CVXOPT if installed) on the very same problem, for reduced4 and paper16.

    python -m bench.synthesis [--repeat N] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import cvxpy as cp

from bench.common import table, write
from control_design import lmi
from control_design.conditions import DesignOptions
from control_design.errors import DesignError
from control_design.synthesis import max_alpha, solve_problem
from control_design.tsmodel import build_ts_model
from control_design.verify import verify_design

CASES = {"alpha=3": DesignOptions(alpha=3.0, mu=None, contain_region=False), "alpha=3, mu=10": DesignOptions()}


def onesolve_problem(ts, options, solver):
    t0 = time.perf_counter()
    lp = lmi.build_problem(ts, options, lmi.default_scaling(ts, options))
    t1 = time.perf_counter()
    status, margin, _ = solve_problem(lp, solver)
    t2 = time.perf_counter()
    verified, max_eig = False, float("nan")
    if lp.X.value is not None:
        P, K = lmi.unscale(lp)
        v = verify_design(ts, options, P, K)
        verified, max_eig = v.verified, v.max_eig
    t3 = time.perf_counter()
    return {"build_s": t1 - t0, "solve_s": t2 - t1, "verify_s": t3 - t2, "status": status,
            "verified": verified, "max_eig": max_eig}


def run(repeat: int, solvers: list[str], structures: list[str]) -> dict:
    out = {"solves": [], "max_alpha": [], "cli": None}
    for structure in structures:
        ts = build_ts_model(structure=structure)
        for case, options in CASES.items():
            for solver in solvers:
                runs = [onesolve_problem(ts, options, solver) for _ in range(repeat if solver == "CLARABEL" else 1)]
                med = {k: statistics.median(r[k] for r in runs) for k in ("build_s", "solve_s", "verify_s")}
                out["solves"].append({"structure": structure, "case": case, "solver": solver, **med,
                                      "total_s": sum(med.values()), "status": runs[-1]["status"],
                                      "verified": runs[-1]["verified"], "max_eig": runs[-1]["max_eig"],
                                      "runs": len(runs)})
        t = time.perf_counter()
        try:
            d = max_alpha(ts, DesignOptions())
            out["max_alpha"].append({"structure": structure, "mu": 10.0, "alpha": d.options.alpha,
                                     "wall_s": time.perf_counter() - t, "solve_s": d.solve_time_s})
        except DesignError as e:
            out["max_alpha"].append({"structure": structure, "error": str(e)})
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim", "design", "--out", "/tmp/bench_design.json"], check=True,
                   capture_output=True)
    out["cli"] = {"command": "python -m cosim design", "wall_s": time.perf_counter() - t}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="Clarabel runs per case (median); SCS runs once")
    ap.add_argument("--quick", action="store_true", help="Clarabel only")
    args = ap.parse_args(argv)
    solvers = ["CLARABEL"] + ([] if args.quick else ["SCS"] + (["CVXOPT"] if "CVXOPT" in cp.installed_solvers()
                                                                else []))
    fig = run(args.repeat, solvers, ["reduced4", "paper16"])
    clar = {(r["structure"], r["case"]): r["total_s"] for r in fig["solves"] if r["solver"] == "CLARABEL"}
    rows = [[r["structure"], r["case"], r["solver"], f"{r['build_s']:.3f}", f"{r['solve_s']:.3f}",
             f"{r['verify_s']:.3f}", f"{r['total_s']:.3f}", f"{r['total_s'] / clar[(r['structure'], r['case'])]:.1f}",
             r["status"], "yes" if r["verified"] else "NO", f"{r['max_eig']:.3g}"] for r in fig["solves"]]
    print(table(rows, ["structure", "case", "solver", "build s", "solve s", "verify s", "total s", "x Clarabel",
                       "status", "verified", "max eig 1/s"]))
    print()
    print(table([[m["structure"], m.get("mu"), f"{m.get('alpha', float('nan')):.3f}", f"{m.get('wall_s', 0):.2f}"]
                 for m in fig["max_alpha"]], ["structure", "mu N.m", "max alpha 1/s", "bisection wall s"]))
    print(f"\n{fig['cli']['command']}: {fig['cli']['wall_s']:.2f} s wall (process start, imports, design, write)")
    print(f"wrote {write('synthesis', fig)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
