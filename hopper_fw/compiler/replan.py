"""Exact re-planning at liftoff: the minimum-energy zero-end maneuver for a measured
state, by Newton-KKT steps in float32, and the bit-faithful mirror of the generated C.

**The problem, free of T.**  With v = T u (displacement per unit of tau = t / T), psi(T)
and l(T) are linear in v and theta(T) = theta0 - phi(v), phi = int_0^1 k(l(tau)) v1 dtau,
l(tau) = l0 + int_0^tau v2: the flight time does not enter; it only scales u = v / T and
the energy int u^2 dt = |a|^2 / T.  theta0 and psi0 only shift the goal.

**The unknowns.**  v = w(tau) p(tau) in the zero-end basis orthonormal for the energy
(:class:`~hopper_fw.planner.basis.ZeroEndBasis`), rotated so that only its first function
has a non-zero integral: a'_0 = (goal - start) / |r| fixes psi(T) and l(T) exactly, and the
``2 (n - 1)`` others x (n = the basis size, 8 at degree 9) meet one constraint,
e(x) = phi(x) - (theta0 - theta_goal) = 0.  Newton's method on the KKT conditions
x + lam grad e = 0, e = 0 solves [I + lam H, g; g^T, 0] [dx; dlam] = -[x + lam g; e]
(H, g: the Hessian and gradient of phi by :data:`COARSE`-point Gauss-Legendre
quadrature, e by :data:`NODES` points), the first multiplier the start's least-squares
one.  The
block [I, lam H12; lam H12^T, I + lam H22] (phi is linear in v1) is solved through its
(n - 1) x (n - 1) Schur complement S = I + lam H22 - lam^2 H12^T H12, factored
S = L D L^T without pivoting: a pivot below :data:`MIN_PIVOT` is status SINGULAR.

**The start.**  The re-plan's own optima at the goals of a grid over the library's
(:func:`solve_start_table`, on the host in float64), blended at the displacement
(:func:`table_starts`): the library's maneuvers, optimal under its limits, start the
equality-constrained re-plan too far from its optimum where those limits bind.

**Bit-faithful.**  Every operation is one IEEE single-precision operation in a fixed
order: the sums run over their index from 0 up, a product is rounded before it is
added (the generated C turns floating-point contraction off), division is IEEE's.
:func:`newton` is written once over numpy arrays of S states in float32 (the mirror of
the C, state by state) or float64 (the same algorithm, the host's reference);
:func:`replan_states` is the whole mirror.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace
from math import comb

import numpy as np

from hopper_fw.errors import InputError

NODES = 16
"""Gauss-Legendre nodes on [0, 1] of phi, theta's residual: it decides the goal."""
COARSE = 10
"""Gauss-Legendre nodes of phi's gradient and Hessian and of the hold's share.  They only
set how fast Newton converges and how near the optimum it lands (the energy, second
order in their error); the goal is met with the residual's :data:`NODES`."""
MAX_TICKS = 10_000_000
"""The re-plan plays 2 to this many ticks (N)."""
MAX_ITERATIONS = 8
"""Newton-KKT steps at most (the stated worst case)."""
MIN_PIVOT = 1e-3
"""A pivot of the Schur complement's L D L^T below this (in magnitude) is SINGULAR (S is
the identity plus lam times the Hessian: near 1 where the method converges)."""
STEP_TOL = 2.0**-17
"""Converged: the last step's largest |dx| at most this times (1 + largest |x|)..."""
THETA_TOL = 2.0**-22
"""... and |e| at the final coefficients at most this (rad) plus :data:`THETA_REL` times
the sum of |W k v1| (the float32 noise of phi)."""
THETA_REL = 2.0**-21
CUMULATIVE_FRAC = 24
"""Q format of the cumulative form E (LSB ticks)."""
ELEVATION = 3
"""The limit test's Bernstein form is of degree ELEVATION times the control's."""
LIMIT_SLACK = 1e-4
"""The limit test holds each bound this much (relative) inside: covers float32's rounding
of the Bernstein coefficients (<= 1e-6 relative)."""

CONVERGED = 0
"""Status bits: 0 is converged with every limit met (32 is no longer used: every re-plan
has its start table's start)."""
NOT_CONVERGED = 1
SINGULAR = 2
RATE_PSI = 4
RATE_L = 8
L_RANGE = 16
RANGE = 64
"""A coefficient or setpoint would not fit its integer type."""
STATUS_NAMES = {
    NOT_CONVERGED: "not converged",
    SINGULAR: "singular Newton system",
    RATE_PSI: "psi_rate exceeded",
    RATE_L: "l_rate exceeded",
    L_RANGE: "l_range left",
    RANGE: "integer range exceeded",
}


def record_constants() -> dict:
    """The solver's constants a build's manifest records (``replan``): a build generated
    with others cannot be mirrored by this version."""
    return {
        "max_iterations": MAX_ITERATIONS,
        "nodes": NODES,
        "coarse_nodes": COARSE,
        "frac_bits": CUMULATIVE_FRAC,
        "start_steps": START_STEPS,
    }


def status_text(status: int) -> str:
    """The status bits in words ('converged' for 0)."""
    if status == 0:
        return "converged"
    return ", ".join(t for bit, t in STATUS_NAMES.items() if status & bit)


@dataclass(frozen=True)
class ReplanTables:
    """The precomputed tables (float64 here; :meth:`as_dtype` gives the float32 ones the
    C holds in flash).  n = basis size, Q = :data:`NODES`, K = n coefficients of p, E + 1
    Bernstein coefficients.

    ``values`` (Q, n) b'_j(tau_q), ``integrals`` (Q, n) int_0^tau_q b'_j, ``weights`` (Q,)
    the quadrature weights on [0, 1]; ``r0`` int_0^1 b'_0; ``from_s`` (K, n): the a' of
    v = w p for p's ascending coefficient k in s = 2 tau - 1 (reads the library's stored
    coefficients); ``bern_v`` (E + 1, n) the Bernstein coefficients of v, ``bern_i`` (E + 2, n)
    of int_0^tau v2; robot constants ``inertia``, ``mass``, ``upper`` (SI)."""

    values: np.ndarray
    integrals: np.ndarray
    weights: np.ndarray
    cvalues: np.ndarray
    cintegrals: np.ndarray
    cslopes: np.ndarray
    cweights: np.ndarray
    end_slopes: np.ndarray
    r0: float
    from_s: np.ndarray
    cum_i: np.ndarray
    cum_v: np.ndarray
    cum_d: np.ndarray
    bern_i: np.ndarray
    bern_v: np.ndarray
    norms: np.ndarray
    rotation: np.ndarray
    inertia: float
    mass: float
    upper: float

    @property
    def size(self) -> int:
        return self.values.shape[1]

    def as_dtype(self, dtype) -> ReplanTables:
        """The tables rounded to ``dtype`` (np.float32: the generated C's)."""
        d = np.dtype(dtype).type
        return ReplanTables(
            **{
                f: (np.asarray(v, dtype=d) if isinstance(v, np.ndarray) else d(v))
                for f, v in vars(self).items()
            }
        )


def _rotation(r: np.ndarray) -> np.ndarray:
    """An orthogonal (n, n) R with R r = |r| e_0 (a Householder reflection)."""
    n = len(r)
    v = r.astype(float).copy()
    v[0] += np.copysign(np.linalg.norm(r), r[0])
    h = np.eye(n) - 2.0 * np.outer(v, v) / (v @ v)
    return -np.copysign(1.0, r[0]) * h


def _bernstein(mono_tau: np.ndarray, degree: int) -> np.ndarray:
    """Bernstein coefficients of degree ``degree`` of polynomials given by ascending
    monomial coefficients in tau, (n, D) -> (degree + 1, n)."""
    n, d = mono_tau.shape
    out = np.zeros((degree + 1, n))
    for k in range(degree + 1):
        for i in range(min(k, d - 1) + 1):
            out[k] += mono_tau[:, i] * comb(k, i) / comb(degree, i)
    return out


def replan_tables(robot, degree: int, smooth: bool, coarse: int = COARSE) -> ReplanTables:
    """The tables of a build's basis (``degree``, ``smooth`` ends) and robot."""
    from hopper_fw.planner.basis import ZeroEndBasis  # the compiler loads no solver

    basis = ZeroEndBasis(degree, smooth)
    n = basis.size
    x, wq = np.polynomial.legendre.leggauss(NODES)
    tau = 0.5 * (x + 1.0)
    cx, cwq = np.polynomial.legendre.leggauss(coarse)
    ctau = 0.5 * (cx + 1.0)
    r = basis.integrals(np.array([1.0]))[0]
    rot = _rotation(r)
    values = basis.values(tau) @ rot.T
    integrals = basis.integrals(tau) @ rot.T
    # p of each rotated function, ascending in s: v_j = w(tau) p_j(s)
    mono = (rot @ basis.monomial.astype(float)).astype(float)  # (n, degree + 1) in tau
    wpoly = np.array([0.0, 1.0, -1.0])
    if smooth:
        wpoly = np.polynomial.polynomial.polymul(wpoly, wpoly)
    p_tau = np.zeros((n, n))  # polydiv trims a zero top coefficient: padded back
    for i, m in enumerate(mono):
        q = np.polynomial.polynomial.polydiv(m, wpoly)[0][:n]
        p_tau[i, : len(q)] = q
    to_s = _in_s(p_tau)
    P = np.polynomial.polynomial
    mono_i = np.zeros((n, degree + 2))  # int_0^tau v, ascending in tau
    mono_i[:, 1:] = mono / np.arange(1, degree + 2)
    mono_v = np.zeros((n, degree + 2))
    mono_v[:, : degree + 1] = mono
    mono_d = np.zeros((n, degree + 2))
    mono_dd = np.zeros((n, degree + 2))
    for i, m in enumerate(mono):  # polyder keeps the length (degree, degree - 1)
        mono_d[i, :degree] = P.polyder(m)
        mono_dd[i, : degree - 1] = P.polyder(m, 2)
    e = ELEVATION * (degree + 1)
    return ReplanTables(
        values=values,
        integrals=integrals,
        weights=0.5 * wq,
        cvalues=basis.values(ctau) @ rot.T,
        cintegrals=basis.integrals(ctau) @ rot.T,
        cslopes=basis.derivatives(ctau) @ rot.T,
        cweights=0.5 * cwq,
        end_slopes=basis.derivatives(np.array([0.0, 1.0])) @ rot.T,
        r0=float(rot[0] @ r),
        from_s=np.linalg.inv(to_s),
        cum_i=_in_s(mono_i),
        cum_v=_in_s(mono_v),
        cum_d=_in_s(mono_d),
        bern_i=_bernstein(mono_i, e),
        bern_v=_bernstein(mono_v, e),
        norms=np.array([_peak(mono_v), _peak(mono_d), _peak(mono_dd)]) * (1.0 + 1e-6),
        rotation=rot,
        inertia=robot.body_inertia,
        mass=robot.leg_mass,
        upper=robot.upper_leg_length,
    )


def _peak(mono_tau: np.ndarray) -> np.ndarray:
    """max over [0, 1] of |each polynomial| (ascending in tau), (n, D) -> (n,): at the
    roots of its derivative and the ends."""
    P = np.polynomial.polynomial
    out = []
    for m in mono_tau:
        r = P.polyroots(P.polyder(m)) if np.any(m[1:]) else np.array([])
        r = r[np.abs(r.imag) < 1e-9].real
        tau = np.concatenate([[0.0, 1.0], r[(r > 0) & (r < 1)]])
        out.append(np.max(np.abs(P.polyval(tau, m))))
    return np.array(out)


def _in_s(mono_tau: np.ndarray) -> np.ndarray:
    """Ascending coefficients in s = 2 tau - 1 of polynomials given in tau, (n, D) -> (n, D)."""
    n, d = mono_tau.shape
    out = np.zeros((n, d))
    for k in range(d):  # tau^k = ((s + 1) / 2)^k
        for j in range(k + 1):
            out[:, j] += mono_tau[:, k] * comb(k, j) / 2.0**k
    return out


@dataclass(frozen=True)
class Solution:
    """What :func:`newton` returns for S states: ``x`` (S, 2, n) the rotated coefficients
    a' of v1 and v2 (SI displacement per unit tau), ``lam`` (S,), ``status`` (S,) int
    (:data:`CONVERGED`, :data:`NOT_CONVERGED` or :data:`SINGULAR`), ``iterations`` (S,)
    the Newton steps taken, ``residual`` (S,) e at the final x (rad)."""

    x: np.ndarray
    lam: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray


def _coupling(t: ReplanTables, l):
    """k, k', k'' of eq. 2 at extensions ``l`` (any shape)."""
    f = t.weights.dtype.type
    s = l + t.upper
    ms2 = (t.mass * s) * s
    den = t.inertia + ms2
    inv = f(1) / den
    k = ms2 * inv
    two_im = (f(2) * t.inertia) * t.mass
    inv2 = inv * inv
    kp = (two_im * s) * inv2
    kpp = ((two_im * (t.inertia - f(3) * ms2)) * inv2) * inv
    return k, kp, kpp


def _nodes(t: ReplanTables, x, l0):
    """v1, v2, dv2/dtau, k, k', k'' at the coarse nodes, (S, QC) each."""
    f = t.weights.dtype.type
    v1 = np.zeros((x.shape[0], len(t.cweights)), dtype=f)
    v2 = np.zeros_like(v1)
    d2 = np.zeros_like(v1)
    big = np.zeros_like(v1)
    for j in range(t.size):
        v1 = v1 + x[:, 0, j : j + 1] * t.cvalues[None, :, j]
        v2 = v2 + x[:, 1, j : j + 1] * t.cvalues[None, :, j]
        d2 = d2 + x[:, 1, j : j + 1] * t.cslopes[None, :, j]
        big = big + x[:, 1, j : j + 1] * t.cintegrals[None, :, j]
    k, kp, kpp = _coupling(t, l0[:, None] + big)
    return v1, v2, d2, k, kp, kpp


def _phi_terms(t: ReplanTables, x, l0):
    """W k v1 at the fine nodes, (S, Q): phi is their sum."""
    f = t.weights.dtype.type
    v1 = np.zeros((x.shape[0], NODES), dtype=f)
    big = np.zeros_like(v1)
    for j in range(t.size):
        v1 = v1 + x[:, 0, j : j + 1] * t.values[None, :, j]
        big = big + x[:, 1, j : j + 1] * t.integrals[None, :, j]
    k = _coupling(t, l0[:, None] + big)[0]
    return (t.weights[None, :] * k) * v1


def _zoh(t: ReplanTables, x, l0, l1, inv12n2, v1, v2, d2, kp, kpp):
    """What the zero-order hold of the setpoints at the ticks adds to phi, to second
    order in dt (S,): (1 / (12 N^2)) [int v1 k' (v2' - v2'(0)) + v1'(1) k(1) - v1'(0) k(0)
    + int v1 k'' v2^2 / 2] (Euler-Maclaurin on the held sums; the first order cancels)."""
    f = t.weights.dtype.type
    W = t.cweights[None, :]
    ends = np.zeros((x.shape[0], 3), dtype=f)  # v1'(0), v1'(1), v2'(0)
    for j in range(t.size):
        ends[:, 0] = ends[:, 0] + x[:, 0, j] * t.end_slopes[0, j]
        ends[:, 1] = ends[:, 1] + x[:, 0, j] * t.end_slopes[1, j]
        ends[:, 2] = ends[:, 2] + x[:, 1, j] * t.end_slopes[0, j]
    k0 = _coupling(t, l0)[0]
    k1 = _coupling(t, l1)[0]
    terms = (W * v1) * (kp * (d2 - ends[:, 2:3]) + (f(0.5) * kpp) * (v2 * v2))
    inner = _sum_q(terms[:, :, None])[:, 0] + (ends[:, 1] * k1 - ends[:, 0] * k0)
    return inner * inv12n2


def _sum_q(terms):
    """sum over the nodes (axis 1) from node 0 up, one rounding per addition."""
    acc = np.zeros(terms.shape[:1] + terms.shape[2:], dtype=terms.dtype)
    for q in range(terms.shape[1]):
        acc = acc + terms[:, q]
    return acc


TRUST = 0.3
"""A step longer than this times (1 + largest |x|) is shortened to it (with its dlam)."""


def _first(t: ReplanTables, x, delta, inv12n2):
    """a'_0 of both axes (S, 2) so that the held sums (1 / N) sum_{k < N} v(k / N) are
    ``delta`` (S, 2): int b'_0 + (b'_0'(1) - b'_0'(0)) / (12 N^2) times a'_0 plus the
    others' share (Euler-Maclaurin; the ends of v are zero)."""
    jump = t.end_slopes[1] - t.end_slopes[0]
    out = np.zeros(delta.shape, dtype=x.dtype)
    den = t.r0 + jump[0] * inv12n2
    for a in range(2):
        acc = np.zeros(x.shape[0], dtype=x.dtype)
        for j in range(1, t.size):
            acc = acc + x[:, a, j] * jump[j]
        out[:, a] = (delta[:, a] - acc * inv12n2) / den
    return out


def newton(
    t: ReplanTables, l0, dtheta, delta, x0, ticks, iterations: int = MAX_ITERATIONS
) -> Solution:
    """Newton-KKT steps from ``x0`` (S, 2, n) for liftoff extensions ``l0`` (S,),
    theta0 - theta_goal ``dtheta`` (S,) and displacements ``delta`` (S, 2) (psi, l) held
    over ``ticks`` (S,) N: a'_0 meets ``delta`` (:func:`_first`, set before each step)
    and e = phi + zoh - dtheta (:func:`_zoh`).  The hold's shares (~1e-5 of phi and of
    the displacement) enter the residuals, not the slopes: Newton still converges.  ``t``
    in the working precision."""
    f = t.weights.dtype.type
    m = t.size - 1
    S = x0.shape[0]
    x = np.array(x0, dtype=f)
    l0 = np.asarray(l0, dtype=f)
    dtheta = np.asarray(dtheta, dtype=f)
    lam = np.zeros(S, dtype=f)
    nf = np.asarray(ticks).astype(f)
    inv12n2 = (f(1) / (f(12) * nf)) / nf
    delta = np.asarray(delta, dtype=f)
    l1 = l0 + delta[:, 1]

    def phi_e(v1, v2, d2, k, kp, kpp):
        terms = _phi_terms(t, x, l0)
        e = _sum_q(terms[:, :, None])[:, 0]
        e = e + _zoh(t, x, l0, l1, inv12n2, v1, v2, d2, kp, kpp)
        return e - dtheta, terms

    active = np.ones(S, dtype=bool)
    status = np.full(S, NOT_CONVERGED, dtype=np.int64)
    steps = np.zeros(S, dtype=np.int64)
    W = t.cweights[None, :]
    for it in range(iterations):
        x[active, :, 0] = _first(t, x, delta, inv12n2)[active]
        v1, v2, d2, k, kp, kpp = _nodes(t, x, l0)
        wk = W * k
        e, _terms = phi_e(v1, v2, d2, k, kp, kpp)
        wkp = W * kp
        wkpv = wkp * v1
        wkppv = (W * kpp) * v1
        vals, ints = t.cvalues[None, :, 1:], t.cintegrals[None, :, 1:]
        g1 = _sum_q(wk[:, :, None] * vals)
        g2 = _sum_q(wkpv[:, :, None] * ints)
        tb = wkp[:, :, None] * ints  # (S, Q, m)
        h12 = _sum_q(vals[:, :, :, None] * tb[:, :, None, :])  # (S, m, m): [i, j]
        tc = wkppv[:, :, None] * ints
        h22 = _sum_q(ints[:, :, :, None] * tc[:, :, None, :])
        g = np.concatenate([g1, g2], axis=1)
        xr = x[:, :, 1:].reshape(S, 2 * m)
        if it == 0:  # the least-squares multiplier of the start
            lam = -_dot(g, xr) / _dot(g, g)
        lam_ = lam[:, None, None]
        a = lam_ * h12
        ata = np.zeros((S, m, m), dtype=f)
        for i in range(m):
            ata = ata + a[:, i, :, None] * a[:, i, None, :]
        eye = np.eye(m, dtype=f)[None]
        sc = (eye + lam_ * h22) - ata
        ld, dinv, ok = _ldl(sc)
        rhs_z = xr + lam[:, None] * g
        y = _solve(a, ld, dinv, g)
        z = _solve(a, ld, dinv, rhs_z)
        gy = _dot(g, y)
        gz = _dot(g, z)
        dlam = (e - gz) / gy
        dx = -z - dlam[:, None] * y
        ok &= np.isfinite(dlam) & (gy != 0)
        big = np.abs(xr).max(axis=1) + f(1)
        ratio = np.abs(dx).max(axis=1) / (f(TRUST) * big)
        fac = np.where(ratio > f(1), f(1) / ratio, f(1))
        dx = dx * fac[:, None]
        dlam = dlam * fac
        newly_bad = active & ~ok
        status[newly_bad] = SINGULAR
        active &= ok
        upd = active
        xnew = xr + dx
        x[upd, :, 1:] = xnew[upd].reshape(-1, 2, m)
        lam[upd] = (lam + dlam)[upd]
        steps[upd] += 1
        small = np.abs(dx).max(axis=1) <= f(STEP_TOL) * big
        done = upd & small
        status[done] = CONVERGED
        active &= ~done
        if not active.any():
            break
    # the final residual, at the final x
    e, terms = phi_e(*_nodes(t, x, l0))
    scale = _sum_q(np.abs(terms)[:, :, None])[:, 0]
    bad = (status == CONVERGED) & ~(np.abs(e) <= f(THETA_TOL) + f(THETA_REL) * scale)
    status[bad] = NOT_CONVERGED
    return Solution(x, lam, status, steps, e)


def _dot(a, b):
    acc = np.zeros(a.shape[0], dtype=a.dtype)
    for i in range(a.shape[1]):
        acc = acc + a[:, i] * b[:, i]
    return acc


def _ldl(sc):
    """L D L^T of symmetric (S, m, m) without pivoting: (L with unit diagonal, 1 / D, ok)."""
    f = sc.dtype.type
    S, m, _ = sc.shape
    ld = np.zeros_like(sc)
    dinv = np.zeros((S, m), dtype=sc.dtype)
    dd = np.zeros((S, m), dtype=sc.dtype)
    ok = np.ones(S, dtype=bool)
    for j in range(m):
        d = sc[:, j, j]
        for k in range(j):
            d = d - (ld[:, j, k] * ld[:, j, k]) * dd[:, k]
        ok &= np.abs(d) >= f(MIN_PIVOT)
        dd[:, j] = d
        inv = f(1) / np.where(ok, d, f(1))
        dinv[:, j] = inv
        for i in range(j + 1, m):
            v = sc[:, i, j]
            for k in range(j):
                v = v - (ld[:, i, k] * ld[:, j, k]) * dd[:, k]
            ld[:, i, j] = v * inv
    return ld, dinv, ok


def _solve(a, ld, dinv, r):
    """[p; q] with [I, A; A^T, I + lam H22] [p; q] = r, (S, 2m): q from the Schur
    complement's L D L^T, p = r1 - A q."""
    S, m = dinv.shape
    r1, r2 = r[:, :m], r[:, m:]
    rr = np.array(r2)
    for j in range(m):  # r2 - A^T r1
        acc = rr[:, j]
        for i in range(m):
            acc = acc - a[:, i, j] * r1[:, i]
        rr[:, j] = acc
    y = np.zeros_like(rr)
    for i in range(m):  # L y = rr
        v = rr[:, i]
        for k in range(i):
            v = v - ld[:, i, k] * y[:, k]
        y[:, i] = v
    q = np.zeros_like(rr)
    for i in range(m - 1, -1, -1):  # L^T q = D^-1 y
        v = y[:, i] * dinv[:, i]
        for k in range(i + 1, m):
            v = v - ld[:, k, i] * q[:, k]
        q[:, i] = v
    p = np.zeros_like(r1)
    for i in range(m):
        acc = r1[:, i]
        for j in range(m):
            acc = acc - a[:, i, j] * q[:, j]
        p[:, i] = acc
    return np.concatenate([p, q], axis=1)


@dataclass(frozen=True)
class AxisScale:
    """What converts an axis' v (SI per unit tau) into its cumulative form: ``lsb`` (SI
    velocity per count), ``frac_bits`` of the cumulative form E (Q format, LSB ticks), and
    in the working precision ``k_e`` = 2^frac_bits / lsb, ``k_half`` = 2^(frac_bits - 1)
    rate / lsb (half the target of E(1))."""

    lsb: float
    frac_bits: int
    rate_hz: int


ERR = 2.0**-18
"""A float32 sum of at most 16 rounded products is within this much (relative to the sum
of their magnitudes) of the exact one: the error bounds use it (64 unit roundoffs)."""


def cumulative_form(t: ReplanTables, x, delta, ticks, axes: tuple[AxisScale, AxisScale]):
    """The cumulative form of S plans: per axis E(s) (LSB ticks, Q frac_bits, ascending in
    s, (S, 2, D) int64) = sum of the setpoints before tick k at s = 2 k / N - 1, from the
    coefficients ``x`` (S, 2, n) for ``ticks`` (S,) N; E(-1) = 0 and E(1) = the
    displacement ``delta`` (S, 2) in LSB ticks exactly (the two lowest coefficients set in
    integers).  Returns (coefficients, ok (S,) bool: every value fits, and per axis
    bounds (S, 2) float32, in units of 2^-frac_bits, on how far the integer E is from the
    exact E of x: ``value`` (max |E - exact| on [-1, 1]) and ``slope`` (max |d/ds|))."""
    f = t.weights.dtype.type
    S = x.shape[0]
    d = t.cum_i.shape[1]
    nf = np.asarray(ticks).astype(f)
    inv12n = f(1) / (f(12) * nf)
    out = np.zeros((S, 2, d), dtype=np.int64)
    ok = np.ones(S, dtype=bool)
    value = np.zeros((S, 2), dtype=f)
    slope = np.zeros((S, 2), dtype=f)
    for a, ax in enumerate(axes):
        inv_t = f(ax.rate_hz) / nf
        scale = f(2.0**ax.frac_bits / ax.lsb) * inv_t
        err = np.zeros((S, d), dtype=f)
        for k in range(d):
            cols = np.stack([t.cum_i[:, k], t.cum_v[:, k], t.cum_d[:, k]])
            acc_i, acc_v, acc_d = _seq_dots(x[:, a], cols)
            mag_i, mag_v, mag_d = _seq_dots(np.abs(x[:, a]), np.abs(cols))
            val = ((nf * acc_i) - f(0.5) * acc_v) + acc_d * inv12n
            y = val * scale
            mag = (((nf * mag_i) + f(0.5) * mag_v) + mag_d * inv12n) * scale
            err[:, k] = mag * f(ERR) + f(1)
            fits = np.abs(y) < f(2.0**58)
            ok &= fits
            out[:, a, k] = np.where(fits, y, f(0)).astype(np.int64)
        k_half = f(2.0 ** (ax.frac_bits - 1) * ax.rate_hz / ax.lsb)
        half_y = np.asarray(delta[:, a], dtype=f) * k_half
        fits = np.abs(half_y) < f(2.0**57)
        ok &= fits
        half = np.where(fits, half_y, f(0)).astype(np.int64)
        c = out[:, a]
        raw1, raw0 = c[:, 1].copy(), c[:, 0].copy()
        c[:, 1] = half - c[:, 3::2].sum(axis=1)
        c[:, 0] = half - c[:, 2::2].sum(axis=1)
        ok &= np.abs(c).sum(axis=1) < 2**60  # Horner's accumulator stays exact
        err[:, 1] = err[:, 1] + np.abs((c[:, 1] - raw1).astype(f)) * f(1 + 2.0**-20)
        err[:, 0] = err[:, 0] + np.abs((c[:, 0] - raw0).astype(f)) * f(1 + 2.0**-20)
        ev = np.zeros(S, dtype=f)
        es = np.zeros(S, dtype=f)
        for k in range(d):
            ev = ev + err[:, k]
            es = es + f(k) * err[:, k]
        value[:, a] = ev * f(1 + 2.0**-16)
        slope[:, a] = es * f(1 + 2.0**-16)
    return out, ok, value, slope


def limit_status(view, t: ReplanTables, x, ticks, l0, value, slope, r1) -> np.ndarray:
    """The sufficient limit test of S plans (status bits RATE_PSI, RATE_L, L_RANGE and
    RANGE): the played setpoints, R(k + 1) - R(k), are within 1 LSB of E's steps, and E is
    the exact E of x (bounded by Bernstein coefficients of v and of int v, and by the
    peaks of v, v' and v'' for the hold's terms) within ``value`` and ``slope``
    (:func:`cumulative_form`); ``r1`` (S, 2) R(1) (the played l is l0 + lsb dt (R(k) -
    R(1)))."""
    f = t.weights.dtype.type
    S = x.shape[0]
    nf = np.asarray(ticks).astype(f)
    inv2n = f(1) / (f(2) * nf)
    inv12n2 = (f(1) / (f(12) * nf)) / nf
    status = np.zeros(S, dtype=np.int64)
    bmax_v = np.abs(t.bern_v).max(axis=0)
    bmax_i = np.abs(t.bern_i).max(axis=0)
    lim = view.limits
    rates = (lim.psi_rate, lim.l_rate)
    for a in range(2):
        inv_t = f(view.rate_hz) / nf
        peak = np.abs(_seq_dots(x[:, a], t.bern_v)).max(axis=0)
        rows = np.stack([t.norms[0], t.norms[1], t.norms[2], bmax_v.astype(f)])
        n0, n1, n2, slack = _seq_dots(np.abs(x[:, a]), rows)
        si = (((peak + slack * f(ERR)) + n1 * inv2n) + n2 * inv12n2) * inv_t
        frac = f(2.0**-CUMULATIVE_FRAC)
        played = (si * f(1 / view.lsb[a]) + (slope[:, a] * (f(2) / nf)) * frac) + f(1)
        _, hi = INT_RANGE[view.types[a]]
        status |= np.where(played > f(hi), RANGE, 0)
        if rates[a] is not None:
            cap = f(np.floor(rates[a] / view.lsb[a] * (1 + 1e-12)))
            status |= np.where(played > cap, RATE_PSI if a == 0 else RATE_L, 0)
        if a == 1 and lim.l_range is not None:
            sums = _seq_dots(x[:, a], t.bern_i)
            lo_b, hi_b = sums.min(axis=0), sums.max(axis=0)
            islack = _seq_dots(np.abs(x[:, a]), bmax_i[None, :].astype(f))[0]
            corr = (islack * f(ERR) + n0 * inv2n) + n1 * inv12n2
            q = f(view.lsb[1] / view.rate_hz)
            held = ((value[:, 1] * frac + f(0.5)) + np.abs(r1[:, 1].astype(f))) * q
            low = ((l0 + lo_b) - corr) - held
            high = ((l0 + hi_b) + corr) + held
            lo, hi_r = lim.l_range
            margin = f(2.0**-20 * max(1.0, abs(lo), abs(hi_r)))
            bad = (low < f(lo) + margin) | (high > f(hi_r) - margin)
            status |= np.where(bad, L_RANGE, 0)
    return status


def _seq_dots(x, rows) -> np.ndarray:
    """sum_j x[:, j] rows[r, j] from j = 0 up, one rounding per product and per addition,
    for every row: x (S, n), rows (R, n) -> (R, S)."""
    acc = np.zeros((rows.shape[0], x.shape[0]), dtype=x.dtype)
    for j in range(x.shape[1]):
        acc = acc + x[None, :, j] * rows[:, j, None]
    return acc


INT_RANGE = {"int16": (-32768, 32767), "int32": (-(2**31), 2**31 - 1)}


def r_at(e, ticks: int, tick: int) -> np.ndarray:
    """R(tick) = E(s_tick) rounded to the nearest, of forms ``e`` (M, D) int64, (M,)."""
    from hopper_fw.compiler.form import horner_head, horner_rest, rshift_round
    from hopper_fw.compiler.quantize import s_mul

    s = rshift_round(np.array([(2 * tick - ticks) * s_mul(ticks)], dtype=np.int64), 31)
    c = np.asarray(e, dtype=np.int64)
    return rshift_round(horner_rest(horner_head(c, s), c[:, :1], s), CUMULATIVE_FRAC)[:, 0]


def play_cumulative(coefficients, frac_bits: int, ticks: int) -> np.ndarray:
    """The setpoints (LSB) of cumulative forms ``coefficients`` (M, D) int64 sharing N
    (``ticks``), (M, N + 1) int64: at tick k (0 < k < N) R(k + 1) - R(k), R(k) = E(s_k)
    rounded to the nearest; 0 at tick 0 and N.  The bit-exact mirror of the generated
    ``plan_vel_at``."""
    from hopper_fw.compiler.form import horner_head, horner_rest, rshift_round, s_and_w
    from hopper_fw.compiler.quantize import s_mul, w_mul

    c = np.asarray(coefficients, dtype=np.int64)
    s, _ = s_and_w(ticks, s_mul(ticks), w_mul(ticks), False)
    r = rshift_round(horner_rest(horner_head(c, s), c[:, :1], s), frac_bits)
    out = np.zeros((len(c), ticks + 1), dtype=np.int64)
    out[:, 1:ticks] = r[:, 2:] - r[:, 1:-1]
    return out


@dataclass(frozen=True)
class ReplanView:
    """What the generated re-plan and its mirror are made of (:meth:`of`, from a compiled
    Build or a read BuildManifest alike): the robot, the basis (``degree``, ``smooth``),
    ``rate_hz``, per axis (psi, l) its LSB (SI per count), setpoint type and the stored
    coefficients' Q format ``frac`` (to read the library's maneuvers), the ``limits``; a
    library's grid (GridConstants), the (base) maneuver's start and goal (psi, l, theta),
    N per duration step; and the ``start_table`` (E, 2, n) float32, the re-plan's start
    (:func:`solve_start_table`; None until solved or read)."""

    name: str
    robot: object
    degree: int
    smooth: bool
    rate_hz: int
    lsb: tuple[float, float]
    types: tuple[str, str]
    frac: tuple[int, int]
    coefficients: int
    limits: object
    grid: tuple
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    ticks: tuple[int, ...]
    start_table: np.ndarray | None = None
    start_solved: int = 0
    """How many of the start table's entries the host's Newton solved (the others hold
    the nearest solved entry's, or where none was, the library's own maneuver)."""
    recorded: ReplanTables | None = None
    """The float32 tables the build's C holds, as its manifest records them (a read
    manifest's view): the mirror uses these, not its own recomputation, whose last bits
    may differ between machines (LAPACK)."""

    @property
    def is_library(self) -> bool:
        return bool(self.grid)

    @classmethod
    def of(cls, b, robot, limits, base, smooth: bool, types) -> ReplanView:
        """From a build layout ``b`` (Build or BuildManifest: name, rate, ticks, axes with
        lsb, frac_bits and coefficients, grid), its ``robot``, ``limits``,
        the (base) Maneuver ``base``, ``smooth`` ends and the axes' setpoint ``types``;
        raises ValueError for a library over starts."""
        for g in b.grid:
            if g.key != DURATION_KEY and not g.key.startswith("goal."):
                raise ValueError(f"re-planning needs a library over goals, not {g.key}")
        ax = (b.axes["psi"], b.axes["l"])
        k = ax[0].coefficients.shape[1]
        degree = k - 1 + 2 * (2 if smooth else 1)
        return cls(
            b.name, robot, degree, smooth, b.rate_hz, (ax[0].lsb, ax[1].lsb), tuple(types),
            (ax[0].frac_bits, ax[1].frac_bits), k, limits, tuple(b.grid),
            tuple(base.start.as_array().tolist()), tuple(base.goal.as_array().tolist()),
            tuple(b.ticks),
        )  # fmt: skip

    def tables(self, dtype=np.float32) -> ReplanTables:
        """The tables in ``dtype``: float32 the recorded ones where there are."""
        if self.recorded is not None and np.dtype(dtype) == np.float32:
            return self.recorded
        return replan_tables(self.robot, self.degree, self.smooth).as_dtype(dtype)

    def record(self) -> dict:
        """What a manifest records of the view: the float32 tables and the start table
        (float32 values, exact in JSON)."""
        t = self.tables(np.float32)
        out = {"tables": {k: np.asarray(v, dtype=float).tolist() for k, v in vars(t).items()}}
        out["start_table"] = np.asarray(self.start_table, dtype=float).tolist()
        out["start_solved"] = int(self.start_solved)
        return out


def build_view(b) -> ReplanView:
    """The view of a compiled :class:`~hopper_fw.compiler.view.Build`, its start table
    solved (:func:`solve_start_table`)."""
    plan = b.plan
    view = ReplanView.of(
        b, plan.robot, plan.limits, plan.base, plan.smooth_ends,
        tuple(b.axes[a].fmt.type for a in ("psi", "l")),
    )  # fmt: skip
    values, solved = solve_start_table(view, *coefficient_arrays(b))
    return replace(view, start_table=values, start_solved=solved)


def manifest_view(man) -> ReplanView:
    """The view of a read :class:`~hopper_fw.compiler.manifest.BuildManifest`, with the
    tables and the start table its re-plan record holds (InputError for a build without
    a re-plan record)."""
    view = ReplanView.of(
        man, man.robot, man.limits, man.base, man.smooth_ends,
        tuple(man.axes[a].type for a in ("psi", "l")),
    )  # fmt: skip
    record = man.replan
    if record is None:
        raise InputError(f"{man.directory}: the build has no re-plan (firmware.replan: true)")
    fresh = view.tables(np.float64)
    doc = record.get("tables")
    if not isinstance(doc, dict) or set(doc) != set(vars(fresh)):
        raise InputError(
            f"{man.directory}: its re-plan record lacks its tables (or holds others): rebuild"
            " it with this version"
        )
    values = {}
    for k, v in doc.items():
        shape = np.shape(getattr(fresh, k))
        values[k] = _recorded(v, shape, f"replan.tables.{k}")
    shape = (start_entries(view), 2, fresh.size)
    table = _recorded(record.get("start_table"), shape, "replan.start_table")
    solved = record.get("start_solved")
    if isinstance(solved, bool) or not isinstance(solved, int) or not 0 <= solved <= shape[0]:
        raise InputError(f"expected a whole number 0..{shape[0]}", "replan.start_solved")
    return replace(view, recorded=ReplanTables(**values), start_table=table, start_solved=solved)


def _recorded(value, shape: tuple, key: str):
    """A recorded float32 array (or scalar) of ``shape``; InputError naming ``key``."""
    out = None
    if _numbers_only(value):
        try:
            out = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            out = None
    if out is None or out.shape != shape or not np.all(np.isfinite(out)):
        raise InputError(f"expected finite numbers of shape {shape}", key)
    big = float(np.finfo(np.float32).max)
    if np.any(np.abs(out) > big) or np.any(out != out.astype(np.float32)):
        raise InputError("expected float32 values (the C's)", key)
    return out.astype(np.float32) if shape else np.float32(out)


def _numbers_only(value) -> bool:
    """Whether ``value`` is a number or nested lists of numbers (no text, no booleans)."""
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


MICRO = 1e6
"""Micro-units per SI unit of a grid value (urad, um)."""


def micro_f32(v) -> np.ndarray:
    """A float32 value in micro-units, as the C computes it: v * 1e6f, clamped to +-2e9,
    rounded half away from zero by truncating v +- 0.5f (S,) int64."""
    f = np.float32
    y = np.asarray(v, dtype=f) * f(MICRO)
    y = np.clip(y, f(-2e9), f(2e9))
    return np.trunc(y + np.where(y >= f(0), f(0.5), f(-0.5))).astype(np.int64)


DURATION_KEY = "duration"
START_STEPS = 9
"""Points per goal axis of the start table at most (the library grid's own count where
it has fewer), evenly over the grid's range, both ends included."""
START_ITERATIONS = 60
"""The host's float64 Newton steps per start-table entry and per neighbour's re-solve."""
START_SWEEPS = 8
"""Passes at most over the start table re-solving each entry from its neighbours'."""


@dataclass(frozen=True)
class StartAxis:
    """An axis of the start table: the goal's component ``k`` (0 psi, 1 l, 2 theta) at
    ``count`` points from ``first`` by ``step`` (rad or m), ``stride`` entries apart."""

    k: int
    first: float
    step: float
    count: int
    stride: int


def start_axes(view: ReplanView) -> tuple[StartAxis, ...]:
    """The start table's axes: the library grid's goal axes in its order (the first
    varies slowest), none for a single build; the duration is none of them (v = T u)."""
    index = {"psi": 0, "l": 1, "theta": 2}
    goals = [g for g in view.grid if g.key != DURATION_KEY]
    counts = [min(g.steps, START_STEPS) for g in goals]
    strides = [int(np.prod(counts[i + 1 :])) for i in range(len(counts))]
    return tuple(
        StartAxis(index[g.key.split(".")[1]], g.start, (g.stop - g.start) / (c - 1), c, st)
        for g, c, st in zip(goals, counts, strides, strict=True)
    )


def start_entries(view: ReplanView) -> int:
    """The start table's entries (1 for a single build)."""
    return int(np.prod([a.count for a in start_axes(view)]))


def start_points(view: ReplanView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The start table's points: (steps (E, A) int64 per axis, liftoff (E, 3) the base
    start, goal (E, 3) the base goal with the table's values), the first axis slowest."""
    axes = start_axes(view)
    count = start_entries(view)
    points = np.array(list(itertools.product(*[range(a.count) for a in axes])), dtype=np.int64)
    points = points.reshape(count, len(axes))
    liftoff = np.tile(np.array(view.start, dtype=float), (count, 1))
    goal = np.tile(np.array(view.goal, dtype=float), (count, 1))
    for j, a in enumerate(axes):
        goal[:, a.k] = a.first + points[:, j] * a.step
    return points, liftoff, goal


def coefficient_arrays(b) -> tuple[dict, np.ndarray]:
    """Of a Build or a BuildManifest: axis -> (COUNT, K) int64 stored coefficients (gaps
    0) and the planned mask (COUNT,) bool."""
    mask = np.asarray(b.planned_mask, dtype=bool)
    coefs = {}
    for name, ax in b.axes.items():
        coefs[name] = np.zeros((len(mask), ax.coefficients.shape[1]), dtype=np.int64)
        coefs[name][np.flatnonzero(mask)] = ax.coefficients
    return coefs, mask


def solve_start_table(view: ReplanView, coefficients, planned) -> tuple[np.ndarray, int]:
    """The re-plan's start table, solved on the host: at every point of
    :func:`start_axes`' grid (the base goal with the grid's values there, the base start
    as the liftoff, N of the middle duration) the minimum-energy maneuver the re-plan
    converges to, in float64 (:func:`newton`, :data:`START_ITERATIONS` steps) from the
    library's own maneuver there (:func:`library_starts`); then, pass by pass, every entry
    re-solved from each neighbour's and the lowest energy kept (one branch of optima
    across the table, where the library's limited maneuvers would start the re-plan off
    its optimum).  An entry no start solves holds its nearest solved one's (its library
    maneuver where none is).  ``coefficients``, ``planned``: :func:`coefficient_arrays`.
    Returns ((E, 2, n) float32 a', the entries solved)."""
    axes = start_axes(view)
    points, liftoff, goal = start_points(view)
    count = len(points)
    ticks = np.full(count, view.ticks[len(view.ticks) // 2], dtype=np.int64)
    x0 = library_starts(view, liftoff, goal, ticks, coefficients, planned)[0]
    t = view.tables(np.float64)
    l0, dtheta, delta = liftoff[:, 1], liftoff[:, 2] - goal[:, 2], goal[:, :2] - liftoff[:, :2]

    def solve(x):
        s = newton(t, l0, dtheta, delta, x, ticks, START_ITERATIONS)
        return s.x, np.where(s.status == CONVERGED, (s.x**2).sum(axis=(1, 2)), np.inf)

    x, energy = solve(x0.astype(float))
    neighbours = []
    for j, a in enumerate(axes):
        for d in (-1, 1):
            at = points[:, j] + d
            inside = (at >= 0) & (at < a.count)
            neighbours.append(np.where(inside, np.arange(count) + d * a.stride, np.arange(count)))
    for _ in range(START_SWEEPS if neighbours else 0):
        improved = False
        for src in neighbours:
            xs, es = solve(x[src])
            better = es < energy * (1 - 1e-9)
            x[better], energy[better] = xs[better], es[better]
            improved |= bool(better.any())
        if not improved:
            break
    solved = np.isfinite(energy)
    x = np.where(solved[:, None, None], x, x0)
    if solved.any():
        cand = np.flatnonzero(solved)
        for i in np.flatnonzero(~solved):
            x[i] = x[cand[np.argmin(((points[cand] - points[i]) ** 2).sum(axis=1))]]
    return x.astype(np.float32), int(solved.sum())


def table_starts(view: ReplanView, liftoff, goal) -> np.ndarray:
    """The starts of S re-plans, as the generated C makes them: the start table's
    multilinear blend at the library's start plus the displacement (each axis clamped to
    the table; NaN as its first point), float32 (S, 2, n)."""
    f = np.float32
    axes = start_axes(view)
    table = np.asarray(view.start_table, dtype=f)
    disp = np.asarray(goal, dtype=f) - np.asarray(liftoff, dtype=f)
    S = disp.shape[0]
    base = np.zeros(S, dtype=np.int64)
    frac = []
    for a in axes:
        u = ((f(view.start[a.k]) + disp[:, a.k]) - f(a.first)) * f(1.0 / a.step)
        u = np.where(u > f(0), u, f(0))
        u = np.where(u < f(a.count - 1), u, f(a.count - 1))
        i = np.minimum(u.astype(np.int64), a.count - 2)
        frac.append(u - i.astype(f))
        base += i * a.stride
    x0 = None
    for corner in range(1 << len(axes)):
        w = np.ones(S, dtype=f)
        index = base.copy()
        for j, a in enumerate(axes):
            if corner >> j & 1:
                w = w * frac[j]
                index += a.stride
            else:
                w = w * (f(1) - frac[j])
        y = w[:, None, None] * table[index]
        x0 = y if x0 is None else x0 + y  # corner 0 sets x0, as the C does
    return x0


def _start(view: ReplanView, goal_u: list[int], coefficients, planned):
    """(axis -> (K,) int64 coefficients, the library's N they were planned for) of the
    library's maneuver for ``goal_u`` (micro-units per grid axis), or None: its blend
    there; where a corner of it is a gap, the blend of the same goal in the other
    durations' slices, nearest first (v = T u does not depend on T)."""
    from hopper_fw.compiler.blend import blend_coefficients, blend_step

    grid = view.grid
    dur = [a for a, g in enumerate(grid) if g.key == DURATION_KEY]
    order = [blend_step(grid, goal_u)]
    if dur:
        g = grid[dur[0]]
        k0 = order[0]
        order += sorted((k for k in range(g.steps) if k != k0), key=lambda k: (abs(k - k0), k))
    for k in order:
        at = list(goal_u)
        if dur:
            g = grid[dur[0]]
            at[dur[0]] = g.start_u + (k * (g.stop_u - g.start_u) + (g.steps - 1) // 2) // (
                g.steps - 1
            )
        good, c = blend_coefficients(grid, planned, coefficients, at)
        if good:
            return c, view.ticks[k]
    return None


def library_starts(view: ReplanView, liftoff, goal, ticks, coefficients, planned):
    """The library's own maneuvers for S re-plans (:func:`_start`; a single build's one),
    as a' (v = T_lib u) in float32: the start table's seeds.  ``liftoff`` and ``goal``
    (S, 3) (psi, l, theta), ``ticks`` (S,) N; ``coefficients`` axis -> (COUNT, K) int64
    (gaps 0), ``planned`` (COUNT,) bool.  Returns (x0 (S, 2, n), ok (S,) bool: False
    where the library has none, x0 zeros)."""
    f = np.float32
    t = view.tables()
    liftoff, goal = np.asarray(liftoff, dtype=f), np.asarray(goal, dtype=f)
    disp = goal - liftoff
    index = {"psi": 0, "l": 1, "theta": 2}
    per_axis = []
    for g in view.grid:
        if g.key == DURATION_KEY:
            n = np.asarray(ticks, dtype=np.int64)
            per_axis.append((n * 1_000_000 + view.rate_hz // 2) // view.rate_hz)
        else:
            k = index[g.key.split(".")[1]]
            per_axis.append(micro_f32(f(view.start[k]) + disp[:, k]))
    S = len(liftoff)
    x0 = np.zeros((S, 2, t.size), dtype=f)
    ok = np.zeros(S, dtype=bool)
    for i in range(S):
        if view.is_library:
            found = _start(view, [int(v[i]) for v in per_axis], coefficients, planned)
        else:
            found = {n: coefficients[n][0] for n in ("psi", "l")}, view.ticks[0]
        if found is None:
            continue
        c, n_lib = found
        ok[i] = True
        t_lib = f(n_lib) / f(view.rate_hz)
        for a, name in enumerate(("psi", "l")):
            scale = f(view.lsb[a] * 2.0 ** -view.frac[a]) * t_lib
            acc = np.zeros(t.size, dtype=f)
            for k in range(view.coefficients):
                acc = acc + f(int(c[name][k])) * t.from_s[k]
            x0[i, a] = acc * scale
    return x0, ok


@dataclass(frozen=True)
class Replanned:
    """The mirror's re-plans of S states (the generated ``NAME_replan``'s, bit for bit):
    ``status`` (S,) bits, ``iterations`` (S,), ``residual`` (S,) float32, ``x`` (S, 2, n)
    float32, ``e`` (S, 2, D) int64 (the cumulative forms), ``ticks`` (S,) N; a state
    whose N is out of range has status RANGE and zeros."""

    status: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    x: np.ndarray
    e: np.ndarray
    ticks: np.ndarray

    def setpoints(self, i: int) -> np.ndarray:
        """State ``i``'s played setpoints, (2, N + 1) int64 LSB."""
        n = int(self.ticks[i])
        return np.stack(
            [play_cumulative(self.e[i, a][None], CUMULATIVE_FRAC, n)[0] for a in (0, 1)]
        )


def replan_states(view: ReplanView, liftoff, goal, ticks) -> Replanned:
    """The generated re-plan, mirrored, for S liftoff states: ``liftoff`` and ``goal``
    (S, 3) (psi rad, l m, theta rad), ``ticks`` (S,) N; from :func:`table_starts`."""
    f = np.float32
    ticks = np.asarray(ticks, dtype=np.int64)
    S = len(ticks)
    liftoff, goal = np.asarray(liftoff, dtype=f), np.asarray(goal, dtype=f)
    x0 = table_starts(view, liftoff, goal)
    delta, dtheta = (goal - liftoff)[:, :2], liftoff[:, 2] - goal[:, 2]
    t = view.tables(f)
    sol = newton(t, np.asarray(liftoff, dtype=f)[:, 1], dtheta, delta, x0, ticks)
    axes = tuple(AxisScale(view.lsb[a], CUMULATIVE_FRAC, view.rate_hz) for a in (0, 1))
    e, fits, value, slope = cumulative_form(t, sol.x, delta, ticks, axes)
    r1 = np.zeros((S, 2), dtype=np.int64)
    for i in range(S):
        if 2 <= ticks[i] <= MAX_TICKS:
            r1[i] = r_at(e[i], int(ticks[i]), 1)
    limits = limit_status(
        view, t, sol.x, ticks, np.asarray(liftoff, dtype=f)[:, 1], value, slope, r1
    )
    status = sol.status | np.where(fits, 0, RANGE) | np.where(fits, limits, 0)
    bad_n = (ticks < 2) | (ticks > MAX_TICKS)
    status = np.where(bad_n, RANGE, status)
    keep = ~bad_n
    z = lambda a: np.where(keep.reshape((S,) + (1,) * (a.ndim - 1)), a, 0).astype(a.dtype)  # noqa: E731
    return Replanned(
        status.astype(np.int64),
        np.where(keep, sol.iterations, 0),
        z(sol.residual),
        z(sol.x),
        z(e),
        ticks,
    )
