"""The flight-phase model of a one-legged hopper (Yang 2017, eqs. 1-3).

A body of inertia ``I`` carries a leg of mass ``m`` concentrated at the foot,
at distance ``l + d`` from the hip.  The configuration is
``q = (psi, l, theta)``: leg angle relative to the body (rad), leg extension
(m), body angle (rad).  With zero angular momentum (eq. 2)::

    theta_dot = -k(l) * psi_dot,    k(l) = m (l + d)^2 / (I + m (l + d)^2)

and the controls are the motor velocities ``u = (psi_dot, l_dot)`` (eq. 3).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hopper_fw.errors import InputError

STATE_NAMES = ("psi", "l", "theta")
PHYSICAL = (1e-6, 1e6)
"""Range of the robot's inertia (kg m^2), leg mass (kg) and upper leg length (m): beyond
it the planner's matrices become singular or its floats overflow."""
DURATION = (1e-3, 1e6)
"""Range of a maneuver's duration (s)."""
STATE_MAX = 1e6
"""Largest |psi| (rad), |l| (m) and |theta| (rad) of a start or goal."""


def _check_finite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"expected a number, got {value!r}", name) from None
    if not math.isfinite(value):
        raise InputError(f"must be finite, got {value!r}", name)
    return value


def coupling(s, inertia, mass):
    """k = m s^2 / (I + m s^2) of eq. 2, for s = l + d (m), body inertia I (kg m^2) and
    leg mass m (kg); any shapes that broadcast (the planner passes whole swarms)."""
    ms2 = mass * (s * s)
    return ms2 / (inertia + ms2)


def coupling_slope(s, inertia, mass):
    """dk/dl = 2 I m s / (I + m s^2)^2 (1/m), same arguments as :func:`coupling`."""
    den = inertia + mass * (s * s)
    return 2.0 * inertia * mass * s / (den * den)


@dataclass(frozen=True)
class Robot:
    """Mass geometry: body inertia (kg m^2), leg mass (kg), upper leg length d (m)."""

    body_inertia: float
    leg_mass: float
    upper_leg_length: float

    def __post_init__(self) -> None:
        for name in ("body_inertia", "leg_mass", "upper_leg_length"):
            value = _check_finite(name, getattr(self, name))
            if not PHYSICAL[0] <= value <= PHYSICAL[1]:  # kg m^2, kg, m
                raise InputError(
                    f"must be > 0 and in [{PHYSICAL[0]:g}, {PHYSICAL[1]:g}], got {value!r}", name
                )
            object.__setattr__(self, name, value)

    def k(self, l):
        """Coupling k(l) in [0, 1) of eq. 2; ``l`` any array shape (m)."""
        return coupling(np.asarray(l) + self.upper_leg_length, self.body_inertia, self.leg_mass)

    def dk(self, l):
        """dk/dl (1/m), same shape as ``l``."""
        return coupling_slope(
            np.asarray(l) + self.upper_leg_length, self.body_inertia, self.leg_mass
        )

    def B(self, q) -> np.ndarray:
        """Input matrix B(q) of eq. 3, shape (3, 2), so that q_dot = B(q) u."""
        return np.array([[1.0, 0.0], [0.0, 1.0], [-float(self.k(q[1])), 0.0]])

    def as_dict(self) -> dict:
        return {
            "body_inertia": self.body_inertia,
            "leg_mass": self.leg_mass,
            "upper_leg_length": self.upper_leg_length,
        }


@dataclass(frozen=True)
class State:
    """A configuration q = (psi rad, l m, theta rad)."""

    psi: float = 0.0
    l: float = 0.0
    theta: float = 0.0

    def __post_init__(self) -> None:
        for name in STATE_NAMES:
            value = _check_finite(name, getattr(self, name))
            if abs(value) > STATE_MAX:
                raise InputError(f"must be within +-{STATE_MAX:g}, got {value!r}", name)
            object.__setattr__(self, name, value)

    def as_array(self) -> np.ndarray:
        """Shape (3,)."""
        return np.array([self.psi, self.l, self.theta])

    def as_dict(self) -> dict:
        return {"psi": self.psi, "l": self.l, "theta": self.theta}

    @classmethod
    def from_array(cls, q) -> State:
        return cls(float(q[0]), float(q[1]), float(q[2]))


@dataclass(frozen=True)
class Limits:
    """Optional limits: |u1| <= psi_rate (rad/s), |u2| <= l_rate (m/s), l in l_range (m)."""

    psi_rate: float | None = None
    l_rate: float | None = None
    l_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("psi_rate", "l_rate"):
            value = getattr(self, name)
            if value is not None:
                value = _check_finite(name, value)
                if value <= 0.0:
                    raise InputError(f"must be > 0, got {value!r}", name)
                object.__setattr__(self, name, value)
        if self.l_range is not None:
            lo, hi = (_check_finite("l_range", v) for v in self.l_range)
            if not lo < hi:
                raise InputError(f"lower bound must be below upper, got [{lo}, {hi}]", "l_range")
            object.__setattr__(self, "l_range", (lo, hi))

    @property
    def any(self) -> bool:
        return self.psi_rate is not None or self.l_rate is not None or self.l_range is not None

    def as_dict(self) -> dict:
        return {
            "psi_rate": self.psi_rate,
            "l_rate": self.l_rate,
            "l_range": None if self.l_range is None else list(self.l_range),
        }


@dataclass(frozen=True)
class Maneuver:
    """Drive the robot from ``start`` to ``goal`` in ``duration`` seconds."""

    robot: Robot
    duration: float
    start: State
    goal: State
    limits: Limits = Limits()

    def __post_init__(self) -> None:
        duration = _check_finite("duration", self.duration)
        if not DURATION[0] <= duration <= DURATION[1]:
            raise InputError(
                f"must be > 0 and in [{DURATION[0]:g}, {DURATION[1]:g}] s, got {duration!r}",
                "duration",
            )
        object.__setattr__(self, "duration", duration)
        d = self.robot.upper_leg_length
        for which in ("start", "goal"):
            if getattr(self, which).l <= -d:
                raise InputError(f"leg length l + d must stay > 0 (d = {d})", f"{which}.l")
        rng = self.limits.l_range
        if rng is not None:
            if rng[0] <= -d:
                raise InputError(f"lower bound must exceed -upper_leg_length = {-d}", "l_range")
            for which in ("start", "goal"):
                l = getattr(self, which).l
                if not rng[0] <= l <= rng[1]:
                    raise InputError(
                        f"{which}.l = {l} lies outside l_range [{rng[0]}, {rng[1]}]", "l_range"
                    )


def simulate(
    robot: Robot,
    control: Callable[[float], np.ndarray],
    duration: float,
    q0,
    *,
    t_eval=None,
    rtol: float = 1e-12,
    atol: float = 1e-14,
    max_step: float = np.inf,
):
    """Reference simulation of eq. 3 with :func:`scipy.integrate.solve_ivp`.

    ``control(t)`` returns u = (psi_dot rad/s, l_dot m/s), shape (2,).  ``max_step``
    (s) keeps the step control from striding over a control whose early samples
    happen to be tiny (three steps across a whole maneuver were seen).
    Returns the ``solve_ivp`` result; ``y[:, -1]`` is q(duration), shape (3,).
    """

    from scipy.integrate import solve_ivp  # here: the streamer reads profiles without scipy

    def rhs(t, q):
        u = control(t)
        return (u[0], u[1], -robot.k(q[1]) * u[0])

    return solve_ivp(
        rhs,
        (0.0, duration),
        np.asarray(q0, dtype=float),
        method="DOP853",
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
        max_step=max_step,
    )


def zoh_final_state(robot, start, u1: np.ndarray, u2: np.ndarray, dt: float) -> np.ndarray:
    """q(T) when u1, u2 (SI, shape (N,)) are each held for dt (exact per tick up to ~1e-16)."""
    l_start = start[1] + np.concatenate([[0.0], np.cumsum(u2 * dt)])[:-1]
    x, w = np.polynomial.legendre.leggauss(4)
    frac = 0.5 * (x + 1.0) * dt  # nodes inside a tick
    l_nodes = l_start[:, None] + u2[:, None] * frac[None, :]
    k_int = (robot.k(l_nodes) @ (0.5 * w)) * dt  # integral of k(l) over each tick
    return np.array(
        [start[0] + np.sum(u1) * dt, start[1] + np.sum(u2) * dt, start[2] - np.sum(k_int * u1)]
    )
