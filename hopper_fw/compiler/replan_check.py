"""The generated re-plan run through real compilers: on the host (gcc) and on QEMU's
``mps2-an386`` (arm-none-eabi-gcc, hard float), for a list of liftoff states, each result
compared with the float32 mirror (:mod:`hopper_fw.compiler.replan`) bit for bit.

One C program for both: per state it calls ``NAME_replan`` and writes one line,
``R index status iterations residual-bits x-bits... e... hash-psi hash-l count``, the
floats as their IEEE bits, the hashes FNV-1a-64 over the played setpoints of ticks
0..N + 1 (``NAME_plan_vel_at``), ``count`` the SysTick counts of the call on the target
(0 on the host); then ``W`` with the deepest stack the calls used (bytes, the target's
painted stack; 0 on the host) and ``END``.
"""

from __future__ import annotations

import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopper_fw.compiler import replan as rp
from hopper_fw.compiler.target import FNV_OFFSET, FNV_PRIME, INSTRUCTIONS_PER_SYSTICK

MAIN = """\
#include <stdint.h>
#include "hopper_rt.h"
#include "{name}.h"
#include "{name}_replan.h"

static const float hopper_liftoff[{count}][3] = {{
{liftoff}
}};
static const float hopper_goal[{count}][3] = {{
{goal}
}};
static const uint32_t hopper_ticks[{count}] = {{
{ticks}
}};

static char *hopper_put_u(char *p, uint64_t v)
{{
    p = hopper_fmt_str(p, " ");
    return hopper_fmt_u64(p, v);
}}

static char *hopper_put_i(char *p, int64_t v)
{{
    p = hopper_fmt_str(p, " ");
    return hopper_fmt_i64(p, v);
}}

static uint32_t hopper_bits(float f)
{{
    union {{
        float f;
        uint32_t u;
    }} b;
    b.f = f;
    return b.u;
}}

static uint64_t hopper_hash(const {name}_plan_t *plan, uint32_t axis, uint32_t n)
{{
    uint64_t h = UINT64_C({offset});
    uint32_t tick;
    for (tick = 0u; tick <= n + 1u; tick++) {{
        h = (h ^ (uint64_t)(uint32_t){name}_plan_vel_at(plan, axis, tick)) * UINT64_C({prime});
    }}
    return h;
}}

int main(void)
{{
    static {name}_plan_t plan;
    static char line[1024];
    uint32_t i, a, j, deepest = 0u;
    for (i = 0u; i < {count}u; i++) {{
        uint32_t t0, t1, status, depth;
        char *p = line;
        depth = HOPPER_PAINT();
        HOPPER_SYST_START();
        t0 = HOPPER_SYST_NOW();
        status = {name}_replan(hopper_liftoff[i], hopper_ticks[i], hopper_goal[i], &plan);
        t1 = HOPPER_SYST_NOW();
        depth = HOPPER_DEPTH(depth);
        if (depth > deepest) {{
            deepest = depth;
        }}
        p = hopper_fmt_str(p, "R");
        p = hopper_put_u(p, i);
        p = hopper_put_u(p, status);
        p = hopper_put_u(p, plan.iterations);
        p = hopper_put_u(p, hopper_bits(plan.residual));
        for (a = 0u; a < 2u; a++) {{
            for (j = 0u; j < {PREFIX}_REPLAN_SIZE; j++) {{
                p = hopper_put_u(p, hopper_bits(plan.x[a][j]));
            }}
        }}
        for (a = 0u; a < 2u; a++) {{
            for (j = 0u; j < {PREFIX}_REPLAN_TERMS; j++) {{
                p = hopper_put_i(p, plan.e[a][j]);
            }}
        }}
        p = hopper_put_u(p, hopper_hash(&plan, 0u, hopper_ticks[i]));
        p = hopper_put_u(p, hopper_hash(&plan, 1u, hopper_ticks[i]));
        p = hopper_put_u(p, (t0 - t1) & 0x00FFFFFFu);
        (void)hopper_fmt_str(p, "\\n");
        hopper_puts(line);
    }}
    {{
        char *p = hopper_fmt_str(line, "W");
        p = hopper_put_u(p, deepest);
        (void)hopper_fmt_str(p, "\\nEND\\n");
        hopper_puts(line);
    }}
    return 0;
}}
"""

TARGET_PROBES = """\
/* SysTick at the processor clock; the stack below the caller painted, then scanned */
#define HOPPER_SYST_START() (HOPPER_SYST_RVR = 0x00FFFFFFu, HOPPER_SYST_CVR = 0u, \\
                             HOPPER_SYST_CSR = 5u)
#define HOPPER_SYST_NOW() HOPPER_SYST_CVR
#define HOPPER_PAINT_WORDS 4096u
static uint32_t hopper_paint(void)
{{
    uint32_t sp, i;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (i = 16u; i < HOPPER_PAINT_WORDS; i++) {{
        ((volatile uint32_t *)sp)[-(int32_t)i] = 0xC5C5C5C5u;
    }}
    return sp;
}}
static uint32_t hopper_depth(uint32_t sp)
{{
    uint32_t i = HOPPER_PAINT_WORDS;
    while (i > 16u && ((volatile uint32_t *)sp)[-(int32_t)(i - 1u)] == 0xC5C5C5C5u) {{
        i--;
    }}
    return 4u * i;
}}
#define HOPPER_PAINT() hopper_paint()
#define HOPPER_DEPTH(sp) hopper_depth(sp)
"""

HOST_RT = """\
/* The host's stand-in for the bare-metal runtime: stdout, no SysTick, no stack probe. */
#ifndef HOPPER_RT_H
#define HOPPER_RT_H
#include <stdint.h>
#include <stdio.h>
#define HOPPER_SYST_START() ((void)0)
#define HOPPER_SYST_NOW() 0u
#define HOPPER_PAINT() 0u
#define HOPPER_DEPTH(sp) ((void)(sp), 0u)
static void hopper_puts(const char *s)
{
    (void)fputs(s, stdout);
}
static char *hopper_fmt_u64(char *out, uint64_t v)
{
    return out + sprintf(out, "%llu", (unsigned long long)v);
}
static char *hopper_fmt_i64(char *out, int64_t v)
{
    return out + sprintf(out, "%lld", (long long)v);
}
static char *hopper_fmt_str(char *out, const char *s)
{
    return out + sprintf(out, "%s", s);
}
#endif
"""

HOST_FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion",
              "-Wdouble-promotion"]  # fmt: skip
TARGET_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2",
                "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wconversion",
                "-Wdouble-promotion", "-ffreestanding", "-nostdlib"]  # fmt: skip


@dataclass(frozen=True)
class CRun:
    """What one run of the program wrote: per state ``status``, ``iterations`` (S,),
    ``residual`` (S,) float32, ``x`` (S, 2, n) float32, ``e`` (S, 2, D) int64, ``hashes``
    (S, 2) uint64, ``instructions`` (S,) (SysTick counts times 40; 0 on the host), and
    the deepest ``stack`` (bytes; 0 on the host)."""

    status: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    x: np.ndarray
    e: np.ndarray
    hashes: np.ndarray
    instructions: np.ndarray
    stack: int


def _hex(v) -> str:
    return float(np.float32(v)).hex() + "f"


def main_source(name: str, liftoff, goal, ticks) -> str:
    rows = lambda a: ",\n".join("    {" + ", ".join(_hex(v) for v in r) + "}" for r in a)  # noqa: E731
    return MAIN.format(
        name=name,
        PREFIX=name.upper(),
        count=len(ticks),
        liftoff=rows(np.asarray(liftoff, dtype=np.float32)),
        goal=rows(np.asarray(goal, dtype=np.float32)),
        ticks=",\n".join(f"    {int(n)}u" for n in ticks),
        offset=FNV_OFFSET,
        prime=FNV_PRIME,
    )


def parse(text: str, size: int, terms: int) -> CRun:
    lines = text.splitlines()
    if not lines or lines[-1] != "END":
        raise RuntimeError("the re-plan program's output ended early")
    rows = [ln.split()[1:] for ln in lines if ln.startswith("R ")]
    stack = int(next(ln.split()[1] for ln in lines if ln.startswith("W ")))
    a = np.array([[int(v) for v in r] for r in rows], dtype=object)
    n2, d2 = 2 * size, 2 * terms
    u32 = lambda c: np.array(c.tolist(), dtype=np.uint32).view(np.float32)  # noqa: E731
    return CRun(
        status=a[:, 1].astype(np.int64),
        iterations=a[:, 2].astype(np.int64),
        residual=u32(a[:, 3]),
        x=u32(a[:, 4 : 4 + n2]).reshape(-1, 2, size),
        e=np.array(a[:, 4 + n2 : 4 + n2 + d2].tolist(), dtype=np.int64).reshape(-1, 2, terms),
        hashes=np.array(a[:, 4 + n2 + d2 : 6 + n2 + d2].tolist(), dtype=np.uint64),
        instructions=a[:, 6 + n2 + d2].astype(np.int64) * INSTRUCTIONS_PER_SYSTICK,
        stack=stack,
    )


def _compile(cmd: list[str]) -> None:
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        lines = res.stderr.strip().splitlines() or [f"{cmd[0]} failed"]
        raise RuntimeError(" ".join(lines[:2]))


def run_host(sources: dict[str, str], name: str, liftoff, goal, ticks, cc: str = "gcc") -> CRun:
    """Compiles ``sources`` (file name -> text: the library's and the re-plan's) with the
    program and runs it on the host."""
    with tempfile.TemporaryDirectory(prefix="hopper-replan-") as tmp:
        work = Path(tmp)
        for fname, text in sources.items():
            (work / fname).write_text(text)
        (work / "hopper_rt.h").write_text(HOST_RT)
        (work / "main.c").write_text(main_source(name, liftoff, goal, ticks))
        exe = work / "replan"
        objs = []
        for src in (f"{name}.c", f"{name}_replan.c"):
            obj = work / (src + ".o")
            _compile([cc, *HOST_FLAGS, "-c", "-I", str(work), str(work / src), "-o", str(obj)])
            objs.append(str(obj))
        _compile([cc, "-std=c99", "-O2", "-I", str(work), str(work / "main.c"), *objs,
                  "-o", str(exe)])  # fmt: skip
        out = subprocess.run([str(exe)], capture_output=True, text=True, timeout=600)
        if out.returncode != 0:
            raise RuntimeError(f"the re-plan program exited {out.returncode}")
        return parse(out.stdout, *_sizes(sources, name))


def run_target(sources: dict[str, str], name: str, liftoff, goal, ticks, flags=()) -> CRun:
    """The same on QEMU's mps2-an386 (Cortex-M4F, hard float), with SysTick's counts and
    the painted stack's depth; ``flags`` after the target's (e.g. -std=gnu99, whose
    default is to contract a * b + c)."""
    from hopper_fw.compiler.target import platform_files, run_qemu

    with tempfile.TemporaryDirectory(prefix="hopper-replan-target-") as tmp:
        work = Path(tmp)
        for fname, text in {**sources, **platform_files()}.items():
            (work / fname).write_text(text)
        main = main_source(name, liftoff, goal, ticks)
        main = main.replace(
            '#include "hopper_rt.h"\n', '#include "hopper_rt.h"\n' + TARGET_PROBES.format()
        )
        (work / "main.c").write_text(main)
        elf = work / "target.elf"
        _compile(["arm-none-eabi-gcc", *TARGET_FLAGS, *flags, "-I", str(work), "-T",
                  str(work / "mps2.ld"), str(work / "hopper_rt.c"), str(work / "main.c"),
                  str(work / f"{name}.c"), str(work / f"{name}_replan.c"), "-lgcc", "-o",
                  str(elf)])  # fmt: skip
        return parse(run_qemu(elf), *_sizes(sources, name))


def _sizes(sources: dict[str, str], name: str) -> tuple[int, int]:
    import re

    h = sources[f"{name}_replan.h"]
    size = int(re.search(r"_REPLAN_SIZE\s+(\d+)u", h).group(1))
    terms = int(re.search(r"_REPLAN_TERMS\s+(\d+)u", h).group(1))
    return size, terms


def mirror_hashes(e: np.ndarray, ticks) -> np.ndarray:
    """FNV-1a-64 of the played setpoints (ticks 0..N + 1) of every plan, (S, 2) uint64,
    as the program computes them."""
    out = np.zeros((len(ticks), 2), dtype=np.uint64)
    for i, n in enumerate(ticks):
        for a in range(2):
            v = rp.play_cumulative(e[i, a][None], rp.CUMULATIVE_FRAC, int(n))[0]
            h = FNV_OFFSET
            for val in [*v.tolist(), 0]:
                h = ((h ^ (val & 0xFFFFFFFF)) * FNV_PRIME) & 0xFFFFFFFFFFFFFFFF
            out[i, a] = h
    return out


def flash_bytes(sources: dict[str, str], name: str) -> int:
    """Bytes of flash (code and constants) of ``NAME_replan.c`` built for the Cortex-M4F
    (the target's flags, -c), from arm-none-eabi-size."""
    with tempfile.TemporaryDirectory(prefix="hopper-replan-size-") as tmp:
        work = Path(tmp)
        for fname, text in sources.items():
            (work / fname).write_text(text)
        obj = work / "replan.o"
        _compile(["arm-none-eabi-gcc", *TARGET_FLAGS, "-c", "-I", str(work),
                  str(work / f"{name}_replan.c"), "-o", str(obj)])  # fmt: skip
        out = subprocess.run(["arm-none-eabi-size", str(obj)], capture_output=True, text=True)
        text, data = (int(v) for v in out.stdout.splitlines()[1].split()[:2])
        return text + data
