"""The paper's published result (Yang 2017, section 5), for comparison with ours.

The printed quintic coefficients are listed highest power of t first, with
the constant term 0 (so u(0) = 0); simulating them under the stated model
shows where they actually take the robot.
"""

from __future__ import annotations

import math

from hopper_fw.model import Robot, State
from hopper_fw.planner.trajectory import Trajectory

PAPER_ROBOT = Robot(body_inertia=16.66, leg_mass=10.0, upper_leg_length=0.5)
PAPER_DURATION = 5.0
PAPER_START = State(0.0, 0.0, 0.0)
PAPER_GOAL = State(-math.pi / 4, 0.25, math.pi / 12)
PAPER_U1_T = (0.0002, 0.0089, -0.1030, 0.3584, -0.4557)
"""u1(t) coefficients of t^5 ... t^1 as printed (rad/s); constant term 0."""
PAPER_U2_T = (-0.0001, -0.0022, 0.0265, -0.0964, 0.1321)
"""u2(t) coefficients of t^5 ... t^1 as printed (m/s); constant term 0."""


def _tau_coefficients(printed, duration: float) -> tuple[float, ...]:
    """Ascending tau-coefficients of sum_k a_k t^k with t = T tau."""
    ascending = [0.0, *reversed(printed)]
    return tuple(float(a * duration**k) for k, a in enumerate(ascending))


def published_trajectory() -> Trajectory:
    """The paper's printed controls as a trajectory of the stated model."""
    return Trajectory(
        PAPER_ROBOT,
        PAPER_DURATION,
        PAPER_START,
        _tau_coefficients(PAPER_U1_T, PAPER_DURATION),
        _tau_coefficients(PAPER_U2_T, PAPER_DURATION),
    )


def published_result() -> dict:
    """Where the printed coefficients end: q(T) by solve_ivp, u(T), energy."""
    traj = published_trajectory()
    sim = traj.simulate()
    final = sim.y[:, -1]
    return {
        "final": final,
        "goal_error": final - PAPER_GOAL.as_array(),
        "u_end": traj.controls(PAPER_DURATION),
        "energy": traj.energy(),
        "trajectory": traj,
    }
