"""The planner's configuration: plain frozen dataclasses, checked where they are made.

The profile reader builds them, the plan file records them, the solvers
(:mod:`.pso`, :mod:`.refine`, :mod:`.solve`) take them as input.  This module
imports no numerics (the basis and numpy only inside the properties of
:class:`Parametrization` that need them), so reading a profile does not load the
planner.  Each bound is stated once, here; a bad value raises
:class:`~hopper_fw.errors.InputError` whose ``key`` names the field.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

from hopper_fw.checks import real as _real
from hopper_fw.checks import whole as _whole
from hopper_fw.errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from hopper_fw.planner.basis import ZeroEndBasis

MAX_DEGREE = 11
"""Highest total degree of a control polynomial (monomial coefficients cancel beyond)."""
BASES = ("knots", "legendre")
METHODS = ("refined", "paper")
MAX_SEGMENTS = 64


@dataclass(frozen=True)
class Parametrization:
    """How a decision vector becomes the two controls.

    ``basis="knots"`` (the paper): decision = control values at the
    ``segments - 1`` interior knots tau_j = j / segments (the end knots are
    fixed to 0); ``basis="legendre"``: decision = the coefficients ``a``.
    ``segments``: None is 5 for knots (the paper's) and must be None for
    legendre; ``degree``: total degree of each control; ``smooth_ends``: du/dt
    is zero at both ends too.
    """

    basis: str = "knots"
    segments: int | None = None
    degree: int = 5
    smooth_ends: bool = False

    def __post_init__(self) -> None:
        if self.basis not in BASES:
            raise InputError(f"expected one of {', '.join(BASES)}, got {self.basis!r}", "basis")
        if not isinstance(self.smooth_ends, bool):
            raise InputError(f"expected true or false, got {self.smooth_ends!r}", "smooth_ends")
        low = 4 if self.smooth_ends else 2
        if (
            isinstance(self.degree, bool)
            or not isinstance(self.degree, int)
            or not low <= self.degree <= MAX_DEGREE
        ):
            ends = "smooth_ends needs" if self.smooth_ends else "zero ends need"
            raise InputError(
                f"{ends} {low} <= degree <= {MAX_DEGREE}, got {self.degree!r}", "degree"
            )
        if self.basis == "legendre":
            if self.segments is not None:
                raise InputError("applies only to basis: knots", "segments")
            return
        if self.segments is None:
            object.__setattr__(self, "segments", 5)
        _whole("segments", self.segments, 2, MAX_SEGMENTS)
        if self.degree > self.segments:
            raise InputError(
                f"must be <= segments ({self.segments}) to fit through the knots,"
                f" got {self.degree}",
                "degree",
            )

    @property
    def size(self) -> int:
        """Coefficients per control in the zero-end family (loads the basis)."""
        return self.zero_end.size

    @property
    def dim(self) -> int:
        """Decision variables per control."""
        return self.segments - 1 if self.basis == "knots" else self.size

    @property
    def mode(self) -> str:
        if self.basis == "legendre":
            return "direct"
        return "interpolating" if self.size == self.segments - 1 else "least-squares"

    @cached_property
    def zero_end(self) -> ZeroEndBasis:
        from hopper_fw.planner.basis import ZeroEndBasis

        return ZeroEndBasis(self.degree, self.smooth_ends)

    @cached_property
    def decode(self) -> np.ndarray:
        """M, shape (size, dim): coefficients a = M @ x for a decision x of one control."""
        import numpy as np

        if self.basis == "legendre":
            return np.eye(self.size)
        knots = np.arange(1, self.segments) / self.segments
        a = self.zero_end.values(knots)  # (segments - 1, size)
        if a.shape[0] == a.shape[1]:
            return np.linalg.solve(a, np.eye(a.shape[0]))
        return np.linalg.pinv(a)

    @cached_property
    def block_decode(self) -> np.ndarray:
        """diag(M, M), shape (2 size, 2 dim): coefficients z = (a1, a2) of both controls
        from a decision vector of both."""
        import numpy as np

        m = self.decode
        z = np.zeros_like(m)
        return np.block([[m, z], [z, m]])

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PSOOptions:
    """The swarm's settings; the defaults are the paper's.

    ``inertia``: w at the first and the last iteration (linear in between);
    ``bounds``: range of every decision variable; a position leaving it takes
    the boundary value; ``velocity_clamp``: max |v| per variable, the same
    rule applies (None: 20 % of the bounds' width, the paper gives no value).
    """

    particles: int = 15
    iterations: int = 600
    c1: float = 1.49
    c2: float = 1.49
    inertia: tuple[float, float] = (0.9, 0.4)
    bounds: tuple[float, float] = (-1.0, 1.0)
    velocity_clamp: float | None = None
    seed: int = 1

    def __post_init__(self) -> None:
        _whole("particles", self.particles, 2, 100_000)
        _whole("iterations", self.iterations, 1, 10**7)
        _whole("seed", self.seed, 0, 2**63 - 1)
        for name in ("c1", "c2"):
            _real(name, getattr(self, name), 0.0, 4.0)
        if len(self.inertia) != 2:
            raise InputError(f"expected [first, last], got {list(self.inertia)}", "inertia")
        for w in self.inertia:
            _real("inertia", w, 0.0, 1.5)
        lo, hi = (_real("bounds", b, -1e6, 1e6) for b in self.bounds)
        if not hi - lo >= 1e-9:
            raise InputError(
                f"lower must be below upper (by 1e-9 at least), got [{lo}, {hi}]", "bounds"
            )
        if self.velocity_clamp is not None:
            _real("velocity_clamp", self.velocity_clamp, 0.0, open_low=True)

    @property
    def vmax(self) -> float:
        """The velocity clamp in effect (given, or 20 % of the bounds' width)."""
        if self.velocity_clamp is not None:
            return self.velocity_clamp
        return 0.2 * (self.bounds[1] - self.bounds[0])

    def as_dict(self) -> dict:
        return {
            "particles": self.particles,
            "iterations": self.iterations,
            "c1": self.c1,
            "c2": self.c2,
            "inertia": list(self.inertia),
            "bounds": list(self.bounds),
            "velocity_clamp": self.velocity_clamp,  # as given (None: the default rule)
            "vmax": self.vmax,  # the clamp in effect
            "seed": self.seed,
        }


@dataclass(frozen=True)
class RefineOptions:
    """Settings of the exact refinement: starts, SLSQP iterations, goal tolerance (SI),
    grid points of the limits, and how many of the best distinct optima on the grid
    are solved again with the exact limits."""

    starts: int = 12
    maxiter: int = 300
    tolerance: float = 1e-11
    grid: int = 33
    exact_starts: int = 3

    def __post_init__(self) -> None:
        _whole("starts", self.starts, 1, 200)
        _whole("maxiter", self.maxiter, 1, 100_000)
        _real("tolerance", self.tolerance, 0.0, 1e-3, open_low=True)
        _whole("grid", self.grid, 3, 1001)
        _whole("exact_starts", self.exact_starts, 1, 1000)


ROBUST_TOLERANCE = math.radians(0.01)
"""Default bound on a robust plan's first-order worst-case theta(T) miss (rad): 0.01 deg.
The second-order term it leaves is about 0.02 deg for the paper's box (I/m 10 %, d 1 cm),
which then misses by 0.032 deg at worst at its corners (re-simulated), within 0.05 deg."""
ROBUST_KEYS = ("inertia_ratio", "upper_leg_length")
"""What a robust plan's box spans: I/m (m^2) and d (m)."""


@dataclass(frozen=True)
class RobustOptions:
    """A robust plan: the box of robots it must hold for and how it holds.

    ``inertia_ratio``: +-delta of I/m (m^2), or a fraction of I/m where ``relative``
    names it; ``upper_leg_length``: +-delta of d (m), likewise.  The first-order miss
    of theta(T) over the box is |dtheta/dr| dr + |dtheta/dd| dd (rad); ``tolerance``
    bounds it (rad), or instead ``weight`` adds weight * (a^2 + b^2) to the energy,
    a = dtheta/dr dr, b = dtheta/dd dd (energy units per rad^2).  Neither: the
    tolerance :data:`ROBUST_TOLERANCE`.
    """

    inertia_ratio: float = 0.0
    upper_leg_length: float = 0.0
    relative: tuple[str, ...] = ()
    tolerance: float | None = None
    weight: float | None = None

    def __post_init__(self) -> None:
        for key in self.relative:
            if key not in ROBUST_KEYS:
                raise InputError(f"expected one of {', '.join(ROBUST_KEYS)}, got {key!r}", key)
        for key in ROBUST_KEYS:
            high = 0.99 if key in self.relative else math.inf
            _real(key, getattr(self, key), 0.0, high)
        if self.inertia_ratio == 0.0 and self.upper_leg_length == 0.0:
            raise InputError("a box of no width: give inertia_ratio or upper_leg_length > 0")
        if self.tolerance is not None and self.weight is not None:
            raise InputError("give tolerance or weight, not both", "weight")
        if self.weight is not None:
            _real("weight", self.weight, 0.0, open_low=True)
        else:
            if self.tolerance is None:
                object.__setattr__(self, "tolerance", ROBUST_TOLERANCE)
            _real("tolerance", self.tolerance, 0.0, 0.1)

    @property
    def mode(self) -> str:
        """``"tolerance"`` or ``"weight"``."""
        return "weight" if self.weight is not None else "tolerance"

    def box(self, ratio: float, d: float) -> tuple[float, float]:
        """The half-widths (delta I/m in m^2, delta d in m) for a robot of I/m ``ratio``
        (m^2) and upper leg length ``d`` (m); InputError where the box reaches zero."""
        out = []
        for key, value in zip(ROBUST_KEYS, (ratio, d), strict=True):
            width = getattr(self, key) * (value if key in self.relative else 1.0)
            if width >= value:
                raise InputError(f"{width:g} reaches past zero from {value:g}", key)
            out.append(width)
        return out[0], out[1]

    def as_dict(self) -> dict:
        return {
            "inertia_ratio": self.inertia_ratio,
            "upper_leg_length": self.upper_leg_length,
            "relative": list(self.relative),
            "mode": self.mode,
            "tolerance": self.tolerance,
            "weight": self.weight,
        }


@dataclass(frozen=True)
class PlannerConfig:
    """How to plan: method, parametrisation, swarm, penalty mu of eq. 9, refinement,
    Gauss-Legendre nodes of the swarm's objective, and the box a robust plan holds for
    (None: a nominal plan)."""

    method: str = "refined"
    parametrization: Parametrization = field(default_factory=Parametrization)
    pso: PSOOptions = field(default_factory=PSOOptions)
    penalty: float = 1.0e4
    refine: RefineOptions = field(default_factory=RefineOptions)
    nodes: int = 32
    robust: RobustOptions | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"expected one of {', '.join(METHODS)}, got {self.method!r}", "method")
        if self.robust is not None and self.method != "refined":
            raise InputError("a robust plan needs method: refined", "robust")
        _real("penalty", self.penalty, 0.0, open_low=True)
        _whole("nodes", self.nodes, 4, 1024)
