"""Robust plans (issue 22): the nominal goal exact, and theta(T) held over a box of robots.

theta(T) depends on the robot only through r = I / m (m^2) and d (m).  Over the box
r +- dr, d +- dd the first-order miss is |a| + |b| with a = dtheta/dr dr and
b = dtheta/dd dd (rad; :mod:`.sensitivity`); both are smooth in the coefficients z::

    a(z) = dr T integral_0^1 f_r(s) u1 dtau,   b(z) = dd T integral_0^1 f_d(s) u1 dtau

(s = l + d; f_r, f_d: :func:`~.sensitivity.kernels`), linear in u1 and, through s, not
in u2; their gradients are the integrals differentiated under the sign.  A robust plan
starts from the nominal optimum and is one more SLSQP solve with the same goal, ends and
limits, and either

* ``tolerance``: |a| + |b| <= tol, as the four smooth constraints -tol <= a +- b <= tol, or
* ``weight``: the objective energy + weight (a^2 + b^2) (a^2 + b^2 is half the sum of
  (a + b)^2 and (a - b)^2: between half the worst-case miss squared and all of it).

Its record (:class:`~.result.Robust`) has the miss re-simulated at the box's four corners by
adaptive quadrature of the emitted polynomials (not the planner's fixed-node fast path)
and the energy against the nominal optimum's.
"""

from __future__ import annotations

import numpy as np

from hopper_fw.model import Maneuver, Robot
from hopper_fw.planner.config import RobustOptions
from hopper_fw.planner.refine import Refiner
from hopper_fw.planner.result import CORNERS, Robust
from hopper_fw.planner.sensitivity import kernels, sensitivity
from hopper_fw.planner.trajectory import Trajectory

SHRINK = 1e-6
"""The tolerance is solved for this much (relative) inside, so that the emitted plan,
whose Newton steps on the goal move it by rounding, holds it."""
CONTINUATION = 2
"""Intermediate tolerances a robust solve also passes through, from the nominal optimum's
miss down to the one asked for: from the paper's nominal optimum a direct solve for
0.1 deg ended in a local optimum of 3969x the energy, the path through two steps in one
of 16.3x."""


class BoxMiss:
    """a(z), b(z) (rad) and their gradients, by the refiner's Gauss-Legendre nodes."""

    def __init__(self, refiner: Refiner, box: tuple[float, float]) -> None:
        m = refiner.maneuver
        self.path, self.T, self.n = refiner.path, m.duration, refiner.n
        self.r = m.robot.body_inertia / m.robot.leg_mass
        self.s0 = m.start.l + m.robot.upper_leg_length
        self.scale = np.asarray(box, dtype=float)[:, None]  # (2, 1): dr, dd
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a, b), shape (2,), and the Jacobian, shape (2, 2 size)."""
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        p, T, n = self.path, self.T, self.n
        w = p.weights
        u1 = p._values @ z[:n]
        s = self.s0 + T * (p._cumulative @ z[n:])
        f = kernels(s, self.r) * w * self.scale  # (2, nodes)
        df = kernels(s, self.r, slopes=True) * (w * u1) * self.scale
        value = T * (f @ u1)
        jac = np.hstack([T * (f @ p._values), T * T * (df @ p._cumulative)])
        self._cache = (key, value, jac)
        return value, jac

    def worst(self, z: np.ndarray) -> float:
        """The first-order worst-case miss |a| + |b| (rad)."""
        return float(np.abs(self.evaluate(z)[0]).sum())

    def constraint(self, tolerance: float) -> dict:
        """-tol <= a + b <= tol and -tol <= a - b <= tol, for SLSQP (>= 0 held)."""
        signs = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
        bound = tolerance * (1.0 - SHRINK)
        return {
            "type": "ineq",
            "fun": lambda z: bound - signs @ self.evaluate(z)[0],
            "jac": lambda z: -signs @ self.evaluate(z)[1],
        }

    def objective(self, weight: float):
        """(energy + weight (a^2 + b^2)) / (2 T) and its gradient."""
        c = weight / self.T

        def fun(z):
            ab, jac = self.evaluate(z)
            return 0.5 * float(z @ z) + 0.5 * c * float(ab @ ab), z + c * (ab @ jac)

        return fun


def corner_robot(robot: Robot, box: tuple[float, float], corner: tuple[int, int]) -> Robot:
    """``robot`` at a corner of the box: I/m moved by corner[0] dr (through I), d by
    corner[1] dd."""
    r = robot.body_inertia / robot.leg_mass + corner[0] * box[0]
    return Robot(r * robot.leg_mass, robot.leg_mass, robot.upper_leg_length + corner[1] * box[1])


def corner_misses(traj: Trajectory, theta_goal: float, box: tuple[float, float]) -> tuple:
    """theta(T) - theta_goal (rad) of ``traj``'s controls at each corner of ``box``."""
    out = []
    for corner in CORNERS:
        moved = Trajectory(
            corner_robot(traj.robot, box, corner),
            traj.duration,
            traj.start,
            traj.psi_poly,
            traj.l_poly,
        )
        out.append(float(moved.final_state()[2] - theta_goal))
    return tuple(out)


def box_of(options: RobustOptions, maneuver: Maneuver) -> tuple[float, float]:
    """The box's half-widths for ``maneuver``'s robot (m^2, m)."""
    robot = maneuver.robot
    return options.box(robot.body_inertia / robot.leg_mass, robot.upper_leg_length)


def robust_solve(
    refiner: Refiner, z0: np.ndarray, options: RobustOptions, warm: tuple = ()
) -> tuple[np.ndarray | None, int, int, float]:
    """The robust plan's coefficients from the nominal optimum ``z0`` (shape (2 size,)):
    (z, or None where no accepted solve holds the tolerance; iterations; evaluations;
    the least first-order miss reached, rad).

    ``warm``: starts known nearby (a library's grid neighbours' robust optima), each one
    exact solve; where one is accepted the lowest of them is the plan.  Otherwise a tolerance
    is solved for from ``z0`` directly and along :data:`CONTINUATION` tolerances from its
    miss down to it, the lower energy kept; a solve not accepted is solved once more from
    where it ended.  A weight: one solve from ``z0`` and from each warm start, the lowest
    objective kept."""
    miss = BoxMiss(refiner, box_of(options, refiner.maneuver))
    count = [0, 0]

    def solve(z, **kw) -> np.ndarray:
        z, it, fe, _ = refiner.solve_from(z, exact=True, **kw)
        count[0], count[1] = count[0] + it, count[1] + fe
        return z

    def final(z, **kw) -> tuple[np.ndarray, bool]:
        z = solve(z, **kw)
        if not refiner.accepts(z):  # SLSQP can stall near the kinks: once more from there
            z = solve(z, **kw)
        return z, refiner.accepts(z)

    reached = miss.worst(z0)
    if options.mode == "weight":
        objective = miss.objective(options.weight)
        found = [final(z, objective=objective) for z in (*warm, z0)]
        found = [z for z, ok in found if ok]
        best = min(found, key=lambda z: objective(z)[0]) if found else None
        return best, *count, min([reached, *map(miss.worst, found)])
    tol = options.tolerance
    if reached <= tol:  # the nominal optimum holds it already
        return z0, 0, 0, reached
    held = miss.constraint(tol)
    found = []

    def keep(z, ok) -> None:
        nonlocal reached
        worst = miss.worst(z)
        reached = min(reached, worst)
        if ok and worst <= tol + 1e-15:
            found.append((refiner.energy(z), z))

    for z in warm:
        keep(*final(z, extra=(held,)))
    if not found:
        fall = [(1.0 - k / (CONTINUATION + 1)) ** 2 for k in range(1, CONTINUATION + 1)]
        for path in ([], [tol + (reached - tol) * f for f in fall]):
            z = z0
            for step in path:
                z = solve(z, extra=(miss.constraint(step),))
            keep(*final(z, extra=(held,)))
    best = min(found, key=lambda f: f[0])[1] if found else None
    return best, *count, reached


def record(
    traj: Trajectory, maneuver: Maneuver, options: RobustOptions, nominal_energy: float
) -> Robust:
    """The record of the emitted robust plan ``traj``."""
    box = box_of(options, maneuver)
    sens = sensitivity(traj)
    first = abs(sens.inertia_ratio) * box[0] + abs(sens.upper_leg_length) * box[1]
    corners = corner_misses(traj, maneuver.goal.theta, box)
    return Robust(options, box, first, corners, nominal_energy, traj.energy())
