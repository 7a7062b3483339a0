"""What the streamer says to the drivers, per protocol (the part that differs)."""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod

import can

from hopper_fw.axes import AXES
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig
from hopper_fw.compiler.manifest import Manifest


class DriverLink(ABC):
    """Frames of one protocol, and how to read the drivers' heartbeats."""

    def __init__(self, config: BusConfig, manifest: Manifest) -> None:
        self.config = config
        self.manifest = manifest
        self.nodes = {a: config.axis(a).node for a in AXES}

    @abstractmethod
    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        """The frame carrying table entry ``value`` (LSB) of ``axis`` for ``tick``."""

    @abstractmethod
    def abort(self, axis: str, tick: int) -> list[can.Message]:
        """Zero setpoint (with the abort flag where the protocol has one)."""

    @abstractmethod
    def arm(self) -> list[can.Message]: ...

    def finish(self) -> list[can.Message]:
        """Frames after the last setpoint (none by default)."""
        return []

    def estop(self) -> list[can.Message]:
        return []

    @abstractmethod
    def heartbeat(self, msg: can.Message) -> tuple[str, str, str] | None:
        """(axis, 'ready' | 'armed' | 'fault' | 'other', detail) for a heartbeat, else None."""

    def position(self, msg: can.Message) -> tuple[str, float | int] | None:
        return None

    def receive_filters(self) -> list[dict]:
        """python-can filters for the frames the streamer reads (heartbeats, positions)."""
        return [
            {"can_id": cid, "can_mask": 0x7FF, "extended": False}
            for n in self.nodes.values()
            for cid in self._watched_ids(n)
        ]

    def _watched_ids(self, node: int) -> list[int]:
        return []

    def frames_per_tick(self) -> int:
        return len(AXES)

    def background_frames_per_second(self) -> float:
        """Heartbeats (10 Hz each) and position reports the drivers add (worst case)."""
        return len(AXES) * (10.0 + 100.0)

    def _axis_of_node(self, node: int) -> str | None:
        for a, n in self.nodes.items():
            if n == node:
                return a
        return None


class HopperLink(DriverLink):
    """The hopper protocol: setpoints in table LSB with tick, alive counter, flags, CRC-8."""

    # The alive counter of an axis' setpoints is its tick mod 16: frame k carries k & 0xF,
    # so every frame can be built before the run, and the abort frame that follows tick k
    # carries (k + 1) & 0xF like any next frame.

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        flags = (p.FLAG_FIRST if tick == 0 else 0) | (p.FLAG_LAST if last else 0)
        return p.encode_setpoint(self.nodes[axis], value, tick, tick & 0x0F, flags)

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        return [p.encode_setpoint(self.nodes[axis], 0, tick, tick & 0x0F, p.FLAG_ABORT)]

    def arm(self) -> list[can.Message]:
        return [p.encode_command(self.nodes[a], p.CMD_ARM) for a in AXES]

    def _watched_ids(self, node: int) -> list[int]:
        return [p.HEARTBEAT_BASE + node, p.POSITION_BASE + node]

    def heartbeat(self, msg):
        cid = msg.arbitration_id
        if not p.HEARTBEAT_BASE <= cid < p.HEARTBEAT_BASE + 64 or msg.is_extended_id:
            return None
        axis = self._axis_of_node(cid - p.HEARTBEAT_BASE)
        if axis is None:
            return None
        if not p.crc_ok(msg):
            return axis, "other", "heartbeat with a bad CRC"
        state, fault, rejected, _acc = p.decode_heartbeat(msg)
        name = p.STATES.get(state, str(state))
        if name == "fault" or fault:
            return (
                axis,
                "fault",
                f"state {name}, fault {p.FAULTS.get(fault, fault)}, {rejected} frames rejected",
            )
        if name in ("armed", "running"):
            return axis, "armed", name
        return axis, "ready" if name in ("idle", "done", "aborted") else "other", name

    def position(self, msg):
        cid = msg.arbitration_id
        if not p.POSITION_BASE <= cid < p.POSITION_BASE + 64 or not p.crc_ok(msg):
            return None
        axis = self._axis_of_node(cid - p.POSITION_BASE)
        return None if axis is None else (axis, p.decode_position(msg)[0])


class OdriveLink(DriverLink):
    """ODrive CANSimple: Set_Input_Vel in motor rev/s from the axis' gear ratio or lead."""

    def __init__(self, config: BusConfig, manifest: Manifest) -> None:
        super().__init__(config, manifest)
        self._scale = {}
        for a in AXES:
            ax = config.axis(a)
            self._scale[a] = p.motor_rev_per_s(a, manifest.axes[a].lsb, ax.gear_ratio, ax.lead)

    def rev_per_s(self, axis: str, value: int) -> float:
        return value * self._scale[axis]

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        return p.odrive_set_input_vel(self.nodes[axis], self.rev_per_s(axis, value), 0.0)

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        return [p.odrive_set_input_vel(self.nodes[axis], 0.0, 0.0)]

    def arm(self) -> list[can.Message]:
        return [p.odrive_set_axis_state(self.nodes[a], p.ODRIVE_CLOSED_LOOP) for a in AXES]

    def finish(self) -> list[can.Message]:
        return [p.odrive_set_axis_state(self.nodes[a], p.ODRIVE_IDLE) for a in AXES]

    def _watched_ids(self, node: int) -> list[int]:
        return [
            p.odrive_id(node, p.ODRIVE_HEARTBEAT),
            p.odrive_id(node, p.ODRIVE_ENCODER_ESTIMATES),
        ]

    def estop(self) -> list[can.Message]:
        return [p.odrive_estop(self.nodes[a]) for a in AXES]

    def heartbeat(self, msg):
        node, cmd = p.odrive_split(msg.arbitration_id)
        if cmd != p.ODRIVE_HEARTBEAT or len(msg.data) < 5:
            return None
        axis = self._axis_of_node(node)
        if axis is None:
            return None
        error, state = struct.unpack_from("<IB", bytes(msg.data))
        if error:
            return axis, "fault", f"axis error 0x{error:x}, state {state}"
        if state == p.ODRIVE_CLOSED_LOOP:
            return axis, "armed", "closed loop"
        return axis, "ready", f"state {state}"

    def position(self, msg):
        node, cmd = p.odrive_split(msg.arbitration_id)
        if cmd != p.ODRIVE_ENCODER_ESTIMATES or len(msg.data) != 8:
            return None
        axis = self._axis_of_node(node)
        return None if axis is None else (axis, struct.unpack("<ff", bytes(msg.data))[0])


def make_link(config: BusConfig, manifest: Manifest) -> DriverLink:
    return (HopperLink if config.protocol == "hopper" else OdriveLink)(config, manifest)
