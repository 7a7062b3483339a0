"""Small exact tools for ascending-coefficient polynomials in tau on [0, 1]."""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import polynomial as npoly

_GRID_BITS = 52


def exact_zero_ends(coef: np.ndarray, smooth_ends: bool = False) -> np.ndarray:
    """Ascending tau-coefficients whose value (and, smooth, slope) is exactly 0 at both ends.

    The coefficients are put on the finest dyadic grid 2^-e on which every
    sum formed here stays below 2^52 grid steps, then c0 (and c1) are set to zero and the
    lowest remaining ones are solved for so that sum c_k (and sum k c_k) is
    exactly zero.  On a common dyadic grid every partial sum is exact, so
    u(0) = u(1) = 0 holds in float64 in any order of evaluation, as it does
    in any exact arithmetic.
    """
    c = np.array(coef, dtype=float)
    k = np.arange(len(c), dtype=float)
    bound = float(np.sum(np.abs(c) * (k if smooth_ends else 1.0)))  # bounds every sum below
    if bound == 0.0:
        return np.zeros_like(c)
    e = _GRID_BITS - math.frexp(bound)[1]
    c = np.ldexp(np.round(np.ldexp(c, e)), -e)
    c[0] = 0.0
    if smooth_ends:
        c[1] = 0.0
        rest = c[4:]
        a = math.fsum(rest)
        b = math.fsum(k * v for k, v in enumerate(rest, start=4))
        c[3] = 2.0 * a - b
        c[2] = b - 3.0 * a
    else:
        c[1] = -math.fsum(c[2:])
    return c


def grid_step(coef: np.ndarray) -> float:
    """The dyadic grid step that :func:`exact_zero_ends` put ``coef`` on (0 for all zeros)."""
    nonzero = np.asarray(coef)[np.asarray(coef) != 0.0]
    if len(nonzero) == 0:
        return 0.0
    exps = [math.frexp(float(v))[1] - 53 for v in nonzero]
    step = 2.0 ** min(exps)
    while all(float(v) % (2.0 * step) == 0.0 for v in nonzero):
        step *= 2.0
    return step


def zero_end_moves(length: int, smooth_ends: bool) -> list[dict[int, int]]:
    """Integer moves of grid steps that keep the ends exactly zero: {index: steps}."""
    if smooth_ends:
        # raising c_k by one step changes sum c by 1 and sum k c by k
        return [{k: 1, 3: 2 - k, 2: k - 3} for k in range(4, length)]
    return [{k: 1, 1: -1} for k in range(2, length)]


def horner(coef: np.ndarray, tau):
    """Evaluates ascending coefficients at tau (any shape) by Horner's rule."""
    tau = np.asarray(tau, dtype=float)
    out = np.zeros_like(tau)
    for c in coef[::-1]:
        out = out * tau + c
    return out



def _real_roots_01(poly: np.ndarray) -> np.ndarray:
    p = np.trim_zeros(poly, "b")
    if len(p) <= 1:
        return np.zeros(0)
    r = npoly.polyroots(p)
    r = r[np.abs(r.imag) < 1e-9].real
    return r[(r >= 0.0) & (r <= 1.0)]


def abs_max(poly: np.ndarray) -> tuple[float, float]:
    """(tau, max |p(tau)|) over [0, 1] of an ascending-coefficient polynomial."""
    cand = np.concatenate([[0.0, 1.0], _real_roots_01(npoly.polyder(poly))])
    vals = np.abs(npoly.polyval(cand, poly))
    i = int(np.argmax(vals))
    return float(cand[i]), float(vals[i])


def poly_min(poly: np.ndarray) -> tuple[float, float]:
    """(tau, min p(tau)) over [0, 1]."""
    cand = np.concatenate([[0.0, 1.0], _real_roots_01(npoly.polyder(poly))])
    vals = npoly.polyval(cand, poly)
    i = int(np.argmin(vals))
    return float(cand[i]), float(vals[i])
