"""``hopper-fw verify`` on a maneuver library: every maneuver, through the C compiler.

A host harness is compiled with gcc against the library's sources and writes,
for every index, ``<prefix>_planned``, ``<prefix>_ticks`` and ``<prefix>_vel_at``
at every tick 0..N + 1 of both axes as little-endian int32 to stdout, then
``<prefix>_index_of`` of every grid point and the calls out of range.  The
checks run on those values, against the library plan (the controls as planned)
and the manifest, for each maneuver on its own.
"""

from __future__ import annotations

import subprocess
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.compiler.form import eval_form
from hopper_fw.compiler.manifest import LibraryManifest, library_crc32
from hopper_fw.compiler.toolchain import cortex_m4_sizes
from hopper_fw.compiler.verify import (
    GCC_FLAGS,
    THETA_TOLERANCE,
    VerifyReport,
    _check_compiler,
    check_sources,
    compiler_identity,
    require_sources,
    zoh_final_state,
)
from hopper_fw.errors import InputError
from hopper_fw.model import Robot
from hopper_fw.planner.planfile import PlanSet, read_plan

HARNESS = """\
#include <stdio.h>
#include "{name}.h"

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

int main(void)
{{
    uint32_t index;
    uint32_t axis;
    uint32_t tick;
    int32_t goal_u[{PREFIX}_GRID_AXES];
    put((int32_t){PREFIX}_COUNT);
    put((int32_t){PREFIX}_RATE_HZ);
    put((int32_t){PREFIX}_CRC32);
    put((int32_t){PREFIX}_TICKS_MAX);
    for (index = 0u; index < {PREFIX}_COUNT; index++) {{
        uint32_t n = {prefix}_ticks(index);
        put((int32_t){prefix}_planned(index));
        put((int32_t)n);
        for (axis = 0u; axis < 2u; axis++) {{
            for (tick = 0u; tick <= {PREFIX}_TICKS_MAX + 1u; tick++) {{
                put({prefix}_vel_at(index, axis, tick));
            }}
        }}
    }}
    for (index = 0u; index < {PREFIX}_COUNT; index++) {{
{grid_point}        put((int32_t){prefix}_index_of(goal_u));
    }}
    put({prefix}_vel_at({PREFIX}_COUNT, 0u, 1u));
    put({prefix}_vel_at(0u, 2u, 1u));
    put((int32_t){prefix}_ticks({PREFIX}_COUNT));
    put((int32_t){prefix}_planned({PREFIX}_COUNT));
{blend}    return 0;
}}
"""

BLEND_HARNESS = """\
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
            for (i = 0u; i < {PREFIX}_PSI_COEFFICIENTS; i++) {{
                put(b.psi[i]);
            }}
            for (i = 0u; i < {PREFIX}_L_COEFFICIENTS; i++) {{
                put(b.l[i]);
            }}
            if (index < {full}u) {{
                for (j = 0u; j < 2u; j++) {{
                    for (tick = 0u; tick <= {PREFIX}_TICKS + 1u; tick++) {{
                        put({prefix}_blend_vel_at(&b, j, tick));
                    }}
                }}
            }}
        }}
    }}
"""
BLEND_FULL = 8
"""Blend points whose setpoints at every tick are checked (the rest: coefficients)."""

GRID_POINT = """\
        goal_u[{number}] = (int32_t)((int64_t){M}_FROM_U +
            ((int64_t)((index / {M}_STRIDE) % {M}_STEPS) * ((int64_t){M}_TO_U - (int64_t){M}_FROM_U)
             + (int64_t)({M}_STEPS - 1u) / 2) / (int64_t)({M}_STEPS - 1u));
"""


def blend_points(man: LibraryManifest) -> list[list[int]]:
    """Where verify checks the blend: every cell's centre (micro-units), then one point
    below and one above the grid (clamped)."""
    import itertools

    grid = man.document["grid"]
    out = []
    for cell in itertools.product(*[range(g["steps"] - 1) for g in grid]):
        out.append(
            [
                g["from_u"] + ((2 * c + 1) * (g["to_u"] - g["from_u"])) // (2 * (g["steps"] - 1))
                for g, c in zip(grid, cell, strict=True)
            ]
        )
    out.append([g["from_u"] - 1000 for g in grid])
    out.append([g["to_u"] + 1000 for g in grid])
    return out


def _harness_source(man: LibraryManifest) -> str:
    from hopper_fw.compiler.cgen import _macro_key

    P = man.name.upper()
    points = "".join(
        GRID_POINT.format(number=i, M=f"{P}_GRID_{_macro_key(g['key'])}")
        for i, g in enumerate(man.document["grid"])
    )
    blend = ""
    if man.document["blend"]["available"]:
        pts = blend_points(man)
        blend = BLEND_HARNESS.format(
            prefix=man.name,
            PREFIX=P,
            count=len(pts),
            full=min(BLEND_FULL, len(pts)),
            points=",\n".join(
                "            {" + ", ".join(f"INT32_C({v})" for v in p) + "}" for p in pts
            ),
        )
    return HARNESS.format(name=man.name, prefix=man.name, PREFIX=P, grid_point=points, blend=blend)


def run_library_harness(man: LibraryManifest, compiler: str = "gcc"):
    """Compiles and runs the harness: (its output as int32 array, or None, and a message)."""
    require_sources(man, compiler)
    with tempfile.TemporaryDirectory(prefix="hopper-verify-") as tmp:
        _check_compiler(compiler, Path(tmp))
        src = Path(tmp) / "harness.c"
        src.write_text(_harness_source(man))
        exe = Path(tmp) / "harness"
        cmd = [
            compiler,
            *GCC_FLAGS,
            "-O1",
            "-I",
            str(man.directory),
            str(src),
            str(man.directory / f"{man.name}.c"),
            "-o",
            str(exe),
        ]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            return None, (res.stderr.strip().splitlines() or ["compiler failed"])[0]
        out = subprocess.run([str(exe)], capture_output=True, timeout=600)
        if out.returncode != 0:
            return None, f"harness exited {out.returncode}"
        return np.frombuffer(out.stdout, dtype="<i4").astype(np.int64), " ".join(GCC_FLAGS)


def find_library_plan(man: LibraryManifest, plan_path: str | None) -> PlanSet:
    """The library plan to check against: ``plan_path``, or the build's ``NAME.plan.json``."""
    path = Path(plan_path) if plan_path else man.directory / f"{man.name}.plan.json"
    if not plan_path and not path.is_file():
        raise InputError(
            f"{man.directory}: verifying a library needs its library plan (--plan FILE, or"
            f" {path.name} in the build directory)"
        )
    return read_plan(path)


def verify_library(
    man: LibraryManifest, lib: PlanSet, theta_tolerance: float = THETA_TOLERANCE
) -> VerifyReport:
    """Runs every check on every maneuver of a library build."""
    report = VerifyReport(str(man.directory), manifest=man, theta_tolerance=theta_tolerance)
    check_sources(report, man)
    report.add(
        "library plan matches build",
        lib.checksum == man.document["library_plan"]["checksum"],
        f"plan {lib.checksum[:19]}..., build made from "
        f"{man.document['library_plan']['checksum'][:19]}...",
    )
    out, message = run_library_harness(man)
    report.compiler = compiler_identity()
    report.add("harness compiles warning-free (gcc)", out is not None, message)
    if out is None:
        return report
    count, rate, crc, n_max = (int(v) for v in out[:4])
    crc &= 0xFFFFFFFF
    report.add(
        "count, rate and CRC32",
        count == man.count
        and rate == man.rate_hz
        and crc == man.crc32
        and crc == library_crc32(man.axes, _planned_mask(man)),
        f"{count} maneuvers at {rate} Hz, CRC32 macro 0x{crc:08x}, manifest 0x{man.crc32:08x}",
    )
    if count != man.count or n_max != max(man.ticks) or len(lib.entries) != count:
        report.add("harness output has the library's shape", False, "count or N differs")
        return report
    per = 2 + 2 * (n_max + 2)
    body = out[4 : 4 + count * per].reshape(count, per)
    index_of = out[4 + count * per : 4 + count * per + count]
    tail = out[4 + count * per + count : 4 + count * per + count + 4]
    mirror = {k: man.setpoints(k) for k in man.planned}  # once, for both checks
    _check_maneuvers(report, man, lib, body, n_max, theta_tolerance, mirror)
    expect = np.array([k for k in range(count)])
    wrong = np.flatnonzero(index_of != expect)
    report.add(
        "index_of: every grid point finds itself",
        len(wrong) == 0,
        f"{count - len(wrong)} of {count}"
        + (f"; first wrong: {int(wrong[0])} -> {int(index_of[wrong[0]])}" if len(wrong) else ""),
    )
    report.add(
        "out of range: index, axis",
        len(tail) == 4 and not np.any(tail),
        "vel_at(COUNT, .), vel_at(., 2, .), ticks(COUNT), planned(COUNT) are 0",
    )
    if man.document["blend"]["available"]:
        _check_blend(report, man, out[4 + count * per + count + 4 :])
    _cortex_m4(man, report)
    _on_target(man, report, mirror)
    return report


def _on_target(man: LibraryManifest, report: VerifyReport, mirror: dict) -> None:
    """Every maneuver's setpoints on mps2-an386 against the manifest's form (mirror)."""
    from hopper_fw.compiler.target import check_on_target, expected_line

    expected = {}
    for k in range(man.count):
        n = man.ticks[man.duration_step(k)]
        values = mirror.get(k)
        for i, a in enumerate(AXES):
            v = np.zeros(n + 2, dtype=np.int64)
            if values is not None:
                v[: n + 1] = values[a]
            expected[(k, i)] = expected_line(v, n)
    check_on_target(report, man.name, man.directory, True, expected)


def _check_blend(report: VerifyReport, man: LibraryManifest, out: np.ndarray) -> None:
    """The C blend at every cell centre against the mirror: result, coefficients bit for
    bit, and (first points) every setpoint, exactly 0 at tick 0 and N."""
    from hopper_fw.compiler.blend import blend_coefficients
    from hopper_fw.compiler.manifest import full_rows

    pts = blend_points(man)
    mask = _planned_mask(man)
    coefs = {a: full_rows(man.axes[a].coefficients, mask) for a in AXES}
    k = {a: coefs[a].shape[1] for a in AXES}
    n = man.ticks[0]
    pos, wrong, ends = 0, [], []
    for i, p in enumerate(pts):
        ok, want = blend_coefficients(man.document["grid"], mask, coefs, p)
        got_ok = int(out[pos]) == 0
        got = {"psi": out[pos + 1 : pos + 1 + k["psi"]]}
        got["l"] = out[pos + 1 + k["psi"] : pos + 1 + k["psi"] + k["l"]]
        pos += 1 + k["psi"] + k["l"]
        if got_ok != ok or any(not np.array_equal(got[a], want[a]) for a in AXES):
            wrong.append(i)
        if i < min(BLEND_FULL, len(pts)):
            for j, a in enumerate(AXES):
                v = out[pos + j * (n + 2) : pos + (j + 1) * (n + 2)]
                mirror = (
                    eval_form(
                        want[a][None, :],
                        man.axes[a].frac_bits,
                        n,
                        man.s_mul[0],
                        man.w_mul[0],
                        man.smooth_ends,
                        man.axes[a].cap,
                    )[0]
                    if ok
                    else np.zeros(n + 1, dtype=np.int64)
                )
                if not np.array_equal(v[: n + 1], mirror) or v[n + 1] != 0:
                    wrong.append(i)
                if v[0] != 0 or v[n] != 0:
                    ends.append(i)
            pos += 2 * (n + 2)
    bound = man.document["blend"]["max_theta_error"]
    report.add(
        "blend: C equals the mirror, ends exactly zero",
        not wrong and not ends and pos == len(out),
        f"{len(pts)} points (every cell's centre, two outside the grid), setpoints at every"
        f" tick for {min(BLEND_FULL, len(pts))}; theta bound {bound:.2e} rad"
        if bound is not None
        else f"{len(pts)} points; no cell without a gap to bound",
    )
    report.figures["blend_theta_error"] = bound


def _planned_mask(man: LibraryManifest) -> np.ndarray:
    mask = np.zeros(man.count, dtype=bool)
    mask[list(man.planned)] = True
    return mask


def _check_maneuvers(report, man, lib, body, n_max, theta_tolerance, mirror) -> None:
    """Per maneuver: planned flag, N, ends, 0 after N, the manifest's form bit for bit,
    within 1 LSB of the plan, displacement, rate limit, theta(T) and l_range (ZOH)."""
    from hopper_fw.compiler.quantize import p_coefficients, samples

    mask = _planned_mask(man)
    planned_c, ticks_c = body[:, 0], body[:, 1]
    values = {
        a: body[:, 2 + i * (n_max + 2) : 2 + (i + 1) * (n_max + 2)] for i, a in enumerate(AXES)
    }
    report.add(
        "planned flags",
        np.array_equal(planned_c.astype(bool), mask),
        f"{int(planned_c.sum())} planned, {man.count - int(planned_c.sum())} gaps",
    )
    want_ticks = np.array([man.ticks[man.duration_step(k)] for k in range(man.count)])
    report.add(
        "ticks per maneuver", np.array_equal(ticks_c, want_ticks), f"N in {sorted(set(man.ticks))}"
    )
    bad = {name: [] for name in ("ends", "after", "form", "plan", "disp", "rate", "gap")}
    worst = {"plan": 0.0, "disp": {a: 0.0 for a in AXES}, "theta": 0.0}
    robot = Robot(**man.document["model"])
    limits = man.document["limits"]
    dt = man.dt
    l_range = limits.get("l_range")
    theta_bad, l_bad = [], []
    for k in range(man.count):
        n = int(want_ticks[k])
        if not mask[k]:
            if any(np.any(values[a][k]) for a in AXES):
                bad["gap"].append(k)
            continue
        entry = lib.entries[k]
        mine = mirror[k]
        played = {}
        for a in AXES:
            v = values[a][k]
            lsb = man.axes[a].lsb
            if v[0] != 0 or v[n] != 0:
                bad["ends"].append(k)
            if np.any(v[n + 1 :]):
                bad["after"].append(k)
            if man.storage == "coefficients" and not np.array_equal(v[: n + 1], mine[a]):
                bad["form"].append(k)
            if man.storage == "tables" and not np.array_equal(v[: n + 1], mine[a]):
                bad["form"].append(k)
            d = [c / _frac(lsb) for c in p_coefficients(entry.poly(a), man.smooth_ends)]
            exact = samples(np.array([[float(v) for v in d]]), man.smooth_ends, n)[0]
            err = float(np.max(np.abs(v[: n + 1] - exact)))
            worst["plan"] = max(worst["plan"], err)
            if err > 1.0:
                bad["plan"].append(k)
            played[a] = v[:n].astype(float) * lsb
            planned = Fraction(entry.maneuver.duration) * sum(
                Fraction(c) / (i + 1) for i, c in enumerate(entry.poly(a))
            )
            step = Fraction(lsb) * Fraction(entry.maneuver.duration) / n  # LSB * dt
            e = float(int(v[:n].sum()) * step - planned)
            worst["disp"][a] = max(worst["disp"][a], abs(e) / float(step))
            if abs(e) > float(step) / 2 * (1 + 1e-9):
                bad["disp"].append(k)
            rate = limits.get(f"{a}_rate")
            if rate is not None and np.max(np.abs(v)) * lsb > rate:
                bad["rate"].append(k)
        m = entry.maneuver
        start, goal = m.start.as_array(), m.goal.as_array()
        final = zoh_final_state(robot, start, played["psi"], played["l"], dt)
        te = float(final[2] - goal[2])
        worst["theta"] = max(worst["theta"], abs(te))
        if abs(te) > theta_tolerance:
            theta_bad.append(k)
        if l_range is not None:
            path = start[1] + np.concatenate([[0.0], np.cumsum(played["l"] * dt)])
            if path.min() < l_range[0] - 1e-6 or path.max() > l_range[1] + 1e-6:
                l_bad.append(k)

    def line(name: str, found: list, detail: str) -> None:
        fail = f"; {len(set(found))} maneuvers fail, first: {found[0]}" if found else ""
        report.add(name, not found, detail + fail)

    count = int(mask.sum())
    line("ends exactly zero (tick 0 and N)", bad["ends"], f"{count} maneuvers x 2 axes")
    line("0 after tick N", bad["after"], "tick N + 1")
    line("evaluator equals the manifest's form", bad["form"], "bit for bit at every tick")
    line(
        "within 1 LSB of the plan at every tick",
        bad["plan"],
        f"max |vel_at - u(k dt) / lsb| = {worst['plan']:.4f} LSB",
    )
    line(
        "playback displacement (ZOH)",
        bad["disp"],
        f"max |played - planned| psi {worst['disp']['psi']:.3f}, l {worst['disp']['l']:.3f}"
        f" LSB * dt (limit 0.5)",
    )
    if limits.get("psi_rate") is not None or limits.get("l_rate") is not None:
        line("rate limits", bad["rate"], "peak setpoint within each rate limit")
    line("gaps play zero", bad["gap"], f"{man.count - count} gaps")
    line(
        "theta(T), zero-order-hold re-simulation",
        theta_bad,
        f"max |theta(T) - goal| = {worst['theta']:.2e} rad (limit {theta_tolerance:.0e})",
    )
    if l_range is not None:
        line("l within l_range (ZOH)", l_bad, f"limit [{l_range[0]}, {l_range[1]}] +- 1e-6")
    report.figures["theta_error"] = worst["theta"]
    report.figures["max_error_lsb"] = worst["plan"]
    report.figures["displacement_error"] = worst["disp"]


def _frac(lsb: float):
    from fractions import Fraction

    return Fraction(lsb)


def _cortex_m4(man: LibraryManifest, report: VerifyReport) -> None:
    """Cross-compiles for a Cortex-M4 when the toolchain is there: flash in total and
    per maneuver, from arm-none-eabi-size."""
    try:
        sizes = cortex_m4_sizes(man.directory / f"{man.name}.c", man.directory)
    except FileNotFoundError as exc:
        report.notes.append(f"Cortex-M4 build not run: {exc}")
        return
    except RuntimeError as exc:
        report.add("builds warning-free for Cortex-M4", False, str(exc).splitlines()[0])
        return
    code = sum(v for k, v in sizes.items() if k.startswith(".text"))
    data = {
        a: sizes.get(f".rodata.{man.name}_{a}_p_", 0) + sizes.get(f".rodata.{man.name}_{a}_vel_", 0)
        for a in AXES
    }
    other = sum(v for k, v in sizes.items() if k.startswith(".rodata")) - sum(data.values())
    total = code + sum(data.values()) + other
    per = sum(data.values()) / man.count
    report.figures["flash"] = {
        **{f"{a}_data": n for a, n in data.items()},
        "code": code,
        "other_constants": other,
        "total": total,
        "per_maneuver": per,
    }
    report.add(
        "builds warning-free for Cortex-M4",
        True,
        f"flash {total} B: {per:g} B per maneuver ({man.count} maneuvers, "
        + ", ".join(f"{a} {n} B" for a, n in data.items())
        + f"), code {code} B, other constants {other} B",
    )
