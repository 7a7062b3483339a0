"""Small exact tools for ascending-coefficient polynomials in tau on [0, 1]."""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import polynomial as npoly

_MIN_EXPONENT = -1074
"""2^-1074 is the smallest positive float64 (subnormal): no grid may be finer."""
MAX_ZERO_END_MAGNITUDE = 2.0**1000
"""Largest sum of |coefficients| that :func:`exact_zero_ends` takes (float64 headroom for the
end sums of any order, which can be up to 9 times larger)."""


def exact_zero_ends(coef: np.ndarray, smooth_ends: bool = False) -> np.ndarray:
    """Ascending tau-coefficients whose value (and, smooth, slope) is exactly 0 at both ends.

    c0 (and, smooth, c1) is set to zero, the higher coefficients are rounded to a
    dyadic grid of step h = 2^-e, and the lowest remaining ones (c1, or c2 and c3) are
    solved for so that sum c_k (and sum k c_k) is zero in exact arithmetic.

    Why every end sum is then exactly zero in float64, in any order of evaluation
    (Horner at tau = 1 included): every coefficient is an integer multiple of h, so
    every partial sum and every product k c_k is one too, and a multiple m h is a
    float64 exactly when |m| < 2^53.  Let S = sum |c_k| over the kept coefficients
    (k >= 2, or k >= 4 smooth), after rounding, and K = sum k |c_k| over them.

    * Plain ends: c1 = -sum_{k>=2} c_k, so |c1| <= S and every partial sum of
      sum c_k is at most |c1| + S <= 2 S.  The grid is chosen with S < 2^51 h
      (before rounding; rounding adds at most 6 h), so 2 S < 2^53 h.
    * Smooth ends: with a = sum c_k and b = sum k c_k over k >= 4, c3 = 2a - b and
      c2 = b - 3a (so both sums vanish); |a| <= S <= K / 4 and |b| <= K.  Every
      partial sum of sum c_k is at most |c2| + |c3| + S <= 2K + 6S <= 3.5 K, and
      of sum k c_k at most 2|c2| + 3|c3| + K <= 6K + 12 S <= 9 K; 2a, 3a, 2a - b,
      b - 3a and each k c_k are bounded by the same.  The grid is chosen with
      K < 2^49 h, so 9 K < 2^53 h (rounding adds at most 66 h).

    The bound is taken over exactly the coefficients that are kept, and covers the
    ones solved for afterwards.  h never goes below 2^-1074, where every multiple
    below 2^53 h is still a float64.  Raises ValueError for non-finite input or
    S >= 2^1000, where the end sums could overflow.
    """
    c = np.array(coef, dtype=float)
    low = 4 if smooth_ends else 2
    if len(c) < low + 1:
        raise ValueError(f"exact_zero_ends: needs at least {low + 1} coefficients, got {len(c)}")
    if not np.all(np.isfinite(c)):
        raise ValueError("exact_zero_ends: coefficients must be finite")
    c[:low] = 0.0  # solved for below; their input values play no part
    kept = np.abs(c[low:])
    weights = np.arange(low, len(c), dtype=float) if smooth_ends else 1.0
    with np.errstate(over="ignore"):
        total = float(np.sum(kept))
    if total >= MAX_ZERO_END_MAGNITUDE:
        raise ValueError("exact_zero_ends: coefficients too large for exact end sums")
    bound = float(np.sum(kept * weights))  # S (plain) or K (smooth), < 2^1004: finite
    if bound == 0.0:
        return np.zeros_like(c)
    bits = 49 if smooth_ends else 51
    e = min(bits - math.frexp(bound)[1], -_MIN_EXPONENT)  # bound < 2^(bits - e)
    c = np.ldexp(np.round(np.ldexp(c, e)), -e)
    if smooth_ends:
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
