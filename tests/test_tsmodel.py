"""T–S model (control_design.tsmodel) against the plant and docs/model.md §2."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from control_design.tsmodel import Region, build_ts_model, premise_bounds
from controller_fmu import pdc
from plant_fmu import model
from plant_fmu.model import ArmParams

P0 = ArmParams()
TWO_PI = 2.0 * math.pi
STRUCTURES = ("paper16", "reduced4")
TS = {s: build_ts_model(P0, s) for s in STRUCTURES}

finite = dict(allow_nan=False, allow_infinity=False)


# --- independent references ------------------------------------------------------------------

def K_gb_ref(p, delta):
    return p.k_gb1 + p.k_gb3 * np.asarray(delta, dtype=float) ** 2


def K_f_ref(p, w):
    """Secant friction τ_f(ω)/ω on a numpy array, with its limit F_s/v_eps + F_v at 0."""
    w = np.asarray(w, dtype=float)
    # Below 1e-100 the limit is exact to ~1e-196 (K_f − limit = O(ω²)); dividing by tiny or
    # subnormal ω would only lose precision.
    tiny = np.abs(w) < 1e-100
    safe = np.where(tiny, 1.0, w)
    level = p.F_c + (p.F_s - p.F_c) * np.exp(-((safe / p.v_s) ** 2))
    secant = (level * np.tanh(safe / p.v_eps) + p.F_v * safe) / safe
    return np.where(tiny, p.F_s / p.v_eps + p.F_v, secant)


def A_ref(p, K_gb, K_f):
    """A(x) of paper Eq. 13 written out from docs/model.md §1."""
    Jm, Jg, Ja = p.J_motor, p.J_gear, p.J_arm
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3] = [-K_gb / Jm, K_gb / Jm, 0.0, -(p.d_gb + K_f) / Jm, p.d_gb / Jm, 0.0]
    A[4] = [K_gb / Jg, -(K_gb + p.K_arm) / Jg, p.K_arm / Jg, p.d_gb / Jg, -(p.d_gb + p.d_arm) / Jg,
            p.d_arm / Jg]
    A[5] = [0.0, p.K_arm / Ja, -p.K_arm / Ja, 0.0, p.d_arm / Ja, -p.d_arm / Ja]
    return A


def A_paper16_vertex(p, z):
    """Vertex matrix of the 16-rule model: Eq. 16 with the (5,1) erratum."""
    z1, z2, z3, z4 = z
    A = A_ref(p, 0.0, 0.0)
    A[3, 0], A[3, 1], A[3, 3] = z1, z2, z3
    A[4, 1] = z4
    A[4, 0] = -z4 - p.K_arm / p.J_gear
    return A


def analytic_bounds(structure, p, region, n=1_000_001):
    """Premise ranges from the formulas: K_gb on a dense Δ grid, K_f on a dense ω grid."""
    kg = K_gb_ref(p, np.linspace(0.0, region.delta_max, n))
    kf = K_f_ref(p, np.linspace(0.0, region.omega_max, n))
    kg_lo, kg_hi, kf_lo, kf_hi = kg.min(), kg.max(), kf.min(), kf.max()
    Jm, Jg = p.J_motor, p.J_gear
    if structure == "reduced4":
        return (kg_lo, kf_lo), (kg_hi, kf_hi)
    return (
        (-kg_hi / Jm, kg_lo / Jm, -(p.d_gb + kf_hi) / Jm, -(kg_hi + p.K_arm) / Jg),
        (-kg_lo / Jm, kg_hi / Jm, -(p.d_gb + kf_lo) / Jm, -(kg_lo + p.K_arm) / Jg),
    )


def assert_bounds_close(got_lo, got_hi, ref_lo, ref_hi, rel=1e-6):
    for glo, ghi, rlo, rhi in zip(got_lo, got_hi, ref_lo, ref_hi, strict=True):
        span = abs(rhi - rlo) + 1e-300
        assert glo <= rlo and ghi >= rhi, (glo, rlo, ghi, rhi)
        # within 1e-6 relative of the extremes (relative to the value, or to the span when ~0)
        assert rlo - glo <= rel * max(abs(rlo), span)
        assert ghi - rhi <= rel * max(abs(rhi), span)


# --- strategies ------------------------------------------------------------------------------

@st.composite
def inside_states(draw):
    th_m = draw(st.floats(-10.0, 10.0, **finite))
    delta = draw(st.floats(-TWO_PI, TWO_PI, **finite))
    th_g = th_m - delta
    assume(abs(th_m - th_g) <= TWO_PI)  # rounding of θm − Δ could push it just outside
    th_a = draw(st.floats(-10.0, 10.0, **finite))
    w_m = draw(st.floats(-10.0, 10.0, **finite))
    w_g = draw(st.floats(-50.0, 50.0, **finite))
    w_a = draw(st.floats(-50.0, 50.0, **finite))
    return (th_m, th_g, th_a, w_m, w_g, w_a)


@st.composite
def outside_states(draw):
    x = list(draw(inside_states()))
    which = draw(st.sampled_from(("delta", "omega", "both")))
    sign = draw(st.sampled_from((-1.0, 1.0)))
    if which in ("delta", "both"):
        x[1] = x[0] - sign * draw(st.floats(TWO_PI * 1.0001, 30.0, **finite))
    if which in ("omega", "both"):
        x[3] = sign * draw(st.floats(10.01, 1e3, **finite))
    return tuple(x)


controls = st.floats(-50.0, 50.0, **finite)


# --- exactness -------------------------------------------------------------------------------

@pytest.mark.parametrize("structure", STRUCTURES)
def test_rule_counts_and_shapes(structure):
    ts = TS[structure]
    r = 16 if structure == "paper16" else 4
    assert ts.n_rules == r
    assert ts.A.shape == (r, 6, 6)
    assert ts.B.shape == (6, 1)
    np.testing.assert_array_equal(ts.B[:, 0], [0, 0, 0, 1 / P0.J_motor, 0, 0])
    assert len(ts.labels) == r
    assert ts.premises == pdc.STRUCTURES[structure]


@pytest.mark.parametrize("structure", STRUCTURES)
@settings(max_examples=2000, deadline=None)
@given(x=inside_states(), u=controls)
def test_vector_field_is_exact_in_region(structure, x, u):
    ts = TS[structure]
    f = np.array(model.derivatives(P0, x, u))
    g = ts.vector_field(x, u)
    A = A_ref(P0, float(K_gb_ref(P0, x[0] - x[1])), float(K_f_ref(P0, x[3])))
    xv = np.array(x)
    b_u = np.abs(ts.B[:, 0] * u)
    scale = np.linalg.norm(A, 2) * np.linalg.norm(xv) + np.linalg.norm(b_u)
    assert np.linalg.norm(g - f) <= 1e-9 * (np.linalg.norm(f) + scale), (g, f)
    # and the interpolated matrix itself is A(x)
    A_ts = np.tensordot(ts.weights(x), ts.A, axes=1)
    assert np.linalg.norm(A_ts - A) <= 1e-9 * np.linalg.norm(A)


@pytest.mark.parametrize("structure", STRUCTURES)
@settings(max_examples=1000, deadline=None)
@given(x=inside_states())
def test_weights_inside_region(structure, x):
    ts = TS[structure]
    w = ts.weights(x)
    assert w.shape == (ts.n_rules,)
    assert np.all(w >= 0.0)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert ts.in_region(x)
    z = ts.premise_values(x)
    assert pdc.in_bounds(z, ts.z_min, ts.z_max)
    # independent product of the memberships L1 = (z − z_min)/(z_max − z_min), MSB first
    L1 = [(zk - lo) / (hi - lo) for zk, lo, hi in zip(z, ts.z_min, ts.z_max, strict=True)]
    expected = [
        math.prod(l1 if bit else 1.0 - l1 for l1, bit in zip(L1, bits, strict=True))
        for bits in itertools.product((0, 1), repeat=len(z))
    ]
    np.testing.assert_allclose(w, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("structure", STRUCTURES)
@settings(max_examples=1000, deadline=None)
@given(x=outside_states())
def test_weights_and_flags_outside_region(structure, x):
    ts = TS[structure]
    w = ts.weights(x)
    assert np.all(w >= 0.0)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert not ts.in_region(x)
    assert not pdc.in_bounds(ts.premise_values(x), ts.z_min, ts.z_max)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_premises_match_definitions(structure):
    x = (0.7, -0.4, 0.2, 1.3, 0.0, 0.0)
    K_gb = float(K_gb_ref(P0, 1.1))
    K_f = float(K_f_ref(P0, 1.3))
    z = TS[structure].premise_values(x)
    if structure == "paper16":
        Jm, Jg = P0.J_motor, P0.J_gear
        expected = (-K_gb / Jm, K_gb / Jm, -(P0.d_gb + K_f) / Jm, -(K_gb + P0.K_arm) / Jg)
    else:
        expected = (K_gb, K_f)
    np.testing.assert_allclose(z, expected, rtol=1e-13)


# --- rule order ------------------------------------------------------------------------------

def test_paper16_rule_order_labels():
    labels = TS["paper16"].labels
    names = ("z1", "z2", "z3", "z4")

    def label(*sizes):
        return " and ".join(f"{n} is {s}" for n, s in zip(names, sizes, strict=True))

    assert labels[0] == label("Small", "Small", "Small", "Small")
    assert labels[8] == label("Big", "Small", "Small", "Small")
    assert labels[15] == label("Big", "Big", "Big", "Big")
    assert labels[1] == label("Small", "Small", "Small", "Big")
    assert len(set(labels)) == 16


def test_paper16_vertex_matrices():
    ts = TS["paper16"]
    lo, hi = ts.z_min, ts.z_max
    for j in range(16):
        bits = [(j >> (3 - k)) & 1 for k in range(4)]  # b1 is the most significant bit of j
        z = [hi[k] if b else lo[k] for k, b in enumerate(bits)]
        np.testing.assert_allclose(ts.A[j], A_paper16_vertex(P0, z), rtol=1e-14, atol=0)
    # rule 9: z1 Big, the rest Small
    A9 = ts.A[8]
    assert A9[3, 0] == hi[0]
    assert A9[3, 1] == lo[1] and A9[3, 3] == lo[2] and A9[4, 1] == lo[3]
    A1, A16 = ts.A[0], ts.A[15]
    assert (A1[3, 0], A1[3, 1], A1[3, 3], A1[4, 1]) == lo
    assert (A16[3, 0], A16[3, 1], A16[3, 3], A16[4, 1]) == hi


def test_reduced4_rule_order_and_vertices():
    ts = TS["reduced4"]
    assert ts.labels == (
        "K_gb is Small and K_f is Small",
        "K_gb is Small and K_f is Big",
        "K_gb is Big and K_f is Small",
        "K_gb is Big and K_f is Big",
    )
    (g_lo, f_lo), (g_hi, f_hi) = ts.z_min, ts.z_max
    for j, (g, f) in enumerate([(g_lo, f_lo), (g_lo, f_hi), (g_hi, f_lo), (g_hi, f_hi)]):
        np.testing.assert_allclose(ts.A[j], A_ref(P0, g, f), rtol=1e-14, atol=0)


def test_weights_at_rest_pick_the_expected_corner():
    # At Δ = 0, ωm = 0: K_gb = k_gb1 (its minimum) and K_f = F_s/v_eps + F_v (its maximum).
    x = (0.3, 0.3, -0.1, 0.0, 2.0, -1.0)
    # paper16: z1 = −K_gb/Jm at its max (Big), z2 min (Small), z3 min (Small), z4 max (Big)
    # → bits 1001 → rule 10 (index 9)
    w16 = TS["paper16"].weights(x)
    assert w16[9] == pytest.approx(1.0, abs=1e-6)
    # reduced4: K_gb Small, K_f Big → rule 2 (index 1)
    w4 = TS["reduced4"].weights(x)
    assert w4[1] == pytest.approx(1.0, abs=1e-6)


# --- premise bounds --------------------------------------------------------------------------

def test_default_bounds_analytic():
    p = P0
    kg_lo, kg_hi = p.k_gb1, p.k_gb1 + p.k_gb3 * TWO_PI**2
    kf_hi = p.F_s / p.v_eps + p.F_v
    grid = K_f_ref(p, np.linspace(0.0, 10.0, 1_000_001))
    kf_lo = grid.min()
    lo, hi = TS["reduced4"].z_min, TS["reduced4"].z_max
    assert lo[0] <= kg_lo and hi[0] >= kg_hi
    assert lo[0] == pytest.approx(kg_lo, rel=1e-6) and hi[0] == pytest.approx(kg_hi, rel=1e-6)
    assert lo[1] <= grid.min() and hi[1] >= grid.max()
    assert lo[1] == pytest.approx(kf_lo, rel=1e-6) and hi[1] == pytest.approx(kf_hi, rel=1e-6)
    # paper16 bounds as linear images of the same ranges
    Jm, Jg = p.J_motor, p.J_gear
    ref_lo = (-kg_hi / Jm, kg_lo / Jm, -(p.d_gb + kf_hi) / Jm, -(kg_hi + p.K_arm) / Jg)
    ref_hi = (-kg_lo / Jm, kg_hi / Jm, -(p.d_gb + kf_lo) / Jm, -(kg_lo + p.K_arm) / Jg)
    assert_bounds_close(TS["paper16"].z_min, TS["paper16"].z_max, ref_lo, ref_hi)


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize(
    "params,region",
    [
        (P0, Region()),
        (P0, Region(delta_max=1.0, omega_max=5.0)),
        (P0, Region(delta_max=0.1, omega_max=0.05)),
        (replace(P0, k_gb3=40.0, J_motor=2 * P0.J_motor), Region()),
        (replace(P0, F_s=0.2, v_eps=0.05, F_v=0.0), Region(omega_max=2.0)),
        (replace(P0, k_gb1=5.0, K_arm=1.0, J_gear=0.1), Region(delta_max=3.0)),
    ],
    ids=["default", "small-region", "tiny-region", "stiff-heavy", "friction", "soft"],
)
def test_bounds_follow_params_and_region(structure, params, region):
    lo, hi = premise_bounds(structure, params, region)
    ref_lo, ref_hi = analytic_bounds(structure, params, region)
    assert_bounds_close(lo, hi, ref_lo, ref_hi)


def test_smaller_region_narrows_bounds():
    big = premise_bounds("reduced4", P0, Region())
    small = premise_bounds("reduced4", P0, Region(delta_max=1.0, omega_max=5.0))
    # K_gb max: k1 + k3·δ²
    assert small[1][0] == pytest.approx(P0.k_gb1 + P0.k_gb3 * 1.0, rel=1e-6)
    # K_f min at ω = 5: F_c·tanh(500)/5 + F_v (the Stribeck term has vanished)
    assert small[0][1] == pytest.approx(P0.F_c / 5.0 + P0.F_v, rel=1e-6)
    assert small[0][1] > big[0][1] and small[1][0] < big[1][0]
    # the other ends are the same physical values (K_gb at Δ = 0, K_f at ω = 0); only the
    # span-relative padding differs
    assert small[0][0] == pytest.approx(big[0][0], rel=1e-6)
    assert small[1][1] == pytest.approx(big[1][1], rel=1e-6)


def test_different_params_change_model():
    p = replace(P0, k_gb3=20.0, J_motor=1e-2)
    ts = build_ts_model(p, "paper16", Region(delta_max=2.0))
    assert ts.z_max[1] == pytest.approx((p.k_gb1 + p.k_gb3 * 4.0) / p.J_motor, rel=1e-6)
    assert ts.z_min[1] == pytest.approx(p.k_gb1 / p.J_motor, rel=1e-6)
    # exact for this model too
    rng = np.random.default_rng(1)
    for _ in range(200):
        x = rng.uniform(-1, 1, 6) * [3, 3, 3, 10, 20, 20]
        x[1] = x[0] - rng.uniform(-2.0, 2.0)
        if not ts.in_region(x):
            continue
        u = rng.uniform(-50, 50)
        f = np.array(model.derivatives(p, x, u))
        assert np.linalg.norm(ts.vector_field(x, u) - f) <= 1e-9 * (np.linalg.norm(f) + 1e3)


def test_degenerate_premise_constant_stiffness():
    """k_gb3 = 0 makes K_gb constant; the model must stay exact and the weights valid."""
    p = replace(P0, k_gb3=0.0)
    for structure in STRUCTURES:
        ts = build_ts_model(p, structure)
        x = (0.5, -0.5, 0.2, 3.0, 1.0, -1.0)
        w = ts.weights(x)
        assert np.all(w >= 0) and w.sum() == pytest.approx(1.0, abs=1e-12)
        f = np.array(model.derivatives(p, x, 2.0))
        assert np.linalg.norm(ts.vector_field(x, 2.0) - f) <= 1e-9 * np.linalg.norm(f)
        assert pdc.in_bounds(ts.premise_values(x), ts.z_min, ts.z_max)


def test_unknown_structure_rejected():
    with pytest.raises(ValueError, match="structure"):
        build_ts_model(P0, "paper8")


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_region_validation(bad):
    with pytest.raises(ValueError, match="delta_max"):
        Region(delta_max=bad)
    with pytest.raises(ValueError, match="omega_max"):
        Region(omega_max=bad)


# --- known bug (see report): the refined maximum of a premise is discarded ----------------------

@pytest.mark.parametrize("structure", STRUCTURES)
def test_interior_friction_maximum_is_bounded(structure):
    # F_s < F_c: K_f rises from F_v at ω = 0 to an interior maximum near ω ≈ 0.112 rad/s.
    p = replace(P0, F_s=0.0, F_c=0.05)
    ts = build_ts_model(p, structure)
    ref_lo, ref_hi = analytic_bounds(structure, p, ts.region)
    w_peak = 0.11209  # location of the maximum on a 1e-5 grid
    x = (0.1, 0.0, 0.0, w_peak, 0.0, 0.0)
    assert ts.in_region(x)
    assert pdc.in_bounds(ts.premise_values(x), ts.z_min, ts.z_max)
    assert_bounds_close(ts.z_min, ts.z_max, ref_lo, ref_hi)
