"""End to end: ``make demo``'s main job, ``python -m cosim run`` (design, build both FMUs, co-simulate
the paper scenario in a child process, write trajectory.csv, summary.json and the plots), timed as
a subprocess from a warm environment (packages installed, bytecode compiled, files cached: one
untimed run first). Each run starts from an empty folder, so the FMUs are designed and built
every time, as on a fresh checkout. The phases are timed the same way, each as its own command:
``design``, ``build`` and ``run --no-build``.

    python -m bench.end_to_end [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import table, write

#: Target of the issue for `make demo` on a warm environment (s).
TARGET_S = 15.0


def _timed(args: list[str], cwd: Path) -> float:
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)
    wall = time.perf_counter() - t
    if done.returncode != 0:
        raise RuntimeError(f"python -m cosim {' '.join(args)} failed ({done.returncode}): {done.stderr.strip()}")
    return wall


def run(repeat: int) -> dict:
    commands = {
        "run (design + build + co-simulate + plots)": lambda d: ["run", "--quiet", "--fmus", str(d / "fmus"),
                                                                 "--out", str(d / "results")],
        "design": lambda d: ["design", "--out", str(d / "design.json")],
        "build": lambda d: ["build", "--design", str(d / "design.json"), "--out", str(d / "fmus")],
        "run --no-build (co-simulate + plots)": lambda d: ["run", "--quiet", "--no-build", "--fmus", str(d / "fmus"),
                                                           "--out", str(d / "results2")],
    }
    times: dict[str, list[float]] = {name: [] for name in commands}
    summary = None
    with tempfile.TemporaryDirectory(prefix="bench_e2e_") as tmp:
        warm = Path(tmp) / "warm"
        warm.mkdir()
        _timed(commands["run (design + build + co-simulate + plots)"](warm), warm)  # warm-up, not timed
        for k in range(repeat):
            folder = Path(tmp) / f"run{k}"
            folder.mkdir()
            for name, make in commands.items():  # design/build/run --no-build reuse each other's files
                times[name].append(_timed(make(folder), folder))
            summary = json.loads((folder / "results" / "summary.json").read_text())
    return {"commands": [{"command": f"python -m cosim {name}", "median_s": statistics.median(ts), "runs_s": ts}
                         for name, ts in times.items()],
            "co_simulation_wall_s": summary.get("wall_time_s") if summary else None, "target_s": TARGET_S}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="timed runs (median), default 5")
    args = ap.parse_args(argv)
    fig = run(args.repeat)
    print(table([[c["command"], f"{c['median_s']:.2f}", " ".join(f"{t:.2f}" for t in c["runs_s"])]
                 for c in fig["commands"]], ["command", "median s", "runs s"]))
    main_job = fig["commands"][0]["median_s"]
    print(f"\n`make demo` main job: {main_job:.2f} s (target <= {TARGET_S:g} s: "
          f"{'met' if main_job <= TARGET_S else 'missed'}); the co-simulation itself "
          f"(summary.json wall_time_s) {fig['co_simulation_wall_s']:.3f} s")
    print(f"wrote {write('end_to_end', fig)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
