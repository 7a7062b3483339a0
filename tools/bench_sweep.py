#!/usr/bin/env python3
"""Sweep benchmark: random maneuvers planned by ``plan`` and by an independent reference.

    .venv/bin/python tools/bench_sweep.py [--k 40] [--seed 0] [--ref-starts 60]
    .venv/bin/python tools/bench_sweep.py --set unreachable [--ref-starts 16]

K random maneuvers (random robot, duration, start, goal and family), half of them
limited: the leg starting at its lower stop, the goal on a stop, rate limits at
90 % of the free optimum's peaks, l capped below the free optimum's excursion, or
a combination.  Each is planned by :func:`hopper_fw.planner.plan` and solved by
``sweep_reference.reference_solve`` (Bernstein basis, nested quadrature, dense-scan
limits, random starts: no code shared with the planner).

Prints the success rate, false "unreachable" count (the reference reached a goal the
planner called unreachable), the distribution of the energy gap
(plan - reference) / reference, and the time per plan.  Targets (issue 8): no
false "unreachable"; gap <= 1e-6 in >= 99 % of the cases.

``--set unreachable``: touchdown_prep variants whose goal lies beyond the limits
(:func:`unreachable_cases`), each planned as a single plan (the planner's normal path, to
its PlanningError and certified evidence) and its closest max |q(T) - qf| compared with
``sweep_reference.reference_closest``'s.  Prints per case the seconds, both residuals,
their ratio and the binding limits; then the largest ratio and the mean seconds per case.
Target (issue 19): no reported residual more than 10 % above the reference's; exits 1
(FAIL) otherwise, or where the planner does not call a case unreachable.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace

import numpy as np
from sweep_reference import reference_closest, reference_solve

from hopper_fw.errors import PlanningError
from hopper_fw.model import Limits, Maneuver, Robot, State
from hopper_fw.planner import PlannerConfig, PSOOptions, plan
from hopper_fw.planner.config import Parametrization
from hopper_fw.planner.result import UNREACHABLE
from hopper_fw.profile import load_profile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOUCHDOWN = os.path.join(ROOT, "profiles", "touchdown_prep.yaml")
RATIO = 1.10
"""Largest reported / reference closest residual accepted (issue 19)."""

FAMILIES = (
    Parametrization("knots", 5, 5, False),  # the paper's
    Parametrization("legendre", None, 7, False),
    Parametrization("legendre", None, 9, False),
    Parametrization("legendre", None, 7, True),
)
KINDS = (
    "start at lower stop",
    "goal on a stop",
    "rates at 90 %",
    "l capped",
    "start at stop + rates",
)


def random_maneuver(rng: np.random.Generator) -> Maneuver:
    robot = Robot(rng.uniform(2.0, 25.0), rng.uniform(2.0, 12.0), rng.uniform(0.2, 0.7))
    start = State(rng.uniform(-0.5, 0.5), rng.uniform(-0.1, 0.1), rng.uniform(-0.3, 0.3))
    psi = start.psi + rng.uniform(-0.8, 0.8)
    lf = max(start.l + rng.uniform(-0.2, 0.2), -robot.upper_leg_length + 0.05)  # l + d > 0
    goal = State(psi, lf, start.theta + rng.uniform(-0.3, 0.3))
    return Maneuver(robot, rng.uniform(1.0, 6.0), start, goal)


def limited(man: Maneuver, free, kind: str, rng: np.random.Generator) -> Maneuver:
    """A limited variant of ``man`` built from its free optimum ``free`` (a PlanResult)."""
    l0, lf = man.start.l, man.goal.l
    lmin, lmax = free.trajectory.l_range()
    p1, p2 = free.trajectory.peak_rates()
    room = rng.uniform(0.05, 0.3)
    rates: dict[str, float] = {}
    if kind == "start at lower stop":  # (at the upper stop when the goal lies below)
        span = (l0, max(lmax, lf) + room) if lf >= l0 else (min(lmin, lf) - room, l0)
    elif kind == "goal on a stop":
        span = (min(lmin, l0) - room, lf) if lf >= l0 else (lf, max(lmax, l0) + room)
    elif kind == "rates at 90 %":
        span, rates = None, {"psi_rate": 0.9 * p1, "l_rate": 0.9 * p2}
    elif kind == "l capped":
        top = max(l0, lf)
        hi = top + 0.5 * (lmax - top) if lmax > top + 1e-3 else top + 0.01
        span = (min(lmin, l0, lf) - room, hi)
    else:
        span = (l0, max(lmax, lf) + room) if lf >= l0 else (min(lmin, lf) - room, l0)
        rates = {"l_rate": 0.9 * p2}
    if span is not None:  # l + d > 0: the leg cannot fold through the hip
        span = (max(span[0], -man.robot.upper_leg_length + 0.02), span[1])
    lim = Limits(l_range=span, **rates)
    return replace(man, limits=lim)


def cases(k: int, seed: int):
    """The sweep's maneuvers: (index, kind, parametrization, planner config, maneuver)."""
    rng = np.random.default_rng(seed)
    for i in range(k):
        par = FAMILIES[i % len(FAMILIES)]
        cfg = PlannerConfig(
            parametrization=par, pso=PSOOptions(iterations=300, bounds=(-2.0, 2.0), seed=i)
        )
        man = random_maneuver(rng)
        kind = "free"
        if i % 2 == 1:
            kind = KINDS[(i // 2) % len(KINDS)]
            man = limited(man, plan(man, cfg), kind, rng)
        yield i, kind, par, cfg, man


def unreachable_cases():
    """touchdown_prep variants beyond its limits: (name, maneuver, planner config)."""
    prof = load_profile(TOUCHDOWN)
    man, cfg, deg = prof.maneuver, prof.planner, math.pi / 180

    def goal(psi, theta):
        return replace(man, goal=replace(man.goal, psi=psi * deg, theta=theta * deg))

    def limits(**kw):
        return replace(man, limits=replace(man.limits, **kw))

    out = [
        ("goal psi 0 deg, theta -8 deg", goal(0, -8)),
        ("goal psi 30 deg, theta 0 deg", goal(30, 0)),
        ("goal psi 5 deg, theta -12 deg", goal(5, -12)),
        ("duration 0.25 s", replace(man, duration=0.25)),
        ("psi_rate 50 deg/s", limits(psi_rate=50 * deg)),
        ("l_rate 0.2 m/s", limits(l_rate=0.2)),
    ]
    return [(name, m, cfg) for name, m in out]


def closest_case(man, cfg, ref_starts: int, seed: int = 0):
    """One unreachable case: (seconds of the plan, its Failure or None where it planned,
    the reference's ReferenceClosest, the reference's seconds)."""
    t0 = time.perf_counter()
    try:
        plan(man, cfg)
        failure = None
    except PlanningError as exc:
        failure = exc.failure
    dt = time.perf_counter() - t0
    par = cfg.parametrization
    t0 = time.perf_counter()
    ref = reference_closest(man, par.degree, par.smooth_ends, starts=ref_starts, seed=seed)
    return dt, failure, ref, time.perf_counter() - t0


def main_unreachable(ref_starts: int) -> int:
    """The unreachable set (see the module docstring): 0 if it passes, else 1."""
    ratios, times, bad = [], [], []
    print(
        f"{'case':30s} {'plan s':>6s} {'reported':>16s} {'reference':>16s} {'ratio':>12s}"
        f" {'ref s':>6s}  binding (plan) / active (reference)"
    )
    for i, (name, man, cfg) in enumerate(unreachable_cases()):
        dt, failure, ref, ref_dt = closest_case(man, cfg, ref_starts, seed=i)
        times.append(dt)
        if failure is None or failure.kind != UNREACHABLE:
            what = "planned" if failure is None else failure.kind
            bad.append(f"{name}: {what}, not unreachable")
            print(f"{name:30s} {dt:6.2f} {what}: not unreachable; reference {ref.residual:.10g}")
            continue
        ev = failure.evidence
        ratio = ev.distance / ref.residual
        ratios.append(ratio)
        if ratio > RATIO:
            bad.append(f"{name}: ratio {ratio:.9f} > {RATIO}")
        cert = ev.certificate.how if ev.certificate else "none"
        print(
            f"{name:30s} {dt:6.2f} {ev.distance:16.10g} {ref.residual:16.10g} {ratio:12.9f}"
            f" {ref_dt:6.1f}  {', '.join(ev.binding) or 'none'} / {', '.join(ref.active) or 'none'}"
            f"  ({cert}; ref violation {ref.violation:.1e})",
            flush=True,
        )
    print()
    top = f"{max(ratios):.9f}" if ratios else "n/a"
    print(
        f"unreachable: {len(times)} cases; max ratio reported/reference {top}"
        f" (target <= {RATIO}); mean {np.mean(times):.2f} s per case;"
        f" reference {ref_starts} starts per case"
    )
    print("FAIL: " + "; ".join(bad) if bad else "PASS")
    return 1 if bad else 0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--set", choices=("sweep", "unreachable"), default="sweep", dest="which")
    ap.add_argument("--k", type=int, default=40, help="maneuvers (default 40)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--ref-starts",
        type=int,
        default=None,
        help="reference starts per maneuver (default 60; unreachable set 16)",
    )
    args = ap.parse_args()
    if args.which == "unreachable":
        sys.exit(main_unreachable(args.ref_starts or 16))
    ref_starts = args.ref_starts or 60
    rows = []
    for i, kind, par, cfg, man in cases(args.k, args.seed):
        t0 = time.perf_counter()
        try:
            res = plan(man, cfg)
            energy, error = res.energy, ""
        except PlanningError as exc:
            energy, error = float("nan"), str(exc)
        dt = time.perf_counter() - t0
        ref = reference_solve(man, par.degree, par.smooth_ends, starts=ref_starts, seed=1000 + i)
        gap = (energy - ref.energy) / ref.energy if ref.success and not error else float("nan")
        rows.append((i, kind, par, energy, ref, gap, dt, error))
        status = (
            ("unreachable" if error else f"gap {gap:+.2e}")
            if ref.success
            else ("both unreachable" if error else "reference found none")
        )
        print(
            f"{i:3d} {kind:22s} deg {par.degree:2d}{' smooth' if par.smooth_ends else '       '}"
            f" plan {dt * 1e3:6.0f} ms  E {energy:.10g}  ref {ref.energy:.10g}"
            f" ({ref.reached}/{ref.starts})  {status}",
            flush=True,
        )
    summarise(rows)


def summarise(rows) -> None:
    k = len(rows)
    planned = [r for r in rows if not r[7]]
    false_unreachable = [r for r in rows if r[7] and r[4].success]
    gaps = np.array([r[5] for r in rows if np.isfinite(r[5])])
    times = np.array([r[6] for r in rows])
    lim_times = np.array([r[6] for r in rows if r[1] != "free"])
    print()
    print(f"maneuvers: {k} ({sum(r[1] != 'free' for r in rows)} limited)")
    print(
        f"planned: {len(planned)}/{k} = {len(planned) / k:.1%};"
        f" reference reached: {sum(r[4].success for r in rows)}/{k}"
    )
    print(
        f"false 'unreachable': {len(false_unreachable)}"
        + "".join(f"\n  #{r[0]} {r[1]}: {r[7][:160]}" for r in false_unreachable)
    )
    if len(gaps):
        within = float(np.mean(gaps <= 1e-6))
        q = np.quantile(gaps, [0.0, 0.5, 0.9, 0.99, 1.0])
        print(
            f"energy gap (plan - ref) / ref over {len(gaps)} compared: min {q[0]:+.2e},"
            f" median {q[1]:+.2e}, p90 {q[2]:+.2e}, p99 {q[3]:+.2e}, max {q[4]:+.2e}"
        )
        print(f"gap <= 1e-6: {within:.1%} (target >= 99 %)")
    print(
        f"time per plan: median {np.median(times) * 1e3:.0f} ms, max {times.max() * 1e3:.0f} ms;"
        f" limited: median {np.median(lim_times) * 1e3:.0f} ms,"
        f" max {lim_times.max() * 1e3:.0f} ms"
        if len(lim_times)
        else ""
    )


if __name__ == "__main__":
    main()
