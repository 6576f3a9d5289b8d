"""ArmLoop.fmu (cosim.build.closed_loop): one closed-loop FMU equal to ``cosim run``.

Each ArmLoop is simulated by fmpy (``simulate_fmu``, another master than ours) and compared with
the trajectory.csv of ``cosim run`` on the same pair: the paper's scenario, another initial state
(``--set`` vs the container's parameters), a set-point step (``--reference`` vs the container's
input). Three pairs: the Python plant and the C plant with the Python T–S controller, and both
C FMUs, whose ArmLoop is also run by a small C host (tests/native_host.c) in a process with no
Python at all.
"""

from __future__ import annotations

import csv
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from control_design.scenario import PAPER_STEP, PAPER_T_END, PAPER_X0
from cosim.build import BuildError
from cosim.build.closed_loop import build_closed_loop
from cosim.cli.main import main
from plant_fmu.model import STATE_NAMES

OUTPUTS = [*STATE_NAMES, "tau_in"]
#: The equality asked of ArmLoop against cosim run (rad, and the same bound on every state).
TOL = 1e-12


@pytest.fixture(scope="module")
def c_plant_path(tmp_path_factory, plant_path) -> Path:
    from cosim.build.native import build_c_plant

    return build_c_plant(tmp_path_factory.mktemp("c_plant"), python_fmu=plant_path)


@pytest.fixture(scope="module")
def c_controller_path(tmp_path_factory, controller_path, default_design) -> Path:
    from control_design.design import design_to_dict
    from cosim.build.native import build_c_controller

    return build_c_controller(design_to_dict(default_design), tmp_path_factory.mktemp("c_controller"),
                              python_fmu=controller_path)


@pytest.fixture(scope="module")
def pairs(plant_path, c_plant_path, controller_path, c_controller_path) -> dict[str, tuple[Path, Path]]:
    return {"python": (plant_path, controller_path), "c": (c_plant_path, controller_path),
            "all-c": (c_plant_path, c_controller_path)}


@pytest.fixture(scope="module")
def loops(tmp_path_factory, pairs) -> dict[str, Path]:
    return {name: build_closed_loop(plant, controller, tmp_path_factory.mktemp(f"loop_{name}"))
            for name, (plant, controller) in pairs.items()}


def cosim_run(tmp: Path, plant: Path, controller: Path, *extra: str) -> dict[str, np.ndarray]:
    """``cosim run`` on the pair: its trajectory.csv as columns."""
    out = tmp / "run"
    assert main(["run", "--plant", str(plant), "--controller", str(controller), "--out", str(out), "--quiet",
                 "--step-timeout", "0", *extra]) == 0
    with open(out / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, k] for k, name in enumerate(rows[0])}


def simulate(loop: Path, t_end: float, **kw) -> np.ndarray:
    return simulate_fmu(str(loop), stop_time=t_end, step_size=PAPER_STEP, output_interval=PAPER_STEP,
                        output=OUTPUTS, **kw)


def differences(loop_result, run: dict[str, np.ndarray]) -> dict[str, float]:
    """max |ArmLoop − cosim run| of each output over the run (same time grid asserted)."""
    assert len(loop_result) == len(run["time"])
    assert np.array_equal(loop_result["time"], run["time"])
    out = {s: float(np.max(np.abs(loop_result[s] - run[f"plant.{s}"]))) for s in STATE_NAMES}
    out["tau_in"] = float(np.max(np.abs(loop_result["tau_in"] - run["controller.tau_in"])))
    return out


# --------------------------------------------------------------------------- equal to cosim run


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory, pairs) -> dict[str, dict[str, np.ndarray]]:
    """``cosim run`` of the paper's scenario on each pair (once: a run's child process and plots cost seconds)."""
    return {name: cosim_run(tmp_path_factory.mktemp(f"run_{name}"), *pair) for name, pair in pairs.items()}


@pytest.mark.parametrize("pair", ["python", "c", "all-c"])
def test_armloop_equals_cosim_run_over_the_paper_scenario(pair, paper_runs, loops):
    run = paper_runs[pair]
    result = simulate(loops[pair], PAPER_T_END)  # the DefaultExperiment's scenario: x0 = PAPER_X0
    d = differences(result, run)
    assert max(d[s] for s in STATE_NAMES) <= TOL, d
    assert d["tau_in"] <= 1e-9, d  # N.m: the torque too, t = 0 included (the plant is initialized first)
    assert run["time"][-1] == pytest.approx(PAPER_T_END)
    # the scenario did something: the arm moved from 2 degrees towards 0
    assert result["theta_arm"][0] == pytest.approx(PAPER_X0[2]) and abs(result["theta_arm"][-1]) < 1e-3


def test_initial_state_parameters_and_theta_ref_input_match_cosim_run_set_and_reference(pairs, loops, tmp_path):
    """One run for both (each ``cosim run`` costs seconds): another x0 through the container's
    parameters vs ``--set plant.<state>_0``, and a set-point step through its input vs ``--reference``."""
    x0 = {"theta_arm_0": -0.05, "theta_gear_0": 0.01, "omega_arm_0": 0.2}
    ref = tmp_path / "reference.csv"
    ref.write_text("time,theta_ref\n0,0\n0.5,0.3\n")
    run = cosim_run(tmp_path, *pairs["c"], "--t-end", "1.5", "--reference", str(ref),
                    *[f"--set=plant.{k}={v!r}" for k, v in x0.items()])
    # a step at 0.5 s for fmpy: two rows at one time (fmpy takes the later one from that time on)
    step = np.array([(0.0, 0.0), (0.5, 0.0), (0.5, 0.3), (1.5, 0.3)], dtype=[("time", float), ("theta_ref", float)])
    result = simulate(loops["c"], 1.5, start_values=x0, input=step)
    d = differences(result, run)
    assert max(d[s] for s in STATE_NAMES) <= TOL, d
    assert result["theta_arm"][0] == x0["theta_arm_0"] and result["omega_arm"][0] == x0["omega_arm_0"]
    assert abs(result["theta_arm"][-1] - 0.3) < 0.05  # it followed the set-point
    no_step = simulate(loops["c"], 1.5, start_values=x0)
    k = int(round(0.5 / PAPER_STEP))  # the input acts from 0.5 s on, not before
    assert np.array_equal(no_step["theta_arm"][:k + 1], result["theta_arm"][:k + 1])
    assert np.max(np.abs(no_step["theta_arm"] - result["theta_arm"])) > 0.2
    paper = simulate(loops["c"], 0.5)
    assert np.max(np.abs(paper["theta_arm"] - result["theta_arm"][:k + 1])) > 1e-2  # the parameters acted


def test_other_communication_steps_sample_the_same_1ms_loop(paper_runs, loops):
    """The container keeps its own 1 ms step: at h = 2 ms the importer sees every other row."""
    run = paper_runs["c"]
    coarse = simulate_fmu(str(loops["c"]), stop_time=0.5, step_size=2e-3, output_interval=2e-3, output=OUTPUTS)
    assert len(coarse) == 251
    assert np.max(np.abs(coarse["theta_arm"] - run["plant.theta_arm"][:501:2])) <= TOL


# --------------------------------------------------------------------------- the FMU itself


@pytest.mark.parametrize("pair", ["python", "c"])
def test_interface_units_and_default_experiment(pair, loops, pairs):
    md = read_model_description(str(loops[pair]))
    by = {c: [v.name for v in md.modelVariables if v.causality == c] for c in ("input", "output", "parameter")}
    assert by["input"] == ["theta_ref"]
    assert by["output"] == OUTPUTS
    assert by["parameter"] == [f"{s}_0" for s in STATE_NAMES]
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["theta_ref"] == "rad" and units["tau_in"] == "N.m"
    assert [units[s] for s in STATE_NAMES] == [units[f"{s}_0"] for s in STATE_NAMES] == ["rad"] * 3 + ["rad/s"] * 3
    starts = [float(v.start) for v in md.modelVariables if v.causality == "parameter"]
    assert starts == list(PAPER_X0)
    exp = md.defaultExperiment
    assert (float(exp.startTime), float(exp.stopTime), float(exp.stepSize)) == (0.0, PAPER_T_END, PAPER_STEP)
    assert md.coSimulation.modelIdentifier == "ArmLoop"
    assert md.coSimulation.needsExecutionTool  # a Python controller inside: the host needs CPython
    with zipfile.ZipFile(loops[pair]) as z:
        names = z.namelist()
        config = z.read("resources/container.txt").decode()
    assert "binaries/linux64/ArmLoop.so" in names
    flags = config.splitlines()[config.splitlines().index("# Container flags <MT> <Profiling> <Sequential>") + 1]
    assert flags == "0 0 1"  # sequential, one thread
    plant_name = read_model_description(str(pairs[pair][0])).coSimulation.modelIdentifier
    order = config.split("# NB of embedded FMU's\n", 1)[1].splitlines()
    assert order[1].startswith("controller.fmu") and order[4].startswith("plant.fmu") and order[5] == plant_name


def test_fmpy_validate_and_cosim_check_pass(loops):
    from cosim.check.battery import FAIL, SKIP, run_checks

    for loop in loops.values():
        assert validate_fmu(str(loop)) == []
        results = {r.name: r for r in run_checks(loop)}
        assert not [r for r in results.values() if r.status == FAIL], results
        assert results["state"].status == SKIP  # the container cannot get or set its state


# --------------------------------------------------------------------------- errors and the command


def test_missing_fmu_is_one_line(controller_path, tmp_path):
    with pytest.raises(BuildError, match=r"^plant FMU .*nope.fmu: file not found$"):
        build_closed_loop(tmp_path / "nope.fmu", controller_path, tmp_path)


def test_fmus_in_swapped_roles_are_refused_and_the_old_loop_kept(plant_path, controller_path, loops, tmp_path):
    old = tmp_path / "ArmLoop.fmu"
    old.write_bytes(loops["c"].read_bytes())
    with pytest.raises(BuildError) as e:
        build_closed_loop(controller_path, plant_path, tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and "lacks the Real variables tau_in (input)" in msg and "theta_arm_0 (parameter)" in msg
    assert old.read_bytes() == loops["c"].read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ArmLoop.fmu"]  # no temporary file left


def test_not_an_fmu_is_one_line(controller_path, tmp_path):
    bad = tmp_path / "bad.fmu"
    bad.write_text("not a zip")
    with pytest.raises(BuildError, match=r"^plant FMU .*bad.fmu: cannot read its modelDescription.xml"):
        build_closed_loop(bad, controller_path, tmp_path)


def test_library_missing_is_one_line(plant_path, controller_path, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "fmu_manipulation_toolbox.container", None)  # import raises ImportError
    with pytest.raises(BuildError, match="needs fmu-manipulation-toolbox"):
        build_closed_loop(plant_path, controller_path, tmp_path)


def test_cli_build_closed_loop(default_design, tmp_path, capsys):
    from control_design.design import save_design

    design = tmp_path / "design.json"
    save_design(default_design, design)
    assert main(["build", "--design", str(design), "--out", str(tmp_path / "fmus"), "--closed-loop"]) == 0
    out = capsys.readouterr().out
    assert "ArmLoop.fmu (closed loop: TSPDCController.fmu then ArmPlant.fmu" in out
    assert validate_fmu(str(tmp_path / "fmus" / "ArmLoop.fmu")) == []


# --------------------------------------------------------------------------- no Python in the host


@pytest.fixture(scope="module")
def native_host(tmp_path_factory) -> Path:
    """tests/native_host.c compiled: a C program that loads an FMU binary with dlopen and steps it."""
    import shutil
    import subprocess

    from cosim.build.native import fmi_include_dir

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    exe = tmp_path_factory.mktemp("host") / "fmi2_host"
    subprocess.run([cc, "-O2", "-I", str(fmi_include_dir()), str(Path(__file__).parent / "native_host.c"),
                    "-o", str(exe), "-ldl"], check=True)
    return exe


def test_all_c_armloop_runs_in_a_c_host_without_python(native_host, loops, paper_runs, tmp_path):
    """The all-C ArmLoop needs no Python: no libpython among its binaries' dependencies, and a C
    process started with an empty environment runs the paper's scenario equal to cosim run."""
    import subprocess

    if not sys.platform.startswith("linux"):
        pytest.skip("the host uses dlopen and a linux64 binary")
    loop = loops["all-c"]
    md = read_model_description(str(loop))
    assert md.coSimulation.needsExecutionTool in (False, "false", None)
    folder = tmp_path / "unzipped"
    with zipfile.ZipFile(loop) as z:
        z.extractall(folder)
    binaries = sorted(folder.rglob("*.so"))
    assert len(binaries) == 3  # the container and the two FMUs inside it
    for binary in binaries:
        needed = subprocess.run(["ldd", str(binary)], capture_output=True, text=True).stdout
        assert "python" not in needed.lower(), (binary.name, needed)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    args = [str(native_host), str(folder / "binaries" / "linux64" / "ArmLoop.so"), (folder / "resources").as_uri(),
            md.guid, repr(PAPER_STEP), str(round(PAPER_T_END / PAPER_STEP))]
    for name in OUTPUTS:
        args += ["o", str(vr[name])]
    done = subprocess.run(args, capture_output=True, text=True, env={}, timeout=60)
    assert done.returncode == 0, done.stderr
    rows = np.array([line.split(",") for line in done.stdout.split()], dtype=float)
    run = paper_runs["all-c"]
    assert np.array_equal(rows[:, 0], run["time"])
    for k, name in enumerate(STATE_NAMES, start=1):
        assert np.max(np.abs(rows[:, k] - run[f"plant.{name}"])) <= TOL, name
    assert np.max(np.abs(rows[:, -1] - run["controller.tau_in"])) <= 1e-9
