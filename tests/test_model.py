"""Plant physics (plant_fmu.model) against docs/model.md §1, re-derived independently here."""

from __future__ import annotations

import math
import re
from dataclasses import asdict, fields, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from plant_fmu import model
from plant_fmu.model import ArmParams

P0 = ArmParams()

# Table 1 of the paper and the docs/model.md defaults (typed in the contract).
CONTRACT_DEFAULTS = {
    "J_motor": 6.3e-3,
    "J_gear": 40e-3,
    "J_arm": 13e-3,
    "K_arm": 6.0,
    "d_gb": 35e-3,
    "d_arm": 95e-3,
    "k_gb1": 20.0,
    "k_gb3": 10.0,
    "F_c": 0.05,
    "F_s": 0.08,
    "v_s": 0.1,
    "F_v": 0.01,
    "v_eps": 0.01,
}

POSITIVE = ("J_motor", "J_gear", "J_arm", "v_s", "v_eps")
NONNEGATIVE = ("K_arm", "d_gb", "d_arm", "k_gb1", "k_gb3", "F_c", "F_s", "F_v")
ALL_NAMES = POSITIVE + NONNEGATIVE

finite = dict(allow_nan=False, allow_infinity=False)
# Bounded away from subnormals: products with subnormal numbers lose relative precision.
nonzero_omega = st.one_of(
    st.floats(1e-200, 1e6, **finite), st.floats(-1e6, -1e-200, **finite)
)
angle = st.floats(-20.0, 20.0, **finite)
speed = st.floats(-100.0, 100.0, **finite)
states = st.tuples(angle, angle, angle, speed, speed, speed)
torques = st.floats(-100.0, 100.0, **finite)


def positive(lo, hi):
    """Floats in [lo, hi]; a zero lower bound means exactly 0 or at least 1e-6 (no subnormals)."""
    if lo == 0.0:
        return st.one_of(st.just(0.0), st.floats(1e-6, hi, **finite))
    return st.floats(lo, hi, **finite)


params_strategy = st.builds(
    ArmParams,
    J_motor=positive(1e-4, 1.0),
    J_gear=positive(1e-4, 1.0),
    J_arm=positive(1e-4, 1.0),
    K_arm=positive(0.0, 100.0),
    d_gb=positive(0.0, 1.0),
    d_arm=positive(0.0, 1.0),
    k_gb1=positive(0.0, 100.0),
    k_gb3=positive(0.0, 100.0),
    F_c=positive(0.0, 1.0),
    F_s=positive(0.0, 1.0),
    v_s=positive(1e-3, 10.0),
    F_v=positive(0.0, 1.0),
    v_eps=positive(1e-4, 1.0),
)


# --- independent formulas (docs/model.md §1) -----------------------------------------------

def tau_f_ref(p: ArmParams, w):
    w = np.asarray(w, dtype=float)
    level = p.F_c + (p.F_s - p.F_c) * np.exp(-((w / p.v_s) ** 2))
    return level * np.tanh(w / p.v_eps) + p.F_v * w


def eom_ref(p: ArmParams, x, u):
    """The three equations of motion of docs/model.md §1, written out term by term.

    Returns (xdot, scale) where scale[i] is the sum of the absolute values of the
    terms of equation i, the natural size against which rounding is measured.
    """
    th_m, th_g, th_a, w_m, w_g, w_a = (float(v) for v in x)
    delta = th_m - th_g
    t_gb = p.k_gb1 * delta + p.k_gb3 * delta**3
    t_f = float(tau_f_ref(p, w_m))
    motor = [-t_gb, -p.d_gb * (w_m - w_g), -t_f, u]
    gear = [t_gb, p.d_gb * (w_m - w_g), -p.K_arm * (th_g - th_a), -p.d_arm * (w_g - w_a)]
    arm = [p.K_arm * (th_g - th_a), p.d_arm * (w_g - w_a)]
    xdot = np.array([w_m, w_g, w_a, sum(motor) / p.J_motor, sum(gear) / p.J_gear, sum(arm) / p.J_arm])
    # Each term itself carries rounding of its ingredients (Δ, Δ³, exp, tanh ...).
    extra = [p.k_gb1 * abs(delta) + p.k_gb3 * abs(delta) ** 3 + abs(p.F_v * w_m)
             + (p.F_c + abs(p.F_s - p.F_c)) * abs(math.tanh(w_m / p.v_eps)) + 1e-300]
    scale = np.array([
        abs(w_m), abs(w_g), abs(w_a),
        (sum(abs(t) for t in motor) + extra[0] + p.k_gb1 * (abs(th_m) + abs(th_g))
         + p.k_gb3 * 3 * delta**2 * (abs(th_m) + abs(th_g))) / p.J_motor,
        (sum(abs(t) for t in gear) + extra[0] + p.k_gb1 * (abs(th_m) + abs(th_g))
         + p.k_gb3 * 3 * delta**2 * (abs(th_m) + abs(th_g))) / p.J_gear,
        sum(abs(t) for t in arm) / p.J_arm + p.K_arm * (abs(th_g) + abs(th_a)) / p.J_arm,
    ])
    return xdot, scale


def energy(p: ArmParams, x):
    th_m, th_g, th_a, w_m, w_g, w_a = x
    d = th_m - th_g
    kinetic = 0.5 * (p.J_motor * w_m**2 + p.J_gear * w_g**2 + p.J_arm * w_a**2)
    return kinetic + p.k_gb1 * d**2 / 2 + p.k_gb3 * d**4 / 4 + p.K_arm * (th_g - th_a) ** 2 / 2


# --- defaults and validation ---------------------------------------------------------------

def test_defaults_match_contract():
    assert asdict(P0) == CONTRACT_DEFAULTS
    assert {f.name for f in fields(ArmParams)} == set(CONTRACT_DEFAULTS)
    assert set(model.PARAMETER_INFO) == set(CONTRACT_DEFAULTS)


def _names_param(message: str, name: str) -> bool:
    return re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}(?![A-Za-z0-9_])", message) is not None


@pytest.mark.parametrize(
    "name,value",
    [(n, v) for n in POSITIVE for v in (0.0, -0.0, -1e-3, -5.0)]
    + [(n, v) for n in NONNEGATIVE for v in (-1e-12, -1.0)]
    + [(n, v) for n in ALL_NAMES for v in (math.nan, math.inf, -math.inf)],
)
def test_invalid_parameter_raises_naming_it(name, value):
    with pytest.raises(ValueError) as info:
        ArmParams(**{name: value})
    msg = str(info.value)
    assert _names_param(msg, name), msg
    assert "\n" not in msg
    # the same through from_dict
    with pytest.raises(ValueError) as info:
        ArmParams.from_dict({name: value})
    assert _names_param(str(info.value), name)


@pytest.mark.parametrize("name", NONNEGATIVE)
def test_zero_allowed_for_nonnegative_parameters(name):
    p = ArmParams(**{name: 0.0})
    assert getattr(p, name) == 0.0


def test_from_dict_rejects_unknown_names():
    with pytest.raises(ValueError) as info:
        ArmParams.from_dict({"J_motor": 1e-2, "J_motr": 1.0, "zzz": 2})
    msg = str(info.value)
    assert "J_motr" in msg and "zzz" in msg


def test_from_dict_accepts_known_names():
    p = ArmParams.from_dict({"J_arm": 0.02, "k_gb3": 0})
    assert p == replace(P0, J_arm=0.02, k_gb3=0.0)


# --- friction and gearbox --------------------------------------------------------------------

@settings(max_examples=500, deadline=None)
@given(w=nonzero_omega, p=st.one_of(st.just(P0), params_strategy))
def test_secant_times_omega_is_friction_torque(w, p):
    lhs = model.friction_secant(p, w) * w
    rhs = model.friction_torque(p, w)
    assert lhs == pytest.approx(rhs, rel=1e-12, abs=0.0)


def test_friction_secant_continuous_at_zero():
    p = P0
    limit = p.F_s / p.v_eps + p.F_v
    assert model.friction_secant(p, 0.0) == pytest.approx(limit, rel=1e-15)
    # Hand-derived: K_f(ω) = level(ω)·tanh(s)/s/v_eps + F_v with s = ω/v_eps, so
    # |K_f(ω) − limit| ≤ C·ω² with C = F_s/(3 v_eps³) + |F_s − F_c|/(v_s² v_eps).
    C = p.F_s / (3 * p.v_eps**3) + abs(p.F_s - p.F_c) / (p.v_s**2 * p.v_eps)
    for w in (1e-9, -1e-9, 1e-6, -1e-6):
        k = model.friction_secant(p, w)
        assert k <= limit * (1 + 1e-15)
        assert abs(k - limit) <= 1.5 * C * w * w + 4e-16 * limit
    assert model.friction_secant(p, 1e-9) == pytest.approx(limit, rel=1e-12)
    assert model.friction_secant(p, 1e-6) == pytest.approx(limit, rel=1e-8)
    # Around the branch switch at |s| = 1e-4 the two formulas agree.
    for s in (0.99999e-4, 1.00001e-4):
        w = s * p.v_eps
        exact = float(tau_f_ref(p, w)) / w
        assert model.friction_secant(p, w) == pytest.approx(exact, rel=1e-12)


def test_friction_secant_limit_is_derivative_of_torque_at_zero():
    p = P0
    h = 1e-7
    central = (model.friction_torque(p, h) - model.friction_torque(p, -h)) / (2 * h)
    # truncation error ~ τ'''(0) h²/6 with τ''' ~ 2 F_s/v_eps³: ~3e-10, i.e. ~4e-11 relative
    assert model.friction_secant(p, 0.0) == pytest.approx(central, rel=1e-8)


@settings(max_examples=300, deadline=None)
@given(w=st.floats(-1e4, 1e4, **finite), p=st.one_of(st.just(P0), params_strategy))
def test_friction_torque_odd_and_secant_even(w, p):
    assert model.friction_torque(p, -w) == pytest.approx(-model.friction_torque(p, w), rel=1e-15, abs=0)
    assert model.friction_secant(p, -w) == pytest.approx(model.friction_secant(p, w), rel=1e-15, abs=0)
    # The level F_c + (F_s − F_c)·exp(−r²) cancels when F_s < F_c and r is small, so
    # rounding is measured against the size of its terms, not of the result.
    size = (p.F_c + abs(p.F_s - p.F_c)) * abs(math.tanh(w / p.v_eps)) + p.F_v * abs(w)
    assert abs(model.friction_torque(p, w) - float(tau_f_ref(p, w))) <= 1e-13 * size + 1e-300
    # level ≥ 0 and tanh(s)/s > 0, so K_f ≥ F_v
    assert model.friction_secant(p, w) >= p.F_v * (1 - 1e-15)


@settings(max_examples=300, deadline=None)
@given(d=st.floats(-10.0, 10.0, **finite), p=st.one_of(st.just(P0), params_strategy))
def test_gearbox_torque_cubic(d, p):
    expected = p.k_gb1 * d + p.k_gb3 * d**3
    assert model.gearbox_torque(p, d) == pytest.approx(expected, rel=1e-13, abs=1e-300)
    assert model.gearbox_stiffness(p, d) == pytest.approx(p.k_gb1 + p.k_gb3 * d * d, rel=1e-14)
    assert model.gearbox_torque(p, -d) == -model.gearbox_torque(p, d)


# --- vector field ----------------------------------------------------------------------------

@settings(max_examples=500, deadline=None)
@given(x=states, u=torques, p=st.one_of(st.just(P0), params_strategy))
def test_derivatives_match_equations_of_motion(x, u, p):
    f = np.array(model.derivatives(p, x, u))
    ref, scale = eom_ref(p, x, u)
    assert f.shape == (6,)
    assert np.all(np.abs(f - ref) <= 1e-12 * scale + 1e-300), (f, ref, scale)


@settings(max_examples=500, deadline=None)
@given(x=states, u=torques, p=st.one_of(st.just(P0), params_strategy))
def test_derivatives_equal_state_space_form(x, u, p):
    K_gb = model.gearbox_stiffness(p, x[0] - x[1])
    K_f = model.friction_secant(p, x[3])
    A = np.array(model.state_matrix(p, K_gb, K_f))
    B = np.array(model.input_vector(p))
    xv = np.array(x)
    f = np.array(model.derivatives(p, x, u))
    lin = A @ xv + B * u
    scale = np.abs(A) @ np.abs(xv) + np.abs(B * u)
    assert np.linalg.norm(f - lin) <= 1e-12 * (np.linalg.norm(f) + np.linalg.norm(scale)) + 1e-300
    # B = e4 / J_motor
    assert np.array_equal(B, np.array([0, 0, 0, 1 / p.J_motor, 0, 0]))


def test_state_matrix_entries_match_eq13():
    p = P0
    K_gb, K_f = 23.0, 0.7
    Jm, Jg, Ja = p.J_motor, p.J_gear, p.J_arm
    expected = np.zeros((6, 6))
    expected[0, 3] = expected[1, 4] = expected[2, 5] = 1.0
    expected[3] = [-K_gb / Jm, K_gb / Jm, 0, -(p.d_gb + K_f) / Jm, p.d_gb / Jm, 0]
    expected[4] = [K_gb / Jg, -(K_gb + p.K_arm) / Jg, p.K_arm / Jg, p.d_gb / Jg,
                   -(p.d_gb + p.d_arm) / Jg, p.d_arm / Jg]
    expected[5] = [0, p.K_arm / Ja, -p.K_arm / Ja, 0, p.d_arm / Ja, -p.d_arm / Ja]
    np.testing.assert_allclose(np.array(model.state_matrix(p, K_gb, K_f)), expected, rtol=1e-15)


# --- integration -----------------------------------------------------------------------------

CONSERVATIVE = replace(P0, F_c=0.0, F_s=0.0, F_v=0.0, d_gb=0.0, d_arm=0.0)


def test_rk4_conserves_energy_without_losses():
    p = CONSERVATIVE
    x = [0.3, -0.2, 0.1, 1.0, -2.0, 0.5]
    e0 = energy(p, x)
    h, n = 1e-5, 10_000  # 0.1 s
    worst = 0.0
    for k in range(n):
        x = model.rk4_step(p, x, 0.0, h)
        if k % 500 == 499:
            worst = max(worst, abs(energy(p, x) - e0))
    worst = max(worst, abs(energy(p, x) - e0))
    assert worst <= 1e-8 * e0
    # the motion is not trivial: the deflection changed substantially
    assert abs((x[0] - x[1]) - 0.5) > 1e-2


def test_rk4_energy_decreases_with_damping():
    p = replace(P0, F_c=0.0, F_s=0.0, F_v=0.0)
    x = [0.3, -0.2, 0.1, 1.0, -2.0, 0.5]
    energies = [energy(p, x)]
    for _ in range(2000):
        x = model.rk4_step(p, x, 0.0, 1e-5)
        energies.append(energy(p, x))
    assert np.all(np.diff(energies) <= 1e-12 * energies[0])
    assert energies[-1] < energies[0] * (1 - 1e-4)


@pytest.mark.parametrize(
    "p,x0,u",
    [
        (P0, [0.05, -0.02, 0.01, 0.5, -0.3, 0.2], 0.4),
        # ωm reverses here; with v_eps = 0.01 the tanh edge is crossed in ~2.5 µs, shorter
        # than one step of 1e-5 s, which no fixed-step RK4 resolves to 1e-9, so use a wider edge.
        (replace(P0, v_eps=0.5), [1.0, 0.2, -0.3, 3.0, -1.0, 0.5], -2.0),
        (CONSERVATIVE, [0.3, -0.2, 0.1, 1.0, -2.0, 0.5], 0.0),
    ],
)
def test_rk4_agrees_with_solve_ivp(p, x0, u):
    h, n = 1e-5, 5000  # 0.05 s
    check_every = 250
    times = [k * h for k in range(check_every, n + 1, check_every)]
    sol = solve_ivp(lambda t, x: eom_ref(p, x, u)[0], (0.0, n * h), x0, method="DOP853",
                    t_eval=times, rtol=1e-13, atol=1e-14)
    assert sol.success
    x = list(x0)
    got = []
    for k in range(1, n + 1):
        x = model.rk4_step(p, x, u, h)
        if k % check_every == 0:
            got.append(x)
    np.testing.assert_allclose(np.array(got), sol.y.T, rtol=0, atol=1e-9)


def test_rk4_step_is_fourth_order():
    """Halving h shrinks the one-step error by ~2⁵ (local error O(h⁵))."""
    p = P0
    x0 = [0.2, 0.1, 0.0, 2.0, -1.0, 0.3]
    errs = []
    for h in (2e-3, 1e-3):
        sol = solve_ivp(lambda t, x: eom_ref(p, x, 0.7)[0], (0.0, h), x0, method="DOP853",
                        rtol=1e-13, atol=1e-15)
        errs.append(np.linalg.norm(np.array(model.rk4_step(p, x0, 0.7, h)) - sol.y[:, -1]))
    assert 16 < errs[0] / errs[1] < 64


def test_boolean_rejected_directly():
    with pytest.raises(ValueError, match="J_arm"):
        ArmParams(J_arm=True)


def test_from_dict_rejects_boolean():
    with pytest.raises(ValueError, match="J_arm"):
        ArmParams.from_dict({"J_arm": True})
