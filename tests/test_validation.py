"""`cosim run` checks what it is given against the system before any step: --set types,
--reference columns and encodings, SSD parameter values, and --t-end fractions."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from cosim.master.system import System, SystemError_, connect_by_name, read_system, write_ssd

SYSTEM = {"controller": "TSPDCController.fmu", "plant": "ArmPlant.fmu"}


def cosim(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300)


def one_error(proc) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_an_integer_parameter_can_be_set_and_a_fraction_of_it_cannot(fmu_dir, tmp_path):
    ok = cosim("run", "--no-build", "--fmus", str(fmu_dir), "--out", str(tmp_path / "a"), "--t-end", "0.01",
               "--set", "plant.fixed_substeps=4", "--quiet", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    bad = cosim("run", "--no-build", "--fmus", str(fmu_dir), "--out", str(tmp_path / "b"), "--t-end", "0.01",
                "--set", "plant.fixed_substeps=2.5", "--quiet", cwd=tmp_path)
    assert bad.returncode != 0 and "fixed_substeps is an Integer variable, got 2.5" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_a_reference_with_a_byte_order_mark_is_read(fmu_dir, tmp_path):
    ref = tmp_path / "steps.csv"
    ref.write_bytes("\ufefftime,theta_ref\n0,0\n0.005,0.1\n".encode())
    proc = cosim("run", "--no-build", "--fmus", str(fmu_dir), "--out", str(tmp_path / "r"), "--t-end", "0.01",
                 "--reference", str(ref), "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "r" / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))
    col = rows[0].index("controller.theta_ref")
    # the set-point held over [0.005, 0.006] is at the row of 0.006, the end of the step it acted on
    assert [float(r[col]) for r in rows[1:]][:8] == [0.0] * 6 + [0.1] * 2


@pytest.mark.parametrize("column, why", [("plant.tau_in", "fed by a connection"), ("tau_in", "fed by a connection"),
                                         ("controller.tau_in", "not an input"), ("nothing", "not an input")])
def test_a_reference_column_must_be_an_input_no_connection_feeds(fmu_dir, tmp_path, column, why):
    ref = tmp_path / "ref.csv"
    ref.write_text(f"time,{column}\n0,0.1\n")
    out = tmp_path / "out"
    error = one_error(cosim("run", "--no-build", "--fmus", str(fmu_dir), "--out", str(out), "--reference", str(ref),
                            cwd=tmp_path))
    assert repr(column) in error and why in error
    assert not (out / "trajectory.csv").exists()


def test_an_ssd_parameter_that_is_not_a_number_is_refused(fmu_dir, tmp_path):
    comps = {name: fmu_dir / f for name, f in SYSTEM.items()}
    ssd = write_ssd(System(comps, connect_by_name(comps), {"plant": {"J_arm": 0.02}}), tmp_path / "system.ssd")
    assert read_system(ssd).parameters == {"plant": {"J_arm": 0.02}}
    ssd.write_text(ssd.read_text().replace('value="0.02"', 'value="abc"'))
    with pytest.raises(SystemError_, match="parameter plant.J_arm has the value 'abc', not a number"):
        read_system(ssd)
    error = one_error(cosim("run", "--system", str(ssd), "--out", str(tmp_path / "o"), cwd=tmp_path))
    assert "not a number" in error


def test_a_t_end_that_is_not_a_whole_number_of_steps_is_said(fmu_dir, tmp_path):
    proc = cosim("run", "--no-build", "--fmus", str(fmu_dir), "--out", str(tmp_path / "f"), "--t-end", "0.0105",
                 "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "not a whole number of steps of 0.001 s: the run ends at 0.01 s" in proc.stderr
