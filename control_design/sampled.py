"""A certificate for the sampled loop at the master's step h: fixed PDC gains on the ZOH vertex models.

The FMUs run a sample-and-hold loop at h. With the weights hᵢ = hᵢ(z(t_k)) of the sample and
the zero-order-hold vertex models Gᵢ = e^{Aᵢh}, Hᵢ = ∫₀ʰ e^{Aᵢs} ds B
(:func:`control_design.sampling.zoh`), the loop of either ordering is

* Gauss–Seidel, ξ = e (6):        ξ⁺ = Σᵢⱼ hᵢhⱼ Φᵢⱼ ξ,  Φᵢⱼ = Gᵢ + HᵢKⱼ;
* Jacobi, ξ = (e, u) (7), u_k = K(z_{k−1}) e_{k−1} the torque held over [t_k, t_k + h):
  ξ⁺ = Σᵢⱼ hᵢhⱼ Φᵢⱼ ξ,  Φᵢⱼ = [[Gᵢ, Hᵢ], [Kⱼ, 0]] (both weights are those of z_k).

e = x − x_ref is the error; the vertex matrices do not depend on the set-point (A(x)·x_ref = 0).
With the gains fixed, the discrete PDC conditions of the notes, Ψᵢⱼ = [[−ρ²X, (ΦᵢⱼX)ᵀ], [ΦᵢⱼX, −X]]
with X = P⁻¹, combined over the pairs of :func:`control_design.conditions.pair_conditions`, are
LMIs in X for a given ρ. Each combined condition has the blocks c·(−ρ²X) and c·(−X) (c the sum of
its pair weights), so it holds exactly when the P-norm of the combined map Φ̃ = (Σ terms)/c is
≤ ρ: ‖LᵀΦ̃L⁻ᵀ‖₂ ≤ ρ with P = LLᵀ. That is what :func:`check_sampled` computes with numpy, so the
certified ρ is the solver-independent number max ‖Φ̃‖_P, and V(ξ) = ξᵀPξ obeys V(ξ⁺) ≤ ρ²V(ξ) for
every weight vector (Tanaka & Wang 2001, Thm. 2.2 discrete; Tuan et al. 2001 for the relaxed pairs).

The certified set is {ξᵀPξ ≤ level}: it holds ξ(0), lies in the operating region (so the T–S
model holds at every sample) and keeps |u| ≤ μ; by the decrease of V it is invariant.

Scope (:data:`SCOPE`): this proves the *polytopic ZOH model with the weights frozen over each
step*. The exact sampled map of the nonlinear plant is not in that polytope: the premises move
inside a step, and Σhᵢe^{Aᵢh} ≠ e^{(ΣhᵢAᵢ)h}. :func:`one_step_deviation` measures that gap
a-posteriori (solve_ivp of the nonlinear plant over one step from sampled points of the set);
it is evidence, not a proof, and the certificate says so.

Over a parameter box (:class:`control_design.uncertain.UncertainTSModel`) the maps are built for
every corner plant c from its vertex set (A_ic, B_c): Φ_ijc = G_ic + H_ic K_j (Jacobi: [[G_ic, H_ic],
[K_j, 0]]), the conditions are posed and checked on every (i, j, c) with one P, so the check's ρ is
the max over the corners too; the scope says what that proves (:data:`BOX_SCOPE`).

numpy/scipy only at import (design files are re-checked without cvxpy); :func:`certify_sampled`
imports cvxpy when it solves.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from control_design.conditions import C_DELTA, C_OMEGA, pair_conditions
from control_design.errors import DesignError
from control_design.sampling import zoh
from control_design.tsmodel import TSModel

#: The orderings of the master (cosim.master.ORDERINGS), not imported: control_design never imports cosim.
ORDERINGS = ("gauss-seidel", "jacobi")

#: What the certificate proves, recorded in the design file and stated by ``cosim run``.
SCOPE = ("polytopic ZOH model with weights frozen over each step: x(t_k+h) = sum_i h_i(z(t_k)) (G_i x_k + H_i u_k), "
         "G_i = exp(A_i h), H_i = int_0^h exp(A_i s) ds B; the exact sampled map of the nonlinear plant "
         "(premises moving inside a step) is not proved, only measured (one_step_deviation)")

#: Added to :data:`SCOPE` for a design over a parameter box (``control_design.uncertain``).
BOX_SCOPE = ("; parameter box: the ZOH vertex maps of every corner plant c, Phi_ijc = G_ic + H_ic K_j, one P over "
             "all (an interior plant's ZOH map is not exactly a blend of the corners' maps: measured, not proved)")

#: Relative slack on the bounds (region, input, x0) in the LMIs, so that solver tolerance cannot break them.
HARD_MARGIN = 1e-6
#: The margin s (scaled units) the solver must reach for a probe to count as feasible.
MIN_MARGIN = 1e-7
#: Tolerance of a design file's recorded ρ against the recomputed one (expm rounding).
RHO_TOL = 1e-9


def _check_ordering(ordering: str) -> None:
    if ordering not in ORDERINGS:
        raise ValueError(f"unknown ordering {ordering!r}; known: {', '.join(ORDERINGS)}")


def vertex_models(ts: TSModel, h: float, corner: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ZOH vertex models (G shape (r, 6, 6), H shape (r, 6, 1)) of the T–S model at step h (s).

    ``corner``: the vertex set of that parameter corner (``ts.vertex_sets()``; G_ic = e^{A_ic h},
    H_ic = ∫₀ʰ e^{A_ic s} ds B_c); None: the nominal plant (``ts.A``, ``ts.B``)."""
    if not (math.isfinite(h) and h > 0.0):
        raise ValueError(f"step h must be > 0 s, got {h!r}")
    A_set, B = (ts.A, ts.B) if corner is None else ts.vertex_sets()[corner]
    pairs = [zoh(A, B, h) for A in A_set]
    return np.array([g for g, _ in pairs]), np.array([g for _, g in pairs])


def closed_loop_maps(ts: TSModel, K: np.ndarray, h: float, ordering: str, corner: int | None = None) -> np.ndarray:
    """Vertex maps Φᵢⱼ of the sampled loop, shape (r, r, n, n), n = 6 (Gauss–Seidel) or 7 (Jacobi);
    of the parameter corner ``corner`` (Φ_ijc = G_ic + H_ic K_j, …) or of the nominal plant (None)."""
    _check_ordering(ordering)
    G, H = vertex_models(ts, h, corner)
    r = ts.n_rules
    K = np.asarray(K, dtype=float).reshape(r, 6)
    if ordering == "gauss-seidel":
        return np.array([[G[i] + H[i] @ K[j : j + 1] for j in range(r)] for i in range(r)])
    return np.array([[np.block([[G[i], H[i]], [K[j : j + 1], np.zeros((1, 1))]]) for j in range(r)]
                     for i in range(r)])


def corner_maps(ts: TSModel, K: np.ndarray, h: float, ordering: str) -> list[np.ndarray]:
    """:func:`closed_loop_maps` of every vertex set the conditions must hold on: the nominal plant
    alone, or each corner c of a parameter box (``control_design.uncertain``), all with the same
    nominal-premise gains Kⱼ. One P over all of them (the corners are a polytope, λ_c fixed by p)."""
    return [closed_loop_maps(ts, K, h, ordering, c) for c in range(len(ts.vertex_sets()))]


def combined_maps(Phi: np.ndarray, relaxed: bool) -> list[tuple[int, int, np.ndarray]]:
    """``(i, j, Φ̃)`` per condition of :func:`pair_conditions`: the combined pair map divided by the
    sum of its weights (Φ̃ = Φᵢᵢ; (Φᵢⱼ + Φⱼᵢ)/2; or (2/(r−1)·Φᵢᵢ + Φᵢⱼ + Φⱼᵢ)/(2/(r−1) + 2) relaxed)."""
    r = Phi.shape[0]
    weights = [c for _, _, c in pair_conditions(r, relaxed, lambda i, j: 1.0)]
    return [(i, j, M / c) for (i, j, M), c in zip(pair_conditions(r, relaxed, lambda i, j: Phi[i, j]), weights)]


def initial_state(ts: TSModel, K: np.ndarray, e0, ordering: str) -> np.ndarray:
    """ξ(0) of the sampled loop for the initial error e0 (rad, rad/s): e0, or (e0, u0) for Jacobi,
    u0 = K(z(e0)) e0 the controller's first output (from the initial inputs, held over the first step)."""
    _check_ordering(ordering)
    e0 = np.asarray(e0, dtype=float)
    if ordering == "gauss-seidel":
        return e0
    u0 = float(ts.weights(e0) @ np.asarray(K, dtype=float) @ e0)
    return np.concatenate([e0, [u0]])


def _input_rows(K: np.ndarray, ordering: str) -> list[np.ndarray]:
    """Row vectors c with u = c·ξ bounding the torque held on the set: Kⱼ, or e_u for Jacobi
    (the torque held is the u part of ξ; the next one is the u part of ξ⁺, in the set by invariance)."""
    if ordering == "gauss-seidel":
        return [np.asarray(k, dtype=float) for k in K]
    return [np.eye(7)[6]]


def _region_rows(ordering: str) -> list[np.ndarray]:
    pad = [] if ordering == "gauss-seidel" else [0.0]
    return [np.concatenate([C_DELTA, pad]), np.concatenate([C_OMEGA, pad])]


@dataclass(frozen=True)
class SampledCheck:
    """Outcome of :func:`check_sampled` (numpy only).

    ``rho``: max ‖Φ̃‖_P over the combined pair maps (V(ξ⁺) ≤ ρ²V(ξ)); ``level``: the largest c for
    which {ξᵀPξ ≤ c} is in the region and keeps |u| ≤ μ; ``x0_level``: ξ(0)ᵀPξ(0);
    ``vertex_radius``: max spectral radius of the vertex maps Φᵢᵢ (≤ ρ, a necessary condition).
    """

    verified: bool
    rho: float
    level: float
    x0_level: float
    vertex_radius: float
    n_lmis: int
    max_input: float | None = None
    region_use: float | None = None
    failures: tuple[str, ...] = ()


def check_sampled(ts: TSModel, K: np.ndarray, P: np.ndarray, h: float, ordering: str, *, x0, mu: float | None,
                  relaxed: bool, level: float | None = None) -> SampledCheck:
    """Check a sampled-loop certificate with numpy: ρ < 1, ξ(0) in {V ≤ level}, that set in the
    region and |u| ≤ μ on it. ``level`` None: the largest the bounds allow (must hold ξ(0))."""
    failures: list[str] = []
    Phis = corner_maps(ts, K, h, ordering)
    n = Phis[0].shape[-1]
    P = 0.5 * (np.asarray(P, dtype=float) + np.asarray(P, dtype=float).T)
    if P.shape != (n, n):
        return SampledCheck(False, math.inf, 0.0, math.inf, math.inf, 0, failures=(f"P must be {n}x{n}",))
    try:
        L = np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return SampledCheck(False, math.inf, 0.0, math.inf, math.inf, 0, failures=("P is not positive definite",))
    Li = np.linalg.inv(L)
    X = Li.T @ Li
    maps = [(c, M) for c, Phi in enumerate(Phis) for _, _, M in combined_maps(Phi, relaxed)]
    norms = [float(np.linalg.norm(L.T @ M @ Li.T, 2)) for _, M in maps]
    worst = int(np.argmax(norms))
    rho = norms[worst]
    radius = max(float(np.abs(np.linalg.eigvals(Phi[i, i])).max()) for Phi in Phis for i in range(Phi.shape[0]))
    n_lmis = 1 + len(maps)
    if not rho < 1.0:
        where = f" (parameter corner {maps[worst][0]})" if len(Phis) > 1 else ""
        failures.append(f"V does not decrease at every step: rho = {rho:.6g} >= 1{where}")
    xi0 = initial_state(ts, K, x0, ordering)
    x0_level = float(xi0 @ P @ xi0)
    region_use = max(math.sqrt(c @ X @ c) / b for c, b in zip(_region_rows(ordering),
                                                               (ts.region.delta_max, ts.region.omega_max)))
    caps = [1.0 / region_use ** 2]
    max_input = None
    if mu is not None:
        max_input = max(math.sqrt(c @ X @ c) for c in _input_rows(K, ordering))
        caps.append((mu / max_input) ** 2)
    allowed = min(caps)
    level = allowed if level is None else float(level)
    n_lmis += 2 + (mu is not None)
    if not x0_level <= level:
        failures.append(f"x0 outside the certified set: V(x0) = {x0_level:.6g} > level {level:.6g}")
    if not level <= allowed * (1.0 + 1e-12):
        failures.append(f"the set V <= {level:.6g} leaves the region or breaks the input bound (allowed {allowed:.6g})")
    return SampledCheck(not failures, rho, level, x0_level, radius, n_lmis,
                        None if max_input is None else max_input * math.sqrt(level),
                        region_use * math.sqrt(level), tuple(failures))


@dataclass(frozen=True)
class SampledCertificate:
    """A checked certificate of the sampled loop at step ``h`` (s) with ``ordering``.

    ``P`` is 6×6 on the error e (Gauss–Seidel) or 7×7 on (e, u) (Jacobi; u in N·m); the set
    {ξᵀPξ ≤ level} is certified; ``rho`` is the decay radius per step (V(ξ⁺) ≤ ρ²V(ξ)).
    """

    h: float
    ordering: str
    relaxed: bool
    P: np.ndarray
    check: SampledCheck
    solve_time_s: float = math.nan
    solver: str = ""
    scope: str = SCOPE
    notes: tuple[str, ...] = field(default=())

    @property
    def rho(self) -> float:
        return self.check.rho

    @property
    def level(self) -> float:
        return self.check.level

    @property
    def decay(self) -> float:
        """Equivalent decay rate −ln ρ / h (1/s) of V^(1/2)."""
        return -math.log(self.rho) / self.h

    def to_dict(self) -> dict:
        c = self.check
        return {"h": self.h, "ordering": self.ordering, "relaxed": self.relaxed, "rho": c.rho,
                "decay_per_s": self.decay, "P": self.P.tolist(), "level": c.level, "x0_level": c.x0_level,
                "max_input_bound": c.max_input, "region_use": c.region_use, "vertex_radius": c.vertex_radius,
                "n_lmis": c.n_lmis, "solver": self.solver, "solve_time_s": self.solve_time_s,
                "scope": self.scope, "notes": list(self.notes)}


def certificate_from_dict(ts: TSModel, K: np.ndarray, data: dict, *, x0, mu: float | None) -> SampledCertificate:
    """Re-check a recorded certificate (the ``sampled`` field of a design file) with numpy.

    Raises ``ValueError`` (malformed) or ``DesignError`` (does not verify, or claims a smaller ρ
    or a larger set than it proves)."""
    h, ordering = float(data["h"]), str(data["ordering"])
    _check_ordering(ordering)
    P = np.array(data["P"], dtype=float)
    if not np.all(np.isfinite(P)):
        raise ValueError("sampled P must be finite")
    check = check_sampled(ts, K, P, h, ordering, x0=x0, mu=mu, relaxed=bool(data["relaxed"]),
                          level=float(data["level"]))
    failures = list(check.failures)
    if check.rho > float(data["rho"]) + RHO_TOL:
        failures.append(f"recorded rho {float(data['rho']):.9g} < recomputed {check.rho:.9g}")
    if failures:
        raise DesignError(f"the sampled-loop certificate (h = {h:g} s, {ordering}) fails verification: "
                          + "; ".join(failures))
    return SampledCertificate(h, ordering, bool(data["relaxed"]), P, check, float(data.get("solve_time_s", math.nan)),
                              str(data.get("solver", "")), str(data.get("scope", SCOPE)),
                              tuple(data.get("notes", ())))


def _scaled_problem(ts: TSModel, K: np.ndarray, h: float, ordering: str, *, x0, mu, relaxed: bool, scaling):
    """The cvxpy feasibility problem (max margin s) in X for the fixed gains, with c = (1 − ρ²)/h a parameter.

    Each combined condition is posed in the delta form, congruent to the notes' Ψ (D = Φ̃ − I):
    [[He(DX)/h + cX, XDᵀ/√h], [DX/√h, −X]] ≺ 0  ⇔  (1−ρ²)X + He(DX) + XDᵀPDX ≺ 0  ⇔  Φ̃ᵀPΦ̃ ≺ ρ²P,
    which stays well conditioned as h → 0 (it tends to the continuous LMI), unlike Ψ itself whose
    margin is O(h). Coordinates: x = S x̃, u = u_s ũ, t = τ/w (control_design.lmi.Scaling).
    """
    import cvxpy as cp

    from control_design.lmi import SMARGIN_CAP, X_CAP

    Phis = corner_maps(ts, K, h, ordering)
    n = Phis[0].shape[-1]
    Sd = np.diag(list(np.diag(scaling.S)) + ([] if n == 6 else [scaling.u_s]))
    Si = np.linalg.inv(Sd)
    hs = h * scaling.w
    X = cp.Variable((n, n), symmetric=True, name="X")
    s = cp.Variable(name="margin")
    c = cp.Parameter(nonneg=True, name="c")
    I = np.eye(n)
    cons = [X >> 1e-6 * I, X << X_CAP * I, s <= SMARGIN_CAP]
    for _, _, M in (m for Phi in Phis for m in combined_maps(Phi, relaxed)):  # every corner, one X
        D = Si @ M @ Sd - I
        DX = D @ X
        cons.append(cp.bmat([[(DX + DX.T) / hs + c * X, DX.T / math.sqrt(hs)],
                             [DX / math.sqrt(hs), -X]]) << -s * np.eye(2 * n))
    xi0 = Si @ initial_state(ts, K, x0, ordering)
    cons.append(cp.bmat([[(1 - HARD_MARGIN) * np.ones((1, 1)), xi0.reshape(1, n)], [xi0.reshape(n, 1), X]]) >> 0)
    for row, b in zip(_region_rows(ordering), (ts.region.delta_max, ts.region.omega_max)):
        cs = Sd @ row
        cons.append(cs @ X @ cs <= (1 - HARD_MARGIN) * b * b)
    if mu is not None:
        for row in _input_rows(K, ordering):
            cs = Sd @ row
            cons.append(cs @ X @ cs <= (1 - HARD_MARGIN) * mu * mu)
    return cp.Problem(cp.Maximize(s), cons), X, s, c, Sd


def _solve_quietly(problem, solver: str) -> str:
    """Solve ``problem`` (a cvxpy Problem) without its warnings; its status, or ``solver error (…)``
    when the solver raised (cvxpy.error.SolverError and friends): the callers judge the status."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            problem.solve(solver=solver)
        return problem.status
    except Exception as e:  # noqa: BLE001 - an unanswered solve is a status, never a traceback
        return f"solver error ({type(e).__name__})"


def certify_sampled(design, h: float, ordering: str = "gauss-seidel", *, decay: float | None = None,
                    solver: str = "CLARABEL", rel_tol: float = 0.01, relaxed: bool | None = None,
                    decay_cap: float = 1e3) -> SampledCertificate:
    """Certify the sampled loop of ``design`` (a :class:`control_design.design.Design`) at step h (s).

    ``decay``: prove V decreasing at least like e^(−2·decay·t) (ρ = e^(−decay·h)), one solve;
    None: the largest such rate, by bisection to ``rel_tol`` on one compiled problem. The x(0) and
    μ are the design's; the relaxed pair conditions are used when the design used them (or as
    ``relaxed`` says). Returns the numpy-checked certificate with the best ρ found; raises
    ``DesignError`` (one line) when no P proves even ρ < 1 with the containment.
    """
    from control_design.lmi import default_scaling

    _check_ordering(ordering)
    ts, K, opts = design.ts, design.K, design.options
    relaxed = opts.relaxed if relaxed is None else relaxed
    mu = opts.mu
    t0 = time.perf_counter()
    scaling = default_scaling(ts, opts)
    problem, X, s, c, Sd = _scaled_problem(ts, K, h, ordering, x0=opts.x0, mu=mu, relaxed=relaxed,
                                           scaling=scaling)
    solve_total = 0.0
    probes: list[str] = []

    def attempt(rate: float) -> tuple[np.ndarray, SampledCheck] | None:
        nonlocal solve_total
        rho = math.exp(-rate * h)
        c.value = (1.0 - rho * rho) / h / scaling.w  # 1/s in scaled time τ = w·t
        t = time.perf_counter()
        status = _solve_quietly(problem, solver)
        solve_total += time.perf_counter() - t
        margin = s.value
        if status not in ("optimal", "optimal_inaccurate") or margin is None or not margin > MIN_MARGIN:
            probes.append(f"{rate:.4g}/s: {status}" + (f", margin {float(margin):.3g}" if margin is not None else ""))
            return None
        Xs = 0.5 * (X.value + X.value.T)
        Xsi = Sd @ Xs @ Sd
        P = np.linalg.inv(Xsi)
        P = 0.5 * (P + P.T)
        check = check_sampled(ts, K, P, h, ordering, x0=opts.x0, mu=mu, relaxed=relaxed)
        if not check.verified:
            probes.append(f"{rate:.4g}/s: solved, failed the check ({'; '.join(check.failures)})")
            return None
        return P, check

    if decay is not None:
        found = attempt(decay)
        best = found
    else:
        best = attempt(0.0)
        if best is not None:
            lo, hi = 0.0, max(2.0 * opts.alpha, 1.0)
            while hi < decay_cap:
                found = attempt(hi)
                if found is None:
                    break
                best, lo, hi = found, hi, 2.0 * hi
            while hi - lo > rel_tol * max(lo, 1e-3):
                mid = 0.5 * (lo + hi)
                found = attempt(mid)
                if found is None:
                    hi = mid
                else:
                    best, lo = found, mid
    if best is None:
        radius = max(float(np.abs(np.linalg.eigvals(M)).max()) for Phi in corner_maps(ts, K, h, ordering)
                     for M in np.diagonal(Phi, axis1=0, axis2=1).transpose(2, 0, 1))
        what = f"at decay {decay:g} 1/s" if decay is not None else "even with rho < 1"
        raise DesignError(f"the sampled loop at h = {h:g} s with {ordering} ordering is not certified {what} "
                          f"(largest vertex spectral radius {radius:.6f}): {probes[-1] if probes else 'no probe'}")
    P, check = best
    notes = (f"probes that failed: {'; '.join(probes)}",) if probes else ()
    n_sets = len(ts.vertex_sets())
    scope = SCOPE + (BOX_SCOPE + f" ({n_sets} corners)" if n_sets > 1 else "")
    return SampledCertificate(h, ordering, relaxed, P, check, time.perf_counter() - t0, solver, scope, notes)


def one_step_deviation(design, cert: SampledCertificate, n_samples: int = 200, seed: int = 0,
                       rtol: float = 1e-10, atol: float = 1e-12) -> dict:
    """Measure, not prove, the gap between the certified model and the nonlinear plant over one step.

    For ``n_samples`` states ξ on the boundary of the certified set (where the model's decrease is
    smallest in absolute terms, and the premises move most), integrate the nonlinear plant with the
    held torque over one step (scipy solve_ivp, DOP853) and compare with the frozen-weight ZOH
    model: the largest ‖x_exact⁺ − x_model⁺‖_P / ‖ξ‖_P, and the largest √(V(ξ_exact⁺)/V(ξ)) — the
    per-step contraction actually seen, to compare with ρ. Samples are random directions scaled
    to the set's boundary; the operating region at the set-point 0.
    """
    from scipy.integrate import solve_ivp

    from plant_fmu import model

    ts, K = design.ts, design.K
    G, H = vertex_models(ts, cert.h)
    P = cert.P
    L = np.linalg.cholesky(P)
    n = P.shape[0]
    rng = np.random.default_rng(seed)
    worst_dev = worst_ratio = 0.0
    for _ in range(n_samples):
        eta = rng.normal(size=n)
        xi = np.linalg.solve(L.T, eta / np.linalg.norm(eta)) * math.sqrt(cert.level)
        x = xi[:6]
        w = ts.weights(x)
        u = float(w @ K @ x) if cert.ordering == "gauss-seidel" else float(xi[6])
        model_next = np.tensordot(w, G, axes=1) @ x + np.tensordot(w, H, axes=1)[:, 0] * u
        exact = solve_ivp(lambda t, y, u=u: model.derivatives(ts.params, y, u), (0.0, cert.h), x, method="DOP853",
                          rtol=rtol, atol=atol).y[:, -1]
        if cert.ordering == "gauss-seidel":
            xi_exact, xi_model = exact, model_next
        else:
            u_next = float(w @ K @ x)
            xi_exact, xi_model = np.append(exact, u_next), np.append(model_next, u_next)
        norm = math.sqrt(xi @ P @ xi)
        d = xi_exact - xi_model
        worst_dev = max(worst_dev, math.sqrt(d @ P @ d) / norm)
        worst_ratio = max(worst_ratio, math.sqrt(xi_exact @ P @ xi_exact) / norm)
    return {"samples": n_samples, "max_relative_deviation": worst_dev, "max_contraction": worst_ratio,
            "rho": cert.rho, "margin": 1.0 - cert.rho,
            "absorbed_on_samples": worst_dev <= 1.0 - cert.rho}


def synthesize_sampled(ts: TSModel, options, h: float, ordering: str = "gauss-seidel", *, decay: float | None = None,
                       solver: str = "CLARABEL") -> tuple[np.ndarray, SampledCertificate]:
    """Design PDC gains in discrete time on the ZOH vertex models: decay radius ρ = e^(−decay·h).

    ``decay`` defaults to ``options.alpha``. The unknowns are X and Mⱼ = KⱼX (Jacobi: X̄ =
    diag(X, x_u) on (e, u), so that Φᵢⱼ X̄ = [[GᵢX, Hᵢx_u], [Mⱼ, 0]] is linear), with the pair
    conditions of :func:`combined_maps` in the delta form of :func:`_scaled_problem`, x(0) in the
    set (Jacobi: x0ᵀPx0 ≤ ½ and KⱼXKⱼᵀ ≤ x_u, so that u0²/x_u ≤ ½ too), the set in the region and
    |u| ≤ μ on it. Returns the gains K (r, 6) and their numpy-checked certificate; DesignError
    when the LMIs are infeasible or the answer fails the check. The continuous-time certificate
    of these gains is not implied (check it with ``control_design.verify.verify_design``).
    """
    import cvxpy as cp

    from control_design.lmi import SMARGIN_CAP, X_CAP, default_scaling

    _check_ordering(ordering)
    if len(ts.vertex_sets()) > 1:
        raise ValueError("synthesize_sampled designs for the nominal plant only; certify a box design's "
                         "gains with certify_sampled")
    decay = options.alpha if decay is None else decay
    scaling = default_scaling(ts, options)
    S = scaling.S
    Si = np.linalg.inv(S)
    G, H = vertex_models(ts, h)
    Gs = [Si @ g @ S for g in G]
    Hs = [scaling.u_s * Si @ b for b in H]
    r, jac = ts.n_rules, ordering == "jacobi"
    n = 7 if jac else 6
    hs = h * scaling.w
    rho = math.exp(-decay * h)
    c = (1.0 - rho * rho) / h / scaling.w
    X = cp.Variable((6, 6), symmetric=True, name="X")
    xu = cp.Variable((1, 1), name="x_u") if jac else None
    M = [cp.Variable((1, 6), name=f"M{j + 1}") for j in range(r)]
    s = cp.Variable(name="margin")
    Xbar = cp.bmat([[X, np.zeros((6, 1))], [np.zeros((1, 6)), xu]]) if jac else X

    def term(i, j):  # Φᵢⱼ X̄ in scaled units
        if jac:
            return cp.bmat([[Gs[i] @ X, Hs[i] @ xu], [M[j], np.zeros((1, 1))]])
        return Gs[i] @ X + Hs[i] @ M[j]

    weights = [w for _, _, w in pair_conditions(r, options.relaxed, lambda i, j: 1.0)]
    cons = [X >> 1e-6 * np.eye(6), X << X_CAP * np.eye(6), s <= SMARGIN_CAP]
    for (_, _, T), w in zip(pair_conditions(r, options.relaxed, term), weights):
        DX = T / w - Xbar
        cons.append(cp.bmat([[(DX + DX.T) / hs + c * Xbar, DX.T / math.sqrt(hs)],
                             [DX / math.sqrt(hs), -Xbar]]) << -s * np.eye(2 * n))
    x0 = (Si @ np.asarray(options.x0)).reshape(6, 1)
    top = (0.5 if jac else 1.0) * (1 - HARD_MARGIN)
    cons.append(cp.bmat([[top * np.ones((1, 1)), x0.T], [x0, X]]) >> 0)
    for row, b in zip((C_DELTA, C_OMEGA), (ts.region.delta_max, ts.region.omega_max)):
        cs = S @ row
        cons.append(cs @ X @ cs <= (1 - HARD_MARGIN) * b * b)
    mu2 = None if options.mu is None else (1 - HARD_MARGIN) * (options.mu / scaling.u_s) ** 2
    for j in range(r):
        if jac:
            cons.append(cp.bmat([[X, M[j].T], [M[j], xu]]) >> 0)
        elif mu2 is not None:
            cons.append(cp.bmat([[X, M[j].T], [M[j], mu2 * np.ones((1, 1))]]) >> 0)
    if jac:
        cons.append(xu >= 1e-6)
        if mu2 is not None:
            cons.append(xu <= mu2)
    problem = cp.Problem(cp.Maximize(s), cons)
    t0 = time.perf_counter()
    status = _solve_quietly(problem, solver)
    solve = time.perf_counter() - t0
    what = f"at h = {h:g} s, {ordering}, decay {decay:g} 1/s ({options.describe()})"
    if status not in ("optimal", "optimal_inaccurate") or s.value is None or not s.value > MIN_MARGIN:
        raise DesignError(f"no discrete-time PDC design {what}: {status}"
                          + (f", margin {float(s.value):.3g}" if s.value is not None else ""))
    Xv = 0.5 * (X.value + X.value.T)
    K = np.vstack([scaling.u_s * (Mj.value @ np.linalg.inv(Xv)) @ Si for Mj in M])
    Xsi = S @ Xv @ S
    Pbar = np.linalg.inv(Xsi)
    if jac:
        Pbar = np.block([[Pbar, np.zeros((6, 1))], [np.zeros((1, 6)), 1.0 / (float(xu.value[0, 0]) * scaling.u_s ** 2)
                                                   * np.ones((1, 1))]])
    Pbar = 0.5 * (Pbar + Pbar.T)
    check = check_sampled(ts, K, Pbar, h, ordering, x0=options.x0, mu=options.mu, relaxed=options.relaxed)
    if not check.verified:
        raise DesignError(f"the discrete-time PDC design {what} fails the check: {'; '.join(check.failures)}")
    return K, SampledCertificate(h, ordering, options.relaxed, Pbar, check, solve, solver, SCOPE,
                                 (f"gains synthesized in discrete time for decay {decay:g} 1/s",))
