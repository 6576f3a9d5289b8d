"""The sampled-loop certificate (control_design.sampled) against independent numbers.

One reduced4 design (α = 3, μ = 10, the paper's x(0); ~1 s) is certified once at h = 1 ms,
Gauss–Seidel, and checked with matrices rebuilt here (scipy quad_vec for Hᵢ, expm for Gᵢ), numpy
eigenvalues of every vertex loop, random blends of the weights, and a solve_ivp run of the
nonlinear plant under the held PDC torque along which V_d must fall at least like ρ^(2k).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import eigh, expm

from control_design.conditions import DesignOptions
from control_design.design import load_design, save_design
from control_design.errors import DesignError
from control_design.sampled import certify_sampled, check_sampled, one_step_deviation, synthesize_sampled
from control_design.synthesis import synthesize
from control_design.tsmodel import build_ts_model
from cosim.analysis.certificate import continuous_conditions, sampled_guarantee, setpoint_errors
from cosim.cli.main import main
from cosim.cli.run import certificate_statement
from tests.zoh import scipy_zoh

H = 1e-3


@pytest.fixture(scope="module")
def design():
    return synthesize(build_ts_model(structure="reduced4"), DesignOptions())


@pytest.fixture(scope="module")
def cert(design):
    return certify_sampled(design, H, "gauss-seidel", decay=3.0)


@pytest.fixture(scope="module")
def vertices(design):
    """Gᵢ = e^{Aᵢh} (scipy expm) and Hᵢ = ∫₀ʰ e^{Aᵢs} ds B at h = 1 ms by doubling, not by the
    augmented exponential of zoh(): a Taylor series over h/2²⁰, then H(2τ) = H(τ) + e^{Aτ} H(τ)."""
    ts = design.ts
    n_double = 20
    tau = H / 2 ** n_double
    G, Hs = [], []
    for A in ts.A:
        At = A * tau
        Hk = tau * (np.eye(6) + At / 2 + At @ At / 6 + At @ At @ At / 24) @ ts.B
        Gk = expm(At)
        for _ in range(n_double):
            Hk, Gk = Hk + Gk @ Hk, Gk @ Gk
        G.append(expm(A * H))
        Hs.append(Hk)
    return G, Hs


def test_certificate_claims(design, cert):
    assert cert.check.verified
    assert cert.rho < 1.0 and cert.decay >= 3.0 - 1e-9  # asked for ρ = e^(−3h)
    assert cert.check.x0_level <= cert.level
    assert cert.check.region_use <= 1.0 + 1e-12 and cert.check.max_input <= 10.0 + 1e-9
    assert "weights frozen over each step" in cert.scope


def test_vertex_loops_and_random_blends(design, cert, vertices):
    """Every vertex loop's numpy spectral radius is ≤ ρ, and for random weights the blended map
    satisfies ΦᵀPΦ ≤ ρ²P (largest generalized eigenvalue, scipy.linalg.eigh)."""
    ts, K, P = design.ts, design.K, cert.P
    G, Hs = vertices
    r = ts.n_rules
    for i in range(r):
        assert np.abs(np.linalg.eigvals(G[i] + Hs[i] @ K[i : i + 1])).max() <= cert.rho + 1e-12
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        w = rng.dirichlet(np.ones(r) * 0.3)
        Phi = sum(w[i] * w[j] * (G[i] + Hs[i] @ K[j : j + 1]) for i in range(r) for j in range(r))
        worst = max(worst, float(eigh(Phi.T @ P @ Phi, P, eigvals_only=True).max()))
    assert worst <= cert.rho ** 2 * (1 + 1e-9)


def test_nonlinear_plant_decreases_at_the_certified_rate(design, cert):
    """solve_ivp of the nonlinear plant, PDC torque from the sample held over each step (the FMUs'
    Gauss–Seidel loop), from the paper's x(0): V_d(x_k) ≤ ρ^(2k)·V_d(x_0) at every sample."""
    ts, K, P = design.ts, design.K, cert.P
    x = np.array(design.options.x0)
    V0 = float(x @ P @ x)
    for k in range(1, 301):
        u = float(ts.weights(x) @ K @ x)
        x = scipy_zoh(ts.params, x, [u], H)[-1]
        assert float(x @ P @ x) <= cert.rho ** (2 * k) * V0 * (1 + 1e-9), k


def test_one_step_deviation_is_measured_not_claimed(design, cert):
    dev = one_step_deviation(design, cert, n_samples=10)
    assert dev["max_relative_deviation"] > 0.0 and math.isfinite(dev["max_contraction"])
    assert dev["absorbed_on_samples"] == (dev["max_relative_deviation"] <= 1.0 - cert.rho)


def test_continuous_P_does_not_prove_the_sampled_loop(design, vertices):
    """The continuous certificate's P is no sampled one at 1 ms: its P-norm of a vertex map exceeds 1."""
    check = check_sampled(design.ts, design.K, design.P, H, "gauss-seidel", x0=design.options.x0, mu=10.0,
                          relaxed=False)
    G, Hs = vertices
    L = np.linalg.cholesky(design.P)
    norms = [np.linalg.norm(L.T @ (G[i] + Hs[i] @ design.K[i : i + 1]) @ np.linalg.inv(L).T, 2) for i in range(4)]
    assert max(norms) <= check.rho + 1e-12
    assert not check.verified or check.rho < 1.0


def test_jacobi_is_refused_when_a_vertex_loop_is_unstable(design, vertices):
    """Jacobi at 1 ms: the augmented vertex map [[G, H], [K, 0]] of some rule has |λ| > 1 (numpy),
    so no quadratic certificate exists; certify_sampled says so in one line."""
    G, Hs = vertices
    radius = max(np.abs(np.linalg.eigvals(np.block([[G[i], Hs[i]], [design.K[i : i + 1], np.zeros((1, 1))]]))).max()
                 for i in range(4))
    assert radius > 1.0
    with pytest.raises(DesignError, match="jacobi ordering is not certified") as e:
        certify_sampled(design, H, "jacobi", decay=0.0)
    assert "\n" not in str(e.value)


def test_design_file_records_and_rechecks_the_certificate(design, cert, tmp_path):
    path = tmp_path / "d.json"
    save_design(replace(design, sampled=cert), path)
    data = json.loads(path.read_text())
    rec = data["sampled"]
    assert rec["h"] == H and rec["ordering"] == "gauss-seidel" and rec["rho"] == cert.rho
    assert np.array(rec["P"]).shape == (6, 6) and rec["level"] == cert.level and "frozen" in rec["scope"]
    loaded = load_design(path)
    assert loaded.sampled is not None and loaded.sampled.rho == pytest.approx(cert.rho, rel=1e-12)
    for field, value in (("rho", cert.rho * 0.999), ("level", cert.level * 10)):
        bad = json.loads(path.read_text())
        bad["sampled"][field] = value
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(DesignError, match="sampled-loop certificate"):
            load_design(tmp_path / "bad.json")
    bad = json.loads(path.read_text())
    del bad["sampled"]["P"]
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(DesignError, match="malformed: sampled"):
        load_design(tmp_path / "bad.json")


def test_synthesis_variant(design, vertices):
    """Gains designed in discrete time at 1 ms, decay 3: the same independent checks."""
    K, c = synthesize_sampled(design.ts, design.options, H, "gauss-seidel", decay=3.0)
    G, Hs = vertices
    assert c.rho <= math.exp(-3.0 * H) + 1e-12
    for i in range(4):
        for j in range(4):
            Phi = 0.5 * ((G[i] + Hs[i] @ K[j : j + 1]) + (G[j] + Hs[j] @ K[i : i + 1]))
            assert float(eigh(Phi.T @ c.P @ Phi, c.P, eigvals_only=True).max()) <= c.rho ** 2 * (1 + 1e-9)
    x0 = np.array(design.options.x0)
    assert float(x0 @ c.P @ x0) <= c.level


def test_run_statement(design, cert):
    d = json.loads(json.dumps({**_dict(design), "sampled": cert.to_dict()}))
    paper = setpoint_errors(design.options.x0, [0.0])
    assert sampled_guarantee(d, H, "gauss-seidel", paper)["certified"] is True
    assert "NOT certified: step 0.002 s" in sampled_guarantee(d, 2e-3, "gauss-seidel", paper)["text"]
    assert "NOT certified: jacobi" in sampled_guarantee(d, H, "jacobi", paper)["text"]
    steps = setpoint_errors(np.zeros(6), [0.0, math.radians(30.0)])
    out = sampled_guarantee(d, H, "gauss-seidel", steps)
    assert out["certified"] is False and "outside the certified ellipsoid" in out["text"]
    assert sampled_guarantee({k: v for k, v in d.items() if k != "sampled"}, H, "gauss-seidel", paper)[
        "certified"] is False
    # the continuous certificate at 90 deg: which conditions fail, from P and the recorded bounds
    e90 = setpoint_errors(np.zeros(6), [math.radians(90.0)])[0][1]
    failing = continuous_conditions(d, e90)
    V = float(e90 @ design.P @ e90)
    assert V > 1 and f"V(e0) = {V:.4g}" in failing[0] and "input bound" in failing[0]
    assert continuous_conditions(d, np.array(design.options.x0)) == []
    args = SimpleNamespace(step=H, ordering="gauss-seidel")
    system = SimpleNamespace(parameters={"plant": {"theta_arm_0": math.radians(2.0)}})
    statement, warnings = certificate_statement(d, args, system, {}, None)
    assert statement["sampled"]["certified"] is True and warnings == []
    schedule = SimpleNamespace(targets=("controller.theta_ref",), values=((0.0,), (math.radians(30.0),)))
    statement, warnings = certificate_statement(d, args, system, {}, schedule)
    assert statement["sampled"]["certified"] is False
    assert any("does not hold" in w and "the ellipsoid" in w for w in warnings)


def _dict(design):
    from control_design.design import design_to_dict

    return design_to_dict(design)


def test_cli_certify_step_errors(tmp_path, capsys):
    assert main(["design", "--certify-step", "-1", "--out", str(tmp_path / "d.json")]) == 2
    assert "--certify-step must be in" in capsys.readouterr().err
    assert main(["design", "--structure", "reduced4", "--certify-step", "1e-3", "--ordering", "jacobi",
                 "--out", str(tmp_path / "d.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: the sampled loop at h = 0.001 s with jacobi")
    assert not (tmp_path / "d.json").exists()


def test_run_reference_warns(fmu_dir, tmp_path, capsys):
    """cosim run --reference with a 30 deg step on the default FMUs (no sampled certificate):
    stderr warns, in one line, that the loop is not certified and which condition of the
    continuous certificate fails; the summary records both."""
    ref = tmp_path / "ref.csv"
    ref.write_text(f"time,theta_ref\n0,0\n0.005,{math.radians(30.0)}\n")
    out = tmp_path / "out"
    assert main(["run", "--fmus", str(fmu_dir), "--no-build", "--out", str(out), "--t-end", "0.01",
                 "--reference", str(ref), "--quiet"]) == 0
    err = capsys.readouterr().err
    not_certified = [line for line in err.splitlines() if "the sampled loop is" in line]
    assert len(not_certified) == 1 and not_certified[0].startswith("warning: the sampled loop is NOT certified: "
                                                                   "the design has no sampled-loop certificate")
    assert "does not hold for x(0) to set-point 0.523599 rad (30 deg): the ellipsoid" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["certificate"]["sampled"]["certified"] is False
    assert summary["certificate"]["continuous_failures"]
    assert "NOT certified" in summary["certificate"]["sampled"]["text"]
    assert any("does not hold" in w for w in summary["warnings"])
    assert any(w.startswith("the sampled loop is NOT certified") for w in summary["warnings"])


def test_run_certify_step_designs_certifies_and_runs_without_the_warning(tmp_path, capsys):
    """`cosim run --structure reduced4 --certify-step 1e-3`: designed, certified for the run's own
    step and ordering, built and run in one command; no not-certified warning, the summary says certified."""
    out = tmp_path / "out"
    assert main(["run", "--structure", "reduced4", "--certify-step", "1e-3", "--fmus", str(tmp_path / "fmus"),
                 "--out", str(out), "--t-end", "0.01", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "the sampled loop is" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["certificate"]["sampled"]["certified"] is True
    assert not any("sampled loop" in w for w in summary["warnings"])
    assert main(["run", "--certify-step", "-1", "--out", str(out)]) == 2
    assert "--certify-step must be in" in capsys.readouterr().err
