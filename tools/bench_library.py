#!/usr/bin/env python3
"""Maneuver-library benchmark: every figure measured in this one run, speeds as ratios.

    .venv/bin/python tools/bench_library.py [--sizes 100,1000,10000] [--baseline 100]

For each size, a grid over goal psi (-60..-30 deg) and goal theta (5..25 deg) of the
robot of profiles/library_example.yaml (degree-9 basis, T = 5 s at 1 kHz):

1. batched planning (swarm seeds on a coarse subgrid, continuation, fallbacks);
2. compile (quantisation, the bit-exact mirror check of every entry, the C sources);
3. verify (every maneuver through gcc, Cortex-M4 size, the blend, and QEMU mps2-an386
   when installed);
4. flash from arm-none-eabi-size, and the worst blend error (theta, rad);
5. the unbatched per-maneuver path (plan_many, its swarm and multi-start refinement for
   every maneuver) on ``--baseline`` maneuvers spread over the same grid, in this run:
   the ratio of per-maneuver planning times, and the largest energy difference between
   the two paths on those maneuvers.

``--gait`` runs profiles/hop_gait.yaml instead (goal psi x goal theta x duration, limits
active, gaps allowed): the time of each planning stage (seeds, continuation, gaps, gap
regions), gaps decided per second, compile and verify (QEMU included), flash, the blend's
theta bound, and the unbatched path (plan_many with gaps, no reach search, as the
library asks it) on ``--baseline`` points spread over the grid: its time per point
against the batch's, and whether each verdict (planned or gap) and energy agree.

``--touchdown`` runs the touchdown_prep 7 x 4 grid of issue 19 (goal psi 0..30 deg x goal
theta -12..0 deg, gaps allowed): its planning time (target: 60 s), every gap's
certificate, and every planned point against a single plan of it (energy, relative).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hopper_fw.compiler.build import compile_set  # noqa: E402
from hopper_fw.compiler.manifest import read_build  # noqa: E402
from hopper_fw.compiler.verify import verify_build  # noqa: E402
from hopper_fw.library import GridAxis  # noqa: E402
from hopper_fw.planner import plan_library_profile, plan_many  # noqa: E402
from hopper_fw.planner.planfile import loads_plan  # noqa: E402
from hopper_fw.planner.result import KKT, UNREACHABLE  # noqa: E402
from hopper_fw.planner.solve import plan  # noqa: E402
from hopper_fw.profile import load_profile  # noqa: E402

SHAPES = {100: (10, 10), 1000: (40, 25), 10000: (100, 100)}


def profile_of(size: int):
    prof = load_profile(ROOT / "profiles" / "library_example.yaml")
    n_psi, n_theta = SHAPES[size]
    deg = math.pi / 180
    axes = (
        GridAxis("goal.psi", -60 * deg, -30 * deg, n_psi),
        GridAxis("goal.theta", 5 * deg, 25 * deg, n_theta),
    )
    return replace(prof, library=replace(prof.library, axes=axes))


def pipeline(prof, progress=None):
    """Plans, compiles and verifies a library profile as `hopper-fw library` does:
    (results, stats, verify report, (plan, compile, verify) seconds)."""
    t0 = time.perf_counter()
    results, stats, text = plan_library_profile(prof, progress)
    t_plan = time.perf_counter() - t0
    lib = loads_plan(text)
    t0 = time.perf_counter()
    build = compile_set(lib, prof.firmware, prof.sha256)
    t_compile = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="bench-library-") as tmp:
        for name, body in {**build.files, f"{prof.name}.plan.json": text}.items():
            Path(tmp, name).write_text(body)
        t0 = time.perf_counter()
        report = verify_build(read_build(tmp), lib)
        t_verify = time.perf_counter() - t0
    return results, stats, report, (t_plan, t_compile, t_verify)


def run(size: int, baseline: int) -> dict:
    prof = profile_of(size)
    results, stats, report, (t_plan, t_compile, t_verify) = pipeline(prof)
    # the unbatched path on maneuvers spread over the grid, in this run
    maneuvers = prof.library.maneuvers(prof.maneuver)
    picks = np.unique(np.linspace(0, size - 1, min(baseline, size)).round().astype(int))
    t0 = time.perf_counter()
    alone = plan_many([maneuvers[k] for k in picks], prof.planner)
    t_alone = (time.perf_counter() - t0) / len(picks)
    gap = max(
        abs(results[k].energy - r.energy) / r.energy for k, r in zip(picks, alone, strict=True)
    )
    flash = report.figures.get("flash", {})
    return {
        "size": size,
        "ok": report.ok,
        "failed": report.failed,
        "plan": t_plan,
        "compile": t_compile,
        "verify": t_verify,
        "per_maneuver_batched": t_plan / size,
        "per_maneuver_alone": t_alone,
        "baseline": len(picks),
        "energy_gap": gap,
        "stats": stats,
        "flash_total": flash.get("total"),
        "flash_per": flash.get("per_maneuver"),
        "blend": report.figures.get("blend_theta_error"),
        "target": report.figures.get("target"),
        "on_target": any(c.name.startswith("runs on an emulated") for c in report.checks),
    }


class Stages:
    """A progress callback that records when each planning stage last reported (s)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.last: dict[str, float] = {}

    def __call__(self, fraction: float, stage: str) -> None:
        name = stage.split(":")[0]
        self.last[name] = time.perf_counter() - self.t0

    def durations(self, total: float) -> dict[str, float]:
        """Each stage's time: from the previous stage's last report to its own; what
        follows the last report (the gap regions' reach search, the plan document) as
        "regions"."""
        out, before = {}, 0.0
        for name, at in sorted(self.last.items(), key=lambda kv: kv[1]):
            out[name], before = at - before, at
        out["regions"] = total - before
        return out


def _solved(r) -> bool:
    return not isinstance(r, Exception)


def run_gait(baseline: int) -> int:
    """hop_gait: stages, gaps per second, compile, verify, flash, blend, batched vs alone."""
    prof = load_profile(ROOT / "profiles" / "hop_gait.yaml")
    stages = Stages()
    results, stats, report, (t_plan, t_compile, t_verify) = pipeline(prof, stages)
    count = len(results)
    gaps = [k for k, r in enumerate(results) if not _solved(r)]
    certified = sum(results[k].failure.evidence.certificate.how == KKT for k in gaps)
    per = stages.durations(t_plan)
    total = t_plan + t_compile + t_verify
    on_target = any(c.name.startswith("runs on an emulated") for c in report.checks)
    print(
        f"hop_gait: {count} points, {count - len(gaps)} planned, {len(gaps)} gaps"
        f" ({certified} KKT-certified), {len(stats.regions)} gap regions"
    )
    print(
        f"  plan {t_plan:.1f} s ("
        + ", ".join(f"{k} {v:.1f} s" for k, v in per.items())
        + f"), compile {t_compile:.1f} s, verify {t_verify:.1f} s"
        f"{' (with QEMU)' if on_target else ' (no QEMU)'}, total {total:.1f} s (target 90 s);"
        f" verify {'passed' if report.ok else 'FAILED: ' + ', '.join(report.failed)}"
    )
    gap_time = per.get("gaps", 0.0)
    print(
        f"  gaps: {len(gaps)} decided in the gaps stage's {gap_time:.1f} s"
        f" ({len(gaps) / max(gap_time, 1e-9):.1f} gaps per second, target >= 2);"
        f" {len(gaps) / t_plan:.1f} gaps per second of the whole plan"
    )
    flash = report.figures.get("flash", {})
    bound = report.figures.get("blend_theta_bound")
    print(
        f"  flash {flash.get('total')} B ({flash.get('per_maneuver')} B per maneuver);"
        f" blend theta bound {'n/a' if bound is None else f'{bound:.2e} rad'}"
    )
    picks = np.unique(np.linspace(0, count - 1, min(baseline, count)).round().astype(int))
    maneuvers = prof.library.maneuvers(prof.maneuver)
    t0 = time.perf_counter()
    alone = plan_many([maneuvers[k] for k in picks], prof.planner, gaps=True, explain=False)
    t_alone = (time.perf_counter() - t0) / len(picks)
    agree = sum(_solved(a) == _solved(results[k]) for k, a in zip(picks, alone, strict=True))
    both = [(results[k], a) for k, a in zip(picks, alone, strict=True) if _solved(a)]
    both = [(b, a) for b, a in both if _solved(b)]
    energy = max((abs(b.energy - a.energy) / a.energy for b, a in both), default=0.0)
    print(
        f"  per point: batched {t_plan / count * 1e3:.0f} ms, unbatched {t_alone * 1e3:.0f} ms"
        f" (on {len(picks)} points): {t_alone / (t_plan / count):.1f}x; verdicts agree on"
        f" {agree} of {len(picks)}; largest energy difference {energy:.1e} (relative)"
    )
    ok = report.ok and agree == len(picks) and total <= 90.0
    return 0 if ok else 1


def run_touchdown() -> int:
    """The 7 x 4 touchdown_prep grid: time, certificates, planned points against single plans."""
    from hopper_fw.library import LibrarySpec

    prof = load_profile(ROOT / "profiles" / "touchdown_prep.yaml")
    deg = math.pi / 180
    axes = (
        GridAxis("goal.psi", 0.0, 30 * deg, 7),
        GridAxis("goal.theta", -12 * deg, 0.0, 4),
    )
    spec = LibrarySpec(axes, gaps="allow", storage="coefficients")
    prof = replace(prof, library=spec)
    t0 = time.perf_counter()
    results, stats, _ = plan_library_profile(prof)
    t_plan = time.perf_counter() - t0
    gaps = [k for k, r in enumerate(results) if not _solved(r)]
    certified = sum(
        results[k].failure.kind == UNREACHABLE
        and results[k].failure.evidence.certificate.how == KKT
        for k in gaps
    )
    maneuvers = spec.maneuvers(prof.maneuver)
    worst, mismatched = 0.0, []
    t0 = time.perf_counter()
    for k, r in enumerate(results):
        if not _solved(r):
            continue
        single = plan(maneuvers[k], prof.planner)
        worst = max(worst, abs(single.energy - r.energy) / single.energy)
        if abs(single.energy - r.energy) > 1e-6 * single.energy:
            mismatched.append(k)
    t_single = time.perf_counter() - t0
    planned = len(results) - len(gaps)
    print(
        f"touchdown_prep 7 x 4: planned {planned}, {len(gaps)} gaps ({certified} KKT-certified),"
        f" {len(stats.regions)} regions, in {t_plan:.1f} s (target 60 s;"
        f" {t_plan / max(len(gaps), 1):.2f} s per gap, target 0.5 s)"
    )
    print(
        f"  planned points against single plans ({t_single:.1f} s): largest energy difference"
        f" {worst:.1e} (relative), {len(mismatched)} above 1e-6"
    )
    ok = t_plan <= 60.0 and certified == len(gaps) and not mismatched
    return 0 if ok else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,10000", help="library sizes (100, 1000, 10000)")
    ap.add_argument("--baseline", type=int, default=100, help="maneuvers planned unbatched")
    ap.add_argument("--gait", action="store_true", help="profiles/hop_gait.yaml instead")
    ap.add_argument("--touchdown", action="store_true", help="the 7 x 4 touchdown_prep grid")
    args = ap.parse_args(argv)
    if args.gait or args.touchdown:
        print(f"bench_library: {os.cpu_count()} CPUs")
        codes = []
        if args.touchdown:
            codes.append(run_touchdown())
        if args.gait:
            codes.append(run_gait(args.baseline))
        return max(codes)
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"bench_library: {os.cpu_count()} CPUs; sizes {sizes}; unbatched on {args.baseline}")
    rows = []
    for size in sizes:
        r = run(size, args.baseline)
        rows.append(r)
        total = r["plan"] + r["compile"] + r["verify"]
        print(
            f"{size:>6} maneuvers: plan {r['plan']:7.1f} s, compile {r['compile']:6.1f} s,"
            f" verify {r['verify']:6.1f} s, total {total:7.1f} s; verify "
            f"{'passed' if r['ok'] else 'FAILED: ' + ', '.join(r['failed'])}"
            f"{' (with QEMU)' if r['on_target'] else ' (no QEMU)'}"
        )
        s = r["stats"]
        print(
            f"        batch: {s.seeds} seeds, {s.continued} continued, {s.fallbacks} alone,"
            f" {s.gaps} gaps, {s.local_solves} local solves"
        )
        print(
            f"        planning per maneuver: batched {r['per_maneuver_batched'] * 1e3:.1f} ms,"
            f" unbatched {r['per_maneuver_alone'] * 1e3:.1f} ms (on {r['baseline']}):"
            f" {r['per_maneuver_alone'] / r['per_maneuver_batched']:.1f}x;"
            f" largest energy difference {r['energy_gap']:.1e} (relative)"
        )
        target = r["target"] or {}
        print(
            f"        flash {r['flash_total']} B ({r['flash_per']} B per maneuver),"
            f" worst blend theta error {r['blend']:.2e} rad,"
            f" {target.get('instructions_per_vel_at', 'n/a')} instructions per vel_at"
        )
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
