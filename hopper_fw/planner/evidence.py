"""Why a maneuver could not be planned: the :class:`~.result.Failure` records and their
one-line messages.

An unreachable goal is stated only with evidence: the closest the family gets within
the limits (the refiner's feasibility problem), the limits there, and what would reach
it, found by loosening the duration and each binding limit up to 4x, with bisection
(:func:`what_would_reach`).  The other failures say which check refused the plan.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from hopper_fw.errors import InputError
from hopper_fw.model import Maneuver
from hopper_fw.planner.config import PlannerConfig
from hopper_fw.planner.refine import LIMIT_MARGIN, Closest, Refiner
from hopper_fw.planner.result import (
    PLANNER_FAILED,
    UNREACHABLE,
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


def reach_text(reach: Reach) -> str:
    """e.g. 'reachable, as found, with duration 19.38 s or with psi_rate 0.1938 (one
    change at a time)'."""
    if reach.changes:
        unit = {"duration": " s"}
        found = [f"{what} {value:.4g}{unit.get(what, '')}" for what, value in reach.changes]
        return "reachable, as found, with " + " or with ".join(found) + " (one change at a time)"
    if reach.searched == ("duration",):
        return "no limit binds there: the family itself cannot reach it (raise the degree)"
    return (
        f"no duration up to {reach.looser:g}x and no single binding limit up to"
        f" {reach.looser:g}x looser reached it"
    )


def _closest_evidence(refiner: Refiner, near: Closest, starts: int, **more) -> Evidence:
    r = refiner.residual(near.x)
    return Evidence(
        (float(r[0]), float(r[1]), float(r[2])),
        near.residual,
        tuple(refiner.extrema(near.x)),
        near.binding,
        starts,
        **more,
    )


def unreachable(
    maneuver: Maneuver, config: PlannerConfig, refiner: Refiner, near: Closest, starts: list
) -> Failure:
    """The goal out of the family's reach within the limits: ``near`` is the closest
    point the feasibility problem found from ``starts`` (and standing still)."""
    reach = what_would_reach(maneuver, config, near, starts)
    ev = _closest_evidence(refiner, near, len(starts) + 1, reach=reach)
    r = ev.residual
    return Failure(
        UNREACHABLE,
        f"goal unreachable: the closest the family gets within the limits is"
        f" |q(T) - qf| = {ev.distance:.3g} (psi {r[0]:+.3g} rad, l {r[1]:+.3g} m,"
        f" theta {r[2]:+.3g} rad), minimised from {ev.starts} starts;"
        f" binding there: {', '.join(ev.binding) or 'none'}; limits:"
        f" {limit_report(ev.limits)}; {reach_text(reach)}",
        ev,
    )


def not_accepted(refiner: Refiner, near: Closest, starts: list) -> Failure:
    """The goal reachable (``near`` reaches it), but no optimum kept the limits a quarter
    margin inside; not seen in any sweep, and stated rather than called unreachable."""
    ev = _closest_evidence(refiner, near, len(starts) + 1)
    return Failure(
        PLANNER_FAILED,
        f"planning failed: the goal is reachable within the limits (|q(T) - qf| ="
        f" {ev.distance:.3g} found), but no optimum from {ev.starts} starts kept"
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


def what_would_reach(
    maneuver: Maneuver, config: PlannerConfig, near: Closest, starts: list
) -> Reach:
    """Loosens the duration, then each limit binding at ``near``, alone: the smallest
    factor of :data:`LOOSER` (then 3 bisection steps) whose maneuver the feasibility
    problem reaches from ``near`` and the first two ``starts``."""
    par = config.parametrization

    def reachable(m: Maneuver) -> bool:
        ref = Refiner(par.zero_end, m, config.refine)
        return ref.closest([near.x, *starts[:2]]).residual <= config.refine.tolerance

    def smallest(make: Callable[[float], Maneuver | None]) -> Maneuver | None:
        below = 1.0
        for f in LOOSER:
            m = make(f)
            if m is not None and reachable(m):
                for _ in range(3):
                    mid = 0.5 * (below + f)
                    mm = make(mid)
                    if mm is not None and reachable(mm):
                        f, m = mid, mm
                    else:
                        below = mid
                return m
            below = f
        return None

    changes = []
    hit = smallest(lambda f: replace(maneuver, duration=maneuver.duration * f))
    if hit is not None:
        changes.append(("duration", hit.duration))
    for name in near.binding:
        hit = smallest(lambda f, name=name: _relaxed(maneuver, name, f))
        if hit is not None:
            changes.append((name, _limit_value(hit, name)))
    return Reach(tuple(changes), ("duration", *near.binding), LOOSER[-1])
