import math
import os
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hopper_fw.errors import PlanningError
from hopper_fw.model import Limits, Maneuver, Robot, State
from hopper_fw.planner import PlannerConfig, PSOOptions, plan, plan_many
from hopper_fw.planner.config import Parametrization, RefineOptions
from hopper_fw.planner.feasibility import closest
from hopper_fw.planner.objective import PenaltyObjective
from hopper_fw.planner.physics import FastPath, Physics
from hopper_fw.planner.planfile import dumps_plan
from hopper_fw.planner.pso import minimize_pso
from hopper_fw.planner.refine import Refiner
from hopper_fw.planner.result import (
    KKT,
    PLANNER_FAILED,
    UNREACHABLE,
    Extremum,
    Failure,
    Origin,
    PlanResult,
)
from tests.conftest import ROOT, tool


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
    best = min(
        ref.run(
            [rng.normal(0, s, 2 * par.zero_end.size) for s in (0.05, 0.2, 0.5) for _ in range(15)],
            lambda pool: closest(ref, pool),
        )[0].fun,
        np.inf,
    )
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


@pytest.mark.parametrize(
    "limits", [Limits(psi_rate=0.22), Limits(l_rate=0.25), Limits(l_range=(-0.05, 0.44))]
)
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
    man = Maneuver(
        Robot(16.66, 10.0, 0.5),
        5.0,
        State(),
        State(-math.pi / 4, 0.25, math.pi / 12),
        Limits(psi_rate=0.05),
    )
    with pytest.raises(PlanningError) as info:
        plan(man, PlannerConfig(pso=PSOOptions(iterations=100), refine=RefineOptions(starts=3)))
    msg = str(info.value)
    assert "|q(T) - qf| = " in msg and "binding there: psi_rate" in msg
    assert "\n" not in msg


def test_reachable_goal_that_no_optimum_accepts_is_not_called_unreachable(
    monkeypatch, paper_maneuver
):
    # the feasibility solve finds the goal, but (forced here) no optimum passes the
    # quarter-margin acceptance: the error must say so, not "unreachable"
    monkeypatch.setattr(Refiner, "accepts", lambda self, z: False)
    man = replace(paper_maneuver, limits=Limits(l_range=(0.0, 0.35)))
    with pytest.raises(PlanningError) as info:
        plan(man, PlannerConfig(pso=PSOOptions(iterations=50), refine=RefineOptions(starts=2)))
    msg = str(info.value)
    assert "unreachable" not in msg and "the goal is reachable within the limits" in msg
    assert "\n" not in msg


# --- limits at the edges (issue 8) ----------------------------------------------------


def _reference():
    """tools/sweep_reference.py: the independent solve the sweep benchmark uses."""
    return tool("sweep_reference")


def _holds_exactly(res):
    lim = res.maneuver.limits
    excess = res.trajectory.limit_excess(lim)
    assert all(e <= 0.0 for _, _, e in excess), excess
    t = np.linspace(0.0, res.maneuver.duration, 20001)
    q, u = res.trajectory.at_time(t)
    if lim.psi_rate is not None:
        assert np.abs(u[:, 0]).max() <= lim.psi_rate
    if lim.l_rate is not None:
        assert np.abs(u[:, 1]).max() <= lim.l_rate
    if lim.l_range is not None:
        assert lim.l_range[0] <= q[:, 1].min() and q[:, 1].max() <= lim.l_range[1]
    return {name: e for name, _, e in excess}


def test_leg_starting_at_its_lower_stop_plans_to_the_family_optimum(paper_maneuver):
    man = replace(paper_maneuver, limits=Limits(l_rate=0.25, l_range=(0.0, 0.35)))
    res = plan(man)  # the paper's profile otherwise (quintic, knots)
    excess = _holds_exactly(res)
    assert res.terminal_error <= 1e-9
    assert np.all(res.trajectory.controls(np.array([0.0, 5.0])) == 0.0)
    assert excess["l_min"] == 0.0  # l(0) = l0 = the stop, exactly
    assert -1e-8 < excess["l_rate"] <= 0.0 and -1e-8 < excess["l_max"] <= 0.0  # both active
    ref = _reference().reference_solve(man, 5, False, starts=12, seed=3)
    assert ref.success
    assert res.energy <= ref.energy * (1 + 1e-6)
    assert res.energy == pytest.approx(ref.energy, rel=1e-6)


@pytest.mark.parametrize("smooth", [False, True])
def test_goal_on_the_upper_stop(paper_maneuver, smooth):
    man = replace(paper_maneuver, limits=Limits(l_range=(-0.05, 0.25)))  # goal l = 0.25
    par = Parametrization("legendre", None, 7, smooth)
    res = plan(man, PlannerConfig(parametrization=par, pso=PSOOptions(iterations=200)))
    excess = _holds_exactly(res)
    assert res.terminal_error <= 1e-9
    assert -1e-9 <= excess["l_max"] <= 0.0  # l(T) on the stop, never past it, in rationals
    ref = _reference().reference_solve(man, 7, smooth, starts=8, seed=4)
    assert res.energy == pytest.approx(ref.energy, rel=1e-6)


def test_limit_excess_sees_a_crossing_of_one_ulp():
    from fractions import Fraction

    from hopper_fw.planner.trajectory import Trajectory

    # u2 = 0.3 tau (1 - tau) >= 0: l rises to its maximum at the end, l(T) = 0.3 T / 6
    traj = Trajectory(Robot(16.66, 10.0, 0.5), 0.7, State(), (0.0, 1.0, -1.0), (0.0, 0.3, -0.3))
    end = sum(traj.l_poly_exact())
    assert end == Fraction(0.3) * Fraction(0.7) / 6
    below = float(end)
    if below >= end:
        below = float(np.nextafter(below, -np.inf))
    above = float(np.nextafter(below, np.inf))
    assert below < end <= above
    crossed = {n: e for n, _, e in traj.limit_excess(Limits(l_range=(-1.0, below)))}
    kept = {n: e for n, _, e in traj.limit_excess(Limits(l_range=(-1.0, above)))}
    assert crossed["l_max"] > 0.0 and kept["l_max"] <= 0.0  # one ulp decides, both ways
    at_start = {n: e for n, _, e in traj.limit_excess(Limits(l_range=(0.0, 1.0)))}
    assert at_start["l_min"] == 0.0  # l(0) = l0 on the lower bound: kept, with equality
    rates = {n: e for n, _, e in traj.limit_excess(Limits(psi_rate=0.25))}
    assert rates["psi_rate"] == 0.0  # u1 = tau (1 - tau) peaks at exactly 1/4


@st.composite
def limited_maneuvers(draw):
    robot = Robot(draw(st.floats(4.0, 25.0)), draw(st.floats(3.0, 12.0)), draw(st.floats(0.3, 0.7)))
    start = State(draw(st.floats(-0.3, 0.3)), draw(st.floats(-0.05, 0.05)), 0.0)
    goal = State(
        start.psi + draw(st.floats(-0.8, 0.8)),
        start.l + draw(st.floats(-0.15, 0.15)),
        draw(st.floats(-0.25, 0.25)),
    )
    kind = draw(st.sampled_from(["lower stop", "upper stop", "rates", "cap"]))
    lo, hi = min(start.l, goal.l), max(start.l, goal.l)
    # room below lo stays above the hip (l > -d): min(l) >= -0.2 and d >= 0.3
    room = min(draw(st.floats(0.02, 0.2)), lo + robot.upper_leg_length - 0.01)
    if kind == "lower stop":  # the leg starts (or ends) on the lower stop
        lim = Limits(l_range=(lo, hi + room))
    elif kind == "upper stop":
        lim = Limits(l_range=(lo - room, hi))
    elif kind == "rates":
        lim = Limits(
            psi_rate=draw(st.floats(0.3, 1.0)) * abs(goal.psi - start.psi) / 3.0 + 0.05,
            l_rate=draw(st.floats(0.05, 0.3)),
        )
    else:
        lim = Limits(l_range=(lo - room, hi + 0.1 * room), l_rate=0.3)
    return Maneuver(robot, draw(st.floats(2.0, 6.0)), start, goal, lim)


@settings(max_examples=12, deadline=None)
@given(limited_maneuvers())
@example(  # start and goal on the lower stop: l(T) evaluated in floats read -4.7e-15
    Maneuver(
        Robot(4.0, 4.0, 0.3),
        3.78125,
        State(),
        State(0.0625, 0.0, 0.0),
        Limits(l_range=(0.0, 0.0625)),
    )
)
def test_random_limited_maneuvers_hold_their_limits_exactly(man):
    cfg = PlannerConfig(
        parametrization=Parametrization("legendre", None, 7),
        pso=PSOOptions(iterations=150, bounds=(-2.0, 2.0)),
    )
    try:
        res = plan(man, cfg)
    except PlanningError as exc:  # then it must say how close it got, and what binds
        assert "closest the family gets" in str(exc) and "binding there" in str(exc)
        return
    _holds_exactly(res)
    assert res.terminal_error <= 1e-9
    assert np.all(res.trajectory.controls(np.array([0.0, man.duration])) == 0.0)


def _sweep_case(index, seed=0):
    """Maneuver ``index`` of tools/bench_sweep.py's sweep ``seed``."""
    tool("sweep_reference")  # bench_sweep imports it by bare name
    for i, kind, par, cfg, man in tool("bench_sweep").cases(index + 1, seed):
        if i == index:
            return kind, par, cfg, man


@pytest.mark.slow
@pytest.mark.parametrize(
    "index,seed",
    # start at its stop, goal on a stop, rates at 90 %; then a start at the stop whose exact
    # solve stalled next to the optimum (46.30 against 38.97 before the fix)
    [(1, 0), (3, 0), (5, 0), (21, 1)],
)
def test_limited_sweep_cases_no_worse_than_the_reference(index, seed):
    kind, par, cfg, man = _sweep_case(index, seed)
    res = plan(man, cfg)
    _holds_exactly(res)
    ref = _reference().reference_solve(man, par.degree, par.smooth_ends, starts=4, seed=index)
    assert ref.success
    assert res.energy <= ref.energy * (1 + 1e-6), kind


def test_plan_many_with_gaps_lists_the_unreachable_and_plans_the_rest():
    # a library lists its unreachable points: the one that cannot be planned is its
    # PlanningError in place, the others are planned as ever
    robot, limits = Robot(16.66, 10.0, 0.5), Limits(psi_rate=0.05)
    near = Maneuver(robot, 5.0, State(), State(-0.1, 0.05, 0.02), limits)
    far = Maneuver(robot, 5.0, State(), State(-math.pi / 4, 0.25, math.pi / 12), limits)
    cfg = PlannerConfig(pso=PSOOptions(iterations=100), refine=RefineOptions(starts=3))
    got = plan_many([near, far, near], cfg, gaps=True)
    assert isinstance(got[1], PlanningError) and str(got[1]).startswith("maneuver 1: ")
    for res in (got[0], got[2]):
        assert res.terminal_error <= 1e-9 and res.trajectory.peak_rates()[0] <= 0.05
    with pytest.raises(PlanningError, match="^maneuver 1: "):
        plan_many([near, far], cfg)


# --- typed failures and origins ---------------------------------------------------------

FAST = PlannerConfig(pso=PSOOptions(iterations=100), refine=RefineOptions(starts=3))


def _far():
    """The paper example's goal, out of reach at psi_rate 0.05 rad/s within 5 s."""
    goal = State(-math.pi / 4, 0.25, math.pi / 12)
    return Maneuver(Robot(16.66, 10.0, 0.5), 5.0, State(), goal, Limits(psi_rate=0.05))


def test_an_unreachable_goal_is_a_typed_failure_with_its_evidence():
    with pytest.raises(PlanningError) as info:
        plan(_far(), FAST)
    f = info.value.failure
    assert isinstance(f, Failure) and f.kind == UNREACHABLE
    assert f.index is None and f.point is None and str(info.value) == f.line == f.message
    ev = f.evidence
    assert len(ev.residual) == 3 and max(abs(r) for r in ev.residual) == ev.distance
    assert ev.distance > FAST.refine.tolerance and ev.violation is None
    # certified before it is reported: a KKT point (multiplier of the right sign)
    assert ev.binding == ("psi_rate",) and dict(ev.multipliers)["psi_rate"] > 0.0
    # psi(T) is linear in the controls and the rate limit convex: a face of minima, not
    # a strict one (zero curvature on a 6-dimensional tangent space), yet a minimum
    assert ev.certificate.how == KKT and ev.certificate.curvature >= -1e-9
    assert ev.certificate.stationarity <= 1e-8 and ev.starts == ev.certificate.starts >= 1
    (psi,) = ev.limits
    assert isinstance(psi, Extremum) and psi.name == "psi_rate" and psi.limit == 0.05
    assert ev.reach.searched == ("duration", "psi_rate") and ev.reach.looser == 4.0
    found = dict(ev.reach.changes)
    assert found["duration"] > 5.0 and found["psi_rate"] > 0.05
    # the message is written from the record
    assert f"with duration {found['duration']:.4g} s or with psi_rate" in f.message
    assert f"minimised from {ev.starts} starts; binding there: psi_rate (multiplier" in f.message


def test_a_batch_failure_records_its_index_and_a_plan_its_origin():
    near = Maneuver(Robot(16.66, 10.0, 0.5), 5.0, State(), State(-0.1, 0.05, 0.02), _far().limits)
    got = plan_many([near, _far()], FAST, gaps=True)
    f = got[1].failure
    assert f.index == 1 and f.kind == UNREACHABLE and f.message.startswith("goal unreachable:")
    assert str(got[1]) == f.line == f"maneuver 1: {f.message}"
    assert isinstance(got[0], PlanResult) and got[0].origin == Origin("swarm")
    assert got[0].swarm.nit == 100 and got[0].refinement.nit > 0


def test_a_plan_crossing_a_limit_is_a_planner_failure_naming_it():
    with pytest.raises(PlanningError) as info:
        plan(_far(), replace(FAST, method="paper"))  # the penalty PSO keeps no limit exactly
    f = info.value.failure
    assert f.kind == PLANNER_FAILED and f.index is None
    name, t, excess = f.evidence.violation
    assert name == "psi_rate" and 0.0 <= t <= 5.0 and excess > 0.0
    assert f.evidence.limits[0].excess > 0.0 and f.evidence.reach is None
    assert f.message.startswith(f"paper plan violates psi_rate by {excess:.3g} at t = {t:.3f} s")


def test_a_reachable_goal_no_optimum_accepts_is_a_planner_failure(monkeypatch, paper_maneuver):
    monkeypatch.setattr(Refiner, "accepts", lambda self, z: False)
    man = replace(paper_maneuver, limits=Limits(l_range=(0.0, 0.35)))
    with pytest.raises(PlanningError) as info:
        plan(man, PlannerConfig(pso=PSOOptions(iterations=50), refine=RefineOptions(starts=2)))
    f = info.value.failure
    assert f.kind == PLANNER_FAILED and f.evidence.reach is None
    assert f.evidence.distance <= 1e-11 and f.evidence.starts == 4 * 2
    assert {e.name for e in f.evidence.limits} == {"l_min", "l_max"}


def _touchdown_grid():
    """touchdown_prep over goal.psi {5, 10, 15} deg x goal.theta {-12, -8, -4} deg: three
    reachable points, six beyond the rate limits and the leg's travel."""
    from hopper_fw.profile import load_profile

    prof = load_profile(os.path.join(ROOT, "profiles", "touchdown_prep.yaml"))
    deg = math.pi / 180
    mans = [
        replace(prof.maneuver, goal=replace(prof.maneuver.goal, psi=p * deg, theta=t * deg))
        for p in (5, 10, 15)
        for t in (-12, -8, -4)
    ]
    return mans, prof.planner


@pytest.fixture(scope="module")
def touchdown_grid():
    from hopper_fw.planner.batch import plan_grid

    mans, cfg = _touchdown_grid()
    results, stats = plan_grid(mans, (3, 3), cfg)
    return mans, cfg, results, stats


def test_a_limited_grid_decides_its_gaps_as_single_plans_do(touchdown_grid):
    mans, cfg, results, stats = touchdown_grid
    planned = [k for k, r in enumerate(results) if isinstance(r, PlanResult)]
    assert planned == [2, 4, 7] and stats.gaps == 6 and stats.fallbacks == 0
    for k, r in enumerate(results):
        if k in planned:  # the same optimum as a single plan of it
            assert r.energy == pytest.approx(plan(mans[k], cfg).energy, rel=1e-6)
            continue
        f = r.failure
        assert f.kind == UNREACHABLE and f.index == k and f.evidence.reach is None
        assert f.evidence.certificate.how == KKT and f.evidence.certificate.stationarity <= 1e-8
        assert dict(f.evidence.multipliers) and set(dict(f.evidence.multipliers)) <= set(
            f.evidence.binding
        )
        with pytest.raises(PlanningError) as alone:
            plan(mans[k], cfg)
        ev = alone.value.failure.evidence
        assert alone.value.failure.kind == UNREACHABLE
        assert f.evidence.distance == pytest.approx(ev.distance, rel=1e-6)


def test_gap_regions_are_connected_and_searched_once_each(touchdown_grid):
    mans, cfg, results, stats = touchdown_grid
    gaps = {k for k, r in enumerate(results) if isinstance(r, PlanningError)}
    regions = stats.regions
    assert sorted(k for g in regions for k in g.indices) == sorted(gaps)
    assert [g.indices for g in regions] == [(0, 1, 3, 6), (5, 8)]
    for g in regions:
        dist = {k: results[k].failure.evidence.distance for k in g.indices}
        assert g.nearest == min(dist, key=dist.get) and g.closest == (
            min(dist.values()),
            max(dist.values()),
        )
        # the search from the nearest point: each change found reaches that goal
        assert g.reach is not None and g.reach.searched[0] == "duration" and g.reach.changes
        what, value = g.reach.changes[0]
        assert what == "duration" and value > mans[g.nearest].duration
        longer = plan(replace(mans[g.nearest], duration=value * 1.001), cfg)
        assert longer.terminal_error <= 1e-9
