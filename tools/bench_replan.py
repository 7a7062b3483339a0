#!/usr/bin/env python3
"""Re-plan benchmark (issue 24): every figure measured in this one run.

    .venv/bin/python tools/bench_replan.py [--build DIR ...] [--states N] [--seed S]

Without --build it builds profiles/library_example.yaml and profiles/hop_gait.yaml (the
latter with firmware.replan: true added) into a temporary directory.  For each build, on
N random liftoff states of verify's domain (hopper_fw.compiler.replan_verify):

1. the re-plan (the generated C's mirror; the C itself on QEMU's mps2-an386 for the
   instruction count): the played goal error (independent ZOH integration), the energy
   against the host planner's exact optimum, the Newton steps, the fraction flagged and
   why;
2. instructions per call on the emulated Cortex-M4 (SysTick under -icount), median and
   worst, the time they imply at 168 MHz (ODrive v3's STM32F405), the worst against the
   120,000 budget, the stack and the flash;
3. beside it, on the same states: the goal error of the library's blend and of its nearest
   entry, each played from the measured liftoff state for its own flight time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BUDGET = 120_000
"""Instructions per re-plan the issue allows (under 1 ms at 168 MHz, with margin)."""
MHZ = 168.0


def _build(profile: Path, out: Path, replan: bool) -> Path:
    from hopper_fw.cli import main

    text = profile.read_text()
    if replan and "replan: true" not in text:
        text = text.replace("firmware:\n", "firmware:\n  replan: true\n", 1)
    path = out / profile.name
    path.write_text(text)
    target = out / profile.stem
    if main(["library", str(path), "-o", str(target)]) != 0:
        sys.exit(f"bench_replan: building {profile.name} failed")
    return target


def _entry_error(man, states, i: int, values: dict, n: int) -> float:
    """The goal error (rad, m: the largest) of setpoints ``values`` played from state i."""
    from hopper_fw.model import zoh_final_state

    u = [values[a][:n] * man.axes[a].lsb for a in ("psi", "l")]
    q = zoh_final_state(man.robot, states.liftoff[i], u[0], u[1], 1.0 / man.rate_hz)
    return float(np.max(np.abs(q - states.goal[i])))


def _library_errors(man, states) -> tuple[np.ndarray, np.ndarray]:
    """Per state the goal error of the blend at the displacement and of the nearest entry."""
    from hopper_fw.compiler import replan as rp
    from hopper_fw.compiler.blend import blend_coefficients, blend_step
    from hopper_fw.compiler.form import eval_form
    from hopper_fw.library import nearest_index

    coefs, planned = rp.coefficient_arrays(man)
    view = rp.manifest_view(man)
    S = len(states.ticks)
    blend, nearest = np.full(S, np.nan), np.full(S, np.nan)
    index = {"psi": 0, "l": 1, "theta": 2}
    for i in range(S):
        goal_u = []
        for g in man.grid:
            if g.key == rp.DURATION_KEY:
                goal_u.append(int(round(states.ticks[i] * 1e6 / man.rate_hz)))
            else:
                k = index[g.key.split(".")[1]]
                value = view.start[k] + states.goal[i, k] - states.liftoff[i, k]
                goal_u.append(int(round((states.goal[i, k] if k == 1 else value) * 1e6)))
        d = blend_step(man.grid, goal_u)
        n = man.ticks[d]
        ok, c = blend_coefficients(man.grid, planned, coefs, goal_u)
        if ok:
            values = {
                a: eval_form(c[a][None], man.axes[a].frac_bits, n, man.s_mul[d], man.w_mul[d],
                             man.smooth_ends, man.axes[a].cap)[0]
                for a in ("psi", "l")
            }  # fmt: skip
            blend[i] = _entry_error(man, states, i, values, n)
        j = nearest_index(man.grid, goal_u)
        if planned[j]:
            nearest[i] = _entry_error(man, states, i, man.setpoints(j), man.ticks_of(j))
    return blend, nearest


def _library_start_convergence(man, states) -> np.ndarray:
    """(S,) bool: the mirror's Newton steps converge from the library's own maneuver, the
    re-plan's start before the start table: its blend at the displacement (in any
    duration's slice), else the planned maneuver nearest to it over the goal axes (in grid
    steps; ties: the lower index)."""
    from hopper_fw.compiler import replan as rp

    f = np.float32
    view = rp.manifest_view(man)
    t = view.tables(f)
    coefs, planned = rp.coefficient_arrays(man)
    liftoff, goal = states.liftoff.astype(f), states.goal.astype(f)
    x0, ok = rp.library_starts(view, liftoff, goal, states.ticks, coefs, planned)
    index = {"psi": 0, "l": 1, "theta": 2}
    goals = [(index[g.key.split(".")[1]], g) for g in man.grid if g.key != rp.DURATION_KEY]
    steps = np.array([[(i // g.stride) % g.steps for _, g in goals] for i in range(man.count)])
    cand = np.flatnonzero(planned)
    for i in np.flatnonzero(~ok):
        disp = states.goal[i] - states.liftoff[i]
        at = [(view.start[k] + disp[k] - g.start) / (g.stop - g.start) * (g.steps - 1)
              for k, g in goals]  # fmt: skip
        j = cand[np.argmin(((steps[cand] - np.array(at)) ** 2).sum(axis=1))]
        t_lib = f(man.ticks_of(int(j))) / f(view.rate_hz)
        for a, name in enumerate(("psi", "l")):
            scale = f(view.lsb[a] * 2.0 ** -view.frac[a]) * t_lib
            x0[i, a] = (coefs[name][j].astype(f) @ t.from_s) * scale
    sol = rp.newton(t, liftoff[:, 1], liftoff[:, 2] - goal[:, 2], (goal - liftoff)[:, :2], x0,
                    states.ticks)  # fmt: skip
    return (sol.status & (rp.NOT_CONVERGED | rp.SINGULAR)) == 0


def bench(build: Path, count: int, seed: int) -> None:
    from hopper_fw.compiler import replan as rp
    from hopper_fw.compiler import replan_check as rc
    from hopper_fw.compiler import replan_verify as rv
    from hopper_fw.compiler.manifest import read_build

    man = read_build(build)
    states = rv.liftoff_states(man, count, seed)
    t0 = time.perf_counter()
    m = rv.mirror(man, states)
    t_mirror = time.perf_counter() - t0
    src = rv.sources(man)
    tgt = rc.run_target(src, man.name, states.liftoff, states.goal, states.ticks)
    same = rv.same_as_mirror(tgt, m)
    p = rv.played(man, states, m)
    ok = m.status == rp.CONVERGED
    conv = (m.status & (rp.NOT_CONVERGED | rp.SINGULAR)) == 0
    blend, nearest = _library_errors(man, states)
    ins = tgt.instructions
    print(f"\n== {man.name}: {count} liftoff states (seed {seed}), {man.rate_hz} Hz")
    print(f"  mps2-an386 equals the mirror bit for bit: {int(same.sum())} of {count}")
    print(f"  converged within {rp.MAX_ITERATIONS} steps: {100 * conv.mean():.2f} %;"
          f" passed (limits met): {100 * ok.mean():.2f} %;"
          f" flagged: {100 * (~ok).mean():.2f} %")  # fmt: skip
    words: dict[str, int] = {}
    for v in m.status[~ok].tolist():
        words[rp.status_text(int(v))] = words.get(rp.status_text(int(v)), 0) + 1
    for w, n in sorted(words.items(), key=lambda kv: -kv[1]):
        print(f"    {n:5d}  {w}")
    hist = np.bincount(m.iterations[conv], minlength=rp.MAX_ITERATIONS + 1)
    print("  Newton steps (converged): " + ", ".join(f"{k}: {v}" for k, v in enumerate(hist) if v))
    lib = _library_start_convergence(man, states)
    print(f"  the same Newton steps from the library's own maneuver (its blend, else its nearest"
          f" planned; the start before the start table): converged {100 * lib.mean():.2f} %;"
          f" start table ({rp.start_entries(rp.manifest_view(man))} entries,"
          f" {man.replan['start_solved']} solved) / library start:"
          f" {conv.mean() / max(lib.mean(), 1e-9):.4f}")  # fmt: skip
    if ok.any():
        e = p.energy[ok]
        print(f"  goal error of the passed plans (ZOH, rad or m):"
              f" worst {np.nanmax(p.goal_error):.3g},"
              f" median {np.nanmedian(p.goal_error[ok]):.3g}")  # fmt: skip
        print(f"  energy / host optimum - 1: {np.nanmin(e):.2e} .. {np.nanmax(e):.2e}"
              f" ({int(np.isfinite(e).sum())} compared)")  # fmt: skip
    for name, err in (("blend", blend), ("nearest entry", nearest)):
        have = ok & np.isfinite(err)
        if have.any():
            ratio = np.median(err[have] / p.goal_error[have])
            print(f"  {name:13s} from the same states: goal error"
                  f" median {np.median(err[have]):.3g}, worst {err[have].max():.3g};"
                  f" median ratio to the re-plan's {ratio:.3g}")  # fmt: skip
    print(f"  instructions per replan (QEMU -icount, SysTick): median {np.median(ins):.0f},"
          f" worst {ins.max()} = {ins.max() / BUDGET:.3f} of the {BUDGET} budget;"
          f" {np.median(ins) / MHZ:.0f} us median, {ins.max() / MHZ:.0f} us worst"
          f" at {MHZ:g} MHz")  # fmt: skip
    print(f"  stack {tgt.stack} B, flash {rc.flash_bytes(src, man.name)} B (code and tables)")
    print(f"  the mirror: {1e3 * t_mirror / count:.2f} ms per state on this host (vectorised)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", action="append", type=Path, help="a library build with re-plan")
    ap.add_argument("--states", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=24)
    args = ap.parse_args()
    builds = args.build
    with tempfile.TemporaryDirectory(prefix="bench-replan-") as tmp:
        if not builds:
            out = Path(tmp)
            builds = [_build(ROOT / "profiles" / "library_example.yaml", out, True),
                      _build(ROOT / "profiles" / "hop_gait.yaml", out, True)]  # fmt: skip
        for b in builds:
            bench(b, args.states, args.seed)


if __name__ == "__main__":
    main()
