"""An independent reference solve of the planner's problem, for the sweep benchmark and tests.

Same family as the planner (u = w(tau) p(tau), w = tau (1 - tau) or its square,
deg u = degree), on a different code path throughout:

* p in the Bernstein basis (the planner uses orthonormal Jacobi polynomials);
* l(tau) at the quadrature nodes by a nested Gauss-Legendre rule on [0, tau]
  (the planner integrates its basis in closed form);
* theta(T) by 200-node Gauss-Legendre (the planner: 64/96 nodes, adaptive check);
* limits on a coarse uniform grid, then exchange rounds that add the dense
  20001-point scan's violated local minima (the planner: Chebyshev grid, exact
  polynomial extrema);
* many random starts with SLSQP (scipy), nothing taken from the planner's swarm.

It imports nothing from hopper_fw but the model's plain data classes.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from math import comb

import numpy as np
from numpy.polynomial import legendre as npleg
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

QUAD_NODES = 200
GRID = 41
ROUNDS = 20
DENSE = 20001


@dataclass(frozen=True)
class ReferenceResult:
    """Best feasible point found: energy (J-like units, integral |u|^2 dt), residual, success."""

    success: bool
    energy: float
    residual: float
    violation: float
    starts: int
    reached: int


class ReferenceProblem:
    """One maneuver in the Bernstein-times-w family of total degree ``degree``."""

    def __init__(self, maneuver, degree: int, smooth_ends: bool) -> None:
        self.m = maneuver
        self.zo = 2 if smooth_ends else 1
        self.nb = degree + 1 - 2 * self.zo  # Bernstein functions per control
        x, w = npleg.leggauss(QUAD_NODES)
        self.tq, self.wq = 0.5 * (x + 1.0), 0.5 * w
        self.B = self._u_basis(self.tq)  # (Q, nb): w(tau) b_j(tau)
        # nested rule: integral_0^tau_q of each basis function, exact (low degree)
        xi, wi = npleg.leggauss(degree + 2)
        s = 0.5 * (xi + 1.0)
        inner = self._u_basis((self.tq[:, None] * s).ravel()).reshape(len(self.tq), len(s), -1)
        self.IB = self.tq[:, None] * np.einsum("qsj,s->qj", inner, 0.5 * wi)  # (Q, nb)
        self.total = self.B.T @ self.wq  # integral_0^1 of each basis function
        self.H = (self.B * self.wq[:, None]).T @ self.B  # energy Gram matrix on [0, 1]
        ends = 10.0 ** -np.arange(3.0, 9.0)  # near the ends, where a bound may be touched
        self.grid = np.unique(np.concatenate([np.linspace(0.0, 1.0, GRID)[1:-1], ends, 1.0 - ends]))
        self._rows_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self.dense = np.unique(
            np.concatenate([np.linspace(0.0, 1.0, DENSE)[1:-1], ends, 1.0 - ends])
        )  # the ends are fixed: no limits

    def _u_basis(self, tau) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        n = self.nb - 1
        j = np.arange(self.nb)
        bern = np.array([comb(n, k) for k in j]) * tau[:, None] ** j * (1 - tau[:, None]) ** (n - j)
        return bern * ((tau * (1 - tau)) ** self.zo)[:, None]

    def _int_basis(self, tau, from_end: bool = False) -> np.ndarray:
        """integral_0^tau (from_end: integral_tau^1) of each basis function, shape
        (len(tau), nb), by Gauss-Legendre on that interval (exact: low degree)."""
        tau = np.asarray(tau, dtype=float)
        xi, wi = npleg.leggauss(self.nb + 2 * self.zo + 2)
        s = 0.5 * (xi + 1.0)
        a, width = (tau, 1.0 - tau) if from_end else (np.zeros_like(tau), tau)
        pts = a[:, None] + width[:, None] * s
        vals = self._u_basis(pts.ravel()).reshape(len(tau), len(s), -1)
        return width[:, None] * np.einsum("qsj,s->qj", vals, 0.5 * wi)

    # z = (b1, b2): Bernstein coefficients of p1, p2
    def split(self, z):
        return z[: self.nb], z[self.nb :]

    def energy(self, z) -> float:
        b1, b2 = self.split(z)
        return self.m.duration * float(b1 @ self.H @ b1 + b2 @ self.H @ b2)

    def final(self, z) -> np.ndarray:
        b1, b2 = self.split(z)
        T, r = self.m.duration, self.m.robot
        q0 = self.m.start.as_array()
        l = q0[1] + T * (self.IB @ b2)
        s2 = (l + r.upper_leg_length) ** 2
        k = r.leg_mass * s2 / (r.body_inertia + r.leg_mass * s2)
        return np.array(
            [
                q0[0] + T * self.total @ b1,
                q0[1] + T * self.total @ b2,
                q0[2] - T * self.wq @ (k * (self.B @ b1)),
            ]
        )

    def final_jac(self, z) -> np.ndarray:
        b1, b2 = self.split(z)
        T, r = self.m.duration, self.m.robot
        l = self.m.start.l + T * (self.IB @ b2)
        s = l + r.upper_leg_length
        den = r.body_inertia + r.leg_mass * s * s
        k = r.leg_mass * s * s / den
        dk = 2 * r.body_inertia * r.leg_mass * s / den**2
        zero = np.zeros(self.nb)
        u1 = self.B @ b1
        return np.array(
            [
                np.concatenate([T * self.total, zero]),
                np.concatenate([zero, T * self.total]),
                np.concatenate(
                    [-T * (self.wq * k) @ self.B, -T * T * (self.wq * dk * u1) @ self.IB]
                ),
            ]
        )

    def limit_values(self, z, tau):
        """Rows of limit slack (>= 0 feasible) at tau, and their Jacobian (linear in z)."""
        G, h = self._limit_rows(np.asarray(tau, dtype=float))
        return G @ z + h, G

    def _limit_rows(self, tau):
        key = tau.tobytes()
        cached = self._rows_cache.get(key)
        if cached is not None:
            return cached
        lim = self.m.limits
        U = self._u_basis(tau)
        zero = np.zeros_like(U)
        G, h = [], []
        if lim.psi_rate is not None:
            G += [np.hstack([-U, zero]), np.hstack([U, zero])]
            h += [np.full(len(tau), lim.psi_rate)] * 2
        if lim.l_rate is not None:
            G += [np.hstack([zero, -U]), np.hstack([zero, U])]
            h += [np.full(len(tau), lim.l_rate)] * 2
        if lim.l_range is not None:
            # divided by dist^(z+1), dist = min(tau, 1 - tau): l leaves an end at that
            # order, so near an end that sits on a bound the row stays well scaled and
            # tends to the sign condition on l's leading coefficient there.  Past
            # tau = 1/2, l(tau) = lf - T integral_tau^1 u2 (the goal holds l(1) = lf),
            # so that l - bound near the end is no difference of nearly equal numbers.
            lo, hi = lim.l_range
            late = tau > 0.5
            scale = 1.0 / np.minimum(tau, 1.0 - tau) ** (self.zo + 1)
            C = self.m.duration * self._int_basis(tau)
            C[late] = -self.m.duration * self._int_basis(tau[late], from_end=True)
            C *= scale[:, None]
            base = np.where(late, self.m.goal.l, self.m.start.l)
            G += [np.hstack([zero, C]), np.hstack([zero, -C])]
            h += [(base - lo) * scale, (hi - base) * scale]
        out = (np.vstack(G), np.concatenate(h)) if G else (np.zeros((0, 2 * self.nb)), np.zeros(0))
        if len(self._rows_cache) > 64:
            self._rows_cache.clear()
        self._rows_cache[key] = out
        return out

    def violation(self, z) -> float:
        g, _ = self.limit_values(z, self.dense)
        return float(max(0.0, -g.min())) if len(g) else 0.0

    def solve(self, z0, maxiter: int = 400):
        goal = self.m.goal.as_array()
        cons = [{"type": "eq", "fun": lambda z: self.final(z) - goal, "jac": self.final_jac}]
        grid = self.grid
        z = z0
        for _round in range(ROUNDS):
            if self.m.limits.any:
                pts = grid
                cons = cons[:1] + [
                    {
                        "type": "ineq",
                        "fun": lambda z, p=pts: self.limit_values(z, p)[0],
                        "jac": lambda z, p=pts: self.limit_values(z, p)[1],
                    }
                ]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = minimize(
                    lambda z: (
                        self.energy(z),
                        2
                        * self.m.duration
                        * np.concatenate([self.H @ self.split(z)[0], self.H @ self.split(z)[1]]),
                    ),
                    z,
                    jac=True,
                    method="SLSQP",
                    constraints=cons,
                    options={"maxiter": maxiter, "ftol": 1e-15},
                )
            z = res.x
            if not self.m.limits.any:
                break
            worst = self._violated_minima(z)
            if len(worst) == 0:
                break
            grid = np.unique(np.concatenate([grid, worst]))
        return z

    def _violated_minima(self, z) -> np.ndarray:
        """The dense scan's points where a limit row is violated at a local minimum of its
        slack (one point per violated bump, so that the grid stays small)."""
        g, _ = self.limit_values(z, self.dense)
        g = g.reshape(-1, len(self.dense))
        left = np.concatenate([np.full((len(g), 1), np.inf), g[:, :-1]], axis=1)
        right = np.concatenate([g[:, 1:], np.full((len(g), 1), np.inf)], axis=1)
        hit = (g < 0.0) & (g <= left) & (g <= right)
        return np.unique(self.dense[np.nonzero(hit)[1]])

    def random_start(self, rng, scale: float) -> np.ndarray:
        return rng.normal(0.0, scale, 2 * self.nb)


def reference_solve(
    maneuver, degree: int, smooth_ends: bool, starts: int = 100, seed: int = 0, tol: float = 1e-9
) -> ReferenceResult:
    """Lowest energy over ``starts`` random SLSQP starts that reach the goal within ``tol``
    and violate no limit on the dense scan by more than 1e-12 (relative)."""
    with threadpool_limits(limits=1, user_api="blas"):  # SLSQP: up to 20x faster here
        return _reference_solve(maneuver, degree, smooth_ends, starts, seed, tol)


def _reference_solve(maneuver, degree, smooth_ends, starts, seed, tol) -> ReferenceResult:
    prob = ReferenceProblem(maneuver, degree, smooth_ends)
    rng = np.random.default_rng(seed)
    goal = maneuver.goal.as_array()
    delta = np.abs(goal - maneuver.start.as_array()).max()
    base = max(delta, 0.05) / maneuver.duration * 4.0
    best = None
    reached = 0
    scales = [base * f for f in (0.1, 0.3, 1.0, 3.0)]
    lim = maneuver.limits
    vtol = 1e-12 * max(
        [v for v in (lim.psi_rate, lim.l_rate) if v is not None]
        + ([lim.l_range[1] - lim.l_range[0]] if lim.l_range else [])
        + [1.0]
    )
    for i in range(starts):
        z = prob.solve(prob.random_start(rng, scales[i % len(scales)]))
        res = float(np.max(np.abs(prob.final(z) - goal)))
        vio = prob.violation(z)
        if res <= tol and vio <= vtol:
            reached += 1
            e = prob.energy(z)
            if best is None or e < best[0]:
                best = (e, res, vio)
    if best is None:
        return ReferenceResult(False, float("nan"), float("nan"), float("nan"), starts, 0)
    return ReferenceResult(True, best[0], best[1], best[2], starts, reached)
