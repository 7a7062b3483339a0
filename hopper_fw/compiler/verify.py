"""``hopper-fw verify``: checks what firmware will link, through the C compiler.

A small host harness is compiled with gcc against the generated sources; it
prints every table entry, every value of the coefficient form and the
macros as the compiler sees them.  The checks run on those printed values,
not on Python's copy of the numbers.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES
from hopper_fw.compiler.manifest import Manifest, read_manifest, source_mismatches, table_crc32
from hopper_fw.compiler.toolchain import cortex_m4_sizes
from hopper_fw.errors import InputError
from hopper_fw.model import STATE_NAMES, Robot
from hopper_fw.planner.planfile import PlanSet

GCC_FLAGS = [
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-Wconversion",
    "-Wsign-conversion",
]
THETA_TOLERANCE = 1e-5
"""Largest |theta_zoh(T) - theta_goal| (rad) verify accepts."""

HARNESS = """\
#include <stdio.h>
#include "{name}.h"

int main(void)
{{
    unsigned long k;
    printf("CRC32 %lu\\n", (unsigned long){PREFIX}_CRC32);
    printf("RATE %lu TICKS %lu\\n", (unsigned long){PREFIX}_RATE_HZ,
           (unsigned long){PREFIX}_TICKS);
{axes}    return 0;
}}
"""

HARNESS_AXIS = """\
    printf("AXIS {axis} %lu %.17g\\n", (unsigned long){PREFIX}_{AXIS}_VEL_LEN, \
(double){PREFIX}_{AXIS}_VEL_LSB);
    for (k = 0; k < {PREFIX}_{AXIS}_VEL_LEN; k++) {{
        printf("%ld %ld\\n", (long){prefix}_{axis}_vel[k],
               (long){prefix}_{axis}_vel_at((uint32_t)k));
    }}
    printf("AFTER %ld\\n", (long){prefix}_{axis}_vel_at((uint32_t)({PREFIX}_TICKS + 1u)));
"""


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str


@dataclass
class VerifyReport:
    """The checks run on a build, in order; ``figures`` holds the measured numbers."""

    build: str
    checks: list[Check] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    manifest: Manifest | None = None
    compiler: str = ""
    """The host compiler's identification (``gcc --version``, first line)."""
    theta_tolerance: float = THETA_TOLERANCE

    def add(self, name: str, passed: bool, detail: str) -> None:
        self.checks.append(Check(name, bool(passed), detail))

    @property
    def ok(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[str]:
        return [c.name for c in self.checks if not c.passed]

    def record(self) -> dict:
        """What the manifest keeps of a passed verification (no dates: reproducible)."""
        if not self.ok:
            raise ValueError("only a passed verification is recorded")
        return {
            "tool": f"hopper-fw {__version__} verify",
            "compiler": self.compiler,
            "flags": " ".join(GCC_FLAGS),
            "checks": [c.name for c in self.checks],
            "theta_tolerance": self.theta_tolerance,
            "theta_error": self.figures.get("theta_error"),
            "flash": self.figures.get("flash"),
            "target": self.figures.get("target"),
        }


def _harness_source(man: Manifest) -> str:
    prefix, PREFIX = man.name, man.name.upper()
    axes = "".join(
        HARNESS_AXIS.format(prefix=prefix, PREFIX=PREFIX, axis=a, AXIS=a.upper()) for a in AXES
    )
    return HARNESS.format(name=man.name, PREFIX=PREFIX, axes=axes)


def run_harness(man: Manifest, compiler: str = "gcc") -> tuple[str | None, str]:
    """Compiles and runs the harness; (its output, or None, and the compiler's message)."""
    require_sources(man, compiler)
    with tempfile.TemporaryDirectory(prefix="hopper-verify-") as tmp:
        _check_compiler(compiler, Path(tmp))
        src = Path(tmp) / "harness.c"
        src.write_text(_harness_source(man))
        sources = [str(src)]
        if not man.header_only:
            sources.append(str(man.directory / f"{man.name}.c"))
        exe = Path(tmp) / "harness"
        cmd = [compiler, *GCC_FLAGS, "-I", str(man.directory), *sources, "-o", str(exe)]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            return None, (res.stderr.strip().splitlines() or ["compiler failed"])[0]
        out = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
        if out.returncode != 0:
            return None, f"harness exited {out.returncode}"
        return out.stdout, " ".join(GCC_FLAGS)


def require_sources(man, compiler: str) -> None:
    """The compiler on PATH and the build's sources readable, or InputError (exit 2): an
    unreadable source is bad input, not a failed check."""
    if shutil.which(compiler) is None:
        raise InputError(f"verify needs {compiler} on PATH (Debian: apt-get install gcc)")
    for name in [f"{man.name}.h"] + ([] if man.header_only else [f"{man.name}.c"]):
        try:
            (man.directory / name).read_bytes()
        except OSError as exc:
            raise InputError(f"{man.directory / name}: cannot read: {exc.strerror}") from None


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


def parse_harness(output: str) -> dict:
    """The harness' output as numbers: crc, rate, ticks, and per axis lsb (the macro),
    table and form (the coefficient form at every tick), shapes (N + 1,), int64."""
    lines = output.splitlines()
    crc = int(lines[0].split()[1])
    parts = lines[1].split()
    data = {"crc": crc, "rate": int(parts[1]), "ticks": int(parts[3]), "axes": {}}
    i = 2
    while i < len(lines):
        head = lines[i].split()
        name, length, lsb = head[1], int(head[2]), float(head[3])
        rows = np.array(
            [[int(v) for v in row.split()] for row in lines[i + 1 : i + 1 + length]], dtype=np.int64
        )
        after = int(lines[i + 1 + length].split()[1])
        data["axes"][name] = {"lsb": lsb, "table": rows[:, 0], "form": rows[:, 1], "after": after}
        i += length + 2
    return data


def zoh_final_state(robot: Robot, start, u1: np.ndarray, u2: np.ndarray, dt: float) -> np.ndarray:
    """q(T) when u1, u2 (SI, shape (N,)) are each held for dt (exact per tick up to ~1e-16)."""
    l_start = start[1] + np.concatenate([[0.0], np.cumsum(u2 * dt)])[:-1]
    x, w = np.polynomial.legendre.leggauss(4)
    frac = 0.5 * (x + 1.0) * dt  # nodes inside a tick
    l_nodes = l_start[:, None] + u2[:, None] * frac[None, :]
    k_int = (robot.k(l_nodes) @ (0.5 * w)) * dt  # integral of k(l) over each tick
    return np.array(
        [start[0] + np.sum(u1) * dt, start[1] + np.sum(u2) * dt, start[2] - np.sum(k_int * u1)]
    )


def _cortex_m4(man: Manifest, report: VerifyReport) -> None:
    """Cross-compiles for a Cortex-M4 when the toolchain is there; flash per table."""
    src = man.directory / (f"{man.name}.h" if man.header_only else f"{man.name}.c")
    if man.header_only:
        report.notes.append("Cortex-M4 size: header-only build, measured where it is included")
        return
    try:
        sizes = cortex_m4_sizes(src, man.directory)
    except FileNotFoundError as exc:
        report.notes.append(f"Cortex-M4 build not run: {exc}")
        return
    except RuntimeError as exc:
        report.add("builds warning-free for Cortex-M4", False, str(exc).splitlines()[0])
        return
    tables = {a: sizes.get(f".rodata.{man.name}_{a}_vel", 0) for a in AXES}
    code = sum(v for k, v in sizes.items() if k.startswith(".text"))
    coef = sum(v for k, v in sizes.items() if k.startswith(".rodata.") and k.endswith("_p_"))
    report.figures["flash"] = {**tables, "evaluator_code": code, "coefficients": coef}
    report.add(
        "builds warning-free for Cortex-M4",
        True,
        "flash: "
        + ", ".join(f"{a} table {n} B" for a, n in tables.items())
        + f", coefficient form {code} B code + {coef} B constants",
    )


def check_sources(report: VerifyReport, man) -> None:
    """The build's files as its manifest's hashes record them (single build or library)."""
    edited = source_mismatches(man)
    report.add(
        "sources match the manifest's hashes",
        not edited,
        "all files as the build wrote them"
        if not edited
        else "changed since the build: " + ", ".join(edited),
    )


def verify_build(
    build_dir: str | Path, plan: PlanSet | None = None, theta_tolerance: float = THETA_TOLERANCE
) -> VerifyReport:
    """Runs every check on a build directory; bad input raises InputError (exit 2)."""
    man = read_manifest(build_dir)
    report = VerifyReport(str(build_dir), manifest=man, theta_tolerance=theta_tolerance)
    for fn in [f"{man.name}.h"] + ([] if man.header_only else [f"{man.name}.c"]):
        if not (man.directory / fn).is_file():
            raise InputError(f"{build_dir}: {fn} is missing")
    check_sources(report, man)
    if plan is not None:
        report.add(
            "plan matches build",
            plan.checksum == man.plan_checksum,
            f"plan {plan.checksum[:19]}..., build made from {man.plan_checksum[:19]}...",
        )
    output, message = run_harness(man)
    report.compiler = compiler_identity()
    report.add("harness compiles warning-free (gcc)", output is not None, message)
    if output is None:
        return report
    got = parse_harness(output)
    report.add(
        "ticks and rate",
        got["ticks"] == man.ticks and got["rate"] == man.rate_hz,
        f"N = {got['ticks']}, {got['rate']} Hz",
    )
    crc = table_crc32([(got["axes"][a]["table"], man.axes[a].type) for a in AXES])
    report.add(
        "CRC32 macro matches table bytes",
        crc == got["crc"] == man.crc32,
        f"macro 0x{got['crc']:08x}, tables 0x{crc:08x}, manifest 0x{man.crc32:08x}",
    )
    doc = man.document
    start = np.array([doc["start"][k] for k in STATE_NAMES])
    goal = (
        plan.base.goal.as_array()
        if plan is not None
        else np.array([doc["goal"][k] for k in STATE_NAMES])
    )
    dt = 1.0 / got["rate"]
    played = {
        a: _check_axis(report, man, a, got["axes"][a], goal[i] - start[i], dt)
        for i, a in enumerate(AXES)
    }
    _cortex_m4(man, report)
    _check_dynamics(report, man, start, goal, played, dt, theta_tolerance)
    if not man.header_only:
        _on_target(man, report)
    return report


def _on_target(man: Manifest, report: VerifyReport) -> None:
    """The coefficient form and the tables on mps2-an386, against the manifest's."""
    from hopper_fw.compiler.form import eval_form
    from hopper_fw.compiler.target import check_on_target, expected_line

    expected = {}
    n = man.ticks
    for i, a in enumerate(AXES):
        cf = man.document["axes"][a]["coefficient_form"]
        form = eval_form(
            [cf["coefficients"]],
            cf["frac_bits"],
            n,
            cf["s_mul"],
            cf["w_mul"],
            man.document["smooth_ends"],
            cf.get("cap_lsb"),
        )[0]
        for j, values in ((i, form), (i + 2, man.axes[a].table)):
            v = np.zeros(n + 2, dtype=np.int64)
            v[: n + 1] = values
            expected[(0, j)] = expected_line(v, n)
    check_on_target(report, man.name, man.directory, False, expected)


def _check_axis(
    report: VerifyReport, man: Manifest, a: str, c: dict, displacement: float, dt: float
) -> np.ndarray:
    """One axis' checks (table, ends, coefficient form, displacement, rate limit) on the
    harness' output ``c``; returns the setpoints played, SI (shape (N,))."""
    n = man.ticks
    table, form, lsb = c["table"], c["form"], man.axes[a].lsb
    single = float(np.float32(lsb))
    report.add(
        f"{a}: LSB macro",
        c["lsb"] == single,
        f"{c['lsb']!r} (float), manifest {lsb!r} -> float {single!r}",
    )
    report.add(
        f"{a}: table matches manifest",
        np.array_equal(table, man.axes[a].table),
        f"{int(np.count_nonzero(table != man.axes[a].table))} entries differ",
    )
    report.add(
        f"{a}: ends exactly zero",
        table[0] == 0 and table[n] == 0,
        f"table[0] = {table[0]}, table[{n}] = {table[n]}",
    )
    diff = int(np.max(np.abs(form - table)))
    report.add(
        f"{a}: coefficient form within 1 LSB",
        diff <= 1 and form[0] == 0 and form[n] == 0 and c["after"] == 0,
        f"max |form - table| = {diff} LSB; form(0) = {form[0]}, form(N) = {form[n]}",
    )
    played = float(np.sum(table[:n])) * lsb * dt
    err = played - displacement
    report.add(
        f"{a}: playback displacement",
        abs(err) <= 0.5 * lsb * dt * (1 + 1e-9),
        f"{played:.9g} vs goal {displacement:.9g}: error {err:.2e} (limit {0.5 * lsb * dt:.1e})",
    )
    report.figures[f"{a}_displacement_error"] = err
    rate = man.document["limits"].get(f"{a}_rate")
    peak = float(np.max(np.abs(table))) * lsb
    report.figures[f"{a}_peak"] = peak
    if rate is not None:
        report.add(f"{a}: rate limit", peak <= rate, f"peak {peak:.6g} <= {rate:.6g}")
    return table[:n].astype(float) * lsb


def _check_dynamics(
    report: VerifyReport,
    man: Manifest,
    start: np.ndarray,
    goal: np.ndarray,
    played: dict,
    dt: float,
    theta_tolerance: float,
) -> None:
    """theta(T) of the setpoints as played (zero-order hold), and l within l_range."""
    doc = man.document
    final = zoh_final_state(Robot(**doc["model"]), start, played["psi"], played["l"], dt)
    theta_err = float(final[2] - goal[2])
    report.figures["theta_error"] = theta_err
    report.add(
        "theta(T), zero-order-hold re-simulation",
        abs(theta_err) <= theta_tolerance,
        f"theta(T) - goal = {theta_err:.2e} rad (limit {theta_tolerance:.0e})",
    )
    if doc["limits"].get("l_range") is not None:
        lo, hi = doc["limits"]["l_range"]
        path = start[1] + np.concatenate([[0.0], np.cumsum(played["l"] * dt)])
        tol = 1e-6
        report.add(
            "l within l_range (ZOH)",
            path.min() >= lo - tol and path.max() <= hi + tol,
            f"l in [{path.min():.6g}, {path.max():.6g}], limit [{lo}, {hi}] +- {tol:.0e}",
        )
