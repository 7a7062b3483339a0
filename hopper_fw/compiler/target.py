"""The generated code run on an emulated Cortex-M4: QEMU's ``mps2-an386`` machine.

A bare-metal program (vector table, reset handler, semihosting for output; no C
library) is built with arm-none-eabi-gcc around the build's sources and a
harness, and run under ``qemu-system-arm -icount shift=0``.  For every maneuver
and axis the harness prints the setpoints' ends, their sum and an FNV-1a hash of
all of them (ticks 0..N + 1, int32 words); the host compares each with the
values it expects, bit for bit.  It also times the evaluator with SysTick: with
``-icount shift=0`` QEMU advances its clock by 1 ns per instruction, and SysTick
counts the 25 MHz processor clock, so 40 instructions per count (a loop without
the call is subtracted).

The platform (linker script, runtime, its header) is package data under
``hopper_fw/compiler/data/mps2``, also used by the firmware example in ``tools/firmware``.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

QEMU = "qemu-system-arm"
MACHINE = "mps2-an386"
INSTRUCTIONS_PER_SYSTICK = 40
"""-icount shift=0: 1 ns per instruction; SysTick at the 25 MHz processor clock."""
TARGET_FLAGS = [
    "-mcpu=cortex-m4",
    "-mthumb",
    "-mfloat-abi=soft",
    "-O2",
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-Wconversion",
    "-ffreestanding",
    "-nostdlib",
]
FNV_OFFSET = 0xCBF29CE484222325
FNV_PRIME = 0x100000001B3

COMMON = """\
#include "hopper_rt.h"
#include "{name}.h"

static volatile int32_t hopper_sink;

/* M/A lines: per maneuver, then per axis: v(0) v(N) v(N + 1) sum FNV-1a-64 (ticks 0..N + 1) */
static void hopper_axis_line(uint32_t axis, uint32_t n,
                             int32_t (*at)(uint32_t, uint32_t, uint32_t), uint32_t index)
{{
    char line[160];
    char *p = line;
    uint64_t h = UINT64_C({offset});
    int64_t sum = 0;
    int32_t first = 0, last = 0, after = 0;
    uint32_t tick;
    for (tick = 0u; tick <= n + 1u; tick++) {{
        int32_t v = at(index, axis, tick);
        if (tick == 0u) {{
            first = v;
        }}
        if (tick == n) {{
            last = v;
        }}
        if (tick == n + 1u) {{
            after = v;
        }}
        sum += v;
        h = (h ^ (uint64_t)(uint32_t)v) * UINT64_C({prime});
    }}
    p = hopper_fmt_str(p, "A ");
    p = hopper_fmt_u64(p, axis);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_i64(p, first);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_i64(p, last);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_i64(p, after);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_i64(p, sum);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_u64(p, h);
    (void)hopper_fmt_str(p, "\\n");
    hopper_puts(line);
}}

/* I line: SysTick counts of `calls` evaluator calls and of the same loop without them */
static void hopper_time(int32_t (*at)(uint32_t, uint32_t, uint32_t), uint32_t index, uint32_t n)
{{
    char line[96];
    char *p = line;
    uint32_t t0, t1, t2, tick;
    HOPPER_SYST_RVR = 0x00FFFFFFu;
    HOPPER_SYST_CVR = 0u;
    HOPPER_SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
    t0 = HOPPER_SYST_CVR;
    for (tick = 0u; tick <= n; tick++) {{
        hopper_sink = at(index, 0u, tick);
    }}
    t1 = HOPPER_SYST_CVR;
    for (tick = 0u; tick <= n; tick++) {{
        hopper_sink = (int32_t)tick;
    }}
    t2 = HOPPER_SYST_CVR;
    HOPPER_SYST_CSR = 0u;
    p = hopper_fmt_str(p, "I ");
    p = hopper_fmt_u64(p, n + 1u);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_u64(p, (t0 - t1) & 0x00FFFFFFu);
    p = hopper_fmt_str(p, " ");
    p = hopper_fmt_u64(p, (t1 - t2) & 0x00FFFFFFu);
    (void)hopper_fmt_str(p, "\\n");
    hopper_puts(line);
}}
"""

LIBRARY_MAIN = """\
static int32_t hopper_at(uint32_t index, uint32_t axis, uint32_t tick)
{{
    return {prefix}_vel_at(index, axis, tick);
}}

int main(void)
{{
    uint32_t index;
    char line[64];
    for (index = 0u; index < {PREFIX}_COUNT; index++) {{
        char *p = line;
        uint32_t n = {prefix}_ticks(index);
        p = hopper_fmt_str(p, "M ");
        p = hopper_fmt_u64(p, index);
        p = hopper_fmt_str(p, " ");
        p = hopper_fmt_u64(p, {prefix}_planned(index));
        p = hopper_fmt_str(p, " ");
        p = hopper_fmt_u64(p, n);
        (void)hopper_fmt_str(p, "\\n");
        hopper_puts(line);
        hopper_axis_line(0u, n, hopper_at, index);
        hopper_axis_line(1u, n, hopper_at, index);
    }}
    hopper_time(hopper_at, {timed}u, {prefix}_ticks({timed}u));
    hopper_puts("END\\n");
    return 0;
}}
"""

SINGLE_MAIN = """\
/* axis 0, 1: the coefficient form (vel_at); axis 2, 3: the tables (0 past N) */
static int32_t hopper_at(uint32_t index, uint32_t axis, uint32_t tick)
{{
    (void)index;
    switch (axis) {{
    case 0u:
        return {prefix}_psi_vel_at(tick);
    case 1u:
        return {prefix}_l_vel_at(tick);
    case 2u:
        return (tick <= {PREFIX}_TICKS) ? (int32_t){prefix}_psi_vel[tick] : 0;
    default:
        return (tick <= {PREFIX}_TICKS) ? (int32_t){prefix}_l_vel[tick] : 0;
    }}
}}

int main(void)
{{
    char line[48];
    char *p = hopper_fmt_str(line, "M 0 1 ");
    p = hopper_fmt_u64(p, {PREFIX}_TICKS);
    (void)hopper_fmt_str(p, "\\n");
    hopper_puts(line);
    hopper_axis_line(0u, {PREFIX}_TICKS, hopper_at, 0u);
    hopper_axis_line(1u, {PREFIX}_TICKS, hopper_at, 0u);
    hopper_axis_line(2u, {PREFIX}_TICKS, hopper_at, 0u);
    hopper_axis_line(3u, {PREFIX}_TICKS, hopper_at, 0u);
    hopper_time(hopper_at, 0u, {PREFIX}_TICKS);
    hopper_puts("END\\n");
    return 0;
}}
"""


@dataclass(frozen=True)
class TargetRun:
    """What the target printed: per maneuver (planned, N) and per axis (v0, vN, vN1, sum,
    hash); ``instructions_per_call`` from SysTick under -icount."""

    maneuvers: dict[int, tuple[int, int]]
    axes: dict[tuple[int, int], tuple[int, int, int, int, int]]
    instructions_per_call: float
    qemu: str


def qemu_available() -> bool:
    return shutil.which(QEMU) is not None and shutil.which("arm-none-eabi-gcc") is not None


def qemu_identity() -> str:
    res = subprocess.run([QEMU, "--version"], capture_output=True, text=True, timeout=60)
    return (res.stdout.strip().splitlines() or [QEMU])[0]


PLATFORM = ("mps2.ld", "hopper_rt.c", "hopper_rt.h")


def platform_dir() -> Path:
    """The directory of the bare-metal platform files (package data)."""
    return Path(__file__).parent / "data" / "mps2"


def platform_files() -> dict[str, str]:
    """The bare-metal platform: linker script, runtime source and header."""
    return {name: (platform_dir() / name).read_text() for name in PLATFORM}


def build_elf(sources: list[Path], include: list[Path], workdir: Path) -> Path:
    """Links ``sources`` with the platform into ``workdir/target.elf``; RuntimeError with
    the compiler's first line on failure."""
    for name, text in platform_files().items():
        (workdir / name).write_text(text)
    elf = workdir / "target.elf"
    cmd = [
        "arm-none-eabi-gcc",
        *TARGET_FLAGS,
        "-I",
        str(workdir),
        *[f"-I{d}" for d in include],
        "-T",
        str(workdir / "mps2.ld"),
        str(workdir / "hopper_rt.c"),
        *map(str, sources),
        "-lgcc",
        "-o",
        str(elf),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError((res.stderr.strip().splitlines() or ["arm-none-eabi-gcc failed"])[0])
    return elf


def run_qemu(elf: Path, timeout: float = 600.0) -> str:
    """Runs ``elf`` on mps2-an386 (-icount shift=0) and returns what it wrote through
    semihosting (to a file chardev).  RuntimeError when it does not exit with status 0."""
    out = elf.with_suffix(".out")
    cmd = [
        QEMU, "-M", MACHINE, "-cpu", "cortex-m4", "-nographic", "-monitor", "none",
        "-serial", "none", "-chardev", f"file,id=semihost,path={out}",
        "-semihosting-config", "enable=on,target=native,chardev=semihost",
        "-icount", "shift=0", "-kernel", str(elf),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    text = out.read_text() if out.exists() else ""
    if res.returncode != 0:
        tail = (text + res.stderr).strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"{MACHINE} run exited {res.returncode}: {tail[0]}")
    return text


def _parse(out: str, qemu: str) -> TargetRun:
    maneuvers, axes, ipc, current = {}, {}, float("nan"), -1
    if not out.rstrip().endswith("END"):
        raise RuntimeError("the target's output ended early")
    for line in out.splitlines():
        f = line.split()
        if f[0] == "M":
            current = int(f[1])
            maneuvers[current] = (int(f[2]), int(f[3]))
        elif f[0] == "A":
            axes[(current, int(f[1]))] = tuple(int(v) for v in f[2:7])
        elif f[0] == "I":
            calls, with_call, without = (int(v) for v in f[1:4])
            ipc = (with_call - without) * INSTRUCTIONS_PER_SYSTICK / calls
    return TargetRun(maneuvers, axes, ipc, qemu)


def run_on_target(name: str, directory: Path, library: bool, timed: int = 0) -> TargetRun:
    """Builds and runs the target harness on a build's sources (a library's, or a single
    build's .c); raises FileNotFoundError without QEMU or the toolchain."""
    if not qemu_available():
        raise FileNotFoundError(
            f"{QEMU} (Debian: qemu-system-arm) or arm-none-eabi-gcc is not installed"
        )
    fields = {
        "name": name,
        "prefix": name,
        "PREFIX": name.upper(),
        "offset": FNV_OFFSET,
        "prime": FNV_PRIME,
    }
    main = (LIBRARY_MAIN if library else SINGLE_MAIN).format(**fields, timed=timed)
    with tempfile.TemporaryDirectory(prefix="hopper-target-") as tmp:
        work = Path(tmp)
        harness = work / "target_main.c"
        harness.write_text(COMMON.format(**fields) + "\n" + main)
        elf = build_elf([harness, directory / f"{name}.c"], [directory], work)
        return _parse(run_qemu(elf), qemu_identity())


def fnv_hashes(values: np.ndarray) -> np.ndarray:
    """FNV-1a-64 over the int32 words of each row of ``values`` (M, L), as the target
    computes it; (M,) uint64."""
    v = np.asarray(values, dtype=np.int64).astype(np.uint32).astype(np.uint64)
    h = np.full(v.shape[0], FNV_OFFSET, dtype=np.uint64)
    prime = np.uint64(FNV_PRIME)
    for j in range(v.shape[1]):
        h = (h ^ v[:, j]) * prime
    return h


def expected_line(values: np.ndarray, n: int) -> tuple[int, int, int, int, int]:
    """(v0, vN, vN1, sum, hash) of one axis' setpoints ``values`` (ticks 0..N + 1)."""
    return (
        int(values[0]),
        int(values[n]),
        int(values[n + 1]),
        int(values.sum()),
        int(fnv_hashes(values[None, :])[0]),
    )


def check_on_target(report, name: str, directory: Path, library: bool, expected: dict) -> None:
    """Runs the build on mps2-an386 and adds one check: every (maneuver, axis) line the
    target printed equals ``expected[(maneuver, axis)]`` (see :func:`expected_line`), with
    exact zero ends; a note instead when QEMU or the toolchain is missing."""
    try:
        run = run_on_target(name, directory, library)
    except FileNotFoundError as exc:
        report.notes.append(f"on-target check not run: {exc}")
        return
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        report.add(f"runs on an emulated Cortex-M4 ({MACHINE})", False, str(exc))
        return
    wrong = sorted(key for key, line in expected.items() if run.axes.get(key) != line)
    ends = sorted(key for key, line in run.axes.items() if line[0] != 0 or line[1] != 0)
    report.figures["target"] = {
        "machine": MACHINE,
        "qemu": run.qemu,
        "instructions_per_vel_at": round(run.instructions_per_call, 1),
    }
    first = f"; first: maneuver {wrong[0][0]} axis {wrong[0][1]}" if wrong else ""
    report.add(
        f"runs on an emulated Cortex-M4 ({MACHINE})",
        not wrong and not ends and len(run.axes) == len(expected),
        f"{len(expected) - len(wrong)} of {len(expected)} (maneuver, axis) sums and FNV-1a"
        f" hashes as expected, ends exactly 0{first}; {run.instructions_per_call:.0f}"
        f" instructions per vel_at (QEMU -icount, SysTick)",
    )
