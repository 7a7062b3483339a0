"""A simulated MIT-mode motor (issue 23): Ben Katz's controller firmware as the AK series
runs it, for the far end of the bus.

It starts in rest mode (no torque).  ``ENTER_MOTOR_MODE`` turns the PD law on,
``EXIT_MOTOR_MODE`` off again, ``ZERO_POSITION`` (in rest mode only) makes the present
position 0.  In motor mode each command is decoded with the motor's ranges and held for
one tick, as every simulator here takes each setpoint (ideal delivery, not the frames'
receive times: the tests on python-can's virtual bus are not paced): the rotor, an
inertia of ``inertia`` kg m^2, runs t = kp (p_des - p) + kd (v_des - v) + t_ff,
saturated to [t_min, t_max] (exact per tick where the torque is within its range at
both ends of it, RK4 in 16 steps where it is not).  Its final state also says where
the last command holds it (``settled_position_rad``: SETTLE seconds more of it,
simulated).  In rest mode it stands (friction holds an unloaded rotor).  Every frame to
its id gets a reply on ``master_id``, as the firmware's: motor id and the position,
velocity and torque once the frame is applied, each at its nearest code.  It sends
nothing unasked (no heartbeat).
"""

from __future__ import annotations

import math

import can

from hopper_fw.canbus import mit
from hopper_fw.canbus.simulator import SimulatedDriver

SUBSTEPS = 16
DEFAULT_INERTIA = 0.002
"""kg m^2 at the output shaft: an AK80-6 with a light leg link."""
REPLY_FAULTS = ("silent", "range")
"""What ``fault_after_ticks`` does: the motor stops replying (a lost transceiver, a
brown-out), or its replies report the position at the end of its range."""
SETTLE = 1.0
"""Seconds of the last command after the stream, simulated for ``settled_position_rad``."""


def _matmul3(a: list, b: list) -> list:
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def _expm3(m: list) -> list:
    """The matrix exponential of a 3 x 3 matrix (lists), by scaling and squaring with a
    Taylor series of 20 terms: to rounding for the small norms of one tick (pure Python:
    a simulated drive does not load numpy)."""
    norm = max(sum(abs(x) for x in row) for row in m)
    squarings = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    a = [[x / 2.0**squarings for x in row] for row in m]
    out = [[float(i == j) for j in range(3)] for i in range(3)]
    term = [row[:] for row in out]
    for n in range(1, 21):
        term = [[x / n for x in row] for row in _matmul3(term, a)]
        out = [
            [o + t for o, t in zip(orow, trow, strict=True)]
            for orow, trow in zip(out, term, strict=True)
        ]
    for _ in range(squarings):
        out = _matmul3(out, out)
    return out


class MitMotor(SimulatedDriver):
    """An MIT-mode motor at motor id ``node`` with the ranges ``ranges``
    (:class:`~hopper_fw.canbus.mit.MitRanges`, default the AK80-6 V1.1's), replying on
    ``master_id``."""

    protocol = "mit"
    default_watchdog = None  # the firmware's CAN timeout is off unless configured

    def __init__(
        self,
        *args,
        ranges: mit.MitRanges | None = None,
        master_id: int = 0,
        inertia: float = DEFAULT_INERTIA,
        motor: str = "AK80-6 V1.1",
        reply_fault: str = "silent",
        **kw,
    ) -> None:
        super().__init__(*args, **kw)
        self.ranges = ranges or mit.PRESETS[motor]
        self.reply_fault = reply_fault
        self.faulted = False
        self.master_id = master_id
        self.inertia = inertia
        self.motor_mode = False
        self.p = 0.0  # rad, from the last zero
        self.v = 0.0  # rad/s
        self.torque = 0.0  # Nm, the last tick's
        self.command: dict[str, float] | None = None
        self.entered = 0
        self.was_running = False
        self._maps: dict = {}  # (kp, kd): the exact one-tick map

    @classmethod
    def receive_filters(cls, node: int) -> list[dict]:
        return [{"can_id": node, "can_mask": 0x7FF, "extended": False}]

    def send_heartbeat(self) -> None:
        return None  # the firmware sends only replies

    def housekeeping(self, now: float) -> None:
        if (
            self.watchdog is not None
            and self.motor_mode
            and self.last_setpoint_at is not None
            and now - self.last_setpoint_at > self.watchdog
        ):
            self.reject(f"watchdog: no command for {(now - self.last_setpoint_at) * 1e3:.1f} ms")
            self._leave()

    def handle(self, msg: can.Message, now: float) -> None:
        if msg.arbitration_id != self.node or msg.is_extended_id:
            return
        data = bytes(msg.data)
        if len(data) != 8:
            self.reject(f"a frame of {len(data)} bytes")
        elif data == mit.ENTER_MOTOR_MODE:
            self.motor_mode, self.command = True, None
            self.entered += 1
        elif data == mit.EXIT_MOTOR_MODE:
            self._leave()
        elif data == mit.ZERO_POSITION:
            if self.motor_mode:
                self.reject("zero position in motor mode")
            else:
                self.p = 0.0
        elif self.motor_mode:
            self.command = mit.unpack_command(data).values(self.ranges)
            self._step(self.command)
            self.accepted += 1
            self.last_setpoint_at = now
            self.was_running = True
            if self.fault_after_ticks is not None and self.accepted >= self.fault_after_ticks:
                if not self.faulted:
                    self.reject(
                        f"injected fault after {self.accepted} commands: {self.reply_fault}"
                    )
                self.faulted = True
        # a command in rest mode moves nothing; every frame is answered
        if not (self.faulted and self.reply_fault == "silent"):
            self._reply()

    def _leave(self) -> None:
        self.motor_mode, self.command, self.torque = False, None, 0.0
        self.v = 0.0  # it stands in rest mode
        self.finished = self.accepted > 0

    def _torque(self, c: dict[str, float], p: float, v: float) -> float:
        t = c["kp"] * (c["p"] - p) + c["kd"] * (c["v"] - v) + c["t"]
        return min(max(t, self.ranges.t_min), self.ranges.t_max)

    def _step(self, c: dict[str, float], ticks: int = 1) -> None:
        """``ticks`` ticks of the rotor under command ``c``: exact while the torque stays
        within its range at both ends of a tick (the law is linear there), RK4 otherwise."""
        phi, gamma = self._discrete(c["kp"], c["kd"])
        force = c["kp"] * c["p"] + c["kd"] * c["v"] + c["t"]  # Nm: the law's constant part
        lo, hi = self.ranges.t_min, self.ranges.t_max
        for _ in range(ticks):
            p, v = self.p, self.v
            start = force - c["kp"] * p - c["kd"] * v
            p1 = phi[0] * p + phi[1] * v + gamma[0] * force
            v1 = phi[2] * p + phi[3] * v + gamma[1] * force
            end = force - c["kp"] * p1 - c["kd"] * v1
            if lo < start < hi and lo < end < hi:
                self.p, self.v = p1, v1
            else:
                h = self.period / SUBSTEPS
                for _ in range(SUBSTEPS):
                    self._rk4(c, h)
        self.torque = self._torque(c, self.p, self.v)

    def _discrete(self, kp: float, kd: float) -> tuple[tuple[float, ...], tuple[float, float]]:
        """The exact one-tick map of the unsaturated law: (p, v) -> phi (p, v) + gamma f,
        f = kp p_des + kd v_des + t_ff (the matrix exponential, once per gain pair)."""
        key = (kp, kd)
        if key not in self._maps:
            j, dt = self.inertia, self.period
            e = _expm3([[0.0, dt, 0.0], [-kp / j * dt, -kd / j * dt, dt / j], [0.0, 0.0, 0.0]])
            self._maps[key] = ((e[0][0], e[0][1], e[1][0], e[1][1]), (e[0][2], e[1][2]))
        return self._maps[key]

    def settled_position(self) -> float:
        """Where the last command holds the rotor: SETTLE s more of it (rad; the rotor
        itself is left as it is)."""
        if not self.motor_mode or self.command is None:
            return self.p
        saved = self.p, self.v, self.torque
        self._step(self.command, round(SETTLE / self.period))
        out = self.p
        self.p, self.v, self.torque = saved
        return out

    def _rk4(self, c: dict[str, float], h: float) -> None:
        """One step of ``h`` s of the rotor under command ``c`` (Runge-Kutta-Nystrom)."""
        j, p, v = self.inertia, self.p, self.v
        a1 = self._torque(c, p, v) / j
        a2 = self._torque(c, p + 0.5 * h * v, v + 0.5 * h * a1) / j
        a3 = self._torque(c, p + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2) / j
        a4 = self._torque(c, p + h * (v + 0.5 * h * a2), v + h * a3) / j
        self.p = p + h * (v + h / 6.0 * (a1 + a2 + a3))
        self.v = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)

    def _reply(self) -> None:
        r = self.ranges

        def code(x: float, lo: float, hi: float, bits: int) -> int:
            # the nearest code; a value past the range reads as the range's end
            top = (1 << bits) - 1
            return min(max(round((x - lo) * top / (hi - lo)), 0), top)

        p = r.p_max if self.faulted and self.reply_fault == "range" else self.p
        reply = mit.Reply(
            self.node,
            code(p, r.p_min, r.p_max, mit.P_BITS),
            code(self.v, r.v_min, r.v_max, mit.V_BITS),
            code(self.torque, r.t_min, r.t_max, mit.I_BITS),
        )
        self._send(can.Message(arbitration_id=self.master_id, is_extended_id=False,
                               data=reply.pack()))  # fmt: skip

    def final_state(self) -> dict:
        return {
            "protocol": self.protocol,
            "node": self.node,
            "state": "motor mode" if self.motor_mode else "rest mode",
            "faulted": self.faulted,
            "entered": self.entered,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "position_rad": self.p,
            "settled_position_rad": self.settled_position(),
            "velocity_rad_s": self.v,
            "rejections": self.rejections,
        }
