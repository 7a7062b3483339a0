import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from scipy.integrate import quad

from hopper_fw.errors import InputError
from hopper_fw.model import Limits, Maneuver, Robot, State, simulate
from hopper_fw.planner.basis import ZeroEndBasis
from hopper_fw.planner.physics import FastPath, Physics


def test_k_and_B_follow_eq_2_and_3():
    r = Robot(16.66, 10.0, 0.5)
    l = 0.3
    expected = 10.0 * 0.8**2 / (16.66 + 10.0 * 0.8**2)
    assert r.k(l) == pytest.approx(expected, rel=1e-15)
    B = r.B([0.1, l, 0.2])
    assert B.shape == (3, 2)
    assert np.array_equal(B[:2], np.eye(2))
    assert B[2, 0] == pytest.approx(-expected) and B[2, 1] == 0.0
    h = 1e-6
    assert r.dk(l) == pytest.approx((r.k(l + h) - r.k(l - h)) / (2 * h), rel=1e-8)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(body_inertia=0.0, leg_mass=1.0, upper_leg_length=0.5),
        dict(body_inertia=1.0, leg_mass=-1.0, upper_leg_length=0.5),
        dict(body_inertia=1.0, leg_mass=1.0, upper_leg_length=float("nan")),
    ],
)
def test_robot_rejects_non_physical(kwargs):
    with pytest.raises(InputError):
        Robot(**kwargs)


def test_maneuver_validation():
    r = Robot(1.0, 1.0, 0.5)
    with pytest.raises(InputError, match="duration"):
        Maneuver(r, 0.0, State(), State())
    with pytest.raises(InputError, match="l_range"):
        Maneuver(r, 1.0, State(), State(0, 0.3, 0), Limits(l_range=(-0.1, 0.2)))
    with pytest.raises(InputError, match="psi_rate"):
        Limits(psi_rate=-1.0)


@st.composite
def robots(draw):
    """Robots of the fast path's stated domain: I / m >= 0.05 m^2 (see DEFAULT_NODES)."""
    m = draw(st.floats(0.1, 20.0))
    return Robot(draw(st.floats(0.05 * m, max(30.0, 0.05 * m))), m, draw(st.floats(0.1, 1.0)))


@given(
    robots(),
    st.floats(0.3, 8.0),
    st.integers(2, 11),
    st.lists(st.floats(-0.5, 0.5), min_size=20, max_size=20),
    st.floats(-0.05, 0.05),
)
@example(Robot(1.0, 1.0, 1.0), 1.0, 3, [0.0, 3.53268960703761e-05, 0.0, 0.5] + [0.0] * 16, 0.0)
def test_fast_path_agrees_with_solve_ivp(robot, duration, degree, raw, l0):
    basis = ZeroEndBasis(degree)
    n = basis.size
    z = np.array(raw[: 2 * n]) / np.sqrt(duration)
    man = Maneuver(robot, duration, State(0.1, l0, -0.2), State())
    final, energy = FastPath(basis).evaluate(z, Physics.single(man))

    def u(t):
        v = basis.values([t / duration])[0]
        return np.array([v @ z[:n], v @ z[n:]])

    sim = simulate(
        robot, u, duration, man.start.as_array(), rtol=1e-13, atol=1e-15, max_step=duration / 32
    )
    assert np.max(np.abs(final - sim.y[:, -1])) <= 1e-10
    numeric = quad(
        lambda t: float(u(t) @ u(t)), 0.0, duration, epsabs=1e-14, epsrel=1e-13, limit=200
    )[0]
    assert energy == pytest.approx(numeric, rel=1e-10, abs=1e-13)


def test_fast_path_batches_any_leading_shape(paper_maneuver):
    basis = ZeroEndBasis(5)
    path = FastPath(basis)
    x = np.random.default_rng(0).normal(size=(3, 4, 2 * basis.size))
    final, energy = path.evaluate(x, Physics.single(paper_maneuver))
    assert final.shape == (3, 4, 3) and energy.shape == (3, 4)
    one = path.evaluate(x[2, 1], Physics.single(paper_maneuver))
    assert np.allclose(final[2, 1], one[0], rtol=0, atol=1e-15)
    assert math.isclose(energy[2, 1], one[1], rel_tol=1e-14)
