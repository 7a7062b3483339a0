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

**odrive** (ODrive CANSimple, firmware 0.6.x: ODrive Pro, S1, Micro), exactly as
ODrive's ``odrive-cansimple-0.6.10.dbc``: ID = node << 5 | command, little-endian;
all frames 8 bytes unless said::

    0x01 Heartbeat              drive -> host  uint32 Axis_Error | uint8 Axis_State |
                                               uint8 Procedure_Result | bit Trajectory_Done
    0x02 Estop (0 bytes)        host -> drive
    0x07 Set_Axis_State         host -> drive  uint32 Axis_Requested_State
    0x09 Get_Encoder_Estimates  drive -> host  float32 Pos_Estimate rev | float32 Vel_Estimate rev/s
    0x0B Set_Controller_Mode    host -> drive  uint32 Control_Mode | uint32 Input_Mode
    0x0D Set_Input_Vel          host -> drive  float32 Input_Vel rev/s | float32 Input_Torque_FF Nm
    0x18 Clear_Errors (1 byte)  host -> drive  uint8 Identify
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
ODRIVE_SET_CONTROLLER_MODE = 0x0B
ODRIVE_SET_INPUT_VEL = 0x0D
ODRIVE_CLEAR_ERRORS = 0x18
ODRIVE_LENGTH = {
    ODRIVE_HEARTBEAT: 8,
    ODRIVE_ESTOP: 0,
    ODRIVE_SET_AXIS_STATE: 8,
    ODRIVE_ENCODER_ESTIMATES: 8,
    ODRIVE_SET_CONTROLLER_MODE: 8,
    ODRIVE_SET_INPUT_VEL: 8,
    ODRIVE_CLEAR_ERRORS: 1,
}
"""Data length of each CANSimple frame used here, as ODrive's DBC (0.6.10) has it."""
ODRIVE_HOST_COMMANDS = {
    0x02: "Estop",
    0x04: "RxSdo",
    0x07: "Set_Axis_State",
    0x0B: "Set_Controller_Mode",
    0x0C: "Set_Input_Pos",
    0x0D: "Set_Input_Vel",
    0x0E: "Set_Input_Torque",
    0x0F: "Set_Limits",
    0x11: "Set_Traj_Vel_Limit",
    0x12: "Set_Traj_Accel_Limits",
    0x13: "Set_Traj_Inertia",
    0x16: "Reboot",
    0x18: "Clear_Errors",
    0x19: "Set_Absolute_Position",
    0x1A: "Set_Pos_Gain",
    0x1B: "Set_Vel_Gains",
    0x1F: "Enter_DFU_Mode",
}
"""The CANSimple commands (firmware 0.6.x) a host sends to a drive with data, as ODrive's
DBC names them (its messages whose only sender is ``Master``; the ``Get_*`` messages a
host asks for with a remote request); a drive sends none of them.  0x06 (Address) is
left out: a drive sends it too, when asked."""
ODRIVE_IDLE = 1
ODRIVE_CLOSED_LOOP = 8
ODRIVE_VELOCITY_CONTROL = 2
ODRIVE_POSITION_CONTROL = 3
ODRIVE_PASSTHROUGH = 1
ODRIVE_VEL_RAMP = 2
ODRIVE_INPUT_MODE = {"passthrough": ODRIVE_PASSTHROUGH, "vel_ramp": ODRIVE_VEL_RAMP}
ODRIVE_ERRORS = {
    0x00000001: "INITIALIZING",
    0x00000002: "SYSTEM_LEVEL",
    0x00000004: "TIMING_ERROR",
    0x00000008: "MISSING_ESTIMATE",
    0x00000010: "BAD_CONFIG",
    0x00000020: "DRV_FAULT",
    0x00000040: "MISSING_INPUT",
    0x00000100: "DC_BUS_OVER_VOLTAGE",
    0x00000200: "DC_BUS_UNDER_VOLTAGE",
    0x00000400: "DC_BUS_OVER_CURRENT",
    0x00000800: "DC_BUS_OVER_REGEN_CURRENT",
    0x00001000: "CURRENT_LIMIT_VIOLATION",
    0x00002000: "MOTOR_OVER_TEMP",
    0x00004000: "INVERTER_OVER_TEMP",
    0x00008000: "VELOCITY_LIMIT_VIOLATION",
    0x00010000: "POSITION_LIMIT_VIOLATION",
    0x01000000: "WATCHDOG_TIMER_EXPIRED",
    0x02000000: "ESTOP_REQUESTED",
    0x04000000: "SPINOUT_DETECTED",
    0x08000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED",
    0x40000000: "CALIBRATION_ERROR",
}
"""ODriveError flags of firmware 0.6.x (0x800 and 0x4000 meant watchdog and estop in 0.5.x)."""
ODRIVE_ERROR = {v: k for k, v in ODRIVE_ERRORS.items()}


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


def _odrive_frame(node: int, command: int, data: bytes) -> can.Message:
    assert len(data) == ODRIVE_LENGTH[command]
    return can.Message(arbitration_id=odrive_id(node, command), is_extended_id=False, data=data)


def odrive_set_axis_state(node: int, state: int) -> can.Message:
    return _odrive_frame(node, ODRIVE_SET_AXIS_STATE, struct.pack("<II", state, 0))


def odrive_set_controller_mode(node: int, control_mode: int, input_mode: int) -> can.Message:
    return _odrive_frame(
        node, ODRIVE_SET_CONTROLLER_MODE, struct.pack("<II", control_mode, input_mode)
    )


def odrive_clear_errors(node: int, identify: bool = False) -> can.Message:
    return _odrive_frame(node, ODRIVE_CLEAR_ERRORS, bytes([int(identify)]))


def odrive_set_input_vel(node: int, vel: float, torque_ff: float = 0.0) -> can.Message:
    """``vel`` in motor rev/s; float32 packing raises OverflowError beyond its range."""
    return _odrive_frame(node, ODRIVE_SET_INPUT_VEL, struct.pack("<ff", vel, torque_ff))


def odrive_estop(node: int) -> can.Message:
    return _odrive_frame(node, ODRIVE_ESTOP, b"")


@dataclass(frozen=True)
class OdriveHeartbeat:
    axis_error: int
    axis_state: int
    procedure_result: int
    trajectory_done: bool


def odrive_heartbeat(
    node: int,
    axis_error: int,
    axis_state: int,
    procedure_result: int = 0,
    trajectory_done: bool = False,
) -> can.Message:
    data = struct.pack("<IBBBB", axis_error, axis_state, procedure_result, int(trajectory_done), 0)
    return _odrive_frame(node, ODRIVE_HEARTBEAT, data)


def decode_odrive_heartbeat(msg: can.Message) -> OdriveHeartbeat:
    error, state, result, flags = struct.unpack_from("<IBBB", bytes(msg.data))
    return OdriveHeartbeat(error, state, result, bool(flags & 1))


def odrive_encoder_estimates(node: int, pos: float, vel: float) -> can.Message:
    return _odrive_frame(node, ODRIVE_ENCODER_ESTIMATES, struct.pack("<ff", pos, vel))


def odrive_error_text(code: int) -> str:
    """'0x1000000 (WATCHDOG_TIMER_EXPIRED)': the 0.6.x flags set in ``code``."""
    names = [n for bit, n in ODRIVE_ERRORS.items() if code & bit]
    unknown = code & ~sum(ODRIVE_ERRORS)
    if unknown:
        names.append(f"unknown 0x{unknown:x}")
    return f"0x{code:x} ({'|'.join(names)})" if names else f"0x{code:x}"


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


def frame_bits(data_bytes: int = 8) -> int:
    """Bits on the wire of one classic standard-ID data frame of ``data_bytes`` bytes,
    interframe space and worst-case bit stuffing included (135 for 8 bytes): 47 + 8 n
    bits, and one stuff bit per 4 of the 34 + 8 n from SOF to the CRC's end."""
    body = 34 + 8 * data_bytes
    return 47 + 8 * data_bytes + (body - 1) // 4


def worst_case_load(frames_per_second: float, bitrate: int, bits_per_frame: int = 135) -> float:
    """Bus load of classic 8-byte standard frames, worst-case bit stuffing (fraction)."""
    return frames_per_second * bits_per_frame / bitrate
