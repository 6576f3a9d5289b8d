"""PDC design (control_design.synthesis / lmi / verify), re-checked here with numpy and scipy."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg as sla

from control_design import conditions, lmi, scenario
from control_design.conditions import DesignOptions
from control_design.design import load_design, save_design
from control_design.errors import DesignError, InfeasibleError, SolverFailure
from control_design.scenario import PAPER_X0
from control_design.synthesis import max_alpha, synthesize
from control_design.tsmodel import Region, build_ts_model
from control_design.verify import verify_design

C_DELTA = np.array([1.0, -1.0, 0, 0, 0, 0])
C_OMEGA = np.array([0, 0, 0, 1.0, 0, 0])


# --- fixtures --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ts16():
    return build_ts_model(structure="paper16")


@pytest.fixture(scope="module")
def ts4():
    return build_ts_model(structure="reduced4")


@pytest.fixture(scope="module")
def design16(ts16):
    return synthesize(ts16, DesignOptions(), solver="CLARABEL")


@pytest.fixture(scope="module")
def design4(ts4):
    return synthesize(ts4, DesignOptions())


# --- independent checks ----------------------------------------------------------------------

def stability_terms(A, B, K, P, alpha, relaxed=False):
    """Yield ((i, j), H) for the P-form stability LMIs written out from Tanaka & Wang.

    H_ij = (A_i + B K_j)ᵀP + P(A_i + B K_j) + 2αP. Basic: H_ii and H_ij + H_ji (i < j).
    Relaxed (Tuan et al.): H_ii and 2/(r−1)·H_ii + H_ij + H_ji for every i ≠ j.
    """
    r = len(A)

    def H(i, j):
        Acl = A[i] + B @ K[j][None, :]
        return Acl.T @ P + P @ Acl + 2.0 * alpha * P

    for i in range(r):
        yield (i, i), H(i, i)
    for i in range(r):
        for j in range(r):
            if relaxed and i != j:
                yield (i, j), 2.0 / (r - 1) * H(i, i) + H(i, j) + H(j, i)
            elif not relaxed and i < j:
                yield (i, j), H(i, j) + H(j, i)


def normalized_max_eig(H, L):
    """Largest eigenvalue of L⁻¹ H L⁻ᵀ (congruence with the Cholesky factor P = L Lᵀ)."""
    Y = sla.solve_triangular(L, H, lower=True)
    N = sla.solve_triangular(L, Y.T, lower=True)
    return float(np.linalg.eigvalsh(0.5 * (N + N.T)).max())


def check_numpy(ts, P, K, alpha, mu, x0, relaxed=False, region=True):
    """Re-check a design without control_design.verify; returns (n_stability_lmis, worst)."""
    P = np.asarray(P)
    assert np.allclose(P, P.T, rtol=1e-12, atol=0)
    assert np.linalg.eigvalsh(P).min() > 0
    L = np.linalg.cholesky(P)
    n, worst = 0, -np.inf
    for (_i, _j), H in stability_terms(ts.A, ts.B, K, P, alpha, relaxed):
        lam = normalized_max_eig(H, L)
        worst = max(worst, lam)
        # the generalized eigenvalues of (H, P) are the same numbers
        if n % 17 == 0:
            assert sla.eigh(H, P, eigvals_only=True).max() == pytest.approx(lam, rel=1e-6, abs=1e-9)
        n += 1
    assert worst < 0, worst
    x0 = np.asarray(x0)
    assert x0 @ P @ x0 <= 1.0
    if mu is not None:
        for Kj in K:
            assert math.sqrt(Kj @ np.linalg.solve(P, Kj)) <= mu
    if region:
        assert math.sqrt(C_DELTA @ np.linalg.solve(P, C_DELTA)) <= ts.region.delta_max
        assert math.sqrt(C_OMEGA @ np.linalg.solve(P, C_OMEGA)) <= ts.region.omega_max
    return n, worst


def vertex_eigs(ts, K):
    return [np.linalg.eigvals(A + ts.B @ Kj[None, :]) for A, Kj in zip(ts.A, K, strict=True)]


# --- default designs -------------------------------------------------------------------------

def test_default_design_paper16(ts16, design16):
    d = design16
    assert d.solver == "CLARABEL"
    assert d.verification.verified, d.verification.failures
    assert d.K.shape == (16, 6) and d.P.shape == (6, 6)
    assert d.options.alpha == pytest.approx(3.0, rel=1e-12)
    assert d.options.mu == 10.0
    assert d.options.x0 == PAPER_X0
    assert PAPER_X0[2] == pytest.approx(math.radians(2.0)) and PAPER_X0[:2] == (0.0, 0.0)
    n, worst = check_numpy(ts16, d.P, d.K, 3.0, 10.0, PAPER_X0)
    assert n == 16 + math.comb(16, 2) == 136
    assert len(conditions.pair_terms(16, relaxed=False)) == 136
    # verify_design's count: P > 0, 136 stability, x0 in the ellipsoid, 16 input bounds, 2 slabs
    assert d.verification.n_lmis == 1 + 136 + 1 + 16 + 2
    # and verify_design's number is the same eigenvalue as the independent one
    assert d.verification.max_eig == pytest.approx(worst, rel=1e-6, abs=1e-9)
    assert d.verification.max_eig < 0


def test_default_design_vertex_decay(ts16, design16):
    for eigs in vertex_eigs(ts16, design16.K):
        assert eigs.real.max() < -3.0


def test_closed_loop_radius_property(ts16, design16):
    radius = max(np.abs(e).max() for e in vertex_eigs(ts16, design16.K))
    assert design16.closed_loop_radius == pytest.approx(radius, rel=1e-9)


def test_reduced4_default_design(ts4, design4):
    d = design4
    assert d.verification.verified
    assert d.K.shape == (4, 6)
    n, _ = check_numpy(ts4, d.P, d.K, 3.0, 10.0, PAPER_X0)
    assert n == 4 + 6
    assert d.verification.n_lmis == 1 + 10 + 1 + 4 + 2
    for eigs in vertex_eigs(ts4, d.K):
        assert eigs.real.max() < -3.0


def test_problem_labels_count(ts4):
    lp = lmi.build_problem(ts4, DesignOptions(), lmi.default_scaling(ts4, DesignOptions()))
    assert sum(lab.startswith("stability") for lab in lp.labels) == 4 + 6
    assert sum(lab.startswith("input bound") for lab in lp.labels) == 4
    lp = lmi.build_problem(ts4, DesignOptions(relaxed=True), lmi.default_scaling(ts4, DesignOptions()))
    assert sum(lab.startswith("stability") for lab in lp.labels) == 4 + 12


# --- failures --------------------------------------------------------------------------------

@pytest.mark.parametrize("structure", ["paper16", "reduced4"])
def test_infeasible_request(structure, ts16, ts4):
    ts = ts16 if structure == "paper16" else ts4
    with pytest.raises(InfeasibleError) as info:
        synthesize(ts, DesignOptions(alpha=200.0, mu=0.01))
    msg = str(info.value)
    assert "infeasible" in msg and "alpha=200" in msg and "mu=0.01" in msg
    assert "\n" not in msg


def test_x0_outside_region():
    ts = build_ts_model(structure="reduced4", region=Region(delta_max=1.0))
    x0 = (1.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(DesignError) as info:
        synthesize(ts, DesignOptions(x0=x0))
    assert not isinstance(info.value, InfeasibleError | SolverFailure)
    assert "region" in str(info.value)
    with pytest.raises(DesignError, match="region"):
        max_alpha(ts, DesignOptions(x0=x0))


def test_verify_catches_flipped_gain(ts16, design16):
    d = design16
    assert verify_design(ts16, d.options, d.P, d.K).verified
    K = d.K.copy()
    K[0] = -K[0]
    v = verify_design(ts16, d.options, d.P, K)
    assert not v.verified
    assert v.failures and any("stability" in f for f in v.failures)
    assert v.max_eig > 0
    # the independent check agrees that this design is broken
    L = np.linalg.cholesky(d.P)
    A0 = ts16.A[0] + ts16.B @ K[0][None, :]
    H = A0.T @ d.P + d.P @ A0 + 6.0 * d.P
    assert normalized_max_eig(H, L) > 0


def test_verify_catches_scaled_gains(ts4, design4):
    v = verify_design(ts4, design4.options, design4.P, 3.0 * design4.K)
    assert not v.verified and any("input bound" in f for f in v.failures)


@pytest.mark.parametrize("kind", ["negated", "indefinite"])
def test_verify_rejects_non_pd_P(ts4, design4, kind):
    P = design4.P
    if kind == "negated":
        bad = -P
    else:
        lam, V = np.linalg.eigh(P)
        lam[0] = -lam[0]
        bad = V @ np.diag(lam) @ V.T
    v = verify_design(ts4, design4.options, bad, design4.K)
    assert not v.verified
    assert v.failures


# --- options ---------------------------------------------------------------------------------

def test_relaxed_reduced4(ts4):
    d = synthesize(ts4, DesignOptions(relaxed=True))
    assert d.verification.verified
    n, _ = check_numpy(ts4, d.P, d.K, 3.0, 10.0, PAPER_X0, relaxed=True)
    assert n == 4 + 12
    assert len(conditions.pair_terms(4, relaxed=True)) == 16
    assert d.verification.n_lmis == 1 + 16 + 1 + 4 + 2


def test_pole_radius_reduced4(ts4, design4):
    R = 2000.0  # the unconstrained design's vertex poles reach ~1.3e3 1/s
    d = synthesize(ts4, DesignOptions(pole_radius=R))
    assert d.verification.verified
    check_numpy(ts4, d.P, d.K, 3.0, 10.0, PAPER_X0)
    for eigs in vertex_eigs(ts4, d.K):
        assert np.abs(eigs).max() < R
        assert eigs.real.max() < -3.0
    # the disk LMI, P-form: ‖Lᵀ (A_j + B K_j) L⁻ᵀ‖₂ < R bounds every eigenvalue
    L = np.linalg.cholesky(d.P)
    for A, Kj in zip(ts4.A, d.K, strict=True):
        Acl = A + ts4.B @ Kj[None, :]
        M = L.T @ Acl @ np.linalg.inv(L.T)
        assert np.linalg.norm(M, 2) < R
    assert d.verification.max_pole_norm < R


def test_max_alpha_reduced4(ts4):
    opts = DesignOptions(mu=10.0)
    d = max_alpha(ts4, opts)
    a = d.options.alpha
    assert d.verification.verified
    assert a >= 3.0
    check_numpy(ts4, d.P, d.K, a, 10.0, PAPER_X0)
    for eigs in vertex_eigs(ts4, d.K):
        assert eigs.real.max() < -a
    with pytest.raises((InfeasibleError, SolverFailure)):
        synthesize(ts4, replace(opts, alpha=1.1 * a))


# --- JSON ------------------------------------------------------------------------------------

def test_json_round_trip(tmp_path, design16):
    path = tmp_path / "d.json"
    save_design(design16, path)
    back = load_design(path)
    np.testing.assert_array_equal(back.K, design16.K)
    np.testing.assert_array_equal(back.P, design16.P)
    assert back.ts.structure == "paper16"
    assert back.ts.z_min == design16.ts.z_min and back.ts.z_max == design16.ts.z_max
    np.testing.assert_array_equal(back.ts.A, design16.ts.A)
    assert back.options == design16.options
    assert back.verification.verified


def _write(tmp_path, data, name="bad.json"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def _mutations(design):
    from control_design.design import design_to_dict

    base = design_to_dict(design)

    def wrong_shape(d):
        d["gains"] = d["gains"][:-1]

    def ragged(d):
        d["gains"][0] = d["gains"][0][:5]

    def wrong_P(d):
        d["P"] = [row[:5] for row in d["P"]]

    def missing_gains(d):
        del d["gains"]

    def missing_params(d):
        del d["params"]

    def flipped(d):
        d["gains"][0] = [-v for v in d["gains"][0]]

    def bad_format(d):
        d["format"] = "something-else"

    def bad_param(d):
        d["params"]["J_arm"] = -1.0

    out = {}
    for f in (wrong_shape, ragged, wrong_P, missing_gains, missing_params, flipped, bad_format, bad_param):
        d = json.loads(json.dumps(base))
        f(d)
        out[f.__name__] = d
    return out


@pytest.mark.parametrize(
    "case",
    ["wrong_shape", "ragged", "wrong_P", "missing_gains", "missing_params", "flipped", "bad_format",
     "bad_param", "invalid_json", "not_an_object", "missing_file"],
)
def test_load_design_rejects(tmp_path, design4, case):
    if case == "invalid_json":
        path = _write(tmp_path, '{"gains": [1, 2,')
    elif case == "not_an_object":
        path = _write(tmp_path, "[1, 2, 3]")
    elif case == "missing_file":
        path = tmp_path / "nope.json"
    else:
        path = _write(tmp_path, _mutations(design4)[case])
    with pytest.raises(DesignError) as info:
        load_design(path)
    msg = str(info.value)
    assert "\n" not in msg and msg
    expected = {
        "missing_gains": "gains",
        "missing_params": "params",
        "flipped": "verification",
        "invalid_json": "JSON",
        "missing_file": "not found",
        "bad_param": "J_arm",
    }.get(case)
    if expected:
        assert expected in msg, msg


# --- guaranteed cost (objective "cost") ------------------------------------------------------

COST_REGION = Region(scenario.COST_DELTA_MAX, scenario.COST_OMEGA_MAX)
COST_OPTIONS = DesignOptions(objective="cost", mu=scenario.COST_MU)


@pytest.fixture(scope="module")
def ts4_cost():
    return build_ts_model(structure="reduced4", region=COST_REGION)


@pytest.fixture(scope="module")
def cost4(ts4_cost):
    return synthesize(ts4_cost, COST_OPTIONS)


def cost_pair_matrices(ts, P, K, alpha, Q, R):
    """Yield V̇ + 2αV + xᵀQx + R·u² as a quadratic form on each basic pair, written out by hand.

    (i, i): HᵢᵢᵀP + … + Q + KᵢᵀRKᵢ; (i < j), the sum of the two, whose input term is the Schur
    complement of Ωᵢⱼ + Ωⱼᵢ: 2Q + (Kᵢ + Kⱼ)ᵀR(Kᵢ + Kⱼ)/2.
    """
    Qm = np.diag(Q)
    r = len(ts.A)
    H = [[None] * r for _ in range(r)]
    for i in range(r):
        for j in range(r):
            Acl = ts.A[i] + ts.B @ K[j][None, :]
            H[i][j] = Acl.T @ P + P @ Acl + 2.0 * alpha * P
    for i in range(r):
        yield H[i][i] + Qm + R * np.outer(K[i], K[i])
        for j in range(i + 1, r):
            k = K[i] + K[j]
            yield H[i][j] + H[j][i] + 2.0 * Qm + 0.5 * R * np.outer(k, k)


def test_cost_design_certificate(ts4_cost, cost4):
    d, v = cost4, cost4.verification
    o = d.options
    assert v.verified, v.failures
    assert o.objective == "cost" and o.Q == scenario.DEFAULT_COST_Q and o.R == scenario.DEFAULT_COST_R
    check_numpy(ts4_cost, d.P, d.K, o.alpha, o.mu, PAPER_X0)  # decay, input bound, region as ever
    Pc = v.cost_level * d.P
    worst = max(normalized_max_eig(M, np.linalg.cholesky(Pc))
                for M in cost_pair_matrices(ts4_cost, Pc, d.K, o.alpha, o.Q, o.R))
    assert worst <= 1e-9, worst
    # the level is the smallest one: 0.1 % less breaks a pair
    Pl = 0.999 * Pc
    assert max(normalized_max_eig(M, np.linalg.cholesky(Pl))
               for M in cost_pair_matrices(ts4_cost, Pl, d.K, o.alpha, o.Q, o.R)) > 0
    x0 = np.asarray(PAPER_X0)
    assert v.cost_bound == pytest.approx(x0 @ Pc @ x0, rel=1e-12)
    # a tampered gain loses the certificate
    assert not verify_design(ts4_cost, o, d.P, 1.5 * d.K).verified


def _cost_along(ts, d, x0, t_end):
    """J(t_end) and x(t_end) of the nonlinear plant under the continuous PDC law (scipy, not the master)."""
    from scipy.integrate import solve_ivp

    from cosim.analysis.reference import pdc_law
    from plant_fmu import model

    u, _ = pdc_law(d)
    Q, R = np.diag(d.options.Q), d.options.R

    def f(t, y):
        x = y[:6]
        tau = u(x)
        return [*model.derivatives(ts.params, x, tau), x @ Q @ x + R * tau * tau]

    sol = solve_ivp(f, (0.0, t_end), [*x0, 0.0], method="DOP853", rtol=1e-8, atol=1e-11)
    assert sol.success
    return sol.y[6, -1], sol.y[:6, -1]


def test_cost_bound_holds_in_simulation(ts4_cost, cost4):
    """J(T) + V(x(T)) ≤ V(x0), V = γxᵀPx, from the paper's x0 and random x0 in the ellipsoid."""
    d = cost4
    Pc = d.verification.cost_level * d.P
    rng = np.random.default_rng(13)
    L = np.linalg.cholesky(d.P)
    starts = [np.asarray(PAPER_X0)]
    for _ in range(2):
        z = rng.normal(size=6)
        z *= rng.uniform(0.3, 1.0) / np.linalg.norm(z)
        starts.append(np.linalg.solve(L.T, z))  # xᵀPx = |z|² ≤ 1
    for x0 in starts:
        assert ts4_cost.in_region(x0)
        J, xT = _cost_along(ts4_cost, d, x0, 0.5)
        bound = x0 @ Pc @ x0
        assert J + xT @ Pc @ xT <= bound * (1 + 1e-7), (x0, J, bound)
        assert J > 0.2 * bound  # and the bound is not vacuous
        if x0 is starts[0]:
            assert J <= d.verification.cost_bound


def test_cost_bound_scales_with_the_weights(ts4_cost, cost4):
    """(kQ, kR) multiplies the optimal bound by k: the LMIs are homogeneous in (Q, R, level)."""
    o = cost4.options
    d = synthesize(ts4_cost, replace(o, Q=tuple(10.0 * q for q in o.Q), R=10.0 * o.R))
    assert d.verification.verified
    assert d.verification.cost_bound == pytest.approx(10.0 * cost4.verification.cost_bound, rel=2e-3)


def test_cost_infeasible_request(ts4_cost):
    with pytest.raises(InfeasibleError) as info:
        synthesize(ts4_cost, replace(COST_OPTIONS, alpha=200.0, mu=0.01))
    msg = str(info.value)
    assert "infeasible" in msg and "cost Q=" in msg and "\n" not in msg


@pytest.mark.parametrize("kw, match", [
    (dict(objective="cost", Q=(1.0, 0, 0, 0, 0, -1.0)), "Q must"),
    (dict(objective="cost", Q=(1.0, 0, 0)), "Q must"),
    (dict(objective="cost", R=0.0), "R must"),
    (dict(Q=(1.0,) * 6), "objective 'cost'"),
    (dict(objective="lq"), "objective must"),
])
def test_cost_options_rejected(kw, match):
    with pytest.raises(ValueError, match=match):
        DesignOptions(**kw)


def test_cost_json_round_trip(tmp_path, cost4):
    path = tmp_path / "c.json"
    save_design(cost4, path)
    data = json.loads(path.read_text())
    assert data["options"]["objective"] == "cost" and data["options"]["Q"] == list(scenario.DEFAULT_COST_Q)
    back = load_design(path)
    assert back.options == cost4.options
    assert back.verification.cost_bound == pytest.approx(cost4.verification.cost_bound, rel=1e-12)


# --- rounding and max-alpha defects (issue 13) -----------------------------------------------

@pytest.mark.parametrize("alpha, mu", [(1, 8), (3, 12), (1, 12.5), (2, 12.5), (2, 15)])
def test_rounding_points_verify(ts4, alpha, mu):
    """Points the LMIs prove but whose answer missed the input bound by 1e-9..1e-6 relative."""
    d = synthesize(ts4, DesignOptions(alpha=alpha, mu=mu))
    assert d.verification.verified
    check_numpy(ts4, d.P, d.K, alpha, mu, PAPER_X0)


def test_max_alpha_monotone_in_mu(ts4):
    alphas = {mu: max_alpha(ts4, DesignOptions(mu=mu)) for mu in (11.0, 12.0, 13.0)}
    a = {mu: d.options.alpha for mu, d in alphas.items()}
    assert a[11.0] > 5.0  # 5.53 (docs/design.md)
    assert a[12.0] >= a[11.0] * (1 - 0.02) and a[13.0] >= a[12.0] * (1 - 0.02), a
    check_numpy(ts4, alphas[12.0].P, alphas[12.0].K, a[12.0], 12.0, PAPER_X0)


def test_max_alpha_unverified_probe_is_not_infeasible(ts4, monkeypatch):
    """A probe that solves but never verifies (forced here at alpha = 3) moves the bisection up."""
    from control_design import synthesis

    real = synthesis.verify_design

    def fails_at_3(ts, options, P, K):
        v = real(ts, options, P, K)
        return replace(v, verified=False, failures=("forced",)) if options.alpha == 3.0 else v

    monkeypatch.setattr(synthesis, "verify_design", fails_at_3)
    seen = []
    d = max_alpha(ts4, DesignOptions(mu=10.0), progress=lambda a, outcome: seen.append((a, outcome)))
    assert (3.0, "solved, not verified") in seen
    assert all(o in ("verified", "verified after retry", "infeasible", "solved, not verified") for _, o in seen)
    assert d.options.alpha > 5.0 and d.verification.verified
    assert any("not verified at alpha = 3" in n for n in d.notes)
