"""A planned motion as polynomials in tau = t / T, queryable like a ruckig trajectory."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.polynomial import polynomial as npoly

from hopper_fw.model import Robot, State, simulate
from hopper_fw.planner.fastpath import gauss_legendre_01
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
        x, w = gauss_legendre_01(nodes)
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
        return simulate(self.robot, lambda t: self.controls(t), self.duration,
                        self.start.as_array(), t_eval=t_eval, rtol=rtol, atol=atol)

    def peak_rates(self) -> tuple[float, float]:
        """Exact max |u1| (rad/s) and max |u2| (m/s) over [0, T]."""
        c1, c2 = self._coef
        return abs_max(c1)[1], abs_max(c2)[1]

    def l_range(self) -> tuple[float, float]:
        """Exact min and max of l(t) over [0, T] (m)."""
        lpoly = self._integral_poly(self._coef[1], self.start.l)
        return poly_min(lpoly)[1], -poly_min(-lpoly)[1]
