"""Robust certificate over a parameter box (control_design.uncertain): exactness of the rules × corners
polytope, verification of every corner, the design file, and the --uncertain option's errors."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, replace

import numpy as np
import pytest
from test_tsmodel import A_ref, K_f_ref, K_gb_ref

from control_design.conditions import DesignOptions
from control_design.design import design_to_dict, load_design, save_design
from control_design.errors import DesignError
from control_design.synthesis import synthesize
from control_design.tsmodel import Region, build_ts_model
from control_design.uncertain import INVERSE, build_uncertain_model, make_box, parse_uncertain
from control_design.verify import verify_design
from cosim.cli.main import main
from plant_fmu import model
from plant_fmu.model import ArmParams

P0 = ArmParams()
#: The box of the module's one robust solve: two of the parameters the settling time is most sensitive to.
BOX = "K_arm=20%,d_arm=20%"
OPTIONS = DesignOptions(alpha=1.0, mu=5.0)


@pytest.fixture(scope="module")
def robust(tmp_path_factory):
    """The module's one robust solve, made as a user makes it (``cosim design --uncertain``) and read back."""
    path = tmp_path_factory.mktemp("robust") / "design.json"
    assert main(["design", "--structure", "reduced4", "--uncertain", BOX, "--alpha", str(OPTIONS.alpha),
                 "--mu", str(OPTIONS.mu), "--out", str(path)]) == 0
    return load_design(path)


def random_state(rng, region: Region) -> np.ndarray:
    x = rng.uniform(-1.0, 1.0, 6) * [3.0, 3.0, 3.0, region.omega_max, 30.0, 30.0]
    x[1] = x[0] - rng.uniform(-region.delta_max, region.delta_max)
    return x


def random_plant(rng, box) -> ArmParams:
    return replace(P0, **{n: rng.uniform(*box.bounds(n)) for n in box.names})


def corner_weights(box, p, bits) -> np.ndarray:
    """λ_c written out: for each corner, the product over the box's parameters of the linear weight
    of the end it sits at (in 1/J for the inertias); ``bits`` (C, m) says which corner is at which end."""
    t = []
    for n in box.names:
        lo, hi = box.bounds(n)
        f = (lambda v: 1.0 / v) if n in INVERSE else (lambda v: v)
        t.append((f(getattr(p, n)) - f(lo)) / (f(hi) - f(lo)))
    t = np.array(t)
    return np.prod(np.where(bits, t, 1.0 - t), axis=1)


# --- exactness over region × box ----------------------------------------------------------------

@pytest.mark.parametrize("spec", [
    "J_motor=20%,J_gear=20%,J_arm=20%,K_arm=20%,d_gb=20%,d_arm=20%,k_gb1=20%,k_gb3=20%,F_v=20%",
    # the friction shape too: K_f becomes a polytope coordinate (all 13 parameters would be 16384 corners)
    "J_motor=20%,K_arm=20%,k_gb1=20%,F_c=20%,F_s=20%,v_s=20%,v_eps=20%,F_v=20%",
], ids=["scheduled-friction", "friction-shape"])
def test_vertex_blend_is_A_and_B_over_region_and_box(spec):
    box = parse_uncertain(spec, P0)
    ts = build_uncertain_model(P0, "reduced4", None, box)
    shape = any(n in box.names for n in ("F_c", "F_s", "v_s", "v_eps"))
    assert ts.n_corners == 2 ** len(box.names) * (2 if shape else 1)
    controller = build_ts_model(P0, "reduced4")
    bits = np.array([[getattr(c, n) == box.bounds(n)[1] for n in box.names] for c in box.corners()])
    rng = np.random.default_rng(13)
    for _ in range(200):
        x, p = random_state(rng, ts.region), random_plant(rng, box)
        assert ts.in_region(x) and box.contains(p)
        h, lam = ts.blend(x, p)
        assert np.all(h >= 0) and np.all(lam >= -1e-15) and lam.sum() == pytest.approx(1.0, abs=1e-12)
        if not shape:
            np.testing.assert_allclose(lam, corner_weights(box, p, bits), rtol=0, atol=1e-12)
        # h is the controller's: the nominal premises, computed from x alone
        np.testing.assert_array_equal(h, controller.weights(x))
        A_blend = np.einsum("i,c,cijk->jk", h, lam, ts.corner_A)
        B_blend = np.einsum("c,cij->ij", lam, ts.corner_B)
        A = A_ref(p, float(K_gb_ref(p, x[0] - x[1])), float(K_f_ref(p, x[3])))
        assert np.linalg.norm(A_blend - A) <= 1e-9 * np.linalg.norm(A)
        np.testing.assert_allclose(B_blend[:, 0], [0, 0, 0, 1 / p.J_motor, 0, 0], rtol=1e-12)
        # the vector field of the nonlinear plant p, from the blend
        u = rng.uniform(-10.0, 10.0)
        f = np.array(model.derivatives(p, x, u))
        assert np.linalg.norm(A_blend @ x + B_blend[:, 0] * u - f) <= 1e-9 * (np.linalg.norm(A) * np.linalg.norm(x)
                                                                             + abs(u) / p.J_motor)


def test_corners_are_the_parameter_corners():
    box = parse_uncertain("J_arm=10%,K_arm=30%", P0)
    ts = build_uncertain_model(P0, "reduced4", None, box)
    corners = [(p.J_arm, p.K_arm) for p in box.corners()]
    assert corners == [(0.9 * P0.J_arm, 0.7 * P0.K_arm), (0.9 * P0.J_arm, 1.3 * P0.K_arm),
                       (1.1 * P0.J_arm, 0.7 * P0.K_arm), (1.1 * P0.J_arm, 1.3 * P0.K_arm)]
    nominal = build_ts_model(P0, "reduced4")
    for (A, B), p in zip(ts.vertex_sets(), box.corners(), strict=True):
        corner = build_ts_model(p, "reduced4")  # the corner plant's own rules, at the nominal premise bounds
        np.testing.assert_allclose(A, [A_ref(p, g, f) for g, f in itertools.product(*zip(nominal.z_min,
                                                                                         nominal.z_max))],
                                   rtol=1e-13)
        np.testing.assert_array_equal(B, corner.B)
    # the controller's side is the nominal model
    np.testing.assert_array_equal(ts.A, nominal.A)
    assert (ts.z_min, ts.z_max) == (nominal.z_min, nominal.z_max)


# --- the certificate ------------------------------------------------------------------------------

def test_robust_design_verifies_every_corner(robust):
    ts = robust.ts
    assert robust.verification.verified
    assert robust.verification.n_lmis == 1 + ts.n_corners * 10 + 1 + 4 + 2  # P, (i,j,c), x0, input, region
    # independently of verify.py: V = x'Px decays at rate alpha on every vertex closed loop (i, i, c)
    P, K, a = robust.P, robust.K, robust.options.alpha
    for A, B in ts.vertex_sets():
        for i in range(ts.n_rules):
            Acl = A[i] + B @ K[i : i + 1]
            assert np.linalg.eigvalsh(Acl.T @ P + P @ Acl + 2 * a * P).max() < 0


def test_robust_certificate_holds_on_random_plants_of_the_box(robust):
    """The nonlinear plants of the box under the nominal-weight PDC law: V̇ ≤ −2αV in the ellipsoid."""
    ts, P, K, a = robust.ts, robust.P, robust.K, robust.options.alpha
    rng = np.random.default_rng(7)
    L = np.linalg.cholesky(np.linalg.inv(P))
    worst = -np.inf
    for _ in range(400):
        x = L @ rng.normal(size=6)
        x *= rng.uniform(0.0, 1.0) / math.sqrt(x @ P @ x)  # inside {x'Px ≤ 1}, so inside the region
        assert ts.in_region(x)
        p = random_plant(rng, ts.box)
        u = float(ts.weights(x) @ K @ x)
        f = np.array(model.derivatives(p, x, u))
        worst = max(worst, (2 * x @ P @ f) / (x @ P @ x) + 2 * a)
    assert worst <= 1e-9


def test_nominal_design_fails_on_the_box_and_its_V_grows_on_a_corner_plant(robust):
    """The same options designed without the box corners: verification over the box rejects it,
    and rightly: at a corner plant its V = x'Px increases along the true nonlinear trajectory."""
    nominal = synthesize(build_ts_model(P0, "reduced4"), OPTIONS)
    ts = robust.ts
    check = verify_design(ts, nominal.options, nominal.P, nominal.K)
    assert not check.verified and "parameter corner" in check.failures[0]
    P, K = nominal.P, nominal.K
    Li = np.linalg.inv(np.linalg.cholesky(P))
    growth = []
    for (A, B), p in zip(ts.vertex_sets(), ts.box.corners(), strict=True):
        # near rest the controller's weights are all on rule 2 (K_gb Small, K_f Big)
        Acl = A[1] + B @ K[1:2]
        _, V = np.linalg.eigh(Li @ (Acl.T @ P + P @ Acl) @ Li.T)
        x = Li.T @ V[:, -1]
        x *= 1e-4 / math.sqrt(x @ P @ x)
        u = float(ts.weights(x) @ K @ x)
        growth.append(2 * x @ P @ np.array(model.derivatives(p, x, u)) / (x @ P @ x))
    assert max(growth) > 0.1  # 1/s: V increases, so P proves nothing for that plant
    # the robust design's P, at the same corners, does not
    assert verify_design(ts, robust.options, robust.P, robust.K).verified


# --- the design file ------------------------------------------------------------------------------

def test_design_file_round_trip_and_box_edit(robust, tmp_path):
    assert robust.ts.box == parse_uncertain(BOX, P0) and robust.options == OPTIONS
    path = tmp_path / "robust.json"
    save_design(robust, path)
    data = json.loads(path.read_text())
    entry = data["uncertain"]
    assert [(e["name"], e["percent"]) for e in entry["parameters"]] == [("K_arm", 20.0), ("d_arm", 20.0)]
    assert entry["parameters"][0]["min"] == pytest.approx(0.8 * P0.K_arm)
    assert entry["n_corners"] == 4 and data["params"] == asdict(P0)
    back = load_design(path)
    assert back.ts.box == robust.ts.box and back.verification.verified
    np.testing.assert_array_equal(back.K, robust.K)
    np.testing.assert_array_equal(back.ts.corner_A, robust.ts.corner_A)
    assert design_to_dict(back)["uncertain"] == entry
    # a wider box than the one certified is re-verified on load, and refused
    entry["parameters"][0]["percent"] = 90.0
    path.write_text(json.dumps(data))
    with pytest.raises(DesignError, match="fails verification.*parameter corner"):
        load_design(path)
    entry["parameters"][0]["name"] = "K_armm"
    path.write_text(json.dumps(data))
    with pytest.raises(DesignError, match="malformed.*K_armm"):
        load_design(path)


# --- errors of --uncertain ------------------------------------------------------------------------

@pytest.mark.parametrize("text,fragments", [
    ("J_armm=20%", ("J_armm", "unknown plant parameter")),
    ("J_arm=100%", ("J_arm", "(0, 100) %")),
    ("K_arm=150%", ("K_arm", "(0, 100) %")),
    ("d_arm=0%", ("d_arm", "(0, 100) %")),
    ("J_arm=0.2", ("J_arm", "in percent")),
    ("J_arm=abc%", ("J_arm", "not a percentage")),
    ("J_arm=20%,J_arm=10%", ("J_arm", "twice")),
    ("J_arm", ("NAME=PERCENT%",)),
    ("v_eps=99.99999999%", ("v_eps", "outside the range the design handles")),
])
def test_bad_uncertain_text_is_one_line_naming_the_parameter(capsys, text, fragments):
    assert main(["design", "--structure", "reduced4", "--uncertain", text, "--out", "unused.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --uncertain"), err
    for f in fragments:
        assert f in err[0], (f, err[0])


def test_uncertain_needs_reduced4(capsys):
    assert main(["design", "--uncertain", "J_arm=20%", "--out", "unused.json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--structure reduced4" in err[0]


def test_box_rejects_a_non_physical_corner():
    with pytest.raises(ValueError, match="J_motor.*must be > 0"):
        make_box(P0, {"J_motor": 1.0})
