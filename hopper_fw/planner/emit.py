"""Emission: a plan's coefficients as exact-zero-end monomials in tau = t / T.

:func:`trajectory_of` turns the family's coefficients into the monomial polynomials a
plan file holds, with u(0) = u(T) = 0.0 exactly in float64 (:mod:`.poly`), the goal's
accuracy kept by Newton steps and single grid steps, and l(T) of a goal on a bound of
l_range inside it in exact rationals.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from hopper_fw.model import Maneuver
from hopper_fw.planner.config import Parametrization
from hopper_fw.planner.physics import gauss_legendre_01
from hopper_fw.planner.poly import exact_zero_ends, grid_step, zero_end_moves
from hopper_fw.planner.refine import Refiner, newton_step
from hopper_fw.planner.trajectory import Trajectory


def trajectory_of(
    maneuver: Maneuver, par: Parametrization, z: np.ndarray, refiner: Refiner | None = None
) -> Trajectory:
    """Exact-zero-end monomial polynomials for coefficients z, shape (2 * size,).

    With a ``refiner``, the monomials are also corrected by Newton steps on
    the goal, so that the conversion from the basis to monomials (whose
    coefficients grow with the degree) does not cost the goal accuracy.
    """
    basis = par.zero_end
    n = basis.size
    mono = basis.monomial  # (size, degree + 1), extended precision

    def monomial(coef: np.ndarray) -> np.ndarray:
        return (coef.astype(np.longdouble) @ mono).astype(float)

    c1 = exact_zero_ends(monomial(z[:n]), par.smooth_ends)
    c2 = exact_zero_ends(monomial(z[n:]), par.smooth_ends)
    goal = maneuver.goal.as_array()
    for _ in range(4 if refiner is not None else 0):
        traj = Trajectory(maneuver.robot, maneuver.duration, maneuver.start, tuple(c1), tuple(c2))
        error = traj.final_state() - goal
        if np.max(np.abs(error)) <= 1e-12:
            break
        dz = -newton_step(refiner.constraint_jacobian(z), error)
        z = z + dz
        c1 = exact_zero_ends(c1 + monomial(dz[:n]), par.smooth_ends)
        c2 = exact_zero_ends(c2 + monomial(dz[n:]), par.smooth_ends)
    if refiner is not None:
        c1, c2 = _lattice_round(maneuver, par.smooth_ends, c1, c2)
        c2 = _end_within_l_range(maneuver, par.smooth_ends, c2)
    return Trajectory(
        maneuver.robot,
        maneuver.duration,
        maneuver.start,
        tuple(float(c) for c in c1),
        tuple(float(c) for c in c2),
    )


def _lattice_round(
    maneuver: Maneuver, smooth: bool, c1: np.ndarray, c2: np.ndarray, passes: int = 400
):
    """Moves the monomials by whole grid steps (ends stay exactly zero) towards the goal.

    At high degree the grid of :func:`exact_zero_ends` is coarse enough
    (~1e-10) for its rounding to show in q(T); a greedy search over moves of
    single grid steps, predicted with the linearised q(T), takes that back.
    """
    traj = Trajectory(maneuver.robot, maneuver.duration, maneuver.start, tuple(c1), tuple(c2))
    error = traj.final_state() - maneuver.goal.as_array()
    jac1, jac2 = _monomial_jacobian(traj)
    moves = []
    for coef, jac, axis in ((c1, jac1, 0), (c2, jac2, 1)):
        step = grid_step(coef)
        for move in zero_end_moves(len(coef), smooth):
            effect = sum(n * jac[:, k] for k, n in move.items()) * step
            moves.append((axis, move, step, effect))
    if not moves:
        return c1, c2
    effects = np.array([m[3] for m in moves])  # (moves, 3)
    coefs = [c1.copy(), c2.copy()]
    for _ in range(passes):
        norm = float(error @ error)
        plus = ((error + effects) ** 2).sum(1)
        minus = ((error - effects) ** 2).sum(1)
        i_p, i_m = int(np.argmin(plus)), int(np.argmin(minus))
        sign, i = (1, i_p) if plus[i_p] <= minus[i_m] else (-1, i_m)
        if min(plus[i_p], minus[i_m]) >= norm:
            break
        axis, move, step, effect = moves[i]
        for k, n in move.items():
            coefs[axis][k] += sign * n * step
        error = error + sign * effect
    return coefs[0], coefs[1]


def _end_within_l_range(maneuver: Maneuver, smooth: bool, c2: np.ndarray) -> np.ndarray:
    """Moves u2's monomials by whole grid steps until l(T), in exact rationals, lies in
    l_range with room for the rounding of any float evaluation of it: a goal on a bound
    is otherwise met only to rounding, from either side.

    The room is 4 (n + 2) eps (|l0| + T sum |c_k| / (k + 1)), n = len(c2): a bound on
    the error of forming the integral's n + 1 coefficients and summing them (Horner
    at tau = 1), with a factor 2 to spare.  It is far below the goal tolerance.
    """
    if maneuver.limits.l_range is None:
        return c2
    lo, hi = (Fraction(v) for v in maneuver.limits.l_range)
    T, l0 = Fraction(maneuver.duration), Fraction(maneuver.start.l)
    size = abs(l0) + T * sum(abs(Fraction(c)) / (k + 1) for k, c in enumerate(c2))
    room = 4 * (len(c2) + 2) * Fraction(np.finfo(float).eps) * size
    if hi - lo > 4 * room:
        lo, hi = lo + room, hi - room
    effects = [
        (sum(Fraction(n, k + 1) for k, n in move.items()), move)
        for move in zero_end_moves(len(c2), smooth)
    ]
    effect, move = min((e for e in effects if e[0] != 0), key=lambda e: abs(e[0]))
    step = grid_step(c2)
    per_move = T * effect * Fraction(step)  # change of l(T) per application of ``move``
    end = l0 + T * sum(Fraction(c) / (k + 1) for k, c in enumerate(c2))
    if lo <= end <= hi:
        return c2
    need = ((lo if end < lo else hi) - end) / per_move  # moves to reach the bound
    count = math.ceil(need) if need > 0 else math.floor(need)  # ... and just past it
    c2 = c2.copy()
    for k, n in move.items():
        c2[k] += count * n * step
    return c2


def _monomial_jacobian(traj: Trajectory, nodes: int = 64):
    """d q(T) / d c for the monomial coefficients of u1 and u2, shapes (3, len)."""
    c1, c2 = (np.asarray(c) for c in (traj.psi_poly, traj.l_poly))
    T = traj.duration
    tau, w = gauss_legendre_01(nodes)
    (q, u) = traj.at_time(tau * T)
    k = traj.robot.k(q[:, 1])
    dk = traj.robot.dk(q[:, 1])
    j1 = np.zeros((3, len(c1)))
    j2 = np.zeros((3, len(c2)))
    powers1 = tau[:, None] ** np.arange(len(c1))
    powers2 = tau[:, None] ** np.arange(1, len(c2) + 1) / np.arange(1, len(c2) + 1)
    j1[0] = T / np.arange(1, len(c1) + 1)
    j1[2] = -T * (w * k) @ powers1
    j2[1] = T / np.arange(1, len(c2) + 1)
    j2[2] = -T * T * (w * dk * u[:, 0]) @ powers2
    return j1, j2
