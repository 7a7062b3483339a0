"""A planned motion as polynomials in tau = t / T, queryable like a ruckig trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import cached_property

import numpy as np
from numpy.polynomial import polynomial as npoly

from hopper_fw.model import Limits, Robot, State, simulate
from hopper_fw.planner.physics import composite_gauss_01, gauss_legendre_01
from hopper_fw.planner.poly import abs_max, horner, poly_min


@dataclass(frozen=True)
class Trajectory:
    """Controls u1 (rad/s) and u2 (m/s) as ascending polynomials in tau over ``duration`` s."""

    robot: Robot
    duration: float
    start: State
    psi_poly: tuple[float, ...]
    l_poly: tuple[float, ...]

    @cached_property
    def _coef(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.psi_poly, dtype=float), np.asarray(self.l_poly, dtype=float)

    def controls(self, t) -> np.ndarray:
        """u(t), shape t.shape + (2,)."""
        tau = np.asarray(t, dtype=float) / self.duration
        c1, c2 = self._coef
        return np.stack([horner(c1, tau), horner(c2, tau)], axis=-1)

    def _integral_poly(self, coef: np.ndarray, start: float) -> np.ndarray:
        return npoly.polyint(coef * self.duration, k=[start])  # in tau; value at tau=0 is start

    def at_time(self, t, nodes: int = 64) -> tuple[np.ndarray, np.ndarray]:
        """Configuration q(t) (shape t.shape + (3,)) and controls u(t) (t.shape + (2,)).

        psi and l are closed-form; theta is Gauss-Legendre on [0, t].
        """
        t = np.asarray(t, dtype=float)
        tau = t / self.duration
        c1, c2 = self._coef
        psi = npoly.polyval(tau, self._integral_poly(c1, self.start.psi))
        lpoly = self._integral_poly(c2, self.start.l)
        l = npoly.polyval(tau, lpoly)
        x, w = composite_gauss_01(nodes)
        s = tau[..., None] * x  # nodes on [0, tau]
        ku = self.robot.k(npoly.polyval(s, lpoly)) * horner(c1, s)
        theta = self.start.theta - self.duration * tau * (ku @ w)
        return np.stack([psi, l, theta], axis=-1), self.controls(t)

    def final_state(self, tol: float = 1e-14) -> np.ndarray:
        """q(T), shape (3,): quadrature with the node count doubled until it settles."""
        nodes = 64
        q = self.at_time(self.duration, nodes=nodes)[0]
        while nodes < 2048:
            nodes *= 2
            q_next = self.at_time(self.duration, nodes=nodes)[0]
            if abs(q_next[2] - q[2]) <= tol:
                return q_next
            q = q_next
        return q

    def energy(self) -> float:
        """integral_0^T |u|^2 dt, exact (Gauss-Legendre of sufficient order)."""
        c1, c2 = self._coef
        x, w = gauss_legendre_01(max(len(c1), len(c2)) + 2)
        return self.duration * float((horner(c1, x) ** 2 + horner(c2, x) ** 2) @ w)

    def simulate(self, t_eval=None, rtol: float = 1e-12, atol: float = 1e-14):
        """Reference solve_ivp simulation of eq. 3 under these controls."""
        return simulate(
            self.robot,
            lambda t: self.controls(t),
            self.duration,
            self.start.as_array(),
            t_eval=t_eval,
            rtol=rtol,
            atol=atol,
        )

    def peak_rates(self) -> tuple[float, float]:
        """Exact max |u1| (rad/s) and max |u2| (m/s) over [0, T]."""
        c1, c2 = self._coef
        return abs_max(c1)[1], abs_max(c2)[1]

    def l_range(self) -> tuple[float, float]:
        """Exact min and max of l(t) over [0, T] (m)."""
        lpoly = self._integral_poly(self._coef[1], self.start.l)
        return poly_min(lpoly)[1], -poly_min(-lpoly)[1]

    def l_poly_exact(self) -> list[Fraction]:
        """Ascending tau-coefficients of l(tau), exact rationals of the float coefficients."""
        T = Fraction(self.duration)
        return [Fraction(self.start.l)] + [
            T * Fraction(c) / (k + 1) for k, c in enumerate(self.l_poly)
        ]

    def limit_excess(self, limits: Limits) -> list[tuple[str, float, float]]:
        """(name, tau, excess) per limit: how far the worst extreme lies beyond it (<= 0 kept).

        Extremes are sought at the ends and at the real roots of the derivative
        (found in float); the values there are computed exactly, in rationals, from
        the float coefficients, so a bound met with equality at an end (a leg that
        starts on its stop, u = 0 at both ends) is judged without rounding.
        """
        out = []
        c1, c2 = self._coef
        quantities = []
        if limits.psi_rate is not None:
            quantities.append(("psi_rate", [Fraction(c) for c in c1], c1, limits.psi_rate))
        if limits.l_rate is not None:
            quantities.append(("l_rate", [Fraction(c) for c in c2], c2, limits.l_rate))
        for name, exact, coef, limit in quantities:
            tau, value = _exact_extreme(exact, coef, lambda v: abs(v))
            out.append((name, tau, _signed_float(value - Fraction(limit))))
        if limits.l_range is not None:
            lo, hi = (Fraction(v) for v in limits.l_range)
            exact = self.l_poly_exact()
            coef = np.array([float(v) for v in exact])
            tau, top = _exact_extreme(exact, coef, lambda v: v)
            out.append(("l_max", tau, _signed_float(top - hi)))
            tau, bottom = _exact_extreme(exact, coef, lambda v: -v)
            out.append(("l_min", tau, _signed_float(lo + bottom)))
        return out


def _exact_extreme(exact: list[Fraction], coef: np.ndarray, key) -> tuple[float, Fraction]:
    """(tau, key(p(tau))) maximising key over the ends and the float roots of p' in [0, 1]."""
    cand = [0.0, 1.0]
    d = npoly.polyder(np.asarray(coef, dtype=float))
    d = np.trim_zeros(d, "b")
    if len(d) > 1:
        r = npoly.polyroots(d)
        cand += [
            float(min(max(x.real, 0.0), 1.0))
            for x in r
            if abs(x.imag) < 1e-7 and -1e-9 <= x.real <= 1.0 + 1e-9
        ]
    best = None
    for tau in cand:
        t = Fraction(tau)
        acc = Fraction(0)
        for c in reversed(exact):
            acc = acc * t + c
        v = key(acc)
        if best is None or v > best[1]:
            best = (tau, v)
    return best


def _signed_float(value: Fraction) -> float:
    """float(value), but never 0.0 for a positive value (a crossing stays visible)."""
    f = float(value)
    return 5e-324 if value > 0 and f <= 0.0 else f
