"""`python -m cosim design` as a user runs it (subprocesses in a temporary folder)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest

from plant_fmu.model import ArmParams


def run(args, cwd, timeout=120):
    return subprocess.run([sys.executable, "-m", "cosim", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


def assert_one_line_error(proc, *fragments):
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error:"), lines[0]
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def default_run(workdir):
    proc = run(["design", "--out", "d.json"], workdir)
    return proc, workdir / "d.json"


def test_design_default_writes_json(default_run):
    proc, path = default_run
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert path.exists()
    data = json.loads(path.read_text())
    for key in ("structure", "premises", "gains", "P", "options", "params", "solver", "solve_time_s",
                "verification"):
        assert key in data, key
    assert data["structure"] == "paper16"
    assert len(data["premises"]) == 4
    for prem in data["premises"]:
        assert prem["z_min"] < prem["z_max"]
    K = np.array(data["gains"])
    P = np.array(data["P"])
    assert K.shape == (16, 6) and np.all(np.isfinite(K))
    assert P.shape == (6, 6)
    np.testing.assert_allclose(P, P.T, rtol=1e-12)
    assert np.linalg.eigvalsh(P).min() > 0
    x0 = np.array(data["options"]["x0"])
    assert x0 @ P @ x0 <= 1.0
    assert x0[2] == pytest.approx(math.radians(2.0))
    assert data["options"]["alpha"] == pytest.approx(3.0) and data["options"]["mu"] == 10.0
    assert data["params"] == asdict(ArmParams())
    assert data["solver"] == "CLARABEL"
    assert data["solve_time_s"] > 0
    v = data["verification"]
    assert v["verified"] is True
    assert v["max_eig"] < 0
    assert v["n_lmis"] >= 136
    assert "wrote d.json" in proc.stdout


def test_design_reduced4(workdir):
    proc = run(["design", "--structure", "reduced4", "--out", "r.json"], workdir)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((workdir / "r.json").read_text())
    assert data["structure"] == "reduced4"
    assert np.array(data["gains"]).shape == (4, 6)
    assert [p["name"] for p in data["premises"]] == ["K_gb", "K_f"]
    assert data["verification"]["verified"] is True


def test_negative_inertia_params(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"J_arm": -0.013}))
    proc = run(["design", "--params", "p.json", "--out", "x.json"], tmp_path)
    assert_one_line_error(proc, "J_arm")
    assert not (tmp_path / "x.json").exists()


def test_unknown_param_name(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"J_armm": 0.013}))
    proc = run(["design", "--params", "p.json"], tmp_path)
    assert_one_line_error(proc, "J_armm")


def test_infeasible_options(tmp_path):
    proc = run(["design", "--alpha", "200", "--mu", "0.01", "--out", "x.json"], tmp_path)
    line = assert_one_line_error(proc, "infeasible", "alpha=200", "mu=0.01")
    assert "error:" in line
    assert not (tmp_path / "x.json").exists()


def test_region_excludes_initial_state(tmp_path):
    proc = run(["design", "--x0", "1.5,0,0,0,0,0", "--delta-max", "1"], tmp_path)
    assert_one_line_error(proc, "region")


def test_params_not_json(tmp_path):
    (tmp_path / "p.json").write_text("J_arm = 0.013\n")
    proc = run(["design", "--params", "p.json"], tmp_path)
    assert_one_line_error(proc, "p.json", "JSON")


def test_params_file_missing(tmp_path):
    proc = run(["design", "--params", "missing.json"], tmp_path)
    assert_one_line_error(proc, "missing.json", "not found")


def test_bad_x0(tmp_path):
    proc = run(["design", "--x0", "1,2,3"], tmp_path)
    assert_one_line_error(proc, "x0")


def test_help(tmp_path):
    top = run(["--help"], tmp_path)
    assert top.returncode == 0
    assert "design" in top.stdout and "simulate" in top.stdout
    sub = run(["design", "--help"], tmp_path)
    assert sub.returncode == 0
    for opt in ("--structure", "--alpha", "--mu", "--x0", "--delta-max", "--omega-max", "--params",
                "--out", "--relaxed", "--pole-radius", "--max-alpha", "--solver"):
        assert opt in sub.stdout, opt


def test_out_in_missing_folder(tmp_path):
    proc = run(["design", "--structure", "reduced4", "--out", "no/such/dir/x.json"], tmp_path)
    assert_one_line_error(proc, "x.json")


def test_design_cost_objective(workdir):
    from control_design import scenario

    proc = run(["design", "--objective", "cost", "--structure", "reduced4", "--out", "c.json"], workdir)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((workdir / "c.json").read_text())
    o, v = data["options"], data["verification"]
    assert o["objective"] == "cost" and o["Q"] == list(scenario.DEFAULT_COST_Q) and o["R"] == scenario.DEFAULT_COST_R
    # the cost preset's input bound and region are the defaults of --objective cost
    assert o["mu"] == scenario.COST_MU
    assert data["region"] == {"delta_max": scenario.COST_DELTA_MAX, "omega_max": scenario.COST_OMEGA_MAX}
    assert v["verified"] is True and v["cost_bound"] > 0 and v["max_input_bound"] <= scenario.COST_MU
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("guaranteed cost"))
    assert float(line.rsplit("<=", 1)[1].split()[0]) == pytest.approx(v["cost_bound"], rel=1e-5)


@pytest.mark.parametrize("args, fragment", [
    (["--Q", "1,1,1,1,1,1"], "--objective cost"),
    (["--objective", "cost", "--Q", "1,2,3"], "--Q"),
    (["--objective", "cost", "--Q=-1,0,0,0,0,0"], "--Q"),
    (["--objective", "cost", "--R", "0"], "--R"),
])
def test_design_cost_bad_weights(tmp_path, args, fragment):
    proc = run(["design", "--structure", "reduced4", *args, "--out", "x.json"], tmp_path)
    assert_one_line_error(proc, fragment)
    assert not (tmp_path / "x.json").exists()


def test_max_alpha_mu12_progress(tmp_path):
    """Issue 13: reduced4 at mu = 12 reached 1.289 (mu = 11 gives 5.53); probes say what they found."""
    proc = run(["design", "--structure", "reduced4", "--max-alpha", "--mu", "12", "--out", "a.json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    probes = [ln.split(":")[-1].strip() for ln in proc.stdout.splitlines() if ln.startswith("  alpha =")]
    assert probes and set(probes) <= {"verified", "verified after retry", "infeasible", "solved, not verified"}
    alpha = json.loads((tmp_path / "a.json").read_text())["options"]["alpha"]
    assert alpha >= 5.53 * (1 - 0.02)
