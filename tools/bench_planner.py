#!/usr/bin/env python3
"""Planner benchmark: every figure measured in this one run, speeds as ratios.

    .venv/bin/python tools/bench_planner.py [--quick]

1. the paper's PSO (15 particles x 600 iterations) on the paper example, median of runs;
2. the full refined plan (PSO + exact multi-start refinement), median of runs;
3. plan_many on 100 and 1000 maneuvers (one vectorised swarm);
4. a straightforward port of the paper's approach (the same PSO, every evaluation
   fitting the quintic and integrating eq. 3 with solve_ivp), on a reduced
   iteration count, and the speed ratio per evaluation against (1).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp

from hopper_fw.model import Maneuver, Robot, State
from hopper_fw.planner import PlannerConfig, plan, plan_many
from hopper_fw.planner.objective import PenaltyObjective
from hopper_fw.planner.physics import FastPath
from hopper_fw.planner.pso import minimize_pso

PAPER = Maneuver(Robot(16.66, 10.0, 0.5), 5.0, State(), State(-math.pi / 4, 0.25, math.pi / 12))


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def paper_pso(config: PlannerConfig):
    par = config.parametrization
    obj = PenaltyObjective(
        FastPath(par.zero_end, par.decode, nodes=config.nodes), PAPER, config.penalty
    )
    return minimize_pso(obj, 2 * par.dim, config.pso, np.random.default_rng(config.pso.seed))[0]


class NaivePort:
    """The paper's approach as a straightforward port: per candidate, fit the
    quintic through the knots with numpy.polyfit and integrate eq. 3 with
    solve_ivp (its default RK45 and tolerances)."""

    def __init__(
        self,
        maneuver: Maneuver,
        segments: int = 5,
        penalty: float = 1e4,
        rtol: float = 1e-3,
        atol: float = 1e-6,
    ):
        self.m = maneuver
        self.tol = (rtol, atol)
        self.t_knots = np.linspace(0.0, maneuver.duration, segments + 1)
        self.penalty = penalty
        self.calls = 0

    def one(self, x: np.ndarray) -> float:
        self.calls += 1
        half = len(x) // 2
        k1 = np.concatenate([[0.0], x[:half], [0.0]])
        k2 = np.concatenate([[0.0], x[half:], [0.0]])
        p1 = np.polyfit(self.t_knots, k1, 5)
        p2 = np.polyfit(self.t_knots, k2, 5)
        r = self.m.robot

        def rhs(t, q):
            u1, u2 = np.polyval(p1, t), np.polyval(p2, t)
            return [u1, u2, -r.k(q[1]) * u1, u1 * u1 + u2 * u2]

        sol = solve_ivp(
            rhs,
            (0.0, self.m.duration),
            [*self.m.start.as_array(), 0.0],
            rtol=self.tol[0],
            atol=self.tol[1],
        )
        q = sol.y[:3, -1]
        self.last_final = q
        return float(sol.y[3, -1] + self.penalty * np.sum((q - self.m.goal.as_array()) ** 2))

    def __call__(self, xs: np.ndarray) -> np.ndarray:
        return np.array([self.one(x) for x in xs])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = ap.parse_args()
    rep = 3 if args.quick else 7
    cfg = PlannerConfig()
    print("hopper-fw planner benchmark (all figures from this run)")

    t_pso, res = timed(lambda: paper_pso(cfg), rep)
    evals = res.nfev
    print(
        f"1. paper PSO 15 x 600 on the paper example: median {t_pso * 1e3:.1f} ms of {rep} runs"
        f" ({evals} evaluations, {t_pso / evals * 1e6:.2f} us each); target <= 25 ms:"
        f" {'met' if t_pso <= 0.025 else 'MISSED'}"
    )

    t_plan, pl = timed(lambda: plan(PAPER, cfg), max(3, rep - 2))
    print(
        f"2. refined plan (PSO + {cfg.refine.starts}-start SLSQP): median {t_plan * 1e3:.0f} ms;"
        f" energy {pl.energy:.10f}, |q(T)-qf| {pl.terminal_error:.1e}; target <= 300 ms:"
        f" {'met' if t_plan <= 0.3 else 'MISSED'}"
    )
    print(f"   ratio refined plan / paper PSO = {t_plan / t_pso:.1f}")

    rng = np.random.default_rng(0)

    def maneuvers(k):
        return [
            Maneuver(
                Robot(rng.uniform(5, 20), rng.uniform(5, 12), rng.uniform(0.3, 0.7)),
                rng.uniform(3, 6),
                State(),
                State(rng.uniform(-0.8, 0.8), rng.uniform(-0.1, 0.25), rng.uniform(-0.3, 0.3)),
            )
            for _ in range(k)
        ]

    paper_cfg = replace(cfg, method="paper")
    for k in (100, 1000):
        mans = maneuvers(k)
        t_k, _ = timed(lambda: plan_many(mans, paper_cfg), 1)  # noqa: B023
        line = (
            f"3. plan_many, {k} maneuvers in one swarm (15 x 600 each, paper method):"
            f" {t_k:.2f} s = {t_k / k * 1e3:.2f} ms per maneuver,"
            f" {t_k / (k * t_pso):.3f} x the single paper PSO per maneuver"
        )
        if k == 1000:
            line += f"; target <= 10 s: {'met' if t_k <= 10 else 'MISSED'}"
        print(line)
    mans = maneuvers(100)
    t_r, results = timed(lambda: plan_many(mans, cfg), 1)
    worst = max(r.terminal_error for r in results)
    print(
        f"   plan_many, 100 maneuvers, refined: {t_r:.2f} s ({t_r / 100 * 1e3:.0f} ms each),"
        f" worst |q(T)-qf| {worst:.1e}"
    )

    iters = 3 if args.quick else 10
    small = replace(cfg.pso, iterations=iters)
    per_fast = t_pso / evals
    par = cfg.parametrization
    exact = FastPath(par.zero_end, par.decode, nodes=128)
    probe = np.random.default_rng(2).uniform(-0.3, 0.3, 8)
    from hopper_fw.planner.physics import Physics

    reference = exact.evaluate(probe, Physics.single(PAPER))[0]
    swarm_path = FastPath(par.zero_end, par.decode, nodes=cfg.nodes)
    fast_err = np.max(np.abs(swarm_path.evaluate(probe, Physics.single(PAPER))[0] - reference))
    print(
        f"4. straightforward port (same PSO, solve_ivp per evaluation), {iters} iterations;"
        f" fast path error |q(T)| {fast_err:.0e}:"
    )
    for label, rtol, atol in (
        ("solve_ivp defaults (rtol 1e-3)", 1e-3, 1e-6),
        ("matched accuracy (rtol 1e-10)", 1e-10, 1e-12),
    ):
        naive = NaivePort(PAPER, rtol=rtol, atol=atol)
        t_naive, _ = timed(lambda: minimize_pso(naive, 8, small, np.random.default_rng(1)), 1)  # noqa: B023
        per_naive = t_naive / naive.calls
        naive.one(probe)
        err = np.max(np.abs(naive.last_final - reference))
        ratio = per_naive / per_fast
        print(
            f"   {label}: {per_naive * 1e3:.2f} ms per evaluation (error {err:.0e});"
            f" ratio {ratio:.0f}x; target >= 1500x: {'met' if ratio >= 1500 else 'MISSED'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
