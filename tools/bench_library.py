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


def run(size: int, baseline: int) -> dict:
    prof = profile_of(size)
    t0 = time.perf_counter()
    results, stats, text = plan_library_profile(prof)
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,10000", help="library sizes (100, 1000, 10000)")
    ap.add_argument("--baseline", type=int, default=100, help="maneuvers planned unbatched")
    args = ap.parse_args(argv)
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
