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

:func:`reference_closest` solves the planner's other problem on the same path: the
least max_i |q_i(T) - qf_i| within the limits (l(T) free, so l_range holds at tau = 1
too), for goals beyond them, from standing still and random starts.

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


@dataclass(frozen=True)
class ReferenceClosest:
    """Least goal residual found within the limits: ``residual`` max_i |q_i(T) - qf_i|
    (rad or m) and ``error`` q(T) - qf (psi, l, theta) there, ``z`` its Bernstein
    coefficients, ``violation`` its worst limit excess on the dense scan (<= 0 held),
    ``active`` the limits within 1e-6 (relative) of their bound there, ``starts`` the
    starts (standing still included)."""

    residual: float
    error: np.ndarray
    z: np.ndarray
    violation: float
    active: tuple[str, ...]
    starts: int


class ReferenceProblem:
    """One maneuver in the Bernstein-times-w family of total degree ``degree``.

    ``free_end``: l(T) is not held at the goal (the closest-point problem), so the limits
    on l are rows from the start up to and including tau = 1."""

    def __init__(self, maneuver, degree: int, smooth_ends: bool, free_end: bool = False) -> None:
        self.m = maneuver
        self.free_end = free_end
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
        last = [1.0] if free_end else []  # l(T) free: its bounds hold at the end too
        self.grid = np.unique(
            np.concatenate([np.linspace(0.0, 1.0, GRID)[1:-1], ends, 1.0 - ends, last])
        )
        self._rows_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        self.dense = np.unique(
            np.concatenate([np.linspace(0.0, 1.0, DENSE)[1:-1], ends, 1.0 - ends, last])
        )  # the ends are fixed (but l(T) where free_end): no limits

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
            late, scale = self._l_scale(tau)
            C = self.m.duration * self._int_basis(tau)
            if late.any():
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

    def _l_scale(self, tau):
        """(rows taken from the end, each row's scale) of the l_range rows at tau: see
        :meth:`_limit_rows`; with ``free_end`` every row is from the start (l(1) is not
        lf), scaled by 1 / tau^(z+1) only."""
        if self.free_end:
            return np.zeros(len(tau), dtype=bool), 1.0 / tau ** (self.zo + 1)
        return tau > 0.5, 1.0 / np.minimum(tau, 1.0 - tau) ** (self.zo + 1)

    def row_names(self) -> list[str]:
        """The limit of each block of rows of :meth:`limit_values` (len(tau) rows each)."""
        lim = self.m.limits
        names = ["psi_rate"] * 2 if lim.psi_rate is not None else []
        names += ["l_rate"] * 2 if lim.l_rate is not None else []
        return names + (["l_min", "l_max"] if lim.l_range is not None else [])

    def active(self, z, rel: float = 1e-6) -> tuple[str, ...]:
        """The limits within ``rel`` (relative) of their bound on the dense scan at z."""
        lim = self.m.limits
        size = {"psi_rate": lim.psi_rate, "l_rate": lim.l_rate}
        if lim.l_range is not None:
            size["l_min"] = size["l_max"] = lim.l_range[1] - lim.l_range[0]
        g, _ = self.limit_values(z, self.dense)
        g = g.reshape(-1, len(self.dense))
        if lim.l_range is not None:  # slack in m, not in m / dist^(z+1)
            g[-2:] /= self._l_scale(self.dense)[1]
        return tuple(
            sorted(
                {
                    n
                    for n, row in zip(self.row_names(), g, strict=True)
                    if row.min() <= rel * size[n]
                }
            )
        )

    def violation(self, z) -> float:
        """The worst limit excess at z (> 0 violated, in the rows' units: at least the
        excess in SI) on the dense scan and at its refined minima (:meth:`_minima`)."""
        g, _ = self.limit_values(z, self.dense)
        if not len(g):
            return 0.0
        _, slack = self._minima(z)
        return float(max(0.0, -g.min(), -slack.min(initial=np.inf)))

    def solve(self, z0, maxiter: int = 400):
        """Least energy reaching the goal exactly, SLSQP from z0: the coefficients."""
        goal = self.m.goal.as_array()
        cons = {"type": "eq", "fun": lambda z: self.final(z) - goal, "jac": self.final_jac}

        def energy(z):
            b1, b2 = self.split(z)
            return self.energy(z), 2 * self.m.duration * np.concatenate([self.H @ b1, self.H @ b2])

        return self._exchange(energy, cons, z0, maxiter)

    def closest(self, z0, maxiter: int = 400):
        """Least max_i |q_i(T) - qf_i| within the limits, SLSQP from z0 on (z, s): minimise
        s subject to -s <= q_i(T) - qf_i <= s.  The coefficients (use ``free_end``)."""
        goal = self.m.goal.as_array()
        n = 2 * self.nb
        one = np.ones((3, 1))

        def band(v):
            r = self.final(v[:n]) - goal
            return np.concatenate([v[n] - r, v[n] + r])

        def band_jac(v):
            j = self.final_jac(v[:n])
            return np.vstack([np.hstack([-j, one]), np.hstack([j, one])])

        def fun(v):
            g = np.zeros(n + 1)
            g[n] = 1.0
            return float(v[n]), g

        cons = {"type": "ineq", "fun": band, "jac": band_jac}
        v0 = np.append(z0, np.max(np.abs(self.final(z0) - goal)))
        return self._exchange(fun, cons, v0, maxiter)[:n]

    def _exchange(self, fun, goal_cons, v0, maxiter):
        """SLSQP of ``fun`` (value, gradient) on v = (z, extra variables) under
        ``goal_cons`` and the limits on the grid, then exchange rounds that add the dense
        scan's violated minima to the grid: v."""
        n = 2 * self.nb
        extra = len(v0) - n

        def rows(v, p):
            g, G = self.limit_values(v[:n], p)
            return g, np.hstack([G, np.zeros((len(G), extra))])

        grid, v = self.grid, v0
        for _round in range(ROUNDS):
            cons = [goal_cons]
            if self.m.limits.any:
                cons.append(
                    {
                        "type": "ineq",
                        "fun": lambda v, p=grid: rows(v, p)[0],
                        "jac": lambda v, p=grid: rows(v, p)[1],
                    }
                )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = minimize(
                    fun,
                    v,
                    jac=True,
                    method="SLSQP",
                    constraints=cons,
                    options={"maxiter": maxiter, "ftol": 1e-15},
                )
            v = res.x
            if not self.m.limits.any:
                break
            worst = self._violated_minima(v[:n])
            if len(worst) == 0:
                break
            grid = np.unique(np.concatenate([grid, worst]))
        return v

    def _violated_minima(self, z) -> np.ndarray:
        """The refined local minima of limit slack where a limit row is violated (one
        point per violated bump, so that the grid stays small)."""
        tau, slack = self._minima(z)
        return np.unique(tau[slack < 0.0])

    def _minima(self, z) -> tuple[np.ndarray, np.ndarray]:
        """Each limit row's local minima of slack on the dense scan, an interior one moved
        to the vertex of the parabola through it and its two neighbours (a maximum of a
        rate or of l between scan points): (tau, that row's slack evaluated there)."""
        d = self.dense
        g, _ = self.limit_values(z, d)
        g = g.reshape(-1, len(d))
        left = np.concatenate([np.full((len(g), 1), np.inf), g[:, :-1]], axis=1)
        right = np.concatenate([g[:, 1:], np.full((len(g), 1), np.inf)], axis=1)
        row, k = np.nonzero((g <= left) & (g <= right))
        t = d[k].copy()
        inner = (k > 0) & (k < len(d) - 1)
        ki, ri = k[inner], row[inner]
        a, b, c = d[ki - 1], d[ki], d[ki + 1]
        fa, fb, fc = g[ri, ki - 1], g[ri, ki], g[ri, ki + 1]
        num = (b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)
        den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
        with np.errstate(divide="ignore", invalid="ignore"):
            vertex = np.where(den != 0.0, b - 0.5 * num / den, b)
        t[inner] = np.clip(vertex, a, c)
        taus, at = np.unique(t, return_inverse=True)
        slack, _ = self.limit_values(z, taus)
        return t, slack.reshape(-1, len(taus))[row, at]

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
    best = None
    reached = 0
    scales = _start_scales(maneuver)
    vtol = 1e-12 * _limit_size(maneuver.limits)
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


def _start_scales(maneuver) -> list[float]:
    """Standard deviations of the random starts' coefficients (rad/s or m/s), cycled."""
    delta = np.abs(maneuver.goal.as_array() - maneuver.start.as_array()).max()
    base = max(delta, 0.05) / maneuver.duration * 4.0
    return [base * f for f in (0.1, 0.3, 1.0, 3.0)]


def _limit_size(lim) -> float:
    """The largest limit (rad/s, m/s or the width of l_range in m), at least 1."""
    return max(
        [v for v in (lim.psi_rate, lim.l_rate) if v is not None]
        + ([lim.l_range[1] - lim.l_range[0]] if lim.l_range else [])
        + [1.0]
    )


def reference_closest(
    maneuver, degree: int, smooth_ends: bool, starts: int = 40, seed: int = 0
) -> ReferenceClosest:
    """The least max_i |q_i(T) - qf_i| (rad or m) over SLSQP closest-point solves from
    standing still and ``starts - 1`` random starts, each point made to hold the limits
    on the dense scan (scaled towards standing still, which holds them, where it does
    not): the planner's closest residual, found independently."""
    with threadpool_limits(limits=1, user_api="blas"):
        return _reference_closest(maneuver, degree, smooth_ends, starts, seed)


def _reference_closest(maneuver, degree, smooth_ends, starts, seed) -> ReferenceClosest:
    prob = ReferenceProblem(maneuver, degree, smooth_ends, free_end=True)
    rng = np.random.default_rng(seed)
    goal = maneuver.goal.as_array()
    scales = _start_scales(maneuver)
    best = None
    for i in range(starts):
        z0 = np.zeros(2 * prob.nb) if i == 0 else prob.random_start(rng, scales[i % len(scales)])
        z = _held(prob, prob.closest(z0))
        res = float(np.max(np.abs(prob.final(z) - goal)))
        if best is None or res < best[0]:
            best = (res, z)
    res, z = best
    return ReferenceClosest(res, prob.final(z) - goal, z, prob.violation(z), prob.active(z), starts)


def _held(prob: ReferenceProblem, z: np.ndarray) -> np.ndarray:
    """c z with the largest c in [0, 1] (bisection) that holds the limits on the dense
    scan: the limits cut a convex set that holds standing still (z = 0)."""
    if prob.violation(z) <= 0.0:
        return z
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if prob.violation(mid * z) <= 0.0:
            lo = mid
        else:
            hi = mid
    return lo * z
