"""What the planner returns: a solver's result, a planned maneuver, a failed one.

:class:`SolverResult` is every solver's outcome (after scipy.optimize);
:class:`PlanResult` a planned maneuver and how it was made (:class:`Origin`), a robust
one's record (:class:`Robust`);
:class:`Failure` a maneuver that could not be planned, with the evidence as data
(:class:`Evidence`, :class:`Reach`).  A :class:`~hopper_fw.errors.PlanningError`
carries its :class:`Failure` as ``.failure``: readers take the fields, never the text.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from hopper_fw.errors import PlanningError

if TYPE_CHECKING:
    from hopper_fw.model import Maneuver
    from hopper_fw.planner.config import PlannerConfig, RobustOptions
    from hopper_fw.planner.trajectory import Trajectory

UNREACHABLE = "unreachable"
"""Failure kind: no plan of the family within the limits reaches the goal."""
PLANNER_FAILED = "planner failed"
"""Failure kind: the planner made no plan that passed its checks (the goal may be reachable)."""
SWARM, CONTINUED, ALONE = "swarm", "continued", "alone"
"""How a plan was made (:attr:`Origin.how`)."""
LIMIT_NAMES = ("psi_rate", "l_rate", "l_max", "l_min")
"""The limits a closest point can bind (``l_range`` as its two ends), in report order."""
KKT, RESTARTS = "kkt", "restarts"
"""How a closest point is certified (:attr:`Certificate.how`)."""
CORNERS = ((1, 1), (1, -1), (-1, 1), (-1, -1))
"""The box's corners: signs of (delta I/m, delta d)."""


@dataclass(frozen=True)
class SolverResult:
    """Outcome of one solver run.

    ``x``: best decision vector, shape (D,), or (K, D) for a batch of K problems;
    ``fun``: objective at ``x``, float or shape (K,);
    ``nit``/``nfev``: iterations and objective evaluations (per candidate);
    ``history``: best objective after each iteration, shape (nit + 1,) or (nit + 1, K).
    """

    x: np.ndarray
    fun: float | np.ndarray
    success: bool
    message: str
    nit: int
    nfev: int
    history: np.ndarray | None = None


@dataclass(frozen=True)
class Extremum:
    """A local extreme of a limited quantity: name, tau, value, limit, excess (> 0: violated)."""

    name: str
    tau: float
    value: float
    limit: float
    excess: float


@dataclass(frozen=True)
class Origin:
    """How a plan was made.

    ``how``: :data:`SWARM` (the swarm, then the multi-start refinement),
    :data:`CONTINUED` (exact local solves warm-started from the optima of the grid
    points ``neighbours``, their indices) or :data:`ALONE` (a grid point the batch did
    not plan, planned on its own as :func:`~hopper_fw.planner.solve.plan` would: swarm
    and multi-start).
    """

    how: str = SWARM
    neighbours: tuple[int, ...] = ()


@dataclass(frozen=True)
class Robust:
    """A robust plan's record: its ``options``; ``box`` the half-widths (delta I/m m^2,
    delta d m); ``first_order`` |a| + |b| of the emitted plan (rad); ``corners`` theta(T)
    - theta_f re-simulated at the corners :data:`CORNERS` (rad, shape (4,));
    ``nominal_energy`` the nominal optimum's, ``energy`` this plan's."""

    options: RobustOptions
    box: tuple[float, float]
    first_order: float
    corners: tuple[float, float, float, float]
    nominal_energy: float
    energy: float

    @property
    def worst_corner(self) -> float:
        """max |theta(T) - theta_f| over the corners (rad)."""
        return max(abs(c) for c in self.corners)

    @property
    def energy_ratio(self) -> float:
        """Energy over the nominal optimum's (1 for a maneuver that stands still)."""
        return self.energy / self.nominal_energy if self.nominal_energy > 0.0 else 1.0

    def as_dict(self) -> dict:
        """The plan file's ``result.robust``."""
        o = self.options
        return {
            "box": {"inertia_ratio": self.box[0], "upper_leg_length": self.box[1]},
            "mode": o.mode,
            "tolerance": o.tolerance,
            "weight": o.weight,
            "first_order_miss": self.first_order,
            "corners": [list(c) for c in CORNERS],
            "corner_miss": list(self.corners),
            "worst_corner_miss": self.worst_corner,
            "nominal_energy": self.nominal_energy,
            "energy_ratio": self.energy_ratio,
        }

    def lines(self) -> list[str]:
        """Two lines of text for the CLI."""
        o = self.options
        how = (
            f"first order <= {math.degrees(o.tolerance):.3g} deg"
            if o.mode == "tolerance"
            else f"weight {o.weight:g}"
        )
        return [
            f"  robust          I/m +-{self.box[0]:.4g} m^2, d +-{self.box[1]:.4g} m ({how}):"
            f" energy {self.energy_ratio:.3f}x the nominal {self.nominal_energy:.6g}",
            f"  robust miss     first order {math.degrees(self.first_order):.4f} deg, at the"
            f" corners {math.degrees(self.worst_corner):.4f} deg (re-simulated)",
        ]


@dataclass(frozen=True)
class PlanResult:
    """A planned maneuver.

    ``x``: coefficients (a1, a2) of the family, shape (2 * size,);
    ``final``: q(T) of the emitted polynomials, shape (3,);
    ``swarm``: the PSO's result (with its best-cost history), None for a plan continued
    from its neighbours (no swarm ran);
    ``refinement``: the SLSQP result, None for the paper method;
    ``optima``: energies of the distinct local optima the refinement found;
    ``origin``: how the plan was made;
    ``robust``: a robust plan's record (:class:`Robust`), None for a nominal plan.
    """

    maneuver: Maneuver
    config: PlannerConfig
    trajectory: Trajectory
    x: np.ndarray
    success: bool
    message: str
    energy: float
    final: np.ndarray
    swarm: SolverResult | None
    refinement: SolverResult | None = None
    optima: tuple[float, ...] = ()
    origin: Origin = Origin()
    robust: Robust | None = None

    @property
    def terminal_error(self) -> float:
        """max |q(T) - qf| (rad or m)."""
        return float(np.max(np.abs(self.final - self.maneuver.goal.as_array())))

    @property
    def nfev(self) -> int:
        """Objective evaluations of the swarm and the refinement."""
        runs = (self.swarm, self.refinement)
        return sum(r.nfev for r in runs if r is not None)


@dataclass(frozen=True)
class Certificate:
    """Why a closest point is a local minimum of the goal residual within the limits.

    ``how``: :data:`KKT` (the residual's gradient balanced by the active limits, the
    multipliers of the right signs) or :data:`RESTARTS` (not certified stationary: the
    best of ``starts`` local minimisations); ``stationarity``: max |KKT residual| there,
    relative to the goal's gradient; ``tangent``: the dimension of the active
    constraints' tangent space (0: a vertex; None where only the first-order conditions
    were checked); ``curvature``: the least eigenvalue of the Lagrangian's Hessian on it
    (> 0: a strict local minimum; None at a vertex or where not computed); ``weights``:
    the goal components' multipliers (psi, l, theta), summing to 1; ``starts``: the
    starts minimised from (standing still included).
    """

    how: str
    stationarity: float | None
    curvature: float | None
    weights: tuple[float, float, float] | None
    starts: int
    tangent: int | None = None

    @property
    def strict(self) -> bool:
        """A strict local minimum: a vertex of the active constraints or positive
        curvature on their tangent space (second order), with the KKT conditions."""
        if self.how != KKT or self.tangent is None:
            return False
        return self.tangent == 0 or (self.curvature is not None and self.curvature > 1e-9)


@dataclass(frozen=True)
class Closest:
    """The closest the family gets to a goal within the limits.

    ``x``: where, coefficients (2 size,); ``residual``: max_i |q_i(T) - qf_i| there (rad
    or m); ``binding``: the limits binding there (a positive multiplier; without a
    certificate, the active ones); ``multipliers``: per binding limit, the residual's fall
    per unit the limit is loosened (SI), first order; ``certificate``: why it is a local
    minimum (None for a point that reaches the goal).
    """

    x: np.ndarray
    residual: float
    binding: tuple[str, ...] = ()
    multipliers: tuple[tuple[str, float], ...] = ()
    certificate: Certificate | None = None


@dataclass(frozen=True)
class Reach:
    """What would make an unreachable goal reachable, as the search found it, one change
    at a time.

    ``changes``: (what, value) pairs in SI, e.g. (("duration", 19.38), ("psi_rate",
    0.1938)), empty when nothing tried reached it; ``searched``: what was loosened (the
    duration, then each binding limit), each up to ``looser`` times.
    """

    changes: tuple[tuple[str, float], ...]
    searched: tuple[str, ...]
    looser: float

    def text(self) -> str:
        """e.g. 'reachable, as found, with duration 19.38 s or with psi_rate 0.1938 (one
        change at a time)'."""
        if self.changes:
            unit = {"duration": " s"}
            found = [f"{what} {value:.4g}{unit.get(what, '')}" for what, value in self.changes]
            return (
                "reachable, as found, with " + " or with ".join(found) + " (one change at a time)"
            )
        if self.searched == ("duration",):
            return "no limit binds there: the family itself cannot reach it (raise the degree)"
        return (
            f"no duration up to {self.looser:g}x and no single binding limit up to"
            f" {self.looser:g}x looser reached it"
        )


@dataclass(frozen=True)
class Evidence:
    """What the planner found where it stopped (SI: rad, m, s); None where not known.

    ``residual``: q(T) - qf there, (psi, l, theta); ``distance``: max |q(T) - qf| there;
    ``limits``: each limit's worst extreme there (empty without limits);
    ``binding``: the limits binding there, ``multipliers`` their multipliers (see
    :class:`Closest`); ``starts``: the starts the closest point was sought from
    (standing still included); ``certificate``: why it is a local minimum;
    ``violation``: (limit, t in s, excess) of the worst limit an emitted plan crosses;
    ``reach``: what would reach the goal (None where not searched); ``x``: the closest
    point's coefficients, shape (2 size,) (a library's gap regions search from it).
    """

    residual: tuple[float, float, float] | None = None
    distance: float | None = None
    limits: tuple[Extremum, ...] = ()
    binding: tuple[str, ...] = ()
    starts: int | None = None
    violation: tuple[str, float, float] | None = None
    reach: Reach | None = None
    multipliers: tuple[tuple[str, float], ...] = ()
    certificate: Certificate | None = None
    x: np.ndarray | None = field(default=None, compare=False, repr=False)

    def closest(self) -> Closest | None:
        """The closest point these are the evidence of (None where not recorded)."""
        if self.x is None or self.distance is None:
            return None
        return Closest(self.x, self.distance, self.binding, self.multipliers, self.certificate)


@dataclass(frozen=True)
class GapRegion:
    """A connected set of a library's unreachable grid points (grid neighbours along one
    axis), with one search of what would reach it.

    ``indices``: its grid points, ascending; ``closest``: (least, largest) closest
    max |q(T) - qf| over them (rad or m); ``binding``: the limits binding at any of them;
    ``nearest``: the point of least closest distance, where ``reach`` was searched (what
    would reach that point, one change at a time).
    """

    indices: tuple[int, ...]
    closest: tuple[float, float]
    binding: tuple[str, ...]
    nearest: int
    reach: Reach | None

    def text(self, point_of) -> str:
        """The region as one line, e.g. '12 unreachable points, goal.psi 0 to 0.1745,
        goal.theta -0.2094 to -0.0698; closest |q(T) - qf| 0.0037 to 0.083; binding l_max,
        psi_rate; at its nearest point 10: reachable, as found, with duration 0.5071 s ...'
        (``point_of(k)``: grid point k's values, key -> SI)."""
        values = [point_of(k) for k in self.indices]
        spans = []
        for key in values[0]:
            lo, hi = min(v[key] for v in values), max(v[key] for v in values)
            spans.append(f"{key} {lo:.4g}" + ("" if lo == hi else f" to {hi:.4g}"))
        lo, hi = self.closest
        n = len(self.indices)
        reach = "not searched" if self.reach is None else self.reach.text()
        return (
            f"{n} unreachable point{'s' if n != 1 else ''}, {', '.join(spans)}; closest"
            f" |q(T) - qf| {lo:.3g}" + ("" if lo == hi else f" to {hi:.3g}") + "; binding"
            f" {', '.join(self.binding) or 'none'}; at its nearest point {self.nearest}: {reach}"
        )


@dataclass(frozen=True)
class Failure:
    """A maneuver the planner could not plan.

    ``kind``: :data:`UNREACHABLE` or :data:`PLANNER_FAILED`; ``message``: the one-line
    reason; ``evidence``: what the planner found; ``index``: the maneuver's position
    in a batch or grid (None for a single plan); ``point``: its grid point's values,
    key -> SI (None outside a library).
    """

    kind: str
    message: str
    evidence: Evidence
    index: int | None = None
    point: dict[str, float] | None = None

    @property
    def line(self) -> str:
        """The message as the user reads it: after ``maneuver INDEX: `` in a batch."""
        return self.message if self.index is None else f"maneuver {self.index}: {self.message}"

    def error(self) -> PlanningError:
        """The :class:`PlanningError` (exit 3) that carries this failure."""
        return PlanningError(self.line, self)
