"""Frame layouts of the two driver protocols, as pure encode/decode functions.

**hopper** (11-bit IDs, classic 8-byte frames, little-endian)::

    setpoint  0x100 + node  host -> driver  int32 value (table LSB) | uint16 tick |
                                            alive (4 bit) + flags (first, last, abort) | CRC-8
    command   0x0C0 + node  host -> driver  uint8 command | 5 x 0 | alive | CRC-8
    heartbeat 0x700 + node  driver -> host  uint8 state | uint8 fault | uint16 rejected |
                                            uint16 accepted | alive | CRC-8
    position  0x180 + node  driver -> host  int32 sum of applied setpoints (LSB * ticks) |
                                            uint16 tick | alive | CRC-8

The CRC is CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) over the
11-bit frame ID as two little-endian bytes followed by data bytes 0..6, in
the spirit of AUTOSAR end-to-end protection; the 4-bit alive counter
advances by one per frame of a kind.

**odrive** (ODrive CANSimple): ID = node << 5 | command; Set_Axis_State
(0x07, uint32), Set_Input_Vel (0x0D, float32 rev/s + float32 torque
feed-forward), Heartbeat (0x01: uint32 axis error, uint8 axis state, ...),
Estop (0x02), Get_Encoder_Estimates (0x09: float32 pos rev, float32 vel rev/s).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import can

SETPOINT_BASE = 0x100
POSITION_BASE = 0x180
COMMAND_BASE = 0x0C0
HEARTBEAT_BASE = 0x700

FLAG_FIRST = 0x10
FLAG_LAST = 0x20
FLAG_ABORT = 0x40

CMD_ARM = 1
CMD_DISARM = 2
CMD_CLEAR = 3

STATES = {0: "idle", 1: "armed", 2: "running", 3: "done", 4: "fault", 5: "aborted"}
STATE = {v: k for k, v in STATES.items()}
FAULTS = {
    0: "none",
    1: "crc",
    2: "sequence",
    3: "alive",
    4: "watchdog",
    5: "injected",
    6: "not_armed",
    7: "length",
}
FAULT = {v: k for k, v in FAULTS.items()}

ODRIVE_HEARTBEAT = 0x01
ODRIVE_ESTOP = 0x02
ODRIVE_SET_AXIS_STATE = 0x07
ODRIVE_ENCODER_ESTIMATES = 0x09
ODRIVE_SET_INPUT_VEL = 0x0D
ODRIVE_IDLE = 1
ODRIVE_CLOSED_LOOP = 8
ODRIVE_ERROR_WATCHDOG = 0x800
ODRIVE_ERROR_ESTOP = 0x4000
ODRIVE_ERROR_INJECTED = 0x1


def _crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


_CRC8 = _crc8_table()


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, final xor 0xFF, no reflection."""
    crc = 0xFF
    for b in data:
        crc = _CRC8[crc ^ b]
    return crc ^ 0xFF


def frame_crc(can_id: int, data7: bytes) -> int:
    """The hopper CRC of a frame: over the ID (2 bytes, little-endian) and data bytes 0..6."""
    return crc8_j1850(can_id.to_bytes(2, "little") + data7)


def _sealed(can_id: int, data7: bytes) -> can.Message:
    return can.Message(
        arbitration_id=can_id, is_extended_id=False, data=data7 + bytes([frame_crc(can_id, data7)])
    )


def crc_ok(msg: can.Message) -> bool:
    return len(msg.data) == 8 and frame_crc(msg.arbitration_id, bytes(msg.data[:7])) == msg.data[7]


@dataclass(frozen=True)
class Setpoint:
    value: int
    tick: int
    alive: int
    flags: int


def encode_setpoint(node: int, value: int, tick: int, alive: int, flags: int = 0) -> can.Message:
    """A hopper setpoint frame; ``value`` in table LSB (int32), ``tick`` mod 2^16."""
    data7 = struct.pack("<iHB", value, tick & 0xFFFF, (alive & 0x0F) | (flags & 0xF0))
    return _sealed(SETPOINT_BASE + node, data7)


def decode_setpoint(msg: can.Message) -> Setpoint:
    value, tick, b6 = struct.unpack_from("<iHB", bytes(msg.data))
    return Setpoint(value, tick, b6 & 0x0F, b6 & 0xF0)


def encode_command(node: int, command: int, alive: int = 0) -> can.Message:
    return _sealed(COMMAND_BASE + node, bytes([command, 0, 0, 0, 0, 0, alive & 0x0F]))


def encode_heartbeat(
    node: int, state: int, fault: int, rejected: int, accepted: int, alive: int
) -> can.Message:
    data7 = struct.pack("<BBHHB", state, fault, rejected & 0xFFFF, accepted & 0xFFFF, alive & 0x0F)
    return _sealed(HEARTBEAT_BASE + node, data7)


def decode_heartbeat(msg: can.Message) -> tuple[int, int, int, int]:
    """(state, fault, rejected, accepted)."""
    state, fault, rejected, accepted, _alive = struct.unpack_from("<BBHHB", bytes(msg.data))
    return state, fault, rejected, accepted


def encode_position(node: int, position: int, tick: int, alive: int) -> can.Message:
    data7 = struct.pack("<iHB", position, tick & 0xFFFF, alive & 0x0F)
    return _sealed(POSITION_BASE + node, data7)


def decode_position(msg: can.Message) -> tuple[int, int]:
    position, tick, _alive = struct.unpack_from("<iHB", bytes(msg.data))
    return position, tick


# --- ODrive CANSimple -----------------------------------------------------------


def odrive_id(node: int, command: int) -> int:
    return (node << 5) | command


def odrive_split(can_id: int) -> tuple[int, int]:
    return can_id >> 5, can_id & 0x1F


def odrive_set_axis_state(node: int, state: int) -> can.Message:
    return can.Message(
        arbitration_id=odrive_id(node, ODRIVE_SET_AXIS_STATE),
        is_extended_id=False,
        data=struct.pack("<I", state),
    )


def odrive_set_input_vel(node: int, vel: float, torque_ff: float = 0.0) -> can.Message:
    return can.Message(
        arbitration_id=odrive_id(node, ODRIVE_SET_INPUT_VEL),
        is_extended_id=False,
        data=struct.pack("<ff", vel, torque_ff),
    )


def odrive_estop(node: int) -> can.Message:
    return can.Message(arbitration_id=odrive_id(node, ODRIVE_ESTOP), is_extended_id=False, data=b"")


def odrive_heartbeat(node: int, axis_error: int, axis_state: int) -> can.Message:
    return can.Message(
        arbitration_id=odrive_id(node, ODRIVE_HEARTBEAT),
        is_extended_id=False,
        data=struct.pack("<IBBBB", axis_error, axis_state, 0, 0, 0),
    )


def odrive_encoder_estimates(node: int, pos: float, vel: float) -> can.Message:
    return can.Message(
        arbitration_id=odrive_id(node, ODRIVE_ENCODER_ESTIMATES),
        is_extended_id=False,
        data=struct.pack("<ff", pos, vel),
    )


def motor_rev_per_s(axis: str, si: float, gear_ratio: float, lead: float) -> float:
    """Joint velocity (rad/s for psi, m/s for l) -> motor rev/s."""
    if axis == "psi":
        return si / (2.0 * math.pi) * gear_ratio
    return si / lead


def joint_from_motor(axis: str, rev_s: float, gear_ratio: float, lead: float) -> float:
    """Motor rev/s -> joint velocity (rad/s or m/s)."""
    if axis == "psi":
        return rev_s * 2.0 * math.pi / gear_ratio
    return rev_s * lead


def worst_case_load(frames_per_second: float, bitrate: int, bits_per_frame: int = 135) -> float:
    """Bus load of classic 8-byte standard frames, worst-case bit stuffing (fraction)."""
    return frames_per_second * bits_per_frame / bitrate
