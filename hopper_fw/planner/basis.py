"""Zero-boundary control parametrisations in normalised time tau = t / T.

Every control is ``u(tau) = w(tau) * p(tau)`` with ``w = tau (1 - tau)``, or
``w = tau^2 (1 - tau)^2`` with smooth ends (du/dtau also zero at both ends),
so the ends are zero by construction, whatever ``p`` is.  ``p`` is expanded in
the polynomials orthonormal for the weight ``w^2`` on [0, 1] (Jacobi
polynomials, built here by Cholesky orthonormalisation of shifted Legendre
polynomials), so ``integral_0^1 u^2 dtau = |a|^2`` for coefficients ``a``:
the energy is closed form and the basis is perfectly conditioned for it.

The decision vector the swarm searches is either the paper's interior knot
values (``basis="knots"``: interpolation when ``degree == segments``,
least squares when ``degree < segments``) or the coefficients ``a`` directly
(``basis="legendre"``).  Both are linear maps ``a = M x``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from math import comb

import numpy as np
from numpy.polynomial import legendre as npleg

from hopper_fw.errors import InputError


def shifted_legendre_to_monomial(degree: int) -> np.ndarray:
    """Integer matrix S, shape (degree+1, degree+1): P_n(2 tau - 1) = sum_k S[n, k] tau^k."""
    s = np.zeros((degree + 1, degree + 1))
    for n in range(degree + 1):
        for k in range(n + 1):
            s[n, k] = (-1) ** (n + k) * comb(n, k) * comb(n + k, k)
    return s


def _tau_to_x(tau) -> np.ndarray:
    return 2.0 * np.asarray(tau, dtype=float) - 1.0


@dataclass(frozen=True)
class ZeroEndBasis:
    """Basis functions u_i(tau) = w(tau) psi_i(tau), i < size, of total degree ``degree``."""

    degree: int
    smooth_ends: bool = False

    def __post_init__(self) -> None:
        # the family must not be empty; a profile's bounds on the degree are
        # config.Parametrization's (which builds this basis)
        if isinstance(self.degree, bool) or not isinstance(self.degree, int) or self.size < 1:
            ends = "smooth_ends needs" if self.smooth_ends else "zero ends need"
            low = 2 * self.zero_order
            raise InputError(f"{ends} degree >= {low}, got {self.degree!r}", "degree")

    @property
    def zero_order(self) -> int:
        """Multiplicity of the zero at each end: 1, or 2 with smooth ends."""
        return 2 if self.smooth_ends else 1

    @property
    def size(self) -> int:
        """Number of coefficients per control: degree + 1 - 2 zero_order."""
        return self.degree + 1 - 2 * self.zero_order

    @cached_property
    def legendre(self) -> np.ndarray:
        """Legendre coefficients in x = 2 tau - 1 of each u_i, shape (size, degree + 1)."""
        # tau (1 - tau) = (1 - x^2) / 4 = (P0 - P2) / 6
        w = np.array([1.0, 0.0, -1.0]) / 6.0
        if self.smooth_ends:
            w = npleg.legmul(w, w)
        n = self.size
        wp = np.zeros((n, self.degree + 1))
        for j in range(n):
            c = npleg.legmul(w, np.eye(n)[j])
            wp[j, : len(c)] = c
        # Gram of w P_j on [0, 1], exact with Gauss-Legendre (degree 2 * degree).
        x, wx = npleg.leggauss(self.degree + 2)
        vals = npleg.legvander(x, self.degree) @ wp.T  # (nodes, n)
        gram = 0.5 * (vals.T * wx) @ vals
        chol = np.linalg.cholesky(gram)
        return np.linalg.solve(chol, wp)

    def values(self, tau) -> np.ndarray:
        """u_i(tau), shape (len(tau), size)."""
        return npleg.legvander(_tau_to_x(tau), self.degree) @ self.legendre.T

    def derivatives(self, tau) -> np.ndarray:
        """du_i/dtau, shape (len(tau), size)."""
        d = npleg.legder(self.legendre.T, axis=0, scl=2.0)
        return npleg.legvander(_tau_to_x(tau), self.degree - 1) @ d

    def integrals(self, tau) -> np.ndarray:
        """integral_0^tau u_i, shape (len(tau), size)."""
        c = npleg.legint(self.legendre.T, lbnd=-1.0, scl=0.5, axis=0)
        return npleg.legvander(_tau_to_x(tau), self.degree + 1) @ c

    @cached_property
    def monomial(self) -> np.ndarray:
        """Ascending monomial coefficients in tau of each u_i, shape (size, degree + 1).

        Kept in extended precision (``np.longdouble``): monomial coefficients of
        high degree cancel heavily, and the conversion should not add to that.
        """
        s = shifted_legendre_to_monomial(self.degree).astype(np.longdouble)
        return self.legendre.astype(np.longdouble) @ s
