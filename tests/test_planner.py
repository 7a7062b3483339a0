import math
from dataclasses import replace

import numpy as np
import pytest

from hopper_fw.errors import PlanningError
from hopper_fw.model import Limits, Maneuver, Robot, State
from hopper_fw.planner import PlannerConfig, PSOOptions, plan, plan_many
from hopper_fw.planner.basis import Parametrization
from hopper_fw.planner.fastpath import FastPath, PenaltyObjective, Physics
from hopper_fw.planner.planfile import dumps_plan
from hopper_fw.planner.pso import minimize_pso
from hopper_fw.planner.refine import RefineOptions, Refiner


def test_paper_example_reaches_the_goal_exactly(paper_plan, paper_maneuver):
    sim = paper_plan.trajectory.simulate()
    goal = paper_maneuver.goal.as_array()
    assert np.max(np.abs(sim.y[:, -1] - goal)) <= 1e-9
    assert paper_plan.terminal_error <= 1e-9
    u = paper_plan.trajectory.controls(np.array([0.0, 5.0]))
    assert np.all(u == 0.0)
    assert paper_plan.trajectory.psi_poly[0] == 0.0


def test_refined_energy_is_the_family_optimum(paper_plan, paper_maneuver):
    # an independent dense multi-start over the same family
    par = paper_plan.config.parametrization
    ref = Refiner(par.zero_end, paper_maneuver, RefineOptions())
    rng = np.random.default_rng(12345)
    best = min(ref.run([rng.normal(0, s, 2 * par.zero_end.size)
                        for s in (0.05, 0.2, 0.5) for _ in range(15)])[0].fun, np.inf)
    assert paper_plan.energy <= best * (1 + 1e-9)
    assert paper_plan.energy == pytest.approx(best, rel=1e-9)


def test_refined_energy_not_above_penalty_pso(paper_plan, paper_maneuver):
    paper = plan(paper_maneuver, replace(paper_plan.config, method="paper"))
    assert paper.refinement is None
    assert paper_plan.energy <= paper.energy
    # the penalty PSO never reaches the goal exactly
    assert paper.terminal_error > 1e-6
    assert np.all(paper.trajectory.controls(np.array([0.0, 5.0])) == 0.0)


def test_same_seed_same_plan(paper_maneuver):
    cfg = PlannerConfig(pso=PSOOptions(iterations=120, seed=5))
    a = dumps_plan(plan(paper_maneuver, cfg), "x")
    b = dumps_plan(plan(paper_maneuver, cfg), "x")
    assert a == b
    c = dumps_plan(plan(paper_maneuver, replace(cfg, pso=PSOOptions(iterations=120, seed=6))), "x")
    assert c != a


def test_pso_history_is_monotone_and_positions_stay_in_bounds(paper_maneuver):
    par = Parametrization()
    obj = PenaltyObjective(FastPath(par.zero_end, par.decode), paper_maneuver, 1e4)
    seen = []
    opts = PSOOptions(iterations=50, bounds=(-0.5, 0.5), velocity_clamp=0.05)

    def cb(i, state):
        seen.append((state.position.min(), state.position.max(), np.abs(state.velocity).max()))

    res, state = minimize_pso(obj, 2 * par.dim, opts, np.random.default_rng(0), callback=cb)
    assert np.all(np.diff(res.history) <= 0)
    assert res.history[-1] == res.fun
    assert all(lo >= -0.5 and hi <= 0.5 and v <= 0.05 for lo, hi, v in seen)
    assert res.nfev == 51 * 15


def test_penalty_objective_matches_the_plain_formula(paper_maneuver):
    par = Parametrization()
    path = FastPath(par.zero_end, par.decode)
    limited = replace(paper_maneuver, limits=Limits(0.1, 0.05, (-0.1, 0.3)))
    x = np.random.default_rng(3).uniform(-1, 1, (7, 2 * par.dim))
    for man in (paper_maneuver, limited):
        obj = PenaltyObjective(path, man, 1e3)
        final, energy = path.evaluate(x, Physics.single(man))
        plain = energy + 1e3 * ((final - man.goal.as_array()) ** 2).sum(-1)
        if man.limits.any:
            assert np.all(obj(x) > plain)
        else:
            assert np.allclose(obj(x), plain, rtol=1e-12)
    batch = PenaltyObjective(path, [paper_maneuver, limited], 1e3)
    xb = np.stack([x, x])
    assert np.allclose(batch(xb)[0], PenaltyObjective(path, paper_maneuver, 1e3)(x), rtol=1e-13)
    assert np.allclose(batch(xb)[1], PenaltyObjective(path, limited, 1e3)(x), rtol=1e-13)


def _random_maneuvers(k, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(k):
        robot = Robot(rng.uniform(5, 20), rng.uniform(5, 12), rng.uniform(0.3, 0.7))
        goal = State(rng.uniform(-0.8, 0.8), rng.uniform(-0.1, 0.25), rng.uniform(-0.3, 0.3))
        out.append(Maneuver(robot, rng.uniform(3, 6), State(), goal))
    return out


def test_plan_many_reaches_every_goal():
    mans = _random_maneuvers(6)
    cfg = PlannerConfig(pso=PSOOptions(iterations=200), refine=RefineOptions(starts=6))
    results = plan_many(mans, cfg)
    assert len(results) == 6
    for man, res in zip(mans, results, strict=True):
        assert res.maneuver is man
        assert res.terminal_error <= 1e-9
        assert np.max(np.abs(res.trajectory.simulate().y[:, -1] - man.goal.as_array())) <= 1e-9
        assert res.swarm.history.shape == (201,)


@pytest.mark.parametrize("limits", [Limits(psi_rate=0.22), Limits(l_rate=0.25),
                                    Limits(l_range=(-0.05, 0.44))])
def test_limits_hold_everywhere_and_are_active(paper_maneuver, paper_plan, limits):
    res = plan(replace(paper_maneuver, limits=limits))
    t = np.linspace(0, 5, 20001)
    q, u = res.trajectory.at_time(t)
    peak = res.trajectory.peak_rates()
    lo, hi = res.trajectory.l_range()
    if limits.psi_rate:
        assert np.abs(u[:, 0]).max() <= limits.psi_rate
        assert peak[0] == pytest.approx(limits.psi_rate, rel=1e-4)  # active
    if limits.l_rate:
        assert np.abs(u[:, 1]).max() <= limits.l_rate
        assert peak[1] == pytest.approx(limits.l_rate, rel=1e-4)
    if limits.l_range:
        assert q[:, 1].max() <= limits.l_range[1] and lo >= limits.l_range[0]
        assert hi == pytest.approx(limits.l_range[1], rel=1e-4)
    assert res.terminal_error <= 1e-9
    assert res.energy > paper_plan.energy  # a limit that binds costs energy


def test_unreachable_goal_is_a_planning_error_naming_residual_and_limits():
    man = Maneuver(Robot(16.66, 10.0, 0.5), 5.0, State(), State(-math.pi / 4, 0.25, math.pi / 12),
                   Limits(psi_rate=0.05))
    with pytest.raises(PlanningError) as info:
        plan(man, PlannerConfig(pso=PSOOptions(iterations=100), refine=RefineOptions(starts=3)))
    msg = str(info.value)
    assert "|q(T) - qf| = " in msg and "binding there: psi_rate" in msg
    assert "\n" not in msg
