"""Edited copies of a candump -L log of a run (issue 22): each edit a fault check-log must
name.  The frames are found and changed here with struct, independently of
hopper_fw.canbus.logcheck: a setpoint frame per protocol and node, and its tick (hopper:
the frame's tick field; odrive: its place among that node's Set_Input_Vel frames;
cia402: the SYNCs before it)."""

from __future__ import annotations

import struct

from hopper_fw.canbus.protocol import frame_crc

NODES = (1, 2)
SETPOINT = {
    "hopper": {0x100 + n: n for n in NODES},
    "odrive": {(n << 5) | 0x0D: n for n in NODES},
    "cia402": {0x200 + n: n for n in NODES},
}
EDITS = ("changed setpoint", "dropped frame", "swapped ticks", "late tick", "missing final zero")
FAILS = {
    "changed setpoint": "setpoints equal the build",
    "dropped frame": "ticks in order, one setpoint per axis",
    "swapped ticks": "ticks in order, one setpoint per axis",
    "late tick": "timing",
    "missing final zero": "zero first and last",
}
"""The check each edit must fail."""


class Line:
    """One candump -L line: ``(t) channel ID#DATA`` (and python-can's direction)."""

    def __init__(self, text: str) -> None:
        stamp, self.channel, frame, *self.rest = text.split()  # python-can adds R or T
        self.t = float(stamp[1:-1])
        cid, _, data = frame.partition("#")
        self.can_id = int(cid, 16)
        self.data = bytes.fromhex(data) if data and data[0] != "R" else b""

    def text(self) -> str:
        tail = "".join(f" {r}" for r in self.rest)
        return f"({self.t:.6f}) {self.channel} {self.can_id:03X}#{self.data.hex().upper()}{tail}"


def lines_of(text: str) -> list[Line]:
    return [Line(s) for s in text.splitlines() if s.strip()]


def setpoint_ticks(protocol: str, lines: list[Line]) -> dict[tuple[int, int], int]:
    """(tick, node) -> the line of that setpoint (the run's, not a safe stop's)."""
    ids, out, count, syncs = SETPOINT[protocol], {}, {n: 0 for n in NODES}, 0
    for i, ln in enumerate(lines):
        if protocol == "cia402" and ln.can_id == 0x080:
            syncs += 1
        if ln.can_id not in ids:
            continue
        node = ids[ln.can_id]
        if protocol == "hopper":
            value, tick, flags = struct.unpack_from("<iHB", ln.data)
            if flags & 0x40:
                continue  # the abort frame
        elif protocol == "odrive":
            tick = count[node]
            count[node] += 1
        else:
            tick = syncs
            if struct.unpack_from("<H", ln.data)[0] != 0x0F:
                continue  # Disable operation or Quick stop: the end
        out[tick, node] = i
    return out


def _with_value(protocol: str, ln: Line, change) -> None:
    """Changes the setpoint value of ``ln`` by ``change`` (of the old value), keeping its
    framing valid (hopper: the CRC recomputed)."""
    if protocol == "hopper":
        value, tick, b6 = struct.unpack_from("<iHB", ln.data)
        data7 = struct.pack("<iHB", change(value), tick, b6)
        ln.data = data7 + bytes([frame_crc(ln.can_id, data7)])
    elif protocol == "odrive":
        vel, torque = struct.unpack("<ff", ln.data)
        ln.data = struct.pack("<ff", change(vel), torque)
    else:
        cw, vel = struct.unpack("<Hi", ln.data)
        ln.data = struct.pack("<Hi", cw, change(vel))


def edited(
    protocol: str, text: str, edit: str, ticks: int, at: int = 300, stall: float = 3.0
) -> str:
    """The log ``text`` with ``edit`` made at tick ``at`` (a moving tick); ``ticks``: N;
    ``stall``: how late (s) the late tick and every tick after it come."""
    lines = lines_of(text)
    where = setpoint_ticks(protocol, lines)
    psi, l_line = where[at, 1], where[at, 2]
    if edit == "changed setpoint":
        _with_value(protocol, lines[psi], lambda v: type(v)(v * 1.01 + 1))
    elif edit == "dropped frame":
        del lines[l_line]
    elif edit == "swapped ticks":
        for node in NODES:
            a, b = where[at, node], where[at + 1, node]
            lines[a].data, lines[b].data = lines[b].data, lines[a].data
    elif edit == "late tick":  # a stall: tick `at` and all after it late
        first = min(psi, l_line)
        for ln in lines[first:]:
            ln.t += stall
    elif edit == "missing final zero":
        for i in sorted((where[ticks, n] for n in NODES), reverse=True):
            del lines[i]
    else:
        raise ValueError(edit)
    return "\n".join(ln.text() for ln in lines) + "\n"
