"""LinearController.fmu, the LQR baseline and ``cosim compare``.

The FMU's law is held to an independent numpy computation, the LQR gain to the
nominal linearization written out here from modeling.md §1, and the comparison's
figures to a recomputation from the trajectories it writes.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from controller_fmu.interface import gain_name
from cosim.master.fmu import FMUError
from plant_fmu.model import STATE_NAMES, ArmParams

PAPER_X0 = np.array([0.0, 0.0, math.radians(2.0), 0.0, 0.0, 0.0])


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def lqr_K():
    from control_design.lqr import lqr_gain

    return lqr_gain(ArmParams())


@pytest.fixture(scope="module")
def linear_path(tmp_path_factory, lqr_K):
    from cosim.build.pythonfmus import build_linear_controller

    return build_linear_controller(lqr_K, tmp_path_factory.mktemp("linfmu"), {"note": "test"})


def nominal_A_B(p: ArmParams):
    """The linearization at Δ = 0, ω = 0 from modeling.md §1, written out independently."""
    K_gb = p.k_gb1
    K_f = p.F_s / p.v_eps + p.F_v  # limit of τ_f(ω)/ω at ω = 0
    Jm, Jg, Ja = p.J_motor, p.J_gear, p.J_arm
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3] = [-K_gb / Jm, K_gb / Jm, 0, -(p.d_gb + K_f) / Jm, p.d_gb / Jm, 0]
    A[4] = [K_gb / Jg, -(K_gb + p.K_arm) / Jg, p.K_arm / Jg, p.d_gb / Jg, -(p.d_gb + p.d_arm) / Jg, p.d_arm / Jg]
    A[5] = [0, p.K_arm / Ja, -p.K_arm / Ja, 0, p.d_arm / Ja, -p.d_arm / Ja]
    B = np.zeros((6, 1))
    B[3, 0] = 1.0 / Jm
    return A, B


def step_with(ctrl, x, t=0.0, h=1e-3, theta_ref=0.0):
    ctrl.set({**dict(zip(STATE_NAMES, map(float, x))), "theta_ref": float(theta_ref)})
    ctrl.step(t, h)
    return ctrl.get(["tau_in"])[0]


# --------------------------------------------------------------------------- the FMU


def test_fmu_validates_and_has_units_and_descriptions(linear_path, lqr_K):
    assert validate_fmu(str(linear_path)) == []
    md = read_model_description(str(linear_path))
    assert md.modelName == "LinearController" and md.coSimulation is not None
    by_name = {v.name: v for v in md.modelVariables}
    assert {v.name for v in md.modelVariables if v.causality == "input"} == {*STATE_NAMES, "theta_ref"}
    assert [v.name for v in md.modelVariables if v.causality == "output"] == ["tau_in"]
    assert all(v.description and v.unit for v in md.modelVariables)
    assert by_name["tau_in"].unit == "N.m" and by_name["theta_ref"].unit == "rad"
    assert [by_name[gain_name(1, i)].unit for i in range(1, 7)] == ["N.m/rad"] * 3 + ["N.m.s/rad"] * 3
    assert [float(by_name[gain_name(1, i)].start) for i in range(1, 7)] == list(lqr_K)  # 17 digits round-trip


def test_fmu_bundles_only_its_own_stdlib_runtime(linear_path):
    import zipfile

    from controller_lin.slave import GAIN_FILE
    from cosim.build.pythonfmus import LINEAR_GAIN_FILE as BUILD_GAIN_FILE

    assert GAIN_FILE == BUILD_GAIN_FILE
    with zipfile.ZipFile(linear_path) as z:
        names = [n for n in z.namelist() if n.startswith("resources/") and "/pythonfmu/" not in n]
        sources = {n: z.read(n).decode() for n in names if n.endswith(".py")}
    assert "resources/linctl_slave.py" in sources and "resources/linctl_rt/model.py" in sources
    for text in sources.values():
        assert "plant_fmu" not in text and "controller_fmu" not in text and "controller_lin" not in text
        for line in text.splitlines():
            if line.startswith(("import ", "from ")):
                mod = line.split()[1].split(".")[0]
                assert mod in sys.stdlib_module_names or mod in {"pythonfmu", "linctl_rt"}, line


def test_fmu_passes_the_check_battery(linear_path):
    from cosim.check.battery import CHECKS, FAIL, run_checks

    results = run_checks(linear_path)
    assert [r for r in results if r.status == FAIL] == []
    assert len(results) == len(CHECKS)


def test_law_matches_independent_numpy(component, linear_path, lqr_K):
    rng = np.random.default_rng(7)
    ctrl = component(linear_path)
    ctrl.initialize()
    for k in range(200):
        x = rng.uniform(-1, 1, 6) * [2.0, 2.0, 2.0, 8.0, 8.0, 8.0]
        ref = rng.uniform(-2, 2)
        tau = step_with(ctrl, x, t=k * 1e-3, theta_ref=ref)
        assert tau == pytest.approx(float(lqr_K @ (x - np.array([ref] * 3 + [0.0] * 3))), rel=1e-12, abs=1e-12)


def test_gains_are_parameters(component, linear_path):
    rng = np.random.default_rng(8)
    K = rng.normal(0, 50, 6)
    ctrl = component(linear_path)
    ctrl.initialize({gain_name(1, i + 1): float(K[i]) for i in range(6)})
    for k in range(20):
        x, ref = rng.normal(0, 1, 6), rng.normal()
        assert step_with(ctrl, x, t=k * 1e-3, theta_ref=ref) == \
            pytest.approx(float(K @ (x - [ref, ref, ref, 0, 0, 0])), rel=1e-12, abs=1e-12)


def test_torque_is_computed_from_the_inputs_set_at_t_k(component, linear_path, lqr_K):
    ctrl = component(linear_path)
    ctrl.initialize(dict(zip(STATE_NAMES, PAPER_X0)))
    assert ctrl.get(["tau_in"])[0] == pytest.approx(float(lqr_K @ PAPER_X0), rel=1e-13)  # at initialization
    x1, x2 = np.full(6, 0.1), np.linspace(-0.3, 0.3, 6)
    step_with(ctrl, x1, t=0.0)
    assert step_with(ctrl, x2, t=1e-3) == pytest.approx(float(lqr_K @ x2), rel=1e-13)


def test_saturation(component, linear_path, lqr_K):
    rng = np.random.default_rng(9)
    ctrl = component(linear_path)
    ctrl.initialize({"tau_max": 2.5})
    seen = set()
    for k in range(60):
        x = rng.normal(0, 0.02, 6)
        tau = float(lqr_K @ x)
        seen.add(abs(tau) > 2.5)
        assert step_with(ctrl, x, t=k * 1e-3) == pytest.approx(max(-2.5, min(2.5, tau)), rel=1e-13, abs=1e-14)
    assert seen == {True, False}


@pytest.mark.parametrize("name", [*STATE_NAMES, "theta_ref"])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_input_is_an_error_naming_it(component, linear_path, name, bad):
    ctrl = component(linear_path)
    ctrl.initialize()
    step_with(ctrl, [0.01] * 6)
    before = ctrl.get(["tau_in"])
    ctrl.set({name: bad})
    with pytest.raises(FMUError, match=f"input {name} is"):
        ctrl.step(1e-3, 1e-3)
    assert ctrl.get(["tau_in"]) == before
    ctrl.reset()
    ctrl.initialize()
    assert math.isfinite(step_with(ctrl, [0.01] * 6))


@pytest.mark.parametrize("h", [0.0, -1e-3, math.nan])
def test_bad_step_size_is_an_error(component, linear_path, h):
    ctrl = component(linear_path)
    ctrl.initialize()
    with pytest.raises(FMUError, match="step size"):
        ctrl.step(0.0, h)


@pytest.mark.parametrize("name, value", [("K[1,4]", math.inf), ("K[1,1]", math.nan), ("tau_max", -1.0)])
def test_bad_parameters_refuse_to_initialize(component, linear_path, name, value):
    ctrl = component(linear_path)
    with pytest.raises(FMUError, match=re_escape(name)):
        ctrl.initialize({name: value})


def re_escape(s):
    import re

    return re.escape(s)


# --------------------------------------------------------------------------- the LQR gain


@pytest.mark.parametrize("alpha", [0.0, 3.0])
def test_lqr_gain_stabilizes_the_nominal_linearization(alpha):
    from control_design.lqr import DEFAULT_Q, DEFAULT_R, lqr_gain, nominal_linearization

    p = ArmParams()
    A, B = nominal_A_B(p)
    A_code, B_code = nominal_linearization(p)
    assert np.allclose(A, A_code, rtol=1e-14, atol=0) and np.allclose(B, B_code, rtol=1e-14, atol=0)
    K = lqr_gain(p, DEFAULT_Q, DEFAULT_R, alpha)
    assert K.shape == (6,)
    eig = np.linalg.eigvals(A + B @ K[None, :])
    assert eig.real.max() < -alpha  # prescribed degree of stability
    # optimality: K = -R⁻¹BᵀP with P solving the (shifted) Riccati equation, checked by its residual
    from scipy.linalg import solve_continuous_are

    As = A + alpha * np.eye(6)
    P = solve_continuous_are(As, B, np.diag(DEFAULT_Q), np.array([[DEFAULT_R]]))
    res = As.T @ P + P @ As - P @ B @ B.T @ P / DEFAULT_R + np.diag(DEFAULT_Q)
    assert np.abs(res).max() < 1e-8 * np.abs(P).max() * np.abs(As).max()
    assert np.allclose(K, -(B.T @ P).ravel() / DEFAULT_R, rtol=1e-10)


def test_bad_lqr_weights_are_refused():
    from control_design.lqr import lqr_gain

    with pytest.raises(ValueError, match="r must be > 0"):
        lqr_gain(ArmParams(), r=0.0)
    with pytest.raises(ValueError, match="Q must be"):
        lqr_gain(ArmParams(), q=(1, 1, 1, -1, 1, 1))
    with pytest.raises(ValueError, match="alpha"):
        lqr_gain(ArmParams(), alpha=-1.0)


def test_default_r_matches_the_default_ts_peak(default_design):
    """DEFAULT_R is what match_peak_r finds for the default design's peak on the paper scenario."""
    from control_design.lqr import DEFAULT_R, linear_law, lqr_gain, match_peak_r, sampled_peak_torque
    from cosim.analysis.reference import pdc_law

    ts_peak = sampled_peak_torque(pdc_law(default_design)[0], default_design.ts.params)
    assert ts_peak == pytest.approx(4.73, abs=0.05)
    r = match_peak_r(ts_peak, default_design.ts.params)
    assert r == pytest.approx(DEFAULT_R, rel=2e-3)
    assert sampled_peak_torque(linear_law(lqr_gain(r=r)), ArmParams()) == pytest.approx(ts_peak, rel=1e-3)


def test_drop_in_loop_settles_on_the_paper_scenario(plant_path, linear_path, lqr_K):
    from cosim.analysis.metrics import settling_time
    from cosim.master.loop import run
    from cosim.master.system import System, connect_by_name

    comps = {"controller": linear_path, "plant": plant_path}
    system = System(comps, connect_by_name(comps))
    assert {(c.start_connector, c.end_element) for c in system.connections} == \
        {("tau_in", "plant"), *((n, "controller") for n in STATE_NAMES)}
    res = run(system, 3.0, 1e-3, "gauss-seidel", start_values={"plant": {"theta_arm_0": math.radians(2.0)}})
    assert res.error is None
    t, arm, tau = res.column("time"), res.column("plant.theta_arm"), res.column("plant.tau_in")
    assert tau[0] == pytest.approx(float(lqr_K @ PAPER_X0), rel=1e-13)
    ts = settling_time(t, arm)
    assert 0.1 < ts < 1.5
    assert abs(arm[-1]) < 1e-3 * math.radians(2.0)
    assert np.max(np.abs(tau)) == pytest.approx(4.73, abs=0.05)  # matched to the T-S peak


# --------------------------------------------------------------------------- cosim compare


def compare_args(*argv):
    from cosim.cli.compare import add_parser

    parser = argparse.ArgumentParser(prog="cosim")
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["compare", *argv])


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    cols = rows[0]
    data = np.array([[float(v) for v in r] for r in rows[1:]])
    return {c: data[:, i] for i, c in enumerate(cols)}


def independent_settling(t, err, band=0.02):
    tol = band * abs(err[0])
    last_out = max((k for k in range(len(t)) if abs(err[k]) > tol), default=-1)
    if last_out == len(t) - 1:
        return None
    return float(t[last_out + 1]) if last_out >= 0 else float(t[0])


@pytest.fixture(scope="module")
def compare_run(tmp_path_factory, fmu_dir):
    from cosim.cli.compare import cmd_compare

    out = tmp_path_factory.mktemp("compare")
    rc = cmd_compare(compare_args("--fmus", str(fmu_dir), "--out", str(out), "--quiet"))
    return rc, out, json.loads((out / "compare.json").read_text())


def test_compare_writes_both_controllers_for_three_scenarios(compare_run, capsys):
    rc, out, report = compare_run
    assert rc == 0
    assert (out / "compare.png").stat().st_size > 10_000
    assert [s["name"] for s in report["scenarios"]] == ["paper", "step30", "step90"]
    assert [s["theta_ref_rad"] for s in report["scenarios"]] == pytest.approx([0, math.radians(30), math.radians(90)])
    for sc in report["scenarios"]:
        assert set(sc["controllers"]) == {"tspdc", "lqr"}
        for fig in sc["controllers"].values():
            for key in ("settling_time_s", "peak_torque_Nm", "peak_arm_velocity_rad_s", "energy_J", "outcome"):
                assert key in fig
            assert (out / fig["trajectory"]).is_file()
    # the LQR's r was matched to the T-S peak torque on the paper scenario
    paper = report["scenarios"][0]["controllers"]
    assert report["lqr"]["target_peak_Nm"] == pytest.approx(paper["tspdc"]["peak_torque_Nm"], rel=1e-12)
    assert paper["lqr"]["peak_torque_Nm"] == pytest.approx(paper["tspdc"]["peak_torque_Nm"], rel=0.01)
    # the certificate covers the paper's x(0) only
    assert [s["ts_guarantee"]["certified"] for s in report["scenarios"]] == [True, False, False]


def test_compare_figures_match_a_recomputation_from_the_trajectories(compare_run):
    _, out, report = compare_run
    for sc in report["scenarios"]:
        ref = sc["theta_ref_rad"]
        for fig in sc["controllers"].values():
            d = read_csv(out / fig["trajectory"])
            t, tau, wm = d["time"], d["plant.tau_in"], d["plant.omega_motor"]
            assert fig["peak_torque_Nm"] == pytest.approx(np.abs(tau).max(), rel=1e-12)
            assert fig["peak_arm_velocity_rad_s"] == pytest.approx(np.abs(d["plant.omega_arm"]).max(), rel=1e-12)
            assert fig["energy_J"] == pytest.approx(sum(abs(tau[k] * wm[k]) * (t[k + 1] - t[k])
                                                        for k in range(len(t) - 1)), rel=1e-9)
            assert fig["settling_time_s"] == independent_settling(t, d["plant.theta_arm"] - ref)
            # the plant gets at t_k the torque the controller computed in its doStep at t_k
            assert np.array_equal(d["controller.tau_in"][1:], tau[:-1])
            assert d["plant.theta_arm"][0] == pytest.approx(sc["theta_arm_0_rad"], abs=0)


def test_compare_table_names_the_winner(compare_run):
    from cosim.analysis.report import format_table

    _, _, report = compare_run
    table = format_table(report)
    for sc in report["scenarios"]:
        a, b = sc["controllers"]["tspdc"], sc["controllers"]["lqr"]
        line = next(ln for ln in table.splitlines() if ln.startswith(sc["label"]))
        assert "settling time" in line
        winner = "T-S PDC" if a["settling_time_s"] < b["settling_time_s"] else "LQR"
        assert line.rstrip().endswith(winner)
    assert "NOT certified" in table


def test_compare_reports_a_diverging_run_in_the_table(fmu_dir, tmp_path, capsys):
    from cosim.cli.compare import cmd_compare

    # r = 1e-9 without the decay shift: gains far beyond the sampled-loop stability limit
    rc = cmd_compare(compare_args("--fmus", str(fmu_dir), "--out", str(tmp_path), "--steps", "30",
                                  "--lqr-r", "1e-9", "--lqr-alpha", "0"))
    assert rc == 0
    printed = capsys.readouterr().out
    assert "diverged at t = " in printed and "Traceback" not in printed
    report = json.loads((tmp_path / "compare.json").read_text())
    for sc in report["scenarios"]:
        lqr, ts = sc["controllers"]["lqr"], sc["controllers"]["tspdc"]
        assert lqr["outcome"].startswith("diverged at t = ") and not lqr["completed"]
        assert ts["outcome"] == "settled"


def test_compare_saturates_both_controllers(fmu_dir, tmp_path):
    from cosim.cli.compare import cmd_compare

    rc = cmd_compare(compare_args("--fmus", str(fmu_dir), "--out", str(tmp_path), "--steps", "30",
                                  "--tau-max", "10", "--quiet"))
    assert rc == 0
    report = json.loads((tmp_path / "compare.json").read_text())
    assert report["tau_max_Nm"] == 10.0
    paper, step = report["scenarios"]
    # r is still matched to the unsaturated T-S peak (4.73 N.m < 10 N.m: the paper run is unaffected)
    assert report["lqr"]["target_peak_Nm"] == pytest.approx(paper["controllers"]["tspdc"]["peak_torque_Nm"])
    for fig in step["controllers"].values():
        assert fig["outcome"] == "settled"
        assert fig["peak_torque_Nm"] == pytest.approx(10.0, abs=1e-12)
        tau = read_csv(tmp_path / fig["trajectory"])["plant.tau_in"]
        assert np.abs(tau).max() <= 10.0


def test_compare_rejects_bad_requests(tmp_path):
    from cosim.cli.compare import cmd_compare
    from cosim.cli.main import CLIError

    with pytest.raises(CLIError, match="--steps"):
        cmd_compare(compare_args("--steps", "30,abc", "--out", str(tmp_path)))
    with pytest.raises(CLIError, match="--lqr-q"):
        cmd_compare(compare_args("--lqr-q", "1,2,3", "--out", str(tmp_path)))
    with pytest.raises(CLIError, match="no ArmPlant.fmu"):
        cmd_compare(compare_args("--fmus", str(tmp_path / "nowhere"), "--out", str(tmp_path)))


def test_compare_help_explains(capsys):
    with pytest.raises(SystemExit):
        compare_args("--help")
    text = " ".join(capsys.readouterr().out.split())
    for phrase in ("--tau-max", "--fmus", "--design", "settling time", "LQR", "certified only for the paper's x(0)",
                   "compare.json"):
        assert phrase in text
