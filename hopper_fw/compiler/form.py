"""The bit-exact mirror of the generated C evaluator: the integer coefficient form of
many maneuvers at once, on numpy arrays.

The arithmetic of the generated C (64-bit integers, rounding half away from zero): every
intermediate value stays below 2^63, so int64/uint64 numpy arithmetic is exact.  The
quantiser checks every maneuver with it before anything is written, the manifest's
reader gives the streamer a library entry's setpoints with it, and verify compares the
C compiler's output with it.  The only mirror: scalars are arrays of shape ().
"""

from __future__ import annotations

import numpy as np

S_SHIFT = 31
"""s = 2 tau - 1 in Q31."""
W_SHIFT = 30
"""w = tau (1 - tau) in Q30."""
W_MUL_SHIFT = 34
"""w = tick (N - tick) * W_MUL >> 34."""
HORNER_LIMIT = 2**60
"""Bound of |accumulator|: mul_q31 is exact below 2^62."""
MIN_FRAC_BITS = 8
"""The coefficient form keeps at least 2^-8 LSB of resolution."""
MAX_FRAC_BITS = 40

_LOW31 = np.uint64(0x7FFFFFFF)


def _abs_sign(x) -> tuple[np.ndarray, np.ndarray]:
    """(|x| as uint64, sign of x as int64 -1, 0, 1) of int64 values."""
    x = np.asarray(x, dtype=np.int64)
    return np.abs(x).view(np.uint64), np.sign(x)


def rshift_round(x, s: int) -> np.ndarray:
    """x / 2^s rounded half away from zero, elementwise (int64)."""
    m, sign = _abs_sign(x)
    m = (m + np.uint64(1 << (s - 1))) >> np.uint64(s)
    return m.view(np.int64) * sign


def mul_q31(a, b) -> np.ndarray:
    """a * b / 2^31 rounded half away from zero, elementwise (|a| < 2^62, |b| <= 2^31): two
    partial products, each below 2^62, as the generated C computes it."""
    ma, sa = _abs_sign(a)
    mb, sb = _abs_sign(b)
    m = (ma >> np.uint64(31)) * mb + (((ma & _LOW31) * mb + np.uint64(1 << 30)) >> np.uint64(31))
    return m.view(np.int64) * (sa * sb)


def s_and_w(ticks: int, s_mul: int, w_mul: int, smooth: bool) -> tuple[np.ndarray, np.ndarray]:
    """s (Q31) and w (Q30) at every tick 0..N, as the C helpers compute them, (N + 1,)."""
    k = np.arange(ticks + 1, dtype=np.int64)
    s = rshift_round((2 * k - ticks) * np.int64(s_mul), S_SHIFT)
    prod = (k * (ticks - k)).astype(np.uint64) * np.uint64(w_mul)
    w = rshift_round(prod.astype(np.int64), W_MUL_SHIFT)
    if smooth:
        w = rshift_round(w * w, W_SHIFT)
    return s, w


def horner_head(coefficients: np.ndarray, s: np.ndarray, upto: int = 0) -> np.ndarray:
    """p's Horner accumulator at every tick just before coefficient ``upto`` is added,
    (M, N + 1) int64 (Q frac_bits): the rest, :func:`horner_rest`, adds c_upto .. c_0.
    ``coefficients`` (M, K) int64, ``s`` (N + 1,) Q31.  Raises OverflowError when an
    accumulator leaves the range the C evaluator is exact in."""
    c = np.asarray(coefficients, dtype=np.int64)
    if c.shape[1] <= upto + 1:
        return np.zeros((len(c), len(s)), dtype=np.int64)
    acc = np.repeat(c[:, -1:], len(s), axis=1)
    for j in range(c.shape[1] - 2, upto, -1):
        _check_range(acc)
        acc = mul_q31(acc, s[None, :]) + c[:, j : j + 1]
    _check_range(acc)
    return mul_q31(acc, s[None, :])


def horner_rest(head: np.ndarray, low: np.ndarray, s: np.ndarray) -> np.ndarray:
    """p(s) in Q frac_bits, (M, N + 1): the Horner sum from ``head`` (see
    :func:`horner_head`) on, with the coefficients ``low`` (M, upto + 1), c_0 .. c_upto."""
    acc = head + low[:, -1:]
    for j in range(low.shape[1] - 2, -1, -1):
        _check_range(acc)
        acc = mul_q31(acc, s[None, :]) + low[:, j : j + 1]
    return acc


def _check_range(acc: np.ndarray) -> None:
    if acc.size and np.max(np.abs(acc)) >= 2 * HORNER_LIMIT:
        raise OverflowError("coefficient form: Horner accumulator out of range")


def finish(p: np.ndarray, w: np.ndarray, frac_bits: int, cap: int | None = None) -> np.ndarray:
    """The setpoints (LSB), (M, N + 1) int64: p(s) (Q frac_bits, :func:`horner_rest`) times
    w (N + 1,) Q30 rounded to LSB; with ``cap`` (an axis' rate limit in LSB, rounded down)
    a value rounded past it is the cap."""
    out = rshift_round(mul_q31(p, w[None, :]), frac_bits - 1)
    return out if cap is None else np.clip(out, -cap, cap)


def eval_form(
    coefficients: np.ndarray,
    frac_bits: int,
    ticks: int,
    s_mul: int,
    w_mul: int,
    smooth: bool,
    cap: int | None = None,
) -> np.ndarray:
    """Setpoints (LSB) of M maneuvers sharing N: ``coefficients`` (M, K) int64, Q frac_bits,
    ascending in s; returns (M, N + 1) int64.  With ``cap`` (an axis' rate limit in LSB,
    rounded down) a value rounded past it is the cap: rounding never crosses the limit.
    Raises OverflowError when a Horner accumulator leaves the range the C evaluator is
    exact in."""
    c = np.asarray(coefficients, dtype=np.int64)
    s, w = s_and_w(ticks, s_mul, w_mul, smooth)
    return finish(horner_rest(horner_head(c, s), c[:, :1], s), w, frac_bits, cap)
