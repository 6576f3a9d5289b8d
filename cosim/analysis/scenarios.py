"""The scenarios of ``cosim compare`` and one co-simulated run of each: its outcome and figures.

The paper's scenario (arm at 2° → 0) and set-point steps from rest. Each run is stepped by the
master in a child process (:func:`cosim.master.isolated.run_isolated`), stopped early when the
plant diverges or the wall-time budget is spent, and summed up by :func:`figures`. The child
process is run_isolated's: it dies with ``compare``, is stopped (and :class:`Interrupted` raised)
on SIGINT, SIGTERM and SIGHUP, is stopped as hung after ``step_timeout`` s without a new row, and
leaves nothing in the temporary folder, whatever became of it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from control_design.scenario import PAPER_THETA_ARM_0
from cosim.analysis.metrics import settling_time
from cosim.analysis.results import energy
from cosim.master.fmu import FMUError
from cosim.master.isolated import DEFAULT_STEP_TIMEOUT, run_isolated
from cosim.master.system import SystemError_

#: A state beyond these magnitudes counts as diverged (rad, rad/s).
DIVERGED_ANGLE = 100.0
DIVERGED_SPEED = 1e3


@dataclass(frozen=True)
class Scenario:
    name: str
    label: str
    theta_arm_0: float  # rad, plant start
    theta_ref: float  # rad, controller set-point

    @property
    def e0(self) -> np.ndarray:
        """Initial error x(0) − x_ref (rad, rad/s)."""
        return np.array([-self.theta_ref, -self.theta_ref, self.theta_arm_0 - self.theta_ref, 0.0, 0.0, 0.0])

    def start_values(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {"plant": {}, "controller": {}}
        if self.theta_arm_0:
            out["plant"]["theta_arm_0"] = self.theta_arm_0
        if self.theta_ref:
            out["controller"]["theta_ref"] = self.theta_ref
        return out


def scenarios(step_degrees=(30.0, 90.0)) -> list[Scenario]:
    """The paper's scenario, then one set-point step from rest per entry of ``step_degrees``."""
    out = [Scenario("paper", "paper: arm 2 deg -> 0", PAPER_THETA_ARM_0, 0.0)]
    for deg in step_degrees:
        out.append(Scenario(f"step{deg:g}".replace(".", "p").replace("-", "m"), f"step 0 -> {deg:g} deg",
                            0.0, math.radians(deg)))
    return out


class WallBudget:
    """progress() callback of the master that stops a run taking too long.

    A diverging loop makes the plant's error-controlled integrator crawl; raising
    FMUError here makes the master keep the rows so far and record the reason.
    """

    def __init__(self, seconds: float):
        # time.monotonic is one clock for the whole machine: the budget is kept in the child
        # process that runs the master, from the time it was set in the parent
        self.seconds, self.start = seconds, time.monotonic()

    def __call__(self, fraction: float) -> None:
        if fraction < 1.0 and time.monotonic() - self.start > self.seconds:
            raise FMUError(f"stopped: wall-time budget of {self.seconds:g} s exceeded "
                           f"(the plant integrator slowed down)")


class Watchdog:
    """Row sink of the master that stops a run as soon as the plant's state diverges
    (beyond DIVERGED_ANGLE from the set-point or DIVERGED_SPEED, or non-finite): past that
    point the plant's integrator only slows down and nothing more is learnt."""

    def __init__(self, theta_ref: float):
        self.theta_ref = theta_ref
        self.angles: list[int] = []
        self.speeds: list[int] = []

    def header(self, columns: list[str]) -> None:
        self.angles = [columns.index(f"plant.{n}") for n in ("theta_motor", "theta_gear", "theta_arm")
                       if f"plant.{n}" in columns]
        self.speeds = [columns.index(f"plant.{n}") for n in ("omega_motor", "omega_gear", "omega_arm")
                       if f"plant.{n}" in columns]

    def row(self, values) -> None:
        ref = self.theta_ref
        if all(abs(values[i] - ref) <= DIVERGED_ANGLE for i in self.angles) and \
                all(abs(values[i]) <= DIVERGED_SPEED for i in self.speeds):
            return  # (a NaN fails both comparisons and lands below)
        raise FMUError(f"stopped: the plant state diverged at t = {values[0]:g} s "
                       f"(|angle - theta_ref| > {DIVERGED_ANGLE:g} rad or |speed| > {DIVERGED_SPEED:g} rad/s)")


def run_scenario(system, scenario: Scenario, t_end: float, step: float, controller_values: dict,
                 max_wall_s: float, csv_path: Path, step_timeout: float | None = DEFAULT_STEP_TIMEOUT):
    """Co-simulate one scenario in a child process (an FMU that crashes, hangs for ``step_timeout``
    s or returns fmi2Fatal ends that run only); the trajectory lands in ``csv_path``. Returns the
    master's Result, or the reason the system was refused before any step. SIGINT, SIGTERM and
    SIGHUP stop the child and raise :class:`~cosim.master.isolated.Interrupted`. A hang is stopped
    after ``max_wall_s`` at the latest: the wall-time budget of a run bounds its silence too."""
    step_timeout = min(step_timeout, max_wall_s) if step_timeout else max_wall_s
    start = scenario.start_values()
    start["controller"].update(controller_values)
    try:
        return run_isolated(system, t_end, step, "gauss-seidel", csv_path, start_values=start,
                            progress=WallBudget(max_wall_s), watch=Watchdog(scenario.theta_ref),
                            step_timeout=step_timeout)
    except SystemError_ as e:
        return str(e)


def figures(result, scenario: Scenario) -> dict:
    """Figures of merit of a run and its outcome, from the trajectory (what compare.json holds)."""
    if isinstance(result, str):
        return {"outcome": f"failed before the first step: {result.splitlines()[0]}", "completed": False,
                "settled": False, "error": result}
    data = result.array() if result.rows else np.zeros((0, len(result.columns)))
    col = {name: result.columns.index(name) for name in result.columns}
    out: dict = {"error": result.error, "wall_time_s": result.wall_time_s, "rows": len(result.rows)}
    if len(data) < 2:
        out.update(outcome=f"failed at t = 0 s: {first_line(result.error)}", completed=False, settled=False)
        return out
    t = data[:, 0]
    th_a = data[:, col["plant.theta_arm"]]
    w_a = data[:, col["plant.omega_arm"]]
    w_m = data[:, col["plant.omega_motor"]]
    tau = data[:, col["plant.tau_in"]]
    states = data[:, [col[f"plant.{n}"] for n in ("theta_motor", "theta_gear", "theta_arm")]]
    speeds = data[:, [col[f"plant.{n}"] for n in ("omega_motor", "omega_gear", "omega_arm")]]
    finite = np.all(np.isfinite(states), axis=1) & np.all(np.isfinite(speeds), axis=1)
    big = ~finite | np.any(np.abs(states - scenario.theta_ref) > DIVERGED_ANGLE, axis=1) | \
        np.any(np.abs(speeds) > DIVERGED_SPEED, axis=1)
    ok = np.isfinite(tau) & finite
    err = th_a - scenario.theta_ref
    ts = settling_time(t, err) if np.all(finite) else math.inf
    out.update({
        "t_last_s": float(t[-1]),
        "settling_time_s": ts if math.isfinite(ts) else None,
        "peak_torque_Nm": float(np.max(np.abs(tau[ok]))) if ok.any() else None,
        "peak_arm_velocity_rad_s": float(np.max(np.abs(w_a[ok]))) if ok.any() else None,
        "energy_J": energy(t[ok], tau[ok], w_m[ok]) if ok.any() else None,
        "final_arm_error_rad": float(err[-1]),
    })
    if "controller.in_region" in col:
        out["outside_region_fraction"] = float(np.mean(data[:, col["controller.in_region"]] < 0.5))
    completed = result.error is None and not big.any()
    out["completed"] = completed
    out["settled"] = completed and math.isfinite(ts)
    if big.any():
        out["outcome"] = f"diverged at t = {t[int(np.argmax(big))]:.3g} s"
    elif result.error:
        out["outcome"] = f"failed at t = {t[-1]:.3g} s: {first_line(result.error)}"
    elif not math.isfinite(ts):
        out["outcome"] = f"did not settle in {t[-1]:g} s"
    else:
        out["outcome"] = "settled"
    out["partial"] = not completed
    return out


def first_line(text: str | None) -> str:
    return (text or "no message").strip().splitlines()[0][:160]
