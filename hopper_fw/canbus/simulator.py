"""A motor-driver simulator for the far end of the bus (``hopper-fw sim-driver``).

It behaves like a driver: heartbeats, arming, zero-order-hold integration
of the setpoints it accepts into a position, the protocol's checks (CRC,
alive counter, tick sequence; a corrupt or out-of-order frame is rejected,
counted, and faults the driver), a watchdog (no setpoint for
``watchdog_periods`` periods while running: fault and stop) and position
reports.  :meth:`SimulatedDriver.run` is the template: one receive loop
that hands frames to :meth:`handle` and calls :meth:`housekeeping`.
"""

from __future__ import annotations

import struct
import threading
import time
from abc import ABC, abstractmethod

import can

from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.port import open_port

MAX_REJECTIONS_KEPT = 20


class SimulatedDriver(ABC):
    """One simulated driver on ``bus`` at ``node``; ``rate_hz`` sets the watchdog period."""

    protocol = ""

    def __init__(
        self,
        bus: can.BusABC,
        node: int,
        rate_hz: float = 1000.0,
        heartbeat_period: float = 0.1,
        watchdog_periods: float = 3.0,
        fault_after_ticks: int | None = None,
        position_every: int = 100,
    ) -> None:
        self.bus = bus
        self.node = node
        self.period = 1.0 / rate_hz
        self.heartbeat_period = heartbeat_period
        self.watchdog = watchdog_periods * self.period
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
        port = open_port(self.bus, wait=min(max(self.watchdog, 0.001), 0.02))
        try:
            return self._serve(port, stop, once, timeout)
        finally:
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

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except (can.CanError, OSError):
            pass  # a driver keeps running when its own frames cannot go out

    def reject(self, why: str) -> None:
        self.rejected += 1
        if len(self.rejections) < MAX_REJECTIONS_KEPT:
            self.rejections.append(why)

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
        self.position += sp.value  # zero-order hold: the value is applied for one tick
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
            self.state == p.STATE["running"]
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
    """An ODrive (CANSimple) axis: integrates Set_Input_Vel (rev/s) into a position (rev)."""

    protocol = "odrive"

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.axis_state = p.ODRIVE_IDLE
        self.axis_error = 0
        self.position = 0.0
        self.vel = 0.0
        self.was_running = False

    def send_heartbeat(self) -> None:
        self._send(p.odrive_heartbeat(self.node, self.axis_error, self.axis_state))

    def send_position(self) -> None:
        self._send(p.odrive_encoder_estimates(self.node, self.position, self.vel))

    def _error(self, code: int, why: str) -> None:
        self.reject(why)
        self.axis_error |= code
        self.axis_state = p.ODRIVE_IDLE
        self.vel = 0.0
        self.finished = True
        self.send_position()
        self.send_heartbeat()

    def handle(self, msg: can.Message, now: float) -> None:
        node, cmd = p.odrive_split(msg.arbitration_id)
        if node != self.node or msg.is_extended_id:
            return
        if cmd == p.ODRIVE_SET_AXIS_STATE and len(msg.data) >= 4:
            (state,) = struct.unpack_from("<I", bytes(msg.data))
            if state == p.ODRIVE_CLOSED_LOOP and not self.axis_error:
                self.axis_state = state
                self.finished = False
            elif state == p.ODRIVE_IDLE:
                self.axis_state = state
                self.vel = 0.0
                self.finished = self.was_running
                self.send_position()
            self.send_heartbeat()
        elif cmd == p.ODRIVE_ESTOP:
            self._error(p.ODRIVE_ERROR_ESTOP, "estop")
        elif cmd == p.ODRIVE_SET_INPUT_VEL:
            if len(msg.data) != 8:
                self.reject(f"Set_Input_Vel of {len(msg.data)} bytes")
                return
            if self.axis_state != p.ODRIVE_CLOSED_LOOP:
                self.reject("Set_Input_Vel while not in closed loop")
                return
            vel, _torque = struct.unpack("<ff", bytes(msg.data))
            self.vel = vel
            self.position += vel * self.period  # zero-order hold over one tick
            self.accepted += 1
            self.was_running = True
            self.last_setpoint_at = now
            if self.fault_after_ticks is not None and self.accepted >= self.fault_after_ticks:
                self._error(p.ODRIVE_ERROR_INJECTED, "injected fault")
            elif self.accepted % self.position_every == 0:
                self.send_position()

    def housekeeping(self, now: float) -> None:
        if (
            self.axis_state == p.ODRIVE_CLOSED_LOOP
            and self.last_setpoint_at is not None
            and now - self.last_setpoint_at > self.watchdog
        ):
            self._error(
                p.ODRIVE_ERROR_WATCHDOG,
                f"watchdog: no setpoint for {(now - self.last_setpoint_at) * 1e3:.1f} ms",
            )

    def final_state(self) -> dict:
        return {
            "protocol": self.protocol,
            "node": self.node,
            "state": "closed_loop" if self.axis_state == p.ODRIVE_CLOSED_LOOP else "idle",
            "axis_error": self.axis_error,
            "fault": "none" if not self.axis_error else "error",
            "accepted": self.accepted,
            "rejected": self.rejected,
            "position_rev": self.position,
            "last_setpoint": self.vel,
            "rejections": self.rejections,
        }


def make_driver(protocol: str, bus: can.BusABC, node: int, **kw) -> SimulatedDriver:
    return {"hopper": HopperDriver, "odrive": OdriveDriver}[protocol](bus, node, **kw)


def driver_filters(protocol: str, node: int) -> list[dict]:
    """python-can receive filters for the frames a driver at ``node`` listens to, so the
    kernel drops the rest (on a bench CPU the other axis' setpoints would cost a wake-up each)."""
    if protocol == "odrive":
        return [{"can_id": node << 5, "can_mask": 0x7E0, "extended": False}]
    return [
        {"can_id": p.SETPOINT_BASE + node, "can_mask": 0x7FF, "extended": False},
        {"can_id": p.COMMAND_BASE + node, "can_mask": 0x7FF, "extended": False},
    ]
