"""Exact refinement: min energy subject to q(T) = qf, within the limits.

Works on the orthonormal coefficients ``z = (a1, a2)`` of the chosen family
(:mod:`hopper_fw.planner.basis`), where the energy is ``T |z|^2``, the psi
and l goals are linear equalities, theta(T) = theta_f is one smooth
nonlinear equality with an analytic gradient, and every limit is linear in
``z`` at each tau: the limits cut a convex set, only the theta goal is not.

SLSQP solves it from several starts.  The limits enter exactly, not sampled:
(0, 1) is cut into intervals, and each interval's constraint is the polynomial's
maximum over it, at the real roots of its derivative or the interval's ends
(:class:`LimitConstraints`), so a solution holds the limits everywhere.

Rows that the ends fix are not constraints: u is exactly zero at tau = 0 and
1, l(0) = l0 and l(1) = lf.  A start or goal on a bound of ``l_range`` is
therefore feasible, and the margin kept inside a bound fades to zero towards
an end that sits on it, at the order at which l leaves the bound there.

When no start reaches the goal, the feasibility problem (:mod:`.feasibility`, passed
to :meth:`Refiner.run` by the orchestrator) minimises the largest goal residual within
the limits; it decides whether the goal is reachable at all and, if so, gives the start
that reaches it.  :meth:`Refiner.warm` is the refinement of a maneuver continued from known optima
(a library's grid neighbours): one exact local solve from each.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from math import comb

import numpy as np

from hopper_fw.model import Maneuver
from hopper_fw.planner.basis import ZeroEndBasis
from hopper_fw.planner.config import RefineOptions
from hopper_fw.planner.physics import FastPath, Physics
from hopper_fw.planner.result import Closest, Extremum, SolverResult

FEASIBILITY_AFTER = 2
"""Starts that must all miss the goal before a limited plan asks whether it is reachable."""
LIMIT_MARGIN = 1e-8
"""Relative margin kept inside every limit, so that neither SLSQP's constraint slack
(about 1e-11), the goal's Newton correction (steps of up to the goal tolerance) nor the
rounding of the emitted coefficients crosses it."""
END_CLEARANCE = 1e-6
"""Roots of u' this close to an end are not rate constraints (u = 0 at the end: a
smooth end's own double zero shows as a root there)."""
_RAMP = 1.0
"""Width (in tau) over which the margin fades in from an end that sits on the bound."""


class _Side:
    """One side of one limit, exactly: poly(tau) <= bound - margin(tau) on 0 < tau < 1.

    ``poly`` is a polynomial in tau whose ascending coefficients are ``P @ z + p0``;
    its extremes inside (0, 1) lie at the roots of the polynomial ``R @ z`` there
    (by default its derivative), ignoring roots within ``clearance`` of an end.
    """

    def __init__(
        self,
        name: str,
        P: np.ndarray,
        p0: np.ndarray,
        bound: float,
        margin,
        R: np.ndarray | None = None,
        clearance: float = 0.0,
    ) -> None:
        self.name, self.P, self.p0, self.bound, self.margin = name, P, p0, bound, margin
        self.R = np.polynomial.polynomial.polyder(P, axis=0) if R is None else R
        self.clearance = clearance


class LimitConstraints:
    """The limits as a fixed number of exact constraints for SLSQP.

    (0, 1) is cut into intervals at ``grid``; for each interval and each limit
    side, the constraint is ``bound - margin - max f`` over the interval, where the
    maximum is taken over the interval's end points and the real roots of f' inside
    it: the exact maximum of the polynomial, not a sample.  Its gradient is that of
    f at the maximiser (Danskin: f' = 0 there, or the point is a fixed grid point),
    so a solution meets every limit everywhere, without exchange rounds.
    """

    def __init__(self, sides: list[_Side], grid: np.ndarray) -> None:
        self.sides = sides
        inner = np.unique(grid[(grid > 0.0) & (grid < 1.0)])
        self.edges = np.concatenate([[0.0], inner, [1.0]])
        self.inner = inner
        self.size = len(sides) * (len(inner) + 1)
        self._powers = {}
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def _pow(self, tau: np.ndarray, degree: int) -> np.ndarray:
        return tau[:, None] ** np.arange(degree)

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Slack (>= 0 feasible), shape (size,), and its Jacobian (size, len(z))."""
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        values, rows = [], []
        m = len(self.inner)
        roots: dict[bytes, np.ndarray] = {}  # the two sides of a limit share f' up to sign
        for side in self.sides:
            coef = side.P @ z + side.p0
            deg = len(coef)
            if deg not in self._powers:
                self._powers[deg] = self._pow(self.inner, deg)
            slope = side.R @ z
            tag = np.abs(slope).tobytes()
            if tag not in roots:
                roots[tag] = interior_roots(slope, side.clearance)
            crit = roots[tag]
            pw = np.vstack([self._powers[deg], self._pow(crit, deg)])
            f = pw @ coef + side.margin(np.concatenate([self.inner, crit]))
            # interval j spans edges[j]..edges[j + 1]: grid points j - 1 and j, and roots
            left = np.concatenate([[-np.inf], f[:m]])
            right = np.concatenate([f[:m], [-np.inf]])
            arg = np.where(left >= right, np.arange(-1, m), np.arange(0, m + 1))
            best = np.maximum(left, right)
            for k, j in enumerate(np.searchsorted(self.edges, crit, side="right") - 1):
                if f[m + k] > best[j]:
                    best[j], arg[j] = f[m + k], m + k
            arg = np.maximum(arg, 0)  # the first interval's left end (tau = 0) is never chosen
            values.append(side.bound - best)
            rows.append(-(pw[arg] @ side.P))
        out = np.concatenate(values), np.vstack(rows)
        self._cache = (key, *out)
        return out

    def as_slsqp(self) -> dict:
        """The constraint for scipy's SLSQP."""
        return {
            "type": "ineq",
            "fun": lambda z: self.evaluate(z)[0],
            "jac": lambda z: self.evaluate(z)[1],
        }


def _constant(value: float):
    return lambda tau: np.full(len(tau), value)


def interior_roots(coef: np.ndarray, clear: float = 0.0) -> np.ndarray:
    """Real roots in (clear, 1 - clear) of an ascending polynomial (within 1e-7 of the
    real axis)."""
    nz = np.flatnonzero(coef)
    if len(nz) == 0 or nz[-1] == 0:
        return np.zeros(0)
    p = coef[: nz[-1] + 1]
    n = len(p) - 1
    if n == 1:
        r = np.array([-p[0] / p[1]])
    else:  # eigenvalues of the companion matrix (numpy's polyroots, without its checks)
        comp = np.zeros((n, n))
        comp[np.arange(1, n), np.arange(n - 1)] = 1.0
        comp[:, -1] = -p[:-1] / p[-1]
        r = np.linalg.eigvals(comp)
        r = r[np.abs(r.imag) < 1e-7].real
    return np.sort(r[(r > clear) & (r < 1.0 - clear)])


class Refiner:
    """Solves the equality-constrained minimum-energy problem for one maneuver."""

    def __init__(
        self, basis: ZeroEndBasis, maneuver: Maneuver, options: RefineOptions, nodes: int = 96
    ) -> None:  # 96: physics.DEFAULT_NODES
        self.basis = basis
        self.maneuver = maneuver
        self.options = options
        self.path = FastPath(basis, nodes=nodes)
        self.phys = Physics.single(maneuver)
        self.n = basis.size
        T = maneuver.duration
        self.T = T
        rows = self.path.linear_rows() * T
        delta = maneuver.goal.as_array() - maneuver.start.as_array()
        self._lin_rows, self._lin_rhs = rows, delta[:2]
        self._theta_goal = maneuver.goal.theta
        tau = 0.5 - 0.5 * np.cos(np.pi * np.arange(options.grid) / (options.grid - 1))
        self.grid = np.unique(tau)
        self._mono = basis.monomial.T.astype(float)  # (degree + 1, size)
        w = np.array([0.0, 1.0, -1.0])  # tau (1 - tau)
        if basis.smooth_ends:
            w = np.polynomial.polynomial.polymul(w, w)
        self._quotient = np.zeros((self.n, self.n))  # p_i = u_i / w, ascending, (size, size)
        for i in range(self.n):
            q = np.polynomial.polynomial.polydiv(self._mono[:, i], w)[0][: self.n]
            self._quotient[: len(q), i] = q
        self._limit_sides = self._sides()
        self.end_rows: tuple[np.ndarray, float, tuple[str, ...]] | None = None
        """Where an end of l sits on a bound: rows G (r, 2 size), the need h and each row's
        limit name, G z >= h (set by :meth:`_end_rows`)."""
        self.limits = LimitConstraints(self._limit_sides, self.grid) if self._limit_sides else None
        self._ends = self._end_rows()
        self._grid = self._grid_rows()

    # --- the problem -------------------------------------------------------
    def energy(self, z):
        return self.T * float(z @ z)

    def residual(self, z) -> np.ndarray:
        """q(T) - qf, shape (3,)."""
        final, _ = self.path.evaluate(z, self.phys)
        return final - self.maneuver.goal.as_array()

    def _equality_fun(self, z) -> np.ndarray:
        lin = self._lin_rows @ z - self._lin_rhs
        theta = self.path.evaluate(z, self.phys)[0][2] - self._theta_goal
        return np.array([lin[0], lin[1], theta])

    def constraint_jacobian(self, z: np.ndarray) -> np.ndarray:
        """d q(T) / dz, shape (3, 2 * size)."""
        return np.vstack([self._lin_rows, self.path.theta_gradient(z, self.phys)])

    def _equality(self):
        return {"type": "eq", "fun": self._equality_fun, "jac": self.constraint_jacobian}

    @property
    def sides(self) -> list[_Side]:
        """The limits as sides ``poly(tau) <= bound - margin(tau)`` (see :class:`_Side`)."""
        return self._limit_sides

    def margins(self) -> dict[str, float]:
        """The margin kept inside each limit (SI), by name."""
        return self._margins()

    def _margins(self) -> dict[str, float]:
        lim = self.maneuver.limits
        out = {}
        if lim.psi_rate is not None:
            out["psi_rate"] = LIMIT_MARGIN * lim.psi_rate
        if lim.l_rate is not None:
            out["l_rate"] = LIMIT_MARGIN * lim.l_rate
        if lim.l_range is not None:
            out["l_min"] = out["l_max"] = LIMIT_MARGIN * (lim.l_range[1] - lim.l_range[0])
        return out

    def _fade(self, tau: np.ndarray, slack0: float, slack1: float, margin: float) -> np.ndarray:
        """Margin at tau for a bound that l sits ``slack0``/``slack1`` inside of at the ends.

        Where an end is closer to the bound than the margin, the margin fades in as
        ((tau or 1 - tau) / _RAMP)^(z + 1): l leaves the bound at that order (u has a
        zero of order z there), and so does any rounding of the coefficients.
        """
        order = self.basis.zero_order + 1
        fade = np.ones_like(tau)
        if slack0 < margin:
            fade *= np.minimum(1.0, tau / _RAMP) ** order
        if slack1 < margin:
            fade *= np.minimum(1.0, (1.0 - tau) / _RAMP) ** order
        return margin * fade

    def _sides(self) -> list[_Side]:
        """Each limit as one or two sides ``poly(tau) <= bound`` (see :class:`_Side`)."""
        lim = self.maneuver.limits
        mono = self._mono  # (degree + 1, size)
        zero = np.zeros_like(mono)
        margin = self._margins()
        sides = []
        for name, rate, P in (
            ("psi_rate", lim.psi_rate, np.hstack([mono, zero])),
            ("l_rate", lim.l_rate, np.hstack([zero, mono])),
        ):
            if rate is not None:
                flat = _constant(margin[name])
                sides += [
                    _Side(name, P, np.zeros(len(P)), rate, flat, clearance=END_CLEARANCE),
                    _Side(name, -P, np.zeros(len(P)), rate, flat, clearance=END_CLEARANCE),
                ]
        if lim.l_range is not None:
            lo, hi = lim.l_range
            l0, lf = self.maneuver.start.l, self.maneuver.goal.l
            ramp = np.arange(1, len(mono) + 1)[:, None]
            integral = np.vstack([np.zeros((1, self.n)), self.T * mono / ramp])  # l - l0
            P = np.hstack([np.zeros_like(integral), integral])
            p0 = np.zeros(len(P))
            p0[0] = l0
            m = margin["l_max"]
            # l' = T u2 = T w p2: the extremes of l inside (0, 1) are the roots of p2 (the
            # roots of w are the ends' own, and would be degenerate constraints there)
            R = np.hstack([np.zeros_like(self._quotient), self._quotient])
            sides += [
                _Side("l_max", P, p0, hi, lambda tau: self._fade(tau, hi - l0, hi - lf, m), R),
                _Side("l_min", -P, -p0, -lo, lambda tau: self._fade(tau, l0 - lo, lf - lo, m), R),
            ]
        return sides

    def _end_rows(self) -> dict | None:
        """Where an end of l sits on a bound of l_range, l must leave it inwards at the
        order at which it can (z + 1, u having a zero of order z there) and by at least
        the faded margin's leading coefficient: the constraint as tau -> 0 (or 1),
        which no sampled or root-found point can state.  Linear rows G z + h >= 0."""
        lim = self.maneuver.limits
        if lim.l_range is None:
            return None
        lo, hi = lim.l_range
        l0, lf = self.maneuver.start.l, self.maneuver.goal.l
        m = self._margins()["l_max"]
        k = self.basis.zero_order + 1
        need = self._end_need()
        P = next(side.P for side in self._limit_sides if side.name == "l_max")
        at_start = P[k]  # coefficient of tau^k of l
        at_end = np.array([comb(j, k) * (-1) ** k for j in range(len(P))]) @ P  # of (1 - tau)^k
        rows, names = [], []
        for slack, row, upper in (
            (hi - l0, at_start, True),
            (l0 - lo, at_start, False),
            (hi - lf, at_end, True),
            (lf - lo, at_end, False),
        ):
            if slack < m:
                rows.append(-row if upper else row)
                names.append("l_max" if upper else "l_min")
        if not rows:
            return None
        g = np.vstack(rows)
        self.end_rows = (g, need, tuple(names))
        return {"type": "ineq", "fun": lambda z: g @ z - need, "jac": lambda z: g}

    def _end_need(self) -> float:
        """The least leading coefficient with which l leaves a bound at an end that sits
        on it: that of the faded margin (see :meth:`_fade`)."""
        return self._margins()["l_max"] / _RAMP ** (self.basis.zero_order + 1)

    # --- exact limit checks --------------------------------------------------
    def extrema(self, z: np.ndarray) -> list[Extremum]:
        """The worst extreme of each limited quantity, at the roots of the derivative
        polynomial (and the ends), not at samples."""
        out: dict[str, Extremum] = {}
        for side in self._limit_sides:
            coef = side.P @ z + side.p0
            tau = np.concatenate([[0.0, 1.0], interior_roots(side.R @ z)])
            vals = np.polynomial.polynomial.polyval(tau, coef)
            i = int(np.argmax(vals))
            flip = -1.0 if side.name == "l_min" else 1.0
            e = Extremum(
                side.name,
                float(tau[i]),
                flip * float(vals[i]),
                flip * side.bound,
                float(vals[i] - side.bound),
            )
            if side.name not in out or e.excess > out[side.name].excess:
                out[side.name] = e
        return list(out.values())

    # --- solving -----------------------------------------------------------
    def polish(self, z: np.ndarray, steps: int = 4) -> np.ndarray:
        """Newton steps on the equalities alone (minimum-norm corrections)."""
        for _ in range(steps):
            c = self._equality_fun(z)
            if np.max(np.abs(c)) < 1e-15:
                break
            z = z - newton_step(self.constraint_jacobian(z), c)
        return z

    def _slsqp(self, fun, z0, constraints, settled=None):
        """SLSQP; ``settled(x)`` (True once x is converged for our purposes) ends it early:
        with the limits' kinks SLSQP can dither at rounding level until maxiter."""
        from scipy.optimize import minimize

        callback = None
        if settled is not None:

            def callback(intermediate_result):
                if settled(intermediate_result.x):
                    raise StopIteration

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return minimize(
                fun,
                z0,
                jac=True,
                method="SLSQP",
                constraints=constraints,
                callback=callback,
                options={"maxiter": self.options.maxiter, "ftol": 1e-15},
            )

    def _settled(self, value, feasible):
        """A stopping test: value(x) changed by <= 1e-13 relative over 4 iterations, at
        points with feasible(x) true."""
        seen: list[float] = []

        def settled(x) -> bool:
            if not feasible(x):
                seen.clear()
                return False
            seen.append(value(x))
            recent = seen[-5:]
            return len(recent) == 5 and max(recent) - min(recent) <= 1e-13 * max(
                abs(recent[-1]), 1e-300
            )

        return settled

    def _feasible(self, x) -> bool:
        """Goal met to a hundredth of the tolerance and every (margined) limit constraint
        kept to half the smallest margin: SLSQP holds the kinked limit constraints only
        to about 1e-11, and the margin is there to absorb just that."""
        if np.max(np.abs(self._equality_fun(x))) > 0.01 * self.options.tolerance:
            return False
        slack = 0.5 * min(self._margins().values(), default=0.0)
        if self.limits is not None and self.limits.evaluate(x)[0].min() < -slack:
            return False
        return self._ends is None or bool(self._ends["fun"](x).min() >= -slack)

    def _grid_rows(self) -> dict | None:
        """The limits at the grid's interior points only: linear rows G z + h >= 0 (a
        relaxation of the exact constraints, smooth, for the first phase)."""
        if not self._limit_sides:
            return None
        tau = self.limits.inner
        G, h = [], []
        for side in self._limit_sides:
            pw = tau[:, None] ** np.arange(len(side.p0))
            G.append(-(pw @ side.P))
            h.append(side.bound - side.margin(tau) - pw @ side.p0)
        g, c = np.vstack(G), np.concatenate(h)
        return {"type": "ineq", "fun": lambda z: g @ z + c, "jac": lambda z: g}

    def solve_from(
        self, z0: np.ndarray, exact: bool = True, objective=None, extra: tuple = ()
    ) -> tuple[np.ndarray, int, int, str]:
        """One local solve from z0: (z, iterations, evaluations, message).

        ``exact=False`` takes the limits at the grid points only (smooth and several
        times cheaper: the first phase of :meth:`run`).  ``objective(z)`` -> (value,
        gradient) replaces energy / (2 T); ``extra``: more SLSQP inequality constraints
        (a robust plan's, :mod:`.robust`), held to 1e-14 for a point to count as settled."""

        def energy(z):  # energy / (2 T): its Hessian is I, SLSQP's first guess
            return 0.5 * float(z @ z), z

        fun = objective or energy
        cons = [self._equality()]
        if self.limits is not None:
            cons.append(self.limits.as_slsqp() if exact else self._grid)
        if self._ends is not None:
            cons.append(self._ends)
        cons += list(extra)
        held = self._feasible if exact else self._goal_met

        def feasible(x) -> bool:
            return held(x) and all(float(np.min(c["fun"](x))) >= -1e-14 for c in extra)

        res = self._slsqp(fun, z0, cons, self._settled(lambda z: fun(z)[0], feasible))
        z = res.x if self.limits is not None else self.polish(res.x)
        message = "converged" if "StopIteration" in str(res.message) else str(res.message)
        return z, int(res.nit), int(res.nfev), message

    def _goal_met(self, x) -> bool:
        return bool(np.max(np.abs(self._equality_fun(x))) <= 0.01 * self.options.tolerance)

    def accepts(self, z: np.ndarray) -> bool:
        """Goal within the tolerance and every limit kept, a quarter of the margin inside
        (float extrema of these coefficients; the emitted polynomials are checked
        exactly again)."""
        if np.max(np.abs(self.residual(z))) > self.options.tolerance:
            return False
        # where l leaves a bound at an end: its leading coefficient a quarter of the row's
        # requirement inside (the row asks for the faded margin's, as the extrema do)
        if self._ends is not None and self._ends["fun"](z).min() < -0.75 * self._end_need():
            return False
        fade = {side.name: side.margin for side in self._limit_sides}

        def allowed(e: Extremum) -> float:
            # a quarter of the margin (faded towards an end on the bound) inside; at an end,
            # l is the start or the goal (met to the tolerance; emission moves it inside)
            inside = -0.25 * float(fade[e.name](np.array([e.tau]))[0])
            return inside + (self.options.tolerance if e.tau in (0.0, 1.0) else 0.0)

        return all(e.excess <= allowed(e) for e in self.extrema(z))

    def run(
        self, starts: list[np.ndarray], closest: Callable[[list[np.ndarray]], Closest]
    ) -> tuple[SolverResult, list[tuple[float, np.ndarray]], Closest | None]:
        """Best feasible optimum over ``starts``, every local optimum found, and (only when
        the goal was not reached) the closest point within the limits.

        ``closest(pool)`` solves the feasibility problem (:mod:`.feasibility`) from a pool
        of points (the ends of the solves that missed the goal, then ``starts``).  With
        limits it runs as soon as the first :data:`FEASIBILITY_AFTER` starts all miss the
        goal (an unreachable goal costs SLSQP its whole iteration budget from every start):
        an unreachable goal ends the search there; a point that reaches it is one more
        start once no other start reached the goal.
        """
        zero = np.zeros(2 * self.n)
        if not np.any(self.residual(zero)):  # goal = start: standing still is the optimum
            return (
                SolverResult(zero, 0.0, True, "goal reached exactly (no motion)", 0, 1),
                [(0.0, zero)],
                None,
            )
        nit = nfev = 0
        found: list[tuple[float, np.ndarray]] = []
        message = ""
        near = None
        candidates = []
        missed = []  # where the solves that missed the goal ended
        for i, z0 in enumerate(starts):  # phase 1 (limits: on the grid only)
            if i == FEASIBILITY_AFTER and self.limits is not None and not candidates:
                near = closest([*missed, *starts])  # is it reachable at all?
                if near.residual > self.options.tolerance:
                    break
            z, it, fe, message = self.solve_from(z0, exact=self.limits is None)
            nit, nfev = nit + it, nfev + fe
            if self.limits is None:
                if self.accepts(z):
                    found.append((self.energy(z), z))
            elif np.max(np.abs(self.residual(z))) <= self.options.tolerance:
                candidates.append((self.energy(z), z))
            else:
                missed.append(z)
        # phase 2 (limits): the exact constraints from the best distinct grid optima
        distinct: list[tuple[float, np.ndarray]] = []
        for energy, z in sorted(candidates, key=lambda c: c[0]):
            if all(abs(energy - e) > 1e-7 * max(e, 1e-300) for e, _ in distinct):
                distinct.append((energy, z))
        for _, z0 in distinct:  # until exact_starts of them hold exactly
            z, it, fe, message = self.solve_from(z0)
            nit, nfev = nit + it, nfev + fe
            if not self.accepts(z):  # SLSQP can stall near the kinks: once more from there
                z, it, fe, message = self.solve_from(z)
                nit, nfev = nit + it, nfev + fe
            if self.accepts(z):
                found.append((self.energy(z), z))
                if len(found) >= self.options.exact_starts:
                    break
        if not found:
            near = near or closest([*missed, *starts])
            if near.residual <= self.options.tolerance:
                z, it, fe, message = self.solve_from(near.x)
                nit, nfev = nit + it, nfev + fe
                for cand in (z, near.x):
                    if self.accepts(cand):
                        found.append((self.energy(cand), cand))
                        break
        found.sort(key=lambda item: item[0])
        if found:
            energy, z = found[0]
            return SolverResult(z, energy, True, "goal reached exactly", nit, nfev), found, None
        return SolverResult(near.x, float("nan"), False, message, nit, nfev), found, near

    def warm(self, starts: list[np.ndarray]) -> SolverResult | None:
        """The lowest-energy accepted optimum of one exact local solve from each of the
        warm ``starts`` (coefficients, shape (2 size,)); None when none is accepted."""
        best = None
        nit = nfev = 0
        for z0 in starts:
            z, it, fe, _ = self.solve_from(z0, exact=True)
            nit, nfev = nit + it, nfev + fe
            if self.accepts(z) and (best is None or self.energy(z) < self.energy(best)):
                best = z
        if best is None:
            return None
        return SolverResult(best, self.energy(best), True, "goal reached exactly", nit, nfev)


def newton_step(jac: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """Minimum-norm dz with jac @ dz = residual (jac shape (m, n), m <= n); the
    least-squares one when jac loses rank (far goals, rounding)."""
    try:
        return jac.T @ np.linalg.solve(jac @ jac.T, residual)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(jac, residual, rcond=None)[0]
