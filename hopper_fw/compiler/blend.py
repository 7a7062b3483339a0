"""Blending neighbouring maneuvers of a library: the body-angle error it costs, and the
integer blend of the generated C, mirrored bit for bit.

Every maneuver of a library is u = w(tau) p(tau) with the same w, so a convex blend of
the p coefficients of a grid cell's corners keeps both ends exactly zero, and psi(T) and
l(T) (linear in the controls) are the blend of the corners' goals: where the grid varies
goal.psi or goal.l, exactly the goal asked for.

**The integer blend.**  The goal's fraction of its cell is rounded to the nearest 2^-16
per axis; the corners' weights are integers summing to exactly 2^16 (:func:`weights`:
split one axis at a time, each upper share rounded to the nearest, the lower share the
rest), and the weighted sum of the coefficients is rounded to the nearest.  So a blend's
setpoint is within 1/2 LSB (rounding) plus the evaluator's own error of the weighted
corners' exact polynomials, and within 1 LSB + :func:`slack_lsb` of the weighted corners'
setpoints (which are within 1/2 LSB of the same): no bias, whatever the goal.

**The theta bound.**  theta(T) is not linear in the controls.  Its error in a cell is zero
at the corners, and to second order in the cell's size it is a sum of one parabola per
axis, -x_a (1 - x_a) H_a / 2 (x_a the position along axis a, 0 to 1): the multilinear
blend reproduces everything else.  Such a sum is largest in magnitude where every axis
sits at 0, 1/2 or 1, which is where :func:`blend_error` measures it (every cell's centre
and the centres of its edges and faces); the rest, third order in the cell's size, is
covered by the factor :data:`SAFETY`, and tests check the bound at random points.

**A duration axis.**  It is not blended: maneuvers of different durations have different
tick counts N.  The goal's duration picks the nearest grid step (halves up, clamped; as
``index_of``) with fraction 0, so every corner across the duration axis gets weight
exactly 0 and is never read, and the other axes blend within that duration's slice as
above; the blend plays that duration's N (its ticks, s and w).  Its theta bound is
measured per slice: the cells over the other axes, once per duration value
(:func:`cell_shape`: ``cell_errors`` has, along the duration axis, one entry per value,
not per step between values), each with its own duration.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from hopper_fw.library import nearest_index
from hopper_fw.model import STATE_NAMES

Q = 16
"""Blend weights are fractions of 2^16."""
SAMPLES = 64
"""Gauss-Legendre nodes of the theta(T) quadrature (the controls are polynomials)."""
SAFETY = 1.5
"""The stated theta bound: this times the largest error measured at the sampled points."""
LEVELS = {1: 5, 2: 5, 3: 5}
"""Sampled positions per axis in a cell (0 to 1, both ends) by the number of grid axes;
3 (0, 1/2, 1) for more axes."""
BATCH = 20_000
"""Blended maneuvers evaluated at once."""
DURATION = "duration"
"""The grid axis' key the blend does not interpolate."""


def blended_axes(grid) -> list[int]:
    """The positions of the grid axes the blend interpolates (every axis but the duration);
    ``grid`` the axes (anything with ``key``: a LibrarySpec's axes or GridConstants)."""
    return [i for i, g in enumerate(grid) if g.key != DURATION]


def has_duration(grid) -> bool:
    """Whether a grid axis is the duration (the blend then plays its nearest value)."""
    return any(g.key == DURATION for g in grid)


def cell_shape(grid) -> tuple[int, ...]:
    """The shape of the blend's cells, row-major as ``cell_errors`` lists them: per grid
    axis ``steps - 1`` cells, and along the duration axis one entry per value (``steps``):
    the blend stays in one duration's slice."""
    return tuple(g.steps if g.key == DURATION else g.steps - 1 for g in grid)


def theta_final(
    robot,
    duration,
    start_l: np.ndarray,
    start_theta: np.ndarray,
    psi_poly: np.ndarray,
    l_poly: np.ndarray,
) -> np.ndarray:
    """theta(T) of S maneuvers: poly_tau arrays (S, D) of u1 and u2 (SI), ``duration`` (s)
    one for all or (S,); (S,) rad.

    theta(T) = theta(0) - T * int_0^1 k(l(tau)) u1(tau) dtau, l(tau) = l(0) + T int u2.
    Elementwise Horner sums and numpy's own reductions, no BLAS product: the same bits on
    every machine (a matrix product's rounding varies with the BLAS and its threads)."""
    x, w = np.polynomial.legendre.leggauss(SAMPLES)
    tau = 0.5 * (x + 1.0)
    u1 = np.zeros((len(psi_poly), SAMPLES))
    for c in psi_poly.T[::-1]:
        u1 = u1 * tau + c[:, None]
    integ = np.zeros((len(l_poly), SAMPLES))  # int_0^tau u2, Horner over c_k tau^(k+1) / (k+1)
    for k in range(l_poly.shape[1] - 1, -1, -1):
        integ = (integ + (l_poly[:, k] / (k + 1))[:, None]) * tau
    t = np.asarray(duration, dtype=float)
    l_nodes = start_l[:, None] + t[..., None] * integ
    return start_theta - t * (robot.k(l_nodes) * u1 * (0.5 * w)).sum(axis=1)


def _arrays(lib) -> tuple[np.ndarray, int]:
    """Per grid point its psi and l polynomials, start and goal in one row, (COUNT, W), and
    the psi polynomial's width (a lower degree is the same polynomial with zeros above)."""
    planned = lib.planned
    width = max(len(e.psi_poly) for e in planned), max(len(e.l_poly) for e in planned)
    arrays = np.zeros((lib.count, width[0] + width[1] + 6))
    for e in planned:
        arrays[e.index, : len(e.psi_poly)] = e.psi_poly
        arrays[e.index, width[0] : width[0] + len(e.l_poly)] = e.l_poly
        arrays[e.index, -6:] = [*e.maneuver.start.as_array(), *e.maneuver.goal.as_array()]
    return arrays, width[0]


def theta_errors(lib, cells: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """|theta(T) - blended goal theta| (rad) of the blend (exact multilinear weights, the
    plan's polynomials) at P points of the grid: ``cells`` (P, d) int, the lower corner's
    step per axis (along a duration axis the duration step), ``offsets`` (P, d) the
    position in the cell (0 to 1; 0 along a duration axis).  theta(T) with each point's
    duration.  Every corner of each cell (within its duration's slice) must be planned."""
    spec = lib.grid
    arrays, wpsi = _arrays(lib)
    cells, offsets = np.asarray(cells), np.asarray(offsets, dtype=float)
    d, blend = len(spec.shape), blended_axes(spec.axes)
    durations = np.zeros(lib.count)
    for e in lib.planned:
        durations[e.index] = e.maneuver.duration
    duration = durations[np.ravel_multi_index(tuple(cells.T), spec.shape)]
    blended = np.zeros((len(cells), arrays.shape[1]))
    for bits in itertools.product((0, 1), repeat=len(blend)):
        k = _embed(bits, blend, d)
        index = np.ravel_multi_index(tuple((cells + np.array(k)).T), spec.shape)
        weight = np.prod(np.where(np.array(k, dtype=bool), offsets, 1.0 - offsets), axis=1)
        blended += weight[:, None] * arrays[index]
    psi, lp, starts, goals = (
        blended[:, :wpsi],
        blended[:, wpsi:-6],
        blended[:, -6:-3],
        blended[:, -3:],
    )
    theta = theta_final(lib.robot, duration, starts[:, 1], starts[:, 2], psi, lp)
    return np.abs(theta - goals[:, STATE_NAMES.index("theta")])


def method(axes: int) -> str:
    """How the theta bound of a library of ``axes`` blended grid axes (the duration is not
    blended) is found, in words."""
    if axes == 0:
        return (
            f"at the grid points themselves (only the duration varies, nothing is blended),"
            f" stated as {SAFETY} x the largest"
        )
    n = LEVELS.get(axes, 3)
    return (
        f"sampled at {n} positions per axis in every cell (the corners are exact; the"
        " second-order error peaks at centres of the cell, its faces or edges, all sampled),"
        f" stated as {SAFETY} x the largest"
    )


def blend_error(lib) -> dict:
    """The blend's theta(T) error over the library's cells: the largest measured (rad) and
    where, the stated ``theta_bound`` (:data:`SAFETY` times it), the method, and per cell
    (row-major over :func:`cell_shape`: along a duration axis one per value) its largest
    measured error, None for a cell with a gap at a corner; None entries when no cell has
    all its corners planned."""
    none = {
        "max_theta_error": None,
        "theta_bound": None,
        "cells": 0,
        "samples": 0,
        "worst_at": None,
        "cell_errors": None,
    }
    d, blend = len(lib.grid.shape), blended_axes(lib.grid.axes)
    levels = np.linspace(0.0, 1.0, LEVELS.get(len(blend), 3)).tolist()
    offsets = [
        _embed(o, blend, d)
        for o in itertools.product(levels, repeat=len(blend))
        if not blend or any(0 < v < 1 for v in o)
    ]  # without a blended axis, the grid points themselves
    corner_steps = [_embed(k, blend, d) for k in itertools.product((0, 1), repeat=len(blend))]
    all_cells = list(itertools.product(*[range(n) for n in cell_shape(lib.grid.axes)]))
    full = [
        all(
            lib.entries[lib.grid.index(tuple(p + c for p, c in zip(cell, k, strict=True)))]
            is not None
            for k in corner_steps
        )
        for cell in all_cells
    ]
    cells = [c for c, ok in zip(all_cells, full, strict=True) if ok]
    if not cells:
        return {**none, "cell_errors": [None] * len(all_cells)}
    per = max(1, BATCH // len(offsets))
    err = np.concatenate(
        [
            theta_errors(
                lib,
                np.repeat(cells[i : i + per], len(offsets), axis=0),
                np.tile(offsets, (len(cells[i : i + per]), 1)),
            ).reshape(-1, len(offsets))
            for i in range(0, len(cells), per)
        ]
    )
    per_cell = iter(err.max(axis=1).tolist())
    k = int(np.argmax(err))
    worst = float(err.flat[k])
    return {
        "max_theta_error": worst,
        "theta_bound": SAFETY * worst,
        "safety": SAFETY,
        "method": method(len(blend)),
        "cells": len(cells),
        "samples": int(err.size),
        "worst_at": {
            "cell": list(cells[k // len(offsets)]),
            "offset": list(offsets[k % len(offsets)]),
        },
        "cell_errors": [next(per_cell) if ok else None for ok in full],
    }


def _embed(values, blend: list[int], d: int) -> tuple:
    """``values`` of the blended axes ``blend`` as a d-vector, 0 along the others."""
    out = [0] * d
    for a, v in zip(blend, values, strict=True):
        out[a] = v
    return tuple(out)


def slack_lsb(axis) -> float:
    """What a blended setpoint may be off the weighted corners' setpoints past 1 LSB (LSB),
    for an axis' form (``frac_bits``, ``coefficients`` (M, K)): the Horner roundings of
    the blend's and the corners' evaluations, (K - 1) / 2 each, the rounding of the
    blended coefficients, K / 2, times w <= 1/4, and the two final products' roundings,
    all in units of 2^-frac_bits LSB."""
    k = axis.coefficients.shape[1]
    return ((3 * k - 2) / 8 + 2) / 2**axis.frac_bits


def cell_of(g, x: int) -> tuple[int, int]:
    """(step, fraction Q16) of value ``x`` (micro-units) on grid axis ``g`` (a
    :class:`~hopper_fw.library.GridConstant`), as the C does: clamped to the axis, the
    fraction rounded to the nearest (halves up); the last cell takes its upper end."""
    lo, hi, n = g.start_u, g.stop_u, g.steps
    x = min(max(x, lo), hi)
    num = (x - lo) * (n - 1)
    span = hi - lo
    step, rem = num // span, num % span
    frac = ((rem << Q) + span // 2) // span
    if step >= n - 1:
        step, frac = n - 2, 1 << Q
    return step, frac


def duration_step(g, x: int) -> int:
    """The step of value ``x`` (micro-units) on the duration axis ``g`` the blend plays, as
    the C does: the nearest (halves up), clamped to the axis."""
    return nearest_index([replace(g, stride=1)], [x])


def blend_step(grid, goal_u) -> int:
    """The duration step (the index of its N, s and w) a blend of ``goal_u`` plays: 0
    without a duration axis."""
    for g, x in zip(grid, goal_u, strict=True):
        if g.key == DURATION:
            return duration_step(g, x)
    return 0


def weights(fracs) -> list[int]:
    """The 2^d corners' weights (Q16) for the fractions ``fracs`` (Q16, one per axis; bit a
    of a corner's number is the upper end of axis a), as the C computes them: 2^16 split
    one axis at a time, the upper share (weight * frac) rounded to the nearest (halves up)
    and the lower share the rest, so they sum to exactly 2^16, each within d/2 of its exact
    multilinear weight (Q16), and a corner on a side of weight 0 gets exactly 0."""
    w = [1 << Q]
    for f in fracs:
        upper = [(v * f + (1 << (Q - 1))) >> Q for v in w]
        w = [v - u for v, u in zip(w, upper, strict=True)] + upper
    return w


def corners(grid, goal_u) -> list[tuple[int, int]]:
    """(index, weight Q16) of the 2^d corners of the goal's cell (micro-units per grid
    axis, ``grid`` its GridConstants), as the C blends them; the weights sum to 2^16.
    Along a duration axis the nearest step, fraction 0: a corner across it has weight 0
    (and its index may be past the grid: it is never read)."""
    base, fracs = 0, []
    for g, x in zip(grid, goal_u, strict=True):
        step, frac = (duration_step(g, x), 0) if g.key == DURATION else cell_of(g, x)
        base += step * g.stride
        fracs.append(frac)
    index = [
        base + sum(g.stride for a, g in enumerate(grid) if (c >> a) & 1)
        for c in range(1 << len(grid))
    ]
    return list(zip(index, weights(fracs), strict=True))


def blend_coefficients(grid, planned, coefficients: dict, goal_u) -> tuple[bool, dict]:
    """The C blend: (ok, axis -> (K,) int64 coefficients) for ``goal_u`` (micro-units per
    grid axis, ``grid`` its GridConstants): the corners' coefficients weighted (Q16) and
    rounded to the nearest (halves away from zero).  ``coefficients[axis]`` is (COUNT, K)
    int64 (gaps zero), ``planned`` (COUNT,) bool; not ok (and zeros) when a corner of
    weight > 0 is a gap."""
    from hopper_fw.compiler.form import rshift_round

    acc = {a: np.zeros(c.shape[1], dtype=np.int64) for a, c in coefficients.items()}
    for index, w in corners(grid, goal_u):
        if w == 0:
            continue
        if not planned[index]:
            return False, {a: np.zeros_like(v) for a, v in acc.items()}
        for a in acc:
            acc[a] += w * coefficients[a][index]
    return True, {a: rshift_round(v, Q) for a, v in acc.items()}
