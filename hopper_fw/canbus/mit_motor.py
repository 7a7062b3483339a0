"""A simulated MIT-mode motor (issue 23): Ben Katz's controller firmware as the AK series
runs it, for the far end of the bus.

It starts in rest mode (no torque).  ``ENTER_MOTOR_MODE`` turns the PD law on,
``EXIT_MOTOR_MODE`` off again, ``ZERO_POSITION`` (in rest mode only) makes the present
position 0.  In motor mode each command is decoded with the motor's ranges and held for
one tick, as every simulator here takes each setpoint (ideal delivery, not the frames'
receive times: the tests on python-can's virtual bus are not paced): the rotor, an
inertia of ``inertia`` kg m^2, runs t = kp (p_des - p) + kd (v_des - v) + t_ff,
saturated to [t_min, t_max] (RK4, 16 steps per tick).  Its final state also says where
the last command holds it (``settled_position_rad``: SETTLE seconds more of it,
simulated).  In rest mode it stands (friction holds an unloaded rotor).  Every frame to
its id gets a reply on ``master_id``, as the firmware's: motor id and the position,
velocity and torque once the frame is applied, each at its nearest code.  It sends
nothing unasked (no heartbeat).
"""

from __future__ import annotations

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
        """``ticks`` ticks of the rotor under command ``c``."""
        h = self.period / SUBSTEPS
        for _ in range(ticks * SUBSTEPS):
            self._rk4(c, h)
        self.torque = self._torque(c, self.p, self.v)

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
            # the firmware reports a value past its range at the range's end
            return mit.nearest_code(min(max(x, lo), hi), lo, hi, bits)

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
