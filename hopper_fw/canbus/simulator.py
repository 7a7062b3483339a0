"""A motor-driver simulator for the far end of the bus (``hopper-fw sim-driver``).

It behaves like a driver: heartbeats, arming, zero-order-hold integration
of the setpoints it accepts into a position, the protocol's checks (CRC,
alive counter, tick sequence; a corrupt or out-of-order frame is rejected,
counted, and faults the driver), a watchdog (``watchdog_timeout`` seconds
without a setpoint while running: fault and stop) and position reports.
:meth:`SimulatedDriver.run` is the template: one receive loop that hands
frames to :meth:`handle` and calls :meth:`housekeeping`.

The ODrive simulator is an ODrive of firmware 0.6.x as it comes out of the box:
idle, in position control (Set_Input_Vel moves it only once
Set_Controller_Mode selects velocity control), frames checked against the
lengths of ODrive's DBC, 0.6.x error codes, and a watchdog that is off unless
configured, fed by any valid frame, as ``axis.config.watchdog_timeout``.
"""

from __future__ import annotations

import struct
import threading
import time
from abc import ABC, abstractmethod

import can

from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.loop import LoopSettings, VelocityLoop
from hopper_fw.canbus.port import open_port
from hopper_fw.canbus.registry import lookup

MAX_REJECTIONS_KEPT = 20


PROTOCOL_DEFAULT = "default"
"""``watchdog_timeout`` for the protocol's own default."""


class SimulatedDriver(ABC):
    """One simulated driver on ``bus`` at ``node``; ``rate_hz``: the setpoint rate (each
    accepted setpoint is held for 1 / rate_hz s); ``watchdog_timeout`` (s, None: off);
    ``loop``: how its motor follows the setpoint (:class:`~hopper_fw.canbus.loop.
    LoopSettings`; None or ideal: at once, the position the integral of the commands)."""

    protocol = ""
    default_watchdog: float | None = None

    def __init__(
        self,
        bus: can.BusABC,
        node: int,
        rate_hz: float = 1000.0,
        heartbeat_period: float = 0.1,
        watchdog_timeout: float | None | str = PROTOCOL_DEFAULT,
        fault_after_ticks: int | None = None,
        position_every: int = 100,
        loop: LoopSettings | None = None,
    ) -> None:
        self.bus = bus
        settings = loop or LoopSettings()
        self.loop = None if settings.ideal else VelocityLoop(settings)
        self.node = node
        self.period = 1.0 / rate_hz
        self.heartbeat_period = heartbeat_period
        self.watchdog = (
            self.default_watchdog if watchdog_timeout == PROTOCOL_DEFAULT else watchdog_timeout
        )
        self.fault_after_ticks = fault_after_ticks
        self.position_every = position_every
        self.accepted = 0
        self.rejected = 0
        self.rejections: list[str] = []
        self.last_setpoint_at: float | None = None
        self.finished = False  # the stream ended (done, aborted, fault, or disarmed)
        self.bus_errors = 0
        self._next_heartbeat = 0.0

    # --- the template ---------------------------------------------------------
    def run(
        self, stop: threading.Event | None = None, once: bool = False, timeout: float | None = None
    ) -> dict:
        """Serves the bus until ``stop`` is set, ``timeout`` passes or, with ``once``, the
        stream has ended; returns :meth:`final_state`.

        The driver's clock is the frames' receive timestamps (python-can's
        ``Message.timestamp``, the kernel's CLOCK_REALTIME stamp on SocketCAN), read
        from the system clock only when nothing arrives: a frame costs one receive
        call, so on a shared CPU the simulator leaves the sender alone.
        """
        port = open_port(self.bus, wait=min(max(self.watchdog or 0.02, 0.001), 0.02))
        self._port = port  # its frames go out through it too: one send() each on SocketCAN
        try:
            return self._serve(port, stop, once, timeout)
        finally:
            self._port = None
            port.close()

    def _serve(self, port, stop, once, timeout) -> dict:
        now = start = time.time()
        ended_at = None
        while True:
            if stop is not None and stop.is_set():
                break
            if timeout is not None and now - start > timeout:
                break
            if once and self.finished:
                ended_at = ended_at or now
                if now - ended_at > 0.05:  # let the last heartbeat and report go out
                    break
            if now >= self._next_heartbeat:
                self.send_heartbeat()
                self._next_heartbeat = now + self.heartbeat_period
            self.housekeeping(now)
            try:
                msg = port.recv(max(0.0, min(self._next_heartbeat - now, 0.02)))
            except (can.CanError, OSError) as exc:  # e.g. the interface went down
                self.bus_errors += 1
                if self.bus_errors == 1:
                    self.reject(f"bus error: {exc}")
                time.sleep(0.01)
                now = time.time()
                continue
            if msg is None:
                now = time.time()
            else:
                now = msg.timestamp or time.time()
                if not msg.is_error_frame and not msg.is_remote_frame:
                    self.handle(msg, now)
        return self.final_state()

    _port = None

    def _send(self, msg: can.Message) -> None:
        try:
            if self._port is not None:
                self._port.send(self._port.prepare(msg))
            else:  # not running (a test that drives handle() itself)
                self.bus.send(msg)
        except (can.CanError, OSError):
            pass  # a driver keeps running when its own frames cannot go out

    def reject(self, why: str) -> None:
        self.rejected += 1
        if len(self.rejections) < MAX_REJECTIONS_KEPT:
            self.rejections.append(why)

    @classmethod
    @abstractmethod
    def receive_filters(cls, node: int) -> list[dict]:
        """python-can filters for the frames a driver at ``node`` reads."""

    @abstractmethod
    def handle(self, msg: can.Message, now: float) -> None: ...

    @abstractmethod
    def housekeeping(self, now: float) -> None: ...

    @abstractmethod
    def send_heartbeat(self) -> None: ...

    @abstractmethod
    def final_state(self) -> dict: ...


class HopperDriver(SimulatedDriver):
    """The hopper protocol's driver: integer position = sum of accepted setpoints (LSB * ticks)."""

    protocol = "hopper"
    default_watchdog = 0.1
    """s: survives the stalls of tens of milliseconds of a host that is not real-time."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.state = p.STATE["idle"]
        self.fault = p.FAULT["none"]
        self.position = 0
        self.value = 0
        self.tick: int | None = None
        self.alive: int | None = None
        self.first_tick: int | None = None
        self._hb_alive = 0
        self._pos_alive = 0

    @classmethod
    def receive_filters(cls, node: int) -> list[dict]:
        return [
            {"can_id": p.SETPOINT_BASE + node, "can_mask": 0x7FF, "extended": False},
            {"can_id": p.COMMAND_BASE + node, "can_mask": 0x7FF, "extended": False},
        ]

    def send_heartbeat(self) -> None:
        self._send(
            p.encode_heartbeat(
                self.node, self.state, self.fault, self.rejected, self.accepted, self._hb_alive
            )
        )
        self._hb_alive = (self._hb_alive + 1) & 0x0F

    def send_position(self) -> None:
        self._send(p.encode_position(self.node, self.position, self.tick or 0, self._pos_alive))
        self._pos_alive = (self._pos_alive + 1) & 0x0F

    def _set(self, state: str, fault: str | None = None) -> None:
        self.state = p.STATE[state]
        if fault is not None and self.fault == p.FAULT["none"]:
            self.fault = p.FAULT[fault]
        if state in ("fault", "done", "aborted"):
            self.value = 0
            self.finished = True
            self.send_position()
        self.send_heartbeat()

    def _fault(self, kind: str, why: str) -> None:
        self.reject(why)
        if self.state != p.STATE["fault"]:
            self._set("fault", kind)

    def handle(self, msg: can.Message, now: float) -> None:
        cid = msg.arbitration_id
        if msg.is_extended_id:
            return
        if cid == p.COMMAND_BASE + self.node:
            if not p.crc_ok(msg):
                self._fault("crc", "command with a bad CRC")
            elif msg.data[0] == p.CMD_ARM and self.state in (
                p.STATE["idle"],
                p.STATE["done"],
                p.STATE["aborted"],
            ):
                self.tick = self.alive = None
                self.finished = False
                self._set("armed")
            elif msg.data[0] == p.CMD_DISARM:
                self._set("idle")
            return
        if cid != p.SETPOINT_BASE + self.node:
            return
        if len(msg.data) != 8:
            self._fault("length", f"setpoint of {len(msg.data)} bytes")
            return
        if not p.crc_ok(msg):
            self._fault("crc", f"setpoint with a bad CRC (0x{msg.data[7]:02x})")
            return
        sp = p.decode_setpoint(msg)
        if sp.flags & p.FLAG_ABORT:
            if self.state in (p.STATE["armed"], p.STATE["running"]):
                self._set("aborted")
            self.value = 0
            return
        if self.state == p.STATE["fault"]:
            self.reject(f"tick {sp.tick} while faulted")
            return
        if self.state not in (p.STATE["armed"], p.STATE["running"]):
            self._fault("not_armed", f"tick {sp.tick} while {p.STATES[self.state]}")
            return
        if self.state == p.STATE["armed"]:
            if not sp.flags & p.FLAG_FIRST or sp.tick != 0:
                self._fault("sequence", f"stream started at tick {sp.tick} without first flag")
                return
            self.first_tick = sp.tick
            self.state = p.STATE["running"]
        else:
            if sp.tick != (self.tick + 1) & 0xFFFF:
                self._fault("sequence", f"tick {sp.tick} after {self.tick}")
                return
            if sp.alive != (self.alive + 1) & 0x0F:
                self._fault("alive", f"alive {sp.alive} after {self.alive} at tick {sp.tick}")
                return
        self.tick, self.alive = sp.tick, sp.alive
        self.value = sp.value
        if self.loop is None:
            self.position += sp.value  # zero-order hold: the value is applied for one tick
        else:  # what the loop did with it, in whole LSB ticks
            self.loop.step(sp.value, self.period)
            self.position = round(self.loop.x / self.period)
        self.accepted += 1
        self.last_setpoint_at = now
        if self.fault_after_ticks is not None and self.accepted >= self.fault_after_ticks:
            self._set("fault", "injected")
            return
        if sp.flags & p.FLAG_LAST:
            self._set("done")
        elif self.accepted % self.position_every == 0:
            self.send_position()

    def housekeeping(self, now: float) -> None:
        if (
            self.watchdog is not None
            and self.state == p.STATE["running"]
            and self.last_setpoint_at is not None
            and now - self.last_setpoint_at > self.watchdog
        ):
            self.reject(f"watchdog: no setpoint for {(now - self.last_setpoint_at) * 1e3:.1f} ms")
            self._set("fault", "watchdog")

    def final_state(self) -> dict:
        return {
            "protocol": self.protocol,
            "node": self.node,
            "state": p.STATES[self.state],
            "fault": p.FAULTS[self.fault],
            "accepted": self.accepted,
            "rejected": self.rejected,
            "position": self.position,
            "last_setpoint": self.value,
            "last_tick": self.tick,
            "rejections": self.rejections,
        }


class OdriveDriver(SimulatedDriver):
    """An ODrive axis of firmware 0.6.x (CANSimple): integrates the Set_Input_Vel it
    obeys (rev/s) into a position (rev).

    ``vel_ramp_rate`` (rev/s^2) is ``controller.config.vel_ramp_rate``, used in the
    VEL_RAMP input mode (ODrive's default is 1).  Set_Input_Vel moves the axis only in
    closed loop with velocity control; otherwise it is ignored, as on the drive, and
    counted in ``ignored``.
    """

    protocol = "odrive"
    default_watchdog = None  # axis.config.enable_watchdog is off by default

    CONTROL_MODES = {0: "voltage", 1: "torque", 2: "velocity", 3: "position"}

    def __init__(self, *args, vel_ramp_rate: float = 1.0, **kw) -> None:
        super().__init__(*args, **kw)
        self.axis_state = p.ODRIVE_IDLE
        self.axis_error = 0
        self.control_mode = p.ODRIVE_POSITION_CONTROL
        self.input_mode = p.ODRIVE_PASSTHROUGH
        self.vel_ramp_rate = vel_ramp_rate
        self.position = 0.0
        self.input_vel = 0.0
        self.vel = 0.0
        self._ramped = 0.0  # Input_Vel after vel_ramp
        self.ignored = 0
        self.errors: list[str] = []
        self.was_running = False
        self.last_frame_at: float | None = None

    @classmethod
    def receive_filters(cls, node: int) -> list[dict]:
        return [{"can_id": node << 5, "can_mask": 0x7E0, "extended": False}]  # its commands

    def send_heartbeat(self) -> None:
        self._send(
            p.odrive_heartbeat(self.node, self.axis_error, self.axis_state, trajectory_done=True)
        )

    def send_position(self) -> None:
        self._send(p.odrive_encoder_estimates(self.node, self.position, self.vel))

    def _error(self, code: int, why: str) -> None:
        """The drive's own error (not a refused frame): latched until Clear_Errors."""
        if len(self.errors) < MAX_REJECTIONS_KEPT:
            self.errors.append(f"{p.odrive_error_text(code)}: {why}")
        self.axis_error |= code
        self._idle()

    def _idle(self) -> None:
        self.axis_state = p.ODRIVE_IDLE
        self.vel = self.input_vel = self._ramped = 0.0
        self.finished = self.was_running
        self.send_position()
        self.send_heartbeat()

    def handle(self, msg: can.Message, now: float) -> None:
        node, cmd = p.odrive_split(msg.arbitration_id)
        if node != self.node or msg.is_extended_id or cmd not in p.ODRIVE_LENGTH:
            return
        if cmd in (p.ODRIVE_HEARTBEAT, p.ODRIVE_ENCODER_ESTIMATES):
            return  # the drive's own messages
        if len(msg.data) != p.ODRIVE_LENGTH[cmd]:
            self.reject(
                f"command 0x{cmd:02x} of {len(msg.data)} bytes (the DBC has {p.ODRIVE_LENGTH[cmd]})"
            )
            return
        self.last_frame_at = now  # any valid frame feeds the watchdog
        data = bytes(msg.data)
        if cmd == p.ODRIVE_CLEAR_ERRORS:
            self.axis_error = 0
            self.send_heartbeat()
        elif cmd == p.ODRIVE_SET_CONTROLLER_MODE:
            control, inp = struct.unpack("<II", data)
            if control not in self.CONTROL_MODES or inp > 8:
                self.reject(f"Set_Controller_Mode {control}, {inp}: no such mode")
                return
            self.control_mode, self.input_mode = control, inp
        elif cmd == p.ODRIVE_SET_AXIS_STATE:
            self._set_axis_state(struct.unpack_from("<I", data)[0])
        elif cmd == p.ODRIVE_ESTOP:
            self._error(p.ODRIVE_ERROR["ESTOP_REQUESTED"], "estop")
        elif cmd == p.ODRIVE_SET_INPUT_VEL:
            self._input_vel(*struct.unpack("<ff", data))

    def _set_axis_state(self, state: int) -> None:
        if state == p.ODRIVE_CLOSED_LOOP:
            if self.axis_error:  # the request fails; the error stays until cleared
                self.reject(f"closed loop refused: axis error 0x{self.axis_error:x}")
            else:
                self.axis_state = state
                self.finished = False
        elif state == p.ODRIVE_IDLE:
            self._idle()
            return
        else:
            self.reject(f"axis state {state} is not simulated")
        self.send_heartbeat()

    def _input_vel(self, vel: float, _torque_ff: float) -> None:
        self.input_vel = vel
        if (
            self.axis_state != p.ODRIVE_CLOSED_LOOP
            or self.control_mode != p.ODRIVE_VELOCITY_CONTROL
        ):
            self.ignored += 1  # stored, but it moves nothing
            return
        if self.input_mode == p.ODRIVE_VEL_RAMP:
            step = self.vel_ramp_rate * self.period
            self._ramped += min(max(vel - self._ramped, -step), step)
        else:
            self._ramped = vel
        if self.loop is None:
            self.vel = self._ramped
            self.position += self.vel * self.period  # zero-order hold over one tick
        else:  # the velocity loop's estimate, in whole counts if the encoder has them
            self.loop.step(self._ramped, self.period)
            self.vel, self.position = self.loop.v, self.loop.reported()
        self.accepted += 1
        self.was_running = True
        self.last_setpoint_at = self.last_frame_at
        if self.fault_after_ticks is not None and self.accepted >= self.fault_after_ticks:
            self._error(p.ODRIVE_ERROR["MOTOR_OVER_TEMP"], "injected fault")
        elif self.accepted % self.position_every == 0:
            self.send_position()

    def housekeeping(self, now: float) -> None:
        if (
            self.watchdog is not None
            and self.axis_state == p.ODRIVE_CLOSED_LOOP
            and self.last_frame_at is not None
            and now - self.last_frame_at > self.watchdog
        ):
            self._error(
                p.ODRIVE_ERROR["WATCHDOG_TIMER_EXPIRED"],
                f"watchdog: no frame for {(now - self.last_frame_at) * 1e3:.1f} ms",
            )

    def final_state(self) -> dict:
        return {
            "protocol": self.protocol,
            "node": self.node,
            "state": "closed_loop" if self.axis_state == p.ODRIVE_CLOSED_LOOP else "idle",
            "control_mode": self.CONTROL_MODES[self.control_mode],
            "axis_error": self.axis_error,
            "fault": "none" if not self.axis_error else p.odrive_error_text(self.axis_error),
            "accepted": self.accepted,
            "ignored": self.ignored,
            "rejected": self.rejected,
            "position_rev": self.position,
            "last_setpoint": self.vel,
            "rejections": self.rejections,
            "errors": self.errors,
        }


def make_driver(protocol: str, bus: can.BusABC, node: int, **kw) -> SimulatedDriver:
    """A simulated driver of ``protocol`` at ``node``, its class named by the registry."""
    return lookup(protocol).load("driver")(bus, node, **kw)


def driver_filters(protocol: str, node: int) -> list[dict]:
    """python-can receive filters for the frames a driver at ``node`` listens to, so the
    kernel drops the rest (on a bench CPU the other axis' setpoints would cost a wake-up each)."""
    return lookup(protocol).load("driver_filters")(node)
