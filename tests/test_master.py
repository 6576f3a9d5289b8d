"""The co-simulation master against in-process references, its system checks, schedules,
fault handling and the `cosim run` command."""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from control_design.design import design_to_dict
from control_design.sampling import step_warning
from control_design.scenario import PAPER_X0
from cosim.analysis.reference import simulate_sampled
from cosim.master.loop import Schedule, run
from cosim.master.system import Connection, System, SystemError_, check_system, connect_by_name, read_system, write_ssd

PAPER = {"plant": {"theta_arm_0": math.radians(2.0)}}


@pytest.fixture(scope="module")
def pair(fmu_dir) -> System:
    comps = {"controller": fmu_dir / "TSPDCController.fmu", "plant": fmu_dir / "ArmPlant.fmu"}
    return System(comps, connect_by_name(comps))


def test_default_connections_are_by_name(pair):
    got = {str(c) for c in pair.connections}
    states = ["theta_motor", "theta_gear", "theta_arm", "omega_motor", "omega_gear", "omega_arm"]
    assert got == {f"plant.{s} -> controller.{s}" for s in states} | {"controller.tau_in -> plant.tau_in"}
    assert check_system(pair) == []


def test_gauss_seidel_matches_the_zero_delay_reference(pair, default_design):
    result = run(pair, 3.0, 1e-3, "gauss-seidel", start_values=PAPER)
    assert result.error is None
    ref = simulate_sampled(default_design, PAPER_X0, t_end=3.0, h=1e-3)
    assert np.allclose(result.column("time"), ref.t, rtol=0, atol=1e-12)
    err = np.abs(result.column("plant.theta_arm") - ref.x[:, 2]).max()
    print(f"Gauss-Seidel vs solve_ivp ZOH reference: max |dtheta_arm| = {err:.3g} rad")
    assert err < 1e-6
    assert np.abs(result.column("plant.tau_in")[:-1] - ref.tau[:-1]).max() < 1e-5


def test_jacobi_matches_the_one_step_delay_reference(pair, default_design):
    h = 5e-4  # at 1 ms the delayed loop of this design is unstable (see test_step_warning)
    result = run(pair, 3.0, h, "jacobi", start_values=PAPER)
    assert result.error is None
    ref = simulate_sampled(default_design, PAPER_X0, t_end=3.0, h=h, delay_steps=1)
    err = np.abs(result.column("plant.theta_arm") - ref.x[:, 2]).max()
    print(f"Jacobi vs one-step-delay reference: max |dtheta_arm| = {err:.3g} rad")
    assert err < 1e-6
    no_delay = simulate_sampled(default_design, PAPER_X0, t_end=3.0, h=h)
    assert np.abs(result.column("plant.theta_arm") - no_delay.x[:, 2]).max() > 1e-5  # the delay is real


def test_step_warning(default_design):
    d = design_to_dict(default_design)
    assert "unstable" in step_warning(d, 1e-3, "jacobi")
    assert step_warning(d, 5e-4, "jacobi") is None
    assert step_warning(d, 1e-3, "gauss-seidel") is None


def test_time_is_t0_plus_k_h(pair):
    result = run(pair, 0.1, 1e-4, start_values=PAPER, t0=0.0)
    t = result.column("time")
    assert len(t) == 1001 and np.array_equal(t, np.arange(1001) * 1e-4)


def test_a_run_that_only_streams_its_rows_keeps_none(pair):
    class Sink:
        def header(self, columns):
            self.columns, self.rows = columns, []

        def row(self, values):
            self.rows.append(list(values))

    kept, sink = run(pair, 0.05, 1e-3, start_values=PAPER), Sink()
    streamed = run(pair, 0.05, 1e-3, start_values=PAPER, sink=sink, keep_rows=False)
    assert streamed.rows == [] and streamed.n_rows == kept.n_rows == len(kept.rows) == 51
    assert sink.rows == kept.rows and streamed.last_row == kept.last_row == kept.rows[-1]


def test_ssd_round_trip(pair, tmp_path):
    for f in pair.components.values():
        shutil.copy(f, tmp_path)
    local = System({n: tmp_path / p.name for n, p in pair.components.items()}, pair.connections,
                   {"plant": {"J_arm": 0.02}})
    back = read_system(write_ssd(local, tmp_path / "SystemStructure.ssd"))  # schema-validated by fmpy
    assert back.components == local.components
    assert set(back.connections) == set(local.connections)
    assert back.parameters == {"plant": {"J_arm": 0.02}}
    assert list(back.components) == ["controller", "plant"]  # the Gauss-Seidel order survives


def test_mismatched_systems_are_refused_before_any_step(pair, tmp_path):
    notzip = tmp_path / "notzip.fmu"
    notzip.write_text("not an FMU")
    me_only = tmp_path / "me.fmu"
    with zipfile.ZipFile(me_only, "w") as z:
        z.writestr("modelDescription.xml", '<?xml version="1.0"?><fmiModelDescription fmiVersion="2.0" '
                   'modelName="m" guid="{x}"><ModelExchange modelIdentifier="m"/><ModelVariables/>'
                   '<ModelStructure/></fmiModelDescription>')
    fmi3 = tmp_path / "fmi3.fmu"
    with zipfile.ZipFile(fmi3, "w") as z:
        z.writestr("modelDescription.xml", '<?xml version="1.0"?><fmiModelDescription fmiVersion="3.0" '
                   'modelName="m" instantiationToken="{x}"><CoSimulation modelIdentifier="m"/><ModelVariables/>'
                   '<ModelStructure/></fmiModelDescription>')
    bad = System({**pair.components, "extra": notzip, "me": me_only, "new": fmi3}, pair.connections + (
        Connection("plant", "theta_arm", "controller", "omega_arm"),  # unit rad -> rad/s (and a second feed)
        Connection("plant", "no_such", "controller", "theta_ref"),
        Connection("controller", "theta_ref", "plant", "tau_in"),  # input used as a source
        Connection("ghost", "x", "plant", "tau_in"),
    ))
    with pytest.raises(SystemError_) as e:
        run(bad, 0.01, 1e-3)
    msg = str(e.value)
    for fragment in ("not a zip", "not a co-simulation FMU", "FMI version 3.0", "unit rad -> rad/s",
                     "has no variable 'no_such'", "controller.theta_ref is input, must be output",
                     "no component named 'ghost'", "more than one connection"):
        assert fragment in msg


def test_unknown_start_value_is_refused(pair):
    with pytest.raises(SystemError_, match="plant.J_nope"):
        run(pair, 0.01, 1e-3, start_values={"plant": {"J_nope": 1.0}})


def test_start_values_and_parameters_reach_the_fmus(pair):
    result = run(pair, 0.3, 1e-3, start_values={"plant": {"theta_arm_0": 0.05, "J_arm": 0.02}})
    default = run(pair, 0.3, 1e-3, start_values={"plant": {"theta_arm_0": 0.05}})
    assert result.column("plant.theta_arm")[0] == 0.05
    assert np.abs(result.column("plant.theta_arm") - default.column("plant.theta_arm")).max() > 1e-4


def test_set_point_schedule(pair):
    schedule = Schedule((0.0, 0.5), ("controller.theta_ref",), ((0.0,), (0.1,)))
    result = run(pair, 3.0, 1e-3, start_values=PAPER, schedule=schedule)
    t, ref = result.column("time"), result.column("controller.theta_ref")
    assert np.all(ref[t < 0.5 - 1e-9] == 0.0) and np.all(ref[t >= 0.5 - 1e-9] == 0.1)
    assert abs(result.column("plant.theta_arm")[-1] - 0.1) < 1e-3


# -- fault handling, through the command line (a failing FMU must not take the test process down) --

FAILING_PLANT = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

NAMES = ("theta_motor", "theta_gear", "theta_arm", "omega_motor", "omega_gear", "omega_arm")


class MstFailingPlant(Fmi2Slave):
    """Same interface as ArmPlant (what the loop uses); {behaviour} at t >= 0.05 s."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tau_in = 0.0
        self.x = [0.0, 0.0, 0.03, 0.0, 0.0, 0.0]
        self.register_variable(Real("tau_in", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        for i, n in enumerate(NAMES):
            self.register_variable(Real(n, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        getter=lambda i=i: self.x[i]))

    def do_step(self, t, h):
        if t >= 0.05 - 1e-12:
            {action}
        self.x[2] -= h * 0.01
        return True
'''


def _failing_plant(tmp_path: Path, name: str, action: str) -> Path:
    from pythonfmu.builder import FmuBuilder

    src = tmp_path / f"{name}.py"
    src.write_text(FAILING_PLANT.replace("MstFailingPlant", name.title().replace("_", ""))
                   .replace("{behaviour}", name).replace("{action}", action))
    sys.path.insert(0, str(tmp_path))
    try:
        return Path(FmuBuilder.build_FMU(src, dest=tmp_path))
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop(name, None)


def cosim_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def _partial_rows(out: Path) -> list[list[str]]:
    """The trajectory of a failed run: beside the result (none here), in failed-run/."""
    assert not (out / "trajectory.csv").exists()
    with open(out / "failed-run" / "trajectory.partial.csv") as f:
        return list(csv.reader(f))


@pytest.mark.parametrize("name, action, expect", [
    ("mst_discarding_plant", 'self.log("plant gave up", status=Fmi2Status.error)\n            return False',
     "plant gave up"),
    ("mst_raising_plant", 'raise RuntimeError("plant exploded")', "plant exploded"),
])
def test_an_fmu_failing_mid_run_ends_the_run_cleanly(fmu_dir, tmp_path, name, action, expect):
    plant = _failing_plant(tmp_path, name, action)
    r = cosim_cli("run", "--plant", plant, "--fmus", fmu_dir, "--no-build", "--out", tmp_path / "out",
                  "--t-end", "0.2", cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and expect in r.stderr
    assert "t = 0.05 s" in r.stderr
    rows = _partial_rows(tmp_path / "out")
    assert rows[0][0] == "time" and len(rows) == 1 + 50  # the 50 steps before the failure
    assert float(rows[-1][0]) == pytest.approx(0.049)


def test_an_fmu_file_that_is_not_a_zip_is_refused(fmu_dir, tmp_path):
    bad = tmp_path / "broken.fmu"
    bad.write_bytes(b"PK\x03\x04 but not really a zip")
    r = cosim_cli("run", "--plant", bad, "--fmus", fmu_dir, "--no-build", "--out", tmp_path / "out", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "not an FMU (not a zip archive)" in r.stderr


def test_cosim_run_writes_consistent_results(fmu_dir, tmp_path):
    r = cosim_cli("run", "--fmus", fmu_dir, "--no-build", "--out", tmp_path / "res", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "paper" in r.stdout and "7880" in r.stdout
    res = tmp_path / "res"
    header = (res / "trajectory.csv").read_text().splitlines()[0]
    assert header.startswith('"time","controller.') and '"plant.theta_arm"' in header
    data = np.genfromtxt(res / "trajectory.csv", delimiter=",", names=True, deletechars="")
    summary = json.loads((res / "summary.json").read_text())
    # the held torque is controller.tau_in's column (plant.tau_in equals it: docs/cosim.md)
    assert summary["peak_torque_Nm"] == pytest.approx(np.abs(data["controller.tau_in"]).max(), rel=1e-12)
    assert summary["peak_arm_velocity_rad_s"] == pytest.approx(np.abs(data["plant.omega_arm"]).max(), rel=1e-12)
    assert summary["settling_time_s"] < 1.5 and summary["peak_torque_Nm"] <= 10.0
    assert summary["ordering"] == "gauss-seidel" and summary["macro_step_s"] == 1e-3 and summary["steps"] == 3000
    for png in ("arm.png", "torque.png", "weights.png"):
        blob = (res / png).read_bytes()
        assert blob[:8] == b"\x89PNG\r\n\x1a\n" and len(blob) > 10_000


def test_cosim_run_bad_requests_are_one_line(fmu_dir, tmp_path):
    for args, fragment in ((["--set", "plant.J_arm"], "COMPONENT.VARIABLE=VALUE"),
                           (["--set", "plant.J_arm=abc"], "not a number"),
                           (["--set", "plant.nope=1"], "has no variable 'nope'"),
                           (["--reference", tmp_path / "missing.csv"], "cannot read reference file")):
        r = cosim_cli("run", "--fmus", fmu_dir, "--no-build", "--out", tmp_path / "o", *args, cwd=tmp_path)
        assert r.returncode == 2 and "Traceback" not in r.stderr and fragment in r.stderr, r.stderr


def test_reference_csv_drives_the_set_point(fmu_dir, tmp_path):
    (tmp_path / "steps.csv").write_text(textwrap.dedent("""\
        time,theta_ref
        0,0
        0.5,0.2
        """))
    r = cosim_cli("run", "--fmus", fmu_dir, "--no-build", "--out", tmp_path / "o", "--reference",
                  tmp_path / "steps.csv", "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = np.genfromtxt(tmp_path / "o" / "trajectory.csv", delimiter=",", names=True, deletechars="")
    assert data["controller.theta_ref"][-1] == 0.2
    assert abs(data["plant.theta_arm"][-1] - 0.2) < 1e-3


def test_the_written_ssd_reproduces_the_default_run(fmu_dir, tmp_path):
    """`cosim run` writes SystemStructure.ssd with the paper's scenario; `--system` on it gives the same run."""
    work = tmp_path / "fmus"
    shutil.copytree(fmu_dir, work)
    first = cosim_cli("run", "--fmus", work, "--out", tmp_path / "a", "--quiet", cwd=tmp_path)  # --no-build writes none
    assert first.returncode == 0, first.stderr
    ssd = read_system(work / "SystemStructure.ssd")
    assert ssd.parameters == {"plant": {"theta_arm_0": math.radians(2.0)}}
    second = cosim_cli("run", "--system", work / "SystemStructure.ssd", "--out", tmp_path / "b", "--quiet",
                       cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    a = (tmp_path / "a" / "trajectory.csv").read_text()
    assert a == (tmp_path / "b" / "trajectory.csv").read_text() and len(a.splitlines()) == 3002
