"""Exact refinement: min energy subject to q(T) = qf, within the limits.

Works on the orthonormal coefficients ``z = (a1, a2)`` of the chosen family
(:mod:`hopper_fw.planner.basis`), where the energy is ``T |z|^2``, the psi
and l goals are linear equalities, theta(T) = theta_f is one smooth
nonlinear equality with an analytic gradient, and every limit is linear in
``z`` on a grid of tau.  SLSQP solves it from several starts; the limits are
then checked exactly (polynomial extrema) and any violated point joins the
grid for another round (an exchange method), so the result holds the limits
everywhere, not only on the grid.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from hopper_fw.model import Maneuver
from hopper_fw.planner.basis import ZeroEndBasis
from hopper_fw.planner.fastpath import FastPath, Physics
from hopper_fw.planner.poly import abs_max, poly_min
from hopper_fw.planner.result import SolverResult

LIMIT_MARGIN = 1e-9
"""Relative margin kept inside every limit, so rounding never crosses it."""


@dataclass(frozen=True)
class RefineOptions:
    """Settings of the exact refinement: starts, SLSQP iterations, goal tolerance (SI)."""

    starts: int = 12
    maxiter: int = 300
    tolerance: float = 1e-11
    grid: int = 129
    exchange_rounds: int = 8


class Refiner:
    """Solves the equality-constrained minimum-energy problem for one maneuver."""

    def __init__(self, basis: ZeroEndBasis, maneuver: Maneuver, options: RefineOptions,
                 nodes: int = 64) -> None:  # 64: see fastpath.DEFAULT_NODES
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

    # --- the problem -------------------------------------------------------
    def energy(self, z):
        return self.T * float(z @ z)

    def residual(self, z) -> np.ndarray:
        """q(T) - qf, shape (3,)."""
        final, _ = self.path.evaluate(z, self.phys)
        return final - self.maneuver.goal.as_array()

    def _equality(self):
        def fun(z):
            lin = self._lin_rows @ z - self._lin_rhs
            theta = self.path.evaluate(z, self.phys)[0][2] - self._theta_goal
            return np.array([lin[0], lin[1], theta])

        def jac(z):
            return np.vstack([self._lin_rows, self.path.theta_gradient(z, self.phys)])

        return {"type": "eq", "fun": fun, "jac": jac}

    def constraint_jacobian(self, z: np.ndarray) -> np.ndarray:
        """d q(T) / dz, shape (3, 2 * size)."""
        return self._equality()["jac"](z)

    def _limit_rows(self, tau: np.ndarray, shrink: dict[str, float]):
        """Linear inequality rows G z + h >= 0 for the limits at ``tau``, or None.

        ``shrink`` tightens a limit (by name) on the grid, to cover the
        overshoot of the polynomial between grid points.
        """
        lim = self.maneuver.limits
        if not lim.any:
            return None
        n = self.n
        values = self.basis.values(tau)
        zero = np.zeros_like(values)
        rows, rhs = [], []
        keep = 1.0 - LIMIT_MARGIN
        if lim.psi_rate is not None:
            u1 = np.hstack([values, zero])
            rows += [-u1, u1]
            rhs += [np.full(len(tau), keep * lim.psi_rate - shrink.get("psi_rate", 0.0))] * 2
        if lim.l_rate is not None:
            u2 = np.hstack([zero, values])
            rows += [-u2, u2]
            rhs += [np.full(len(tau), keep * lim.l_rate - shrink.get("l_rate", 0.0))] * 2
        if lim.l_range is not None:
            lo, hi = lim.l_range
            l0 = self.maneuver.start.l
            span = (hi - lo) * LIMIT_MARGIN
            cum = np.hstack([np.zeros((len(tau), n)), self.T * self.basis.integrals(tau)])
            rows += [cum, -cum]
            rhs += [np.full(len(tau), l0 - lo - span - shrink.get("l_min", 0.0)),
                    np.full(len(tau), hi - l0 - span - shrink.get("l_max", 0.0))]
        return np.vstack(rows), np.concatenate(rhs)

    def _inequality(self, tau, shrink):
        rows = self._limit_rows(tau, shrink)
        if rows is None:
            return None
        g, h = rows
        return {"type": "ineq", "fun": lambda z: g @ z + h, "jac": lambda z: g}

    # --- solving -----------------------------------------------------------
    def polish(self, z: np.ndarray, steps: int = 4) -> np.ndarray:
        """Newton steps on the equalities alone (minimum-norm corrections)."""
        eq = self._equality()
        for _ in range(steps):
            c = eq["fun"](z)
            if np.max(np.abs(c)) < 1e-15:
                break
            j = eq["jac"](z)
            z = z - j.T @ np.linalg.solve(j @ j.T, c)
        return z

    def solve_from(self, z0: np.ndarray, tau: np.ndarray, shrink: dict[str, float] | None = None,
                   ) -> tuple[np.ndarray, int, int, str]:
        from scipy.optimize import minimize

        cons = [self._equality()]
        ineq = self._inequality(tau, shrink or {})
        if ineq is not None:
            cons.append(ineq)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = minimize(
                lambda z: (self.T * float(z @ z), 2.0 * self.T * z),
                z0, jac=True, method="SLSQP", constraints=cons,
                options={"maxiter": self.options.maxiter, "ftol": 1e-14},
            )
        z = res.x if ineq is not None else self.polish(res.x)
        return z, int(res.nit), int(res.nfev), str(res.message)

    def violations(self, z: np.ndarray) -> list[tuple[str, float, float]]:
        """Exact limit violations of coefficients z: (name, tau, excess) per limit."""
        return [(name, tau, excess) for name, tau, _v, _lim, excess in self.extrema(z)
                if excess > 0.0]

    def extrema(self, z: np.ndarray) -> list[tuple[str, float, float, float, float]]:
        """(name, tau, extreme value, limit, excess over the limit) per limited quantity.

        Extremes are exact (roots of the derivative polynomial), not sampled.
        """
        lim = self.maneuver.limits
        mono = self.basis.monomial.T.astype(float)  # (degree + 1, n)
        n = self.n
        u1 = mono @ z[:n]
        u2 = mono @ z[n:]
        out = []
        if lim.psi_rate is not None:
            tau, value = abs_max(u1)
            out.append(("psi_rate", tau, value, lim.psi_rate, value - lim.psi_rate))
        if lim.l_rate is not None:
            tau, value = abs_max(u2)
            out.append(("l_rate", tau, value, lim.l_rate, value - lim.l_rate))
        if lim.l_range is not None:
            ramp = np.arange(1, len(u2) + 1)
            lpoly = np.concatenate([[self.maneuver.start.l], self.T * u2 / ramp])
            lo, hi = lim.l_range
            tau_min, vmin = poly_min(lpoly)
            tau_max, neg_max = poly_min(-lpoly)
            out.append(("l_min", tau_min, vmin, lo, lo - vmin))
            out.append(("l_max", tau_max, -neg_max, hi, -neg_max - hi))
        return out

    def run(self, starts: list[np.ndarray]) -> tuple[SolverResult, list[tuple[float, np.ndarray]]]:
        """Best feasible optimum over ``starts``; also every local optimum found."""
        tol = self.options.tolerance
        nit = nfev = 0
        found: list[tuple[float, np.ndarray]] = []
        messages = []
        for z0 in starts:
            tau = self.grid
            z = z0
            shrink: dict[str, float] = {}
            for _ in range(self.options.exchange_rounds):
                z, it, fe, msg = self.solve_from(z, tau, shrink)
                nit += it
                nfev += fe
                bad = self.violations(z)
                if not bad:
                    break
                # exchange: the worst points join the grid, and the limit is
                # tightened by the overshoot seen between grid points
                tau = np.unique(np.concatenate([tau, [b[1] for b in bad]]))
                for name, _tau, excess in bad:
                    shrink[name] = shrink.get(name, 0.0) + 1.5 * excess
            messages.append(msg)
            res = np.max(np.abs(self.residual(z)))
            if res <= tol and not self.violations(z):
                found.append((self.energy(z), z))
        found.sort(key=lambda item: item[0])
        if found:
            energy, z = found[0]
            return SolverResult(z, energy, True, "goal reached exactly", nit, nfev), found
        best = min(starts, key=lambda s: np.max(np.abs(self.residual(s))))
        return SolverResult(best, float("nan"), False, messages[-1] if messages else "", nit,
                            nfev), found
