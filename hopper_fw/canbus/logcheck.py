"""``hopper-fw check-log``: a bus log of a run, checked against the build it played.

The log (candump ``-L``, or python-can's asc, blf, csv, trc) is read frame by frame and
each protocol's reader (:class:`HopperLog`, :class:`OdriveLog`, :class:`Cia402Log`,
named by the registry) turns the frames into what the stream was: the arming, each
tick's setpoints (decoded as the protocol frames them, not by matching bytes), the end
(finish or safe stop) and the drivers' position reports.  :func:`check_log` then checks
every tick against the build, the timing, and the positions the drivers reported
against the plan, and predicts theta(T) by integrating the model over them.

What a report's position is compared with: the commanded path, the setpoints integrated
under zero-order hold from the start, at the end of the last tick the drive had been
sent (the hopper position frame names it; for ODrive and CiA 402 it is the last setpoint
of that axis before the report in the log, or the last SYNC).  A drive that reports
between two setpoints is compared one part of a tick early: at most |u| dt.
"""

from __future__ import annotations

import math
import struct
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.canbus import cia402 as c4
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig
from hopper_fw.canbus.registry import lookup
from hopper_fw.checks import Check, CheckList
from hopper_fw.compiler.manifest import BuildManifest, Playback
from hopper_fw.errors import InputError, VerifyError

READERS = {".asc": "ASCReader", ".blf": "BLFReader", ".csv": "CSVReader", ".trc": "TRCReader"}
"""python-can's reader by the log's suffix; any other suffix is candump ``-L`` text."""
MAX_FRAMES = 2_000_000
"""The most frames a log may hold (a 2 kHz stream of two axes with its reports: about
ten minutes)."""


@dataclass(frozen=True)
class LogTolerances:
    """What a run must hold: no tick starts more than ``late`` s after its time (the
    streamer's own ``--late-abort`` default); each axis ends within ``final`` (rad, m)
    of the goal and, where given, tracks within ``tracking`` (rad, m); theta(T)
    predicted from the reports within ``theta`` rad of the goal."""

    late: float = 0.020
    final: tuple[float, float] = (1e-3, 1e-4)
    theta: float = 1e-3
    tracking: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        values = [self.late, self.theta, *self.final, *(self.tracking or ())]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in values):
            raise InputError(f"tolerances must be positive numbers, got {self}")


@dataclass(frozen=True)
class Frame:
    """One frame of the log: its place (0-based), time (s), ID, data, flags."""

    index: int
    t: float
    can_id: int
    data: bytes
    extended: bool
    remote: bool
    fd: bool = False


@dataclass(frozen=True)
class Setpoint:
    """One setpoint frame as its protocol frames it: ``value`` as carried (hopper: table
    LSB; odrive: rev/s, float32; cia402: target velocity units), the tick it names (hopper)
    or None, and why its framing is wrong (None: it is right)."""

    frame: Frame
    axis: str
    value: float
    tick: int | None = None
    problem: str | None = None
    last: bool = False


@dataclass(frozen=True)
class Report:
    """A drive's position report: the raw position in the drive's unit and, where the
    frame names it, the tick it was taken after."""

    frame: Frame
    axis: str
    raw: float
    tick: int | None = None
    status: int | None = None
    """A CiA 402 TPDO1's statusword."""


@dataclass
class Stream:
    """What a reader found: the host's frames before the first setpoint (``arming``),
    each tick's setpoints (``ticks[k]``: axis -> Setpoint, missing where none came), the
    host's frames after the last (``end``), how it ended (``"finish"``, ``"abort"`` or
    ``""``), the reports, and the problems of order and framing found on the way."""

    arming: list[Frame] = field(default_factory=list)
    ticks: list[dict[str, Setpoint]] = field(default_factory=list)
    end: list[Frame] = field(default_factory=list)
    ending: str = ""
    reports: list[Report] = field(default_factory=list)
    order: list[str] = field(default_factory=list)
    replies: list[Frame] = field(default_factory=list)
    """The drives' frames (heartbeats and the like), for the arming check."""


class ProtocolLog(ABC):
    """One protocol's reading of a log: which frames are the stream's, what they carry,
    and what the arming and the end must be."""

    reports_name_ticks = False
    """Whether a position report names the tick it was taken after (hopper's frame); a
    CiA 402 drive's is counted from the SYNCs, an ODrive's placed after the last setpoint
    of its node before it."""

    def __init__(self, config: BusConfig, manifest: BuildManifest) -> None:
        self.config = config
        self.manifest = manifest
        self.nodes = {a: config.axis(a).node for a in AXES}
        self.by_node = {n: a for a, n in self.nodes.items()}
        self.max_ticks = max(manifest.ticks_of(i) for i in manifest.planned)

    @abstractmethod
    def fault_problem(self, stream: Stream) -> str | None:
        """Why the drives' own frames say a drive faulted (or left the running state)
        once the stream began (None: none did)."""

    @staticmethod
    def _window(stream: Stream) -> tuple[int, int]:
        """(first, last) frame index of the stream's setpoints."""
        indices = [sp.frame.index for t in stream.ticks for sp in t.values()]
        return (min(indices), max(indices)) if indices else (0, 0)

    @abstractmethod
    def read(self, frames: list[Frame]) -> Stream:
        """The stream the frames hold."""

    @abstractmethod
    def expected(self, playback: Playback) -> dict[str, np.ndarray]:
        """Per axis, the values the setpoint frames of ``playback`` carry ((N + 1,))."""

    @abstractmethod
    def arming_problem(self, stream: Stream) -> str | None:
        """Why the frames before the first setpoint are not this protocol's arming."""

    @abstractmethod
    def end_problem(self, stream: Stream) -> str | None:
        """Why the frames after the last setpoint are not its finish or safe stop."""

    @abstractmethod
    def to_si(self, axis: str, raw: float, lsb: float, dt: float) -> float:
        """A report's raw position difference in the axis' joint unit (rad or m)."""

    def quantum(self, axis: str, lsb: float, dt: float) -> float:
        """The step of a report's position (SI): what it cannot resolve."""
        return abs(self.to_si(axis, 1.0, lsb, dt))

    def equal(self, got: float, want: float) -> bool:
        return got == want

    def _group(self, stream: Stream, sp: Setpoint) -> None:
        """Files ``sp`` under the current tick, or opens the next one where that tick has
        this axis already (or ``sp`` is the first axis): the protocols that do not name
        the tick send each tick's setpoints in axis order."""
        if not stream.ticks or sp.axis in stream.ticks[-1] or sp.axis == AXES[0]:
            stream.ticks.append({})
        stream.ticks[-1][sp.axis] = sp


# --- hopper ----------------------------------------------------------------------------


class HopperLog(ProtocolLog):
    """The hopper protocol: every frame sealed by its CRC-8; a setpoint names its tick
    (mod 2^16) and carries the tick's low 4 bits as its alive counter."""

    reports_name_ticks = True

    def read(self, frames: list[Frame]) -> Stream:
        s = Stream()
        last_tick: dict[str, int] = {}
        for f in frames:
            if f.extended or f.remote:
                continue
            if f.can_id - p.SETPOINT_BASE in self.by_node:
                axis = self.by_node[f.can_id - p.SETPOINT_BASE]
                if len(f.data) != 8:
                    s.order.append(f"frame {f.index}: {axis} setpoint of {len(f.data)} bytes")
                    continue
                value, tick, b6 = struct.unpack_from("<iHB", f.data)
                alive, flags = b6 & 0x0F, b6 & 0xF0
                problem = None
                if p.frame_crc(f.can_id, f.data[:7]) != f.data[7]:
                    problem = "bad CRC"
                elif alive != tick & 0x0F:
                    problem = f"alive counter {alive}, not tick {tick}'s {tick & 0x0F}"
                elif flags & ~(p.FLAG_FIRST | p.FLAG_LAST | p.FLAG_ABORT):
                    problem = f"unknown flag bits 0x{flags & 0x80:02x}"
                elif f.fd:
                    problem = "a CAN FD frame (the protocol is classic CAN)"
                if flags & p.FLAG_ABORT:
                    s.end.append(f)
                    s.ending = "abort"
                    continue
                if s.end:  # a setpoint after the end
                    s.order.append(f"frame {f.index}: {axis} setpoint after the stream ended")
                    continue
                prev = last_tick.get(axis)
                at = tick if prev is None else prev + ((tick - prev + 0x8000) & 0xFFFF) - 0x8000
                last_tick[axis] = at
                if bool(flags & p.FLAG_FIRST) != (at == 0) and problem is None:
                    problem = "first flag " + ("missing" if at == 0 else "on a later tick")
                sp = Setpoint(f, axis, value, at, problem, bool(flags & p.FLAG_LAST))
                if prev is not None and at != prev + 1:
                    s.order.append(f"{axis}: tick {at} after tick {prev}")
                if not 0 <= at <= self.max_ticks:
                    s.order.append(f"{axis}: tick {at}, outside the build's 0 to {self.max_ticks}")
                    continue
                while len(s.ticks) <= at:
                    s.ticks.append({})
                if axis in s.ticks[at]:
                    s.order.append(f"{axis}: tick {at} twice")
                    continue
                s.ticks[at][axis] = sp
            elif f.can_id - p.COMMAND_BASE in self.by_node:
                (s.end if s.ticks else s.arming).append(f)
            elif f.can_id - p.POSITION_BASE in self.by_node and len(f.data) == 8:
                if p.frame_crc(f.can_id, f.data[:7]) == f.data[7]:
                    pos, tick, _ = struct.unpack_from("<iHB", f.data)
                    axis = self.by_node[f.can_id - p.POSITION_BASE]
                    prev = last_tick.get(axis)  # unwrapped near its last setpoint's tick
                    at = -1 if prev is None else prev + ((tick - prev + 0x8000) & 0xFFFF) - 0x8000
                    s.reports.append(Report(f, axis, float(pos), at))
            elif f.can_id - p.HEARTBEAT_BASE in self.by_node:
                s.replies.append(f)
        return s

    def expected(self, playback: Playback) -> dict[str, np.ndarray]:
        return {a: playback.axes[a].table.astype(np.int64) for a in AXES}

    def arming_problem(self, stream: Stream) -> str | None:
        first = min(sp.frame.index for sp in stream.ticks[0].values()) if stream.ticks[0] else 0
        for axis, node in self.nodes.items():
            arm = [
                f
                for f in stream.arming
                if f.can_id == p.COMMAND_BASE + node
                and f.data[:1] == bytes([p.CMD_ARM])
                and _sealed(f)
            ]
            if not arm:
                return f"no ARM command to {axis} (node {node}) before its first setpoint"
            hb = p.HEARTBEAT_BASE + node
            armed = [
                f
                for f in stream.replies
                if f.can_id == hb
                and arm[-1].index < f.index < first
                and _sealed(f)
                and f.data[0] == p.STATE["armed"]
            ]
            if not armed:
                return f"{axis} (node {node}) reported no armed heartbeat before tick 0"
        return None

    def end_problem(self, stream: Stream) -> str | None:
        if stream.ending == "abort":
            got = {self.by_node.get(f.can_id - p.SETPOINT_BASE) for f in stream.end}
            missing = [a for a in AXES if a not in got]
            if missing:
                return f"the safe stop sent no abort frame to {', '.join(missing)}"
            bad = [
                f
                for f in stream.end
                if f.can_id - p.SETPOINT_BASE in self.by_node
                and (struct.unpack_from("<i", f.data)[0] != 0 or not _sealed(f))
            ]
            return f"abort frame {bad[0].index} is not a sealed zero" if bad else None
        last = stream.ticks[-1]
        flagless = [a for a in AXES if a in last and not last[a].last]
        if flagless:
            return f"tick {len(stream.ticks) - 1}: {flagless[0]}'s setpoint lacks the last flag"
        stream.ending = "finish"
        return None

    def to_si(self, axis: str, raw: float, lsb: float, dt: float) -> float:
        return raw * lsb * dt

    def fault_problem(self, stream: Stream) -> str | None:
        first, _last = self._window(stream)
        for f in stream.replies:
            if f.index > first and _sealed(f):
                state, fault, rejected, _acc = struct.unpack_from("<BBHH", f.data)
                if state == p.STATE["fault"] or fault:
                    axis = self.by_node[f.can_id - p.HEARTBEAT_BASE]
                    return (
                        f"{axis} (node {self.nodes[axis]}): heartbeat {f.index} says state"
                        f" {p.STATES.get(state, state)}, fault {p.FAULTS.get(fault, fault)},"
                        f" {rejected} frames rejected"
                    )
        return None


def _sealed(f: Frame) -> bool:
    """Whether a hopper frame is 8 bytes whose CRC-8 holds."""
    return len(f.data) == 8 and p.frame_crc(f.can_id, f.data[:7]) == f.data[7]


# --- ODrive ----------------------------------------------------------------------------


class OdriveLog(ProtocolLog):
    """ODrive CANSimple as its DBC lays it out: Set_Input_Vel float32 Input_Vel (rev/s)
    and Input_Torque_FF, 8 bytes; the tick is the setpoint's place in the stream."""

    def __init__(self, config: BusConfig, manifest: BuildManifest) -> None:
        super().__init__(config, manifest)
        self.axis_cfg = {a: config.axis(a) for a in AXES}

    def _split(self, f: Frame) -> tuple[str | None, int]:
        node, cmd = p.odrive_split(f.can_id)
        return (None if f.extended else self.by_node.get(node)), cmd

    def read(self, frames: list[Frame]) -> Stream:
        s = Stream()
        host = []
        for f in frames:
            axis, cmd = self._split(f)
            if axis is None:
                continue
            if cmd == p.ODRIVE_ENCODER_ESTIMATES and len(f.data) == 8 and not f.remote:
                s.reports.append(Report(f, axis, struct.unpack("<f", f.data[:4])[0]))
            elif cmd == p.ODRIVE_HEARTBEAT and not f.remote:
                s.replies.append(f)
            elif cmd in p.ODRIVE_HOST_COMMANDS and not f.remote:
                host.append((f, axis, cmd))
        # the stream ends at the first Set_Axis_State IDLE; an abort's zero precedes it
        idle = next(
            (
                i
                for i, (f, _a, cmd) in enumerate(host)
                if cmd == p.ODRIVE_SET_AXIS_STATE and f.data[:4] == struct.pack("<I", p.ODRIVE_IDLE)
            ),
            len(host),
        )
        body, tail = host[:idle], host[idle:]
        if idle < len(host) and idle > 0 and body[-1][2] == p.ODRIVE_SET_INPUT_VEL:
            if body[-1][1] == host[idle][1]:  # zero then IDLE on one node: the safe stop
                s.ending = "abort"
                tail = [body[-1], *tail]
                body = body[:-1]
        s.end = [f for f, _a, _c in tail]
        stopped: set[str] = set()  # the axes set IDLE
        for f, axis, cmd in tail:
            if cmd == p.ODRIVE_SET_AXIS_STATE:
                stopped.add(axis)
            elif cmd == p.ODRIVE_SET_INPUT_VEL and (
                s.ending != "abort" or axis in stopped or f.data != bytes(8)
            ):
                s.order.append(f"frame {f.index}: {axis}'s Set_Input_Vel after the stream ended")
        started = False
        for f, axis, cmd in body:
            if cmd != p.ODRIVE_SET_INPUT_VEL:
                if started:
                    s.order.append(
                        f"frame {f.index}: {p.ODRIVE_HOST_COMMANDS[cmd]} amid the setpoints"
                    )
                else:
                    s.arming.append(f)
                continue
            started = True
            if len(f.data) != 8:
                self._group(
                    s, Setpoint(f, axis, math.nan, None, f"{len(f.data)} bytes (the DBC has 8)")
                )
                continue
            vel, torque = struct.unpack("<ff", f.data)
            problem = None if f.data[4:] == bytes(4) else f"Input_Torque_FF {torque:g} Nm, not 0"
            if problem is None and not math.isfinite(vel):
                problem = f"Input_Vel {vel}"
            if problem is None and f.fd:
                problem = "a CAN FD frame (the protocol is classic CAN)"
            self._group(s, Setpoint(f, axis, vel, None, problem))
        return s

    def scale(self, axis: str, lsb: float) -> float:
        ax = self.axis_cfg[axis]
        return p.motor_rev_per_s(axis, lsb, ax.gear_ratio, ax.lead)

    def expected(self, playback: Playback) -> dict[str, np.ndarray]:
        out = {}
        for a in AXES:
            rev = playback.axes[a].table.astype(np.float64) * self.scale(a, playback.axes[a].lsb)
            out[a] = rev.astype(np.float32).astype(np.float64)  # Input_Vel is float32
        return out

    def equal(self, got: float, want: float) -> bool:  # +0.0 exactly at the ends
        return struct.pack("<f", got) == struct.pack("<f", want)

    def arming_problem(self, stream: Stream) -> str | None:
        mode = p.ODRIVE_INPUT_MODE[self.config.odrive.input_mode]
        steps = (
            (p.ODRIVE_CLEAR_ERRORS, None, "Clear_Errors"),
            (
                p.ODRIVE_SET_CONTROLLER_MODE,
                struct.pack("<II", p.ODRIVE_VELOCITY_CONTROL, mode),
                "Set_Controller_Mode velocity control",
            ),
            (
                p.ODRIVE_SET_AXIS_STATE,
                struct.pack("<II", p.ODRIVE_CLOSED_LOOP, 0),
                "Set_Axis_State CLOSED_LOOP_CONTROL",
            ),
        )
        first = min(sp.frame.index for sp in stream.ticks[0].values()) if stream.ticks[0] else 0
        for axis, node in self.nodes.items():
            mine = [
                f for f in stream.arming if self._split(f) == (axis, p.odrive_split(f.can_id)[1])
            ]
            at = -1
            for cmd, data, name in steps:
                hit = next(
                    (
                        f
                        for f in mine
                        if f.index > at
                        and f.can_id == p.odrive_id(node, cmd)
                        and (data is None or f.data == data)
                    ),
                    None,
                )
                if hit is None:
                    return f"{axis} (node {node}): no {name} before its first setpoint, in order"
                at = hit.index
            hb = p.odrive_id(node, p.ODRIVE_HEARTBEAT)
            closed = [
                f
                for f in stream.replies
                if f.can_id == hb
                and at < f.index < first
                and len(f.data) == 8
                and f.data[4] == p.ODRIVE_CLOSED_LOOP
                and f.data[:4] == bytes(4)
            ]
            if not closed:
                return f"{axis} (node {node}) reported no closed loop without error before tick 0"
        return None

    def end_problem(self, stream: Stream) -> str | None:
        idle = struct.pack("<II", p.ODRIVE_IDLE, 0)
        for axis, node in self.nodes.items():
            if not any(
                f.can_id == p.odrive_id(node, p.ODRIVE_SET_AXIS_STATE) and f.data == idle
                for f in stream.end
            ):
                return f"{axis} (node {node}) was not set IDLE after the stream"
            if stream.ending == "abort":
                zero = [
                    f for f in stream.end if f.can_id == p.odrive_id(node, p.ODRIVE_SET_INPUT_VEL)
                ]
                if not zero or zero[0].data[:4] != bytes(4):
                    return f"the safe stop sent {axis} (node {node}) no zero Input_Vel"
        stream.ending = stream.ending or "finish"
        return None

    def to_si(self, axis: str, raw: float, lsb: float, dt: float) -> float:
        ax = self.axis_cfg[axis]
        return p.joint_from_motor(axis, raw, ax.gear_ratio, ax.lead)

    def quantum(self, axis: str, lsb: float, dt: float) -> float:
        return 0.0  # a float32 estimate

    def fault_problem(self, stream: Stream) -> str | None:
        first, last = self._window(stream)
        for f in stream.replies:
            if f.index <= first or len(f.data) != 8:
                continue
            error, state = struct.unpack_from("<IB", f.data)
            axis = self.by_node[p.odrive_split(f.can_id)[0]]
            if error:
                return (
                    f"{axis} (node {self.nodes[axis]}): heartbeat {f.index} reports axis"
                    f" error {p.odrive_error_text(error)}"
                )
            if f.index < last and state != p.ODRIVE_CLOSED_LOOP:
                return (
                    f"{axis} (node {self.nodes[axis]}) left closed loop during the stream"
                    f" (heartbeat {f.index}: state {state})"
                )
        return None


# --- CiA 402 ---------------------------------------------------------------------------


class Cia402Log(ProtocolLog):
    """CiA 402 in cyclic synchronous velocity: each tick every drive's RPDO1
    (controlword, target velocity: decoded through canopen's PDO map of the shipped
    object dictionary), then the SYNC that applies them; TPDO1 reports statusword and
    position actual after a SYNC."""

    def __init__(self, config: BusConfig, manifest: BuildManifest) -> None:
        from hopper_fw.canbus.cia402 import eds_path, require_canopen

        super().__init__(config, manifest)
        canopen = require_canopen()
        self.axis_cfg = {a: config.axis(a) for a in AXES}
        self.rpdo, self.tpdo = {}, {}
        for a, n in self.nodes.items():
            node = canopen.RemoteNode(n, eds_path())
            rpdo, tpdo = node.rpdo[1], node.tpdo[1]
            rpdo.clear()
            rpdo.add_variable(0x6040)
            rpdo.add_variable(0x60FF)
            rpdo.cob_id = c4.RPDO1 + n
            tpdo.clear()
            tpdo.add_variable(0x6041)
            tpdo.add_variable(0x6064)
            tpdo.cob_id = c4.TPDO1 + n
            self.rpdo[a], self.tpdo[a] = rpdo, tpdo

    def _decode(self, pdo, f: Frame, names: tuple[str, str]) -> tuple[int, int]:
        pdo.on_message(f.can_id, f.data, f.t)
        return int(pdo[names[0]].raw), int(pdo[names[1]].raw)

    def read(self, frames: list[Frame]) -> Stream:
        s = Stream()
        groups: list[tuple[list[tuple[Frame, str, int, int]], Frame]] = []
        current: list[tuple[Frame, str, int, int]] = []
        setup: list[Frame] = []
        later: list[Frame] = []  # NMT and SDO once the SYNCs began
        sent: dict[str, int] = {}  # axis: TPDO1s since the first SYNC
        every = self.config.cia402.tpdo_every
        rpdo_ids = {c4.RPDO1 + n: a for a, n in self.nodes.items()}
        tpdo_ids = {c4.TPDO1 + n: a for a, n in self.nodes.items()}
        host = {c4.NMT} | {c4.SDO_RX + n for n in self.nodes.values()}
        replies = {
            base + n for base in (c4.HEARTBEAT, c4.SDO_TX, c4.EMCY) for n in self.nodes.values()
        }
        for f in frames:
            if f.extended or f.remote:
                continue
            if f.can_id in rpdo_ids:
                axis = rpdo_ids[f.can_id]
                if len(f.data) != 6:
                    s.order.append(f"frame {f.index}: {axis}'s RPDO1 of {len(f.data)} bytes")
                    continue
                cw, vel = self._decode(self.rpdo[axis], f, ("Controlword", "Target velocity"))
                current.append((f, axis, cw, vel))
            elif f.can_id == c4.SYNC and not f.data:
                groups.append((current, f))
                current = []
            elif f.can_id in tpdo_ids and len(f.data) == 6 and groups:
                # transmission type n: after every n-th SYNC since operational (CiA 301),
                # so the m-th names its tick whatever the log's order
                axis = tpdo_ids[f.can_id]
                sw, pos = self._decode(self.tpdo[axis], f, ("Statusword", "Position actual value"))
                sent[axis] = sent.get(axis, 0) + 1
                s.reports.append(Report(f, axis, float(pos), sent[axis] * every - 1, sw))
            elif f.can_id in host:
                (setup if not groups else later).append(f)
            elif f.can_id in replies:
                s.replies.append(f)
        if current:
            s.order.append(f"{len(current)} RPDO(s) after the last SYNC, never applied")
        s.arming = setup
        stop = next(
            (
                i
                for i, (g, _sync) in enumerate(groups)
                if any(cw != c4.ENABLE_OPERATION for _f, _a, cw, _v in g)
            ),
            len(groups),
        )
        body, tail = groups[:stop], groups[stop:]
        if stop < len(groups):
            cws = {cw for _f, _a, cw, _v in groups[stop][0]}
            if cws == {c4.QUICK_STOP} and stop > 0:  # the safe stop: zero, SYNC, Quick stop, SYNC
                s.ending, body, tail = "abort", groups[: stop - 1], groups[stop - 1 :]
            else:
                s.ending = "finish" if cws == {c4.DISABLE_OPERATION} else "other"
        want = 2 if s.ending == "abort" else 1
        for g, sync in tail[want:]:  # a SYNC after the end moves nothing: an RPDO may
            if g:
                s.order.append(f"{len(g)} RPDO(s) after the stream ended (SYNC {sync.index})")
        self._tail = tail[:want]
        s.end = [f for g, sync in tail for f in (*(x[0] for x in g), sync)]
        end_sync = body[-1][1].index if body else -1
        for f in later:
            if f.index < end_sync:
                s.order.append(
                    f"frame {f.index}: {'NMT' if f.can_id == c4.NMT else 'SDO'} amid the setpoints"
                )
            else:
                s.end.append(f)
        for k, (g, _sync) in enumerate(body):
            tick: dict[str, Setpoint] = {}
            for f, axis, _cw, vel in g:
                if axis in tick:
                    s.order.append(f"tick {k}: two RPDOs of {axis} before its SYNC")
                    continue
                fd = "a CAN FD frame (the protocol is classic CAN)" if f.fd else None
                tick[axis] = Setpoint(f, axis, vel, None, fd)
            s.ticks.append(tick)
        return s

    def expected(self, playback: Playback) -> dict[str, np.ndarray]:
        from hopper_fw.canbus.cia402 import drive_velocities, units_per_si

        out = {}
        for a in AXES:
            ax, m = self.axis_cfg[a], playback.axes[a]
            out[a] = drive_velocities(m.table, m.lsb, units_per_si(a, ax), ax.velocity_unit)
        return out

    def _sdo_writes(self, stream: Stream, node: int, index: int) -> list[tuple[int, int]]:
        """(frame index, value) of every expedited SDO download to ``index`` sub 0."""
        out = []
        for f in stream.arming:
            if f.can_id == c4.SDO_RX + node and len(f.data) == 8 and f.data[0] & 0xE3 == 0x23:
                if struct.unpack_from("<HB", f.data, 1) == (index, 0):
                    out.append((f.index, struct.unpack_from("<I", f.data, 4)[0]))
        return out

    def arming_problem(self, stream: Stream) -> str | None:
        from hopper_fw.canbus.cia402 import ENABLE_OPERATION, SHUTDOWN, SWITCH_ON

        if not any(f.can_id != c4.NMT for f in stream.arming):
            return "no SDO setup in the log before the first RPDO (record the run with candump)"
        for axis, node in self.nodes.items():
            writes = [v & 0xFFFF for _i, v in self._sdo_writes(stream, node, 0x6040)]
            want = [SHUTDOWN, SWITCH_ON, ENABLE_OPERATION]
            it = iter(writes)
            if not all(any(w == step for w in it) for step in want):
                return (
                    f"{axis} (node {node}): controlwords {[hex(w) for w in writes]} by SDO, not"
                    " Shutdown, Switch on, Enable operation in order"
                )
            if not any(
                f.can_id == c4.NMT and f.data[:2] == bytes([0x01, node]) for f in stream.arming
            ):
                return f"{axis} (node {node}) was not started (NMT operational) before the stream"
        return None

    def end_problem(self, stream: Stream) -> str | None:
        if stream.ending == "other":
            return "the frames after the last tick are neither Disable operation nor the safe stop"
        if not stream.ending:
            return "no Disable operation or Quick stop after the last tick"
        steps = {"finish": [c4.DISABLE_OPERATION], "abort": [c4.ENABLE_OPERATION, c4.QUICK_STOP]}[
            stream.ending
        ]
        for (g, sync), cw in zip(self._tail, steps, strict=False):
            got = {a: (c, v) for _f, a, c, v in g}
            for a in AXES:
                if got.get(a) != (cw, 0):
                    return (
                        f"{a}: before SYNC {sync.index} {got.get(a, 'no RPDO')}, not"
                        f" controlword 0x{cw:02x} with target velocity 0"
                    )
        if len(self._tail) < len(steps):
            return "the safe stop's Quick stop never came"
        return None

    def to_si(self, axis: str, raw: float, lsb: float, dt: float) -> float:
        ax = self.axis_cfg[axis]
        return raw / (ax.increments_per_rev * p.motor_rev_per_s(axis, 1.0, ax.gear_ratio, ax.lead))

    def fault_problem(self, stream: Stream) -> str | None:
        from hopper_fw.canbus.cia402 import state_of

        first, last = self._window(stream)
        for f in stream.replies:
            if f.index > first and f.can_id - c4.EMCY in self.by_node and len(f.data) == 8:
                code, register = struct.unpack_from("<HB", f.data)
                if code:
                    axis = self.by_node[f.can_id - c4.EMCY]
                    return (
                        f"{axis} (node {self.nodes[axis]}): EMCY 0x{code:04x} (error"
                        f" register 0x{register:02x}) at frame {f.index}"
                    )
        for r in stream.reports:
            if first < r.frame.index < last and state_of(r.status) != "operation enabled":
                return (
                    f"{r.axis} (node {self.nodes[r.axis]}): statusword 0x{r.status:04x}"
                    f" ({state_of(r.status)}) during the stream, at frame {r.frame.index}"
                )
        return None


# --- reading the log -------------------------------------------------------------------


def read_frames(path: str | Path) -> tuple[list[Frame], int]:
    """Every frame of the log at ``path`` (its reader by suffix: :data:`READERS`, else
    candump ``-L``) and the count of error frames in it; InputError when it cannot be
    read, holds no frame, or a frame's time is not a finite number."""
    import logging

    import can

    logging.getLogger("can").addHandler(logging.NullHandler())  # its readers' warnings
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such log file")
    reader_name = READERS.get(path.suffix.lower(), "CanutilsLogReader")
    frames: list[Frame] = []
    errors = 0
    try:
        for msg in getattr(can, reader_name)(str(path)):
            if msg.is_error_frame:
                errors += 1
                continue
            t = float(msg.timestamp)
            if not math.isfinite(t):
                raise InputError(f"{path}: frame {len(frames)}: time {t}, not a number of seconds")
            frames.append(
                Frame(
                    len(frames),
                    t,
                    msg.arbitration_id,
                    bytes(msg.data),
                    bool(msg.is_extended_id),
                    bool(msg.is_remote_frame),
                    bool(msg.is_fd),
                )
            )
            if len(frames) > MAX_FRAMES:
                raise InputError(f"{path}: more than {MAX_FRAMES} frames")
    except InputError:
        raise
    except Exception as exc:  # python-can's readers raise what the text gives them
        where = f" after frame {len(frames)}" if frames else ""
        raise InputError(f"{path}: not a {reader_name[:-6]} log{where}: {exc}") from None
    if not frames:
        raise InputError(f"{path}: no CAN frame in it")
    return frames, errors


# --- the checks ------------------------------------------------------------------------


@dataclass(frozen=True)
class Series:
    """One axis' positions for the plot and the tests: the commanded path at the end of
    each tick (``commanded`` (N + 2,): index 0 is the start, tick k at k + 1, SI), and the
    reports: ``ticks`` (R,) the tick each was taken after (-1: before tick 0),
    ``reported`` (R,) their positions (SI), ``error`` reported - commanded (R,)."""

    commanded: np.ndarray
    ticks: np.ndarray
    reported: np.ndarray
    error: np.ndarray


@dataclass
class LogReport(CheckList):
    """The checks run on a log, in order; ``figures`` the measured numbers; ``series``
    per axis the positions (:class:`Series`)."""

    log: str
    build: str
    protocol: str
    maneuver: int
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    series: dict[str, Series] = field(default_factory=dict)
    dt: float = 0.0


class LogCheckError(VerifyError):
    """A check of a bus log failed (exit 4); ``report`` holds every check."""

    def __init__(self, report: LogReport) -> None:
        super().__init__(
            f"{report.log}: {len(report.failed)} check(s) failed: " + "; ".join(report.failed)
        )
        self.report = report


CHECKS = (
    "setpoint framing",
    "ticks in order, one setpoint per axis",
    "setpoints equal the build",
    "zero first and last",
    "whole maneuver played",
    "arming sequence",
    "end of stream",
    "drives report no fault",
    "timing",
    "position reports",
    "final position",
    "theta(T) from the reported positions",
)
"""The checks of every log, in the order they are reported (and "tracking" after
"final position" when a tolerance is given)."""


def _unread(protocol: str, why: str):
    """A reader for a protocol check-log does not read yet: it refuses such a log (exit 2)
    before any check, rather than judging it by another protocol's rules."""

    def reader(config: BusConfig, manifest: BuildManifest) -> ProtocolLog:
        raise InputError(
            f"check-log does not read {protocol} logs yet ({why}); stream --log still records them"
        )

    return reader


MitLog = _unread("MIT-mode", "its rest frames and replies need a reader of their own")
MoteusLog = _unread("moteus", "its register subframes need a reader of their own")


def check_log(
    path: str | Path,
    manifest: BuildManifest,
    config: BusConfig,
    tolerances: LogTolerances = LogTolerances(),
    maneuver: int | None = None,
) -> LogReport:
    """Checks the log at ``path`` of a run of ``manifest``'s build on the bus ``config``
    describes; ``maneuver``: the library entry played (None: found from the setpoints).
    Returns the report when every check passed; raises LogCheckError (exit 4) with it
    otherwise, and InputError (exit 2) for a log that is not one of this build."""
    frames, error_frames = read_frames(path)
    reader = lookup(config.protocol).load("log_reader")(config, manifest)
    stream = reader.read(frames)
    if not any(stream.ticks):
        nodes = ", ".join(f"{a} node {n}" for a, n in reader.nodes.items())
        raise InputError(
            f"{path}: no {config.protocol} setpoint frame to {nodes}: not a log of a run of"
            " this build (or its bus is not the profile's)"
        )
    index, playback, expected = _played(path, stream, reader, manifest, maneuver)
    man = manifest
    report = LogReport(str(path), str(manifest.directory), config.protocol, index, dt=playback.dt)
    report.figures.update(
        maneuver=index, ticks=playback.ticks, frames=len(frames), library=man.is_library
    )
    n = playback.ticks
    if error_frames:
        report.notes.append(
            f"{error_frames} error frames in the log (bus errors: the controllers retransmit)"
        )
    swaps = _swaps(stream, reader, expected)
    _framing(report, stream, n)
    _order(report, stream, swaps)
    _values(report, stream, reader, expected, swaps)
    _zero_ends(report, stream, reader, n)
    complete = len(stream.ticks) == n + 1 and all(len(t) == len(AXES) for t in stream.ticks)
    _whole(report, stream, n, complete)
    problem = reader.arming_problem(stream)
    report.add("arming sequence", problem is None, problem or "as the protocol arms")
    problem = reader.end_problem(stream)
    ending = {"finish": "finished", "abort": "the safe stop"}.get(stream.ending, stream.ending)
    report.add("end of stream", problem is None, problem or ending)
    problem = reader.fault_problem(stream)
    report.add(
        "drives report no fault",
        problem is None,
        problem or "no fault, error or EMCY once the stream began",
    )
    _timing(report, stream, playback, tolerances)
    _positions(report, stream, reader, manifest, playback, tolerances)
    if not report.ok:
        raise LogCheckError(report)
    return report


def _played(path, stream: Stream, reader: ProtocolLog, man: BuildManifest, maneuver):
    """(index, playback, expected values) of the maneuver the log plays: ``maneuver``, or
    the planned one whose values match most of the log's; InputError when none matches
    half of them (not a log of this build)."""
    if maneuver is not None and maneuver not in man.planned:
        raise InputError(f"--maneuver {maneuver}: not a planned maneuver of {man.name}")
    best = None
    for i in [maneuver] if maneuver is not None else list(man.planned):
        pb = man.playback(i if man.is_library else None)
        exp = reader.expected(pb)
        hits = sum(
            1
            for k, tick in enumerate(stream.ticks[: pb.ticks + 1])
            for a, sp in tick.items()
            if reader.equal(sp.value, float(exp[a][k]))
        )
        share = hits / sum(len(t) for t in stream.ticks)  # of the setpoints the log holds
        # a run whose order breaks later (a frame lost or doubled) still starts as this
        # build's: its first ticks match
        head = max(20, (pb.ticks + 1) // 20)
        first = [(k, a, sp) for k, t in enumerate(stream.ticks[:head]) for a, sp in t.items()]
        begun = sum(reader.equal(sp.value, float(exp[a][k])) for k, a, sp in first)
        share = max(share, begun / len(first) if len(first) >= 2 * min(head, pb.ticks) else 0)
        if best is None or share > best[0]:
            best = (share, i, pb, exp)
    share, i, pb, exp = best
    if share < 0.5:
        which = f" maneuver {i}:" if man.is_library else ""
        raise InputError(
            f"{path}: its setpoints are not this build's (best match{which} {share:.0%} of"
            f" them): not a log of a run of {man.name}"
        )
    return (i if man.is_library else 0), pb, exp


def _swaps(stream: Stream, reader: ProtocolLog, expected) -> set[tuple[str, int]]:
    """(axis, tick) of values that are right but one tick off: two neighbouring ticks
    arrived swapped (an order fault, not a value fault)."""
    out = set()
    ticks = stream.ticks
    for k in range(len(ticks) - 1):
        for a in AXES:
            if a not in ticks[k] or a not in ticks[k + 1] or k + 1 >= len(expected[a]):
                continue
            got = (ticks[k][a].value, ticks[k + 1][a].value)
            want = (float(expected[a][k]), float(expected[a][k + 1]))
            if (
                want[0] != want[1]
                and reader.equal(got[0], want[1])
                and reader.equal(got[1], want[0])
            ):
                out |= {(a, k), (a, k + 1)}
    return out


def _first(problems: list[str], what: str) -> str:
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return f"{problems[0]}{more}" if problems else what


def _framing(report: LogReport, stream: Stream, n: int) -> None:
    bad = [
        f"tick {k}: {a}: {sp.problem or 'the last flag before tick ' + str(n)}"
        for k, t in enumerate(stream.ticks)
        for a, sp in t.items()
        if sp.problem or (sp.last and k != n)
    ]
    report.add(
        "setpoint framing",
        not bad,
        _first(bad, f"every setpoint frame as {report.protocol} frames it"),
    )


def _order(report: LogReport, stream: Stream, swaps) -> None:
    problems = list(stream.order)
    for k, tick in enumerate(stream.ticks):
        missing = [a for a in AXES if a not in tick]
        if missing:
            problems.append(f"tick {k}: no setpoint of {', '.join(missing)}")
    for a, k in sorted(swaps, key=lambda s: (s[1], s[0])):
        if (a, k + 1) in swaps and (a, k - 1) not in swaps:
            problems.append(f"{a}: ticks {k} and {k + 1} arrived swapped")
    report.add(
        "ticks in order, one setpoint per axis",
        not problems,
        _first(problems, f"ticks 0 to {len(stream.ticks) - 1}, each axis once"),
    )


def _values(report: LogReport, stream: Stream, reader: ProtocolLog, expected, swaps) -> None:
    bad = []
    for k, tick in enumerate(stream.ticks):
        for a, sp in tick.items():
            if (a, k) in swaps or sp.problem:
                continue
            if k >= len(expected[a]):
                bad.append(f"tick {k}: {a}: beyond the maneuver's {len(expected[a]) - 1} ticks")
            elif not reader.equal(sp.value, float(expected[a][k])):
                bad.append(f"tick {k}: {a}: {sp.value:.9g}, the build's is {expected[a][k]:.9g}")
    count = sum(len(t) for t in stream.ticks)
    report.add("setpoints equal the build", not bad, _first(bad, f"all {count} equal"))


def _zero_ends(report: LogReport, stream: Stream, reader: ProtocolLog, n: int) -> None:
    bad = []
    for a in AXES:
        first = stream.ticks[0].get(a)
        if first is None or not reader.equal(first.value, 0.0):
            bad.append(f"{a}: tick 0 " + ("missing" if first is None else f"is {first.value:.9g}"))
        last = next((k for k in range(len(stream.ticks) - 1, -1, -1) if a in stream.ticks[k]), None)
        if last is not None and (last != n or not reader.equal(stream.ticks[last][a].value, 0.0)):
            what = f"is {stream.ticks[last][a].value:.9g}" if last == n else "is the last sent"
            bad.append(
                f"{a}: tick {n} (the final zero) missing: tick {last} {what}"
                if last != n
                else f"{a}: tick {n} {what}"
            )
    report.add("zero first and last", not bad, _first(bad, f"tick 0 and tick {n} exactly 0"))


def _whole(report: LogReport, stream: Stream, n: int, complete: bool) -> None:
    if complete:
        report.add("whole maneuver played", True, f"ticks 0 to {n}")
        return
    got = len(stream.ticks) - 1
    gaps = [k for k, t in enumerate(stream.ticks) if len(t) < len(AXES)]
    if got >= n and gaps:
        report.add(
            "whole maneuver played",
            False,
            f"ticks 0 to {n}, but tick {gaps[0]} lacks a setpoint ({len(gaps)} such)",
        )
        return
    why = "aborted: the safe stop followed" if stream.ending == "abort" else "no safe stop"
    report.add("whole maneuver played", False, f"ticks 0 to {got} of {n} ({why})")


def _tick_times(stream: Stream) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ticks, first, last): each tick present, the times of its first and last frame."""
    ks = [k for k, t in enumerate(stream.ticks) if t]
    first = [min(sp.frame.t for sp in stream.ticks[k].values()) for k in ks]
    last = [max(sp.frame.t for sp in stream.ticks[k].values()) for k in ks]
    return np.array(ks, dtype=float), np.array(first), np.array(last)


def _timing(report: LogReport, stream: Stream, playback: Playback, tol: LogTolerances) -> None:
    """Late ticks against the schedule t0 + k dt (t0: the earliest the ticks' first frames
    allow, as a tick is never sent before its time; a tick is as late as its last frame),
    period error and duration error."""
    dt = playback.dt
    ks, ts, ends = _tick_times(stream)
    t0 = float(np.min(ts - ks * dt))
    late = ends - ks * dt - t0
    over = np.flatnonzero(late > tol.late)
    period = np.diff(ts) / np.maximum(np.diff(ks), 1) - dt if len(ts) > 1 else np.zeros(1)
    us = np.abs(period) * 1e6
    duration = float(ts[-1] - ts[0] - (ks[-1] - ks[0]) * dt)
    report.figures.update(
        late_ticks=len(over),
        worst_lateness=float(late.max()),
        period_error_us={
            "p50": float(np.percentile(us, 50)),
            "p99": float(np.percentile(us, 99)),
            "max": float(us.max()),
        },
        duration_error=duration,
    )
    first = (
        f"; first: tick {int(ks[over[0]])}, {late[over[0]] * 1e3:.1f} ms late" if len(over) else ""
    )
    report.add(
        "timing",
        not len(over),
        f"{len(over)} of {len(ks)} ticks more than {tol.late * 1e3:g} ms late (worst"
        f" {late.max() * 1e3:.2f} ms){first}",
    )
    pe = report.figures["period_error_us"]
    report.notes.append(
        f"period error |dt_k - dt|: median {pe['p50']:.0f} us, p99 {pe['p99']:.0f} us, max"
        f" {pe['max']:.0f} us; duration error {duration * 1e3:+.3f} ms"
    )


def _report_ticks(
    stream: Stream, axis: str, reports: list[Report], n: int, named: bool
) -> np.ndarray:
    """The tick each report was taken after: the one it names (``named``: as it is), or
    counted (at most ``n``), else the last tick whose setpoint of ``axis`` precedes it in
    the log (-1: none yet)."""
    present = [(t[axis].frame.index, k) for k, t in enumerate(stream.ticks) if axis in t]
    idx = np.array([i for i, _k in present], dtype=np.int64)
    out = []
    for r in reports:
        if r.tick is not None:
            k = r.tick
        else:
            j = int(np.searchsorted(idx, r.frame.index)) - 1
            k = present[j][1] if j >= 0 else -1
        out.append(k if named else min(k, n))
    return np.array(out, dtype=np.int64)


UNTICKED_LATENCY = 0.1
"""s: how far behind the setpoints a report that names no tick (ODrive's) may be placed
for the continuity bound: a drive that reads its frames late sends a burst of them."""


def _reports_problem(axis, reps, ticks, reported, n, vmax, slack, dt, placed) -> str | None:
    """Why the reports of ``axis`` cannot be used: one not a number, one naming a tick
    outside the run or before the one before it, none near the end (after the last, more
    ticks than the drive ever left between two), or one that jumps farther than this
    stream moves it (2 vmax, SI/s, per tick between them, plus ``slack``)."""
    for r, x in zip(reps, reported, strict=True):
        if not math.isfinite(x):
            return f"{axis}: the report at frame {r.frame.index} is {r.raw}, not a position"
    bad = np.flatnonzero((ticks < -1) | (ticks > n))
    if len(bad):
        return f"{axis}: the report at frame {reps[bad[0]].frame.index} names tick {ticks[bad[0]]}"
    back = np.flatnonzero(np.diff(ticks) < 0)
    if len(back):
        j = int(back[0]) + 1
        at = reps[j].frame.index
        return f"{axis}: the report at frame {at} names tick {ticks[j]} after {ticks[j - 1]}"
    gaps = np.diff(np.r_[-1, ticks])
    if n - ticks[-1] > max(int(gaps.max()), 1):
        return (
            f"{axis}: no report after tick {int(ticks[-1])} of {n} (one every"
            f" {int(gaps.max())} ticks at most until then): the drive went quiet"
        )
    for j in range(1, len(reps)):
        span = (ticks[j] - ticks[j - 1]) * dt
        if placed:
            span = max(span, abs(reps[j].frame.t - reps[j - 1].frame.t)) + UNTICKED_LATENCY
        step = abs(reported[j] - reported[j - 1])
        if step > 2.0 * vmax * span + slack:
            return (
                f"{axis}: the report at frame {reps[j].frame.index} jumped by {step:.4g}"
                f" (this stream moves it at most {2.0 * vmax * span + slack:.4g} between"
                " the two)"
            )
    return None


def _positions(report, stream, reader, man: BuildManifest, playback: Playback, tol) -> None:
    """The reports against the commanded path: whether they can be used, tracking, final
    error, and theta(T) integrated over the reported path (the commanded path plus the
    reports' error, interpolated linearly in ticks between reports, held beyond them)."""
    rec = man.maneuvers[man.planned.index(report.maneuver)] if man.is_library else man.maneuvers[0]
    start, goal = rec.start.as_array(), rec.goal.as_array()
    n, dt = playback.ticks, playback.dt
    missing, final_bad, finals, tracking, unusable, counts = [], [], {}, {}, [], {}
    units = {"psi": "rad", "l": "m"}
    for i, a in enumerate(AXES):
        lsb = playback.axes[a].lsb
        table = playback.axes[a].table.astype(np.float64)
        commanded = start[i] + np.concatenate([[0.0], np.cumsum(table) * (lsb * dt)])
        reps = [r for r in stream.reports if r.axis == a]
        if not reps:
            missing.append(a)
            continue
        ticks = _report_ticks(stream, a, reps, n, reader.reports_name_ticks)
        nonzero = np.flatnonzero(table)
        moving = int(nonzero[0]) if len(nonzero) else n + 1
        before = [j for j, k in enumerate(ticks.tolist()) if k < moving]
        base = reps[before[-1]].raw if before else 0.0
        if not before:
            report.notes.append(f"{a}: no report before it moved: its start taken as the drive's 0")
        with np.errstate(invalid="ignore", over="ignore"):
            reported = start[i] + np.array([reader.to_si(a, r.raw - base, lsb, dt) for r in reps])
        vmax = float(np.abs(table).max()) * lsb
        slack = 4.0 * vmax * dt + 2.0 * reader.quantum(a, lsb, dt)
        placed = not reader.reports_name_ticks and reps[0].tick is None
        problem = _reports_problem(a, reps, ticks, reported, n, vmax, slack, dt, placed)
        counts[a] = len(reps)
        if problem is not None:
            unusable.append(problem)
            continue
        error = reported - commanded[ticks + 1]
        report.series[a] = Series(commanded, ticks, reported, error)
        during = (ticks >= 0) & (ticks <= n)
        tracking[a] = float(np.abs(error[during]).max()) if during.any() else 0.0
        # the last report, carried to the end by the commanded path (a CiA 402 drive
        # reports every tpdo_every SYNCs: its last may come a few ticks before the end)
        finals[a] = float(reported[-1] + commanded[n + 1] - commanded[ticks[-1] + 1] - goal[i])
        if ticks[-1] < n:
            report.notes.append(
                f"{a}: the last report is from tick {int(ticks[-1])}: carried"
                f" to tick {n} by the commanded path"
            )
        if abs(finals[a]) > tol.final[i]:
            final_bad.append(
                f"{a} ends {finals[a]:+.3g} {units[a]} from the goal (limit {tol.final[i]:g})"
            )
    report.figures.update(final_error=finals, tracking_error=tracking)
    if missing or unusable:
        why = f"no position report of {', '.join(missing)} in the log" if missing else ""
        report.add("position reports", False, why or _first(unusable, ""))
        report.add("final position", False, "not checked: the position reports failed")
        report.add(
            "theta(T) from the reported positions",
            False,
            "not checked: the position reports failed",
        )
        return
    report.add(
        "position reports",
        True,
        ", ".join(f"{counts[a]} of {a}" for a in AXES) + ", up to the end, none jumping",
    )
    report.add(
        "final position",
        not final_bad,
        _first(
            final_bad, ", ".join(f"{a} {finals[a]:+.3g} {units[a]} from the goal" for a in AXES)
        ),
    )
    track = ", ".join(f"{a} {tracking[a]:.3g} {units[a]}" for a in AXES)
    if tol.tracking is None:
        report.notes.append(f"tracking error (largest |reported - commanded|): {track}")
    else:
        bad = [a for i, a in enumerate(AXES) if tracking[a] > tol.tracking[i]]
        report.add(
            "tracking",
            not bad,
            f"largest |reported - commanded|: {track}"
            + (f" (limits {tol.tracking[0]:g} rad, {tol.tracking[1]:g} m)"),
        )
    theta = predicted_theta(man.robot, start, report.series, n)
    played = predicted_theta(man.robot, start, report.series, n, commanded_only=True)
    miss = theta - float(goal[2])
    report.figures.update(theta_predicted=theta, theta_miss=miss, theta_commanded=played)
    report.add(
        "theta(T) from the reported positions",
        abs(miss) <= tol.theta,
        f"theta(T) - goal = {miss:+.3g} rad ({math.degrees(miss):+.4f} deg; limit"
        f" {tol.theta:g} rad); the commanded path's {played - float(goal[2]):+.2g} rad",
    )


def reported_path(series: Series, n: int, commanded_only: bool = False) -> np.ndarray:
    """The axis' position at the end of each tick, index k + 1 for tick k and 0 the start
    ((N + 2,), SI): the commanded path plus the reports' error, linear between reports
    and from the start (error 0: the drive is at rest there), held after the last."""
    if commanded_only:
        return series.commanded
    ticks, error = np.r_[-1, series.ticks], np.r_[0.0, series.error]  # at rest at the start
    keep = np.r_[ticks[1:] != ticks[:-1], True]  # the last report of each tick
    grid = np.arange(-1, n + 1)
    return series.commanded + np.interp(grid, ticks[keep], error[keep])


def predicted_theta(
    robot, start, series: dict[str, Series], n: int, commanded_only: bool = False
) -> float:
    """theta(T) (rad) of the model along the reported psi and l: theta0 - integral of
    k(l) dpsi, both linear within a tick (4-point Gauss-Legendre per tick)."""
    psi = reported_path(series["psi"], n, commanded_only)
    l_path = reported_path(series["l"], n, commanded_only)
    x, w = np.polynomial.legendre.leggauss(4)
    frac = 0.5 * (x + 1.0)
    nodes = l_path[:-1, None] + np.diff(l_path)[:, None] * frac[None, :]
    mean_k = robot.k(nodes) @ (0.5 * w)
    return float(start[2] - np.sum(mean_k * np.diff(psi)))
