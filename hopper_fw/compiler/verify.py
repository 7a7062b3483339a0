"""``hopper-fw verify``: checks what firmware will link, through the C compiler.

One pipeline for a single build and a library (the set of one and the set of many): a
host harness compiled with gcc against the generated sources writes every setpoint of
every maneuver (:mod:`hopper_fw.compiler.harness`), and the checks, a table of functions
(:data:`CHECKS`), run on what it wrote: against the manifest bit for bit (through the
one mirror of the evaluator), against the plan (every tick, the played displacement,
theta(T) re-simulated), and against the limits; then the Cortex-M4 build and the run
on an emulated Cortex-M4.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import Check, CheckList
from hopper_fw.compiler.config import THETA_TOLERANCE
from hopper_fw.compiler.harness import (
    GCC_FLAGS,
    HarnessOutput,
    compiler_identity,
    parse_harness,
    run_harness,
)
from hopper_fw.compiler.manifest import BuildManifest, full_rows, read_build, source_mismatches
from hopper_fw.compiler.toolchain import cortex_m4_sizes
from hopper_fw.errors import InputError
from hopper_fw.model import zoh_final_state
from hopper_fw.planner.planfile import PlanSet, read_plan
from hopper_fw.planner.sensitivity import DEFAULT_RELATIVE, zoh_sensitivity

L_RANGE_SLACK = 1e-5
"""How far (m) the zero-order-hold path of l may pass l_range (its polynomial keeps it):
where the plan's l touches a bound, the held samples' rounding, accumulated over the
ticks, moves the played path by about a micrometre (1.03e-6 m on hop_gait at 2 kHz);
10 um is far below a leg's mechanical tolerance."""


@dataclass
class VerifyReport(CheckList):
    """The checks run on a build, in order; ``figures`` holds the measured numbers."""

    build: str
    checks: list[Check] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    manifest: BuildManifest | None = None
    compiler: str = ""
    """The host compiler's identification (``gcc --version``, first line)."""
    theta_tolerance: float = THETA_TOLERANCE
    model_error: float = DEFAULT_RELATIVE
    """The relative error of I/m and d that the sensitivity note's miss is for."""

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
            "blend": {k[6:]: v for k, v in self.figures.items() if k.startswith("blend_")},
            "sensitivity": self.figures.get("sensitivity"),
            **({"replan": self.figures["replan"]} if "replan" in self.figures else {}),
        }


@dataclass(frozen=True)
class Reference:
    """What one maneuver must play: u(k dt) / LSB per axis ((N + 1,), None without the
    plan), the planned displacement per axis (SI, exact), start and goal (rad, m)."""

    exact: dict[str, np.ndarray] | None
    displacement: dict[str, Fraction]
    start: np.ndarray
    goal: np.ndarray


@dataclass
class Run:
    """What the checks read: the manifest, the plan (or None), the harness' output, and
    per planned maneuver the values each stream must have (the manifest's, through the
    mirror) and its reference."""

    man: BuildManifest
    plan: PlanSet | None
    out: HarnessOutput | None
    tolerance: float
    report: VerifyReport
    replan_states: int = 1000
    expected: dict[int, list[dict[str, np.ndarray]]] = field(default_factory=dict)
    reference: dict[int, Reference] = field(default_factory=dict)


def streams(man: BuildManifest) -> tuple[str, ...]:
    """The harness' streams per maneuver: a single build's table and coefficient form, a
    library's one (its tables or its form, as stored)."""
    if not man.is_library:
        return ("table", "form")
    return ("table",) if man.storage == "tables" else ("form",)


def expected_values(man: BuildManifest, index: int) -> list[dict[str, np.ndarray]]:
    """Per stream, per axis, what maneuver ``index`` must give at ticks 0..N (LSB)."""
    row = man.row(index)
    out = []
    for stream in streams(man):
        if stream == "table":
            out.append({a: r.tables[row] for a, r in man.axes.items()})
        else:
            out.append(man.form_values(index))
    return out


def find_plan(man: BuildManifest, plan_path: str | None) -> PlanSet | None:
    """The plan to check against: ``plan_path``, else the build's ``NAME.plan.json``; a
    library needs one (InputError), a single build without one is checked against its
    manifest's record of the plan."""
    if plan_path:
        return read_plan(plan_path)
    beside = man.directory / f"{man.name}.plan.json"
    if beside.is_file():
        return read_plan(beside)
    if man.is_library:
        raise InputError(
            f"{man.directory}: verifying a library needs its library plan (--plan FILE, or"
            f" {beside.name} in the build directory)"
        )
    return None


def verify_build(
    build: str | Path | BuildManifest,
    plan: PlanSet | None = None,
    theta_tolerance: float = THETA_TOLERANCE,
    model_error: float = DEFAULT_RELATIVE,
    replan_states: int = 1000,
) -> VerifyReport:
    """Runs every check (:data:`CHECKS`) on a build directory or manifest, a single
    build's or a library's; bad input raises InputError (exit 2).  ``model_error``: the
    relative error of I/m and d that the reported theta(T) miss is for."""
    man = build if isinstance(build, BuildManifest) else read_build(build)
    report = VerifyReport(str(man.directory), manifest=man, theta_tolerance=theta_tolerance,
                          model_error=model_error)  # fmt: skip
    for name in [f"{man.name}.h"] + ([] if man.header_only else [f"{man.name}.c"]):
        if not (man.directory / name).is_file():
            raise InputError(f"{man.directory}: {name} is missing")
    if plan is not None and plan.count != man.count:
        raise InputError(
            f"the plan holds {plan.count} maneuvers, the build {man.count}: not its plan"
        )
    run = Run(man, plan, None, theta_tolerance, report, replan_states)
    for check in CHECKS:
        if check(run) is STOP:
            break
    return report


STOP = object()
"""What a check returns when the checks after it cannot run."""


def _sources(run: Run):
    edited = source_mismatches(run.man)
    run.report.add(
        "sources match the manifest's hashes",
        not edited,
        "all files as the build wrote them"
        if not edited
        else "changed since the build: " + ", ".join(edited),
    )


def _plan_matches(run: Run):
    """The plan's checksum is the one the build records, and so are its robot, limits,
    smoothness and every maneuver (the manifest's own copies of them: what the other
    checks read)."""
    if run.plan is None:
        run.report.notes.append("no plan given: checked against the manifest's record of it")
        return None
    plan, man = run.plan, run.man
    got, want = plan.checksum, man.plan_checksum
    diff = _first_difference(plan, man)
    run.report.add(
        "plan matches build",
        got == want and diff is None,
        f"plan {got[:19]}..., build made from {want[:19]}..." + (f"; {diff}" if diff else ""),
    )
    return STOP if diff else None  # the plan cannot be the reference of this build


def _first_difference(plan: PlanSet, man: BuildManifest) -> str | None:
    """The first of the build's records that the plan does not share, or None."""
    if (plan.robot, plan.limits, plan.smooth_ends) != (man.robot, man.limits, man.smooth_ends):
        return "robot, limits or smooth ends differ from the plan's"
    mine = [e.index for e in plan.planned]
    if mine != list(man.planned):
        return "the planned maneuvers differ from the plan's"
    for e, rec in zip(plan.planned, man.maneuvers, strict=True):
        m = e.maneuver
        if (m.duration, m.start, m.goal) != (rec.duration, rec.start, rec.goal):
            return f"maneuver {e.index} differs from the plan's"
    return None


def _harness(run: Run):
    words, message = run_harness(run.man)
    run.report.compiler = compiler_identity()
    run.report.add("harness compiles warning-free (gcc)", words is not None, message)
    if words is None:
        return STOP
    run.out = parse_harness(run.man, words)
    if run.out is None:
        run.report.add("harness output has the build's shape", False, "count or N differs")
        return STOP
    for k in run.man.planned:
        run.expected[k] = expected_values(run.man, k)
        run.reference[k] = _reference(run, k)
    return None


def _reference(run: Run, index: int) -> Reference:
    from hopper_fw.compiler.quantize import p_coefficients, samples

    man, row = run.man, run.man.row(index)
    rec = man.maneuvers[row]
    n = man.ticks_of(index)
    start, goal = rec.start.as_array(), rec.goal.as_array()
    if run.plan is None:  # a single build: the manifest's record of its plan
        return Reference(None, {a: Fraction(v) for a, v in rec.displacement.items()}, start, goal)
    entry = run.plan.entries[index]
    if entry is None:
        raise InputError(f"maneuver {index} is a gap of the plan and planned in the build")
    exact, disp = {}, {}
    for a in AXES:
        d = p_coefficients(entry.poly(a), man.smooth_ends)
        lsb = man.axes[a].lsb
        exact[a] = samples(np.array([[float(v) for v in d]]), man.smooth_ends, n, lsb)[0]
        poly = entry.poly(a)
        disp[a] = Fraction(rec.duration) * sum(Fraction(c) / (i + 1) for i, c in enumerate(poly))
    m = entry.maneuver
    return Reference(exact, disp, m.start.as_array(), m.goal.as_array())


def _macros(run: Run):
    man, out = run.man, run.out
    crc = _stored_crc(man, out)
    ticks = [man.ticks_of(k) for k in range(man.count)]
    shape = out.count == man.count and out.rate == man.rate_hz
    run.report.add(
        "CRC32 macro, count, rate and ticks",
        shape and out.crc == man.crc32 == crc and np.array_equal(out.ticks, ticks),
        f"CRC32 macro 0x{out.crc:08x}, the C's stored arrays 0x{crc:08x}, manifest"
        f" 0x{man.crc32:08x};"
        f" {out.count} maneuvers at {out.rate} Hz, N in {sorted(set(man.ticks))}",
    )
    for a in AXES:
        single = float(np.float32(man.axes[a].lsb))
        run.report.add(
            f"{a}: LSB macro",
            out.lsb[a] == single,
            f"{out.lsb[a]!r} (float), manifest {man.axes[a].lsb!r} -> float {single!r}",
        )
    for a, got in out.coefficients.items():
        want = full_rows(man.axes[a].coefficients, man.planned_mask)
        if not man.is_library:
            want = man.axes[a].coefficients
        run.report.add(
            f"{a}: coefficients match manifest",
            got.shape == want.shape and np.array_equal(got, want),
            f"{got.shape[1]} x {man.axes[a].coef_type} per maneuver, Q{man.axes[a].frac_bits},"
            " as the C holds them",
        )
    if man.is_library:
        run.report.add(
            "planned flags",
            np.array_equal(out.planned.astype(bool), man.planned_mask),
            f"{int(out.planned.sum())} planned, {man.count - int(out.planned.sum())} gaps",
        )


def _stored_crc(man: BuildManifest, out: HarnessOutput) -> int:
    """CRC-32 of what the build's C stores, as its macro states it, from the arrays the
    harness read out of the C: its tables where it stores them, else its coefficients."""
    import zlib

    from hopper_fw.compiler.manifest import COEF_DTYPES, TABLE_DTYPES

    crc = 0
    for i, a in enumerate(AXES):
        r = man.axes[a]
        if "table" in streams(man):
            rows = out.values[:, streams(man).index("table"), i, : man.ticks[0] + 1]
            data = rows.astype(TABLE_DTYPES[r.type])
        else:
            data = out.coefficients[a].astype(COEF_DTYPES[r.coef_type])
        crc = zlib.crc32(data.tobytes(), crc)
    return crc & 0xFFFFFFFF


def _per_axis(run: Run):
    """Per axis, over every maneuver and stream: bit for bit against the manifest, exact
    zero ends (and 0 after N), within 1 LSB of the plan, the played displacement, the
    rate limit."""
    man = run.man
    names = streams(man)
    for a in AXES:
        i = AXES.index(a)
        bad = {key: [] for key in ("manifest", "ends", "plan", "disp", "rate")}
        worst_plan, worst_disp = 0.0, 0.0
        rate = getattr(man.limits, f"{a}_rate")
        lsb = man.axes[a].lsb
        for k, expected in run.expected.items():
            n = man.ticks_of(k)
            ref = run.reference[k]
            step = Fraction(lsb) / man.rate_hz  # LSB * dt
            for j, stream in enumerate(names):
                v = run.out.values[k, j, i]
                if not np.array_equal(v[: n + 1], expected[j][a]):
                    bad["manifest"].append((k, stream))
                if v[0] != 0 or v[n] != 0 or np.any(v[n + 1 :]):
                    bad["ends"].append((k, stream))
                against = ref.exact[a] if ref.exact is not None else expected[0][a]
                err = float(np.max(np.abs(v[: n + 1] - against)))
                worst_plan = max(worst_plan, err)
                if err > 1.0:
                    bad["plan"].append((k, stream))
                miss = abs(int(v[:n].sum()) * step - ref.displacement[a]) / step
                worst_disp = max(worst_disp, float(miss))
                if miss > Fraction(1, 2) * (1 + Fraction(1, 10**9)):
                    bad["disp"].append((k, stream))
                if rate is not None and np.max(np.abs(v)) * lsb > rate:
                    bad["rate"].append((k, stream))
        _report_axis(run, a, names, bad, worst_plan, worst_disp, rate)


def _report_axis(run: Run, a: str, names, bad: dict, worst_plan: float, worst_disp, rate):
    count = len(run.expected)
    what = " and ".join(names)
    against = "u(k dt) / lsb" if run.plan is not None else "the table (no plan given)"

    def line(name: str, found: list, detail: str) -> None:
        if found:
            detail += f"; {len(found)} fail, first: maneuver {found[0][0]} ({found[0][1]})"
        run.report.add(f"{a}: {name}", not found, detail)

    stored = "table" if "table" in names else "coefficient form"
    line(
        f"{stored} matches manifest", bad["manifest"], f"{what} of {count} maneuver(s), every tick"
    )
    line("ends exactly zero", bad["ends"], "tick 0 and N, and 0 after N")
    line(
        "within 1 LSB of the plan",
        bad["plan"],
        f"max |setpoint - {against}| = {worst_plan:.4f} LSB",
    )
    line(
        "playback displacement",
        bad["disp"],
        f"max |played - planned| = {worst_disp:.3f} LSB * dt (limit 0.5)",
    )
    if rate is not None:
        line("rate limit", bad["rate"], f"every setpoint within {rate:g} {VELOCITY_UNIT[a]}")
    run.report.figures[f"{a}_max_error_lsb"] = worst_plan
    run.report.figures[f"{a}_displacement_error_lsb_dt"] = worst_disp


def _sensitivity_note(run: Run, sens: list[tuple[int, tuple[float, float]]]) -> None:
    """The sensitivity of theta(T) as played (issue 22), of the maneuver that misses most
    at a 10 % error of I/m and d: a note and ``figures["sensitivity"]``."""
    if not sens:
        return
    robot = run.man.robot
    ratio, d = robot.body_inertia / robot.leg_mass, robot.upper_leg_length
    k, (dr, dd) = max(sens, key=lambda s: abs(s[1][0]) * ratio + abs(s[1][1]) * d)
    rel = run.report.model_error
    miss = {"inertia_ratio": abs(dr) * rel * ratio, "upper_leg_length": abs(dd) * rel * d}
    miss["both"] = miss["inertia_ratio"] + miss["upper_leg_length"]
    run.report.figures["sensitivity"] = {"maneuver": k, "inertia_ratio": dr,
                                         "upper_leg_length": dd, "relative_error": rel,
                                         "miss": miss}  # fmt: skip
    which = f" (the most sensitive: maneuver {k})" if run.man.is_library else ""
    deg = {key: math.degrees(v) for key, v in miss.items()}
    run.report.notes.append(
        f"sensitivity as played{which}: dtheta/d(I/m) {dr:.6g} rad/m^2, dtheta/dd {dd:.6g}"
        f" rad/m; first-order miss at {rel:.0%}: I/m {deg['inertia_ratio']:.3f} deg,"
        f" d {deg['upper_leg_length']:.3f} deg, both {deg['both']:.3f} deg"
    )


def _dynamics(run: Run):
    """theta(T) of every stream as played (zero-order hold), and l within l_range."""
    man = run.man
    lsb = {a: man.axes[a].lsb for a in AXES}
    worst, theta_bad, l_bad, past = 0.0, [], [], 0.0
    l_range = man.limits.l_range
    sens = []
    for k in run.expected:
        n, ref = man.ticks_of(k), run.reference[k]
        for j, stream in enumerate(streams(man)):
            played = {
                a: run.out.values[k, j, i, :n].astype(float) * lsb[a] for i, a in enumerate(AXES)
            }
            if j == 0:
                sens.append((k, zoh_sensitivity(man.robot, ref.start, played["psi"],
                                                played["l"], man.dt)))  # fmt: skip
            final = zoh_final_state(man.robot, ref.start, played["psi"], played["l"], man.dt)
            err = float(final[2] - ref.goal[2])
            if abs(err) > abs(worst):
                worst = err
            if abs(err) > run.tolerance:
                theta_bad.append((k, stream))
            if l_range is not None:
                path = ref.start[1] + np.concatenate([[0.0], np.cumsum(played["l"] * man.dt)])
                over = max(float(path.max()) - l_range[1], l_range[0] - float(path.min()))
                past = max(past, over)
                if over > L_RANGE_SLACK:
                    l_bad.append((k, stream))
    first = f"; first: maneuver {theta_bad[0][0]} ({theta_bad[0][1]})" if theta_bad else ""
    run.report.figures["theta_error"] = worst
    _sensitivity_note(run, sens)
    run.report.add(
        "theta(T), zero-order-hold re-simulation",
        not theta_bad,
        f"worst theta(T) - goal = {worst:.2e} rad (limit {run.tolerance:.0e}){first}",
    )
    if l_range is not None:
        run.report.add(
            "l within l_range (ZOH)",
            not l_bad,
            f"limit [{l_range[0]}, {l_range[1]}] +- {L_RANGE_SLACK:.0e}; the played path"
            + (f" passes it by up to {past:.2e} m" if past > 0 else " stays within it")
            + (f"; first past the slack: maneuver {l_bad[0][0]}" if l_bad else ""),
        )


def _library_grid(run: Run):
    """A library's gaps (they play zero), ``index_of`` of every grid point, the calls out
    of range, and the blend."""
    man, out = run.man, run.out
    if not man.is_library:
        return
    gaps = [k for k in range(man.count) if k not in run.expected and np.any(out.values[k])]
    run.report.add("gaps play zero", not gaps, f"{man.count - len(run.expected)} gaps")
    wrong = np.flatnonzero(out.index_of != np.arange(man.count))
    run.report.add(
        "index_of: every grid point finds itself",
        len(wrong) == 0,
        f"{man.count - len(wrong)} of {man.count}"
        + (
            f"; first wrong: {int(wrong[0])} -> {int(out.index_of[wrong[0]])}" if len(wrong) else ""
        ),
    )
    run.report.add(
        "out of range: index, axis",
        len(out.tail) == 4 and not np.any(out.tail),
        "vel_at(COUNT, .), vel_at(., 2, .), ticks(COUNT), planned(COUNT) are 0",
    )
    if man.blend["available"]:
        _blend(run)


def _blend(run: Run) -> None:
    """The C blend against the mirror at random goals and every cell centre: result,
    coefficients bit for bit, and (the random goals, the first centres) every setpoint,
    exactly 0 at tick 0 and N; at the random goals, every tick within 1 LSB (+ the
    evaluator's slack) of the weighted corners as the C plays them, and theta(T) as played
    within the stated bound.  With a duration axis, each blend at its nearest duration's N
    (which the C records), 0 past it up to the library's largest N."""
    from hopper_fw.compiler.blend import blend_coefficients, blend_step, has_duration
    from hopper_fw.compiler.harness import BLEND_FULL, BLEND_RANDOM, blend_points

    man, words = run.man, run.out.blend
    pts = blend_points(man)
    mask = man.planned_mask
    coefs = {a: full_rows(man.axes[a].coefficients, mask) for a in AXES}
    k = {a: coefs[a].shape[1] for a in AXES}
    n_max, head = max(man.ticks), 2 if has_duration(man.grid) else 1  # result (and N)
    full = min(BLEND_RANDOM + BLEND_FULL, len(pts))
    pos, wrong, random = 0, [], []
    for i, p in enumerate(pts):
        ok, want = blend_coefficients(man.grid, mask, coefs, p)
        d = blend_step(man.grid, p)
        n = man.ticks[d]
        got = {"psi": words[pos + head : pos + head + k["psi"]]}
        got["l"] = words[pos + head + k["psi"] : pos + head + k["psi"] + k["l"]]
        if (int(words[pos]) == 0) != ok or any(not np.array_equal(got[a], want[a]) for a in AXES):
            wrong.append(i)
        if head == 2 and int(words[pos + 1]) != (n if ok else 0):
            wrong.append(i)
        pos += head + k["psi"] + k["l"]
        if i >= full:
            continue
        played = {}
        for j, a in enumerate(AXES):
            v = words[pos + j * (n_max + 2) : pos + (j + 1) * (n_max + 2)]
            mirror = _mirror(man, a, want[a], d) if ok else np.zeros(n + 1, dtype=np.int64)
            if not np.array_equal(v[: n + 1], mirror) or np.any(v[n + 1 :]) or v[0] or v[n]:
                wrong.append(i)
            played[a] = v[: n + 1]
        pos += 2 * (n_max + 2)
        if ok and i < BLEND_RANDOM:
            random.append(_against_corners(run, p, played, d))
    run.report.add(
        "blend: C equals the mirror, ends exactly zero",
        not wrong and pos == len(words),
        f"{len(pts)} points ({min(BLEND_RANDOM, len(pts))} random goals, every cell's centre"
        + (" at every duration" if head == 2 else "")
        + f", two outside the grid), setpoints at every tick for {full}",
    )
    _blend_figures(run, random)


def _mirror(man: BuildManifest, a: str, coefficients: np.ndarray, d: int) -> np.ndarray:
    """The setpoints (N + 1,) of one axis' blended ``coefficients`` at duration step ``d``,
    through the mirror."""
    from hopper_fw.compiler.form import eval_form

    r = man.axes[a]
    return eval_form(
        coefficients[None, :], r.frac_bits, man.ticks[d], man.s_mul[d], man.w_mul[d],
        man.smooth_ends, r.cap,
    )[0]  # fmt: skip


def _against_corners(run: Run, goal_u, played: dict, d: int) -> dict:
    """One blend as the C played it (``played``: axis -> (N + 1,) LSB, N of duration step
    ``d``) against its corners as the C plays them (all of that duration): the largest
    deviation per axis (LSB) from the weighted corners' setpoints, and the played psi(T),
    l(T), theta(T) (zero-order hold) less the weighted corners' goals (rad, m)."""
    from hopper_fw.compiler.blend import Q, corners

    man, n = run.man, run.man.ticks[d]
    cs = [(index, w) for index, w in corners(man.grid, goal_u) if w]
    stream = streams(man).index("form")
    out = {}
    for j, a in enumerate(AXES):
        rows = run.out.values[[index for index, _ in cs], stream, j, : n + 1]
        dev = np.abs(played[a] - sum(w * r for (_, w), r in zip(cs, rows, strict=True)) / 2**Q)
        cap = man.axes[a].cap
        capped = np.any(np.abs(rows) == cap, axis=0) if cap is not None else np.zeros(n + 1, bool)
        out[a] = float(np.max(dev, where=~capped, initial=0.0))
        out[f"{a}_capped"] = float(np.max(dev, where=capped, initial=0.0))
    start = sum(w * run.reference[index].start for index, w in cs) / 2**Q
    goal = sum(w * run.reference[index].goal for index, w in cs) / 2**Q
    u = {a: played[a][:n] * man.axes[a].lsb for a in AXES}
    final = zoh_final_state(man.robot, start, u["psi"], u["l"], man.dt)
    out["final"] = final - goal
    return out


def _blend_figures(run: Run, random: list[dict]) -> None:
    """The checks of the blends at the random goals against their corners."""
    from hopper_fw.compiler.blend import slack_lsb

    man = run.man
    bound = man.blend.get("theta_bound")
    run.report.figures["blend_theta_bound"] = bound
    run.report.figures["blend_theta_error"] = man.blend.get("max_theta_error")
    if not random:
        run.report.notes.append("blend: no random goal with all its corners planned")
        return
    worst = {a: max(r[a] for r in random) for a in AXES}
    capped = {a: max(r[f"{a}_capped"] for r in random) for a in AXES}
    slack = {a: slack_lsb(man.axes[a]) for a in AXES}
    final = np.max(np.abs([r["final"] for r in random]), axis=0)
    for a in AXES:
        run.report.figures[f"blend_{a}_deviation_lsb"] = worst[a]
        run.report.figures[f"blend_{a}_capped_deviation_lsb"] = capped[a]
    run.report.figures["blend_final_error"] = final.tolist()
    at_cap = [a for a in AXES if man.axes[a].cap is not None]
    run.report.add(
        "blend: within 1 LSB of the weighted corners",
        all(worst[a] <= 1 + slack[a] and capped[a] <= 1.5 + slack[a] for a in AXES),
        f"every tick at {len(random)} random goals: max "
        + ", ".join(f"{a} {worst[a]:.4f} LSB (allowed 1 + {slack[a]:.2g})" for a in AXES)
        + "".join(
            f"; {a} where a corner plays the rate cap {capped[a]:.4f} LSB (allowed 1.5)"
            for a in at_cap
        )
        + f"; psi(T), l(T) {final[0]:.2e} rad, {final[1]:.2e} m off the blended goals",
    )
    if bound is not None:
        ratio = final[2] / bound
        run.report.figures["blend_theta_ratio"] = ratio
        run.report.add(
            "blend: theta(T) within the stated bound",
            bool(final[2] <= bound),
            f"played (zero-order hold) at {len(random)} random goals: max {final[2]:.2e} rad"
            f" = {ratio:.2f} x the bound {bound:.2e} rad ({man.blend['safety']} x the largest"
            " sampled)",
        )


def _cortex_m4(run: Run):
    """Cross-compiles for a Cortex-M4 when the toolchain is there: flash per axis, code,
    other constants, in total and per maneuver, from arm-none-eabi-size."""
    man, report = run.man, run.report
    if man.header_only:
        report.notes.append("Cortex-M4 size: header-only build, measured where it is included")
        return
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
        a: sum(sizes.get(f".rodata.{man.name}_{a}_{s}", 0) for s in ("vel", "vel_", "p_"))
        for a in AXES
    }
    other = sum(v for k, v in sizes.items() if k.startswith(".rodata")) - sum(data.values())
    total = code + sum(data.values()) + other
    per = sum(data.values()) / man.count
    report.figures["flash"] = {
        **{f"{a}_data": v for a, v in data.items()},
        "code": code,
        "other_constants": other,
        "total": total,
        "per_maneuver": per,
    }
    report.add(
        "builds warning-free for Cortex-M4",
        True,
        f"flash {total} B: {per:g} B per maneuver ({man.count} maneuvers, "
        + ", ".join(f"{a} {v} B" for a, v in data.items())
        + f"), code {code} B, other constants {other} B",
    )


def _on_target(run: Run):
    """Every stream of every maneuver on mps2-an386 against the manifest's (the mirror)."""
    from hopper_fw.compiler.target import check_on_target, expected_line

    man = run.man
    if man.header_only:
        return
    expected = {}
    for k in range(man.count):
        n = man.ticks_of(k)
        values = run.expected.get(k)
        for j in range(len(streams(man))):
            for i, a in enumerate(AXES):
                v = np.zeros(n + 2, dtype=np.int64)
                if values is not None:
                    v[: n + 1] = values[j][a]
                # the target's single-build streams: 0, 1 the form, 2, 3 the tables
                slot = i if man.is_library else (i + 2 if streams(man)[j] == "table" else i)
                expected[(k, slot)] = expected_line(v, n)
    check_on_target(run.report, man.name, man.directory, man.is_library, expected)


def _replan(run: Run):
    """The re-plan at liftoff (``firmware.replan``) on random liftoff states: the C on the
    host and the target against the mirror, and what the passed plans play."""
    from hopper_fw.compiler import replan as rp
    from hopper_fw.compiler import replan_check as rc
    from hopper_fw.compiler import replan_verify as rv
    from hopper_fw.compiler.target import qemu_available

    man, report = run.man, run.report
    if man.replan is None:
        return
    states = rv.liftoff_states(man, run.replan_states)
    S = len(states.ticks)
    m = rv.mirror(man, states)
    src = rv.sources(man)
    fig: dict = {"states": S, "seed": rv.SEED}
    try:
        host = rc.run_host(src, man.name, states.liftoff, states.goal, states.ticks)
        same = rv.same_as_mirror(host, m)
        report.add("re-plan: gcc gives the mirror's plans bit for bit", bool(same.all()),
                   f"{int(same.sum())} of {S} liftoff states")  # fmt: skip
    except RuntimeError as exc:
        report.add("re-plan: gcc gives the mirror's plans bit for bit", False, str(exc))
    if qemu_available():
        try:
            tgt = rc.run_target(src, man.name, states.liftoff, states.goal, states.ticks)
            same = rv.same_as_mirror(tgt, m)
            ins = tgt.instructions
            fig["instructions"] = {"median": float(np.median(ins)), "worst": int(ins.max())}
            fig["stack"] = tgt.stack
            fig["flash"] = rc.flash_bytes(src, man.name)
            report.add(
                "re-plan: mps2-an386 (Cortex-M4F) gives the mirror's plans bit for bit",
                bool(same.all()),
                f"{int(same.sum())} of {S}; instructions per replan median"
                f" {fig['instructions']['median']:.0f}, worst {fig['instructions']['worst']}"
                f" ({fig['instructions']['worst'] / 168e3:.3f} ms at 168 MHz); stack"
                f" {tgt.stack} B, flash {fig['flash']} B",
            )
        except RuntimeError as exc:
            report.add("re-plan: mps2-an386 gives the mirror's plans bit for bit", False,
                       str(exc).splitlines()[0])  # fmt: skip
    else:
        report.notes.append("re-plan on mps2-an386 not run: QEMU or arm-none-eabi-gcc missing")
    p = rv.played(man, states, m)
    ok = m.status == rp.CONVERGED
    converged = (m.status & (rp.NOT_CONVERGED | rp.SINGULAR)) == 0
    fig.update(
        converged=float(converged.mean()),
        passed=float(ok.mean()),
        iterations=np.bincount(m.iterations[converged], minlength=rp.MAX_ITERATIONS + 1).tolist(),
        goal_error=float(np.nanmax(p.goal_error)) if ok.any() else None,
        energy=[float(np.nanmin(p.energy)), float(np.nanmax(p.energy))]
        if np.isfinite(p.energy).any() else None,
    )  # fmt: skip
    words: dict[str, int] = {}
    for v in m.status[~ok].tolist():
        words[rp.status_text(int(v))] = words.get(rp.status_text(int(v)), 0) + 1
    fig["flagged"] = words
    flagged = ", ".join(f"{n} {w}" for w, n in sorted(words.items())) or "none"
    detail = (f"{int(ok.sum())} of {S} passed ({100 * converged.mean():.1f} % converged in at"
              f" most {rp.MAX_ITERATIONS} steps; flagged: {flagged})")  # fmt: skip
    err = p.goal_error[ok]
    report.add(f"re-plan: every passed plan reaches the goal within {rv.GOAL_TOLERANCE:g}",
               bool(np.all(err <= rv.GOAL_TOLERANCE)),
               detail + (f"; worst {err.max():.3g}" if ok.any() else ""))  # fmt: skip
    e = p.energy[ok]
    found = np.isfinite(e)
    report.add(
        f"re-plan: energy within {100 * rv.ENERGY_TOLERANCE:g} % of the host planner's optimum",
        bool(np.all(e[found] <= rv.ENERGY_TOLERANCE)),
        f"{int(found.sum())} compared"
        + (f", ratio - 1 from {e[found].min():.2e} to {e[found].max():.2e}" if found.any() else ""),
    )
    report.add("re-plan: both ends exactly 0 (ticks 0, N, N + 1)", bool(p.ends_zero.all()),
               f"{int(ok.sum())} plans")  # fmt: skip
    report.add("re-plan: the limit test is right whenever it passes a plan",
               bool(p.limits_held[ok].all()),
               "rates within their caps, l within l_range, setpoints in their type")  # fmt: skip
    report.figures["replan"] = fig


CHECKS: tuple[Callable[[Run], object], ...] = (
    _sources,
    _plan_matches,
    _harness,
    _macros,
    _per_axis,
    _dynamics,
    _library_grid,
    _cortex_m4,
    _on_target,
    _replan,
)
"""The checks, in order; each adds its lines to the report (STOP: the rest cannot run)."""
