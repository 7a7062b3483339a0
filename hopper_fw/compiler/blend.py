"""Blending neighbouring maneuvers of a library: the body-angle error it costs, and the
integer blend of the generated C, mirrored bit for bit.

Every maneuver of a library is u = w(tau) p(tau) with the same w, so a convex blend of
the p coefficients of a grid cell's corners keeps both ends exactly zero, and psi(T) and
l(T) (linear in the controls) are the blend of the corners' goals: where the grid varies
goal.psi or goal.l, exactly the goal asked for.  theta(T) is not linear in the controls:
:func:`blend_error` measures it in every grid cell at the centre and at the midpoints of
the edges (multilinear weights 0, 1/2, 1 per axis, corners excluded).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from hopper_fw.model import STATE_NAMES

Q = 16
"""Blend weights are fractions of 2^16."""
SAMPLES = 64
"""Gauss-Legendre nodes of the theta(T) quadrature (the controls are polynomials)."""


def theta_final(
    robot,
    duration: float,
    start_l: np.ndarray,
    start_theta: np.ndarray,
    psi_poly: np.ndarray,
    l_poly: np.ndarray,
) -> np.ndarray:
    """theta(T) of S maneuvers: poly_tau arrays (S, D) of u1 and u2 (SI); (S,) rad.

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
    l_nodes = start_l[:, None] + duration * integ
    return start_theta - duration * (robot.k(l_nodes) * u1 * (0.5 * w)).sum(axis=1)


def blend_error(lib) -> dict:
    """max |theta(T) - blended goal theta| (rad) of the blend over the library's cells, and
    where; None entries when the library cannot blend (duration varied, or gaps)."""
    spec = lib.grid
    none = {"max_theta_error": None, "cells": 0, "samples": 0, "worst_at": None}
    if any(a.key == "duration" for a in spec.axes):
        return none
    shape = spec.shape
    planned = lib.planned
    width = max(len(e.psi_poly) for e in planned), max(len(e.l_poly) for e in planned)
    arrays = np.zeros((lib.count, width[0] + width[1] + 6))  # psi, l polys, start, goal
    for e in planned:  # a lower degree is the same polynomial with zeros above
        arrays[e.index, : len(e.psi_poly)] = e.psi_poly
        arrays[e.index, width[0] : width[0] + len(e.l_poly)] = e.l_poly
        arrays[e.index, -6:] = [*e.maneuver.start.as_array(), *e.maneuver.goal.as_array()]
    corners = list(itertools.product((0, 1), repeat=len(shape)))
    offsets = [
        o for o in itertools.product((0.0, 0.5, 1.0), repeat=len(shape)) if any(v == 0.5 for v in o)
    ]
    blended, where = [], []
    for cell in itertools.product(*[range(n - 1) for n in shape]):
        index = [spec.index(tuple(p + c for p, c in zip(cell, k, strict=True))) for k in corners]
        if any(lib.entries[i] is None for i in index):
            continue  # a cell with a gap at a corner does not blend
        for off in offsets:
            weights = [
                math.prod(o if c else 1.0 - o for o, c in zip(off, k, strict=True)) for k in corners
            ]
            blended.append(sum(w * arrays[i] for w, i in zip(weights, index, strict=True)))
            where.append((cell, off))
    if not where:
        return none
    b = np.array(blended)
    psi, lp, starts, goals = b[:, : width[0]], b[:, width[0] : -6], b[:, -6:-3], b[:, -3:]
    theta = theta_final(lib.robot, lib.base.duration, starts[:, 1], starts[:, 2], psi, lp)
    err = np.abs(theta - goals[:, STATE_NAMES.index("theta")])
    k = int(np.argmax(err))
    cell, off = where[k]
    return {
        "max_theta_error": float(err[k]),
        "cells": len({c for c, _ in where}),
        "samples": len(err),
        "worst_at": {"cell": list(cell), "offset": list(off)},
    }


def cell_of(g, x: int) -> tuple[int, int]:
    """(step, fraction Q16) of value ``x`` (micro-units) on grid axis ``g`` (a
    :class:`~hopper_fw.library.GridConstant`), as the C does: clamped to the axis; the last
    cell takes its upper end."""
    lo, hi, n = g.start_u, g.stop_u, g.steps
    x = min(max(x, lo), hi)
    num = (x - lo) * (n - 1)
    span = hi - lo
    step, rem = num // span, num % span
    frac = (rem << Q) // span
    if step >= n - 1:
        step, frac = n - 2, 1 << Q
    return step, frac


def blend_coefficients(grid, planned, coefficients: dict, goal_u) -> tuple[bool, dict]:
    """The C blend: (ok, axis -> (K,) int64 coefficients) for ``goal_u`` (micro-units per
    grid axis, ``grid`` its GridConstants).  ``coefficients[axis]`` is (COUNT, K) int64
    (gaps zero), ``planned`` (COUNT,) bool; not ok (and zeros) when a corner of weight > 0
    is a gap."""
    base, fracs = 0, []
    for g, x in zip(grid, goal_u, strict=True):
        step, frac = cell_of(g, x)
        base += step * g.stride
        fracs.append(frac)
    acc = {a: np.zeros(c.shape[1], dtype=np.int64) for a, c in coefficients.items()}
    for c in range(1 << len(grid)):
        index, w = base, 1 << Q
        for a, g in enumerate(grid):
            if (c >> a) & 1:
                index += g.stride
                w = (w * fracs[a] + (1 << (Q - 1))) >> Q
            else:
                w = (w * ((1 << Q) - fracs[a]) + (1 << (Q - 1))) >> Q
        if w == 0:
            continue
        if not planned[index]:
            return False, {a: np.zeros_like(v) for a, v in acc.items()}
        for a in acc:
            acc[a] += w * coefficients[a][index]
    from hopper_fw.compiler.form import rshift_round

    return True, {a: rshift_round(v, Q) for a, v in acc.items()}
