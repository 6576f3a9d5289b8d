"""An independent master (OSP libcosim) gives the same trajectory as cosim's Jacobi ordering.

Both masters run the default pair from one SystemStructure.ssd written by ``write_ssd``:
libcosim loads it with its own SSP loader, cosim with ``read_system``. The paper scenario
(θ_arm(0) = 2°) runs 3 s at h = 5e-4 s: with the default design the one-step-delay (Jacobi)
loop is unstable at h = 1e-3 s (vertex sampled-loop spectral radius 1.196) and stable at
h = 5e-4 s (0.9976).
"""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest

pytest.importorskip("libcosimpy")

from control_design.scenario import PAPER_START  # noqa: E402
from cosim.master.libcosim import run_libcosim  # noqa: E402
from cosim.master.loop import run  # noqa: E402
from cosim.master.system import System, SystemError_, connect_by_name, read_system, write_ssd  # noqa: E402

H = 5e-4
T_END = 3.0
TOL = 1e-9
ANGLES = ("theta_motor", "theta_gear", "theta_arm")
VELOCITIES = ("omega_motor", "omega_gear", "omega_arm")


def _pair(folder):
    components = {"controller": folder / "TSPDCController.fmu", "plant": folder / "ArmPlant.fmu"}
    return components


@pytest.fixture(scope="module")
def ssd(tmp_path_factory, fmu_dir):
    """SystemStructure.ssd of the default pair (as ``cosim run`` writes it), next to copies of the FMUs."""
    folder = tmp_path_factory.mktemp("libcosim")
    for name in ("ArmPlant.fmu", "TSPDCController.fmu"):
        shutil.copy(fmu_dir / name, folder / name)
    components = _pair(folder)
    return write_ssd(System(components, connect_by_name(components)), folder / "SystemStructure.ssd")


@pytest.fixture(scope="module")
def runs(ssd):
    start = {c: dict(v) for c, v in PAPER_START.items()}
    ours = run(read_system(ssd), T_END, H, "jacobi", start_values=start)
    theirs = run_libcosim(ssd, T_END, H, start_values=start)
    assert ours.error is None and theirs.error is None, (ours.error, theirs.error)
    return ours, theirs


def _maxdiff(a, b, name):
    return float(np.max(np.abs(a.column(name) - b.column(name))))


def test_same_trajectory_as_jacobi(runs, capsys):
    ours, theirs = runs
    n = int(round(T_END / H))
    assert len(ours.rows) == len(theirs.rows) == n + 1
    assert set(theirs.columns) <= set(ours.columns)
    assert "controller.in_region" not in theirs.columns  # Boolean: not in libcosim's time series
    np.testing.assert_allclose(theirs.column("time"), ours.column("time"), rtol=0, atol=1e-12)
    names = [f"plant.{v}" for v in ANGLES + VELOCITIES] + ["controller.tau_in", "plant.tau_in"]
    diffs = {name: _maxdiff(ours, theirs, name) for name in names}
    everything = max(_maxdiff(ours, theirs, c) for c in theirs.columns if c != "time")
    with capsys.disabled():
        print(f"\nlibcosim vs cosim jacobi, h = {H:g} s, {T_END:g} s ({n} steps), max |difference|:")
        for name, d in diffs.items():
            print(f"  {name:22s} {d:.3e}")
        print(f"  {'any recorded column':22s} {everything:.3e}")
    # the comparison is not vacuous: the arm moves from 2 degrees and settles
    theta = ours.column("plant.theta_arm")
    assert theta[0] == pytest.approx(math.radians(2.0), abs=1e-15)
    assert abs(theta[-1]) < 1e-3 * theta[0]
    for name, d in diffs.items():
        assert d <= TOL, f"{name}: max |libcosim - cosim jacobi| = {d:.3e} > {TOL:g}"
    assert everything <= TOL


def test_first_interval_and_delay(ssd, runs):
    """Both masters apply u(x0) on [0, h), and on [t_k, t_k+1) the torque the controller output
    at t_k, which its doStep on [t_k-1, t_k) computed from x(t_k-1): one step of delay."""
    ours, theirs = runs
    for r in (ours, theirs):
        u = r.column("controller.tau_in")  # output at t_k
        applied = r.column("plant.tau_in")  # what the plant used on [t_k, t_k+1)
        assert u[1] == u[0]  # u(x0) from exitInitializationMode, then u(x0) from the first doStep
        np.testing.assert_array_equal(applied[:-1], u[:-1])  # the last row repeats the inputs
    # Gauss-Seidel (controller first) applies on [t_k, t_k+1) the torque output at t_k+1: no delay
    gs = run(read_system(ssd), 10 * H, H, "gauss-seidel", start_values=PAPER_START)
    np.testing.assert_array_equal(gs.column("plant.tau_in")[:-1], gs.column("controller.tau_in")[1:])


def test_libcosim_is_not_gauss_seidel(ssd, runs):
    """libcosim's fixed-step algorithm is Jacobi: it differs from our zero-delay ordering."""
    _, theirs = runs
    gs = run(read_system(ssd), T_END, H, "gauss-seidel", start_values=PAPER_START)
    assert _maxdiff(gs, theirs, "plant.theta_arm") > 1e-6


def test_start_values_override_ssd_bindings(tmp_path, fmu_dir):
    for name in ("ArmPlant.fmu", "TSPDCController.fmu"):
        shutil.copy(fmu_dir / name, tmp_path / name)
    components = _pair(tmp_path)
    system = System(components, connect_by_name(components), {"plant": {"theta_arm_0": 0.05}})
    ssd = write_ssd(system, tmp_path / "SystemStructure.ssd")
    bound = run_libcosim(ssd, 4 * H, H)
    assert bound.column("plant.theta_arm")[0] == 0.05
    assert bound.column("controller.theta_arm")[0] == 0.05  # the initialization exchange fed it
    overridden = run_libcosim(tmp_path, 4 * H, H, start_values={"plant": {"theta_arm_0": 0.01}})  # the folder
    assert overridden.column("plant.theta_arm")[0] == 0.01
    assert overridden.column("controller.tau_in")[0] != bound.column("controller.tau_in")[0]


def test_bad_requests_are_refused(ssd):
    with pytest.raises(SystemError_, match="plant.no_such_variable"):
        run_libcosim(ssd, 2 * H, H, start_values={"plant": {"no_such_variable": 1.0}})
    with pytest.raises(SystemError_, match="no component named 'arm'"):
        run_libcosim(ssd, 2 * H, H, start_values={"arm": {"theta_arm_0": 1.0}})
    with pytest.raises(SystemError_, match="nanoseconds"):
        run_libcosim(ssd, 1e-3, 1e-10 / 3)
    with pytest.raises(SystemError_, match="not found"):
        run_libcosim(ssd.parent / "missing.ssd", 1e-3, H)


def test_wall_time(ssd, runs, capsys):
    """Not asserted: wall times for the benchmark.

    At h = 1e-3 s the Jacobi loop diverges (|omega_motor| ~ 570 rad/s after 0.05 s, 5e5 rad/s
    after 0.1 s) and the plant's error-controlled integrator then takes ever smaller steps
    (0.3 s took about 27 s under libcosim and 33 s under cosim): so 1e-3 s is timed over 0.05 s
    from 2 degrees, and over 3 s from rest (x = 0 stays 0: master and FMU call overhead).
    """
    ours, theirs = runs
    rows = [(f"{T_END:g} s at h = {H:g} s, 2 deg", ours, theirs)]
    for t_end, start in ((0.05, PAPER_START), (3.0, {"plant": {"theta_arm_0": 0.0}})):
        label = f"{t_end:g} s at h = 1e-3 s, {math.degrees(start['plant']['theta_arm_0']):g} deg"
        rows.append((label, run(read_system(ssd), t_end, 1e-3, "jacobi", start_values=start),
                     run_libcosim(ssd, t_end, 1e-3, start_values=start)))
    with capsys.disabled():
        print("\nwall time                          libcosim (stepping)          cosim jacobi (whole run)")
        for label, o, lc in rows:
            n = len(lc.rows) - 1
            print(f"  {label:30s} {lc.wall_time_s:7.3f} s {n / lc.wall_time_s:8.0f} steps/s"
                  f"   {o.wall_time_s:7.3f} s {n / o.wall_time_s:8.0f} steps/s")


def test_a_run_longer_than_the_observers_default_buffer_keeps_every_row(ssd):
    """12 000 steps: libcosim's default time-series buffer holds fewer, and such a run once came
    back without rows; the observer is now sized for the run."""
    start = {c: dict(v) for c, v in PAPER_START.items()}
    h, n = 2.5e-4, 12_000
    theirs = run_libcosim(ssd, n * h, h, start_values=start)
    ours = run(read_system(ssd), n * h, h, "jacobi", start_values=start)
    assert theirs.error is None and len(theirs.rows) == len(ours.rows) == n + 1
    assert theirs.rows[0][0] == 0.0 and theirs.rows[-1][0] == pytest.approx(n * h, abs=1e-12)
    assert _maxdiff(ours, theirs, "plant.theta_arm") <= TOL
