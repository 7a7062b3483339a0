"""A velocity loop for the simulated drivers: what a real drive does with a velocity
setpoint, instead of following it at once (issue 22, "a driver that lags").

Velocities and positions are in the drive's own units (hopper: table LSB and LSB
ticks; odrive: rev/s and rev; cia402: its velocity unit and increments), time in s.

* ``first-order``: dv/dt = w (v_cmd - v), w = 2 pi ``bandwidth_hz``, the acceleration
  limited to ``max_accel``.  Unsaturated, each sub-step is exact (the exponential).
* ``pi``: a PI velocity controller on a motor inertia, dv/dt = kp (v_cmd - v) +
  ki integral(v_cmd - v), with kp = 2 w and ki = w^2 (a critically damped pole pair at
  w, so the PI's zero makes the step response overshoot, as a real drive's does), the
  acceleration (torque / inertia) saturated at ``max_accel`` with the integrator held
  while it saturates (anti-windup).  Its integrator drives the integral of the
  velocity error to zero: once settled, the position catches up with the commands'.

Both integrate the position from the velocity the loop reached, not from the
commands; the position reported is that, in whole encoder counts when
``encoder_counts`` says how many make one unit of position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hopper_fw.checks import real, whole
from hopper_fw.errors import InputError

LOOP_KINDS = ("first-order", "pi")
MAX_STEP = 0.05
"""Largest w h of one sub-step of the PI loop (its explicit integration)."""


@dataclass(frozen=True)
class LoopSettings:
    """How a simulated drive follows its velocity setpoint: ``bandwidth_hz`` None is
    ideal tracking (the setpoint at once, the default); ``max_accel`` in the drive's
    velocity unit per second (None: unlimited); ``encoder_counts`` per unit of position
    (None: the position as it is)."""

    bandwidth_hz: float | None = None
    max_accel: float | None = None
    encoder_counts: int | None = None
    kind: str = "first-order"

    def __post_init__(self) -> None:
        if self.bandwidth_hz is not None:
            real("loop_bandwidth", self.bandwidth_hz, 0.0, 1e6, open_low=True)
        if self.max_accel is not None:
            real("max_accel", self.max_accel, 0.0, 1e300, open_low=True)
        if self.encoder_counts is not None:
            whole("encoder_counts", self.encoder_counts, 1, 2**31 - 1)
        if self.kind not in LOOP_KINDS:
            raise InputError(f"expected one of {', '.join(LOOP_KINDS)}, got {self.kind!r}", "kind")

    @property
    def ideal(self) -> bool:
        """No loop, no limit, no encoder: the setpoint at once, the position exact."""
        return self.bandwidth_hz is None and self.max_accel is None and self.encoder_counts is None


class VelocityLoop:
    """The loop's state: velocity ``v`` and position ``x``, advanced by :meth:`step`."""

    def __init__(self, settings: LoopSettings) -> None:
        self.settings = settings
        self.v = 0.0
        self.x = 0.0
        self._integral = 0.0  # of the velocity error (pi)

    def step(self, v_cmd: float, dt: float) -> None:
        """Holds the command ``v_cmd`` for ``dt`` s (zero-order hold)."""
        s = self.settings
        if s.bandwidth_hz is None:  # no loop: the setpoint at once, or a ramp at max_accel
            self._ramp(v_cmd, dt)
        elif s.kind == "first-order":
            self._first_order(v_cmd, dt, 2.0 * math.pi * s.bandwidth_hz)
        else:
            self._pi(v_cmd, dt, 2.0 * math.pi * s.bandwidth_hz)

    def reported(self) -> float:
        """The position as the drive reports it: in whole encoder counts, if set."""
        n = self.settings.encoder_counts
        return self.x if n is None else math.floor(self.x * n + 0.5) / n

    def _ramp(self, v_cmd: float, dt: float) -> None:
        amax = self.settings.max_accel
        if amax is None:
            self.x += v_cmd * dt
            self.v = v_cmd
            return
        t = min(dt, abs(v_cmd - self.v) / amax)  # ramping, then at the command
        dv = math.copysign(amax * t, v_cmd - self.v)
        self.x += (self.v + dv / 2.0) * t + v_cmd * (dt - t)
        self.v = v_cmd if t < dt else self.v + dv

    def _first_order(self, v_cmd: float, dt: float, w: float) -> None:
        amax = self.settings.max_accel
        e = v_cmd - self.v
        if amax is None or abs(w * e) <= amax:  # never saturates on this tick: exact
            decay = math.exp(-w * dt)
            self.x += v_cmd * dt - e * (1.0 - decay) / w
            self.v = v_cmd - e * decay
            return
        t = min(dt, (abs(e) - amax / w) / amax)  # at max_accel until w |e| = amax
        dv = math.copysign(amax * t, e)
        self.x += (self.v + dv / 2.0) * t
        self.v += dv
        if t < dt:
            self._first_order(v_cmd, dt - t, w)

    def _pi(self, v_cmd: float, dt: float, w: float) -> None:
        amax = self.settings.max_accel
        n = max(1, math.ceil(w * dt / MAX_STEP))
        h = dt / n
        kp, ki = 2.0 * w, w * w
        for _ in range(n):
            a = kp * (v_cmd - self.v) + ki * self._integral
            held = amax is not None and abs(a) > amax
            if held:
                a = math.copysign(amax, a)  # saturated: the integrator holds
            step = (self.v + a * h / 2.0) * h  # the position's, and the error's, same rule
            if not held:
                self._integral += v_cmd * h - step
            self.x += step
            self.v += a * h
