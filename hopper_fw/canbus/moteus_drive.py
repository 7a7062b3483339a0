"""A simulated moteus controller (issue 23), for the far end of a CAN-FD bus.

It decodes the register writes it is sent with this project's own reading of the
register protocol (:mod:`hopper_fw.canbus.moteus`, not the moteus package): mode
(0x000; stopped clears a fault), command position (0x020), velocity (0x021) and
acceleration limit (0x029).  In position mode with the position NaN it runs velocity
control: each command held for one tick, its velocity reached at once or, with an
acceleration limit, ramped at it; the position is what that velocity integrates to
(rev).  Every read (0x1_ subframes) of a frame whose ID asks for a reply (0x8000) is
answered, each register at the resolution asked: mode, position, velocity, torque (0),
voltage (24 V), temperature (30 C), fault.  Its watchdog is moteus' own
(``servo.default_timeout_s``, 0.1 s): position mode with no command for that long goes
to mode timeout.  ``fault_after_ticks`` puts it in mode fault with code 33 (the gate
driver fault moteus_tool names).
"""

from __future__ import annotations

import math

import can

from hopper_fw.canbus import moteus as m
from hopper_fw.canbus.simulator import SimulatedDriver

FIXED = {m.TORQUE: 0.0, m.VOLTAGE: 24.0, m.TEMPERATURE: 30.0}
"""What the simulator reports for the registers it does not model."""


class MoteusDriver(SimulatedDriver):
    """A moteus controller at CAN id ``node``, for a host at id 0."""

    protocol = "moteus"
    default_watchdog = 0.1

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.mode = m.STOPPED
        self.fault = 0
        self.position = 0.0  # rev
        self.velocity = 0.0  # rev/s
        self.accel_limit: float | None = None
        self.commands: list[float] = []  # every velocity commanded in position mode, rev/s
        self.stops = 0

    @classmethod
    def receive_filters(cls, node: int) -> list[dict]:
        """Frames to ``node`` from any source, with a reply asked for or not."""
        return [
            {"can_id": 0x8000 | node, "can_mask": 0x1FFF807F, "extended": True},
            {"can_id": node, "can_mask": 0x7F, "extended": False},
        ]

    def send_heartbeat(self) -> None:
        return None  # a moteus answers queries only

    def housekeeping(self, now: float) -> None:
        if (
            self.watchdog is not None
            and self.mode == m.POSITION_MODE
            and self.last_setpoint_at is not None
            and now - self.last_setpoint_at > self.watchdog
        ):
            self.reject(f"watchdog: no command for {(now - self.last_setpoint_at) * 1e3:.1f} ms")
            self.mode, self.velocity, self.finished = m.TIMEOUT, 0.0, True

    def handle(self, msg: can.Message, now: float) -> None:
        source, dest, reply = m.split_id(msg.arbitration_id)
        if dest != self.node or msg.arbitration_id >> 16:
            return
        try:
            subframes = m.parse(bytes(msg.data))
        except ValueError as exc:
            self.reject(f"frame 0x{msg.arbitration_id:x}: {exc}")
            return
        writes = {reg: value for kind, reg, _t, value in subframes if kind == "write"}
        if m.MODE in writes:
            self._mode(int(writes[m.MODE]), writes, now)
        if reply:
            reads = [(reg, t) for kind, reg, t, _v in subframes if kind == "read"]
            self._reply(source, reads)

    def _mode(self, mode: int, writes: dict, now: float) -> None:
        if mode == m.STOPPED:
            self.mode, self.fault, self.velocity = m.STOPPED, 0, 0.0
            self.stops += 1
            self.finished = self.accepted > 0
            return
        if self.mode in (m.MODE_FAULT, m.TIMEOUT):
            return  # only a stop leaves fault or timeout
        if mode != m.POSITION_MODE:
            self.reject(f"mode {m.MODES.get(mode, mode)}: not simulated")
            return
        if not math.isnan(writes.get(m.COMMAND_POSITION, math.nan)):
            self.reject("a position command: only velocity control (position nan) is simulated")
            return
        self.mode = m.POSITION_MODE
        self.accel_limit = writes.get(m.COMMAND_ACCEL_LIMIT)
        target = float(writes.get(m.COMMAND_VELOCITY, 0.0))
        self.commands.append(target)
        self.accepted += 1
        self.last_setpoint_at = now
        self._tick(target)
        if self.fault_after_ticks is not None and self.accepted >= self.fault_after_ticks:
            self.reject(f"injected fault after {self.accepted} commands")
            self.mode, self.fault, self.velocity = m.MODE_FAULT, m.GATE_DRIVER_FAULT, 0.0
            # it waits in fault for the stop that clears it (--once ends there)

    def _tick(self, target: float) -> None:
        """One tick at the commanded velocity (ramped at the acceleration limit)."""
        v0, dt = self.velocity, self.period
        if self.accel_limit is None or math.isnan(self.accel_limit):
            self.velocity = target
            self.position += target * dt
            return
        step = max(-self.accel_limit * dt, min(self.accel_limit * dt, target - v0))
        self.velocity = v0 + step
        self.position += 0.5 * (v0 + self.velocity) * dt

    def _reply(self, source: int, reads: list[tuple[int, int]]) -> None:
        state = {m.MODE: self.mode, m.POSITION: self.position, m.VELOCITY: self.velocity,
                 m.FAULT: self.fault, **FIXED}  # fmt: skip
        values = [(reg, t, state.get(reg, 0)) for reg, t in reads]
        cid = m.arbitration_id(self.node, source, False)
        self._send(can.Message(arbitration_id=cid, is_extended_id=cid > 0x7FF, is_fd=True,
                               bitrate_switch=True, data=m.pad(m.reply(values))))  # fmt: skip

    def final_state(self) -> dict:
        return {
            "protocol": self.protocol,
            "node": self.node,
            "state": m.MODES.get(self.mode, str(self.mode)),
            "fault": self.fault,
            "accepted": self.accepted,
            "rejected": self.rejected,
            "stops": self.stops,
            "position_rev": self.position,
            "last_velocity": self.commands[-1] if self.commands else None,
            "rejections": self.rejections,
        }
