"""The family's physics in closed form: q(T) and the energy without an ODE solver.

For coefficients ``a1``, ``a2`` (see :mod:`hopper_fw.planner.basis`), with
tau = t / T::

    psi(T)   = psi0 + T * e . a1                      (closed form)
    l(tau)   = l0 + T * C(tau) . a2                   (closed form)
    theta(T) = theta0 - T * sum_q w_q k(l(tau_q)) u1(tau_q)   (Gauss-Legendre)
    energy   = T * (|a1|^2 + |a2|^2)                  (orthonormal basis)

All of it is one matrix product per axis followed by a few element-wise
operations, so a whole swarm (any leading batch shape) costs one call.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as npleg

from hopper_fw.model import coupling, coupling_slope
from hopper_fw.planner.basis import ZeroEndBasis

DEFAULT_NODES = 96
"""Gauss-Legendre nodes for theta(T).

The integrand k(l(tau)) u1(tau) is analytic; its nearest singularities are
the poles of k at l + d = +-i sqrt(I / m), so the error falls geometrically
at a rate set by sqrt(I / m) against the swing of l.  Measured against
solve_ivp (rtol 1e-13) over random robots with I / m >= 0.05 m^2 and
degrees up to 11: 48 nodes 5e-11, 64 nodes 1e-10 at worst (hypothesis found
I/m = 0.055 m^2, degree 10), 96 nodes 1e-12 (the integrator's floor).  The
refinement uses 64 and the final polynomials are checked with adaptive
quadrature; the swarm, which only ranks candidates, uses 32.
"""


@lru_cache(maxsize=32)
def gauss_legendre_01(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of Gauss-Legendre quadrature on [0, 1], shapes (nodes,).

    Cached (numpy's rule costs an eigenvalue solve, 0.5 s at 2048 nodes); read-only.
    """
    x, w = npleg.leggauss(nodes)
    x, w = 0.5 * (x + 1.0), 0.5 * w
    x.flags.writeable = w.flags.writeable = False
    return x, w


@lru_cache(maxsize=32)
def composite_gauss_01(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """A rule of ``nodes`` points on [0, 1]: Gauss-Legendre up to 128, beyond that
    nodes // 64 equal panels of 64 points (numpy's single rule of 2048 points costs
    1.4 s to make, this one nothing).  Read-only arrays, shapes (nodes,)."""
    if nodes <= 128:
        return gauss_legendre_01(nodes)
    panels = nodes // 64
    x, w = gauss_legendre_01(64)
    xs = ((np.arange(panels)[:, None] + x) / panels).ravel()
    ws = np.tile(w / panels, panels)
    xs.flags.writeable = ws.flags.writeable = False
    return xs, ws


@dataclass(frozen=True)
class Physics:
    """Per-maneuver numbers, each a float or an array broadcastable to the batch shape."""

    duration: object
    start: object  # (..., 3) psi0, l0, theta0
    inertia: object
    mass: object
    d: object

    @classmethod
    def of(cls, maneuvers) -> Physics:
        """Stack maneuvers into arrays of shape (K, 1) for a (K, P, D) batch."""
        col = lambda values: np.asarray(values, dtype=float)[:, None]  # noqa: E731
        return cls(
            duration=col([m.duration for m in maneuvers]),
            start=np.array([m.start.as_array() for m in maneuvers])[:, None, :],
            inertia=col([m.robot.body_inertia for m in maneuvers]),
            mass=col([m.robot.leg_mass for m in maneuvers]),
            d=col([m.robot.upper_leg_length for m in maneuvers]),
        )

    @classmethod
    def single(cls, maneuver) -> Physics:
        return cls(
            duration=maneuver.duration,
            start=maneuver.start.as_array(),
            inertia=maneuver.robot.body_inertia,
            mass=maneuver.robot.leg_mass,
            d=maneuver.robot.upper_leg_length,
        )


class FastPath:
    """Evaluates decision vectors ``x`` of shape (..., 2 * dim) in one pass.

    ``decode`` (shape (size, dim)) maps one control's decision to its basis
    coefficients; the identity works on the coefficients themselves.
    """

    def __init__(
        self, basis: ZeroEndBasis, decode: np.ndarray | None = None, nodes: int = DEFAULT_NODES
    ) -> None:
        self.basis = basis
        m = np.eye(basis.size) if decode is None else np.asarray(decode, dtype=float)
        self.dim = m.shape[1]
        self.nodes = nodes
        tau, self.weights = gauss_legendre_01(nodes)
        values = basis.values(tau) @ m  # (nodes, dim): u at the nodes
        cumulative = basis.integrals(tau) @ m  # (nodes, dim): integral_0^tau u
        total = basis.integrals([1.0])[0] @ m  # (dim,)
        # One product per axis: [quadrature values | end integral | energy factor]
        self._z1 = np.hstack([values.T, total[:, None], m.T])
        self._z2 = np.hstack([cumulative.T, total[:, None], m.T])
        self._values = values
        self._values_decode = m
        self._cumulative = cumulative
        self._total = total

    def evaluate(self, x: np.ndarray, phys: Physics) -> tuple[np.ndarray, np.ndarray]:
        """Final state q(T) (shape (..., 3)) and energy (shape (...,)) for x (..., 2 * dim)."""
        n, dim = self.nodes, self.dim
        y1 = x[..., :dim] @ self._z1
        y2 = x[..., dim:] @ self._z2
        T = phys.duration
        start = phys.start
        s = start[..., 1:2] + phys.d + T * y2[..., :n]  # l + d at the nodes
        ku = coupling(s, phys.inertia, phys.mass) * y1[..., :n]
        final = np.empty(x.shape[:-1] + (3,))
        final[..., 0] = start[..., 0] + T * y1[..., n]
        final[..., 1] = start[..., 1] + T * y2[..., n]
        final[..., 2] = start[..., 2] - T * (ku @ self.weights)
        energy = T * ((y1[..., n + 1 :] ** 2).sum(-1) + (y2[..., n + 1 :] ** 2).sum(-1))
        return final, energy

    def theta_gradient(self, x: np.ndarray, phys: Physics) -> np.ndarray:
        """d theta(T) / dx for one decision x (shape (2 * dim,)), shape (2 * dim,)."""
        dim = self.dim
        T = phys.duration
        u1 = self._values @ x[:dim]
        l = phys.start[1] + T * (self._cumulative @ x[dim:])
        s = l + phys.d
        k = coupling(s, phys.inertia, phys.mass)
        dk = coupling_slope(s, phys.inertia, phys.mass)
        g1 = -T * (self.weights * k) @ self._values
        g2 = -T * T * (self.weights * dk * u1) @ self._cumulative
        return np.concatenate([g1, g2])

    def linear_rows(self) -> np.ndarray:
        """Rows r with psi(T) - psi0 = T r0 . x and l(T) - l0 = T r1 . x, shape (2, 2 * dim)."""
        z = np.zeros(self.dim)
        return np.array([np.concatenate([self._total, z]), np.concatenate([z, self._total])])

    def energy_matrix(self) -> np.ndarray:
        """H with energy = T x^T H x, shape (2 * dim, 2 * dim)."""
        m = self._z1[:, self.nodes + 1 :]
        h1 = m @ m.T
        z = np.zeros_like(h1)
        return np.block([[h1, z], [z, h1]])
