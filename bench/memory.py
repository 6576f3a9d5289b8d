"""Peak memory of a long ``python -m cosim run``: 600 s of the paper scenario at h = 1 ms (600 001
rows) with the C plant (ArmPlantC.fmu) and the Python controller, against the issue's target of
300 MB for the parent and the co-simulation child together.

The FMUs are built first (``python -m cosim build --c-plant``, not measured). The run is
``python -m cosim run --no-build --plant ArmPlantC.fmu …`` in a fresh process that reports, at
its end, its own peak RSS (``getrusage(RUSAGE_SELF)``: the parent, from start-up to the plots) and
its children's (``RUSAGE_CHILDREN``: the largest of them, the co-simulation child). The sum of
the two peaks bounds the total from above; the largest total seen by polling /proc (parent +
child at the same moment, every 0.1 s) is printed beside it.

    python -m bench.memory [--t-end S] [--step H] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from atomicio.files import atomic_write_text
from bench.common import RESULTS, machine, table

#: The issue's target for parent + child (MB).
TARGET_MB = 300.0

_WRAPPER = """
import json, resource, sys
from cosim.cli.main import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "self_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "children_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}), file=sys.stderr)
"""


def _rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(stat.parent.name))
        except (OSError, ValueError, IndexError):
            continue
    return out


def measure(folder: Path, t_end: float, step: float) -> dict:
    fmus = folder / "fmus"
    done = subprocess.run([sys.executable, "-m", "cosim", "build", "--c-plant", "--out", str(fmus)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"python -m cosim build --c-plant failed: {done.stderr.strip()}")
    args = ["run", "--no-build", "--quiet", "--fmus", str(fmus), "--plant", str(fmus / "ArmPlantC.fmu"),
            "--out", str(folder / "results"), "--t-end", f"{t_end:g}", "--step", f"{step:g}"]
    wall = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _WRAPPER, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    polled = 0
    while proc.poll() is None:
        polled = max(polled, _rss_kb(proc.pid) + sum(_rss_kb(c) for c in _children(proc.pid)))
        time.sleep(0.1)
    out, err = proc.communicate()
    wall = time.perf_counter() - wall
    lines = [line for line in err.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"python -m cosim {' '.join(args)} failed ({proc.returncode}): {err.strip()}")
    usage = json.loads(lines[-1])
    if usage["rc"] != 0:
        raise RuntimeError(f"python -m cosim {' '.join(args)} exited with {usage['rc']}: {err.strip()}")
    summary = json.loads((folder / "results" / "summary.json").read_text())
    csv_mb = (folder / "results" / "trajectory.csv").stat().st_size / 2**20
    parent, child = usage["self_kb"] / 1024, usage["children_kb"] / 1024
    return {"command": "python -m cosim " + " ".join(args), "t_end_s": t_end, "step_s": step,
            "rows": summary["steps"] + 1, "trajectory_csv_MB": csv_mb, "wall_s": wall,
            "co_simulation_wall_s": summary["wall_time_s"],
            "parent_peak_MB": parent, "child_peak_MB": child, "sum_of_peaks_MB": parent + child,
            "polled_peak_total_MB": polled / 1024, "target_MB": TARGET_MB}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--t-end", type=float, default=600.0, help="simulated time in s (default 600)")
    ap.add_argument("--step", type=float, default=1e-3, help="communication step in s (default 1e-3)")
    ap.add_argument("--keep", metavar="DIR", help="build and run in DIR (kept) instead of a temporary folder")
    args = ap.parse_args(argv)
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
        fig = measure(Path(args.keep), args.t_end, args.step)
    else:
        with tempfile.TemporaryDirectory(prefix="bench_memory_") as tmp:
            fig = measure(Path(tmp), args.t_end, args.step)
    print(fig["command"])
    print(f"{fig['rows']} rows, trajectory.csv {fig['trajectory_csv_MB']:.0f} MB, {fig['wall_s']:.1f} s "
          f"(co-simulation {fig['co_simulation_wall_s']:.1f} s)\n")
    print(table([["parent (python -m cosim run)", f"{fig['parent_peak_MB']:.0f}", ""],
                 ["child (the master and the FMUs)", f"{fig['child_peak_MB']:.0f}", ""],
                 ["parent + child (sum of the peaks)", f"{fig['sum_of_peaks_MB']:.0f}", f"{TARGET_MB:g}"],
                 ["parent + child (polled, same moment)", f"{fig['polled_peak_total_MB']:.0f}", f"{TARGET_MB:g}"]],
                ["process", "peak RSS MB", "target MB"]))
    met = fig["sum_of_peaks_MB"] < TARGET_MB
    print(f"\ntarget {'met' if met else 'missed'}: {fig['sum_of_peaks_MB']:.0f} MB "
          f"{'<' if met else '>='} {TARGET_MB:g} MB")
    RESULTS.mkdir(exist_ok=True)
    path = atomic_write_text(RESULTS / "memory.json",
                             json.dumps({"benchmark": "memory", "machine": machine(), **fig}, indent=2) + "\n")
    print(f"wrote {path}")
    return 0 if met else 1


if __name__ == "__main__":
    raise SystemExit(main())
