"""C99 sources of the setpoint tables and the integer evaluator (after cantools' generator).

Module-level templates and one small ``_generate_*() -> str`` helper per
section; :func:`generate` returns the file contents and never writes.  No
timestamp anywhere: identical input gives byte-identical output.
"""

from __future__ import annotations

from decimal import Decimal

from hopper_fw import __version__
from hopper_fw.axes import VELOCITY_UNIT
from hopper_fw.compiler.quantize import S_SHIFT, W_MUL_SHIFT, W_SHIFT, AxisTable

MEANING = {"psi": "leg angle velocity u1 = dpsi/dt", "l": "leg extension velocity u2 = dl/dt"}

FORMAT_VERSION = 2
"""Version of the generated sources' layout; a .c checks it against its header."""
WIDTH = 100
"""Longest line of a generated comment (banner, table notes)."""
MACRO = 40
"""Macro names are padded to this width, so that values line up."""

BANNER = """\
/*
{lines}
 * DO NOT EDIT: regenerate with `hopper-fw compile` (or `hopper-fw build`).
 */
"""

HEADER = """\
{banner}#ifndef {guard}
#define {guard}

#include <stdint.h>

#ifdef __cplusplus
extern "C" {{
#endif

{format}
{rate}
{ticks}

{lsb_note}

/* Placement of the tables and coefficients: define {PREFIX}_TABLE_ATTRIBUTE before
 * including this header, e.g. as __attribute__((section(".flash_tables"))) (CMSIS-DSP's
 * ARM_DSP_TABLE_ATTRIBUTE idea); empty by default. */
#ifndef {PREFIX}_TABLE_ATTRIBUTE
#define {PREFIX}_TABLE_ATTRIBUTE
#endif
{unused}
{axes}
{crc}
{inline}
#ifdef __cplusplus
}}
#endif

#endif /* {guard} */
"""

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
    return {prefix}_vel_at_({prefix}_{axis}_p_, {last}u, {frac}u, tick);
}}
"""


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


class _Names:
    def __init__(self, name: str) -> None:
        self.prefix = name
        self.PREFIX = name.upper()
        self.guard = f"{self.PREFIX}_H"

    def of(self, axis: str) -> dict[str, str]:
        """The template fields that name ``axis``: prefix, PREFIX, axis, AXIS, meaning."""
        return {
            "prefix": self.prefix,
            "PREFIX": self.PREFIX,
            "axis": axis,
            "AXIS": axis.upper(),
            "meaning": MEANING[axis],
        }


def _ctype(axis: AxisTable) -> str:
    return f"{axis.fmt.type}_t"


def _generate_banner(file: str, meta: dict) -> str:
    lines = [
        _comment_lines(
            f"{file}: velocity setpoints of the two leg motors for the flight phase"
            f" of a one-legged hopping robot ({meta['description']})."
        ),
        " *",
        _comment_lines(
            f'Generated by hopper-fw {__version__} from profile "{meta["name"]}"'
            f" (sha256 {meta['profile_sha']}) and plan {meta['plan_sha']}."
        ),
    ]
    return BANNER.format(lines="\n".join(lines))


def _generate_axis_decl(n: _Names, axis: AxisTable, header_only: bool) -> str:
    template = AXIS_DECL_STATIC if header_only else AXIS_DECL
    macro = f"{n.PREFIX}_{axis.name.upper()}_VEL"
    unit = VELOCITY_UNIT[axis.name]
    return template.format(
        **n.of(axis.name),
        unit=unit,
        ctype=_ctype(axis),
        length=_define(f"{macro}_LEN", f"{len(axis.table)}u"),
        lsb=_define(
            f"{macro}_LSB", c_float32(axis.lsb), f"{unit} per LSB (exactly {c_float(axis.lsb)})"
        ),
    )


def _generate_checks(n: _Names, axes) -> str:
    lines = "\n".join(CHECK_LINE.format(**n.of(a.name)) for a in axes)
    return CHECKS.format(prefix=n.prefix, lines=lines)


def _generate_table(n: _Names, axis: AxisTable, meta: dict, header_only: bool) -> str:
    unit = VELOCITY_UNIT[axis.name]
    moved = axis.moved
    dt_disp = axis.target_sum * axis.lsb / meta["rate"]
    return TABLE.format(
        **n.of(axis.name),
        unit=unit,
        unit_int=unit.split("/")[0],
        lsb=c_float(axis.lsb),
        length=len(axis.table),
        rate=meta["rate"],
        duration=meta["duration"],
        poly=_comment_lines(
            "c = {" + ", ".join(repr(float(c)) for c in meta["poly"][axis.name]) + "}",
            " *   ",
            " *       ",
        ),
        moved=moved,
        target=axis.target_sum,
        displacement=f"{dt_disp:.9g}",
        planned=f"{axis.displacement:.9g}",
        ctype=_ctype(axis),
        storage="static " if header_only else "",
        unused=f" {n.PREFIX}_UNUSED_" if header_only else "",
        rows=_rows(axis.table, _ctype(axis)),
    )


def _generate_helpers(n: _Names, axes, header_only: bool) -> str:
    form = axes[0].form
    smooth = form.smooth
    return HELPERS.format(
        prefix=n.prefix,
        PREFIX=n.PREFIX,
        storage="static inline " if header_only else "static ",
        s_mul=form.s_mul,
        s_shift=S_SHIFT,
        w_mul=form.w_mul,
        w_mul_shift=W_MUL_SHIFT,
        w_text="tau^2 (1 - tau)^2" if smooth else "tau (1 - tau)",
        smooth=SMOOTH.format(prefix=n.prefix, w_shift=W_SHIFT) if smooth else "",
    )


def _generate_evaluator(n: _Names, axis: AxisTable, header_only: bool) -> str:
    form = axis.form
    return EVALUATOR.format(
        **n.of(axis.name),
        frac=form.frac_bits,
        count=len(form.coefficients),
        last=len(form.coefficients) - 1,
        coefs=_rows(form.coefficients, "int64_t", per_line=3, wrap=lambda s: f"INT64_C({s})"),
        storage="static inline " if header_only else "",
        unused=f" {n.PREFIX}_UNUSED_" if header_only else "",
    )


def _generate_body(n: _Names, axes, meta: dict, header_only: bool) -> str:
    parts = [_generate_checks(n, axes)]
    parts += [_generate_table(n, a, meta, header_only) for a in axes]
    parts.append(_generate_helpers(n, axes, header_only))
    parts.append(
        EVAL_HELPER.format(
            prefix=n.prefix, PREFIX=n.PREFIX, storage="static inline " if header_only else "static "
        )
    )
    parts += [_generate_evaluator(n, a, header_only) for a in axes]
    return "\n".join(parts)


def generate(
    name: str, axes: list[AxisTable], crc: int, meta: dict, header_only: bool = False
) -> dict[str, str]:
    """{file name: text} of the C sources: ``NAME.h`` and ``NAME.c`` (header only: ``NAME.h``).

    ``meta``: rate, duration, poly (axis -> poly_tau), and the banner's
    description, name, profile_sha, plan_sha.
    """
    n = _Names(name)
    decls = "\n".join(_generate_axis_decl(n, a, header_only) for a in axes)
    body = _generate_body(n, axes, meta, header_only) if header_only else ""
    header = HEADER.format(
        banner=_generate_banner(f"{name}.h", meta),
        guard=n.guard,
        PREFIX=n.PREFIX,
        format=_define(
            f"{n.PREFIX}_FORMAT_VERSION", f"{FORMAT_VERSION}u", "layout of these sources"
        ),
        rate=_define(f"{n.PREFIX}_RATE_HZ", f"{meta['rate']}u"),
        ticks=_define(
            f"{n.PREFIX}_TICKS",
            f"{len(axes[0].table) - 1}u",
            "N = T * rate; tables hold N + 1 setpoints",
        ),
        lsb_note=LSB_NOTE,
        axes=decls,
        crc=_define(
            f"{n.PREFIX}_CRC32",
            f"0x{crc:08x}u",
            "CRC-32 (zlib) of psi then l tables, little-endian bytes",
        ),
        unused=UNUSED.format(PREFIX=n.PREFIX) if header_only else "",
        inline=("\n" + body) if header_only else "",
    )
    files = {f"{name}.h": header}
    if not header_only:
        guard = SOURCE_GUARD.format(PREFIX=n.PREFIX, name=name, version=FORMAT_VERSION, crc=crc)
        files[f"{name}.c"] = SOURCE.format(
            banner=_generate_banner(f"{name}.c", meta),
            name=name,
            guard=guard,
            body=_generate_body(n, axes, meta, False),
        )
    return files
