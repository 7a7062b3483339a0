"""tools/sweep_reference.py's closest point against the planner's (issue 19 item 7)."""

import numpy as np
import pytest

from hopper_fw.errors import PlanningError
from hopper_fw.planner import plan
from hopper_fw.planner.result import UNREACHABLE
from tests.conftest import tool


@pytest.mark.slow
def test_an_unreachable_goals_closest_residual_matches_an_independent_minimum():
    ref_mod = tool("sweep_reference")
    name, man, cfg = tool("bench_sweep").unreachable_cases()[0]
    assert name == "goal psi 0 deg, theta -8 deg"
    with pytest.raises(PlanningError) as info:
        plan(man, cfg)
    failure = info.value.failure
    assert failure.kind == UNREACHABLE
    par = cfg.parametrization
    ref = ref_mod.reference_closest(man, par.degree, par.smooth_ends, starts=4, seed=0)
    # within 10 % either way: above, the planner missed the minimum; below, the
    # reference did (or the planner's limits are tighter than the profile's)
    assert failure.evidence.distance == pytest.approx(ref.residual, rel=0.10)
    # the reference point is what it says, and holds the limits on a finer scan than its
    # own (u and l from its Bernstein coefficients directly, in SI)
    prob = ref_mod.ReferenceProblem(man, par.degree, par.smooth_ends, free_end=True)
    goal = man.goal.as_array()
    assert ref.residual == np.max(np.abs(prob.final(ref.z) - goal))
    assert ref.violation == 0.0
    b1, b2 = prob.split(ref.z)
    tau = np.linspace(0.0, 1.0, 200001)
    lim = man.limits
    tol = 1e-9
    assert np.abs(prob._u_basis(tau) @ b1).max() <= lim.psi_rate * (1 + tol)
    assert np.abs(prob._u_basis(tau) @ b2).max() <= lim.l_rate * (1 + tol)
    l = man.start.l + man.duration * (prob._int_basis(tau) @ b2)
    lo, hi = lim.l_range
    assert lo - tol * (hi - lo) <= l.min() and l.max() <= hi + tol * (hi - lo)
    assert set(ref.active) == set(failure.evidence.binding)
