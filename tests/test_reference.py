"""Reference simulations (cosim.analysis.reference) of the paper scenario and the metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from control_design.conditions import DesignOptions
from control_design.scenario import PAPER_X0
from control_design.synthesis import synthesize
from control_design.tsmodel import build_ts_model
from cosim.analysis.metrics import settling_time, summarize
from cosim.analysis.reference import simulate_continuous, simulate_sampled

THETA0 = math.radians(2.0)
MU = 10.0


@pytest.fixture(scope="module")
def design():
    return synthesize(build_ts_model(structure="paper16"), DesignOptions())


@pytest.fixture(scope="module")
def continuous(design):
    # 0.2 ms output grid: finer than the fastest closed-loop time constant (~1/1500 s)
    return simulate_continuous(design, PAPER_X0, t_end=3.0, n_out=15001)


def test_paper_scenario_settles(continuous):
    tr = continuous
    err = tr.x[:, 2]  # θ_ref = 0
    assert err[0] == pytest.approx(THETA0)
    band = 0.02 * THETA0
    outside = np.flatnonzero(np.abs(err) > band)
    assert outside.size and outside[-1] < len(err) - 1
    t_settle = tr.t[outside[-1] + 1]
    assert t_settle < 1.5
    assert np.all(np.abs(err[tr.t >= t_settle]) <= band)
    assert settling_time(tr.t, err) == pytest.approx(t_settle)
    s = summarize(tr.t, tr.x[:, 2], tr.x[:, 5], tr.tau)
    assert s["settling_time_s"] == pytest.approx(t_settle)
    assert abs(s["final_arm_error_rad"]) < 1e-4 * THETA0
    print(f"\nsettling time {t_settle:.3f} s (paper 1.5 s), peak |omega_arm| "
          f"{s['peak_arm_velocity_rad_s']:.3f} rad/s (paper 7.8), peak |tau| {s['peak_torque_Nm']:.3f} N.m")


def test_paper_scenario_input_bound_and_region(design, continuous):
    tr = continuous
    assert np.abs(tr.tau).max() <= MU
    ts = design.ts
    # tau recomputed from the states with the T–S model's weights: u = Σ w_j K_j x
    w = np.array([ts.weights(x) for x in tr.x])
    np.testing.assert_allclose(w, tr.w, rtol=0, atol=1e-12)
    u = np.einsum("nj,jk,nk->n", w, design.K, tr.x)
    np.testing.assert_allclose(tr.tau, u, rtol=1e-9, atol=1e-12)
    # the trajectory stays where the T–S model is exact
    assert np.abs(tr.x[:, 0] - tr.x[:, 1]).max() <= ts.region.delta_max
    assert np.abs(tr.x[:, 3]).max() <= ts.region.omega_max


def test_lyapunov_decay(design, continuous):
    """V = xᵀPx ≤ V(0)·exp(−2αt): the decay-rate guarantee, exact since the model is exact."""
    tr = continuous
    V = np.einsum("ni,ij,nj->n", tr.x, design.P, tr.x)
    assert V[0] <= 1.0
    bound = V[0] * np.exp(-2.0 * design.options.alpha * tr.t)
    assert np.all(V <= bound * (1 + 1e-6) + 1e-14)


def test_settling_time_step_entering_band():
    t = np.linspace(0.0, 1.0, 101)
    e = np.exp(-t / 0.1)
    # |e| ≤ 0.02 from t = 0.1·ln 50 = 0.3912 s on; the first sample after that is 0.40 s
    assert settling_time(t, e) == pytest.approx(0.40)
    assert settling_time(t, -e) == pytest.approx(0.40)
    assert settling_time(t, 3.0 * e) == pytest.approx(0.40)  # the band scales with e[0]
    # 5 % band: from 0.1·ln 20 = 0.2996 s on → 0.30 s
    assert settling_time(t, e, band=0.05) == pytest.approx(0.30)


def test_settling_time_leaves_band_again():
    t = np.linspace(0.0, 1.0, 101)
    e = np.where(t < 0.2, 1.0, 0.0)
    assert settling_time(t, e) == pytest.approx(0.20)
    e[60] = 0.5  # excursion at t = 0.60 s
    assert settling_time(t, e) == pytest.approx(0.61)


def test_settling_time_never_settles():
    t = np.linspace(0.0, 1.0, 101)
    assert settling_time(t, np.cos(40 * t)) == math.inf
    assert settling_time(t, np.ones_like(t)) == math.inf
    e = np.exp(-t / 0.1)
    e[-1] = 1.0  # outside at the last sample
    assert settling_time(t, e) == math.inf


def test_settling_time_zero_initial_error():
    t = np.linspace(0.0, 1.0, 11)
    assert settling_time(t, np.zeros_like(t)) == 0.0


@pytest.fixture(scope="module")
def sampled(design):
    return {h: simulate_sampled(design, PAPER_X0, t_end=3.0, h=h) for h in (1e-3, 5e-4)}


def test_sampled_matches_continuous(design, continuous, sampled):
    """Zero-order hold with h = 1 ms against the continuous law.

    A ZOH acts, to first order, like a delay of h/2; shifting the whole trajectory by h/2
    moves θ_arm by at most (h/2)·max|ω_arm|, so that is the tolerance (≈ 2.5e-4 rad here,
    about 0.7 % of the 2° initial error). The error must also shrink like h (first order).
    """
    h = 1e-3
    tr = sampled[h]
    assert tr.t[1] - tr.t[0] == pytest.approx(h)
    assert len(tr.t) == 3001
    # continuous output grid is 0.2 ms: every 5th point is a sampling instant
    cx = continuous.x[::5]
    np.testing.assert_allclose(continuous.t[::5], tr.t, rtol=0, atol=1e-12)
    tol = 0.5 * h * np.abs(continuous.x[:, 5]).max()
    err1 = np.abs(tr.x[:, 2] - cx[:, 2]).max()
    print(f"\nZOH h=1 ms: max |Δθ_arm| = {err1:.3g} rad (tolerance {tol:.3g})")
    assert err1 <= tol
    assert tr.tau[0] == pytest.approx(continuous.tau[0], rel=1e-12)
    # held torque: at each sample instant the command is the law at that sampled state
    u_at = np.einsum("nj,jk,nk->n", tr.w, design.K, tr.x)
    np.testing.assert_allclose(tr.tau, u_at, rtol=1e-9, atol=1e-12)
    # first-order convergence in h
    tr2 = sampled[5e-4]
    err2 = np.abs(tr2.x[::2, 2] - cx[:, 2]).max()
    assert err2 < 0.65 * err1
    # and it still settles and respects the torque bound
    assert settling_time(tr.t, tr.x[:, 2]) < 1.5
    assert np.abs(tr.tau).max() <= MU


def test_sampled_with_one_step_delay(design):
    tr = simulate_sampled(design, PAPER_X0, t_end=0.01, h=1e-3, delay_steps=1)
    nodelay = simulate_sampled(design, PAPER_X0, t_end=0.01, h=1e-3)
    # the controller FMU computes u(x0) on leaving initialization: it is held on the first interval too
    assert tr.tau[0] == pytest.approx(nodelay.tau[0], rel=1e-12)
    assert tr.tau[1] == pytest.approx(nodelay.tau[0], rel=1e-12)
