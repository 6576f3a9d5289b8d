"""The paper's scenario and the default design options: the one home of these constants.

Standard library only, so that the command line can read its defaults without importing
numpy or cvxpy. See docs/model.md §1–§3 for what each number means.
"""

from __future__ import annotations

import math

#: Arm start angle of the paper's scenario (Sec. 6): 2° (rad); everything else at rest.
PAPER_THETA_ARM_0 = math.radians(2.0)
#: The paper's initial state x(0) = [θm, θg, θa, ωm, ωg, ωa] (rad, rad/s).
PAPER_X0 = (0.0, 0.0, PAPER_THETA_ARM_0, 0.0, 0.0, 0.0)
#: The paper's scenario as start values of the plant FMU: {component: {variable: value}}.
PAPER_START = {"plant": {"theta_arm_0": PAPER_THETA_ARM_0}}
#: Simulated time (s) and communication step (s) of the main job.
PAPER_T_END = 3.0
PAPER_STEP = 1e-3
#: The paper's reported results (Sec. 7, Figs. 2–3).
PAPER_RESULTS = {"settling_time_s": 1.5, "peak_torque_Nm": 7880.0, "peak_arm_velocity_rad_s": 7.8}

DEFAULT_STRUCTURE = "paper16"
#: Decay rate α (1/s) and input bound μ (N·m) of the default design.
DEFAULT_ALPHA = 3.0
DEFAULT_MU = 10.0
#: Weights of the guaranteed-cost design (``--objective cost``): J = ∫(xᵀ diag(Q) x + R·τ²) dt,
#: x = [θm, θg, θa, ωm, ωg, ωa] (rad, rad/s), τ in N·m; and the input bound (N·m) and region
#: (rad, rad/s) the command line uses with it. Chosen by ``python -m bench.cost`` (docs/design.md).
DEFAULT_COST_Q = (100.0, 100.0, 100.0, 1.0, 1.0, 1.0)
DEFAULT_COST_R = 1e-3
COST_MU = 5.0
COST_DELTA_MAX = 0.5
COST_OMEGA_MAX = 2.0
#: Named diagonals of Q for ``--Q``.
COST_Q_PRESETS = {"fast": DEFAULT_COST_Q, "identity": (1.0,) * 6, "arm": (0.0, 0.0, 100.0, 0.0, 0.0, 0.0)}
#: Operating region of the T–S model: |Δ| ≤ delta_max (rad), |ωm| ≤ omega_max (rad/s).
DEFAULT_DELTA_MAX = 2.0 * math.pi
DEFAULT_OMEGA_MAX = 10.0
#: The SDP solver tried first.
DEFAULT_SOLVER = "CLARABEL"
