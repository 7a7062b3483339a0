"""The paper's eq. 9 as the swarm's objective: energy + mu |q(T) - qf|^2, fused for speed."""

from __future__ import annotations

import numpy as np

from hopper_fw.planner.physics import FastPath


class PenaltyObjective:
    """The paper's eq. 9, fused for speed: energy + mu |q(T) - qf|^2 (+ limit penalties).

    Everything linear in ``x`` (energy, psi and l errors, the linear part of
    theta) is folded into one matrix per maneuver, so one evaluation of a
    swarm is a single matrix product and a dozen element-wise operations.
    Works for one maneuver (x: (P, 2 dim)) or a batch (x: (K, P, 2 dim)).
    """

    def __init__(self, path: FastPath, maneuvers, penalty: float, limit_grid: int = 33) -> None:
        single = not isinstance(maneuvers, (list, tuple))
        ms = [maneuvers] if single else list(maneuvers)
        n, dim = path.nodes, path.dim
        w = path.weights
        z = np.zeros((dim, n))
        zero = np.zeros(dim)
        mats, offsets, consts = [], [], []
        self.limits = any(m.limits.any for m in ms)
        tau_g = 0.5 - 0.5 * np.cos(np.pi * np.arange(limit_grid) / (limit_grid - 1))
        grid_u = path.basis.values(tau_g) @ (path._values_decode)
        grid_l = path.basis.integrals(tau_g) @ (path._values_decode)
        for m in ms:
            T = m.duration
            I, mass, d = m.robot.body_inertia, m.robot.leg_mass, m.robot.upper_leg_length
            q0, qf = m.start.as_array(), m.goal.as_array()
            sq = np.sqrt(mass)
            lin1 = np.concatenate([path._total, zero])
            lin2 = np.concatenate([zero, path._total])
            h = path.energy_matrix()
            dpsi, dl = qf[0] - q0[0], qf[1] - q0[1]
            q = T * h + penalty * T * T * (np.outer(lin1, lin1) + np.outer(lin2, lin2))
            b = -2.0 * penalty * T * (dpsi * lin1 + dl * lin2)
            cols = [
                np.vstack([z, sq * T * path._cumulative.T]),  # sqrt(m) (l - l0) at the nodes
                np.vstack([(path._values * w[:, None]).T, z]),  # w_q u1(tau_q)
                (T * lin1)[:, None],  # psi(T) - psi0
                q,
            ]
            if self.limits:
                gz = np.zeros_like(grid_u.T)
                cols += [
                    np.vstack([grid_u.T, gz]),
                    np.vstack([gz, grid_u.T]),
                    np.vstack([gz, T * grid_l.T]),
                ]
            mats.append(np.hstack(cols))
            off = np.zeros(mats[-1].shape[1])
            off[:n] = sq * (q0[1] + d)
            off[2 * n + 1 : 2 * n + 1 + 2 * dim] = b
            offsets.append(off)
            lim = m.limits
            inf = np.inf
            consts.append(
                [
                    q0[2] - qf[2],
                    T * I,
                    I,
                    penalty * (dpsi * dpsi + dl * dl),
                    penalty,
                    inf if lim.psi_rate is None else lim.psi_rate,
                    inf if lim.l_rate is None else lim.l_rate,
                    -inf if lim.l_range is None else lim.l_range[0] - q0[1],
                    inf if lim.l_range is None else lim.l_range[1] - q0[1],
                ]
            )
        self.n, self.dim, self.grid = n, dim, limit_grid
        if single:
            self._z, self._off = mats[0], offsets[0]
            self._c = [np.float64(c) for c in consts[0]]
        else:
            self._z, self._off = np.stack(mats), np.stack(offsets)[:, None, :]
            self._c = [np.asarray(c)[:, None] for c in zip(*consts, strict=True)]
            # per-node quantities broadcast over (K, P, nodes)
            self._c[2] = self._c[2][..., None]
            self._c[5:] = [c[..., None] for c in self._c[5:]]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Cost of each candidate, shape x.shape[:-1]."""
        n, dim = self.n, self.dim
        y = x @ self._z
        y += self._off
        dth0, TI, I, c0, mu = self._c[:5]
        den = y[..., :n] * y[..., :n]
        den += I
        s = (y[..., n : 2 * n] / den).sum(-1)
        dtheta = dth0 - y[..., 2 * n] + TI * s
        end = 2 * n + 1 + 2 * dim
        cost = (y[..., 2 * n + 1 : end] * x).sum(-1)
        cost += c0 + mu * dtheta * dtheta
        if self.limits:
            cost += mu * self._limit_violation(y[..., end:])
        return cost

    def _limit_violation(self, g: np.ndarray) -> np.ndarray:
        k = self.grid
        psi_rate, l_rate, l_lo, l_hi = self._c[5:]
        v = np.maximum(np.abs(g[..., :k]) - psi_rate, 0.0)
        total = (v * v).sum(-1)
        v = np.maximum(np.abs(g[..., k : 2 * k]) - l_rate, 0.0)
        total += (v * v).sum(-1)
        l = g[..., 2 * k :]
        v = np.maximum(l_lo - l, 0.0) + np.maximum(l - l_hi, 0.0)
        total += (v * v).sum(-1)
        return total
