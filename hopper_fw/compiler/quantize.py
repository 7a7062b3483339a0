"""The one quantiser: the controls of a set of maneuvers as fixed-point setpoints.

For each axis of a set of M maneuvers (a single build is the set of one) it chooses once,
for the whole set, the LSB (given, or ``lsb: auto``: the finest that fits the set's fastest
maneuver), the coefficient type and Q format of the integer coefficient form, and the rate
cap; then, per maneuver:

* **Coefficient form**: u(tau) = w(tau) p(tau), w = tau (1 - tau) (squared with smooth
  ends), p expanded in s = 2 tau - 1 (far better conditioned than tau) with exact rational
  arithmetic and scaled to LSBs in Q ``frac_bits``.  The evaluator uses 64-bit integers
  only (products of up to 62 x 31 bits split into two exact partial products), no
  division, no floating point; w comes from ``tick * (N - tick)``, so the result is
  exactly 0 at tick 0 and tick N whatever p is.  Its values are computed with the
  bit-exact mirror of the generated C (:mod:`hopper_fw.compiler.form`).
* **Table** (where the build stores one): entry k is the setpoint of tick k (zero-order
  hold over [k dt, (k + 1) dt)); entries 0 and N are exactly 0, the others u(k dt) / lsb
  rounded half away from zero, then the entries with the largest remainders moved by one
  LSB so that the playback sum equals the planned displacement within half an LSB * dt;
  every entry strictly within 1 LSB of u(k dt).

Where a rate limit is set, rounding never crosses it.  Every value is checked before
anything is returned: a value that does not fit is a :class:`CompileError` naming the
axis, the maneuver and the tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from math import comb

import numpy as np

from hopper_fw.axes import VELOCITY_UNIT
from hopper_fw.compiler.config import (
    AUTO_ESCALATIONS,
    AUTO_FORM_BITS,
    AUTO_HEADROOM,
    AUTO_STEP,
    AUTO_ZOH_SHARE,
    COEF_RANGE,
    LSB_RANGE,
    AxisFormat,
    tick_count,
)
from hopper_fw.compiler.form import (
    HORNER_LIMIT,
    MAX_FRAC_BITS,
    MIN_FRAC_BITS,
    W_MUL_SHIFT,
    W_SHIFT,
    eval_form,
    finish,
    horner_head,
    horner_rest,
    s_and_w,
)
from hopper_fw.errors import CompileError, InputError, ResolutionError

SINGLE_COEF_TYPES = ("int64",)
"""A single build's coefficients: int64 at the most fraction bits (8 of them: flash is
no concern)."""
LIBRARY_COEF_TYPES = ("int32", "int64")
"""A library's coefficients: int32 where they fit with at least MIN_FRAC_BITS fraction
bits (an error of at most K 2^-11 LSB in u: |s| <= 1, w <= 1/4), else int64."""


def round_half_away(x):
    """Rounds half away from zero (the C rule of round(), stated in the generated comments)."""
    if isinstance(x, Fraction):
        n = (abs(x.numerator) * 2 + x.denominator) // (2 * x.denominator)
        return n if x >= 0 else -n
    a = np.asarray(x, dtype=float)
    return (np.sign(a) * np.floor(np.abs(a) + 0.5)).astype(np.int64)


def ticks_of(duration: float, rate_hz: int) -> int:
    """N = T * rate_hz, which must be a whole number (>= 2); see :func:`tick_count`."""
    try:
        return tick_count(duration, rate_hz)
    except InputError as exc:
        raise CompileError(f"firmware.rate_hz: {exc.detail}") from None


def s_mul(ticks: int) -> int:
    """round(2^62 / N): s = 2 tick / N - 1 in Q31 without division."""
    return round_half_away(Fraction(2**62, ticks))


def w_mul(ticks: int) -> int:
    """round(2^64 / N^2): w = tick (N - tick) / N^2 in Q30 without division."""
    return round_half_away(Fraction(2 ** (W_SHIFT + W_MUL_SHIFT), ticks * ticks))


def rate_cap(limit: float | None, lsb: float) -> int | None:
    """The rate limit in LSB, rounded down (a hair of float slack kept): no setpoint may
    pass it; None without a limit."""
    return None if limit is None else math.floor(limit / lsb * (1 + 1e-12))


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


def horner_bound(rows: Sequence[Sequence[Fraction]]) -> float:
    """max over rows and j of sum_{i >= j} |d_i|: bounds every Horner partial sum."""
    return max(
        (float(sum(abs(v) for v in row[j:])) for row in rows for j in range(len(row))), default=0.0
    )


def _auto(peak: float, bound: float, zoh: float, fmt: AxisFormat, axis: str, form: bool) -> float:
    """:func:`auto_lsb`, refused (CompileError) outside the range a given LSB has: a plan
    whose control is noise (a leg that does not move) would otherwise get an LSB no
    float32 macro holds."""
    lsb = auto_lsb(peak, bound, fmt, zoh, form)
    if not LSB_RANGE[0] <= lsb <= LSB_RANGE[1]:
        raise CompileError(
            f"firmware.axes.{axis}.lsb: auto gives {lsb:.3g} {VELOCITY_UNIT[axis]} per LSB"
            f" (the plan's peak {peak:.3g}), outside [{LSB_RANGE[0]:g}, {LSB_RANGE[1]:g}];"
            f" give the lsb"
        )
    return lsb


def auto_lsb(
    peak: float, bound: float, fmt: AxisFormat, zoh: float = 0.0, form: bool = True
) -> float:
    """The finest LSB (3 significant digits, rounded up) at which the peak fits the type with
    10 % headroom, p's Horner sums (``bound``, SI) fit the 64-bit coefficient form (and,
    with ``form`` stored, stay within its precision, :data:`AUTO_FORM_BITS`), and the
    zero-order hold's sum mismatch ``zoh`` (SI velocity: the missed displacement over T)
    costs at most :data:`AUTO_ZOH_SHARE` LSB per tick."""
    if peak == 0.0:
        return 1e-6
    raw = max(
        peak * AUTO_HEADROOM / fmt.range[1],
        bound * 2.0 ** (MIN_FRAC_BITS + 2) / HORNER_LIMIT,
        zoh / AUTO_ZOH_SHARE,
        bound * 2.0**-AUTO_FORM_BITS if form else 0.0,
    )
    return round_up_3(raw)


def round_up_3(x: float) -> float:
    """x rounded up to 3 significant digits (x > 0)."""
    exp = math.floor(math.log10(x)) - 2
    return math.ceil(x / 10.0**exp) * 10.0**exp


def coefficient_format(d_lsb, axis: str, types: tuple[str, ...]) -> tuple[int, str]:
    """(frac_bits, coefficient type) for p's coefficients in LSB (rows of Fractions): the
    first of ``types`` that holds them with at least MIN_FRAC_BITS fraction bits, at the
    most fraction bits (up to MAX_FRAC_BITS) that keep every Horner sum below the limit."""
    tail = horner_bound(d_lsb)
    frac64 = MAX_FRAC_BITS if tail == 0 else math.floor(math.log2(HORNER_LIMIT / 2 / tail))
    frac64 = min(MAX_FRAC_BITS, frac64)
    if frac64 < MIN_FRAC_BITS:
        raise ResolutionError(
            f"firmware.axes.{axis}: the coefficient form needs more than 64 bits "
            f"(p reaches {tail:.3g} LSB); use a coarser lsb"
        )
    for ctype in types:
        if ctype == "int64":
            return frac64, ctype
        big = max((float(abs(v)) for row in d_lsb for v in row), default=0.0)
        frac = MAX_FRAC_BITS if big == 0 else math.floor(math.log2(COEF_RANGE[ctype][1] / big))
        if min(frac, frac64) >= MIN_FRAC_BITS:
            return min(frac, frac64), ctype
    return frac64, "int64"


def samples(d: np.ndarray, smooth: bool, ticks: int, scale: float = 1.0) -> np.ndarray:
    """w(k / N) p(k / N) / scale at k = 0..N for rows of p's s-coefficients ``d`` (M, K),
    float; (M, N + 1), both ends exactly 0."""
    tau = np.arange(ticks + 1, dtype=float) / ticks
    s = 2.0 * tau - 1.0
    p = np.zeros((len(d), ticks + 1))
    for j in range(d.shape[1] - 1, -1, -1):
        p = p * s[None, :] + d[:, j : j + 1]
    w = tau * (1.0 - tau)
    if smooth:
        w = w * w
    out = w[None, :] * p / scale
    out[:, 0] = out[:, -1] = 0.0
    return out


@dataclass(frozen=True)
class Row:
    """One maneuver of a set: its index (grid point), controls (poly_tau, SI), duration (s),
    ticks N and planned displacement (integral of u dt, exact)."""

    index: int
    poly: tuple[float, ...]
    duration: float
    ticks: int

    @property
    def duration_tick(self) -> Fraction:
        """dt = T / N (s), exact."""
        return Fraction(self.duration) / self.ticks

    @property
    def integral(self) -> Fraction:
        return Fraction(self.duration) * sum(Fraction(c) / (i + 1) for i, c in enumerate(self.poly))


@dataclass(frozen=True)
class Quantized:
    """One axis of a set of M maneuvers, quantised.

    ``lsb`` (SI per count), ``frac_bits`` and ``coef_type`` of the coefficient form,
    ``cap``: the rate limit in LSB (None without one); per maneuver: ``coefficients``
    (M, K) int64 (Q frac_bits LSB, ascending powers of s), ``values`` (M, N_max + 1) int64:
    the form at every tick (0 past each maneuver's N), ``exact`` (M, N_max + 1): u(k dt) /
    lsb, ``target`` (M,): the played sum that matches the planned displacement
    ``displacement`` (M,, SI), and where a table is stored, ``tables`` (M, N_max + 1) and
    ``moved`` (M,): entries moved by one LSB to match the sum.
    """

    name: str
    fmt: AxisFormat
    lsb: float
    frac_bits: int
    coef_type: str
    cap: int | None
    ticks: np.ndarray
    coefficients: np.ndarray
    values: np.ndarray
    exact: np.ndarray
    target: np.ndarray
    displacement: np.ndarray
    tables: np.ndarray | None = None
    moved: np.ndarray | None = None

    @property
    def max_error_lsb(self) -> float:
        """max |form - u(k dt) / lsb| over the set (LSB)."""
        return float(np.max(np.abs(self.values - self.exact)))

    @property
    def table_error_lsb(self) -> float:
        """max |table - u(k dt) / lsb| over the set (LSB)."""
        return float(np.max(np.abs(self.tables - self.exact)))

    @property
    def form_diff_lsb(self) -> int:
        """max |form - table| over the set (LSB)."""
        return int(np.max(np.abs(self.values - self.tables)))


def quantize(
    name: str,
    rows: Sequence[Row],
    smooth: bool,
    fmt: AxisFormat,
    peak: float,
    rate_limit: float | None,
    *,
    tables: bool,
    coef_types: tuple[str, ...],
    form_stored: bool = True,
    where: Callable[[Row], str] = lambda row: "",
) -> Quantized:
    """Quantises one axis of ``rows`` (one format for all), tables too when asked; ``peak``:
    the set's largest |u| (SI); ``where(row)`` names a maneuver in messages.  The
    coefficient form is sum-matched and checked where the build stores it
    (``form_stored``; a library of tables does not, and keeps it for the record only).
    ``lsb: auto`` starts from :func:`auto_lsb` and escalates (:data:`AUTO_STEP`) while an
    LSB is too fine for the plan.  Raises :class:`CompileError` when a value does not fit
    or misses a check (:class:`ResolutionError` where a coarser LSB would do; for a given
    LSB it names the one ``lsb: auto`` picks)."""
    d_si = [p_coefficients(r.poly, smooth) for r in rows]
    size = max(len(row) for row in d_si)  # a lower degree is a valid polynomial too
    d_si = [row + [Fraction(0)] * (size - len(row)) for row in d_si]
    ticks = np.array([r.ticks for r in rows])
    si = _sampled(d_si, ticks, smooth)
    job = _Job(name, rows, smooth, fmt, rate_limit, tables, coef_types, form_stored, where)
    if fmt.lsb is None:
        return _escalated(job, d_si, si, ticks, peak)
    try:
        return _quantize_at(job, fmt.lsb, d_si, si, ticks)
    except ResolutionError as exc:
        try:
            auto = _escalated(job, d_si, si, ticks, peak).lsb
        except CompileError:
            raise exc from None
        raise ResolutionError(f"{exc} (lsb: auto picks {auto:.3g} for this plan)") from None


@dataclass(frozen=True)
class _Job:
    """What :func:`quantize` was asked, for one LSB after another."""

    name: str
    rows: Sequence[Row]
    smooth: bool
    fmt: AxisFormat
    rate_limit: float | None
    tables: bool
    coef_types: tuple[str, ...]
    form_stored: bool
    where: Callable[[Row], str]


def zoh_mismatch(rows: Sequence[Row], si: np.ndarray) -> float:
    """max over rows of |integral of u dt - dt sum_{k < N} u(k dt)| / T (SI velocity): what
    the zero-order hold of the samples ``si`` (SI, (M, N_max + 1)) misses, per second."""
    miss = [
        abs(float(r.integral) - float(r.duration_tick) * float(np.sum(si[i, : r.ticks])))
        / r.duration
        for i, r in enumerate(rows)
    ]
    return max(miss, default=0.0)


def _escalated(job: _Job, d_si, si, ticks, peak: float) -> Quantized:
    """``lsb: auto``: the first LSB from :func:`auto_lsb` on, :data:`AUTO_STEP` coarser each
    time, that the plan quantises at (the last one's error stands)."""
    zoh = zoh_mismatch(job.rows, si)
    lsb = _auto(peak, horner_bound(d_si), zoh, job.fmt, job.name, job.form_stored)
    for _ in range(AUTO_ESCALATIONS):
        try:
            return _quantize_at(job, lsb, d_si, si, ticks)
        except ResolutionError:
            lsb = round_up_3(lsb * AUTO_STEP)
    return _quantize_at(job, lsb, d_si, si, ticks)


def _quantize_at(job: _Job, lsb: float, d_si, si, ticks) -> Quantized:
    """:func:`quantize` at one LSB (SI per count)."""
    rows, name, where = job.rows, job.name, job.where
    d = [[v / Fraction(lsb) for v in row] for row in d_si]
    frac, coef_type = coefficient_format(d, name, job.coef_types)
    cap = rate_cap(job.rate_limit, lsb)
    coefs = np.array([[round_half_away(v * 2**frac) for v in row] for row in d], np.int64)
    target = np.array(
        [round_half_away(r.integral / (Fraction(lsb) * r.duration_tick)) for r in rows]
    )
    coefs, values = _forms(rows, ticks, coefs, target, frac, job.smooth, cap,
                           job.form_stored, (f"firmware.axes.{name}", where))  # fmt: skip
    out = Quantized(
        name,
        job.fmt,
        lsb,
        frac,
        coef_type,
        cap,
        ticks,
        coefs,
        values,
        si / lsb,
        target,
        np.array([float(r.integral) for r in rows]),
    )
    if job.tables:
        out = _with_tables(out, rows, where)
    if job.form_stored:
        _check(out, rows, job.rate_limit, where)
    return out


def _sampled(d_si, ticks: np.ndarray, smooth: bool) -> np.ndarray:
    """u(k dt) (SI) at k = 0..N of every row (p's s-coefficients ``d_si``), (M, N_max + 1),
    0 past each row's N."""
    out = np.zeros((len(ticks), int(ticks.max()) + 1))
    for n in sorted(set(ticks.tolist())):
        at = np.flatnonzero(ticks == n)
        out[at, : n + 1] = samples(np.array([[float(v) for v in d_si[i]] for i in at]), smooth, n)
    return out


def _forms(rows, ticks, coefs, target, frac, smooth, cap, stored, where):
    """Per duration step, its maneuvers' coefficient form (sum-matched when ``stored``):
    (coefficients (M, K'), values (M, N_max + 1)), K' >= K where a group needed zero
    coefficients of higher powers."""
    values = np.zeros((len(rows), int(ticks.max()) + 1), dtype=np.int64)
    matched = []
    for n in sorted(set(ticks.tolist())):
        at = np.flatnonzero(ticks == n)
        try:
            if stored:
                group = [rows[i] for i in at]
                c, v = _matched_form(coefs[at], frac, n, smooth, cap, target[at], group, *where)
            else:
                c, v = coefs[at], eval_form(coefs[at], frac, n, s_mul(n), w_mul(n), smooth, cap)
        except OverflowError as exc:
            raise ResolutionError(f"{where[0]}: {exc}; use a coarser lsb") from None
        values[at, : n + 1] = v
        matched.append((at, c))
    out = np.zeros((len(rows), max(c.shape[1] for _, c in matched)), dtype=np.int64)
    for at, c in matched:
        out[at, : c.shape[1]] = c
    return out, values


def _with_tables(q: Quantized, rows, where) -> Quantized:
    from dataclasses import replace

    tables = np.zeros_like(q.values)
    moved = np.zeros(len(rows), dtype=np.int64)
    for i, r in enumerate(rows):
        n = r.ticks
        x = q.exact[i, : n + 1]
        table = round_half_away(x)
        if q.cap is not None:  # never round across a rate limit: toward zero instead
            over = np.abs(table) > q.cap
            table[over] = np.trunc(x[over]).astype(np.int64)
        before = table.copy()
        at = f"firmware.axes.{q.name}{where(r)}"
        table = _match_sum(table, x, int(q.target[i]), q.cap, at)
        moved[i] = int(np.count_nonzero(table != before))
        lo, hi = q.fmt.range
        bad = np.flatnonzero((table < lo) | (table > hi))
        if len(bad):
            k = int(bad[0])
            raise ResolutionError(
                f"{at}: tick {k} needs {int(table[k])} LSB "
                f"({x[k] * q.lsb:.6g} {VELOCITY_UNIT[q.name]} at lsb {q.lsb:g}), outside "
                f"{q.fmt.type} range [{lo}, {hi}]; use a coarser lsb or int32"
            )
        tables[i, : n + 1] = table
    return replace(q, tables=tables, moved=moved)


SPLIT_SIZES = tuple(sorted({round(1.6**i) for i in range(64)}))
"""Sizes (units) of the moves tried where one step of the correction makes several ticks
round up together across the target sum: c1 or c2 moved by one of them changes the
ticks unequally (by s^j w), which splits them (symmetric ticks k and N - k only an odd
power does, by about size |s_k|: near the middle it takes N / 4).  Only sizes up to
2^(frac_bits - 3) are tried: at most 1/32 LSB per tick."""

FLATTENERS = (0, 1, 2, 3, 4, 6)
"""Candidate ratios r of the correction c2 += r t to c0 += t: w (1 + r s^2) is flatter
than w (1.2 times its mean at its peak against 1.5 for r = 0, plain ends; 1.4 against
1.9 with smooth ends), so the correction costs each tick less."""


def _direction(s: np.ndarray, w: np.ndarray, k: int) -> np.ndarray:
    """The correction's direction over (c0, c1, c2): c0 alone, or with c2 in the ratio whose
    shape w (1 + r s^2) has the lowest peak over mean at these ticks (K >= 3)."""
    if k < 3:
        return np.array([1.0])
    sf, wf = s / 2.0**31, w.astype(float)
    best = min(
        FLATTENERS,
        key=lambda r: float(np.max(wf * (1 + r * sf * sf)) / np.mean(wf * (1 + r * sf * sf))),
    )
    return np.array([1.0, 0.0, float(best)])


def _matched_form(coefs, frac, n, smooth, cap, target, rows, at, where):
    """The coefficients with each maneuver's low coefficients moved by the integer
    correction t (c0 += t, c2 += round(r t), :func:`_direction`) that makes its played sum
    (ticks 0..N - 1) equal ``target``, and the form's values (M, N + 1).

    p gains t (1 + r s^2) 2^-frac_bits LSB, of one sign on [-1, 1]: u = w p keeps w as its
    exact zero-end factor, and the sum grows monotonically with t (w >= 0), so a search
    brackets it.  Where one step makes several ticks round up together across
    the target (a flat stretch of u rounds alike), c1 or c2 is moved first
    (:data:`SPLIT_SIZES`), which splits them.  CompileError when no move does."""
    s, w = s_and_w(n, s_mul(n), w_mul(n), smooth)
    coefs = coefs.copy()
    g = _direction(s, w, coefs.shape[1])
    upto = len(g) - 1
    head = horner_head(coefs, s, upto)
    t, ok = _correction(head, coefs[:, : upto + 1], g, s, w, frac, cap, target, n)
    if not ok.all() and coefs.shape[1] < 3:
        # too few coefficients to split ticks that round alike (p constant: u symmetric, its
        # ticks k and N - k round up together): zero coefficients of higher powers of s
        # change no value and make room for the moves
        coefs = np.hstack([coefs, np.zeros((len(coefs), 3 - coefs.shape[1]), np.int64)])
        head = horner_head(coefs, s, upto)
    moves = [(j, sign * size) for size in SPLIT_SIZES for j in (1, 2) for sign in (1, -1)]
    for j, move in moves:
        todo = np.flatnonzero(~ok)
        if len(todo) == 0 or abs(move) > 2.0 ** (frac - 3):
            break
        trial = coefs[todo].copy()
        trial[:, j] += move
        h = horner_head(trial, s, upto)
        d, found = _correction(h, trial[:, : upto + 1], g, s, w, frac, cap, target[todo], n)
        hit = todo[found]
        coefs[hit], head[hit], t[hit], ok[hit] = trial[found], h[found], d[found], True
    if not ok.all():
        r = rows[int(np.flatnonzero(~ok)[0])]
        raise ResolutionError(
            f"{at}{where(r)}: cannot match the planned displacement with the coefficient"
            f" form (its played sum steps over the target): raise rate_hz or use a coarser lsb"
        )
    coefs[:, : upto + 1] += _moves(g, t)
    return coefs, finish(horner_rest(head, coefs[:, : upto + 1], s), w, frac, cap)


def _moves(g: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The integer changes of c0 .. c_upto for corrections t (M,): round(g t), (M, upto + 1)."""
    return np.round(t[:, None] * g[None, :]).astype(np.int64)


def _correction(head, low, g, s, w, frac, cap, target, n, rounds: int = 200):
    """Per row, the integer t whose correction (:func:`_moves`) makes sum_{k < N} of the
    form equal ``target``: on the monotone step function, Newton steps of its slope until
    bracketed, then interpolation within the bracket; (t (M,), found (M,)).  Each round
    evaluates only the rows still searching."""
    sf = s / 2.0**31
    shape = w * (g[0] + (g[2] * sf * sf if len(g) > 2 else 0.0))
    slope = float(shape.sum()) / 2.0 ** (W_SHIFT + frac)  # LSB of played sum per unit of t
    m = len(low)
    d = np.zeros(m, dtype=np.int64)
    lo, hi = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    s_lo, s_hi = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    has_lo, has_hi = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
    found = np.zeros(m, dtype=bool)
    active = np.arange(m)
    for step in range(rounds):
        if len(active) == 0:
            break
        p = horner_rest(head[active], low[active] + _moves(g, d[active]), s)
        got = finish(p, w, frac, cap)[:, :n].sum(axis=1)
        err = target[active] - got
        found[active[err == 0]] = True
        below, above = active[err > 0], active[err < 0]
        lo[below], s_lo[below], has_lo[below] = d[below], got[err > 0], True
        hi[above], s_hi[above], has_hi[above] = d[above], got[err < 0], True
        searching = err != 0
        a = active[searching]
        both = has_lo[a] & has_hi[a]
        keep = ~(both & (hi[a] - lo[a] <= 1))  # a step over the target: give up here
        a, both, e = a[keep], both[keep], err[searching][keep]
        # not yet bracketed: a Newton step on the slope, doubled every round after the 8th
        size = np.round(np.abs(e) / max(slope, 1e-300) * 2.0 ** max(0, step - 8))
        size = np.clip(size, 1, 2.0**50).astype(np.int64)
        d[a] = np.clip(d[a] + np.sign(e) * size, -(2**50), 2**50)
        b = a[both]  # bracketed: interpolate in the bracket, else bisect it
        span = np.maximum(s_hi[b] - s_lo[b], 1)
        step_in = np.round((target[b] - s_lo[b]) / span * (hi[b] - lo[b]).astype(float))
        inter = lo[b] + step_in.astype(np.int64)
        inside = (inter > lo[b]) & (inter < hi[b])
        d[b] = np.where(inside, inter, lo[b] + (hi[b] - lo[b]) // 2)
        active = a
    return d, found


def _check(q: Quantized, rows, rate_limit, where) -> None:
    """Every maneuver's coefficient form: exactly 0 at both ends, within 1 LSB of the plan
    (and of the table), within the axis type and the rate limit."""
    lo, hi = q.fmt.range
    c_lo, c_hi = COEF_RANGE[q.coef_type]
    for i, r in enumerate(rows):
        n = r.ticks
        v = q.values[i, : n + 1]
        at = f"firmware.axes.{q.name}{where(r)}"
        if q.coefficients[i].min() < c_lo or q.coefficients[i].max() > c_hi:
            raise ResolutionError(  # the sum's correction moved one past its type
                f"{at}: a coefficient of the form does not fit {q.coef_type}; use a coarser lsb"
            )
        if v[0] != 0 or v[n] != 0:  # cannot happen (w is exactly 0 there): stated
            raise CompileError(f"{at}: the form is not exactly zero at its ends")
        if q.tables is not None:
            diff = int(np.max(np.abs(v - q.tables[i, : n + 1])))
            if diff > 1:
                raise ResolutionError(
                    f"{at}: the coefficient form is {diff} LSB off the table (limit 1); use a"
                    f" coarser lsb"
                )
        x = q.exact[i, : n + 1]
        err = v - x
        worst = int(np.argmax(np.abs(err)))
        if abs(err[worst]) > 1.0:
            # the sum's correction is spread over every tick: where the held samples miss
            # the integral by a large part of N LSB, it does not fit within 1 LSB
            miss = int(q.target[i]) - int(round_half_away(x[:n]).sum())
            raise ResolutionError(
                f"{at}: tick {worst} is {err[worst]:+.3f} LSB off the plan (limit 1): the"
                f" coefficient form's sum is matched to the plan, and the held samples miss"
                f" its integral by {miss} LSB * dt over {n} ticks; raise rate_hz or use a"
                f" coarser lsb"
            )
        if v.min() < lo or v.max() > hi:
            k = int(np.argmax((v < lo) | (v > hi)))
            raise ResolutionError(
                f"{at}: tick {k} needs {int(v[k])} LSB at lsb {q.lsb:g}, outside {q.fmt.type}"
                f" range [{lo}, {hi}]; use a coarser lsb or int32"
            )
        if rate_limit is not None and np.max(np.abs(v)) * q.lsb > rate_limit:
            raise CompileError(
                f"{at}: a setpoint of {np.max(np.abs(v)) * q.lsb:.6g}"
                f" {VELOCITY_UNIT[q.name]} passes the rate limit {rate_limit:g} after"
                f" rounding; use a finer lsb"
            )


def _match_sum(table: np.ndarray, x: np.ndarray, target: int, cap, where: str) -> np.ndarray:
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
    if cap is not None:
        ok = ok[np.abs(table[ok] + step) <= cap]
    order = ok[np.lexsort((ok, -(rem[ok] * step)))]
    if len(order) < abs(missing):
        raise ResolutionError(
            f"{where}: cannot match the planned displacement "
            f"within 1 LSB per entry ({abs(missing)} one-LSB moves needed, "
            f"{len(order)} possible): the held samples miss the integral by more"
            f" than the entries can absorb; raise rate_hz or use a coarser lsb"
        )
    table[order[: abs(missing)]] += step
    return table
