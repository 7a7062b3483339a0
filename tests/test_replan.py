"""Re-planning at liftoff (hopper_fw.compiler.replan): the tables, Newton-KKT in float32
against float64, the cumulative form's exact ends and sums, and the played goal under an
independent zero-order-hold integration."""

import numpy as np
import pytest

from hopper_fw.compiler.manifest import read_build
from hopper_fw.compiler.replan import (
    CONVERGED,
    AxisScale,
    cumulative_form,
    library_starts,
    manifest_view,
    newton,
    play_cumulative,
    replan_tables,
)
from hopper_fw.model import Robot, zoh_final_state

FRAC = 24


@pytest.fixture(scope="module")
def small(small_build):
    return read_build(small_build)


def _states(man, count, seed):
    """Liftoff states over the library's domain: l0 within +-20 % of the leg's travel
    around the library's start, psi0 and theta0 anywhere (the goal is the liftoff plus a
    displacement the grid holds), T within +-20 %."""
    rng = np.random.default_rng(seed)
    base = man.base
    travel = abs(base.goal.l - base.start.l)
    liftoff = np.column_stack(
        [
            rng.uniform(-3, 3, count),
            base.start.l + rng.uniform(-0.2, 0.2, count) * travel,
            rng.uniform(-3, 3, count),
        ]
    )
    goal = liftoff.copy()
    for g in man.grid:
        if g.key == "duration":
            continue
        key = g.key.split(".")[1]
        k = {"psi": 0, "l": 1, "theta": 2}[key]
        goal[:, k] += rng.uniform(g.start, g.stop, count) - base.start.as_array()[k]
    goal[:, 1] = base.goal.l
    ticks = np.round(man.ticks[0] * rng.uniform(0.8, 1.2, count)).astype(int)
    return liftoff, goal, ticks


def test_rotated_basis_is_orthonormal_and_only_its_first_function_moves():
    t = replan_tables(Robot(16.66, 10.0, 0.5), 9, False)
    gram = (t.values * t.weights[:, None]).T @ t.values
    assert np.allclose(gram, np.eye(t.size), atol=1e-12)
    ends = t.cum_i.sum(axis=1) - (t.cum_i * (-1.0) ** np.arange(t.cum_i.shape[1])).sum(axis=1)
    assert abs(ends[0] - t.r0) < 1e-12
    assert np.all(np.abs(ends[1:]) < 1e-10)  # s-monomials cancel: 1e-11 seen


def library_arrays(man):
    """axis -> (COUNT, K) int64 coefficients (gaps 0) and the planned mask of a library."""
    coefs = {}
    for name, ax in man.axes.items():
        coefs[name] = np.zeros((man.count, ax.coefficients.shape[1]), dtype=np.int64)
        coefs[name][list(man.planned)] = ax.coefficients
    return coefs, man.planned_mask


def _solve(man, dtype, count=60, seed=1):
    liftoff, goal, ticks = _states(man, count, seed)
    view = manifest_view(man)
    x0, delta, dtheta, ok = library_starts(view, liftoff, goal, ticks, *library_arrays(man))
    assert ok.all()
    t = view.tables(dtype)
    sol = newton(t, liftoff[:, 1].astype(np.float32), dtheta, delta, x0, ticks)
    return t, sol, liftoff, goal, ticks, delta


def test_float32_newton_converges_to_the_float64_optimum(small):
    _, ref, *_ = _solve(small, np.float64)
    _, s32, *_ = _solve(small, np.float32)
    assert np.all(ref.status == CONVERGED)
    assert np.all(s32.status == CONVERGED)
    assert s32.iterations.max() <= 8
    e64 = (ref.x**2).sum(axis=(1, 2))
    e32 = (s32.x.astype(float) ** 2).sum(axis=(1, 2))
    assert np.max(np.abs(e32 / e64 - 1)) < 1e-5
    assert np.max(np.abs(s32.x - ref.x)) < 1e-5


def test_played_cumulative_form_ends_at_zero_and_reaches_the_goal(small):
    t, sol, liftoff, goal, ticks, delta = _solve(small, np.float32)
    axes = tuple(AxisScale(small.axes[n].lsb, FRAC, small.rate_hz) for n in ("psi", "l"))
    coefs, ok, *_ = cumulative_form(t, sol.x, delta, ticks, axes)
    assert ok.all()
    for i in range(len(ticks)):
        n = int(ticks[i])
        v = [play_cumulative(coefs[i, a][None], FRAC, n)[0] for a in range(2)]
        for a in range(2):
            assert v[a][0] == 0 and v[a][n] == 0
            # the held sum is the displacement the plan's float32 delta asks, within 1 LSB dt
            target = float(delta[i, a]) * small.rate_hz / axes[a].lsb
            assert abs(v[a][:n].sum() - target) <= 1.0
        u = [v[a][:n] * axes[a].lsb for a in range(2)]
        q = zoh_final_state(small.robot, liftoff[i], u[0], u[1], 1.0 / small.rate_hz)
        # against the goal in float64: float32's rounding of the inputs included
        assert np.max(np.abs(q - goal[i])) <= 2e-6, (i, q - goal[i])
