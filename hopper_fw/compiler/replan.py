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
(H, g: the Hessian and gradient of phi by :data:`NODES`-point Gauss-Legendre
quadrature); with lam = 0 the first step is the minimal-energy Gauss-Newton step.  The
block [I, lam H12; lam H12^T, I + lam H22] (phi is linear in v1) is solved through its
(n - 1) x (n - 1) Schur complement S = I + lam H22 - lam^2 H12^T H12, factored
S = L D L^T without pivoting: a pivot below :data:`MIN_PIVOT` is status SINGULAR.

**Bit-faithful.**  Every operation is one IEEE single-precision operation in a fixed
order: the sums run over their index from 0 up, a product is rounded before it is
added (the generated C turns floating-point contraction off), division is IEEE's.
:func:`replan` is written once over numpy arrays of S states in float32 (the mirror of
the C, state by state) or float64 (the same algorithm, the host's reference).
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import numpy as np

from hopper_fw.planner.basis import ZeroEndBasis

NODES = 32
"""Gauss-Legendre nodes of phi, its gradient and Hessian on [0, 1]."""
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
ELEVATION = 3
"""The limit test's Bernstein form is of degree ELEVATION times the control's."""
LIMIT_SLACK = 1e-4
"""The limit test holds each bound this much (relative) inside: covers float32's rounding
of the Bernstein coefficients (<= 1e-6 relative)."""

CONVERGED = 0
"""Status bits: 0 is converged with every limit met.  (The limit test and its bits, the
generated C and its QEMU check are not written yet: see issue 24's note.)"""
NOT_CONVERGED = 1
SINGULAR = 2
RATE_PSI = 4
RATE_L = 8
L_RANGE = 16
NO_START = 32
"""No blended or nearest entry of the library to start from (a gap)."""
RANGE = 64
"""A coefficient or setpoint would not fit its integer type."""
STATUS_NAMES = {
    NOT_CONVERGED: "not converged",
    SINGULAR: "singular Newton system",
    RATE_PSI: "psi_rate exceeded",
    RATE_L: "l_rate exceeded",
    L_RANGE: "l_range left",
    NO_START: "no library entry to start from",
    RANGE: "integer range exceeded",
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
    the quadrature weights on [0, 1]; ``r0`` int_0^1 b'_0; ``to_s`` (n, K): p's
    ascending coefficients in s = 2 tau - 1 of v = w p for a' = e_j; ``from_s`` (K, n) its
    inverse; ``bern_v`` (E + 1, n) the Bernstein coefficients of v, ``bern_l`` (E + 2, n)
    of int_0^tau v2; robot constants ``inertia``, ``mass``, ``upper`` (SI)."""

    values: np.ndarray
    integrals: np.ndarray
    slopes: np.ndarray
    end_slopes: np.ndarray
    weights: np.ndarray
    r0: float
    from_s: np.ndarray
    cum_i: np.ndarray
    cum_v: np.ndarray
    cum_d: np.ndarray
    bern_i: np.ndarray
    bern_v: np.ndarray
    norms: np.ndarray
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


def replan_tables(robot, degree: int, smooth: bool) -> ReplanTables:
    """The tables of a build's basis (``degree``, ``smooth`` ends) and robot."""
    basis = ZeroEndBasis(degree, smooth)
    n = basis.size
    x, wq = np.polynomial.legendre.leggauss(NODES)
    tau = 0.5 * (x + 1.0)
    r = basis.integrals(np.array([1.0]))[0]
    rot = _rotation(r)
    values = basis.values(tau) @ rot.T
    integrals = basis.integrals(tau) @ rot.T
    # p of each rotated function, ascending in s: v_j = w(tau) p_j(s)
    mono = (rot @ basis.monomial.astype(float)).astype(float)  # (n, degree + 1) in tau
    wpoly = np.array([0.0, 1.0, -1.0])
    if smooth:
        wpoly = np.polynomial.polynomial.polymul(wpoly, wpoly)
    p_tau = np.array([np.polynomial.polynomial.polydiv(m, wpoly)[0][:n] for m in mono])
    to_s = _in_s(p_tau)
    P = np.polynomial.polynomial
    mono_i = np.zeros((n, degree + 2))  # int_0^tau v, ascending in tau
    mono_i[:, 1:] = mono / np.arange(1, degree + 2)
    mono_v = np.zeros((n, degree + 2))
    mono_v[:, : degree + 1] = mono
    mono_d = np.zeros((n, degree + 2))
    mono_d[:, :degree] = np.array([P.polyder(m) for m in mono])
    mono_dd = np.zeros((n, degree + 2))
    mono_dd[:, : degree - 1] = np.array([P.polyder(m, 2) for m in mono])
    e = ELEVATION * (degree + 1)
    return ReplanTables(
        values=values,
        integrals=integrals,
        slopes=basis.derivatives(tau) @ rot.T,
        end_slopes=basis.derivatives(np.array([0.0, 1.0])) @ rot.T,
        weights=0.5 * wq,
        r0=float(rot[0] @ r),
        from_s=np.linalg.inv(to_s),
        cum_i=_in_s(mono_i),
        cum_v=_in_s(mono_v),
        cum_d=_in_s(mono_d),
        bern_i=_bernstein(mono_i, e),
        bern_v=_bernstein(mono_v, e),
        norms=np.array([_peak(mono_v), _peak(mono_d), _peak(mono_dd)]) * (1.0 + 1e-6),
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
    """v1, v2, dv2/dtau, k, k', k'' at the nodes, (S, Q) each."""
    f = t.weights.dtype.type
    v1 = np.zeros((x.shape[0], NODES), dtype=f)
    v2 = np.zeros_like(v1)
    d2 = np.zeros_like(v1)
    big = np.zeros_like(v1)
    for j in range(t.size):
        v1 = v1 + x[:, 0, j : j + 1] * t.values[None, :, j]
        v2 = v2 + x[:, 1, j : j + 1] * t.values[None, :, j]
        d2 = d2 + x[:, 1, j : j + 1] * t.slopes[None, :, j]
        big = big + x[:, 1, j : j + 1] * t.integrals[None, :, j]
    k, kp, kpp = _coupling(t, l0[:, None] + big)
    return v1, v2, d2, k, kp, kpp


def _zoh(t: ReplanTables, x, l0, l1, inv12n2, v1, v2, d2, kp, kpp):
    """What the zero-order hold of the setpoints at the ticks adds to phi, to second
    order in dt (S,): (1 / (12 N^2)) [int v1 k' (v2' - v2'(0)) + v1'(1) k(1) - v1'(0) k(0)
    + int v1 k'' v2^2 / 2] (Euler-Maclaurin on the held sums; the first order cancels)."""
    f = t.weights.dtype.type
    W = t.weights[None, :]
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


TRUST = 0.5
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
        terms = (W * k) * v1
        e = _sum_q(terms[:, :, None])[:, 0]
        e = e + _zoh(t, x, l0, l1, inv12n2, v1, v2, d2, kp, kpp)
        return e - dtheta, terms

    active = np.ones(S, dtype=bool)
    status = np.full(S, NOT_CONVERGED, dtype=np.int64)
    steps = np.zeros(S, dtype=np.int64)
    W = t.weights[None, :]
    for it in range(iterations):
        x[active, :, 0] = _first(t, x, delta, inv12n2)[active]
        v1, v2, d2, k, kp, kpp = _nodes(t, x, l0)
        wk = W * k
        e, _terms = phi_e(v1, v2, d2, k, kp, kpp)
        wkp = W * kp
        wkpv = wkp * v1
        wkppv = (W * kpp) * v1
        vals, ints = t.values[None, :, 1:], t.integrals[None, :, 1:]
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


def cumulative_form(t: ReplanTables, x, delta, ticks, axes: tuple[AxisScale, AxisScale]):
    """The cumulative form of S plans: per axis E(s) (LSB ticks, Q frac_bits, ascending in
    s, (S, 2, D) int64) = sum of the setpoints before tick k at s = 2 k / N - 1, from the
    coefficients ``x`` (S, 2, n) for ``ticks`` (S,) N; E(-1) = 0 and E(1) = the
    displacement ``delta`` (S, 2) in LSB ticks exactly (the two lowest coefficients set in
    integers).  Returns (coefficients, ok (S,) bool: every value fits)."""
    f = t.weights.dtype.type
    S, n = x.shape[0], t.size
    d = t.cum_i.shape[1]
    nf = np.asarray(ticks).astype(f)
    inv12n = f(1) / (f(12) * nf)
    out = np.zeros((S, 2, d), dtype=np.int64)
    ok = np.ones(S, dtype=bool)
    for a, ax in enumerate(axes):
        inv_t = f(ax.rate_hz) / nf
        scale = f(2.0**ax.frac_bits / ax.lsb) * inv_t
        for k in range(d):
            acc_i = np.zeros(S, dtype=f)
            acc_v = np.zeros(S, dtype=f)
            acc_d = np.zeros(S, dtype=f)
            for j in range(n):
                acc_i = acc_i + x[:, a, j] * t.cum_i[j, k]
                acc_v = acc_v + x[:, a, j] * t.cum_v[j, k]
                acc_d = acc_d + x[:, a, j] * t.cum_d[j, k]
            val = ((nf * acc_i) - f(0.5) * acc_v) + acc_d * inv12n
            y = val * scale
            fits = np.abs(y) < f(2.0**62)
            ok &= fits
            out[:, a, k] = np.where(fits, y, f(0)).astype(np.int64)
        half_y = np.asarray(delta[:, a], dtype=f) * f(
            2.0 ** (ax.frac_bits - 1) * ax.rate_hz / ax.lsb
        )
        fits = np.abs(half_y) < f(2.0**61)
        ok &= fits
        half = np.where(fits, half_y, f(0)).astype(np.int64)
        c = out[:, a]
        c[:, 1] = half - c[:, 3::2].sum(axis=1)
        c[:, 0] = half - c[:, 2::2].sum(axis=1)
    return out, ok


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


def library_starts(man, liftoff: np.ndarray, goal: np.ndarray, ticks: np.ndarray, dtype):
    """The starts of S re-plans from a library build ``man`` (a BuildManifest): per state
    the blend of the library at the goal the library's start would need for the same
    displacement (clamped to the grid; along a duration axis the nearest to N / rate),
    converted to a' (its v = T_lib u).  ``liftoff`` and ``goal`` (S, 3) (psi, l, theta),
    ``ticks`` (S,) N.  Returns (tables in ``dtype``, x0 (S, 2, n), delta (S, 2),
    dtheta (S,), ok (S,) bool: False where a corner of the blend is a gap)."""
    from hopper_fw.compiler.blend import blend_coefficients, blend_step
    from hopper_fw.library import to_micro

    f = np.dtype(dtype).type
    a = man.axes["psi"]
    zo = 2 if man.smooth_ends else 1
    degree = a.coefficients.shape[1] - 1 + 2 * zo
    t = replan_tables(man.robot, degree, man.smooth_ends).as_dtype(f)
    liftoff, goal = np.asarray(liftoff, dtype=f), np.asarray(goal, dtype=f)
    disp = goal - liftoff
    K = a.coefficients.shape[1]
    coef = {}
    for name, ax in man.axes.items():
        coef[name] = np.zeros((man.count, K), dtype=np.int64)
        coef[name][list(man.planned)] = ax.coefficients[:, :K]
    base = man.base.start.as_array()
    S = len(liftoff)
    x0 = np.zeros((S, 2, t.size), dtype=f)
    ok = np.zeros(S, dtype=bool)
    index = {"psi": 0, "l": 1, "theta": 2}
    for i in range(S):
        goal_u = []
        for g in man.grid:
            if g.key == "duration":
                goal_u.append(int(round(int(ticks[i]) * 1e6 / man.rate_hz)))
            else:
                which, key = g.key.split(".")
                if which != "goal":
                    raise ValueError(f"re-planning needs a library over goals, not {g.key}")
                goal_u.append(to_micro(float(base[index[key]] + float(disp[i, index[key]]))))
        good, c = blend_coefficients(man.grid, man.planned_mask, coef, goal_u)
        if not good:
            continue
        ok[i] = True
        t_lib = f(man.ticks[blend_step(man.grid, goal_u)]) / f(man.rate_hz)
        for k, name in enumerate(("psi", "l")):
            ax = man.axes[name]
            scale = f(ax.lsb * 2.0**-ax.frac_bits) * t_lib
            acc = np.zeros(t.size, dtype=f)
            for j in range(K):
                acc = acc + f(c[name][j]) * t.from_s[j]
            x0[i, k] = acc * scale
    return t, x0, disp[:, :2], liftoff[:, 2] - goal[:, 2], ok
