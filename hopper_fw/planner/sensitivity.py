"""How far theta(T) moves when the robot is not the model (issue 22): the first-order
sensitivity of a planned maneuver's final body angle.

theta(T) = theta0 - integral_0^T k(l(t)) u1(t) dt with k = s^2 / (r + s^2), s = l + d and
r = I / m, so the robot enters only through the inertia ratio r (m^2) and the upper
leg length d (m)::

    d theta / d r =  T integral_0^1 s^2 / (r + s^2)^2 u1 dtau          (rad per m^2)
    d theta / d d = -T integral_0^1 2 r s / (r + s^2)^2 u1 dtau        (rad per m)

A touchdown later than T changes nothing to first order: the motors have stopped,
d theta / d T = -k(l(T)) u1(T) = 0 exactly for a plan with zero ends.  One that comes
delta s early cuts the end off: theta moves by ``early_touchdown * delta^2`` rad,
early_touchdown = -k(l(T)) du1/dt(T) / 2 (rad/s^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.polynomial import polynomial as npoly

from hopper_fw.checks import NUMBER

if TYPE_CHECKING:
    from hopper_fw.planner.trajectory import Trajectory

DEFAULT_RELATIVE = 0.10
"""The relative error of I/m and d that the reported miss is for."""
RECORD = {
    "inertia_ratio": NUMBER,
    "upper_leg_length": NUMBER,
    "late_touchdown": NUMBER,
    "early_touchdown": NUMBER,
    "relative_error": NUMBER,
    "miss": {"inertia_ratio": NUMBER, "upper_leg_length": NUMBER, "both": NUMBER},
}
"""The shape of :meth:`Sensitivity.as_dict` as plan files and manifests record it (this
module loads no solver: the readers use it)."""


@dataclass(frozen=True)
class Sensitivity:
    """The first-order sensitivity of theta(T) (rad per unit) and the parameters it is
    taken at: ``inertia_ratio`` d theta/d(I/m) (rad/m^2), ``upper_leg_length`` d theta/dd
    (rad/m), ``late_touchdown`` d theta/dT of a longer flight (rad/s), ``early_touchdown``
    the coefficient of delta^2 of a flight delta s short (rad/s^2); ``ratio`` I/m (m^2)
    and ``d`` (m)."""

    inertia_ratio: float
    upper_leg_length: float
    late_touchdown: float
    early_touchdown: float
    ratio: float
    d: float

    def miss(self, relative: float = DEFAULT_RELATIVE) -> dict[str, float]:
        """First-order |theta(T) error| (rad) for I/m, and for d, each off by ``relative``
        of its value, and for both at once at the worst corner of that box."""
        r = abs(self.inertia_ratio) * relative * self.ratio
        d = abs(self.upper_leg_length) * relative * self.d
        return {"inertia_ratio": r, "upper_leg_length": d, "both": r + d}

    def as_dict(self, relative: float = DEFAULT_RELATIVE) -> dict:
        """The plan file's ``result.sensitivity``: the derivatives (rad per unit) and the
        first-order miss (rad) for ``relative`` errors."""
        return {
            "inertia_ratio": self.inertia_ratio,
            "upper_leg_length": self.upper_leg_length,
            "late_touchdown": self.late_touchdown,
            "early_touchdown": self.early_touchdown,
            "relative_error": relative,
            "miss": self.miss(relative),
        }

    def lines(self, relative: float = DEFAULT_RELATIVE) -> list[str]:
        """Three lines of text for the CLI."""
        m = {k: math.degrees(v) for k, v in self.miss(relative).items()}
        return [
            f"  sensitivity     dtheta/d(I/m) {self.inertia_ratio:.6g} rad/m^2, dtheta/dd"
            f" {self.upper_leg_length:.6g} rad/m",
            f"  touchdown       late: {self.late_touchdown:.3g} rad/s; delta s early:"
            f" {self.early_touchdown:.6g} rad/s^2 x delta^2",
            f"  miss at {relative:.0%}     I/m {m['inertia_ratio']:.3f} deg, d"
            f" {m['upper_leg_length']:.3f} deg, both {m['both']:.3f} deg (first order)",
        ]


def kernels(s: np.ndarray, r: float, slopes: bool = False) -> np.ndarray:
    """The integrands' factors of u1 at s = l + d (m), shape (2,) + s.shape: d theta/d r
    is T integral of kernels[0] u1 dtau, d theta/d d likewise of kernels[1]; with
    ``slopes`` their derivatives in s (per m) instead."""
    s2 = s * s
    den = r + s2
    if slopes:
        return np.stack([2.0 * s * (r - s2) / den**3, -2.0 * r * (r - 3.0 * s2) / den**3])
    return np.stack([s2 / den**2, -2.0 * r * s / den**2])


def sensitivity(traj: Trajectory, tol: float = 1e-15) -> Sensitivity:
    """The sensitivity of ``traj``'s theta(T): Gauss-Legendre over [0, 1] in tau, the
    node count doubled until both integrals settle to ``tol`` (relative)."""
    from hopper_fw.planner.physics import composite_gauss_01
    from hopper_fw.planner.poly import horner

    robot = traj.robot
    r = robot.body_inertia / robot.leg_mass
    d = robot.upper_leg_length
    c1 = np.asarray(traj.psi_poly, dtype=float)
    lpoly = npoly.polyint(np.asarray(traj.l_poly, dtype=float) * traj.duration, k=[traj.start.l])

    def integrals(nodes: int) -> np.ndarray:
        x, w = composite_gauss_01(nodes)
        kernel = kernels(npoly.polyval(x, lpoly) + d, r) * horner(c1, x)
        return traj.duration * np.array([kernel[0] @ w, kernel[1] @ w])

    nodes, value = 64, integrals(64)
    while nodes < 4096:
        nodes *= 2
        finer = integrals(nodes)
        settled = np.all(np.abs(finer - value) <= tol * np.maximum(np.abs(finer), 1e-300))
        value = finer
        if settled:
            break
    l_end = float(npoly.polyval(1.0, lpoly))
    k_end = float(robot.k(l_end))
    u1_end = float(horner(c1, 1.0))
    du1_end = float(horner(npoly.polyder(c1), 1.0)) / traj.duration  # rad/s^2
    return Sensitivity(
        inertia_ratio=float(value[0]),
        upper_leg_length=float(value[1]),
        late_touchdown=-k_end * u1_end + 0.0,  # + 0.0: 0, not -0, for a zero end
        early_touchdown=-0.5 * k_end * du1_end,
        ratio=r,
        d=d,
    )


def zoh_sensitivity(robot, start, u1: np.ndarray, u2: np.ndarray, dt: float) -> tuple[float, float]:
    """d theta(T)/d(I/m) (rad/m^2) and d theta(T)/dd (rad/m) of setpoints ``u1`` (rad/s),
    ``u2`` (m/s) (shape (N,)) each held for ``dt`` s from ``start`` (psi, l, theta):
    what a table plays, by 4-point Gauss-Legendre per tick (l is linear within one)."""
    r = robot.body_inertia / robot.leg_mass
    l_start = start[1] + np.concatenate([[0.0], np.cumsum(u2 * dt)])[:-1]
    x, w = np.polynomial.legendre.leggauss(4)
    s = l_start[:, None] + u2[:, None] * (0.5 * (x + 1.0) * dt)[None, :] + robot.upper_leg_length
    per_tick = kernels(s, r) @ (0.5 * dt * w)  # (2, N): each tick's integral of the kernels
    return float(per_tick[0] @ u1), float(per_tick[1] @ u1)
