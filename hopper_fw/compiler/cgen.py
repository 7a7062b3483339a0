"""C99 sources of a build (after cantools' generator): one template module for one
maneuver and for a library of many.

Module-level templates and one small ``_generate_*() -> str`` helper per section, over the
typed view of the build (:class:`hopper_fw.compiler.view.Build`); :func:`generate` returns
the file contents and never writes.  A single build keeps its own layout (per axis a
table and ``vel_at(tick)``), a library has its own (``vel_at(index, axis, tick)``, an
index, the blend); the banner, the header's frame, the source guard, the arithmetic and
the number formatting are shared.  No timestamp anywhere: identical input gives
byte-identical output.
"""

from __future__ import annotations

from decimal import Decimal
from typing import TYPE_CHECKING

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.compiler.form import S_SHIFT, W_MUL_SHIFT, W_SHIFT

if TYPE_CHECKING:
    from hopper_fw.compiler.quantize import Quantized
    from hopper_fw.compiler.view import Build

MEANING = {"psi": "leg angle velocity u1 = dpsi/dt", "l": "leg extension velocity u2 = dl/dt"}

FORMAT_VERSION = 2
"""Version of a single build's source layout; a .c checks it against its header."""
LIBRARY_FORMAT_VERSION = 1
"""Version of a library's source layout; the .c checks it against its header."""
WIDTH = 100
"""Longest line of a generated comment (banner, table notes)."""
MACRO = 40
"""Macro names are padded to this width, so that values line up."""

BANNER = """\
/*
{lines}
 * DO NOT EDIT: regenerate with `hopper-fw {command}` (or `hopper-fw build`).
 */
"""

FRAME = """\
{banner}#ifndef {guard}
#define {guard}

#include <stdint.h>

#ifdef __cplusplus
extern "C" {{
#endif

{body}
#ifdef __cplusplus
}}
#endif

#endif /* {guard} */
"""

SINGLE_HEADER = """\
{format}
{rate}
{ticks}

{lsb_note}

{placement}
{unused}
{axes}
{crc}
{inline}"""

LIBRARY_HEADER = """\
{constants}

{lsb_note}
{lsbs}

{grid}

{placement}

{crc}

{vel_at_comment}
int32_t {prefix}_vel_at(uint32_t index, uint32_t axis, uint32_t tick);

/* N (ticks) of maneuver `index`; 0 for an index out of range. */
uint32_t {prefix}_ticks(uint32_t index);

/* 1 when maneuver `index` was planned, 0 for a gap or an index out of range. */
uint32_t {prefix}_planned(uint32_t index);

/* The index of the grid point nearest to `goal_u` (one value per grid axis, in grid order,
 * in micro-units), each value clamped to its axis' range.  Integer arithmetic only: one
 * 64-bit division per grid axis.  A value within 1 micro-unit of a midpoint between two
 * steps may round to either (the grid's ends are integers in micro-units). */
uint32_t {prefix}_index_of(const int32_t goal_u[{PREFIX}_GRID_AXES]);
{blend_decl}"""

PLACEMENT = """\
{comment}
#ifndef {PREFIX}_TABLE_ATTRIBUTE
#define {PREFIX}_TABLE_ATTRIBUTE
#endif"""

SINGLE_PLACEMENT = """\
/* Placement of the tables and coefficients: define {PREFIX}_TABLE_ATTRIBUTE before
 * including this header, e.g. as __attribute__((section(".flash_tables"))) (CMSIS-DSP's
 * ARM_DSP_TABLE_ATTRIBUTE idea); empty by default. */"""

LIBRARY_PLACEMENT = """\
/* Placement of the coefficient arrays: define {PREFIX}_TABLE_ATTRIBUTE before including
 * this header, e.g. as __attribute__((section(".flash_tables"))); empty by default. */"""

LSB_NOTE = """\
/* The _LSB macros are float constants (single precision, suffix f): they do not
 * promote arithmetic to double on a Cortex-M4F.  The exact LSB (double) is in the
 * build manifest; the float is its nearest single-precision value. */"""

UNUSED = """
#if defined(__GNUC__)
#define {PREFIX}_UNUSED_ __attribute__((unused))
#else
#define {PREFIX}_UNUSED_
#endif
"""

AXIS_DECL = """\
/* {axis}: {meaning} ({unit}), {ctype} */
{length}
{lsb}
extern const {ctype} {prefix}_{axis}_vel[{PREFIX}_{AXIS}_VEL_LEN];
/* Setpoint of tick 0..N in LSB from the coefficient form (integer arithmetic only,
 * within 1 LSB of the table, exactly 0 at tick 0 and tick N); 0 after tick N. */
int32_t {prefix}_{axis}_vel_at(uint32_t tick);
"""

AXIS_DECL_STATIC = """\
/* {axis}: {meaning} ({unit}), {ctype} */
{length}
{lsb}
"""

SOURCE = """\
{banner}#include "{name}.h"

{guard}
{body}"""

SOURCE_GUARD = """\
/* This source and its header must come from the same build. */
#if !defined({PREFIX}_FORMAT_VERSION) || {PREFIX}_FORMAT_VERSION != {version}u
#error "{name}.h is not the header this {name}.c was generated with (format {version})"
#endif
#if {PREFIX}_CRC32 != 0x{crc:08x}u
#error "{name}.h is from another build than this {name}.c: regenerate both"
#endif
"""

CHECKS = """\
/* Compile-time checks, C99 style (a negative array size stops the build). */
typedef char {prefix}_check_int64_[(sizeof(int64_t) == 8u) ? 1 : -1];
{lines}
"""

CHECK_LINE = (
    "typedef char {prefix}_check_{axis}_len_"
    "[({PREFIX}_{AXIS}_VEL_LEN == {PREFIX}_TICKS + 1u) ? 1 : -1];"
)

TABLE = """\
/*
 * {axis}: {meaning}, {unit} per LSB {lsb}, {length} entries at {rate} Hz.
 * Entry k is the setpoint of tick k, held over [k dt, (k + 1) dt), dt = 1/{rate} s.
 * It samples u(t) = sum_i c_i (t / T)^i with T = {duration!r} s,
{poly}
 * (the plan's poly_tau), as round(u(k dt) / LSB).
 * Rounding: half away from zero; then the {moved} entries with the largest
 * remainders are moved by one LSB toward u, so that the playback sum is
 * {target} LSB = {displacement} {unit_int} (planned: {planned}), within half an LSB * dt.
 * Every entry is within 1 LSB of u(k dt); entries 0 and N are exactly 0.
 */
{storage}const {ctype} {prefix}_{axis}_vel[{PREFIX}_{AXIS}_VEL_LEN]{unused}
    {PREFIX}_TABLE_ATTRIBUTE = {{
{rows}
}};
"""

ARITH_RSHIFT = """\
/* x / 2^s rounded half away from zero, for any sign of x (no implementation-defined
 * shift of negative numbers). */
{storage}int64_t {prefix}_rshift_round_(int64_t x, unsigned s)
{{
    uint64_t m = (x < 0) ? (uint64_t)0 - (uint64_t)x : (uint64_t)x;
    m = (m + ((uint64_t)1 << (s - 1u))) >> s;
    return (x < 0) ? -(int64_t)m : (int64_t)m;
}}

"""

ARITH_MUL = """\
/* a * b / 2^31 rounded half away from zero; exact for |a| < 2^62, |b| <= 2^31
 * (two partial products, each below 2^62). */
{storage}int64_t {prefix}_mul_q31_(int64_t a, int64_t b)
{{
    uint64_t ma = (a < 0) ? (uint64_t)0 - (uint64_t)a : (uint64_t)a;
    uint64_t mb = (b < 0) ? (uint64_t)0 - (uint64_t)b : (uint64_t)b;
    uint64_t m = (ma >> 31) * mb + (((ma & UINT64_C(0x7FFFFFFF)) * mb + (UINT64_C(1) << 30)) >> 31);
    return ((a < 0) != (b < 0)) ? -(int64_t)m : (int64_t)m;
}}

"""

ARITH = ARITH_RSHIFT + ARITH_MUL

HELPERS = (
    ARITH
    + """\
/* s = 2 tick / N - 1 in Q31, without division: ((2 tick - N) * round(2^62 / N)) >> 31. */
{storage}int64_t {prefix}_s_q31_(uint32_t tick)
{{
    return {prefix}_rshift_round_(
        ((int64_t)2 * (int64_t)tick - (int64_t){PREFIX}_TICKS) * INT64_C({s_mul}), {s_shift}u);
}}

/* w = {w_text} in Q30, from tick (N - tick): exactly 0 at tick 0 and tick N. */
{storage}int64_t {prefix}_w_q30_(uint32_t tick)
{{
    uint64_t w = (uint64_t)tick * (uint64_t)({PREFIX}_TICKS - tick);
    int64_t w30 = {prefix}_rshift_round_((int64_t)(w * UINT64_C({w_mul})), {w_mul_shift}u);
{smooth}    return w30;
}}
"""
)

SMOOTH = "    w30 = {prefix}_rshift_round_(w30 * w30, {w_shift}u);\n"

EVAL_HELPER = """\
/* u(tick) = w(tau) p(tau) in LSB: p (Q frac_bits, ascending powers of s = 2 tau - 1)
 * by Horner with 64-bit integers only, no floating point, no run-time division.
 * Exactly 0 at tick 0 and tick N (w is), and 0 after tick N. */
{storage}int32_t {prefix}_vel_at_(const int64_t *p, unsigned last, unsigned frac_bits,
        uint32_t tick)
{{
    int64_t s;
    int64_t acc;
    unsigned i;
    if (tick > {PREFIX}_TICKS) {{
        return 0;
    }}
    s = {prefix}_s_q31_(tick);
    acc = p[last];
    for (i = last; i-- > 0u;) {{
        acc = {prefix}_mul_q31_(acc, s) + p[i];
    }}
    /* acc (Q frac_bits) * w (Q30) / 2^31 is Q(frac_bits - 1); round to LSB */
    return (int32_t){prefix}_rshift_round_(
        {prefix}_mul_q31_(acc, {prefix}_w_q30_(tick)), frac_bits - 1u);
}}
"""

EVALUATOR = """\
/* {axis}: coefficient form u = w(tau) p(tau), p in Q{frac} LSB. */
static const int64_t {prefix}_{axis}_p_[{count}]{unused} {PREFIX}_TABLE_ATTRIBUTE = {{
{coefs}
}};

{storage}int32_t {prefix}_{axis}_vel_at(uint32_t tick)
{{
{body}}}
"""

EVALUATOR_BODY = "    return {prefix}_vel_at_({prefix}_{axis}_p_, {last}u, {frac}u, tick);\n"

EVALUATOR_BODY_CAP = """\
    int32_t v = {prefix}_vel_at_({prefix}_{axis}_p_, {last}u, {frac}u, tick);
    /* rounding never crosses the rate limit: a value rounded past it is the limit */
    if (v > {cap}) {{
        v = {cap};
    }} else if (v < -{cap}) {{
        v = -{cap};
    }}
    return v;
"""


GRID_NOTE = """\
/* The grid, row-major: grid axis 0 varies slowest, and
 *   index = step_0 * STRIDE_0 + step_1 * STRIDE_1 + ...,  step_a in 0 .. STEPS_a - 1,
 * step_a = 0 at FROM and STEPS_a - 1 at TO, in equal steps.  _FROM_U and _TO_U are the ends
 * in micro-units (urad, um or us, rounded to integers); _FROM and _TO are floats (SI). */"""

GRID_AXIS = """\
/* grid axis {number}: {key} ({unit}), {steps} steps from {start} to {stop} */
{lines}"""

LIBRARY_BODY = """\
{checks}{durations}
{planned}
{arrays}
{arith}
{locate}
{axis_eval}
{sw}
{api}{blend}"""

DURATIONS = """\
/* Per duration step: N, round(2^62 / N) and round(2^64 / N^2) (s and w without division). */
static const uint32_t {prefix}_ticks_[{count}] = {{
{ticks}
}};
static const int64_t {prefix}_s_mul_[{count}] = {{
{s_mul}
}};
static const uint64_t {prefix}_w_mul_[{count}] = {{
{w_mul}
}};
"""

PLANNED = """\
/* Bit k % 8 of byte k / 8: maneuver k was planned (a gap's arrays are all zero). */
static const uint8_t {prefix}_planned_[{bytes}] {PREFIX}_TABLE_ATTRIBUTE = {{
{rows}
}};
"""

COEF_ARRAY = """\
/* {axis}: {meaning} ({unit}).
 * u = w(tau) p(tau), p in Q{frac} LSB with {count} coefficients per maneuver, ascending powers
 * of s = 2 tau - 1, {ctype}; max |u - u_plan| = {err} LSB. */
static const {ctype} {prefix}_{axis}_p_[{PREFIX}_COUNT][{count}] {PREFIX}_TABLE_ATTRIBUTE = {{
{rows}
}};
"""

TABLE_ARRAY = """\
/* {axis}: {meaning} ({unit}).  Entry k is the setpoint of tick k, in LSB: u(k dt) rounded,
 * then moved by one LSB where needed so that each maneuver's sum is its planned displacement
 * (as a single build's table); max |u - u_plan| = {err} LSB. */
static const {ctype} {prefix}_{axis}_vel_[{PREFIX}_COUNT][{PREFIX}_TICKS + 1u]
    {PREFIX}_TABLE_ATTRIBUTE = {{
{rows}
}};
"""

LOCATE = """\
/* The duration step of maneuver `index` (its grid coordinate along duration). */
static uint32_t {prefix}_dstep_(uint32_t index)
{{
{dstep}
}}

static uint32_t {prefix}_grid_step_(int32_t x, int32_t lo, int32_t hi, uint32_t steps)
{{
    int64_t span;
    if (x <= lo) {{
        return 0u;
    }}
    if (x >= hi) {{
        return steps - 1u;
    }}
    span = (int64_t)hi - (int64_t)lo;
    return (uint32_t)((((int64_t)x - (int64_t)lo) * (int64_t)(steps - 1u) * 2 + span) /
                      (2 * span));
}}
"""

AXIS_COEF = """\
/* {axis} from coefficients p (Q{frac}) at s (Q31) and w (Q30): Horner on 64-bit integers. */
static int32_t {prefix}_{axis}_eval_(const {ctype} *p, int64_t s, int64_t w)
{{
    int64_t acc = (int64_t)p[{last}];
    unsigned i;
    for (i = {last}u; i-- > 0u;) {{
        acc = {prefix}_mul_q31_(acc, s) + (int64_t)p[i];
    }}
    /* acc (Q{frac}) * w (Q30) / 2^31 is Q{frac1}; round to LSB */
{result}}}

static int32_t {prefix}_{axis}_at_(uint32_t index, uint32_t tick, int64_t s, int64_t w)
{{
    (void)tick;
    return {prefix}_{axis}_eval_({prefix}_{axis}_p_[index], s, w);
}}
"""

RESULT = "    return (int32_t){prefix}_rshift_round_({prefix}_mul_q31_(acc, w), {frac1}u);\n"

RESULT_CAP = """\
    acc = {prefix}_rshift_round_({prefix}_mul_q31_(acc, w), {frac1}u);
    /* rounding never crosses the rate limit: a value rounded past it is the limit */
    if (acc > {cap}) {{
        acc = {cap};
    }} else if (acc < -{cap}) {{
        acc = -{cap};
    }}
    return (int32_t)acc;
"""

AXIS_TABLE = """\
/* {axis} of maneuver `index` at `tick` (<= N), from its table. */
static int32_t {prefix}_{axis}_at_(uint32_t index, uint32_t tick, int64_t s, int64_t w)
{{
    (void)s;
    (void)w;
    return (int32_t){prefix}_{axis}_vel_[index][tick];
}}
"""

SW = """\
/* s = 2 tick / N - 1 in Q31 and w = {w_text} in Q30 (exactly 0 at tick 0 and N) for
 * duration step d, tick <= N, without division. */
static inline void {prefix}_sw_(uint32_t d, uint32_t tick, int64_t *s, int64_t *w)
{{
    uint32_t n = {prefix}_ticks_[d];
    *s = {prefix}_rshift_round_(
        ((int64_t)2 * (int64_t)tick - (int64_t)n) * {prefix}_s_mul_[d], {s_shift}u);
    *w = {prefix}_rshift_round_(
        (int64_t)((uint64_t)tick * (uint64_t)(n - tick) * {prefix}_w_mul_[d]), {w_mul_shift}u);
{smooth}}}
"""

API = """\
uint32_t {prefix}_planned(uint32_t index)
{{
    if (index >= {PREFIX}_COUNT) {{
        return 0u;
    }}
    return ((uint32_t){prefix}_planned_[index / 8u] >> (index % 8u)) & 1u;
}}

uint32_t {prefix}_ticks(uint32_t index)
{{
    return (index >= {PREFIX}_COUNT) ? 0u : {prefix}_ticks_[{prefix}_dstep_(index)];
}}

int32_t {prefix}_vel_at(uint32_t index, uint32_t axis, uint32_t tick)
{{
    uint32_t d;
    int64_t s;
    int64_t w;
    if ({prefix}_planned(index) == 0u) {{
        return 0;
    }}
    d = {prefix}_dstep_(index);
    if (tick > {prefix}_ticks_[d]) {{
        return 0;
    }}
    {prefix}_sw_(d, tick, &s, &w);
    switch (axis) {{
    case {PREFIX}_AXIS_PSI:
        return {prefix}_psi_at_(index, tick, s, w);
    case {PREFIX}_AXIS_L:
        return {prefix}_l_at_(index, tick, s, w);
    default:
        return 0;
    }}
}}

uint32_t {prefix}_index_of(const int32_t goal_u[{PREFIX}_GRID_AXES])
{{
    uint32_t index = 0u;
{index_lines}
    return index;
}}
"""

BLEND_DECL = """
{comment}
typedef struct {{
    uint32_t ok;
{members}    int32_t psi[{PREFIX}_PSI_COEFFICIENTS];
    int32_t l[{PREFIX}_L_COEFFICIENTS];
}} {prefix}_blend_t;
int32_t {prefix}_blend(const int32_t goal_u[{PREFIX}_GRID_AXES], {prefix}_blend_t *out);
int32_t {prefix}_blend_vel_at(const {prefix}_blend_t *b, uint32_t axis, uint32_t tick);
"""

BLEND = """\
static const int32_t {prefix}_grid_lo_[{PREFIX}_GRID_AXES] = {{{lo}}};
static const int32_t {prefix}_grid_hi_[{PREFIX}_GRID_AXES] = {{{hi}}};
static const uint32_t {prefix}_grid_steps_[{PREFIX}_GRID_AXES] = {{{steps}}};
static const uint32_t {prefix}_grid_stride_[{PREFIX}_GRID_AXES] = {{{stride}}};

int32_t {prefix}_blend(const int32_t goal_u[{PREFIX}_GRID_AXES], {prefix}_blend_t *out)
{{
    uint32_t base = 0u;
{locals}    uint64_t frac[{PREFIX}_GRID_AXES];
    uint64_t weight[1u << {PREFIX}_GRID_AXES];
    int64_t psi[{PREFIX}_PSI_COEFFICIENTS];
    int64_t l[{PREFIX}_L_COEFFICIENTS];
    uint32_t a;
    uint32_t c;
    unsigned i;
    out->ok = 0u;
{reset}    for (i = 0u; i < {PREFIX}_PSI_COEFFICIENTS; i++) {{
        psi[i] = 0;
        out->psi[i] = 0;
    }}
    for (i = 0u; i < {PREFIX}_L_COEFFICIENTS; i++) {{
        l[i] = 0;
        out->l[i] = 0;
    }}
    for (a = 0u; a < {PREFIX}_GRID_AXES; a++) {{
        /* step and fraction (Q16, rounded) of the goal along grid axis a, clamped */
        int64_t lo = {prefix}_grid_lo_[a];
        int64_t hi = {prefix}_grid_hi_[a];
        int64_t x = goal_u[a] < lo ? lo : (goal_u[a] > hi ? hi : goal_u[a]);
        int64_t num = (x - lo) * (int64_t)({prefix}_grid_steps_[a] - 1u);
        uint64_t step = (uint64_t)(num / (hi - lo));
        frac[a] = (((uint64_t)(num % (hi - lo)) << 16) + (uint64_t)(hi - lo) / 2u) /
                  (uint64_t)(hi - lo);
        if (step >= {prefix}_grid_steps_[a] - 1u) {{
            step = {prefix}_grid_steps_[a] - 2u;
            frac[a] = 65536u;
        }}
{duration_case}        base += (uint32_t)step * {prefix}_grid_stride_[a];
    }}
    /* the corners' weights (Q16), exactly 2^16 in all: split one axis at a time, the
     * upper share rounded to the nearest, the lower share the rest */
    weight[0] = 65536u;
    for (a = 0u; a < {PREFIX}_GRID_AXES; a++) {{
        for (c = 0u; c < (1u << a); c++) {{
            uint64_t upper = (weight[c] * frac[a] + 32768u) >> 16;
            weight[c + (1u << a)] = upper;
            weight[c] -= upper;
        }}
    }}
    for (c = 0u; c < (1u << {PREFIX}_GRID_AXES); c++) {{
        uint32_t index = base;
        uint64_t w = weight[c];
        for (a = 0u; a < {PREFIX}_GRID_AXES; a++) {{
            if ((c >> a) & 1u) {{
                index += {prefix}_grid_stride_[a];
            }}
        }}
        if (w == 0u) {{
            continue;
        }}
        if ({prefix}_planned(index) == 0u) {{
            return -1;
        }}
        for (i = 0u; i < {PREFIX}_PSI_COEFFICIENTS; i++) {{
            psi[i] += (int64_t)w * (int64_t){prefix}_psi_p_[index][i];
        }}
        for (i = 0u; i < {PREFIX}_L_COEFFICIENTS; i++) {{
            l[i] += (int64_t)w * (int64_t){prefix}_l_p_[index][i];
        }}
    }}
    for (i = 0u; i < {PREFIX}_PSI_COEFFICIENTS; i++) {{
        out->psi[i] = (int32_t){prefix}_rshift_round_(psi[i], 16u);
    }}
    for (i = 0u; i < {PREFIX}_L_COEFFICIENTS; i++) {{
        out->l[i] = (int32_t){prefix}_rshift_round_(l[i], 16u);
    }}
{record}    out->ok = 1u;
    return 0;
}}

int32_t {prefix}_blend_vel_at(const {prefix}_blend_t *b, uint32_t axis, uint32_t tick)
{{
    int64_t s;
    int64_t w;
    if (b->ok == 0u{guard} || tick > {prefix}_ticks_[{dindex}]) {{
        return 0;
    }}
    {prefix}_sw_({dstep}, tick, &s, &w);
    switch (axis) {{
    case {PREFIX}_AXIS_PSI:
        return {prefix}_psi_eval_(b->psi, s, w);
    case {PREFIX}_AXIS_L:
        return {prefix}_l_eval_(b->l, s, w);
    default:
        return 0;
    }}
}}
"""

BLEND_MEMBERS = """\
    uint32_t dstep; /* the duration step played: the goal's nearest duration */
    uint32_t ticks; /* its N: setpoints at ticks 0..N (0 when not ok) */
"""

BLEND_DURATION = """\
        if (a == {PREFIX}_GRID_DURATION) {{
            /* the duration is not blended (N differs between durations): its nearest
             * step, halves up, clamped; fraction 0, so no corner across it is read */
            step = {prefix}_grid_step_(goal_u[a], {prefix}_grid_lo_[a], {prefix}_grid_hi_[a],
                                       {prefix}_grid_steps_[a]);
            frac[a] = 0u;
            dstep = (uint32_t)step;
        }}
"""

INDEX_LINE = """\
    index += {M}_STRIDE * {prefix}_grid_step_(goal_u[{number}],
        {M}_FROM_U,
        {M}_TO_U,
        {M}_STEPS);"""


def c_float(value: float) -> str:
    """Shortest round-trip decimal in C exponent form, e.g. 1.0e-4."""
    d = Decimal(repr(float(value))).normalize()
    sign, digits, exp = d.as_tuple()
    mant = "".join(map(str, digits))
    e = exp + len(mant) - 1
    text = mant[0] + "." + (mant[1:] or "0")
    return f"{'-' if sign else ''}{text}e{e}"


def c_float32(value: float) -> str:
    """The nearest single-precision value as a C float constant (suffix f): the shortest
    decimal that reads back as that float, e.g. 1.0e-4f for 1e-4."""
    import struct

    single = struct.unpack("<f", struct.pack("<f", value))[0]
    for digits in range(1, 10):
        text = f"{single:.{digits - 1}e}"
        if struct.unpack("<f", struct.pack("<f", float(text)))[0] == single:
            break
    return c_float(float(text)) + "f"


def _define(name: str, value: str, comment: str = "") -> str:
    """``#define NAME value`` with the name padded to :data:`MACRO` columns; the comment
    follows on the line, or precedes it when the line would pass :data:`WIDTH`."""
    line = f"#define {name:<{MACRO}} {value}"
    if not comment:
        return line
    if len(line) + len(comment) + 7 <= WIDTH:
        return f"{line} /* {comment} */"
    return f"/* {comment} */\n{line}"


def _comment_lines(text: str, first: str = " * ", rest: str = " * ") -> str:
    """``text`` as comment lines of at most :data:`WIDTH` characters."""
    import textwrap

    return "\n".join(
        textwrap.wrap(
            text,
            WIDTH,
            initial_indent=first,
            subsequent_indent=rest,
            break_long_words=True,
            break_on_hyphens=False,
        )
    )


def c_int(value: int, ctype: str) -> str:
    low = {"int16_t": -(2**15), "int32_t": -(2**31), "int64_t": -(2**63)}[ctype]
    if value == low:
        return f"({value + 1} - 1)"
    return str(value)


def _rows(values, ctype: str, per_line: int = 12, wrap=lambda s: s) -> str:
    items = [wrap(c_int(int(v), ctype)) for v in values]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return ",\n".join("    " + line for line in lines)


def _names(b: Build, axis: str | None = None) -> dict[str, str]:
    """The template fields that name the build (prefix, PREFIX) and ``axis`` (axis, AXIS,
    meaning, unit)."""
    out = {"prefix": b.name, "PREFIX": b.name.upper()}
    if axis is not None:
        out.update(axis=axis, AXIS=axis.upper(), meaning=MEANING[axis], unit=VELOCITY_UNIT[axis])
    return out


def _ctype(a: Quantized) -> str:
    return f"{a.fmt.type}_t"


def _generate_banner(b: Build, file: str) -> str:
    plan = b.plan
    if b.is_library:
        what = (
            f"a library of {b.count} flight-phase maneuvers of a one-legged hopping robot,"
            f" velocity setpoints of its two leg motors"
        )
        default, source, command = f"{b.count} maneuvers", "library plan", "library"
    else:
        what = (
            "velocity setpoints of the two leg motors for the flight phase of a one-legged"
            " hopping robot"
        )
        default = f"{plan.base.duration:g} s, {b.ticks[0]} ticks"
        source, command = "plan", "compile"
    lines = [
        _comment_lines(f"{file}: {what} ({b.description or default})."),
        " *",
        _comment_lines(
            f'Generated by hopper-fw {__version__} from profile "{b.name}"'
            f" (sha256 {b.profile_sha256 or 'n/a'}) and {source} {plan.checksum}."
        ),
    ]
    return BANNER.format(lines="\n".join(lines), command=command)


def _generate_placement(b: Build) -> str:
    comment = LIBRARY_PLACEMENT if b.is_library else SINGLE_PLACEMENT
    return PLACEMENT.format(comment=comment.format(PREFIX=b.name.upper()), PREFIX=b.name.upper())


def _generate_source_guard(b: Build) -> str:
    version = LIBRARY_FORMAT_VERSION if b.is_library else FORMAT_VERSION
    return SOURCE_GUARD.format(PREFIX=b.name.upper(), name=b.name, version=version, crc=b.crc32)


def _generate_lsb(b: Build, axis: str) -> str:
    a = b.axes[axis]
    unit = VELOCITY_UNIT[axis]
    return _define(
        f"{b.name.upper()}_{axis.upper()}_VEL_LSB",
        c_float32(a.lsb),
        f"{unit} per LSB (exactly {c_float(a.lsb)})",
    )


def generate(b: Build) -> dict[str, str]:
    """{file name: text} of the C sources: ``NAME.h`` and ``NAME.c`` (a single build's
    header-only form: ``NAME.h`` alone)."""
    layout = _generate_library if b.is_library else _generate_single
    body, source = layout(b)
    header = FRAME.format(
        banner=_generate_banner(b, f"{b.name}.h"), guard=f"{b.name.upper()}_H", body=body
    )
    files = {f"{b.name}.h": header}
    if source is not None:
        files[f"{b.name}.c"] = SOURCE.format(
            banner=_generate_banner(b, f"{b.name}.c"),
            name=b.name,
            guard=_generate_source_guard(b),
            body=source,
        )
    return files


# --- a single build -------------------------------------------------------------------


def _generate_single(b: Build) -> tuple[str, str | None]:
    """(header body, source body or None for header-only) of a single build."""
    P = b.name.upper()
    ho = b.header_only
    decls = "\n".join(_generate_axis_decl(b, a) for a in AXES)
    code = _generate_single_code(b)
    body = SINGLE_HEADER.format(
        format=_define(f"{P}_FORMAT_VERSION", f"{FORMAT_VERSION}u", "layout of these sources"),
        rate=_define(f"{P}_RATE_HZ", f"{b.rate_hz}u"),
        ticks=_define(f"{P}_TICKS", f"{b.ticks[0]}u", "N = T * rate; tables hold N + 1 setpoints"),
        lsb_note=LSB_NOTE,
        placement=_generate_placement(b),
        unused=UNUSED.format(PREFIX=P) if ho else "",
        axes=decls,
        crc=_define(
            f"{P}_CRC32",
            f"0x{b.crc32:08x}u",
            "CRC-32 (zlib) of psi then l tables, little-endian bytes",
        ),
        inline=("\n" + code) if ho else "",
    )
    return body, None if ho else code


def _generate_axis_decl(b: Build, axis: str) -> str:
    a = b.axes[axis]
    template = AXIS_DECL_STATIC if b.header_only else AXIS_DECL
    return template.format(
        **_names(b, axis),
        ctype=_ctype(a),
        length=_define(f"{b.name.upper()}_{axis.upper()}_VEL_LEN", f"{b.ticks[0] + 1}u"),
        lsb=_generate_lsb(b, axis),
    )


def _generate_checks(b: Build) -> str:
    lines = "\n".join(CHECK_LINE.format(**_names(b, a)) for a in AXES)
    return CHECKS.format(prefix=b.name, lines=lines)


def _generate_table(b: Build, axis: str) -> str:
    a = b.axes[axis]
    ho = b.header_only
    unit = VELOCITY_UNIT[axis]
    entry = b.plan.entry
    target = int(a.target[0])
    return TABLE.format(
        **_names(b, axis),
        unit_int=unit.split("/")[0],
        lsb=c_float(a.lsb),
        length=b.ticks[0] + 1,
        rate=b.rate_hz,
        duration=entry.maneuver.duration,
        poly=_comment_lines(
            "c = {" + ", ".join(repr(float(c)) for c in entry.poly(axis)) + "}",
            " *   ",
            " *       ",
        ),
        moved=int(a.moved[0]),
        target=target,
        displacement=f"{target * a.lsb / b.rate_hz:.9g}",
        planned=f"{float(a.displacement[0]):.9g}",
        ctype=_ctype(a),
        storage="static " if ho else "",
        unused=f" {b.name.upper()}_UNUSED_" if ho else "",
        rows=_rows(a.tables[0], _ctype(a)),
    )


def _generate_helpers(b: Build) -> str:
    smooth = b.plan.smooth_ends
    return HELPERS.format(
        prefix=b.name,
        PREFIX=b.name.upper(),
        storage="static inline " if b.header_only else "static ",
        s_mul=b.s_mul[0],
        s_shift=S_SHIFT,
        w_mul=b.w_mul[0],
        w_mul_shift=W_MUL_SHIFT,
        w_text="tau^2 (1 - tau)^2" if smooth else "tau (1 - tau)",
        smooth=SMOOTH.format(prefix=b.name, w_shift=W_SHIFT) if smooth else "",
    )


def _generate_evaluator(b: Build, axis: str) -> str:
    a = b.axes[axis]
    ho = b.header_only
    coefs = a.coefficients[0]
    fields = {**_names(b, axis), "frac": a.frac_bits, "last": len(coefs) - 1, "cap": a.cap}
    return EVALUATOR.format(
        **fields,
        count=len(coefs),
        coefs=_rows(coefs, "int64_t", per_line=3, wrap=lambda s: f"INT64_C({s})"),
        storage="static inline " if ho else "",
        unused=f" {b.name.upper()}_UNUSED_" if ho else "",
        body=(EVALUATOR_BODY if a.cap is None else EVALUATOR_BODY_CAP).format(**fields),
    )


def _generate_single_code(b: Build) -> str:
    """The tables and the evaluator: the .c's body (or the header's, header-only)."""
    parts = [_generate_checks(b)]
    parts += [_generate_table(b, a) for a in AXES]
    parts.append(_generate_helpers(b))
    parts.append(
        EVAL_HELPER.format(
            prefix=b.name,
            PREFIX=b.name.upper(),
            storage="static inline " if b.header_only else "static ",
        )
    )
    parts += [_generate_evaluator(b, a) for a in AXES]
    return "\n".join(parts)


# --- a library ----------------------------------------------------------------------


def macro_key(key: str) -> str:
    return key.replace(".", "_").upper()


def _generate_library(b: Build) -> tuple[str, str]:
    """(header body, source body) of a library."""
    p, P = b.name, b.name.upper()
    storage_text = (
        "read from its table"
        if b.storage == "tables"
        else "from the integer coefficient form: 64-bit integers only, no division"
    )
    body = LIBRARY_HEADER.format(
        prefix=p,
        PREFIX=P,
        constants=_generate_constants(b),
        lsb_note=LSB_NOTE,
        lsbs="\n".join(_generate_lsb(b, a) for a in AXES),
        grid=_generate_grid(b),
        placement=_generate_placement(b),
        crc=_define(
            f"{P}_CRC32",
            f"0x{b.crc32:08x}u",
            "CRC-32 (zlib) of the psi then l arrays, little-endian bytes",
        ),
        vel_at_comment="/*\n"
        + _comment_lines(
            f"Setpoint of maneuver `index`, axis `axis` ({P}_AXIS_PSI or {P}_AXIS_L), tick"
            f" 0..N, in LSB of that axis ({storage_text}).  Exactly 0 at tick 0 and tick N;"
            " 0 after tick N, for a gap, and for an index or axis out of range."
        )
        + " */",
        blend_decl=_generate_blend_decl(b) if b.can_blend else "",
    )
    source = LIBRARY_BODY.format(
        checks=CHECKS.format(prefix=p, lines=""),
        durations=_generate_durations(b),
        planned=_generate_planned(b),
        arrays="\n".join(_generate_array(b, a) for a in AXES),
        arith=(ARITH_RSHIFT if b.storage == "tables" else ARITH).format(
            prefix=p, storage="static "
        ),
        locate=_generate_locate(b),
        axis_eval="\n".join(_generate_axis_eval(b, a) for a in AXES),
        sw=_generate_sw(b),
        api=_generate_api(b),
        blend=_generate_blend(b) if b.can_blend else "",
    )
    return body, source


def _generate_constants(b: Build) -> str:
    P = b.name.upper()
    ticks = b.ticks
    lines = [
        _define(f"{P}_FORMAT_VERSION", f"{LIBRARY_FORMAT_VERSION}u", "layout of these sources"),
        _define(f"{P}_COUNT", f"{b.count}u", "maneuvers (grid points), index 0..COUNT-1"),
        _define(
            f"{P}_PLANNED", f"{int(b.planned_mask.sum())}u", "of them planned; the rest are gaps"
        ),
        _define(f"{P}_RATE_HZ", f"{b.rate_hz}u", "setpoint ticks per second"),
    ]
    if len(ticks) == 1:
        lines.append(_define(f"{P}_TICKS", f"{ticks[0]}u", "N = T * rate of every maneuver"))
    lines.append(_define(f"{P}_TICKS_MAX", f"{max(ticks)}u", "largest N of the library"))
    lines += [
        _define(f"{P}_AXIS_PSI", "0u", MEANING["psi"]),
        _define(f"{P}_AXIS_L", "1u", MEANING["l"]),
    ]
    if b.storage == "coefficients":
        for a in AXES:
            k = b.axes[a].coefficients.shape[1]
            lines.append(_define(f"{P}_{a.upper()}_COEFFICIENTS", f"{k}u", "per maneuver"))
    return "\n".join(lines)


def _generate_grid(b: Build) -> str:
    P = b.name.upper()
    parts = [GRID_NOTE, _define(f"{P}_GRID_AXES", f"{len(b.grid)}u", "values varied")]
    for number, g in enumerate(b.grid):
        m = f"{P}_GRID_{macro_key(g.key)}"
        lines = [
            _define(m, f"{number}u", "its position in goal_u"),
            _define(f"{m}_STEPS", f"{g.steps}u"),
            _define(f"{m}_STRIDE", f"{g.stride}u"),
            _define(f"{m}_FROM_U", f"INT32_C({g.start_u})", g.micro_unit),
            _define(f"{m}_TO_U", f"INT32_C({g.stop_u})", g.micro_unit),
            _define(f"{m}_FROM", c_float32(g.start), g.unit),
            _define(f"{m}_TO", c_float32(g.stop), g.unit),
        ]
        parts.append(
            GRID_AXIS.format(
                number=number,
                key=g.key,
                unit=g.unit,
                steps=g.steps,
                start=repr(g.start),
                stop=repr(g.stop),
                lines="\n".join(lines),
            )
        )
    return "\n".join(parts)


def _generate_durations(b: Build) -> str:
    return DURATIONS.format(
        prefix=b.name,
        count=len(b.ticks),
        ticks=_rows(list(b.ticks), "int32_t", wrap=lambda s: f"{s}u"),
        s_mul=_rows(b.s_mul, "int64_t", per_line=3, wrap=lambda s: f"INT64_C({s})"),
        w_mul=_rows(b.w_mul, "int64_t", per_line=3, wrap=lambda s: f"UINT64_C({s})"),
    )


def _generate_planned(b: Build) -> str:
    planned, count = b.planned_mask, b.count
    data = [
        sum(1 << k for k in range(8) if 8 * i + k < count and planned[8 * i + k])
        for i in range((count + 7) // 8)
    ]
    return PLANNED.format(
        **_names(b), bytes=len(data), rows=_rows(data, "int32_t", wrap=lambda s: f"{s}u")
    )


def _entry_rows(values, ctype: str, per_line: int) -> str:
    wrap = (lambda s: f"INT64_C({s})") if ctype == "int64_t" else (lambda s: s)
    blocks = []
    for k, row in enumerate(values):
        body = _rows(row, ctype, per_line=per_line, wrap=wrap).strip()
        blocks.append(
            f"    {{{body}}}, /* {k} */" if "\n" not in body else f"    {{\n{body}\n    }},"
        )
    return "\n".join(blocks)


def _generate_array(b: Build, axis: str) -> str:
    from hopper_fw.compiler.manifest import full_rows

    a = b.axes[axis]
    if b.storage == "tables":
        return TABLE_ARRAY.format(
            **_names(b, axis),
            ctype=_ctype(a),
            err=f"{a.table_error_lsb:.3f}",
            rows=_entry_rows(full_rows(a.tables, b.planned_mask), _ctype(a), 16),
        )
    ctype = f"{a.coef_type}_t"
    return COEF_ARRAY.format(
        **_names(b, axis),
        frac=a.frac_bits,
        count=a.coefficients.shape[1],
        ctype=ctype,
        err=f"{a.max_error_lsb:.3f}",
        rows=_entry_rows(full_rows(a.coefficients, b.planned_mask), ctype, 16),
    )


def _generate_locate(b: Build) -> str:
    if len(b.ticks) == 1:
        dstep = "    (void)index;\n    return 0u;"
    else:
        dstep = f"    return (index / {b.duration_stride}u) % {len(b.ticks)}u;"
    return LOCATE.format(prefix=b.name, dstep=dstep)


def _generate_axis_eval(b: Build, axis: str) -> str:
    a = b.axes[axis]
    if b.storage == "tables":
        return AXIS_TABLE.format(prefix=b.name, axis=axis)
    k = a.coefficients.shape[1]
    fields = {"prefix": b.name, "frac1": a.frac_bits - 1, "cap": a.cap}
    return AXIS_COEF.format(
        prefix=b.name,
        axis=axis,
        ctype=f"{a.coef_type}_t",
        last=k - 1,
        frac=a.frac_bits,
        frac1=a.frac_bits - 1,
        result=(RESULT if a.cap is None else RESULT_CAP).format(**fields),
    )


def _generate_sw(b: Build) -> str:
    p = b.name
    return SW.format(
        prefix=p,
        s_shift=S_SHIFT,
        w_mul_shift=W_MUL_SHIFT,
        w_text="tau^2 (1 - tau)^2" if b.plan.smooth_ends else "tau (1 - tau)",
        smooth=f"    *w = {p}_rshift_round_(*w * *w, {W_SHIFT}u);\n" if b.plan.smooth_ends else "",
    )


def _generate_api(b: Build) -> str:
    P = b.name.upper()
    index_lines = "\n".join(
        INDEX_LINE.format(prefix=b.name, number=i, M=f"{P}_GRID_{macro_key(g.key)}")
        for i, g in enumerate(b.grid)
    )
    return API.format(**_names(b), index_lines=index_lines)


BLEND_COMMENT = (
    "Blending the maneuvers around a goal between grid points.  Every maneuver is"
    " u = w(tau) p(tau) with the same w, so the blend of the p coefficients of the"
    " 2^GRID_AXES corners of the goal's grid cell is exactly 0 at tick 0 and N, and psi(T),"
    " l(T) are the blend of the corners' goals.  The corners' weights are integers summing to"
    " exactly 2^16 (each within GRID_AXES/2 of its multilinear weight, Q16) and the weighted"
    " sum is rounded to the nearest: at every tick a blended setpoint is within 1 LSB + {slack}"
    " of the weighted corners' setpoints (so within 1 LSB of their sum rounded to the"
    " nearest; 1.5 LSB where a corner plays an axis' rate cap).  theta(T) is not linear in"
    " the controls: {theta}  {prefix}_blend() fills"
    " `out` once (at liftoff) and returns 0, or -1 (out plays 0) when a corner of the cell"
    " is a gap; {prefix}_blend_vel_at() then gives its setpoints (LSB)."
)

BLEND_DURATION_COMMENT = (
    "  The duration axis is not blended (N differs between durations): the goal's duration"
    " picks the nearest grid step (halves up, clamped), the cell is blended within that"
    " duration's slice (the corners across the duration axis have weight 0 and are never"
    " read), and the blend plays that duration's N: `out->dstep` and `out->ticks`."
)


def _generate_blend_decl(b: Build) -> str:
    from hopper_fw.compiler.blend import blended_axes, method, slack_lsb

    blend = b.blend
    if blend["max_theta_error"] is None:
        theta = "no cell has all its corners planned, no bound was measured."
    else:
        how = method(len(blended_axes(b.grid)))
        theta = (
            f"|theta(T) - blended goal theta| <= {blend['theta_bound']:.3e} rad,"
            f" {how} ({blend['cells']} cells, {blend['samples']} points;"
            f" largest {blend['max_theta_error']:.3e} rad, in cell {blend['worst_at']['cell']})."
        )
    slack = " and ".join(f"{slack_lsb(b.axes[a]):.2g} ({a})" for a in AXES)
    text = BLEND_COMMENT.format(prefix=b.name, slack=slack, theta=theta)
    if _has_duration(b):
        text += BLEND_DURATION_COMMENT
    members = BLEND_MEMBERS if _has_duration(b) else ""
    return BLEND_DECL.format(
        **_names(b), comment=_comment_lines(text, "/* ", " * ") + " */", members=members
    )


def _has_duration(b: Build) -> bool:
    """Whether a grid axis is the duration (the blend then picks its nearest step)."""
    from hopper_fw.compiler.blend import has_duration

    return has_duration(b.grid)


def _generate_blend(b: Build) -> str:
    p, d = b.name, _has_duration(b)
    return "\n" + BLEND.format(
        **_names(b),
        locals="    uint32_t dstep = 0u;\n" if d else "",
        reset="    out->dstep = 0u;\n    out->ticks = 0u;\n" if d else "",
        duration_case=BLEND_DURATION.format(**_names(b)) if d else "",
        record=f"    out->dstep = dstep;\n    out->ticks = {p}_ticks_[dstep];\n" if d else "",
        guard=f" || b->dstep >= {len(b.ticks)}u" if d else "",
        dstep="b->dstep" if d else "0u",
        dindex="b->dstep" if d else "0",
        lo=", ".join(f"INT32_C({g.start_u})" for g in b.grid),
        hi=", ".join(f"INT32_C({g.stop_u})" for g in b.grid),
        steps=", ".join(f"{g.steps}u" for g in b.grid),
        stride=", ".join(f"{g.stride}u" for g in b.grid),
    )
