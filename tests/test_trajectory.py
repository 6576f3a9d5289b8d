"""trajectory.csv as other tools read it: its columns, its row convention against fmpy's
simulate_fmu of the same FMUs, --output, --output-interval, Booleans, and --no-build."""

from __future__ import annotations

import csv
import hashlib
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.master import trajectory
from cosim.master.loop import Schedule, run
from cosim.master.system import ARM_STATES, System, connect_by_name

H, T_END = 1e-3, 0.3
PAPER = {"plant": {"theta_arm_0": math.radians(2.0)}}


def cosim_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def read(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def as_array(path: Path) -> tuple[list[str], np.ndarray]:
    header, rows = read(path)
    return header, np.array([[float(v) for v in r] for r in rows])


@pytest.fixture(scope="module")
def pair(fmu_dir) -> System:
    comps = {"controller": fmu_dir / "TSPDCController.fmu", "plant": fmu_dir / "ArmPlant.fmu"}
    return System(comps, connect_by_name(comps))


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory):
    """trajectory.csv of `cosim run` (paper scenario, 0.3 s) under both orderings."""
    out = {}
    for ordering, h in (("gauss-seidel", H), ("jacobi", 5e-4)):
        folder = tmp_path_factory.mktemp(ordering)
        r = cosim_cli("run", "--fmus", fmu_dir, "--no-build", "--out", folder, "--t-end", T_END, "--step", h,
                      "--ordering", ordering, "--quiet", cwd=folder)
        assert r.returncode == 0, r.stderr
        out[ordering] = folder / "trajectory.csv"
    return out


def test_the_master_columns_are_known_before_the_run(pair):
    schedule = Schedule((0.0,), ("controller.theta_ref",), ((0.0,),))
    result = run(pair, 2 * H, H, start_values=PAPER, schedule=schedule)
    assert trajectory.master_columns(pair, schedule.targets) == result.columns


def test_gauss_seidel_columns_one_per_signal(runs):
    header, rows = read(runs["gauss-seidel"])
    assert header[0] == "time" and len(set(header)) == len(header)
    assert "plant.tau_in" not in header  # the held torque is controller.tau_in's column
    states = [f"controller.{s}" for s in ARM_STATES]  # what the controller was fed: not the plant's row
    assert set(states + [f"plant.{s}" for s in ARM_STATES] + ["controller.tau_in", "controller.in_region"]) \
        <= set(header)
    region = header.index("controller.in_region")
    assert {r[region] for r in rows} == {"1"}  # a Boolean written 0/1, not 1.0 or True
    _, data = as_array(runs["gauss-seidel"])
    col = {n: data[:, header.index(n)] for n in header}
    for s in ARM_STATES:  # the controller computed step k from x(t_k): recorded at row k+1
        np.testing.assert_array_equal(col[f"controller.{s}"][1:], col[f"plant.{s}"][:-1])
        assert col[f"controller.{s}"][0] == col[f"plant.{s}"][0]


def test_jacobi_keeps_the_delayed_torque_input(runs):
    header, data = as_array(runs["jacobi"])
    col = {n: data[:, header.index(n)] for n in header}
    # Jacobi: the plant holds over [t_k, t_k+h] the controller's output read at t_k
    np.testing.assert_array_equal(col["plant.tau_in"][1:], col["controller.tau_in"][:-1])
    assert np.abs(col["plant.tau_in"] - col["controller.tau_in"]).max() > 0.1


def test_rows_match_fmpy_simulate_fmu_of_each_fmu_fed_from_a_file(runs, fmu_dir):
    """Each FMU alone under fmpy's simulate_fmu, its inputs from a table made of our trajectory,
    records the same values at the same rows: outputs, and inputs (the torque held by the plant)."""
    from fmpy import simulate_fmu

    header, data = as_array(runs["gauss-seidel"])
    col = {n: data[:, header.index(n)] for n in header}
    t = col["time"]
    n = len(t) - 1
    # the controller, fed at t_k the plant state read at t_k
    table = np.zeros(n + 1, dtype=[("time", float)] + [(s, float) for s in ARM_STATES])
    table["time"] = t
    for s in ARM_STATES:
        table[s] = col[f"plant.{s}"]
    ctrl = simulate_fmu(str(fmu_dir / "TSPDCController.fmu"), start_time=0.0, stop_time=T_END, step_size=H,
                        output_interval=H, input=table, output=["tau_in", "in_region", *ARM_STATES])
    assert len(ctrl) == n + 1 and np.array_equal(ctrl["time"], t)
    d_tau = np.abs(ctrl["tau_in"] - col["controller.tau_in"]).max()
    d_in = max(np.abs(ctrl[s] - col[f"controller.{s}"]).max() for s in ARM_STATES)
    np.testing.assert_array_equal(ctrl["in_region"].astype(float), col["controller.in_region"])
    # the plant, fed at t_k the torque of the step [t_k, t_k+h]: our row k+1
    tau = np.zeros(n, dtype=[("time", float), ("tau_in", float)])
    tau["time"], tau["tau_in"] = t[:-1], col["controller.tau_in"][1:]
    plant = simulate_fmu(str(fmu_dir / "ArmPlant.fmu"), start_time=0.0, stop_time=T_END, step_size=H,
                         output_interval=H, input=tau, start_values={"theta_arm_0": math.radians(2.0)},
                         output=["tau_in", *ARM_STATES])
    assert len(plant) == n + 1
    d_held = np.abs(plant["tau_in"] - col["controller.tau_in"]).max()
    d_state = max(np.abs(plant[s] - col[f"plant.{s}"]).max() for s in ARM_STATES)
    print(f"\nfmpy simulate_fmu vs trajectory.csv, {n} steps, max |difference|: controller tau_in {d_tau:.3g}, "
          f"its inputs {d_in:.3g}; plant held tau_in {d_held:.3g}, its states {d_state:.3g}")
    assert d_tau == d_in == d_held == 0.0
    # fmpy steps by (k+1)·h − k·h, not h: the plant's integration differs in the last bits only
    assert d_state < 1e-12
    # the alignment matters: one row off would be far from it
    assert np.abs(plant["tau_in"][1:] - col["controller.tau_in"][:-1]).max() > 1.0


def test_output_and_output_interval(runs, fmu_dir, tmp_path):
    out = tmp_path / "o"
    r = cosim_cli("run", "--fmus", fmu_dir, "--no-build", "--out", out, "--t-end", 0.1, "--quiet",
                  "--output", "theta_arm", "controller.tau_in", "in_region", "--output-interval", 0.03, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    header, rows = read(out / "trajectory.csv")
    assert header == ["time", "plant.theta_arm", "controller.tau_in", "controller.in_region"]
    assert [float(r[0]) for r in rows] == pytest.approx([0.0, 0.03, 0.06, 0.09, 0.1], abs=1e-12)  # and t_end
    full_header, full = read(runs["gauss-seidel"])
    by_time = {r[0]: r for r in full}
    for r in rows:  # the same rows as the full trajectory's (one run of 0.3 s, one of 0.1 s)
        assert r[1:] == [by_time[r[0]][full_header.index(c)] for c in header[1:]]
    assert (out / "weights.png").exists()  # the plots use every step, whatever is written


@pytest.mark.parametrize("args, fragment", [
    (["--output", "theta_amr"], "close matches: theta_arm"),
    (["--output", "plant.tau_in"], "it equals controller.tau_in"),
    (["--output", "theta_arm", "nothing_like_it"], "no such variable"),
    (["--output-interval", "0.0015"], "whole multiple of --step 0.001"),
    (["--output-interval", "0"], "--output-interval must be in"),
])
def test_bad_output_requests_are_one_line_errors(fmu_dir, tmp_path, args, fragment):
    r = cosim_cli("run", "--fmus", fmu_dir, "--no-build", "--out", tmp_path / "o", "--t-end", 0.01, *args,
                  cwd=tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert fragment in lines[0]
    assert not (tmp_path / "o" / "trajectory.csv").exists()


def _tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}


def test_no_build_writes_nothing_under_fmus(fmu_dir, tmp_path):
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for name in ("ArmPlant.fmu", "TSPDCController.fmu"):
        shutil.copy(fmu_dir / name, fmus)
    before = _tree(fmus)
    r = cosim_cli("run", "--fmus", fmus, "--no-build", "--out", tmp_path / "o", "--t-end", 0.01, "--quiet",
                  cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert _tree(fmus) == before and (tmp_path / "o" / "trajectory.csv").exists()


def test_a_dropped_input_that_differs_from_its_source_is_kept():
    """The rule is checked on the data: an input that does not equal its source keeps its column."""
    lay = trajectory.Layout(("time", "a.y"), (0, 1), (False, False), (False, False), 1, {"b.u": "a.y"},
                            ("time", "a.y", "b.u"))
    # the master's rows: b.u is set from what a.y becomes after the step, b.u[k] = a.y[k+1]
    same = np.array([[0.0, 2.0, 2.0], [1.0, 2.0, 3.0], [2.0, 3.0, 3.0]])
    assert trajectory.verified(lay, [same[:2], same[2:]]).names == ("time", "a.y")
    other = same.copy()
    other[1, 2] = 9.0
    assert trajectory.verified(lay, [other[:1], other[1:]]).names == ("time", "a.y", "b.u")
