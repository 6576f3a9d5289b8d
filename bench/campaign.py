"""Campaign throughput: the issue's 200-case sweep (default controller, every plant parameter ±20 %,
3 s each, native FMU pair) with 1 and 2 local workers and on a 2-worker Dask LocalCluster, and the
per-case overhead against an in-process run of the same case, side by side in one run.

"simulation" is ``Result.loop_time_s`` of a plain :func:`cosim.master.loop.run` of the case in this
process, its rows kept as arrays (``blocks=``, as the workers keep them: the macro steps as the
master times them; the same with the rows as Python lists, and the run's wall time with loading,
are shown too);
"per case" is a sweep's wall time × its workers / cases (what each case cost a worker, start-up of
the pool, commits and all); "overhead" is per case − simulation, relative to the simulation. The
FMU build and the design are done once before and not counted (they are printed). The load average
is recorded: the figures are only as good as the machine was quiet.

    python -m bench.campaign [--cases N] [--no-cluster]
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from bench.common import table, write

SPEC = """[sweep]
cases = {cases}
seed = 14
t_end = 3.0
step = 1e-3

[parameters]
all = {{ percent = 20 }}

[criteria]
settling_max_s = 1.5
"""


def _sweep(spec, out: Path, fmus: Path, design: Path, **kw) -> tuple[float, float, list[dict]]:
    from cosim.campaign.executors import sweep
    from cosim.campaign.store import read_rows

    out.mkdir(parents=True)
    shutil.copy(design, out / "design.json")
    t = time.perf_counter()
    outcome = sweep(spec, out, progress=False, say=lambda *a: None, fmus=fmus, **kw)
    wall = time.perf_counter() - t
    assert outcome.ran == outcome.total, outcome
    # the steady state: after the first case came back (workers started, FMUs loaded)
    steady = (wall - outcome.first_row_s) / (outcome.ran - 1)
    return wall, steady, read_rows(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=200, help="cases of the sweep (default 200)")
    ap.add_argument("--sample", type=int, default=20, help="cases run in-process for the simulation time")
    ap.add_argument("--no-cluster", action="store_true", help="skip the Dask LocalCluster")
    args = ap.parse_args(argv)
    from cosim.campaign.executors import DaskExecutor, prepare
    from cosim.campaign.spec import make_cases, read_spec
    from cosim.campaign.worker import Worker
    from cosim.master.loop import run
    from cosim.master.system import System, connect_by_name

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        tmp = Path(tmp)
        (tmp / "spec.toml").write_text(SPEC.format(cases=args.cases))
        spec = read_spec(tmp / "spec.toml")
        cases = make_cases(spec)
        t = time.perf_counter()
        config = prepare(spec, tmp / "seed", say=lambda *a: None, fmus=tmp / "fmus")
        setup = time.perf_counter() - t
        design = tmp / "seed" / "design.json"

        # the simulation itself: plain master runs of the first cases, fresh FMUs each
        comps = {"controller": Path(config.controllers["paper16"]), "plant": Path(config.plant)}
        system = System(comps, connect_by_name(comps))
        loops, list_loops, walls = [], [], []
        for c in cases[:args.sample]:
            start = {"plant": {**c.params, **c.initial}}
            r = run(system, c.t_end, c.step, c.ordering, start_values=start)
            assert r.error is None
            list_loops.append(r.loop_time_s)
            walls.append(r.wall_time_s)
            r = run(system, c.t_end, c.step, c.ordering, start_values=start, blocks=[])
            loops.append(r.loop_time_s)
        sim = statistics.median(loops)
        worker = Worker(config)
        worker.run(cases[0])
        t = time.perf_counter()
        for c in cases[:args.sample]:
            worker.run(c)
        in_worker = (time.perf_counter() - t) / args.sample
        worker.close()

        results = {}
        w1, s1, rows1 = _sweep(spec, tmp / "w1", tmp / "fmus", design, workers=1)
        results["1 local worker"] = (w1, 1, s1)
        w2, s2, rows2 = _sweep(spec, tmp / "w2", tmp / "fmus", design, workers=2)
        results["2 local workers"] = (w2, 2, s2)
        if not args.no_cluster:
            from distributed import LocalCluster

            t = time.perf_counter()
            with LocalCluster(n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1,
                              dashboard_address=None, silence_logs=logging.CRITICAL) as cluster:
                start = time.perf_counter() - t
                ex = DaskExecutor(config, cluster=cluster)
                try:
                    wc, sc, rowsc = _sweep(spec, tmp / "dask", tmp / "fmus", design, executor=ex)
                finally:
                    ex.close()
            results[f"2-worker LocalCluster (+{start:.1f} s cluster start)"] = (wc, 2, sc)
            same = {r["id"]: r["settling_time_s"] for r in rowsc} == {r["id"]: r["settling_time_s"] for r in rows2}
        else:
            same = None
    load1 = os.getloadavg()
    n = len(cases)
    lines = [[name, f"{wall:.2f}", f"{n / wall:.1f}", f"{1e3 * wall * k / n:.2f}",
              f"{100 * (wall * k / n - sim) / sim:+.0f} %", f"{1e3 * steady * k:.2f}",
              f"{100 * (steady * k - sim) / sim:+.0f} %"] for name, (wall, k, steady) in results.items()]
    lines.append(["in-process worker (FMUs reused, no pool)", "-", f"{1 / in_worker:.1f}", f"{1e3 * in_worker:.2f}",
                  f"{100 * (in_worker - sim) / sim:+.0f} %", "-", "-"])
    lines.append(["in-process loop.run, rows as arrays: loop only", "-", "-", f"{1e3 * sim:.2f}",
                  "(the simulation)", "-", "-"])
    lines.append(["in-process loop.run, rows as lists: loop only / whole run", "-", "-",
                  f"{1e3 * statistics.median(list_loops):.2f} / {1e3 * statistics.median(walls):.2f}", "-", "-", "-"])
    print(f"{n} cases, every plant parameter +-20 %, 3 s at h = 1 ms, native pair; design + FMU build before: "
          f"{setup:.1f} s (not counted)")
    print(table(lines, ["executor", "wall [s]", "cases/s", "per case [ms]", "overhead", "steady per case [ms]",
                        "steady overhead"]))
    print("per case = wall x workers / cases; steady = the same after the first case came back (pool and FMUs "
          "started); overhead = per case vs the simulation")
    speedup = results["1 local worker"][0] / results["2 local workers"][0]
    steady_speedup = results["1 local worker"][2] / results["2 local workers"][2]
    print(f"speed-up 1 -> 2 local workers: {speedup:.2f}x wall, {steady_speedup:.2f}x steady (target >= 1.7x); "
          f"2 local workers: {w2:.1f} s for {n} cases (target <= 20 s)")
    if same is not None:
        print(f"LocalCluster settling times equal the local ones: {same}")
    settle = [r["settling_time_s"] for r in rows2 if r["status"] == "ok"]
    peaks = [r["peak_torque_Nm"] for r in rows2 if r["status"] == "ok"]
    print(f"{n} cases: {sum(s < 1.0 for s in settle)} settle in < 1.0 s, {sum(s < 1.5 for s in settle)} in < 1.5 s, "
          f"worst settling {max(settle):.3f} s, worst peak torque {max(peaks):.3f} N.m, "
          f"{sum(r['status'] != 'ok' for r in rows2)} failed")
    print(f"load average before / after: {load0[0]:.2f} / {load1[0]:.2f} on {os.cpu_count()} CPUs")
    write("campaign", {"cases": n, "setup_s": setup, "simulation_s": sim, "list_loop_s": statistics.median(list_loops),
                       "in_process_run_s": statistics.median(walls),
                       "in_worker_s": in_worker, "walls": {k: v[0] for k, v in results.items()},
                       "steady_per_case_s": {k: v[2] * v[1] for k, v in results.items()},
                       "speedup_1_to_2": speedup, "steady_speedup_1_to_2": steady_speedup, "cluster_equal": same,
                       "load": [load0, load1],
                       "table": {"settle_lt_1": sum(s < 1.0 for s in settle),
                                 "settle_lt_1_5": sum(s < 1.5 for s in settle),
                                 "worst_settling_s": max(settle), "worst_peak_Nm": max(peaks)}})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
