"""moteus (issue 23): mjbots' register protocol over CAN-FD, as pure functions of our
own, for the simulated controller and the bus-load model.  The streamer encodes its
commands with the PyPI package ``moteus`` itself (:func:`require_moteus`); this module is
the independent second reading of the same frames.

The wire: a CAN-FD frame (bit rate switched), ID ``0x8000 (reply wanted) | source << 8 |
destination`` (extended once above 0x7FF); the data a run of subframes, padded to a CAN-FD
length with 0x50 (NOP)::

    0x00 | type << 2 | n   write n registers from varuint r, values of the type
    0x10 | type << 2 | n   read them (the controller answers with ...)
    0x20 | type << 2 | n   ... the registers' values
    (n = 0: the count follows as a varuint; type: 0 int8, 1 int16, 2 int32, 3 float32)

Registers (moteus' docs/reference.md, "A.2b Registers"): 0x000 mode, 0x001 position (rev),
0x002 velocity (rev/s), 0x003 torque (Nm), 0x00d voltage, 0x00e temperature, 0x00f fault;
0x020 command position, 0x021 command velocity, 0x029 acceleration limit.  An integer
value of a scaled register is its physical value over the scale below; the type's most
negative value is NaN.
"""

from __future__ import annotations

import math
import struct

from hopper_fw.errors import InputError

MODE, POSITION, VELOCITY, TORQUE = 0x000, 0x001, 0x002, 0x003
VOLTAGE, TEMPERATURE, FAULT = 0x00D, 0x00E, 0x00F
COMMAND_POSITION, COMMAND_VELOCITY, COMMAND_ACCEL_LIMIT = 0x020, 0x021, 0x029
STOPPED, MODE_FAULT, POSITION_MODE, TIMEOUT = 0, 1, 10, 11
MODES = {0: "stopped", 1: "fault", 5: "pwm", 6: "voltage", 7: "voltage_foc", 8: "voltage_dq",
         9: "current", 10: "position", 11: "timeout", 12: "zero_velocity", 13: "stay_within",
         14: "measure_ind", 15: "brake"}  # fmt: skip
GATE_DRIVER_FAULT = 33
"""The fault code moteus_tool names a gate driver fault (the simulator's injected one)."""

INT8, INT16, INT32, F32 = 0, 1, 2, 3
_TYPES = (struct.Struct("<b"), struct.Struct("<h"), struct.Struct("<i"), struct.Struct("<f"))
_SCALES = {  # register: (int8, int16, int32) scale; float32 is the value itself
    POSITION: (0.01, 0.0001, 0.00001),
    VELOCITY: (0.1, 0.00025, 0.00001),
    TORQUE: (0.5, 0.01, 0.001),
    VOLTAGE: (0.5, 0.1, 0.001),
    TEMPERATURE: (1.0, 0.1, 0.001),
    COMMAND_POSITION: (0.01, 0.0001, 0.00001),
    COMMAND_VELOCITY: (0.1, 0.00025, 0.00001),
    COMMAND_ACCEL_LIMIT: (0.05, 0.001, 0.00001),
}
WRITE, READ, REPLY, NOP = 0x00, 0x10, 0x20, 0x50
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def arbitration_id(source: int, destination: int, reply: bool) -> int:
    return (0x8000 if reply else 0) | (source << 8) | destination


def split_id(cid: int) -> tuple[int, int, bool]:
    """(source, destination, reply wanted) of a frame ID."""
    return (cid >> 8) & 0x7F, cid & 0x7F, bool(cid & 0x8000)


def fd_length(n: int) -> int:
    """The shortest CAN-FD data length that holds ``n`` bytes."""
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"{n} bytes do not fit a CAN-FD frame (64)")


def pad(data: bytes) -> bytes:
    """``data`` padded with NOPs to a CAN-FD length."""
    return bytes(data) + bytes([NOP]) * (fd_length(len(data)) - len(data))


def _varuint(data: bytes, at: int) -> tuple[int, int]:
    value, shift = 0, 0
    for i in range(5):
        if at + i >= len(data):
            raise ValueError("a varuint runs past the frame")
        byte = data[at + i]
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, at + i + 1
    raise ValueError("a varuint of more than 5 bytes")


def _put_varuint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


def scaled(register: int, kind: int, raw) -> float | int:
    """The physical value of a register's raw value of type ``kind``."""
    if kind == F32:
        return float(raw)
    if register not in _SCALES:
        return int(raw)
    if raw == -(1 << (8 << kind) - 1):  # the type's most negative value: NaN
        return math.nan
    return raw * _SCALES[register][kind]


def raw_value(register: int, kind: int, value: float) -> float | int:
    """The raw value of type ``kind`` that carries ``value`` (saturated as moteus does)."""
    if kind == F32:
        return float(value)
    top = (1 << (8 << kind) - 1) - 1
    if register not in _SCALES:
        return int(value)
    if not math.isfinite(value):
        return -top - 1
    return int(max(-top, min(top, value / _SCALES[register][kind])))


def parse(data: bytes) -> list[tuple[str, int, int, float | int | None]]:
    """The subframes of a frame's data: (``"write"``, ``"read"`` or ``"reply"``, register,
    type, physical value or None for a read); ValueError for what moteus would not send."""
    data, at, out = bytes(data), 0, []
    while at < len(data):
        cmd = data[at]
        at += 1
        if cmd == NOP:
            continue
        upper, kind, count = cmd & 0xF0, (cmd >> 2) & 0x3, cmd & 0x3
        if upper not in (WRITE, READ, REPLY):
            raise ValueError(f"subframe 0x{cmd:02x} is not a register write, read or reply")
        if count == 0:
            count, at = _varuint(data, at)
        register, at = _varuint(data, at)
        name = {WRITE: "write", READ: "read", REPLY: "reply"}[upper]
        for i in range(count):
            value = None
            if upper != READ:
                t = _TYPES[kind]
                if at + t.size > len(data):
                    raise ValueError(f"register 0x{register + i:03x} runs past the frame")
                value = scaled(register + i, kind, t.unpack_from(data, at)[0])
                at += t.size
            out.append((name, register + i, kind, value))
    return out


def reply(values: list[tuple[int, int, float | int]]) -> bytes:
    """RESPONSE subframes of ``[(register, type, physical value)]``, consecutive
    registers of one type in one subframe."""
    out, run = bytearray(), []

    def flush():
        if not run:
            return
        reg, kind = run[0][0], run[0][1]
        n = len(run)
        out.append(REPLY | kind << 2 | (n if n <= 3 else 0))
        if n > 3:
            out.extend(_put_varuint(n))
        out.extend(_put_varuint(reg))
        for r, _k, v in run:
            out.extend(_TYPES[kind].pack(raw_value(r, kind, v)))
        run.clear()

    for reg, kind, value in values:
        if run and (kind != run[-1][1] or reg != run[-1][0] + 1):
            flush()
        run.append((reg, kind, value))
    flush()
    return bytes(out)


def fd_frame_time(data_bytes: int, nominal: int, data_rate: int) -> float:
    """Seconds one CAN-FD frame with a 29-bit ID and bit rate switch holds the bus, worst
    case (ISO 11898-1:2015 field lengths): the arbitration phase (SOF, 29-bit ID, SRR,
    IDE, RRS, FDF, res, BRS: 36 bits, a stuff bit per 4 after the first) and the tail (ACK,
    its delimiter, EOF, IFS: 12 bits) at the nominal rate; ESI, DLC and the data (a stuff
    bit per 4), the stuff count (4), the CRC (17 bits up to 16 data bytes, else 21) with
    its fixed stuff bits (one per 4, and one before the count) and the CRC delimiter at
    the data rate."""
    n = fd_length(data_bytes)
    arbitration = 36 + (36 - 1) // 4 + 12
    body = 1 + 4 + 8 * n
    crc = 17 if n <= 16 else 21
    data = body + (body - 1) // 4 + 4 + crc + (4 + crc + 3) // 4 + 1 + 1
    return arbitration / nominal + data / data_rate


def require_moteus():
    """The PyPI package ``moteus`` (imported now); InputError naming the extra otherwise."""
    try:
        import moteus
    except ImportError:
        raise InputError(
            "protocol moteus needs the moteus package: pip install 'hopper-fw[moteus]'"
        ) from None
    return moteus
