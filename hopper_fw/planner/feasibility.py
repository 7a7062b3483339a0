"""The closest the family gets to a goal within the limits, and why it is a minimum.

The feasibility problem of one maneuver (a :class:`~.refine.Refiner`'s problem):

    minimise  s  over (z, s)  subject to  |q_i(T) - qf_i| <= s  (i = psi, l, theta)
                                          and every limit, everywhere on (0, 1]

(l(T) is free here, so the bounds of ``l_range`` hold at tau = 1 too).  psi(T) and l(T)
are linear in z, theta(T) is smooth, every limit is linear in z at each tau.  It is
solved in two steps:

1. **Approximately** (:meth:`ClosestSolver.approximate`): SLSQP on the limits sampled at
   Chebyshev points, then exchange rounds: the exact local maxima of each limit (at the
   real roots of its derivative) that pass, or nearly reach, their bound join the samples
   and SLSQP runs again from there.
2. **Exactly** (:meth:`ClosestSolver.polish`): the active constraints (goal components
   at s, limits at their exact local maxima) are chosen by non-negative least squares on
   the stationarity condition, then Newton steps on the KKT conditions (theta's exact
   Hessian, and the curvature a moving maximum adds) converge to a point where the
   residual's gradient is balanced by the active limits.  It is accepted only if every
   multiplier has its sign, no other limit or goal component passes its bound, and the
   KKT residual is at rounding level; the least eigenvalue of the Lagrangian's Hessian on
   the active constraints' tangent space is recorded (> 0: a strict local minimum).

A point of the approximate step that reaches the goal is reported only once it holds the
exact limits (a quarter margin inside), so "reachable" is shown by a point, too.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize, nnls

from hopper_fw.model import coupling_slope
from hopper_fw.planner.refine import Refiner, interior_roots
from hopper_fw.planner.result import KKT, RESTARTS, Certificate, Closest

SAMPLES = 17
"""Chebyshev points per limit side in the approximate step."""
ROUNDS = 3
"""Exchange rounds before the exact step (more where it does not yet certify)."""
MORE_ROUNDS = 16
"""Exchange rounds at most, in all."""
NEAR = 1e-3
"""Local maxima this close to their bound (relative) join the samples."""
CANDIDATE = 1e-2
"""Constraints this close to active (relative) are offered to the active-set choice."""
STATIONARY = 1e-8
"""Largest KKT residual (relative) of a point Newton's method certifies."""
FIRST_ORDER = 1e-5
"""Largest KKT residual (relative) of a point certified by its multipliers alone."""
HELD = 0.75
"""Largest excess over the margined bound, in margins, of a point that holds a limit: a
quarter of the margin inside the bound itself."""
POLISHED = 4
"""Best distinct approximate minima that are taken to the exact step."""
_P = np.polynomial.polynomial


@dataclass(frozen=True)
class _Constraint:
    """One candidate active constraint: a limit side at a local maximum ``tau`` (or at
    tau = 1), or an end row (``side`` None, ``row`` its index)."""

    name: str
    side: int | None
    tau: float
    row: int | None = None


def _cheb(n: int) -> np.ndarray:
    return 0.5 - 0.5 * np.cos(np.pi * np.arange(n) / (n - 1))


def theta_hessian(refiner: Refiner, z: np.ndarray) -> np.ndarray:
    """d^2 theta(T) / dz^2 of the refiner's maneuver at coefficients z, (2 size, 2 size).

    theta(T) = theta0 - T sum_q w_q k(s_q) u1_q with s_q = l0 + d + T C_q . a2 and
    u1_q = V_q . a1: no a1 a1 block, a1 a2 = -T^2 sum w k' V C^T, a2 a2 = -T^3 sum w k''
    u1 C C^T."""
    path, phys = refiner.path, refiner.phys
    dim, T = path.dim, phys.duration
    u1 = path._values @ z[:dim]
    s = phys.start[1] + phys.d + T * (path._cumulative @ z[dim:])
    inertia, mass = phys.inertia, phys.mass
    dk = coupling_slope(s, inertia, mass)
    den = inertia + mass * s * s
    d2k = 2.0 * inertia * mass * (inertia - 3.0 * mass * s * s) / den**3
    v, c, w = path._values, path._cumulative, path.weights
    cross = -T * T * (v.T * (w * dk)) @ c
    h = np.zeros((2 * dim, 2 * dim))
    h[:dim, dim:] = cross
    h[dim:, :dim] = cross.T
    h[dim:, dim:] = -(T**3) * (c.T * (w * d2k * u1)) @ c
    return h


class ClosestSolver:
    """The feasibility problem of one maneuver, on a :class:`~.refine.Refiner` (its limit
    sides, goal residual and Jacobian, end rows and margins)."""

    def __init__(self, refiner: Refiner) -> None:
        self.ref = refiner
        self.n2 = 2 * refiner.n
        self.sides = refiner.sides
        self._ends = refiner.end_rows
        self._scale = [max(abs(side.bound), 1e-3) for side in self.sides]

    # --- the limits at their exact local maxima ----------------------------------------
    def _free_end(self, side) -> bool:
        """l(T) is free in this problem: the l sides hold at tau = 1 too."""
        return side.name in ("l_max", "l_min")

    def peaks(self, j: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Side j's critical points in (0, 1] (tau = 1 for l) and its excess there over the
        margined bound (> 0: violated), each (m,)."""
        side = self.sides[j]
        tau = interior_roots(side.R @ z, side.clearance)
        if self._free_end(side):
            tau = np.append(tau, 1.0)
        coef = side.P @ z + side.p0
        return tau, _P.polyval(tau, coef) + side.margin(tau) - side.bound

    def worst_excess(self, z: np.ndarray) -> float:
        """max over the sides of excess / margin at z (<= 0: every limit kept with all its
        margin, <= :data:`HELD`: a quarter of it; -inf without limits)."""
        margins = self.ref.margins()
        worst = -np.inf
        for j, side in enumerate(self.sides):
            _, excess = self.peaks(j, z)
            if len(excess):
                worst = max(worst, float(excess.max()) / margins[side.name])
        if self._ends is not None:
            g, need, _ = self._ends
            worst = max(worst, float(np.max(need - g @ z)) / max(need, 1e-300))
        return worst

    # --- step 1: sampled limits and exchange rounds --------------------------------------
    def approximate(
        self, z0: np.ndarray, rounds: int = ROUNDS, samples: list | None = None
    ) -> tuple[np.ndarray, list, int]:
        """(z, samples, SLSQP iterations) after up to ``rounds`` exchange rounds from z0
        (``samples``: per side, the taus to start from; default Chebyshev points)."""
        ref = self.ref
        if samples is None:
            samples = []
            for side in self.sides:
                tau = _cheb(SAMPLES)[1:]
                samples.append(tau if self._free_end(side) else tau[:-1])
        cache: dict = {}

        def goal(z):
            key = z.tobytes()
            if key not in cache:
                cache.clear()
                cache[key] = (ref._equality_fun(z), ref.constraint_jacobian(z))
            return cache[key]

        def fun(v):
            g = np.zeros(self.n2 + 1)
            g[-1] = 1.0
            return float(v[-1]), g

        def band(v):
            r = goal(v[:-1])[0]
            return np.concatenate([v[-1] - r, v[-1] + r])

        def band_jac(v):
            j = goal(v[:-1])[1]
            one = np.ones((3, 1))
            return np.vstack([np.hstack([-j, one]), np.hstack([j, one])])

        v = np.append(z0, float(np.max(np.abs(goal(z0)[0]))))
        nit = 0
        margins = ref.margins()
        for _ in range(rounds):
            cons = [{"type": "ineq", "fun": band, "jac": band_jac}, *self._linear(samples)]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = minimize(
                    fun,
                    v,
                    jac=True,
                    method="SLSQP",
                    constraints=cons,
                    callback=_stopper(ref._settled(lambda v: float(v[-1]), lambda v: True)),
                    options={"maxiter": ref.options.maxiter, "ftol": 1e-15},
                )
            nit += int(res.nit)
            v = res.x
            z = v[:-1]
            violated = False
            for j, side in enumerate(self.sides):
                tau, excess = self.peaks(j, z)
                near = tau[excess > -NEAR * self._scale[j]]
                if len(near):
                    old = samples[j]
                    new = near[np.min(np.abs(old[None, :] - near[:, None]), axis=1) > 1e-12]
                    samples[j] = np.sort(np.concatenate([old, new]))
                violated |= bool(np.any(excess > (HELD - 0.5) * margins[side.name]))
            if not violated:
                break
        return v[:-1], samples, nit

    def _linear(self, samples: list) -> list[dict]:
        """The sampled limits (and the end rows) as linear SLSQP constraints on (z, s)."""
        rows, rhs = [], []
        for side, tau in zip(self.sides, samples, strict=True):
            pw = tau[:, None] ** np.arange(len(side.p0))
            rows.append(pw @ side.P)
            rhs.append(side.bound - side.margin(tau) - pw @ side.p0)
        if self._ends is not None:
            g, need, _ = self._ends
            rows.append(-g)
            rhs.append(np.full(len(g), -need))
        if not rows:
            return []
        a = np.hstack([np.vstack(rows), np.zeros((sum(len(r) for r in rhs), 1))])
        b = np.concatenate(rhs)
        return [{"type": "ineq", "fun": lambda v: b - a @ v, "jac": lambda v: -a}]

    # --- step 2: the KKT point ---------------------------------------------------------
    def _candidates(self, z: np.ndarray) -> tuple[list[int], list[_Constraint]]:
        """Goal components within CANDIDATE of s, and limits within CANDIDATE of their
        bound at an exact local maximum (and active end rows)."""
        r = self.ref._equality_fun(z)
        s = float(np.max(np.abs(r)))
        goals = [i for i in range(3) if abs(r[i]) >= (1.0 - CANDIDATE) * s]
        limits = []
        for j, side in enumerate(self.sides):
            tau, excess = self.peaks(j, z)
            limits += [
                _Constraint(side.name, j, float(t))
                for t, e in zip(tau, excess, strict=True)
                if e >= -CANDIDATE * self._scale[j]
            ]
        if self._ends is not None:
            g, need, names = self._ends
            value = g @ z - need
            limits += [
                _Constraint(names[k], None, 0.0, k)
                for k in range(len(g))
                if value[k] <= CANDIDATE * max(need, 1e-300)
            ]
        return goals, limits

    def _sampled_candidates(self, z: np.ndarray, samples: list) -> list[_Constraint]:
        """The sampled limits within CANDIDATE of their bound at z (and active end rows)."""
        out = []
        for j, side in enumerate(self.sides):
            tau = samples[j]
            coef = side.P @ z + side.p0
            excess = _P.polyval(tau, coef) + side.margin(tau) - side.bound
            out += [
                _Constraint(side.name, j, float(t))
                for t, e in zip(tau, excess, strict=True)
                if e >= -CANDIDATE * self._scale[j]
            ]
        return out + [c for c in self._candidates(z)[1] if c.side is None]

    def _rows(self, z: np.ndarray, limits: list[_Constraint], fixed: bool = False):
        """Per constraint: its gradient (m, 2 size), value (<= 0 kept, (m,)), the curvature
        its moving maximum adds (m, 2 size, 2 size); and the constraints with each tau
        moved to the maximum next to it (``fixed``: taus kept, as sampled)."""
        n2 = self.n2
        grads, values, curv, moved = [], [], [], []
        for c in limits:
            if c.side is None:
                g, need, _ = self._ends
                grads.append(-g[c.row])
                values.append(need - float(g[c.row] @ z))
                curv.append(np.zeros((n2, n2)))
                moved.append(c)
                continue
            side = self.sides[c.side]
            coef = side.P @ z + side.p0
            k = np.arange(len(coef))
            t = c.tau
            if t < 1.0 and not fixed:  # Newton on the derivative: the maximum moves with z
                d1, d2 = _P.polyder(coef), _P.polyder(coef, 2)
                for _ in range(3):
                    slope = _P.polyval(t, d2)
                    if slope >= 0.0:
                        break
                    t = float(np.clip(t - _P.polyval(t, d1) / slope, 0.0, 1.0))
            pw = t**k
            grads.append(pw @ side.P)
            values.append(float(pw @ coef + side.margin(np.array([t]))[0] - side.bound))
            if 0.0 < t < 1.0:
                dpw = k * t ** np.maximum(k - 1, 0)
                d2pw = k * (k - 1) * t ** np.maximum(k - 2, 0)
                gt, gtt = dpw @ side.P, float(d2pw @ coef)
                curv.append(-np.outer(gt, gt) / gtt if gtt < 0.0 else np.zeros((n2, n2)))
            else:
                curv.append(np.zeros((n2, n2)))
            moved.append(_Constraint(c.name, c.side, t))
        shape = (len(limits), n2)
        return np.array(grads).reshape(shape), np.array(values), curv, moved

    def _multipliers(self, z, goals, limits, fixed: bool = False):
        """Non-negative multipliers that best balance the stationarity condition at z:
        (mu per goal component, lambda per limit)."""
        r = self.ref._equality_fun(z)
        jac = self.ref.constraint_jacobian(z)
        grads, _, _, _ = self._rows(z, limits, fixed)
        cols = [np.append(np.sign(r[i]) * jac[i], 1.0) for i in goals]
        cols += [np.append(g, 0.0) for g in grads]
        target = np.zeros(self.n2 + 1)
        target[-1] = 1.0
        coef, _ = nnls(np.array(cols).T, target, maxiter=50 * len(cols))
        return coef[: len(goals)], coef[len(goals) :]

    def polish(self, z: np.ndarray, starts: int) -> Closest | None:
        """The KKT point next to z (an approximate minimum), certified, or None where
        Newton's method does not settle on one whose multipliers have their signs.

        The active set is the candidates' support under non-negative least squares; a
        multiplier that turns negative drops its constraint, a goal component or limit
        maximum that passes its bound joins the candidates, and the choice is made again
        (at most 6 times)."""
        ref = self.ref
        goals, limits = self._candidates(z)
        for _ in range(6):
            mu, lam = self._multipliers(z, goals, limits)
            tiny = 1e-12 * max(float(lam.max(initial=0.0)), float(mu.max(initial=0.0)), 1e-300)
            act_g = [i for i, m in zip(goals, mu, strict=True) if m > tiny]
            act_l = [c for c, v in zip(limits, lam, strict=True) if v > tiny]
            mu = np.array([m for m in mu if m > tiny])
            lam = np.array([v for v in lam if v > tiny])
            if not act_g:
                return None
            r = ref._equality_fun(z)
            s = float(np.max(np.abs(r)))
            out = self._newton(z, s, np.sign(r), act_g, mu / mu.sum(), act_l, lam)
            if out is None:
                return None
            zn, sn, mun, lamn, moved, residual = out
            worst_l = int(np.argmin(lamn)) if len(lamn) else None
            if worst_l is not None and lamn[worst_l] < -1e-10 * max(1.0, float(lamn.max())):
                drop = act_l[worst_l]
                limits = [c for c in limits if c is not drop]
                continue
            if mun.min() < -1e-10:
                goals = [i for i in goals if i != act_g[int(np.argmin(mun))]]
                continue
            rn = ref._equality_fun(zn)
            added = self._violated(zn, rn, sn, act_g, moved)
            if added:
                z = zn
                goals, limits = self._candidates(z)
                goals = sorted(set(goals) | set(act_g) | set(added[0]))
                limits = _merged(limits, [*moved, *added[1]])
                continue
            if residual > STATIONARY:
                return None
            return self._certified(zn, sn, act_g, mun, moved, lamn, residual, starts)
        return None

    def _newton(self, z, s, sign, goals, mu, limits, lam, steps: int = 12):
        """Newton's method on the KKT conditions of the active set (goals, limits):
        (z, s, mu, lam, limits with their maxima moved, relative residual), or None where
        it diverges or two tracked maxima merge."""
        ref, n2 = self.ref, self.n2
        na, nl = len(goals), len(limits)
        residual = None
        previous = np.inf
        for _ in range(steps):
            r = ref._equality_fun(z)
            jac = ref.constraint_jacobian(z)
            grads, values, curv, limits = self._rows(z, limits)
            if _duplicated(limits):  # two maxima ran into one: this active set is wrong
                return None
            sj = np.array([sign[i] * jac[i] for i in goals]).reshape(na, n2)
            h = np.zeros((n2, n2))
            if 2 in goals:
                h += mu[goals.index(2)] * sign[2] * theta_hessian(ref, z)
            for k in range(nl):
                h += lam[k] * curv[k]
            size = n2 + 1 + na + nl
            kkt = np.zeros((size, size))
            kkt[:n2, :n2] = h
            kkt[:n2, n2 + 1 : n2 + 1 + na] = sj.T
            kkt[:n2, n2 + 1 + na :] = grads.T
            kkt[n2, n2 + 1 : n2 + 1 + na] = -1.0
            kkt[n2 + 1 : n2 + 1 + na, :n2] = sj
            kkt[n2 + 1 : n2 + 1 + na, n2] = -1.0
            kkt[n2 + 1 + na :, :n2] = grads
            stat = sj.T @ mu + grads.T @ lam
            f = np.concatenate(
                [stat, [1.0 - mu.sum()], [sign[i] * r[i] - s for i in goals], values]
            )
            scale = max(float(np.max(np.abs(sj))), 1e-300)
            residual = max(float(np.max(np.abs(stat))) / scale, float(np.max(np.abs(f[n2:]))))
            if residual < 1e-13:
                break
            if residual > 10.0 * previous:  # diverging: not the active set of a minimum
                return None
            previous = residual
            step = np.linalg.lstsq(kkt, -f, rcond=None)[0]
            if not np.all(np.isfinite(step)):
                return None
            z = z + step[:n2]
            s = s + step[n2]
            mu = mu + step[n2 + 1 : n2 + 1 + na]
            lam = lam + step[n2 + 1 + na :]
        self._last_kkt = (kkt, na, nl)
        return z, s, mu, lam, limits, residual

    def _violated(self, z, r, s, goals, limits):
        """Goal components past s and limit maxima past their margined bound that are not
        in the active set: (goal indices, constraints), or None."""
        margins = self.ref.margins()
        new_goals = [i for i in range(3) if i not in goals and abs(r[i]) > s * (1 + 1e-9)]
        new_limits = []
        for j, side in enumerate(self.sides):
            tau, excess = self.peaks(j, z)
            for t, e in zip(tau, excess, strict=True):
                known = any(c.side == j and abs(c.tau - t) < 1e-6 for c in limits)
                if e > 0.25 * margins[side.name] and not known:
                    new_limits.append(_Constraint(side.name, j, float(t)))
        if self._ends is not None:
            g, need, names = self._ends
            for k in np.flatnonzero(g @ z - need < -0.25 * need):
                if not any(c.row == k for c in limits):
                    new_limits.append(_Constraint(names[k], None, 0.0, int(k)))
        return (new_goals, new_limits) if new_goals or new_limits else None

    def _certified(self, z, s, goals, mu, limits, lam, residual, starts) -> Closest:
        """The certified closest point: its multipliers per limit name and the curvature
        on the active constraints' tangent space."""
        kkt, na, nl = self._last_kkt
        n2 = self.n2
        tangent, curvature = _second_order(kkt[n2 + 1 :, : n2 + 1], kkt[:n2, :n2])
        per = _per_limit(limits, lam)
        binding = _binding(per)
        weights = [0.0, 0.0, 0.0]
        for i, m in zip(goals, mu, strict=True):
            weights[i] = float(m)
        cert = Certificate(KKT, residual, curvature, tuple(weights), starts, tangent)
        r = self.ref._equality_fun(z)
        return Closest(
            z,
            float(np.max(np.abs(r))),
            binding,
            tuple((n, per[n]) for n in binding),
            cert,
        )

    # --- the search ----------------------------------------------------------------------
    def closest(self, starts: list[np.ndarray], tolerance: float) -> Closest:
        """The closest point from ``starts`` and from standing still (always within the
        limits): the first that reaches the goal within ``tolerance`` and holds the exact
        limits; else the nearest of the best :data:`POLISHED` distinct approximate minima,
        each made exact and certified (:meth:`certify`) unless a nearer one is already
        certified."""
        tries = [np.zeros(self.n2), *starts]
        found = []
        for z0 in tries:
            z, samples, _ = self.approximate(z0)
            s = self._distance(z)
            if s <= tolerance:
                z, s = self._exact_reach(z, samples, tolerance)
                if s <= tolerance:
                    return Closest(z, s, self._active(z))
            found.append((s, z, samples))
        found.sort(key=lambda f: f[0])
        distinct = []
        for s, z, samples in found:
            if all(abs(s - d[0]) > 1e-9 * max(s, 1e-300) for d in distinct):
                distinct.append((s, z, samples))
        best = None
        for s, z, samples in distinct[:POLISHED]:
            if best is not None and s >= best.residual:
                break  # the sampled limits relax the exact ones: it cannot end nearer
            near = self.certify(z, samples, len(tries))
            if best is None or near.residual < best.residual:
                best = near
        return best

    def certify(self, z: np.ndarray, samples: list, starts: int) -> Closest:
        """The approximate minimum z made exact and certified: Newton's method on the KKT
        conditions (:meth:`polish`), after more exchange rounds where it does not settle;
        else, at the point made to hold the exact limits, the first-order conditions by
        non-negative multipliers (:meth:`first_order`); else the best of ``starts``
        (uncertified)."""
        near = self.polish(z, starts)
        if near is not None:
            return near
        z, samples, _ = self.approximate(z, MORE_ROUNDS - ROUNDS, samples)
        near = self.polish(z, starts)
        if near is not None:
            return near
        if self.worst_excess(z) <= HELD:  # the relaxation's minimum holds the exact limits
            near = self.first_order(z, starts, samples)
            if near is not None:
                return near
        z = self.held(z)
        near = self.first_order(z, starts)
        if near is not None:
            return near
        cert = Certificate(RESTARTS, None, None, None, starts)
        return Closest(z, self._distance(z), self._active(z), (), cert)

    def held(self, z: np.ndarray) -> np.ndarray:
        """z moved towards standing still (within every limit, and the limits cut a convex
        set) just enough to hold the exact limits a quarter margin inside: the largest
        factor c in [0, 1] with c z holding them, by bisection (z itself where it holds)."""
        if self.worst_excess(z) <= HELD:
            return z
        lo, hi = 0.0, 1.0
        if self.worst_excess(lo * z) > HELD:
            return z  # standing still does not hold them either (a start on a bound)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if self.worst_excess(mid * z) <= HELD:
                lo = mid
            else:
                hi = mid
        return lo * z

    def first_order(self, z: np.ndarray, starts: int, samples: list | None = None):
        """The first-order (KKT) conditions at z, a point that holds the limits: the
        non-negative multipliers of the constraints within CANDIDATE of active that best
        balance the goal's gradient, certified where they do to :data:`FIRST_ORDER`.

        With ``samples``, the constraints are the sampled limits z minimises (the
        relaxation of the approximate step): a local minimum of a relaxation that holds
        the exact limits is a local minimum of the exact problem.  Without, they are the
        limits at their exact local maxima.  A :class:`Closest` or None."""
        goals, limits = self._candidates(z)
        if not goals:
            return None
        if samples is not None:
            limits = self._sampled_candidates(z, samples)
        fixed = samples is not None
        mu, lam = self._multipliers(z, goals, limits, fixed=fixed)
        r = self.ref._equality_fun(z)
        jac = self.ref.constraint_jacobian(z)
        grads, _, curv, _ = self._rows(z, limits, fixed=fixed)
        sj = np.array([np.sign(r[i]) * jac[i] for i in goals])
        stat = sj.T @ mu + grads.T @ lam
        residual = max(
            float(np.max(np.abs(stat))) / max(float(np.max(np.abs(sj))), 1e-300),
            abs(1.0 - float(mu.sum())),
        )
        if residual > FIRST_ORDER:
            return None
        per = _per_limit(limits, lam)
        binding = _binding(per)
        weights = [0.0, 0.0, 0.0]
        for i, m in zip(goals, mu, strict=True):
            weights[i] = float(m)
        # second order, on the support of the multipliers
        tiny = 1e-12 * max(float(lam.max(initial=0.0)), float(mu.max()), 1e-300)
        rows = [np.append(sj[a], -1.0) for a in range(len(goals)) if mu[a] > tiny]
        rows += [np.append(grads[k], 0.0) for k in range(len(limits)) if lam[k] > tiny]
        hess = np.zeros((self.n2, self.n2))
        if 2 in goals:
            hess += mu[goals.index(2)] * np.sign(r[2]) * theta_hessian(self.ref, z)
        for k in range(len(limits)):
            hess += lam[k] * curv[k]
        tangent, curvature = _second_order(np.array(rows).reshape(-1, self.n2 + 1), hess)
        cert = Certificate(KKT, residual, curvature, tuple(weights), starts, tangent)
        multipliers = tuple((n, per[n]) for n in binding)
        return Closest(z, self._distance(z), binding, multipliers, cert)

    def _distance(self, z: np.ndarray) -> float:
        return float(np.max(np.abs(self.ref.residual(z))))

    def _exact_reach(self, z, samples, tolerance):
        """Exchange rounds until a point that reaches the goal holds the exact limits a
        quarter margin inside, as :meth:`~.refine.Refiner.accepts` asks: (z, its distance;
        inf where it does not hold them)."""
        for _ in range(MORE_ROUNDS):
            if self.worst_excess(z) <= HELD:
                return z, self._distance(z)
            z, samples, _ = self.approximate(z, 1, samples)
            if self._distance(z) > tolerance:
                break
        return (z, self._distance(z)) if self.worst_excess(z) <= HELD else (z, np.inf)

    def _active(self, z: np.ndarray) -> tuple[str, ...]:
        """The limits within 1e-6 (relative) of their bound at z."""
        return tuple(
            sorted(
                {e.name for e in self.ref.extrema(z) if e.excess > -1e-6 * max(abs(e.limit), 1e-3)}
            )
        )


def _second_order(active: np.ndarray, hess: np.ndarray) -> tuple[int, float | None]:
    """(dimension of the tangent space of the active constraints' rows ``active`` (m, n +
    1) in (z, s), the least eigenvalue of the Lagrangian's Hessian ``hess`` (n, n) on it,
    None at a vertex)."""
    from scipy.linalg import null_space

    n = hess.shape[0]
    basis = null_space(active) if len(active) else np.eye(n + 1)
    if basis.shape[1] == 0:
        return 0, None
    full = np.zeros((n + 1, n + 1))
    full[:n, :n] = hess
    return basis.shape[1], float(np.linalg.eigvalsh(basis.T @ full @ basis).min())


def _per_limit(limits: list[_Constraint], lam: np.ndarray) -> dict[str, float]:
    """The multipliers summed per limit name."""
    per: dict[str, float] = {}
    for c, value in zip(limits, lam, strict=True):
        per[c.name] = per.get(c.name, 0.0) + float(value)
    return per


def _binding(per: dict[str, float]) -> tuple[str, ...]:
    """The limits of a positive multiplier, largest first."""
    top = max(per.values(), default=0.0)
    names = [n for n, v in per.items() if v > 1e-9 * max(top, 1e-300)]
    return tuple(sorted(names, key=lambda n: -per[n]))


def _duplicated(limits: list[_Constraint]) -> bool:
    seen = sorted((c.side, c.tau) for c in limits if c.side is not None)
    return any(
        a[0] == b[0] and abs(a[1] - b[1]) < 1e-7 for a, b in zip(seen, seen[1:], strict=False)
    )


def _merged(a: list[_Constraint], b: list[_Constraint]) -> list[_Constraint]:
    """The constraints of a and b, one per side and maximum (taus within 1e-6)."""
    out: list[_Constraint] = []
    for c in [*a, *b]:
        if not any(d.side == c.side and d.row == c.row and abs(d.tau - c.tau) < 1e-6 for d in out):
            out.append(c)
    return out


def _stopper(settled):
    """An SLSQP callback that ends the run once ``settled(x)``."""

    def callback(intermediate_result):
        if settled(intermediate_result.x):
            raise StopIteration

    return callback


def closest(refiner: Refiner, starts: list[np.ndarray]) -> Closest:
    """:meth:`ClosestSolver.closest` of the refiner's maneuver at its goal tolerance."""
    return ClosestSolver(refiner).closest(starts, refiner.options.tolerance)
