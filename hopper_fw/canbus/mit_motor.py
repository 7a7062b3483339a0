"""A simulated MIT-mode motor (issue 23): Ben Katz's controller firmware as the AK series
runs it, for the far end of the bus.

It starts in rest mode (no torque).  ``ENTER_MOTOR_MODE`` turns the PD law on,
``EXIT_MOTOR_MODE`` off again, ``ZERO_POSITION`` (in rest mode only) makes the present
position 0.  In motor mode each command is decoded with the motor's ranges and held for
one tick: the rotor, an inertia of ``inertia`` kg m^2, runs t = kp (p_des - p) +
kd (v_des - v) + t_ff, saturated to [t_min, t_max] (RK4, 16 steps per tick).  Every frame
to its id gets a reply on ``master_id``, as the firmware's: motor id, position, velocity
and torque, each at its nearest code.  It sends nothing unasked (no heartbeat).
"""

from __future__ import annotations

import can

from hopper_fw.canbus import mit
from hopper_fw.canbus.simulator import SimulatedDriver

SUBSTEPS = 16
DEFAULT_INERTIA = 0.002
"""kg m^2 at the output shaft: an AK80-6 with a light leg link."""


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
        **kw,
    ) -> None:
        super().__init__(*args, **kw)
        self.ranges = ranges or mit.PRESETS["AK80-6 V1.1"]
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
        # a command in rest mode moves nothing; every frame is answered
        self._reply()

    def _leave(self) -> None:
        self.motor_mode, self.command, self.torque = False, None, 0.0
        self.finished = self.accepted > 0

    def _torque(self, c: dict[str, float], p: float, v: float) -> float:
        t = c["kp"] * (c["p"] - p) + c["kd"] * (c["v"] - v) + c["t"]
        return min(max(t, self.ranges.t_min), self.ranges.t_max)

    def _step(self, c: dict[str, float]) -> None:
        """One tick of the rotor under command ``c`` (RK4)."""
        h = self.period / SUBSTEPS
        j = self.inertia
        p, v = self.p, self.v
        for _ in range(SUBSTEPS):
            a1 = self._torque(c, p, v) / j
            a2 = self._torque(c, p + 0.5 * h * v, v + 0.5 * h * a1) / j
            a3 = self._torque(c, p + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2) / j
            a4 = self._torque(c, p + h * (v + 0.5 * h * a2), v + h * a3) / j
            p += h * (v + h / 6.0 * (a1 + a2 + a3))
            v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        self.p, self.v = p, v
        self.torque = self._torque(c, p, v)

    def _reply(self) -> None:
        r = self.ranges

        def code(x: float, lo: float, hi: float, bits: int) -> int:
            # the firmware reports a value past its range at the range's end
            return mit.nearest_code(min(max(x, lo), hi), lo, hi, bits)

        reply = mit.Reply(
            self.node,
            code(self.p, r.p_min, r.p_max, mit.P_BITS),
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
            "entered": self.entered,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "position_rad": self.p,
            "velocity_rad_s": self.v,
            "rejections": self.rejections,
        }
