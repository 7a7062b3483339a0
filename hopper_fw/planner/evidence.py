"""Why a maneuver could not be planned: the :class:`~.result.Failure` records and their
one-line messages.

An unreachable goal is stated only with evidence: the closest the family gets within
the limits (the refiner's feasibility problem), the limits there, and what would reach
it, found by loosening the duration and each binding limit up to 4x, with bisection
(:func:`what_would_reach`).  The other failures say which check refused the plan.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from hopper_fw.errors import InputError
from hopper_fw.model import Maneuver
from hopper_fw.planner.config import PlannerConfig
from hopper_fw.planner.feasibility import ClosestSolver
from hopper_fw.planner.refine import LIMIT_MARGIN, Refiner
from hopper_fw.planner.result import (
    KKT,
    PLANNER_FAILED,
    UNREACHABLE,
    Certificate,
    Closest,
    Evidence,
    Extremum,
    Failure,
    Reach,
)

LOOSER = (1.1, 1.25, 1.5, 2.0, 3.0, 4.0)
"""Factors the reach search tries on the duration and on each binding limit, in order."""


def limit_report(extrema: tuple[Extremum, ...]) -> str:
    """e.g. 'psi_rate 0.2041 beyond 0.2 (violated), l_max 0.4 at 0.4 (active)'."""
    parts = []
    for e in extrema:
        scale = max(abs(e.limit), 1e-3)
        if e.excess > 0.0:
            parts.append(f"{e.name} {e.value:.4g} beyond {e.limit:.4g} (violated)")
        elif e.excess > -1e-6 * scale:
            parts.append(f"{e.name} {e.value:.4g} at {e.limit:.4g} (active)")
        else:
            parts.append(f"{e.name} {e.value:.4g} within {e.limit:.4g}")
    return ", ".join(parts) if parts else "none set"


def _closest_evidence(
    refiner: Refiner, near: Closest, starts: int | None = None, **more
) -> Evidence:
    r = refiner.residual(near.x)
    cert = near.certificate
    if starts is None and cert is not None:
        starts = cert.starts
    return Evidence(
        (float(r[0]), float(r[1]), float(r[2])),
        near.residual,
        tuple(refiner.extrema(near.x)),
        near.binding,
        starts,
        multipliers=near.multipliers,
        certificate=cert,
        x=near.x,
        **more,
    )


def certificate_text(cert: Certificate | None) -> str:
    """e.g. 'a strict local minimum (KKT residual 3e-12, curvature 0.057), minimised from 7
    starts'."""
    if cert is None:
        return "not certified"
    starts = f"minimised from {cert.starts} starts"
    if cert.how != KKT:
        return f"the best of {cert.starts} starts (not certified stationary)"
    residual = f"KKT residual {cert.stationarity:.1g}"
    if cert.tangent is None:
        return f"a KKT point ({residual}, first order), {starts}"
    if cert.tangent == 0:
        return f"a strict local minimum ({residual}, a vertex of the active limits), {starts}"
    if cert.strict:
        return f"a strict local minimum ({residual}, curvature {cert.curvature:.2g}), {starts}"
    return f"a KKT point ({residual}, curvature {cert.curvature:.1g}: not strict), {starts}"


def binding_text(near_binding, multipliers) -> str:
    """e.g. 'l_max (multiplier 0.367), psi_rate (0.0244)': each binding limit with the
    residual's fall per unit it is loosened."""
    if not near_binding:
        return "none"
    values = dict(multipliers)
    parts = []
    for i, name in enumerate(near_binding):
        if name in values:
            tag = "multiplier " if i == 0 else ""
            parts.append(f"{name} ({tag}{values[name]:.3g})")
        else:
            parts.append(name)
    return ", ".join(parts)


def unreachable(
    maneuver: Maneuver,
    config: PlannerConfig,
    refiner: Refiner,
    near: Closest,
    explain: bool = True,
) -> Failure:
    """The goal out of the family's reach within the limits: ``near`` is the closest
    point the feasibility problem found, with its certificate; ``explain``: also search
    what would reach it (:func:`what_would_reach`; a library searches once per gap
    region instead)."""
    reach = what_would_reach(maneuver, config, near) if explain else None
    ev = _closest_evidence(refiner, near, reach=reach)
    r = ev.residual
    tail = f"; {reach.text()}" if reach is not None else ""
    return Failure(
        UNREACHABLE,
        f"goal unreachable: the closest the family gets within the limits is"
        f" |q(T) - qf| = {ev.distance:.3g} (psi {r[0]:+.3g} rad, l {r[1]:+.3g} m,"
        f" theta {r[2]:+.3g} rad), {certificate_text(near.certificate)};"
        f" binding there: {binding_text(ev.binding, ev.multipliers)}; limits:"
        f" {limit_report(ev.limits)}{tail}",
        ev,
    )


def not_accepted(refiner: Refiner, near: Closest, starts: list) -> Failure:
    """The goal reachable (``near`` reaches it), but no optimum kept the limits a quarter
    margin inside; not seen in any sweep, and stated rather than called unreachable."""
    ev = _closest_evidence(refiner, near, starts=len(starts))
    return Failure(
        PLANNER_FAILED,
        f"planning failed: the goal is reachable within the limits (|q(T) - qf| ="
        f" {ev.distance:.3g} found), but no optimum from {len(starts)} starts kept"
        f" every limit a quarter margin ({LIMIT_MARGIN:g} relative) inside its bound;"
        f" limits there: {limit_report(ev.limits)}",
        ev,
    )


def violation(
    config: PlannerConfig, refiner: Refiner, z: np.ndarray, name: str, t: float, excess: float
) -> Failure:
    """An emitted plan (coefficients ``z``) crossing limit ``name`` by ``excess`` at
    ``t`` (s), its worst."""
    ev = Evidence(limits=tuple(refiner.extrema(z)), violation=(name, t, excess))
    return Failure(
        PLANNER_FAILED,
        f"{config.method} plan violates {name} by {excess:.3g} at t = {t:.3f} s;"
        f" limits: {limit_report(ev.limits)}",
        ev,
    )


def missed(residual: np.ndarray) -> Failure:
    """A refined plan whose emitted polynomials miss the goal: ``residual`` q(T) - qf."""
    distance = float(np.max(np.abs(residual)))
    ev = Evidence((float(residual[0]), float(residual[1]), float(residual[2])), distance)
    return Failure(
        PLANNER_FAILED, f"goal missed after refinement: |q(T) - qf| = {distance:.3g}", ev
    )


def robust_failed(options, reached: float) -> Failure:
    """A nominal optimum from which no robust solve was accepted (``options``: the
    :class:`~.config.RobustOptions`; ``reached``: the least first-order miss over the box
    that the solves reached, rad)."""
    held = (
        f"first-order miss over the box within {math.degrees(options.tolerance):.3g} deg"
        if options.mode == "tolerance"
        else f"weight {options.weight:g}"
    )
    return Failure(
        PLANNER_FAILED,
        f"no robust plan ({held}) within the limits: from the nominal optimum the solves"
        f" reached a first-order miss of {math.degrees(reached):.3g} deg at best",
        Evidence(),
    )


def _relaxed(maneuver: Maneuver, name: str, factor: float) -> Maneuver | None:
    """The maneuver with one limit loosened by ``factor`` (rates times it, a range bound
    moved out by (factor - 1) spans); None if that makes no valid maneuver."""
    lim = maneuver.limits
    try:
        if name in ("psi_rate", "l_rate"):
            limits = replace(lim, **{name: getattr(lim, name) * factor})
        else:
            lo, hi = lim.l_range
            grow = (factor - 1.0) * (hi - lo)
            limits = replace(lim, l_range=(lo, hi + grow) if name == "l_max" else (lo - grow, hi))
        return replace(maneuver, limits=limits)
    except InputError:
        return None


def _limit_value(maneuver: Maneuver, name: str) -> float:
    lim = maneuver.limits
    if name.endswith("rate"):
        return getattr(lim, name)
    return lim.l_range[1] if name == "l_max" else lim.l_range[0]


def what_would_reach(maneuver: Maneuver, config: PlannerConfig, near: Closest) -> Reach:
    """Loosens the duration, then each limit binding at ``near``, alone, up to
    ``LOOSER[-1]`` times: the smallest factor at which the feasibility problem, warm-started
    from the closest point so far, reaches the goal (within 0.1 %, by secant steps on the
    closest distance, from the limit's multiplier where it has one)."""
    changes = []
    values = dict(near.multipliers)
    for what in ("duration", *near.binding):
        hit = _smallest(maneuver, config, near, what, values.get(what))
        if hit is not None:
            changes.append((what, hit))
    return Reach(tuple(changes), ("duration", *near.binding), LOOSER[-1])


def _make(maneuver: Maneuver, what: str, factor: float) -> Maneuver | None:
    if what == "duration":
        return replace(maneuver, duration=maneuver.duration * factor)
    return _relaxed(maneuver, what, factor)


def _smallest(
    maneuver: Maneuver, config: PlannerConfig, near: Closest, what: str, multiplier
) -> float | None:
    """The duration or limit value (SI) at the smallest factor found to reach the goal, or
    None within ``LOOSER[-1]``."""
    tol = config.refine.tolerance
    basis = config.parametrization.zero_end

    def distance(factor: float, z0: np.ndarray):
        m = _make(maneuver, what, factor)
        if m is None:
            return None
        solver = ClosestSolver(Refiner(basis, m, config.refine))
        z, samples, _ = solver.approximate(z0)
        s = float(np.max(np.abs(solver.ref.residual(z))))
        if s <= tol:
            z, s = solver._exact_reach(z, samples, tol)
        return s, z, m

    left = [(1.0, near.residual, near.x)]  # factors that miss, with their distance and point
    hit = None  # (factor, maneuver) of the smallest factor that reaches
    factor = _first_factor(maneuver, what, near.residual, multiplier)
    for _ in range(REACH_STEPS):
        out = distance(factor, left[-1][2])
        if out is None:
            break
        s, z, m = out
        if s <= tol:
            hit = (factor, m)
        else:
            left.append((factor, s, z))
            left.sort(key=lambda item: item[0])
            left = [item for item in left if hit is None or item[0] < hit[0]]
        lo = left[-1][0]
        if hit is not None and hit[0] - lo <= 1e-3 * hit[0]:
            break
        factor = _next_factor(left, hit)
        if factor is None:
            break
    if hit is None:
        return None
    return hit[1].duration if what == "duration" else _limit_value(hit[1], what)


REACH_STEPS = 12
"""Feasibility solves at most per loosened quantity."""


def _first_factor(maneuver: Maneuver, what: str, distance: float, multiplier) -> float:
    """A first factor to try: where the multiplier's first-order fall reaches the goal
    (with 5 % to spare), else 1.25."""
    if not multiplier or multiplier <= 0.0:
        return 1.25
    lim = maneuver.limits
    unit = getattr(lim, what) if what.endswith("rate") else lim.l_range[1] - lim.l_range[0]
    return float(np.clip(1.0 + 1.05 * distance / multiplier / unit, 1.01, LOOSER[-1]))


def _next_factor(left: list, hit) -> float | None:
    """The secant root of the distance over the last two missing factors, kept inside the
    bracket (bisection where it falls outside); None when nothing is left to try."""
    top = LOOSER[-1] if hit is None else hit[0]
    lo, s_lo, _ = left[-1]
    guess = None
    if len(left) >= 2:
        f_a, s_a, _ = left[-2]
        if s_a > s_lo:
            guess = lo + s_lo * (lo - f_a) / (s_a - s_lo)
    if guess is None:
        guess = min(top, lo * 1.5) if hit is None else 0.5 * (lo + top)
    if hit is None:
        if lo >= LOOSER[-1]:
            return None
        return float(min(max(guess * 1.001, lo * 1.001), LOOSER[-1]))
    if not lo < guess < top:
        guess = 0.5 * (lo + top)
    return float(guess)
