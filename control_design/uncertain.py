"""A T–S model that holds over a box of plant parameters: the rules × the parameter corners.

The controller FMU computes its premises K̂_gb(Δ), K̂_f(ωm) from the state with the NOMINAL
parameters it knows, so the rule weights hᵢ(x) cannot depend on the true parameters p. The
uncertainty is therefore a polytope in the vertex matrices, not a premise:

    A(x, p) = Σᵢ Σ_c hᵢ(x) λ_c(x, p) A_{i,c},   B(p) = Σ_c λ_c B_c,   u = Σⱼ hⱼ(x) Kⱼ x,

with the gains Kⱼ common over the corners c, so the PDC conditions are posed over (i, j, c).
It is exact (not an over-bound) because every entry of A and B is multi-affine in
(s = Δ², K_f, 1/J_motor, 1/J_gear, 1/J_arm, K_arm, d_gb, d_arm, k_gb1, k_gb3, F_v): for a
multi-affine function the product of the one-dimensional linear interpolation weights of
each coordinate reproduces it exactly from its values at the box corners. The inertias
vary as 1/J, whose interval has the same corner values as J's, so the corners are the
parameter corners themselves. K̂_gb = k̂_gb1 + k̂_gb3·Δ² is an affine image of s, so its
membership is that of s. The friction shape (F_c, F_s, v_s, v_eps) does not enter affinely:
when any of these is uncertain, the true K_f(ωm, p) becomes one more polytope coordinate,
with bounds over region × box (the controller keeps scheduling on the nominal K̂_f).

numpy only (no cvxpy): design files are re-verified with it on load.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from control_design.tsmodel import Region, TSModel, build_ts_model, design_range_problem, premise_bounds
from plant_fmu import model
from plant_fmu.model import PARAMETER_INFO, ArmParams

#: The structure a parameter box is supported for (see docs/design.md, "Robust (parameter box)").
UNCERTAIN_STRUCTURE = "reduced4"
#: Parameters that vary as 1/value (they divide the equations of motion).
INVERSE = ("J_motor", "J_gear", "J_arm")
#: Friction parameters that shape K_f(ω) non-affinely: uncertain ones make K_f a polytope coordinate.
FRICTION_SHAPE = ("F_c", "F_s", "v_s", "v_eps")
#: The largest relative spread a parameter may take (a fraction; 1 = 100 % makes it 0 or negative).
MAX_SPREAD = 1.0


@dataclass(frozen=True)
class ParameterBox:
    """Plant parameters p with p_k ∈ [(1 − r_k)·p̂_k, (1 + r_k)·p̂_k] around the nominal p̂.

    ``spreads`` is ((name, r_k), …) in :data:`plant_fmu.model.PARAMETER_INFO` order, r_k a
    fraction in (0, 1). Raises ``ValueError`` naming the parameter for an unknown name, a
    spread outside (0, 100 %) or a corner the plant or the design cannot take.
    """

    nominal: ArmParams
    spreads: tuple[tuple[str, float], ...]

    def __post_init__(self) -> None:
        names = [n for n, _ in self.spreads]
        for name, r in self.spreads:
            if name not in PARAMETER_INFO:
                raise ValueError(f"--uncertain {name}: unknown plant parameter; known: {', '.join(PARAMETER_INFO)}")
            if not (isinstance(r, float) and math.isfinite(r) and r > 0.0):
                raise ValueError(f"--uncertain {name}: the spread must be in (0, 100) %, got {r * 100:g} %")
            for v in self.bounds(name):
                problem = model.check_parameters({name: v}) or design_range_problem(replace(self.nominal, **{name: v}))
                if problem:
                    raise ValueError(f"--uncertain {name}={r * 100:g}%: the corner {name} = {v:g} is not allowed: "
                                     f"{problem}")
            if r >= MAX_SPREAD:
                raise ValueError(f"--uncertain {name}: the spread must be in (0, 100) %, got {r * 100:g} %")
        if len(set(names)) != len(names):
            raise ValueError(f"--uncertain: a parameter is given twice in {', '.join(names)}")
        if names != [n for n in PARAMETER_INFO if n in names]:
            raise ValueError("ParameterBox spreads must be in PARAMETER_INFO order")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.spreads)

    def bounds(self, name: str) -> tuple[float, float]:
        """(min, max) of parameter ``name`` over the box (its SI unit)."""
        r = dict(self.spreads).get(name, 0.0)
        v = getattr(self.nominal, name)
        return (1.0 - r) * v, (1.0 + r) * v

    def corners(self) -> list[ArmParams]:
        """The 2^m corner plants, the first name the most significant bit (0 = min, 1 = max)."""
        return [replace(self.nominal, **{n: self.bounds(n)[b] for n, b in zip(self.names, bits)})
                for bits in itertools.product((0, 1), repeat=len(self.names))]

    def contains(self, p: ArmParams, rel_tol: float = 1e-12) -> bool:
        """True when p lies in the box (parameters outside ``names`` at their nominal values)."""
        for name in PARAMETER_INFO:
            lo, hi = self.bounds(name)
            v, pad = getattr(p, name), rel_tol * max(abs(lo), abs(hi))
            if not lo - pad <= v <= hi + pad:
                return False
        return True

    def weights(self, p: ArmParams) -> np.ndarray:
        """Multilinear weights λ_c(p) ≥ 0 of the corners, Σ λ_c = 1, shape (2^m,).

        Linear interpolation in each coordinate (1/J for the inertias), multiplied: for a
        multi-affine function g, g(p) = Σ_c λ_c(p) g(p_c).
        """
        lam = np.ones(1)
        for name in self.names:
            lo, hi = self.bounds(name)
            q, q_lo, q_hi = getattr(p, name), lo, hi
            if name in INVERSE:
                q, q_lo, q_hi = 1.0 / q, 1.0 / lo, 1.0 / hi
            t = (q - q_lo) / (q_hi - q_lo) if q_hi != q_lo else 0.0  # a nominal 0 stays 0 over the box
            lam = np.outer(lam, [1.0 - t, t]).ravel()
        return lam

    def to_dict(self) -> dict:
        return {"parameters": [{"name": n, "percent": 100.0 * r, "min": self.bounds(n)[0], "max": self.bounds(n)[1]}
                               for n, r in self.spreads]}

    @classmethod
    def from_dict(cls, nominal: ArmParams, data: dict) -> ParameterBox:
        return make_box(nominal, {e["name"]: float(e["percent"]) / 100.0 for e in data["parameters"]})


def make_box(nominal: ArmParams, spreads: dict[str, float]) -> ParameterBox:
    """A :class:`ParameterBox` from {name: fraction} in any order."""
    unknown = [n for n in spreads if n not in PARAMETER_INFO]
    if unknown:
        raise ValueError(f"--uncertain {unknown[0]}: unknown plant parameter; known: {', '.join(PARAMETER_INFO)}")
    return ParameterBox(nominal, tuple((n, float(spreads[n])) for n in PARAMETER_INFO if n in spreads))


def parse_uncertain(text: str, nominal: ArmParams) -> ParameterBox:
    """``NAME=PCT%,NAME=PCT%,…`` (e.g. ``J_arm=20%,K_arm=20%``) as a box around ``nominal``.

    Raises ``ValueError`` with one line naming the parameter when the text is malformed.
    """
    spreads: dict[str, float] = {}
    for item in (s.strip() for s in text.split(",")):
        name, sep, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name:
            raise ValueError(f"--uncertain needs NAME=PERCENT% items, got {item!r}")
        if name not in PARAMETER_INFO:
            raise ValueError(f"--uncertain {name}: unknown plant parameter; known: {', '.join(PARAMETER_INFO)}")
        if name in spreads:
            raise ValueError(f"--uncertain {name}: given twice")
        if not value.endswith("%"):
            raise ValueError(f"--uncertain {name}: give the spread in percent, e.g. {name}=20%, got {value!r}")
        try:
            pct = float(value[:-1])
        except ValueError:
            raise ValueError(f"--uncertain {name}: {value!r} is not a percentage") from None
        if not (math.isfinite(pct) and 0.0 < pct < 100.0 * MAX_SPREAD):
            raise ValueError(f"--uncertain {name}: the spread must be in (0, 100) %, got {value}")
        spreads[name] = pct / 100.0
    return make_box(nominal, spreads)


@dataclass(frozen=True)
class UncertainTSModel(TSModel):
    """A :class:`TSModel` whose ``A``, ``B``, premises and bounds are the nominal ones (what the
    controller computes), plus the vertex matrices of every parameter corner.

    Attributes
    ----------
    box : ParameterBox
    corner_A : ndarray, shape (C, r, 6, 6)
        A_{i,c}: rule i (nominal premise corner) at polytope corner c (1/s², 1/s).
    corner_B : ndarray, shape (C, 6, 1)
        B_c (1/(kg·m²)).
    friction_bounds : (float, float) or None
        Bounds (N·m·s/rad) of the true K_f over region × box when the friction shape is
        uncertain (then C = 2·2^m, the friction coordinate the least significant bit), else None.
    """

    box: ParameterBox
    corner_A: np.ndarray
    corner_B: np.ndarray
    friction_bounds: tuple[float, float] | None

    @property
    def n_corners(self) -> int:
        return self.corner_A.shape[0]

    def vertex_sets(self):
        """(A_{·,c} (r, 6, 6), B_c (6, 1)) for every polytope corner c."""
        return tuple((self.corner_A[c], self.corner_B[c]) for c in range(self.n_corners))

    def blend(self, x, p: ArmParams) -> tuple[np.ndarray, np.ndarray]:
        """(h (r,), λ (C,)) with A(x, p) = Σᵢ Σ_c hᵢ λ_c A_{i,c} and B(p) = Σ_c λ_c B_c.

        h are the controller's rule weights (nominal premises); λ the polytope weights,
        which depend on p (and on ωm through K_f when the friction shape is uncertain).
        """
        h = self.weights(x)
        lam = self.box.weights(p)
        if self.friction_bounds is not None:
            lo, hi = self.friction_bounds
            t = (model.friction_secant(p, x[3]) - lo) / (hi - lo)
            lam = np.outer(lam, [1.0 - t, t]).ravel()
        return h, lam


def _rule_matrix(nominal: ArmParams, p: ArmParams, K_gb_hat: float, K_f: float) -> np.ndarray:
    """A at the plant p for the rule whose nominal premise is K̂_gb = ``K_gb_hat``: the deflection
    Δ² that gives K̂_gb under the nominal law, pushed through p's law (exact: both are affine in Δ²)."""
    if nominal.k_gb3 > 0.0:
        s = (K_gb_hat - nominal.k_gb1) / nominal.k_gb3
        K_gb = p.k_gb1 + p.k_gb3 * s
    else:  # K̂_gb is constant; k_gb3 = 0 in the whole box (its spread is relative to 0)
        K_gb = p.k_gb1 + (K_gb_hat - nominal.k_gb1)
    return np.array(model.state_matrix(p, K_gb, K_f))


def friction_bounds(box: ParameterBox, region: Region) -> tuple[float, float]:
    """Bounds of K_f(ωm, p) over |ωm| ≤ omega_max and the box (N·m·s/rad).

    For fixed ω, K_f − F_v = tanh(ω/v_eps)/ω · (F_c(1 − E) + F_s·E), E = exp(−(ω/v_s)²): affine
    in F_c, F_s, F_v and monotone in v_s and in v_eps, so its extremes over the box are at
    corners; over ω each corner's are the premise bounds of the T–S model.
    """
    names = [n for n in box.names if n in (*FRICTION_SHAPE, "F_v")]
    sub = make_box(box.nominal, {n: dict(box.spreads)[n] for n in names})
    ends = [premise_bounds(UNCERTAIN_STRUCTURE, p, region) for p in sub.corners()]
    return min(lo[1] for lo, _ in ends), max(hi[1] for _, hi in ends)


def build_uncertain_model(params: ArmParams | None, structure: str, region: Region | None,
                          box: ParameterBox) -> UncertainTSModel:
    """The T–S model of ``structure`` at the nominal ``params`` with the corners of ``box``."""
    params = params or ArmParams()
    region = region or Region()
    if structure != UNCERTAIN_STRUCTURE:
        raise ValueError(f"--uncertain needs --structure {UNCERTAIN_STRUCTURE} (got {structure}): the 16 "
                         f"rules of paper16 times the parameter corners are too many LMIs")
    if box.nominal != params:
        raise ValueError("the parameter box must be centred on the design's plant parameters")
    ts = build_ts_model(params, structure, region)
    shape_uncertain = any(n in FRICTION_SHAPE for n in box.names)
    fb = friction_bounds(box, region) if shape_uncertain else None
    rules = list(itertools.product((0, 1), repeat=len(ts.premises)))
    A, B = [], []
    for p in box.corners():
        b = np.array(model.input_vector(p)).reshape(6, 1)
        for f in ((0, 1) if fb else (None,)):
            blocks = []
            for bits in rules:
                K_gb_hat = ts.z_max[0] if bits[0] else ts.z_min[0]
                if fb:
                    K_f = fb[f]
                else:  # scheduled: only F_v may differ from nominal, and K_f is affine in it
                    K_f = (ts.z_max[1] if bits[1] else ts.z_min[1]) + (p.F_v - params.F_v)
                blocks.append(_rule_matrix(params, p, K_gb_hat, K_f))
            A.append(blocks)
            B.append(b)
    fields = {k: getattr(ts, k) for k in ts.__dataclass_fields__}
    return UncertainTSModel(**fields, box=box, corner_A=np.array(A), corner_B=np.array(B), friction_bounds=fb)


def uncertain_to_dict(ts: UncertainTSModel) -> dict:
    """The ``uncertain`` entry of a design file: the box, and how the polytope was made."""
    return {**ts.box.to_dict(), "n_corners": ts.n_corners,
            "friction": "unscheduled K_f polytope" if ts.friction_bounds else "scheduled on the nominal K_f",
            "friction_bounds": list(ts.friction_bounds) if ts.friction_bounds else None}


def box_of(params: dict, data: dict) -> ParameterBox:
    """The :class:`ParameterBox` of a design file's ``uncertain`` entry."""
    return ParameterBox.from_dict(ArmParams.from_dict(params), data)


__all__ = ["ParameterBox", "UncertainTSModel", "build_uncertain_model", "make_box", "parse_uncertain",
           "uncertain_to_dict"]
