"""Closed-loop containers against ``cosim run``: which container library and mode reproduces the
gauss-seidel loop, and what a 2 s run of ArmLoop.fmu costs.

Builds the default pair (Python plant, C plant, Python T–S controller) into a temporary folder,
wraps each pair in

* fmu-manipulation-toolbox, sequential (ArmLoop.fmu as ``cosim build --closed-loop`` makes it),
* fmu-manipulation-toolbox, parallel (its default mode),
* fmpy's container (``fmpy.container_fmu``), ``parallelDoStep`` False and True,

simulates each with fmpy over the paper's scenario and reports max |Δθ_arm| and the max over all
six states against our master (``cosim.master.loop.run``, the function ``cosim run`` runs in its
child process), gauss-seidel and jacobi, and where a run stopped.

    python -m bench.closed_loop [--repeat N]
"""

from __future__ import annotations

import argparse
import copy
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from bench.common import median_time, table, write
from control_design.scenario import PAPER_START, PAPER_STEP, PAPER_T_END, PAPER_X0
from plant_fmu.model import STATE_NAMES


def fmpy_container(plant: Path, controller: Path, out: Path, parallel: bool) -> Path:
    """The same loop with fmpy's container (0.1.0): controller then plant, same variables.

    Its writer copies a connection's variable type as is ("Real"), which its runtime refuses for
    FMI 2.0; the connectors are given the FMI 3 name ("Float64") it expects.
    """
    from fmpy import read_model_description
    from fmpy.container_fmu import Configuration
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component, Connection
    from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, ModelVariable, Unknown

    pmd, cmd = read_model_description(str(plant)), read_model_description(str(controller))
    pc, cc = Component("plant", plant, pmd), Component("controller", controller, cmd)
    pv, cv = {v.name: v for v in pmd.modelVariables}, {v.name: v for v in cmd.modelVariables}
    md = ModelDescription(fmiVersion="2.0", modelName="ArmLoopFmpy", instantiationToken=str(uuid.uuid4()),
                          coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=PAPER_STEP,
                                                    canHandleVariableCommunicationStepSize=True),
                          defaultExperiment=DefaultExperiment(startTime="0", stopTime=str(PAPER_T_END),
                                                              stepSize=str(PAPER_STEP)))
    mappings = {}

    def expose(comp, src, causality, variability, start=None):
        v = ModelVariable(name=src.name, type="Real", causality=causality, variability=variability)
        v.start, v.description = start, src.description
        md.modelVariables.append(v)
        mappings[v] = [(comp, src)]
        return v

    expose(cc, cv["theta_ref"], "input", "continuous", "0")
    for s, x in zip(STATE_NAMES, PAPER_X0):
        expose(pc, pv[f"{s}_0"], "parameter", "fixed", repr(x))
    outs = [expose(pc, pv[s], "output", "continuous") for s in STATE_NAMES]
    outs.append(expose(cc, cv["tau_in"], "output", "discrete"))
    for i, v in enumerate(md.modelVariables):
        v.valueReference = i
    for o in outs:
        u = Unknown(index=md.modelVariables.index(o) + 1, variable=o)
        md.outputs.append(u)
        md.initialUnknowns.append(u)

    def f64(v):
        w = copy.copy(v)
        w.type = "Float64"
        return w

    conns = [Connection(pc, [f64(pv[s]) for s in STATE_NAMES], cc, [f64(cv[s]) for s in STATE_NAMES]),
             Connection(cc, [f64(cv["tau_in"])], pc, [f64(pv["tau_in"])])]
    cfg = Configuration(parallelDoStep=parallel, modelDescription=md, components=[cc, pc], connections=conns,
                        variableMappings=mappings)
    unz = out.parent / f"{out.stem}_files"
    unz.mkdir()
    create_container_fmu(cfg, unz, out)
    return out


def step_loop(fmu: Path, t_end: float) -> tuple[np.ndarray, str | None]:
    """Rows [t, six states] of a container stepped at 1 ms by fmpy, until t_end or a failed doStep."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    folder = extract(str(fmu))
    s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="loop")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    refs = [vr[n] for n in STATE_NAMES]
    rows, stop = [[0.0, *s.getReal(refs)]], None
    for k in range(int(round(t_end / PAPER_STEP))):
        try:
            s.doStep(k * PAPER_STEP, PAPER_STEP)
        except Exception:  # noqa: BLE001 - a failed step ends the measured run
            stop = f"doStep failed at t = {k * PAPER_STEP:.3f} s"
            break
        rows.append([(k + 1) * PAPER_STEP, *s.getReal(refs)])
    try:
        s.terminate()
        s.freeInstance()
    except Exception:  # noqa: BLE001 - a container that failed may refuse to terminate
        pass
    return np.array(rows), stop


def master_run(plant: Path, controller: Path, ordering: str, t_end: float = PAPER_T_END):
    from cosim.master.loop import run
    from cosim.master.system import System, connect_by_name

    comps = {"controller": controller, "plant": plant}
    return run(System(comps, connect_by_name(comps), {c: dict(v) for c, v in PAPER_START.items()}), t_end,
               PAPER_STEP, ordering)


def compare(rows: np.ndarray, ref) -> dict:
    n = min(len(rows), ref.n_rows)
    states = np.column_stack([ref.column(f"plant.{s}")[:n] for s in STATE_NAMES])
    d = np.abs(rows[:n, 1:] - states)
    arm = d[:, STATE_NAMES.index("theta_arm")]
    over = np.flatnonzero(arm > 1e-12)
    return {"rows": n, "max_dtheta_arm_rad": float(arm.max()), "max_all_states": float(d.max()),
            "first_dtheta_arm_over_1e-12_s": float(rows[over[0], 0]) if over.size else None}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from fmpy import simulate_fmu

    from cosim.build.closed_loop import build_closed_loop

    with tempfile.TemporaryDirectory(prefix="bench_loop_") as tmp:
        d = Path(tmp)
        subprocess.run([sys.executable, "-m", "cosim", "build", "--out", str(d / "fmus"), "--c-plant"], check=True,
                       capture_output=True)
        controller = d / "fmus" / "TSPDCController.fmu"
        pairs = {"python plant": d / "fmus" / "ArmPlant.fmu", "C plant": d / "fmus" / "ArmPlantC.fmu"}
        rows, figures = [], {"modes": {}, "wall_2s": {}}
        for pair, plant in pairs.items():
            refs = {o: master_run(plant, controller, o) for o in ("gauss-seidel", "jacobi")}
            tag = pair.split()[0].lower()
            loops = {
                "toolbox sequential": build_closed_loop(plant, controller, d / f"seq_{tag}"),
                "toolbox parallel": build_closed_loop(plant, controller, d / f"par_{tag}", sequential=False),
                "fmpy parallelDoStep=False": fmpy_container(plant, controller, d / f"fmpy_seq_{tag}.fmu", False),
            }
            for mode, fmu in loops.items():
                got, stop = step_loop(fmu, PAPER_T_END)
                for ordering, ref in refs.items():
                    c = compare(got, ref)
                    c["stopped"] = stop
                    figures["modes"][f"{pair}, {mode} vs {ordering}"] = c
                    rows.append([pair, mode, ordering, f"{c['max_dtheta_arm_rad']:.3g}", f"{c['max_all_states']:.3g}",
                                 c["first_dtheta_arm_over_1e-12_s"], stop or f"ran to {PAPER_T_END:g} s"])
            # wall time of a 2 s run: ArmLoop under fmpy, our master in-process, and the cosim run command
            loop = loops["toolbox sequential"]
            walls = {
                "ArmLoop.fmu, fmpy.simulate_fmu": lambda loop=loop: simulate_fmu(
                    str(loop), stop_time=2.0, step_size=PAPER_STEP, output_interval=PAPER_STEP),
                "pair, cosim.master.loop.run (in process)": lambda plant=plant: master_run(
                    plant, controller, "gauss-seidel", 2.0),
                "pair, cosim run --t-end 2 (command)": lambda plant=plant: subprocess.run(
                    [sys.executable, "-m", "cosim", "run", "--plant", str(plant), "--controller", str(controller),
                     "--t-end", "2", "--out", str(d / "run"), "--quiet"], check=True, capture_output=True),
            }
            for what, fn in walls.items():
                med, _ = median_time(fn, args.repeat)
                figures["wall_2s"][f"{pair}: {what}"] = med
        print(table(rows, ["pair", "container", "vs cosim run", "max|dθa| rad", "max states", "first >1e-12 s",
                           "run"]))
        print()
        print(table([[k, f"{v:.3f}"] for k, v in figures["wall_2s"].items()], ["2 s run", "median wall s"]))
        # fmpy's parallel container aborts the process (a Rust panic), so it is tried in a child
        probe = subprocess.run([sys.executable, "-c", "import sys; from bench.closed_loop import fmpy_container, "
                                "step_loop; from pathlib import Path; f = fmpy_container(Path(sys.argv[1]), "
                                "Path(sys.argv[2]), Path(sys.argv[3]), True); print(step_loop(f, 0.01)[1])",
                                str(pairs["C plant"]), str(controller), str(d / "fmpy_par.fmu")],
                               capture_output=True, text=True)
        figures["fmpy parallelDoStep=True"] = (f"exit status {probe.returncode}"
                                               + (" (aborted: panic in the container)" if "panic" in probe.stderr
                                                  else ""))
        print(f"fmpy parallelDoStep=True: {figures['fmpy parallelDoStep=True']}")
    print(f"wrote {write('closed_loop', figures)}")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"({time.perf_counter() - t0:.0f} s)")
