"""Physics of the flexible-joint arm (paper Sec. 3, as read by docs/model.md §1).

State ``x = [θm, θg, θa, ωm, ωg, ωa]`` (rad, rad/s), input ``u = τ_in`` (N·m).
Standard library only: this module runs inside the FMUs.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, fields

N_STATES = 6
STATE_NAMES = (
    "theta_motor",
    "theta_gear",
    "theta_arm",
    "omega_motor",
    "omega_gear",
    "omega_arm",
)
STATE_UNITS = ("rad", "rad", "rad", "rad/s", "rad/s", "rad/s")

#: Parameter name -> (unit, description); the order is the FMU's.
PARAMETER_INFO = {
    "J_motor": ("kg.m2", "motor inertia"),
    "J_gear": ("kg.m2", "gear inertia"),
    "J_arm": ("kg.m2", "arm inertia"),
    "K_arm": ("N.m/rad", "arm torsional stiffness"),
    "d_gb": ("N.m.s/rad", "gearbox damping"),
    "d_arm": ("N.m.s/rad", "arm damping"),
    "k_gb1": ("N.m/rad", "linear gearbox stiffness"),
    "k_gb3": ("N.m/rad3", "cubic gearbox stiffness"),
    "F_c": ("N.m", "Coulomb friction level"),
    "F_s": ("N.m", "static (breakaway) friction level"),
    "v_s": ("rad/s", "Stribeck velocity"),
    "F_v": ("N.m.s/rad", "viscous friction coefficient"),
    "v_eps": ("rad/s", "velocity scale of the tanh sign smoothing"),
}

_POSITIVE = ("J_motor", "J_gear", "J_arm", "v_s", "v_eps")


@dataclass(frozen=True)
class ArmParams:
    """Physical parameters of the arm (Table 1 plus the docs/model.md defaults).

    Inertias in kg·m², stiffnesses in N·m/rad (``k_gb3`` in N·m/rad³), damping
    and viscous friction in N·m·s/rad, friction levels in N·m, velocities in rad/s.
    Raises ``ValueError`` naming the parameter when a value is not physical.
    """

    J_motor: float = 6.3e-3
    J_gear: float = 40e-3
    J_arm: float = 13e-3
    K_arm: float = 6.0
    d_gb: float = 35e-3
    d_arm: float = 95e-3
    k_gb1: float = 20.0
    k_gb3: float = 10.0
    F_c: float = 0.05
    F_s: float = 0.08
    v_s: float = 0.1
    F_v: float = 0.01
    v_eps: float = 0.01

    def __post_init__(self) -> None:
        problem = check_parameters(asdict(self))
        if problem:
            raise ValueError(problem)

    @classmethod
    def from_dict(cls, values: dict) -> ArmParams:
        """Build from a mapping, rejecting unknown names with a clear message."""
        unknown = sorted(set(values) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"unknown plant parameter(s): {', '.join(unknown)}")
        problem = check_parameters(values)
        if problem:
            raise ValueError(problem)
        return cls(**{k: float(v) for k, v in values.items()})


def check_parameters(values: dict) -> str | None:
    """Return a one-line message for the first non-physical value, else None."""
    for name, value in values.items():
        unit = PARAMETER_INFO.get(name, ("", ""))[0]
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            return f"parameter {name} must be a number, got {value!r}"
        if not math.isfinite(value):
            return f"parameter {name} must be finite, got {value!r}"
        if name in _POSITIVE and value <= 0.0:
            return f"parameter {name} must be > 0 {unit}, got {value!r}"
        if name not in _POSITIVE and value < 0.0:
            return f"parameter {name} must be >= 0 {unit}, got {value!r}"
    return None


class BoundModel:
    """The laws and the equations of motion of one parameter set, as functions of the state alone.

    Made by :func:`bind`. The parameters are closure constants, not attribute look-ups: the
    integrators and the controller call these per step (the accelerations cost 20 % less so).
    Every law is written here once; the module-level functions of ``(p, …)`` call these.
    """

    __slots__ = ("params", "gearbox_stiffness", "gearbox_torque", "friction_torque", "friction_secant",
                 "accelerations")

    def __init__(self, params: ArmParams, **laws):
        self.params = params
        for name, fn in laws.items():
            setattr(self, name, fn)


@functools.lru_cache(maxsize=32)
def bind(p: ArmParams) -> BoundModel:
    """The :class:`BoundModel` of p (cached: equal parameter sets share one)."""
    J_motor, J_gear, J_arm, K_arm, d_gb, d_arm = p.J_motor, p.J_gear, p.J_arm, p.K_arm, p.d_gb, p.d_arm
    k_gb1, k_gb3, F_c, F_s, v_s, F_v, v_eps = p.k_gb1, p.k_gb3, p.F_c, p.F_s, p.v_s, p.F_v, p.v_eps
    exp, tanh = math.exp, math.tanh

    def gearbox_stiffness(delta: float) -> float:
        return k_gb1 + k_gb3 * delta * delta

    def gearbox_torque(delta: float) -> float:
        return gearbox_stiffness(delta) * delta

    def stribeck_level(omega: float) -> float:
        r = omega / v_s
        return F_c + (F_s - F_c) * exp(-r * r)

    def friction_torque(omega: float) -> float:
        return stribeck_level(omega) * tanh(omega / v_eps) + F_v * omega

    def friction_secant(omega: float) -> float:
        s = omega / v_eps
        # tanh(s)/s without cancellation near 0 (series error < 1e-17 for |s| < 1e-4).
        tanh_over_s = tanh(s) / s if abs(s) > 1e-4 else 1.0 - s * s / 3.0
        return stribeck_level(omega) * tanh_over_s / v_eps + F_v

    def accelerations(th_m: float, th_g: float, th_a: float, w_m: float, w_g: float, w_a: float,
                      tau_in: float) -> tuple[float, float, float]:
        t_gb = gearbox_torque(th_m - th_g) + d_gb * (w_m - w_g)
        t_arm = K_arm * (th_g - th_a) + d_arm * (w_g - w_a)
        return (tau_in - t_gb - friction_torque(w_m)) / J_motor, (t_gb - t_arm) / J_gear, t_arm / J_arm

    return BoundModel(p, gearbox_stiffness=gearbox_stiffness, gearbox_torque=gearbox_torque,
                      friction_torque=friction_torque, friction_secant=friction_secant, accelerations=accelerations)


def gearbox_stiffness(p: ArmParams, delta: float) -> float:
    """Secant gearbox stiffness K_gb(Δ) = k_gb1 + k_gb3·Δ² in N·m/rad."""
    return bind(p).gearbox_stiffness(delta)


def gearbox_torque(p: ArmParams, delta: float) -> float:
    """Gearbox spring torque τ_gb = K_gb(Δ)·Δ in N·m for deflection Δ = θm − θg."""
    return bind(p).gearbox_torque(delta)


def friction_torque(p: ArmParams, omega: float) -> float:
    """Tustin/Stribeck friction torque τ_f(ω) = (F_c + (F_s − F_c)·e^−(ω/v_s)²)·tanh(ω/v_eps) + F_v·ω in N·m."""
    return bind(p).friction_torque(omega)


def friction_secant(p: ArmParams, omega: float) -> float:
    """Secant friction coefficient K_f(ω) = τ_f(ω)/ω in N·m·s/rad.

    Continuous at ω = 0, where it equals F_s/v_eps + F_v.
    """
    return bind(p).friction_secant(omega)


def state_matrix(p: ArmParams, K_gb: float, K_f: float) -> list[list[float]]:
    """State-dependent A(x) of paper Eq. 13 for given K_gb, K_f (6×6, SI units)."""
    Jm, Jg, Ja = p.J_motor, p.J_gear, p.J_arm
    return [
        [0.0, 0.0, 0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        [-K_gb / Jm, K_gb / Jm, 0.0, -(p.d_gb + K_f) / Jm, p.d_gb / Jm, 0.0],
        [
            K_gb / Jg,
            -(K_gb + p.K_arm) / Jg,
            p.K_arm / Jg,
            p.d_gb / Jg,
            -(p.d_gb + p.d_arm) / Jg,
            p.d_arm / Jg,
        ],
        [0.0, p.K_arm / Ja, -p.K_arm / Ja, 0.0, p.d_arm / Ja, -p.d_arm / Ja],
    ]


def input_vector(p: ArmParams) -> list[float]:
    """Input matrix B = e₄/J_motor as a list of 6 entries (1/(kg·m²))."""
    return [0.0, 0.0, 0.0, 1.0 / p.J_motor, 0.0, 0.0]


def accelerations(p: ArmParams, th_m: float, th_g: float, th_a: float, w_m: float, w_g: float, w_a: float,
                  tau_in: float) -> tuple[float, float, float]:
    """Angular accelerations (ω̇m, ω̇g, ω̇a) in rad/s² at state (θm, θg, θa, ωm, ωg, ωa) and torque τ_in.

    The equations of motion (paper Eqs. 4–12, corrected), written once in :func:`bind`; hot
    loops call ``bind(p).accelerations`` directly.
    """
    return bind(p).accelerations(th_m, th_g, th_a, w_m, w_g, w_a, tau_in)


def derivatives(p: ArmParams, x, tau_in: float) -> list[float]:
    """Nonlinear vector field ẋ = f(x, τ_in): the velocities, then :func:`accelerations`."""
    th_m, th_g, th_a, w_m, w_g, w_a = x
    return [w_m, w_g, w_a, *accelerations(p, th_m, th_g, th_a, w_m, w_g, w_a, tau_in)]


def rk4_step(p: ArmParams, x: list[float], tau_in: float, h: float) -> list[float]:
    """One classical Runge–Kutta step of length h (s) with constant torque."""
    k1 = derivatives(p, x, tau_in)
    k2 = derivatives(p, [xi + 0.5 * h * ki for xi, ki in zip(x, k1)], tau_in)
    k3 = derivatives(p, [xi + 0.5 * h * ki for xi, ki in zip(x, k2)], tau_in)
    k4 = derivatives(p, [xi + h * ki for xi, ki in zip(x, k3)], tau_in)
    c = h / 6.0
    return [
        xi + c * (a + 2.0 * b + 2.0 * d + e)
        for xi, a, b, d, e in zip(x, k1, k2, k3, k4)
    ]
