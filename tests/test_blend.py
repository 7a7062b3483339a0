"""The library blend's integer weights and fractions, as the generated C computes them."""

import math
from fractions import Fraction

from hypothesis import example, given
from hypothesis import strategies as st

from hopper_fw.compiler.blend import (
    Q,
    blend_step,
    cell_of,
    cell_shape,
    corners,
    duration_step,
    weights,
)
from hopper_fw.library import GridConstant, nearest_index

FRACS = st.lists(st.integers(0, 1 << Q), min_size=1, max_size=6)


@given(FRACS)
@example([1, 1])
@example([65535, 32768, 1])
def test_weights_sum_to_exactly_2_16_and_stay_near_the_multilinear_weights(fracs):
    w = weights(fracs)
    assert len(w) == 1 << len(fracs) and sum(w) == 1 << Q and min(w) >= 0
    for c, v in enumerate(w):
        exact = math.prod(f if (c >> a) & 1 else (1 << Q) - f for a, f in enumerate(fracs)) / (
            1 << Q
        ) ** (len(fracs) - 1)
        assert abs(v - exact) <= len(fracs) / 2
        if exact == 0:
            assert v == 0  # a corner across a side the goal is on gets nothing


def _axis(lo: int, span: int, steps: int, stride: int) -> GridConstant:
    return GridConstant("goal.psi", "rad", "urad", steps, stride, 0.0, 1.0, lo, lo + span)


@given(
    st.lists(
        st.tuples(st.integers(-(2**30), 2**30), st.integers(1, 2**31 - 1), st.integers(2, 1000)),
        min_size=1,
        max_size=4,
    ),
    st.data(),
)
def test_every_goal_blends_corners_of_its_cell_with_weights_summing_to_2_16(axes, data):
    grid, stride = [], 1
    for lo, span, steps in reversed(axes):
        grid.insert(0, _axis(lo, span, steps, stride))
        stride *= steps
    goal = [data.draw(st.integers(g.start_u - 10, g.stop_u + 10)) for g in grid]
    cs = corners(grid, goal)
    assert sum(w for _, w in cs) == 1 << Q
    assert all(0 <= i < stride for i, _ in cs)
    for g, x in zip(grid, goal, strict=True):
        step, frac = cell_of(g, x)
        assert 0 <= step <= g.steps - 2 and 0 <= frac <= 1 << Q
        x = min(max(x, g.start_u), g.stop_u)
        exact = Fraction((x - g.start_u) * (g.steps - 1), g.stop_u - g.start_u)
        assert abs(step + Fraction(frac, 1 << Q) - exact) <= Fraction(1, 2 << Q)


@given(
    st.integers(2, 6), st.integers(2, 5), st.integers(0, 1), st.data()
)  # psi steps, duration steps, the duration axis' position
def test_a_duration_axis_takes_its_nearest_step_and_no_corner_across_it(n, nd, at, data):
    def dur(stride):
        return GridConstant("duration", "s", "us", nd, stride, 0.3, 0.45, 300_000, 450_000)

    grid = [_axis(-700_000, 350_000, n, nd), dur(1)] if at else [dur(n), _axis(0, 9, n, 1)]
    goal = [data.draw(st.integers(g.start_u - 10, g.stop_u + 10)) for g in grid]
    d = blend_step(grid, goal)
    assert d == duration_step(grid[at], goal[at])
    assert d * grid[at].stride == nearest_index([grid[at]], [goal[at]])  # as index_of
    cs = corners(grid, goal)
    assert sum(w for _, w in cs) == 1 << Q
    live = [i for i, w in cs if w]
    assert live and all((i // grid[at].stride) % nd == d for i in live)  # one duration's slice
    assert all(0 <= i < n * nd for i in live)
    assert cell_shape(grid)[at] == nd and cell_shape(grid)[1 - at] == n - 1
    half = 300_000 + 150_000 // (2 * (nd - 1))  # exactly between steps 0 and 1
    assert duration_step(grid[at], half) == 1 and duration_step(grid[at], half - 1) == 0
