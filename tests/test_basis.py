import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hopper_fw.errors import InputError
from hopper_fw.planner.basis import ZeroEndBasis
from hopper_fw.planner.config import Parametrization
from hopper_fw.planner.emit import trajectory_of
from hopper_fw.planner.physics import gauss_legendre_01
from hopper_fw.planner.poly import exact_zero_ends, horner


def _end_values(c, smooth):
    c = np.asarray(c)
    vals = [
        c[0],
        horner(c, 1.0),
        math.fsum(c),
        float(np.sum(c)),
        float(np.polyval(c[::-1], 1.0)),
        sum(c.tolist()),
        sum(reversed(c.tolist())),
    ]
    if smooth:
        d = c[1:] * np.arange(1, len(c))
        vals += [c[1], math.fsum(d), float(np.sum(d)), sum(d.tolist())]
    return vals


@st.composite
def parametrizations(draw):
    smooth = draw(st.booleans())
    if draw(st.booleans()):
        return Parametrization("legendre", None, draw(st.integers(4 if smooth else 2, 11)), smooth)
    segments = draw(st.integers(4 if smooth else 2, 12))
    degree = draw(st.integers(4 if smooth else 2, min(segments, 11)))
    return Parametrization("knots", segments, degree, smooth)


@given(parametrizations(), st.data(), st.floats(0.1, 10.0))
def test_ends_exactly_zero_for_random_decisions(paper_maneuver, par, data, scale):
    x = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=2 * par.dim, max_size=2 * par.dim)))
    z = par.block_decode @ (scale * x)
    traj = trajectory_of(paper_maneuver, par, z)
    for poly in (traj.psi_poly, traj.l_poly):
        assert all(v == 0.0 for v in _end_values(poly, par.smooth_ends)), poly
        assert len(poly) == par.degree + 1
    u = traj.controls(np.array([0.0, paper_maneuver.duration]))
    assert np.all(u == 0.0)


def _adversarial(draw_float):
    """Coefficients with a wide dynamic range, cancelling pairs and exact zeros."""
    return st.lists(st.one_of(draw_float, st.just(0.0)), min_size=3, max_size=12)


_WIDE = st.builds(lambda m, e: math.ldexp(m, e), st.floats(-1.0, 1.0), st.integers(-1070, 990))


@st.composite
def _cancelling(draw):
    base = draw(st.lists(st.floats(-1e6, 1e6), min_size=2, max_size=6))
    out = []
    for v in base:  # v, then nearly -v: sums cancel to a few ulps
        out += [v, -v * (1.0 + draw(st.sampled_from([0.0, 2.0**-52, -(2.0**-52), 1e-9])))]
    return out


@settings(max_examples=400)
@given(
    st.one_of(
        st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=12), _adversarial(_WIDE), _cancelling()
    ),
    st.booleans(),
)
@example([0.0] * 10 + [273103.0, 999999.0796513448], True)  # the bound missed c2, c3
@example([0.0, 0.0, 0.0, 0.0, 1e-320, 0.0, 0.0, -5e-324], True)  # subnormal grid
@example([0.0, 0.0, 2.0**990, -(2.0**990), 1.0], False)
def test_exact_zero_ends_on_arbitrary_coefficients(coef, smooth):
    if smooth and len(coef) < 5:
        coef = coef + [1.0] * (5 - len(coef))
    c = exact_zero_ends(np.array(coef), smooth)
    assert all(v == 0.0 for v in _end_values(c, smooth))
    assert np.all(np.isfinite(c))


def test_exact_zero_ends_refuses_what_it_cannot_make_exact():
    with pytest.raises(ValueError, match="finite"):
        exact_zero_ends(np.array([0.0, 1.0, np.inf]))
    with pytest.raises(ValueError, match="too large"):
        exact_zero_ends(np.array([0.0, 0.0, 1e308, 1e308]))


@given(parametrizations())
def test_knot_interpolation_passes_through_the_knots(par):
    if par.basis != "knots" or par.mode != "interpolating":
        return
    rng = np.random.default_rng(par.degree)
    x = rng.uniform(-1, 1, par.dim)
    a = par.decode @ x
    knots = np.arange(1, par.segments) / par.segments
    assert np.allclose(par.zero_end.values(knots) @ a, x, atol=1e-12)


@pytest.mark.parametrize(
    "degree,smooth", [(2, False), (5, False), (11, False), (4, True), (11, True)]
)
def test_basis_is_orthonormal_so_energy_is_closed_form(degree, smooth):
    b = ZeroEndBasis(degree, smooth)
    tau, w = gauss_legendre_01(degree + 4)
    v = b.values(tau)
    assert np.allclose((v.T * w) @ v, np.eye(b.size), atol=1e-13)
    mono = b.monomial.astype(float)
    t = np.linspace(0, 1, 9)
    assert np.allclose(
        np.polynomial.polynomial.polyval(t, mono.T).T,
        b.values(t),
        atol=1e-9 * max(1.0, np.abs(mono).max()) * 1e-6,
    )


def test_least_squares_mode_and_limits_of_degree():
    assert Parametrization("knots", 8, 5).mode == "least-squares"
    assert Parametrization("knots", 5, 5).mode == "interpolating"
    with pytest.raises(InputError, match="degree"):
        Parametrization("knots", 5, 6)
    with pytest.raises(InputError, match="degree"):
        Parametrization("legendre", None, 12)
    with pytest.raises(InputError, match="smooth_ends"):
        ZeroEndBasis(3, True)
