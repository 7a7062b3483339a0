"""C99 sources of a maneuver library (after cantools' generator, as :mod:`cgen`).

Module-level templates, one small ``_generate_*() -> str`` helper per section;
:func:`generate_library` returns the file contents and never writes.  No
timestamp: identical input gives byte-identical output.
"""

from __future__ import annotations

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.compiler.cgen import (
    ARITH,
    ARITH_RSHIFT,
    LSB_NOTE,
    MEANING,
    _comment_lines,
    _define,
    _rows,
    c_float,
    c_float32,
)
from hopper_fw.compiler.manifest import full_rows
from hopper_fw.compiler.quantize import S_SHIFT, W_MUL_SHIFT, W_SHIFT

LIBRARY_FORMAT_VERSION = 1
"""Version of the generated library sources' layout; the .c checks it against its header."""

BANNER = """\
/*
{lines}
 * DO NOT EDIT: regenerate with `hopper-fw library` (or `hopper-fw build`).
 */
"""

HEADER = """\
{banner}#ifndef {guard}
#define {guard}

#include <stdint.h>

#ifdef __cplusplus
extern "C" {{
#endif

{constants}

{lsb_note}
{lsbs}

{grid}

/* Placement of the coefficient arrays: define {PREFIX}_TABLE_ATTRIBUTE before including
 * this header, e.g. as __attribute__((section(".flash_tables"))); empty by default. */
#ifndef {PREFIX}_TABLE_ATTRIBUTE
#define {PREFIX}_TABLE_ATTRIBUTE
#endif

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
{blend_decl}
#ifdef __cplusplus
}}
#endif

#endif /* {guard} */
"""

GRID_NOTE = """\
/* The grid, row-major: grid axis 0 varies slowest, and
 *   index = step_0 * STRIDE_0 + step_1 * STRIDE_1 + ...,  step_a in 0 .. STEPS_a - 1,
 * step_a = 0 at FROM and STEPS_a - 1 at TO, in equal steps.  _FROM_U and _TO_U are the ends
 * in micro-units (urad, um or us, rounded to integers); _FROM and _TO are floats (SI). */"""

GRID_AXIS = """\
/* grid axis {number}: {key} ({unit}), {steps} steps from {start} to {stop} */
{lines}"""

SOURCE = """\
{banner}#include "{name}.h"

/* This source and its header must come from the same build. */
#if !defined({PREFIX}_FORMAT_VERSION) || {PREFIX}_FORMAT_VERSION != {version}u
#error "{name}.h is not the header this {name}.c was generated with (format {version})"
#endif
#if {PREFIX}_CRC32 != 0x{crc:08x}u
#error "{name}.h is from another build than this {name}.c: regenerate both"
#endif

/* Compile-time checks, C99 style (a negative array size stops the build). */
typedef char {prefix}_check_int64_[(sizeof(int64_t) == 8u) ? 1 : -1];

{durations}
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
/* Blending the maneuvers around a goal between grid points.  Every maneuver is
 * u = w(tau) p(tau) with the same w, so the blend of the p coefficients of the 2^GRID_AXES
 * corners of the goal's grid cell (multilinear weights, Q16) is exactly 0 at tick 0 and N,
 * and psi(T), l(T) are the blend of the corners' goals.  theta(T) is not linear in the
 * controls: measured over all {cells} cells (centre and edge midpoints, {samples} points),
{bound}
 * {prefix}_blend() fills `out` once (at liftoff) and returns 0, or -1 (out plays 0) when a
 * corner of the cell is a gap; {prefix}_blend_vel_at() then gives its setpoints (LSB). */
typedef struct {{
    uint32_t ok;
    int32_t psi[{PREFIX}_PSI_COEFFICIENTS];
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
    uint64_t frac[{PREFIX}_GRID_AXES];
    int64_t psi[{PREFIX}_PSI_COEFFICIENTS];
    int64_t l[{PREFIX}_L_COEFFICIENTS];
    uint32_t a;
    uint32_t c;
    unsigned i;
    out->ok = 0u;
    for (i = 0u; i < {PREFIX}_PSI_COEFFICIENTS; i++) {{
        psi[i] = 0;
        out->psi[i] = 0;
    }}
    for (i = 0u; i < {PREFIX}_L_COEFFICIENTS; i++) {{
        l[i] = 0;
        out->l[i] = 0;
    }}
    for (a = 0u; a < {PREFIX}_GRID_AXES; a++) {{
        /* step and fraction (Q16) of the goal along grid axis a, clamped to the axis */
        int64_t lo = {prefix}_grid_lo_[a];
        int64_t hi = {prefix}_grid_hi_[a];
        int64_t x = goal_u[a] < lo ? lo : (goal_u[a] > hi ? hi : goal_u[a]);
        int64_t num = (x - lo) * (int64_t)({prefix}_grid_steps_[a] - 1u);
        uint64_t step = (uint64_t)(num / (hi - lo));
        frac[a] = ((uint64_t)(num % (hi - lo)) << 16) / (uint64_t)(hi - lo);
        if (step >= {prefix}_grid_steps_[a] - 1u) {{
            step = {prefix}_grid_steps_[a] - 2u;
            frac[a] = 65536u;
        }}
        base += (uint32_t)step * {prefix}_grid_stride_[a];
    }}
    for (c = 0u; c < (1u << {PREFIX}_GRID_AXES); c++) {{
        uint32_t index = base;
        uint64_t w = 65536u;
        for (a = 0u; a < {PREFIX}_GRID_AXES; a++) {{
            if ((c >> a) & 1u) {{
                index += {prefix}_grid_stride_[a];
                w = (w * frac[a] + 32768u) >> 16;
            }} else {{
                w = (w * (65536u - frac[a]) + 32768u) >> 16;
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
    out->ok = 1u;
    return 0;
}}

int32_t {prefix}_blend_vel_at(const {prefix}_blend_t *b, uint32_t axis, uint32_t tick)
{{
    int64_t s;
    int64_t w;
    if (b->ok == 0u || tick > {prefix}_ticks_[0]) {{
        return 0;
    }}
    {prefix}_sw_(0u, tick, &s, &w);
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

INDEX_LINE = """\
    index += {M}_STRIDE * {prefix}_grid_step_(goal_u[{number}],
        {M}_FROM_U,
        {M}_TO_U,
        {M}_STEPS);"""


def _macro_key(key: str) -> str:
    return key.replace(".", "_").upper()


def _generate_banner(file: str, meta: dict, count: int) -> str:
    lines = [
        _comment_lines(
            f"{file}: a library of {count} flight-phase maneuvers of a one-legged hopping"
            f" robot, velocity setpoints of its two leg motors ({meta['description']})."
        ),
        " *",
        _comment_lines(
            f'Generated by hopper-fw {__version__} from profile "{meta["name"]}"'
            f" (sha256 {meta['profile_sha']}) and library plan {meta['plan_sha']}."
        ),
    ]
    return BANNER.format(lines="\n".join(lines))


def _generate_constants(P: str, lib, planned, meta: dict) -> str:
    ticks = meta["ticks"]
    lines = [
        _define(f"{P}_FORMAT_VERSION", f"{LIBRARY_FORMAT_VERSION}u", "layout of these sources"),
        _define(f"{P}_COUNT", f"{lib.spec.count}u", "maneuvers (grid points), index 0..COUNT-1"),
        _define(f"{P}_PLANNED", f"{int(planned.sum())}u", "of them planned; the rest are gaps"),
        _define(f"{P}_RATE_HZ", f"{meta['rate']}u", "setpoint ticks per second"),
    ]
    if len(ticks) == 1:
        lines.append(_define(f"{P}_TICKS", f"{ticks[0]}u", "N = T * rate of every maneuver"))
    lines.append(_define(f"{P}_TICKS_MAX", f"{max(ticks)}u", "largest N of the library"))
    lines += [
        _define(f"{P}_AXIS_PSI", "0u", MEANING["psi"]),
        _define(f"{P}_AXIS_L", "1u", MEANING["l"]),
    ]
    if meta["storage"] == "coefficients":
        for a in AXES:
            k = meta["coefficients"][a]
            lines.append(_define(f"{P}_{a.upper()}_COEFFICIENTS", f"{k}u", "per maneuver"))
    return "\n".join(lines)


def _generate_lsbs(P: str, axes: dict) -> str:
    return "\n".join(
        _define(
            f"{P}_{a.upper()}_VEL_LSB",
            c_float32(axes[a].lsb),
            f"{VELOCITY_UNIT[a]} per LSB (exactly {c_float(axes[a].lsb)})",
        )
        for a in AXES
    )


def _generate_grid(P: str, grid: list[dict]) -> str:
    parts = [GRID_NOTE, _define(f"{P}_GRID_AXES", f"{len(grid)}u", "values varied")]
    for number, g in enumerate(grid):
        m = f"{P}_GRID_{_macro_key(g['key'])}"
        lines = [
            _define(m, f"{number}u", "its position in goal_u"),
            _define(f"{m}_STEPS", f"{g['steps']}u"),
            _define(f"{m}_STRIDE", f"{g['stride']}u"),
            _define(f"{m}_FROM_U", f"INT32_C({g['from_u']})", g["micro_unit"]),
            _define(f"{m}_TO_U", f"INT32_C({g['to_u']})", g["micro_unit"]),
            _define(f"{m}_FROM", c_float32(g["from"]), g["unit"]),
            _define(f"{m}_TO", c_float32(g["to"]), g["unit"]),
        ]
        parts.append(
            GRID_AXIS.format(
                number=number,
                key=g["key"],
                unit=g["unit"],
                steps=g["steps"],
                start=repr(g["from"]),
                stop=repr(g["to"]),
                lines="\n".join(lines),
            )
        )
    return "\n".join(parts)


def _generate_durations(p: str, meta: dict) -> str:
    n = len(meta["ticks"])
    return DURATIONS.format(
        prefix=p,
        count=n,
        ticks=_rows([t for t in meta["ticks"]], "int32_t", wrap=lambda s: f"{s}u"),
        s_mul=_rows(meta["s_mul"], "int64_t", per_line=3, wrap=lambda s: f"INT64_C({s})"),
        w_mul=_rows(meta["w_mul"], "int64_t", per_line=3, wrap=lambda s: f"UINT64_C({s})"),
    )


def _generate_planned(p: str, P: str, planned) -> str:
    count = len(planned)
    data = [
        sum(1 << b for b in range(8) if 8 * i + b < count and planned[8 * i + b])
        for i in range((count + 7) // 8)
    ]
    return PLANNED.format(
        prefix=p, PREFIX=P, bytes=len(data), rows=_rows(data, "int32_t", wrap=lambda s: f"{s}u")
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


def _generate_array(p: str, P: str, axis: str, a, planned, storage: str) -> str:
    err = f"{a.max_error_lsb:.3f}"
    if storage == "tables":
        ctype = f"{a.type}_t"
        return TABLE_ARRAY.format(
            prefix=p,
            PREFIX=P,
            axis=axis,
            meaning=MEANING[axis],
            unit=VELOCITY_UNIT[axis],
            ctype=ctype,
            err=err,
            rows=_entry_rows(full_rows(a.tables, planned), ctype, 16),
        )
    ctype = f"{a.coef_type}_t"
    return COEF_ARRAY.format(
        prefix=p,
        PREFIX=P,
        axis=axis,
        meaning=MEANING[axis],
        unit=VELOCITY_UNIT[axis],
        frac=a.frac_bits,
        count=a.coefficients.shape[1],
        ctype=ctype,
        err=err,
        rows=_entry_rows(full_rows(a.coefficients, planned), ctype, 16),
    )


def _generate_locate(p: str, meta: dict) -> str:
    if meta["d_steps"] == 1:
        dstep = "    (void)index;\n    return 0u;"
    else:
        dstep = f"    return (index / {meta['d_stride']}u) % {meta['d_steps']}u;"
    return LOCATE.format(prefix=p, dstep=dstep)


def _generate_axis_eval(p: str, axis: str, a, storage: str) -> str:
    if storage == "tables":
        return AXIS_TABLE.format(prefix=p, axis=axis)
    k = a.coefficients.shape[1]
    fields = {"prefix": p, "frac1": a.frac_bits - 1, "cap": a.cap}
    return AXIS_COEF.format(
        prefix=p,
        axis=axis,
        ctype=f"{a.coef_type}_t",
        last=k - 1,
        frac=a.frac_bits,
        frac1=a.frac_bits - 1,
        result=(RESULT if a.cap is None else RESULT_CAP).format(**fields),
    )


def _generate_sw(p: str, meta: dict) -> str:
    smooth = meta["smooth"]
    return SW.format(
        prefix=p,
        s_shift=S_SHIFT,
        w_mul_shift=W_MUL_SHIFT,
        w_text="tau^2 (1 - tau)^2" if smooth else "tau (1 - tau)",
        smooth=f"    *w = {p}_rshift_round_(*w * *w, {W_SHIFT}u);\n" if smooth else "",
    )


def _generate_api(p: str, P: str, grid: list[dict]) -> str:
    index_lines = "\n".join(
        INDEX_LINE.format(prefix=p, number=i, M=f"{P}_GRID_{_macro_key(g['key'])}")
        for i, g in enumerate(grid)
    )
    return API.format(prefix=p, PREFIX=P, index_lines=index_lines)


def can_blend(axes: dict, meta: dict) -> bool:
    """Blending is generated for coefficient storage, one duration, int32 coefficients."""
    return (
        meta["storage"] == "coefficients"
        and len(meta["ticks"]) == 1
        and all(a.coef_type == "int32" for a in axes.values())
    )


def _generate_blend_decl(p: str, P: str, meta: dict) -> str:
    b = meta["blend"]
    if b["max_theta_error"] is None:
        bound = " * no cell has four planned corners: no bound was measured."
    else:
        bound = (
            f" * max |theta(T) - blended goal theta| = {b['max_theta_error']:.3e} rad"
            f" (worst in cell {b['worst_at']['cell']})."
        )
    return BLEND_DECL.format(
        prefix=p, PREFIX=P, cells=b["cells"], samples=b["samples"], bound=bound
    )


def _generate_blend(p: str, P: str, grid: list[dict]) -> str:
    return "\n" + BLEND.format(
        prefix=p,
        PREFIX=P,
        lo=", ".join(f"INT32_C({g['from_u']})" for g in grid),
        hi=", ".join(f"INT32_C({g['to_u']})" for g in grid),
        steps=", ".join(f"{g['steps']}u" for g in grid),
        stride=", ".join(f"{g['stride']}u" for g in grid),
    )


def generate_library(name: str, lib, axes: dict, planned, meta: dict) -> dict[str, str]:
    """{file name: text}: ``NAME.h`` and ``NAME.c`` of the library.

    ``meta``: name, description, profile_sha, plan_sha, rate, ticks (per duration step),
    s_mul, w_mul, d_stride, d_steps, smooth, storage, crc, grid (per grid axis)."""
    from hopper_fw.compiler.library import grid_constants

    p, P = name, name.upper()
    grid = grid_constants(lib)
    storage = meta["storage"]
    blend = can_blend(axes, meta)
    storage_text = (
        "read from its table"
        if storage == "tables"
        else "from the integer coefficient form: 64-bit integers only, no division"
    )
    header = HEADER.format(
        banner=_generate_banner(f"{name}.h", meta, lib.spec.count),
        guard=f"{P}_H",
        prefix=p,
        PREFIX=P,
        constants=_generate_constants(P, lib, planned, meta),
        lsb_note=LSB_NOTE,
        lsbs=_generate_lsbs(P, axes),
        grid=_generate_grid(P, grid),
        crc=_define(
            f"{P}_CRC32",
            f"0x{meta['crc']:08x}u",
            "CRC-32 (zlib) of the psi then l arrays, little-endian bytes",
        ),
        vel_at_comment="/*\n"
        + _comment_lines(
            f"Setpoint of maneuver `index`, axis `axis` ({P}_AXIS_PSI or {P}_AXIS_L), tick"
            f" 0..N, in LSB of that axis ({storage_text}).  Exactly 0 at tick 0 and tick N;"
            " 0 after tick N, for a gap, and for an index or axis out of range."
        )
        + " */",
        blend_decl=_generate_blend_decl(p, P, meta) if blend else "",
    )
    source = SOURCE.format(
        banner=_generate_banner(f"{name}.c", meta, lib.spec.count),
        name=name,
        prefix=p,
        PREFIX=P,
        version=LIBRARY_FORMAT_VERSION,
        crc=meta["crc"],
        durations=_generate_durations(p, meta),
        planned=_generate_planned(p, P, planned),
        arrays="\n".join(_generate_array(p, P, a, axes[a], planned, storage) for a in AXES),
        arith=(ARITH_RSHIFT if storage == "tables" else ARITH).format(prefix=p, storage="static "),
        locate=_generate_locate(p, meta),
        axis_eval="\n".join(_generate_axis_eval(p, a, axes[a], storage) for a in AXES),
        sw=_generate_sw(p, meta),
        api=_generate_api(p, P, grid),
        blend=_generate_blend(p, P, grid) if blend else "",
    )
    return {f"{name}.h": header, f"{name}.c": source}
