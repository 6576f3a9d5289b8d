"""The sampled-loop certificate of a design over a parameter box (control_design.sampled on an
UncertainTSModel) against independent numbers.

One robust reduced4 design (K_arm, d_arm ±20 %: 4 corners × 4 rules; α = 1, μ = 5) is certified at
h = 1 ms Gauss–Seidel. Its corner maps are rebuilt here from the equations (A written out in
tests/test_tsmodel.py, scipy expm, H by doubling), checked with numpy eigenvalues and P-norms
per corner, and a certificate made without one corner is refused on the full box.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import eigh, expm
from test_tsmodel import A_ref

from control_design.conditions import DesignOptions
from control_design.design import load_design, save_design
from control_design.errors import DesignError
from control_design.sampled import certify_sampled, check_sampled, closed_loop_maps
from control_design.synthesis import synthesize
from control_design.uncertain import build_uncertain_model, parse_uncertain
from plant_fmu.model import ArmParams

H = 1e-3
P0 = ArmParams()
BOX = "K_arm=20%,d_arm=20%"
#: Corner 2 of BOX: K_arm at +20 %, d_arm at −20 % (the least damped resonance), the one the
#: certificate needs most; without it the P found does not cover it.
DROPPED = 2


@pytest.fixture(scope="module")
def robust():
    ts = build_uncertain_model(P0, "reduced4", None, parse_uncertain(BOX, P0))
    return synthesize(ts, DesignOptions(alpha=1.0, mu=5.0))


@pytest.fixture(scope="module")
def cert(robust):
    return certify_sampled(robust, H, "gauss-seidel", decay=1.0)


@pytest.fixture(scope="module")
def corner_maps(robust):
    """(G_ic, H_ic) per corner plant and rule, from A written out (A_ref) at the nominal premise
    bounds, G = expm(A h) and H = ∫₀ʰ expm(A s) ds B by doubling (not the augmented exponential of zoh())."""
    ts = robust.ts
    out = []
    for p in ts.box.corners():
        B = np.zeros((6, 1))
        B[3, 0] = 1.0 / p.J_motor
        rules = []
        for K_gb, K_f in itertools.product(*zip(ts.z_min, ts.z_max)):
            A = A_ref(p, K_gb, K_f)
            At = A * H / 2 ** 20  # H(τ) by a Taylor series over h/2²⁰, then H(2τ) = H(τ) + e^{Aτ} H(τ)
            Hc, Gk = H / 2 ** 20 * (np.eye(6) + At / 2 + At @ At / 6 + At @ At @ At / 24) @ B, expm(At)
            for _ in range(20):
                Hc, Gk = Hc + Gk @ Hc, Gk @ Gk
            rules.append((expm(A * H), Hc))
        out.append(rules)
    return out


def p_norm(P, M) -> float:
    """‖M‖_P = √(largest generalized eigenvalue of (MᵀPM, P))."""
    return float(np.sqrt(eigh(M.T @ P @ M, P, eigvals_only=True).max()))


def test_every_corner_is_certified_with_one_P(robust, cert, corner_maps):
    ts, K, P = robust.ts, robust.K, cert.P
    assert cert.check.verified and ts.n_corners == 4 and cert.decay >= 1.0 - 1e-9
    assert "corner" in cert.scope
    worst = 0.0
    for c, rules in enumerate(corner_maps):
        Phi = [[G + Hc @ K[j : j + 1] for j in range(4)] for G, Hc in rules]
        np.testing.assert_allclose(closed_loop_maps(ts, K, H, "gauss-seidel", c), Phi, rtol=1e-9, atol=1e-12)
        for i in range(4):
            assert np.abs(np.linalg.eigvals(Phi[i][i])).max() <= cert.rho + 1e-12
            for j in range(i, 4):
                worst = max(worst, p_norm(P, (Phi[i][j] + Phi[j][i]) / 2))
    assert worst <= cert.rho + 1e-9
    assert worst == pytest.approx(cert.rho, abs=1e-9)  # ρ is that max, over the corners too
    # a random plant's frozen-weight map: a blend over rules (h) and corners (λ)
    rng = np.random.default_rng(3)
    for _ in range(50):
        w, lam = rng.dirichlet(np.ones(4)), rng.dirichlet(np.ones(4))
        M = sum(lam[c] * w[i] * w[j] * (corner_maps[c][i][0] + corner_maps[c][i][1] @ K[j : j + 1])
                for c in range(4) for i in range(4) for j in range(4))
        assert p_norm(P, M) <= cert.rho + 1e-9


def test_jacobi_corner_maps_are_the_augmented_form(robust, corner_maps):
    K = robust.K
    for c, rules in enumerate(corner_maps):
        Phi = closed_loop_maps(robust.ts, K, H, "jacobi", c)
        for (i, (G, Hc)), j in itertools.product(enumerate(rules), range(4)):
            np.testing.assert_allclose(Phi[i, j], np.block([[G, Hc], [K[j : j + 1], np.zeros((1, 1))]]),
                                       rtol=1e-9, atol=1e-12)


def test_a_corner_left_out_is_not_covered(robust, cert, corner_maps, tmp_path):
    """Certified on three corners, the P does not prove the fourth: V grows there (numpy), the check
    on the full box refuses it, and so does loading a file that claims it for the full box."""
    ts = robust.ts
    keep = [c for c in range(4) if c != DROPPED]
    sub = replace(robust, ts=replace(ts, corner_A=ts.corner_A[keep], corner_B=ts.corner_B[keep]))
    part = certify_sampled(sub, H, "gauss-seidel", decay=1.38)
    assert part.check.verified
    worst = max(p_norm(part.P, (corner_maps[DROPPED][i][0] + corner_maps[DROPPED][i][1] @ robust.K[j : j + 1]
                                 + corner_maps[DROPPED][j][0] + corner_maps[DROPPED][j][1] @ robust.K[i : i + 1]) / 2)
                for i in range(4) for j in range(i, 4))
    assert worst > 1.0  # some state of that corner plant increases V
    full = check_sampled(ts, robust.K, part.P, H, "gauss-seidel", x0=robust.options.x0, mu=5.0, relaxed=False)
    assert not full.verified and f"parameter corner {DROPPED}" in full.failures[0]
    path = tmp_path / "d.json"
    save_design(replace(robust, sampled=part), path)
    with pytest.raises(DesignError, match="sampled-loop certificate.*corner 2"):
        load_design(path)


def test_design_file_records_and_rechecks_the_box_certificate(robust, cert, tmp_path):
    path = tmp_path / "d.json"
    save_design(replace(robust, sampled=cert), path)
    data = json.loads(path.read_text())
    assert data["uncertain"]["n_corners"] == 4 and "4 corners" in data["sampled"]["scope"]
    loaded = load_design(path)
    assert loaded.sampled.rho == pytest.approx(cert.rho, rel=1e-12) and loaded.ts.n_corners == 4
    data["sampled"]["rho"] = cert.rho * 0.9999  # claims more than the corners give
    path.write_text(json.dumps(data))
    with pytest.raises(DesignError, match="recorded rho"):
        load_design(path)


def test_robust_cost_design_certified_for_the_sampled_loop_through_the_cli(tmp_path):
    """`cosim design --objective cost --uncertain d_arm=20% --certify-step 1e-3`: the file records the box
    and the sampled certificate over both corners, and the guaranteed-cost bound holds on each corner
    plant: J(T) + V(x(T)) ≤ V(x0), V = γxᵀPx, along scipy runs of the nonlinear plant (not our master)."""
    from scipy.integrate import solve_ivp

    from cosim.analysis.reference import pdc_law
    from cosim.cli.main import main
    from plant_fmu import model

    path = tmp_path / "robust-cost.json"
    assert main(["design", "--objective", "cost", "--structure", "reduced4", "--uncertain", "d_arm=20%",
                 "--certify-step", "1e-3", "--out", str(path)]) == 0
    d = load_design(path)
    assert d.ts.n_corners == 2 and d.sampled is not None and d.sampled.rho < 1.0 and d.sampled.h == H
    assert d.verification.cost_bound is not None
    u, _ = pdc_law(d)
    Q, R = np.diag(d.options.Q), d.options.R
    Pc = d.verification.cost_level * d.P
    x0 = np.asarray(d.options.x0)
    for p in d.ts.box.corners():
        def f(t, y, p=p):
            tau = u(y[:6])
            return [*model.derivatives(p, y[:6], tau), y[:6] @ Q @ y[:6] + R * tau * tau]

        sol = solve_ivp(f, (0.0, 0.5), [*x0, 0.0], method="DOP853", rtol=1e-8, atol=1e-11)
        J, xT = sol.y[6, -1], sol.y[:6, -1]
        assert sol.success and J + xT @ Pc @ xT <= x0 @ Pc @ x0 * (1 + 1e-7)
        assert J <= d.verification.cost_bound
