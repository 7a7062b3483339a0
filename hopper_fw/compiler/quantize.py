"""Quantisation of a plan's controls into fixed-point tables and an integer evaluator.

Tables: entry k is the setpoint for tick k (zero-order hold over
[k dt, (k + 1) dt)), in LSBs.  Entries 0 and N are exactly 0 (u is exactly
zero there); the others are u(k dt) / lsb rounded half away from zero, then
the entries with the largest rounding remainders are moved by one LSB so
that the playback sum equals the planned displacement within half an LSB * dt.
Every entry stays strictly within 1 LSB of u(k dt).

Coefficient form: u(tau) = w(tau) p(tau) with w = tau (1 - tau) (squared with
smooth ends).  p is expanded in s = 2 tau - 1 (far better conditioned than
tau) with exact rational arithmetic, then scaled to LSBs in Q``frac_bits``.
The evaluator uses 64-bit integers only (products of up to 62 x 31 bits are
split into two exact 64-bit partial products), no division and no floating point;
w is computed from ``tick * (N - tick)``, so the result is exactly 0 at tick
0 and tick N whatever p is.  :func:`eval_ticks` is a bit-exact mirror of the
generated C, used to check the form before any file is written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from math import comb

import numpy as np

from hopper_fw.compiler.config import AUTO_HEADROOM, AxisFormat, tick_count
from hopper_fw.errors import CompileError, InputError

S_SHIFT = 31  # s = 2 tau - 1 in Q31
W_SHIFT = 30  # tau (1 - tau) in Q30
W_MUL_SHIFT = 34  # w = tick (N - tick) * W_MUL >> 34
HORNER_LIMIT = 2**60  # |accumulator| bound: mul_q31 is exact below 2^62
MIN_FRAC_BITS = 8  # the coefficient form keeps at least 2^-8 LSB of resolution
MAX_FRAC_BITS = 40


def round_half_away(x):
    """Rounds half away from zero (the C rule of round(), stated in the generated comments)."""
    if isinstance(x, Fraction):
        n = (abs(x.numerator) * 2 + x.denominator) // (2 * x.denominator)
        return n if x >= 0 else -n
    a = np.asarray(x, dtype=float)
    return (np.sign(a) * np.floor(np.abs(a) + 0.5)).astype(np.int64)


def rshift_round(x: int, s: int) -> int:
    """x / 2^s rounded half away from zero, as the generated C helper does."""
    m = abs(x)
    m = (m + (1 << (s - 1))) >> s
    return -m if x < 0 else m


def mul_q31(a: int, b: int) -> int:
    """a * b / 2^31 rounded half away from zero, computed as the generated C does
    (exact for |a| < 2^62, |b| <= 2^31, with 64-bit unsigned partial products)."""
    ma, mb = abs(a), abs(b)
    m = (ma >> 31) * mb + (((ma & 0x7FFFFFFF) * mb + (1 << 30)) >> 31)
    return -m if (a < 0) != (b < 0) else m


def ticks_of(duration: float, rate_hz: int) -> int:
    """N = T * rate_hz, which must be a whole number (>= 2); see :func:`tick_count`."""
    try:
        return tick_count(duration, rate_hz)
    except InputError as exc:
        raise CompileError(f"firmware.rate_hz: {exc.detail}") from None


def p_coefficients(poly_tau, smooth: bool) -> list[Fraction]:
    """Exact ascending coefficients in s = 2 tau - 1 of p, with u = w(tau) p(tau)."""
    c = [Fraction(v) for v in poly_tau]
    for _ in range(2 if smooth else 1):
        if c[0] != 0:
            raise CompileError("control is not zero at tau = 0; the plan is damaged")
        a = c[1:]  # divide by tau
        q, run = [], Fraction(0)
        for v in a[:-1]:  # divide by (1 - tau): q_k = a_0 + ... + a_k
            run += v
            q.append(run)
        if run + a[-1] != 0:
            raise CompileError("control is not zero at tau = 1; the plan is damaged")
        c = q
    # p(tau) = sum q_k ((s + 1) / 2)^k
    d = [Fraction(0)] * len(c)
    for k, qk in enumerate(c):
        scale = qk / (2**k)
        for j in range(k + 1):
            d[j] += scale * comb(k, j)
    return d


@dataclass(frozen=True)
class CoefficientForm:
    """The integer evaluator's constants for one axis."""

    frac_bits: int
    coefficients: tuple[int, ...]  # Q frac_bits, LSB, ascending powers of s
    smooth: bool
    ticks: int
    s_mul: int  # round(2^62 / N)
    w_mul: int  # round(2^(30 + 34) / N^2)


def horner_bound(poly_tau, smooth: bool) -> float:
    """max_j sum_{i >= j} |d_i| of p in SI units: bounds every Horner partial sum."""
    d = p_coefficients(poly_tau, smooth)
    return float(max(sum(abs(v) for v in d[j:]) for j in range(len(d)))) if d else 0.0


def coefficient_form(poly_tau, lsb: float, smooth: bool, ticks: int, axis: str) -> CoefficientForm:
    d = [v / Fraction(lsb) for v in p_coefficients(poly_tau, smooth)]
    tail = [sum(abs(v) for v in d[j:]) for j in range(len(d))]
    bound = float(max(tail)) if d else 0.0
    frac = (
        MAX_FRAC_BITS
        if bound == 0.0
        else min(MAX_FRAC_BITS, int(math.floor(math.log2(HORNER_LIMIT / 2 / bound))))
    )
    if frac < MIN_FRAC_BITS:
        raise CompileError(
            f"firmware.axes.{axis}: the coefficient form needs more than 64 bits "
            f"(p reaches {bound:.3g} LSB); use a coarser lsb"
        )
    coefs = tuple(round_half_away(v * 2**frac) for v in d)
    return CoefficientForm(
        frac_bits=frac,
        coefficients=coefs,
        smooth=smooth,
        ticks=ticks,
        s_mul=round_half_away(Fraction(2**62, ticks)),
        w_mul=round_half_away(Fraction(2 ** (W_SHIFT + W_MUL_SHIFT), ticks * ticks)),
    )


def eval_tick(form: CoefficientForm, tick: int) -> int:
    """Bit-exact mirror of the generated ``<prefix>_<axis>_vel_at(tick)``."""
    n = form.ticks
    s = rshift_round((2 * tick - n) * form.s_mul, S_SHIFT)
    w = rshift_round(tick * (n - tick) * form.w_mul, W_MUL_SHIFT)
    if form.smooth:
        w = rshift_round(w * w, W_SHIFT)
    acc = form.coefficients[-1]
    for c in reversed(form.coefficients[:-1]):
        if abs(acc) >= 2 * HORNER_LIMIT:
            raise CompileError("coefficient form: Horner accumulator out of range")
        acc = mul_q31(acc, s) + c
    # acc (Q frac) * w (Q30) / 2^31 is Q(frac - 1)
    return rshift_round(mul_q31(acc, w), form.frac_bits - 1)


def eval_ticks(form: CoefficientForm) -> np.ndarray:
    """The evaluator at every tick 0..N, shape (N + 1,)."""
    return np.array([eval_tick(form, k) for k in range(form.ticks + 1)], dtype=np.int64)


@dataclass(frozen=True)
class AxisTable:
    """One quantised axis: table (N + 1,), its LSB, its coefficient form and their errors."""

    name: str
    fmt: AxisFormat
    lsb: float
    table: np.ndarray  # int64 values, shape (N + 1,)
    exact: np.ndarray  # u(k dt) / lsb, float, shape (N + 1,)
    target_sum: int
    displacement: float  # integral of u dt (SI)
    form: CoefficientForm
    form_values: np.ndarray  # evaluator at every tick, shape (N + 1,)
    moved: int = 0  # entries moved by one LSB to match the sum

    @property
    def max_error_lsb(self) -> float:
        return float(np.max(np.abs(self.table - self.exact)))

    @property
    def form_diff_lsb(self) -> int:
        return int(np.max(np.abs(self.form_values - self.table)))


def auto_lsb(peak: float, bound: float, fmt: AxisFormat) -> float:
    """The finest LSB (3 significant digits, rounded up) at which the peak fits the type with
    10 % headroom and p's Horner sums (``bound``, SI) fit the 64-bit coefficient form."""
    if peak == 0.0:
        return 1e-6
    raw = max(
        peak * AUTO_HEADROOM / fmt.range[1], bound * 2.0 ** (MIN_FRAC_BITS + 2) / HORNER_LIMIT
    )
    exp = math.floor(math.log10(raw)) - 2
    return math.ceil(raw / 10.0**exp) * 10.0**exp  # 3 significant digits, rounded up


def _samples(poly_tau, smooth: bool, ticks: int, lsb: float) -> np.ndarray:
    """u(k / N) / lsb for k = 0..N, from the well-conditioned s-form of p."""
    d = np.array([float(v) for v in p_coefficients(poly_tau, smooth)])
    k = np.arange(ticks + 1, dtype=float)
    tau = k / ticks
    s = 2.0 * tau - 1.0
    p = np.zeros_like(s)
    for c in d[::-1]:
        p = p * s + c
    w = tau * (1.0 - tau)
    if smooth:
        w = w * w
    out = w * p / lsb
    out[0] = out[-1] = 0.0
    return out


def quantize_axis(
    name: str,
    poly_tau,
    smooth: bool,
    duration: float,
    ticks: int,
    fmt: AxisFormat,
    peak: float,
    rate_limit: float | None,
) -> AxisTable:
    """Table and coefficient form for one axis; raises :class:`CompileError` on overflow."""
    lsb = fmt.lsb if fmt.lsb is not None else auto_lsb(peak, horner_bound(poly_tau, smooth), fmt)
    x = _samples(poly_tau, smooth, ticks, lsb)
    lo, hi = fmt.range
    table = round_half_away(x)
    # never round across a rate limit: round toward zero instead (still within 1 LSB)
    if rate_limit is not None:
        cap = math.floor(rate_limit / lsb * (1 + 1e-12))
        over = np.abs(table) > cap
        table[over] = np.trunc(x[over]).astype(np.int64)
    integral = Fraction(duration) * sum(Fraction(c) / (i + 1) for i, c in enumerate(poly_tau))
    dt = Fraction(duration) / ticks
    target = round_half_away(integral / (Fraction(lsb) * dt))
    before = table.copy()
    table = _match_sum(table, x, int(target), rate_limit, lsb, name)
    moved = int(np.count_nonzero(table != before))
    bad = np.flatnonzero((table < lo) | (table > hi))
    if len(bad):
        k = int(bad[0])
        raise CompileError(
            f"firmware.axes.{name}: tick {k} needs {int(table[k])} LSB "
            f"({x[k] * lsb:.6g} {'rad/s' if name == 'psi' else 'm/s'} at lsb {lsb:g}), outside "
            f"{fmt.type} range [{lo}, {hi}]; use a coarser lsb or int32"
        )
    form = coefficient_form(poly_tau, lsb, smooth, ticks, name)
    values = eval_ticks(form)
    table_i = table.astype(np.int64)
    diff = int(np.max(np.abs(values - table_i)))
    if diff > 1 or values[0] != 0 or values[-1] != 0:
        raise CompileError(
            f"firmware.axes.{name}: the coefficient form is {diff} LSB off the table (limit 1)"
        )
    return AxisTable(name, fmt, lsb, table_i, x, int(target), float(integral), form, values, moved)


def _match_sum(
    table: np.ndarray, x: np.ndarray, target: int, rate_limit, lsb: float, name: str
) -> np.ndarray:
    """Moves interior entries by one LSB, largest remainders first, until sum == target."""
    table = table.copy()
    missing = target - int(table.sum())
    if missing == 0:
        return table
    rem = x - table  # in (-1, 1)
    interior = np.arange(1, len(table) - 1)
    step = 1 if missing > 0 else -1
    # a move keeps the entry within 1 LSB only where the remainder points that way
    ok = interior[(rem[interior] * step) > 0]
    if rate_limit is not None:
        cap = math.floor(rate_limit / lsb * (1 + 1e-12))
        ok = ok[np.abs(table[ok] + step) <= cap]
    order = ok[np.lexsort((ok, -(rem[ok] * step)))]
    if len(order) < abs(missing):
        raise CompileError(
            f"firmware.axes.{name}: cannot match the planned displacement "
            f"within 1 LSB per entry ({abs(missing)} one-LSB moves needed, "
            f"{len(order)} possible): the held samples miss the integral by more"
            f" than the entries can absorb; raise rate_hz or use a coarser lsb"
        )
    table[order[: abs(missing)]] += step
    return table
