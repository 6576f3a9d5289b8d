"""Takagi–Sugeno model of the arm by sector nonlinearity (paper Sec. 4–5).

Each premise z is written exactly as z = L₁(z)·z_max + L₂(z)·z_min inside the
operating region; the rules are the 2ⁿ corners of the premise box. The premise
definitions and memberships come from ``controller_fmu.pdc`` and the physics from
``plant_fmu.model``, so the model, the controller and the plant cannot drift apart.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from control_design.scenario import DEFAULT_DELTA_MAX, DEFAULT_OMEGA_MAX, DEFAULT_STRUCTURE
from controller_fmu import pdc
from plant_fmu import model
from plant_fmu.model import ArmParams


@dataclass(frozen=True)
class Region:
    """Operating region |Δ| ≤ delta_max (rad), |ωm| ≤ omega_max (rad/s)."""

    delta_max: float = DEFAULT_DELTA_MAX
    omega_max: float = DEFAULT_OMEGA_MAX

    def __post_init__(self) -> None:
        for name in ("delta_max", "omega_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"region {name} must be a positive number, got {value!r}")

    def contains(self, x) -> bool:
        """True when state x lies inside the region."""
        return abs(x[0] - x[1]) <= self.delta_max and abs(x[3]) <= self.omega_max


@dataclass(frozen=True)
class TSModel:
    """Vertex form ẋ = Σⱼ wⱼ(z)(Aⱼ x + B u) of the arm.

    Attributes
    ----------
    A : ndarray, shape (r, 6, 6)
        Vertex state matrices in the paper's rule order.
    B : ndarray, shape (6, 1)
        Input matrix, the same for every rule (1/(kg·m²)).
    z_min, z_max : tuple of float, length n
        Computed bounds of the premises over the region.
    """

    structure: str
    params: ArmParams
    region: Region
    premises: tuple[str, ...]
    z_min: tuple[float, ...]
    z_max: tuple[float, ...]
    A: np.ndarray
    B: np.ndarray
    labels: tuple[str, ...]

    @property
    def n_rules(self) -> int:
        return self.A.shape[0]

    def premise_values(self, x) -> tuple[float, ...]:
        return pdc.premise_values(self.structure, model.bind(self.params), x)

    def weights(self, x) -> np.ndarray:
        """Normalized rule weights at state x, shape (r,)."""
        return np.array(pdc.rule_weights(self.premise_values(x), self.z_min, self.z_max))

    def in_region(self, x) -> bool:
        """True when x is in the operating region (where the model is exact)."""
        return self.region.contains(x)

    def vertex_sets(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """(A (r, 6, 6), B (6, 1)) of every parameter corner the conditions must hold on: here
        the nominal plant only (``control_design.uncertain`` adds the corners of a box)."""
        return ((self.A, self.B),)

    def vector_field(self, x, u: float) -> np.ndarray:
        """Σⱼ wⱼ(z)(Aⱼ x + B u), shape (6,)."""
        x = np.asarray(x, dtype=float)
        A = np.tensordot(self.weights(x), self.A, axes=1)
        return A @ x + self.B[:, 0] * u


def _extremes(fun, upper: float) -> tuple[float, float, float, float]:
    """(min, argmin, max, argmax) of fun on [0, upper]: grid search, then bounded refinement.

    The grid is uniform plus geometric towards 0, so features far narrower than
    upper/4000 (a small Stribeck velocity or tanh scale) are not stepped over.
    """
    grid = np.unique(np.concatenate([np.linspace(0.0, upper, 4001), np.geomspace(upper * 1e-9, upper, 4001)]))
    values = np.array([fun(s) for s in grid])
    out = []
    for sign in (1.0, -1.0):  # minimize sign·fun: the minimum, then the maximum
        k = int(np.argmin(sign * values))
        best_s, best_v = grid[k], values[k]
        lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
        if hi > lo:
            res = minimize_scalar(lambda s, sign=sign: sign * fun(s), bounds=(lo, hi), method="bounded",
                                  options={"xatol": 1e-12 * max(upper, 1.0)})
            if res.fun < sign * best_v:
                best_s, best_v = float(res.x), sign * float(res.fun)
        out += [best_v, best_s]
    return out[0], out[1], out[2], out[3]


def premise_bounds(structure: str, p: ArmParams, region: Region):
    """Computed (z_min, z_max) of each premise over the region.

    K_gb(Δ) and K_f(ω) are even, so their extremes over [0, bound] are those over
    the symmetric interval. Every premise is affine in one of them, so its extremes
    are attained at one of the four combinations of their arg-extremes. Bounds are
    widened by 1e-9 of their span, which keeps the sector model exact and covers the
    rounding of the search.
    """
    _, d_lo, _, d_hi = _extremes(lambda d: model.gearbox_stiffness(p, d), region.delta_max)
    _, w_lo, _, w_hi = _extremes(lambda w: model.friction_secant(p, w), region.omega_max)
    corners = [
        pdc.premise_values(structure, model.bind(p), (d, 0.0, 0.0, w, 0.0, 0.0))
        for d in (d_lo, d_hi)
        for w in (w_lo, w_hi)
    ]
    z = np.array(corners)
    lo, hi = z.min(axis=0), z.max(axis=0)
    pad = 1e-9 * np.maximum(hi - lo, np.abs(hi) * 1e-6)
    return tuple((lo - pad).tolist()), tuple((hi + pad).tolist())


def premise_matrix(structure: str, p: ArmParams, z) -> np.ndarray:
    """A as an affine function of the premises z (6×6).

    ``paper16``: entries (4,1), (4,2), (4,4), (5,2) are z₁…z₄ and (5,1) is
    −z₄ − K_arm/J_g (erratum to Eq. 16); ``reduced4``: A(K_gb, K_f) of Eq. 13.
    """
    if structure == "reduced4":
        return np.array(model.state_matrix(p, z[0], z[1]))
    if structure != "paper16":
        raise ValueError(f"unknown T-S structure {structure!r}")
    A = np.array(model.state_matrix(p, 0.0, 0.0))
    z1, z2, z3, z4 = z
    A[3, 0], A[3, 1], A[3, 3] = z1, z2, z3
    A[4, 1], A[4, 0] = z4, -z4 - p.K_arm / p.J_gear
    return A


def rule_labels(premises) -> tuple[str, ...]:
    """'If z1 is Small and … then' labels, in the paper's rule order."""
    return tuple(
        " and ".join(f"{name} is {'Big' if bit else 'Small'}" for name, bit in zip(premises, bits))
        for bits in itertools.product((0, 1), repeat=len(premises))
    )


#: Plant parameter values the design handles (SI units): the LMIs are scaled for magnitudes from
#: the arm's (1e-3 … 1e2); far outside, the solver grinds for minutes or the scaling overflows.
DESIGN_RANGE = (1e-9, 1e6)


def design_range_problem(p: ArmParams) -> str | None:
    """Why the design cannot take these plant parameters (a value outside :data:`DESIGN_RANGE`,
    zero allowed where the plant allows it), or None."""
    lo, hi = DESIGN_RANGE
    for name, value in asdict(p).items():
        unit = model.PARAMETER_INFO[name][0]
        if value != 0.0 and not lo <= value <= hi:
            return (f"parameter {name} = {value!r} {unit} is outside the range the design handles "
                    f"[{lo:g}, {hi:g}] (or 0 where the plant allows it)")
    return None


def build_ts_model(
    params: ArmParams | None = None, structure: str = DEFAULT_STRUCTURE, region: Region | None = None
) -> TSModel:
    """Sector-nonlinearity T–S model of the arm for ``structure`` over ``region``."""
    params = params or ArmParams()
    region = region or Region()
    problem = design_range_problem(params)
    if problem:
        raise ValueError(problem)
    if structure not in pdc.STRUCTURES:
        raise ValueError(f"unknown T-S structure {structure!r}; known: {', '.join(pdc.STRUCTURES)}")
    premises = pdc.STRUCTURES[structure]
    z_min, z_max = premise_bounds(structure, params, region)
    A = np.array([
        premise_matrix(structure, params, [hi if bit else lo for bit, lo, hi in zip(bits, z_min, z_max)])
        for bits in itertools.product((0, 1), repeat=len(premises))
    ])
    B = np.array(model.input_vector(params)).reshape(6, 1)
    return TSModel(structure, params, region, premises, z_min, z_max, A, B, rule_labels(premises))
