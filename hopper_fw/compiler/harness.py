"""The host harness of ``verify``: the generated sources compiled with gcc into a program
that writes what the firmware would play, read back as numbers.

One program for both layouts.  For every maneuver (one in a single build) it writes its
planned flag and N, then every *stream* of it at every tick 0..N_max + 1 of both axes: a
single build has two (its table, 0 past N, and its ``vel_at``), a library one (its
``vel_at(index, axis, tick)``); then the LSB macros as float bits and, for a library,
``index_of`` of every grid point, the calls out of range and the blend.  Everything is
little-endian int32 on stdout.  The checks run on these values, not on Python's copy of
the numbers.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.errors import InputError

GCC_FLAGS = [
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-Wconversion",
    "-Wsign-conversion",
]

MAIN = """\
#include <stdio.h>
#include <string.h>
#include "{source}"

static void put(int32_t v)
{{
    uint32_t u = (uint32_t)v;
    unsigned char b[4];
    b[0] = (unsigned char)(u & 0xFFu);
    b[1] = (unsigned char)((u >> 8) & 0xFFu);
    b[2] = (unsigned char)((u >> 16) & 0xFFu);
    b[3] = (unsigned char)((u >> 24) & 0xFFu);
    (void)fwrite(b, 1, 4, stdout);
}}

static void put_float(float f)
{{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    put((int32_t)u);
}}
{put64}
{layout}
int main(void)
{{
    uint32_t index;
    uint32_t stream;
    uint32_t axis;
    uint32_t tick;
    put((int32_t)H_COUNT);
    put((int32_t)H_RATE);
    put((int32_t)H_CRC);
    put((int32_t)H_TICKS_MAX);
    put((int32_t)H_STREAMS);
    put_float({PREFIX}_PSI_VEL_LSB);
    put_float({PREFIX}_L_VEL_LSB);
    for (index = 0u; index < H_COUNT; index++) {{
        put((int32_t)h_planned(index));
        put((int32_t)h_ticks(index));
        for (stream = 0u; stream < H_STREAMS; stream++) {{
            for (axis = 0u; axis < 2u; axis++) {{
                for (tick = 0u; tick <= H_TICKS_MAX + 1u; tick++) {{
                    put(h_at(stream, index, axis, tick));
                }}
            }}
        }}
    }}
{coefficients}{extras}    return 0;
}}
"""

PUT64 = """
static void put64(int64_t v)
{
    uint64_t u = (uint64_t)v;
    put((int32_t)(uint32_t)(u & 0xFFFFFFFFu));
    put((int32_t)(uint32_t)(u >> 32));
}
"""

SINGLE_COEFFICIENTS = """\
    /* the coefficient arrays as the C holds them: per axis K, then K int64 */
    put((int32_t)(sizeof {prefix}_psi_p_ / sizeof {prefix}_psi_p_[0]));
    for (index = 0u; index < sizeof {prefix}_psi_p_ / sizeof {prefix}_psi_p_[0]; index++) {{
        put64({prefix}_psi_p_[index]);
    }}
    put((int32_t)(sizeof {prefix}_l_p_ / sizeof {prefix}_l_p_[0]));
    for (index = 0u; index < sizeof {prefix}_l_p_ / sizeof {prefix}_l_p_[0]; index++) {{
        put64({prefix}_l_p_[index]);
    }}
"""

LIBRARY_COEFFICIENTS = """\
    /* the coefficient arrays as the C holds them: per axis K, then COUNT x K int64 */
    put((int32_t){PREFIX}_PSI_COEFFICIENTS);
    for (index = 0u; index < {PREFIX}_COUNT; index++) {{
        for (tick = 0u; tick < {PREFIX}_PSI_COEFFICIENTS; tick++) {{
            put64((int64_t){prefix}_psi_p_[index][tick]);
        }}
    }}
    put((int32_t){PREFIX}_L_COEFFICIENTS);
    for (index = 0u; index < {PREFIX}_COUNT; index++) {{
        for (tick = 0u; tick < {PREFIX}_L_COEFFICIENTS; tick++) {{
            put64((int64_t){prefix}_l_p_[index][tick]);
        }}
    }}
"""

SINGLE_LAYOUT = """\
#define H_COUNT 1u
#define H_RATE {PREFIX}_RATE_HZ
#define H_CRC {PREFIX}_CRC32
#define H_TICKS_MAX {PREFIX}_TICKS
#define H_STREAMS 2u

static uint32_t h_planned(uint32_t index)
{{
    (void)index;
    return 1u;
}}

static uint32_t h_ticks(uint32_t index)
{{
    (void)index;
    return {PREFIX}_TICKS;
}}

/* stream 0: the table (0 past N); stream 1: the coefficient form */
static int32_t h_at(uint32_t stream, uint32_t index, uint32_t axis, uint32_t tick)
{{
    (void)index;
    if (stream == 0u) {{
        if (tick > {PREFIX}_TICKS) {{
            return 0;
        }}
        return axis == 0u ? (int32_t){prefix}_psi_vel[tick] : (int32_t){prefix}_l_vel[tick];
    }}
    return axis == 0u ? {prefix}_psi_vel_at(tick) : {prefix}_l_vel_at(tick);
}}
"""

LIBRARY_LAYOUT = """\
#define H_COUNT {PREFIX}_COUNT
#define H_RATE {PREFIX}_RATE_HZ
#define H_CRC {PREFIX}_CRC32
#define H_TICKS_MAX {PREFIX}_TICKS_MAX
#define H_STREAMS 1u

static uint32_t h_planned(uint32_t index)
{{
    return {prefix}_planned(index);
}}

static uint32_t h_ticks(uint32_t index)
{{
    return {prefix}_ticks(index);
}}

static int32_t h_at(uint32_t stream, uint32_t index, uint32_t axis, uint32_t tick)
{{
    (void)stream;
    return {prefix}_vel_at(index, axis, tick);
}}
"""

LIBRARY_EXTRAS = """\
    {{
        int32_t goal_u[{PREFIX}_GRID_AXES];
        for (index = 0u; index < {PREFIX}_COUNT; index++) {{
{grid_point}            put((int32_t){prefix}_index_of(goal_u));
        }}
    }}
    put({prefix}_vel_at({PREFIX}_COUNT, 0u, 1u));
    put({prefix}_vel_at(0u, 2u, 1u));
    put((int32_t){prefix}_ticks({PREFIX}_COUNT));
    put((int32_t){prefix}_planned({PREFIX}_COUNT));
{blend}"""

GRID_POINT = """\
            goal_u[{number}] = (int32_t)((int64_t){M}_FROM_U +
                ((int64_t)((index / {M}_STRIDE) % {M}_STEPS) *
                 ((int64_t){M}_TO_U - (int64_t){M}_FROM_U) + (int64_t)({M}_STEPS - 1u) / 2) /
                (int64_t)({M}_STEPS - 1u));
"""

BLEND = """\
    {{
        /* the blend at each point: its result, coefficients, and (first points) setpoints */
        static const int32_t points[{count}][{PREFIX}_GRID_AXES] = {{
{points}
        }};
        unsigned i;
        unsigned j;
        for (index = 0u; index < {count}u; index++) {{
            {prefix}_blend_t b;
            put({prefix}_blend(points[index], &b));
{blend_ticks}            for (i = 0u; i < {PREFIX}_PSI_COEFFICIENTS; i++) {{
                put(b.psi[i]);
            }}
            for (i = 0u; i < {PREFIX}_L_COEFFICIENTS; i++) {{
                put(b.l[i]);
            }}
            if (index < {full}u) {{
                for (j = 0u; j < 2u; j++) {{
                    for (tick = 0u; tick <= {PREFIX}_TICKS_MAX + 1u; tick++) {{
                        put({prefix}_blend_vel_at(&b, j, tick));
                    }}
                }}
            }}
        }}
    }}
"""
BLEND_FULL = 8
"""Cell centres whose blend's setpoints at every tick are checked (the rest: coefficients)."""
BLEND_RANDOM = 64
"""Random goals (fixed seed) whose blend's setpoints at every tick are checked."""


@dataclass(frozen=True)
class HarnessOutput:
    """What the compiled sources gave: the macros (count, rate, CRC, N_max, the LSB macros
    as floats), per maneuver its planned flag and N (count,), ``values`` (count, streams,
    2, N_max + 2) int64 at every tick of every stream and axis, the ``coefficients`` the C
    holds per axis ((rows, K) int64; none for a library of tables), and for a library
    ``index_of`` (count,), ``tail`` (the 4 calls out of range) and the ``blend`` words."""

    count: int
    rate: int
    crc: int
    n_max: int
    lsb: dict[str, float]
    planned: np.ndarray
    ticks: np.ndarray
    values: np.ndarray
    coefficients: dict[str, np.ndarray]
    index_of: np.ndarray | None
    tail: np.ndarray | None
    blend: np.ndarray | None


def blend_points(man) -> list[list[int]]:
    """Where verify checks the blend (micro-units): :data:`BLEND_RANDOM` random goals
    inside the grid (fixed seed; over every axis, a duration too: the blend takes its
    nearest value), every cell's centre (along a duration axis: at each value), then one
    point below and one above the grid (clamped)."""
    import itertools

    from hopper_fw.compiler.blend import DURATION, cell_shape

    rng = np.random.default_rng(19)
    out = [
        [int(rng.integers(g.start_u, g.stop_u + 1)) for g in man.grid] for _ in range(BLEND_RANDOM)
    ]
    for cell in itertools.product(*[range(n) for n in cell_shape(man.grid)]):
        out.append(
            [
                g.start_u + c * (g.stop_u - g.start_u) // (g.steps - 1)
                if g.key == DURATION
                else g.start_u + ((2 * c + 1) * (g.stop_u - g.start_u)) // (2 * (g.steps - 1))
                for g, c in zip(man.grid, cell, strict=True)
            ]
        )
    out.append([g.start_u - 1000 for g in man.grid])
    out.append([g.stop_u + 1000 for g in man.grid])
    return out


def harness_source(man) -> str:
    """The harness' C source for the build ``man`` (a BuildManifest)."""
    from hopper_fw.compiler.blend import has_duration
    from hopper_fw.compiler.cgen import macro_key

    # the harness includes the .c (not links it): its static coefficient arrays are visible
    source = f"{man.name}.h" if man.header_only else f"{man.name}.c"
    fields = {"name": man.name, "prefix": man.name, "PREFIX": man.name.upper(), "source": source}
    if not man.is_library:
        coefficients = SINGLE_COEFFICIENTS.format(**fields)
        layout = SINGLE_LAYOUT.format(**fields)
        return MAIN.format(
            **fields, layout=layout, coefficients=coefficients, extras="", put64=PUT64
        )
    points = "".join(
        GRID_POINT.format(number=i, M=f"{fields['PREFIX']}_GRID_{macro_key(g.key)}")
        for i, g in enumerate(man.grid)
    )
    blend = ""
    if man.blend["available"]:
        pts = blend_points(man)
        rows = ",\n".join(
            "            {" + ", ".join(f"INT32_C({v})" for v in p) + "}" for p in pts
        )
        full = min(BLEND_RANDOM + BLEND_FULL, len(pts))
        ticks = "            put((int32_t)b.ticks);\n" if has_duration(man.grid) else ""
        blend = BLEND.format(**fields, count=len(pts), full=full, points=rows, blend_ticks=ticks)
    extras = LIBRARY_EXTRAS.format(**fields, grid_point=points, blend=blend)
    stored = man.storage == "coefficients"
    coefficients = LIBRARY_COEFFICIENTS.format(**fields) if stored else ""
    layout = LIBRARY_LAYOUT.format(**fields)
    return MAIN.format(
        **fields, layout=layout, coefficients=coefficients, extras=extras, put64=PUT64 * stored
    )


def require_sources(man, compiler: str) -> None:
    """The compiler on PATH and the build's sources readable, or InputError (exit 2): an
    unreadable source is bad input, not a failed check."""
    if shutil.which(compiler) is None:
        raise InputError(f"verify needs {compiler} on PATH (Debian: apt-get install gcc)")
    for name in sources(man):
        try:
            (man.directory / name).read_bytes()
        except OSError as exc:
            raise InputError(f"{man.directory / name}: cannot read: {exc.strerror}") from None


def sources(man) -> list[str]:
    """The build's C files: NAME.h, and NAME.c unless header-only."""
    return [f"{man.name}.h"] + ([] if man.header_only else [f"{man.name}.c"])


def _check_compiler(compiler: str, tmp: Path) -> None:
    """Refuses a compiler that cannot build an empty program (a missing cc1 or libc
    headers): the environment is at fault (exit 2), not the build."""
    probe = tmp / "probe.c"
    probe.write_text("#include <stdint.h>\n#include <stdio.h>\nint main(void) { return 0; }\n")
    res = subprocess.run(
        [compiler, str(probe), "-o", str(tmp / "probe")], capture_output=True, text=True
    )
    if res.returncode != 0:
        first = (res.stderr.strip().splitlines() or ["failed"])[0]
        raise InputError(
            f"{compiler} does not build an empty C program ({first}); "
            f"install a working C compiler (Debian: apt-get install gcc libc6-dev)"
        )


def compiler_identity(compiler: str = "gcc") -> str:
    """The first line of ``compiler --version`` (e.g. 'gcc (Debian 12.2.0-14) 12.2.0')."""
    try:
        res = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return compiler
    return (res.stdout.strip().splitlines() or [compiler])[0]


def run_harness(man, compiler: str = "gcc") -> tuple[np.ndarray | None, str]:
    """Compiles and runs the harness: (its output as int32 words, or None, and the
    compiler's message)."""
    require_sources(man, compiler)
    with tempfile.TemporaryDirectory(prefix="hopper-verify-") as tmp:
        _check_compiler(compiler, Path(tmp))
        src = Path(tmp) / "harness.c"
        src.write_text(harness_source(man))
        exe = Path(tmp) / "harness"
        cmd = [compiler, *GCC_FLAGS, "-O1", "-I", str(man.directory), str(src)]
        res = subprocess.run([*cmd, "-o", str(exe)], capture_output=True, text=True)
        if res.returncode != 0:
            return None, (res.stderr.strip().splitlines() or ["compiler failed"])[0]
        out = subprocess.run([str(exe)], capture_output=True, timeout=600)
        if out.returncode != 0:
            return None, f"harness exited {out.returncode}"
        return np.frombuffer(out.stdout, dtype="<i4").astype(np.int64), " ".join(GCC_FLAGS)


def parse_harness(man, words: np.ndarray) -> HarnessOutput | None:
    """The harness' words as numbers; None when they do not have the build's shape."""
    if len(words) < 7:
        return None
    count, rate, crc, n_max, streams = (int(v) for v in words[:5])
    lsb = words[5:7].astype(np.uint32).view(np.float32).astype(float)
    if count != man.count or n_max != max(man.ticks) or streams not in (1, 2):
        return None
    per = 2 + streams * 2 * (n_max + 2)
    end = 7 + count * per
    body = words[7:end]
    if len(body) != count * per:
        return None
    body = body.reshape(count, per)
    coefficients, end = _coefficients(man, words, end)
    if coefficients is None:
        return None
    index_of = tail = blend = None
    if man.is_library:
        index_of, tail = words[end : end + count], words[end + count : end + count + 4]
        blend = words[end + count + 4 :]
    values = body[:, 2:].reshape(count, streams, 2, n_max + 2)
    return HarnessOutput(
        count,
        rate,
        crc & 0xFFFFFFFF,
        n_max,
        dict(zip(AXES, lsb.tolist(), strict=True)),
        body[:, 0],
        body[:, 1],
        values,
        coefficients,
        index_of,
        tail,
        blend,
    )


def _coefficients(man, words: np.ndarray, pos: int):
    """The coefficient arrays the harness read from the C, axis -> (rows, K) int64 (a
    single build's one row, a library's COUNT; none for a library of tables), and the
    position after them; (None, pos) when the words do not hold them."""
    out = {}
    if man.is_library and man.storage != "coefficients":
        return out, pos
    rows = man.count if man.is_library else 1
    for a in AXES:
        if pos >= len(words):
            return None, pos
        k = int(words[pos])
        pair = words[pos + 1 : pos + 1 + 2 * rows * k]
        if k < 1 or len(pair) != 2 * rows * k:
            return None, pos
        low, high = pair[0::2] & 0xFFFFFFFF, pair[1::2]
        out[a] = ((high << 32) | low).reshape(rows, k)
        pos += 1 + 2 * rows * k
    return out, pos
