"""What the streamer says to the drivers, per protocol (the part that differs)."""

from __future__ import annotations

import math
import struct
import time
from abc import ABC, abstractmethod

import can
import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig
from hopper_fw.canbus.registry import lookup
from hopper_fw.compiler.manifest import Playback

EFF = 0x80000000
"""Marks a 29-bit frame ID among 11-bit ones (SocketCAN's CAN_EFF_FLAG): the keys of
:meth:`DriverLink.master_ids` and the IDs of :meth:`DriverLink._watched_ids`."""


def frame_key(msg: can.Message) -> int:
    """``msg``'s ID, with :data:`EFF` for a 29-bit one."""
    return msg.arbitration_id | (EFF if msg.is_extended_id else 0)


class LinkError(Exception):
    """A drive refused its configuration (the streamer aborts with the safe stop)."""


class DriverLink(ABC):
    """Frames of one protocol, and how to read the drivers' heartbeats."""

    heartbeat_interval: float | None = None
    """How often (s) one drive sends its heartbeat, for the duplicate check before arming
    (:meth:`~hopper_fw.canbus.watch.BusWatch.interval_problem`); None: not checked so."""
    heartbeat_interval_setting = ""
    """The setting that states :attr:`heartbeat_interval`, for the error."""
    reports_position_in_heartbeat = False
    """Whether a frame :meth:`heartbeat` reads may carry a position for :meth:`position`
    too (MIT mode's replies carry both)."""

    def __init__(self, config: BusConfig, manifest: Playback) -> None:
        self.config = config
        self.manifest = manifest
        self.nodes = {a: config.axis(a).node for a in AXES}
        self.reset()

    def reset(self) -> None:
        """Forgets everything of an earlier run: a link's state is per run."""
        self.commanded = False  # whether this run has sent anything that arms a drive
        self._reports: dict[str, tuple[float, float]] = {}  # axis: (at, value) of the last

    def begin_arming(self) -> None:
        """This run starts commanding the drives: from now on an armed state is its own,
        and a state or position that contradicts its commands is a second sender's."""
        self.commanded = True
        self._reports.clear()

    @abstractmethod
    def master_ids(self) -> dict[int, str]:
        """{frame ID: what it is} of every frame only a master sends: this link's own
        and the protocol's other host commands to these nodes (a 29-bit ID with
        :data:`EFF`).  One received from the bus is another master's (the streamer's
        socket does not get its own)."""

    def probe(self) -> list[can.Message]:
        """Frames sent once the streamer has listened and heard no other master: requests
        every drive answers, so that two drives on one node show (none by default)."""
        return []

    def probe_pending(self) -> list[str]:
        """The axes whose drive has not answered :meth:`probe` yet."""
        return []

    probe_name = "its probe"
    """What :meth:`probe` sends, for the error when a drive does not answer it."""

    @property
    def listen_period(self) -> float:
        """How long (s) the streamer listens before it arms: enough for two heartbeats of
        every sender, so that two of one node interleave (two heartbeat periods)."""
        period = self.heartbeat_interval or lookup(self.config.protocol).heartbeat_period
        return 2.0 * (period or 0.1) + 0.02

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

    def tick_tail(self, tick: int) -> list[can.Message]:
        """Frames sent after every axis' setpoint of ``tick`` (cia402: the SYNC)."""
        return []

    def safe_stop_frames(self, tick: int) -> list[can.Message]:
        """The safe stop, for every axis (without Estop): each axis' abort frames."""
        return [m for a in AXES for m in self.abort(a, tick)]

    def configure(self, bus: can.BusABC, listener=None, sent=None) -> None:
        """Configures the drives before arming, with the bus to itself (cia402: NMT, SDO,
        PDO mapping and the drive state machine), handing ``listener`` (a callable of
        ``can.Message``) every frame it reads meanwhile and ``sent`` every frame it
        sends (the run's log); raises LinkError when one refuses.  Nothing to do by
        default."""
        return None

    def estop(self) -> list[can.Message]:
        return []

    @abstractmethod
    def heartbeat(self, msg: can.Message) -> tuple[str, str, str] | None:
        """(axis, kind, detail) for a heartbeat (or another report of the drive's state),
        else None.  kind: 'ready', 'armed', 'fault', 'other'; 'busy': armed or running
        before this run armed it (another master's); 'conflict': two senders."""

    def position(self, msg: can.Message) -> tuple[str, float | int, str | None] | None:
        """(axis, position, why it cannot be this drive's) for a position report, else None."""
        return None

    def _jump(
        self, axis: str, at: float, value: float, rate: float, slack: float, units: str
    ) -> str | None:
        """Why a report of ``value`` at ``at`` cannot follow the last one of ``axis`` (None:
        it can): once this run commands the drives, it moves at most ``rate`` per unit of
        ``at`` (with a margin of 2), plus ``slack``; ``units``: "<value's> in <at's>"."""
        last = self._reports.get(axis)
        if not self.commanded:
            return None
        if not math.isfinite(value):
            return f"position report {value}: not a position"
        self._reports[axis] = (at, value)
        if last is None:
            return None
        step, span = abs(value - last[1]), abs(at - last[0])
        if step > 2.0 * rate * span + slack:
            unit, per = units.split(" in ")
            return (
                f"position report jumped by {step:.6g} {unit} in {span:.6g} {per} (this stream"
                f" moves it at most {2.0 * rate * span + slack:.6g}): two senders of its reports"
            )
        return None

    def receive_filters(self) -> list[dict]:
        """python-can filters for the frames the streamer reads: heartbeats, positions,
        and its own IDs (another master's frames on them)."""
        ids = list(dict.fromkeys(cid for n in self.nodes.values() for cid in self._watched_ids(n)))
        ids += sorted(set(self.master_ids()) - set(ids))
        return [
            {"can_id": cid & ~EFF, "can_mask": 0x1FFFFFFF, "extended": True}
            if cid & EFF
            else {"can_id": cid, "can_mask": 0x7FF, "extended": False}
            for cid in ids
        ]

    def _watched_ids(self, node: int) -> list[int]:
        return []

    @classmethod
    def frames_per_second(cls, config: BusConfig, rate_hz: int) -> float:
        """The bus-load model: frames/s while streaming at ``rate_hz``, worst case: one
        setpoint per axis and tick, and the drivers' heartbeats (10 Hz) and position
        reports (100 Hz)."""
        return len(AXES) * rate_hz + len(AXES) * (10.0 + 100.0)

    @classmethod
    def bits_per_second(cls, config: BusConfig, rate_hz: int) -> float:
        """Classic CAN's bits/s at ``rate_hz``, worst case: :meth:`frames_per_second`
        frames of 8 bytes, worst-case bit stuffing (a protocol of shorter frames says so)."""
        return cls.frames_per_second(config, rate_hz) * p.frame_bits(8)

    @classmethod
    def bus_load(cls, config: BusConfig, rate_hz: int) -> float:
        """The fraction of the bus the stream takes at ``rate_hz``, worst case:
        :meth:`bits_per_second` at the nominal bitrate (a CAN-FD protocol times its
        frames' two phases)."""
        return cls.bits_per_second(config, rate_hz) / config.bitrate

    def preflight_problem(self) -> str | None:
        """Why the drives as configured could not play the build as it is (None: they can)."""
        return None

    def preflight_notes(self) -> list[str]:
        """What the protocol does to the build's values (lines of text; none by default)."""
        return []

    def _axis_of_node(self, node: int) -> str | None:
        for a, n in self.nodes.items():
            if n == node:
                return a
        return None


HOPPER_STEPS = frozenset(
    {
        ("idle", "armed"),
        ("done", "armed"),
        ("aborted", "armed"),
        ("armed", "running"),
        ("armed", "aborted"),
        ("running", "done"),
        ("running", "aborted"),
        ("done", "idle"),  # a driver that disarms itself once its stream has ended
        ("aborted", "idle"),
    }
)
"""The hopper driver's state changes a streamer that armed it may see in its heartbeats
(into fault from anywhere besides): any other change, e.g. running back to armed, is a
second sender on the heartbeat's ID."""


def _alive_conflict(last: int | None, alive: int) -> bool:
    """Whether a 4-bit alive counter ``alive`` cannot follow ``last`` from one sender: a
    repeat, or a step back (by 8 or more mod 16).  A step forward of 2 to 7 is lost
    frames; two interleaved counters always show a repeat or a step back."""
    return last is not None and (alive - last) & 0x0F in (0, *range(8, 16))


class HopperLink(DriverLink):
    """The hopper protocol: setpoints in table LSB with tick, alive counter, flags, CRC-8."""

    # The alive counter of an axis' setpoints is its tick mod 16: frame k carries k & 0xF,
    # so every frame can be built before the run, and the abort frame that follows tick k
    # carries (k + 1) & 0xF like any next frame.

    def __init__(self, config: BusConfig, manifest: Playback) -> None:
        self._vmax = {a: int(np.abs(manifest.axes[a].table).max()) for a in AXES}
        super().__init__(config, manifest)

    def reset(self) -> None:
        super().reset()
        self._alive: dict[tuple[int, str], int] = {}  # (frame base, axis): last alive counter
        self._state: dict[str, str] = {}
        self._tick: dict[str, int] = {}  # axis: the last position report's tick, unwrapped

    def master_ids(self) -> dict[int, str]:
        ids = {}
        for a, n in self.nodes.items():
            ids[p.SETPOINT_BASE + n] = f"{a}'s setpoint"
            ids[p.COMMAND_BASE + n] = f"{a}'s command"
        return ids

    def _counter(self, base: int, axis: str, msg: can.Message) -> str | None:
        """Why the alive counter of ``msg`` (a frame of ``base``) cannot be one sender's."""
        alive, key = msg.data[6] & 0x0F, (base, axis)
        last = self._alive.get(key)
        self._alive[key] = alive
        if _alive_conflict(last, alive):
            return (
                f"alive counter {alive} after {last} on 0x{msg.arbitration_id:03X}: two"
                f" drivers on node {self.nodes[axis]}, a forger, or a driver that restarted"
            )
        return None

    def preflight_problem(self) -> str | None:
        """The drivers report the integer sum of the setpoints they applied in the position
        frame's int32: a table whose running sum leaves it could not be reported."""
        low, high = -(2**31), 2**31 - 1
        for a in AXES:
            sums = np.cumsum(self.manifest.axes[a].table, dtype=np.int64)
            out = np.flatnonzero((sums < low) | (sums > high))
            if len(out):
                k = int(out[0])
                return (
                    f"{a} (node {self.nodes[a]}): tick {k}: the sum of the setpoints,"
                    f" {int(sums[k])} LSB ticks, does not fit the position frame's int32"
                    f" [{low}, {high}]: use a coarser lsb"
                )
        return None

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        flags = (p.FLAG_FIRST if tick == 0 else 0) | (p.FLAG_LAST if last else 0)
        return p.encode_setpoint(self.nodes[axis], value, tick, tick & 0x0F, flags)

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        return [p.encode_setpoint(self.nodes[axis], 0, tick, tick & 0x0F, p.FLAG_ABORT)]

    def arm(self) -> list[can.Message]:
        return [p.encode_command(self.nodes[a], p.CMD_ARM) for a in AXES]

    def begin_arming(self) -> None:
        super().begin_arming()
        self._tick.clear()

    def _watched_ids(self, node: int) -> list[int]:
        return [p.HEARTBEAT_BASE + node, p.POSITION_BASE + node]

    def heartbeat(self, msg):
        axis = self._axis_of_node(msg.arbitration_id - p.HEARTBEAT_BASE)
        if axis is None or msg.is_extended_id:
            return None
        if not p.crc_ok(msg):
            return axis, "other", "heartbeat with a bad CRC"
        conflict = self._counter(p.HEARTBEAT_BASE, axis, msg)
        if conflict:
            return axis, "conflict", f"heartbeat {conflict}"
        state, fault, rejected, _acc = p.decode_heartbeat(msg)
        name = p.STATES.get(state, str(state))
        last, self._state[axis] = self._state.get(axis), name
        if name == "fault" or fault:
            return (
                axis,
                "fault",
                f"state {name}, fault {p.FAULTS.get(fault, fault)}, {rejected} frames rejected",
            )
        if not self.commanded:
            if name in ("armed", "running"):
                return axis, "busy", f"{name} before this run armed it"
        elif last not in (None, name) and (last, name) not in HOPPER_STEPS:
            return (
                axis,
                "conflict",
                (
                    f"heartbeat state went from {last} to {name}: two senders on"
                    f" 0x{msg.arbitration_id:03X} (two drivers on node {self.nodes[axis]},"
                    f" or a forger)"
                ),
            )
        if name in ("armed", "running"):
            return axis, "armed", name
        return axis, "ready" if name in ("idle", "done", "aborted") else "other", name

    def position(self, msg):
        axis = self._axis_of_node(msg.arbitration_id - p.POSITION_BASE)
        if axis is None or msg.is_extended_id or not p.crc_ok(msg):
            return None
        value, tick = p.decode_position(msg)
        problem = self._counter(p.POSITION_BASE, axis, msg)
        if problem is not None:
            return axis, value, f"position {problem}"
        if not self.commanded:
            return axis, value, None
        last = self._tick.get(axis)  # the tick, unwrapped near the last report's
        at = tick if last is None else last + ((tick - last + 0x8000) & 0xFFFF) - 0x8000
        self._tick[axis] = at
        # a driver that follows the stream moves at most max|table| LSB per tick
        vmax = self._vmax[axis]
        return axis, value, self._jump(axis, at, value, vmax, 2 * vmax, "LSB ticks in ticks")


class OdriveLink(DriverLink):
    """ODrive CANSimple (firmware 0.6.x): Set_Input_Vel in motor rev/s from the axis'
    gear ratio or lead, in velocity control.

    Arming, per axis: Clear_Errors, Set_Controller_Mode (VELOCITY_CONTROL with the
    profile's input mode), Set_Axis_State CLOSED_LOOP_CONTROL; armed once a heartbeat
    says closed loop with no error.  End: zero, then IDLE.  Abort: zero, IDLE (and
    Estop when asked).  A drive that reports an error, or leaves closed loop, once
    armed is a fault; before that, an error is what Clear_Errors is there for (a
    heartbeat sent before the drive read it may still carry it).
    """

    def __init__(self, config: BusConfig, manifest: Playback) -> None:
        super().__init__(config, manifest)
        self._scale = {}
        for a in AXES:
            ax = config.axis(a)
            self._scale[a] = p.motor_rev_per_s(a, manifest.axes[a].lsb, ax.gear_ratio, ax.lead)
        self._input_mode = p.ODRIVE_INPUT_MODE[config.odrive.input_mode]
        self.heartbeat_interval = config.odrive.heartbeat_ms / 1e3
        self.heartbeat_interval_setting = "bus.odrive.heartbeat_ms"
        self._vmax = {  # motor rev/s
            a: float(np.abs(manifest.axes[a].table).max()) * abs(self._scale[a]) for a in AXES
        }

    def reset(self) -> None:
        super().reset()
        self._armed: set[str] = set()
        self._finishing = False

    def master_ids(self) -> dict[int, str]:
        """Every CANSimple command a host sends (ODrive's DBC: the messages the drive
        receives), for both nodes; remote requests are watched by the streamer besides."""
        return {
            p.odrive_id(n, cmd): f"{a}'s {name}"
            for a, n in self.nodes.items()
            for cmd, name in p.ODRIVE_HOST_COMMANDS.items()
        }

    def rev_per_s(self, axis: str, value: int) -> float:
        return value * self._scale[axis]

    def preflight_problem(self) -> str | None:
        """With vel_ramp, the drive ramps Input_Vel at its vel_ramp_rate: a table that steps
        faster would not be played as compiled."""
        if self.config.odrive.input_mode != "vel_ramp":
            return None
        return ramp_problem(
            self.manifest, self._scale, self.config.odrive.vel_ramp_rate,
            "the drive's vel_ramp_rate",
            "raise vel_ramp_rate on the drive, or use input_mode: passthrough",
        )  # fmt: skip

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        return p.odrive_set_input_vel(self.nodes[axis], self.rev_per_s(axis, value), 0.0)

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        node = self.nodes[axis]
        self._finishing = True
        return [
            p.odrive_set_input_vel(node, 0.0, 0.0),
            p.odrive_set_axis_state(node, p.ODRIVE_IDLE),
        ]

    def arm(self) -> list[can.Message]:
        frames = []
        for a in AXES:
            node = self.nodes[a]
            frames += [
                p.odrive_clear_errors(node),
                p.odrive_set_controller_mode(node, p.ODRIVE_VELOCITY_CONTROL, self._input_mode),
                p.odrive_set_axis_state(node, p.ODRIVE_CLOSED_LOOP),
            ]
        return frames

    def finish(self) -> list[can.Message]:
        self._finishing = True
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
        if cmd != p.ODRIVE_HEARTBEAT or msg.is_extended_id:
            return None
        axis = self._axis_of_node(node)
        if axis is None:
            return None
        if len(msg.data) != p.ODRIVE_LENGTH[p.ODRIVE_HEARTBEAT]:
            return axis, "other", f"heartbeat of {len(msg.data)} bytes (the DBC has 8)"
        hb = p.decode_odrive_heartbeat(msg)
        state = f"state {hb.axis_state}"
        if hb.axis_error:
            error = f"axis error {p.odrive_error_text(hb.axis_error)}, {state}"
            if axis in self._armed and not self._finishing:
                return axis, "fault", error
            return axis, "other", error
        if hb.axis_state == p.ODRIVE_CLOSED_LOOP:
            if not self.commanded:
                return axis, "busy", "in closed loop before this run armed it"
            self._armed.add(axis)
            return axis, "armed", "closed loop"
        if axis in self._armed and not self._finishing:
            return axis, "fault", f"left closed loop ({state}, no error)"
        return axis, "ready", state

    def position(self, msg):
        node, cmd = p.odrive_split(msg.arbitration_id)
        if cmd != p.ODRIVE_ENCODER_ESTIMATES or len(msg.data) != 8:
            return None
        axis = self._axis_of_node(node)
        if axis is None:
            return None
        pos = struct.unpack("<ff", bytes(msg.data))[0]
        at = msg.timestamp or time.time()
        # the drive follows the stream within 20 ms, and a held motor within 0.05 rev
        slack = 2.0 * self._vmax[axis] * 0.02 + 0.05
        return axis, pos, self._jump(axis, at, pos, self._vmax[axis], slack, "rev in s")


class AnsweringLink(DriverLink):
    """A protocol whose drives send nothing unasked and answer every frame (mit, moteus):
    the replies are the heartbeats and the position reports, and the probe counts them,
    so that a second drive on one id shows as more replies than frames sent."""

    reports_position_in_heartbeat = True
    probe_frames = 1
    """Frames the probe sends each drive, each answered once."""
    drives = "drives"
    """What the protocol's drives are called, for the errors."""

    def reset(self) -> None:
        super().reset()
        self._replies: dict[str, int] = {}  # axis: replies since the probe
        self._probed = 0  # frames sent to each drive by the probe

    @abstractmethod
    def _probe_frames(self) -> list[can.Message]:
        """The probe: :attr:`probe_frames` frames to each drive."""

    def probe(self) -> list[can.Message]:
        self._replies.clear()
        self._probed = self.probe_frames
        return self._probe_frames()

    def probe_pending(self) -> list[str]:
        return [a for a in AXES if self._replies.get(a, 0) < self._probed]

    def _count_reply(self, axis: str) -> tuple[str, str, str] | None:
        """Counts a reply of ``axis``: the conflict when, before arming, it is one more
        than the probe's frames (None otherwise)."""
        count = self._replies[axis] = self._replies.get(axis, 0) + 1
        if not self.commanded and self._probed and count > self._probed:
            frames = "frame" if self._probed == 1 else "frames"
            return axis, "conflict", (
                f"{count} replies to {self._probed} {frames}: two {self.drives} answer to id"
                f" {self.nodes[axis]}"
            )  # fmt: skip
        return None

    def preflight_problem(self) -> str | None:
        """A drive that replies once a tick is silent only after more than two."""
        return reply_timeout_problem(self.config, self.manifest)


def ramp_problem(
    manifest: Playback, scale: dict[str, float], limit: float, setting: str, advice: str
) -> str | None:
    """Why a drive that ramps its velocity at ``limit`` (motor rev/s^2, named ``setting``)
    would not play the table as compiled (None: it would); ``scale``: motor rev/s per
    table LSB, per axis."""
    for a in AXES:
        steps = np.abs(np.diff(manifest.axes[a].table))
        need = float(steps.max()) * abs(scale[a]) * manifest.rate_hz
        if need > limit:
            return (
                f"{a}: the table steps at up to {need:.6g} rev/s^2, faster than {setting}"
                f" {limit:g} rev/s^2: it would not follow ({advice})"
            )
    return None


def reply_timeout_problem(config: BusConfig, manifest: Playback) -> str | None:
    """For drives whose only reports are the replies to each tick's command: why
    ``heartbeat_timeout`` could not tell a silent drive from the next tick's reply (None:
    it can; it must exceed two ticks)."""
    if config.heartbeat_timeout <= 2.0 * manifest.dt:
        return (
            f"heartbeat_timeout {config.heartbeat_timeout:g} s: the {config.protocol} drives"
            f" reply once a tick ({manifest.dt * 1e3:g} ms), so it must exceed two ticks"
        )
    return None


def make_link(config: BusConfig, manifest: Playback) -> DriverLink:
    """The streamer's link for ``config.protocol``, its class named by the registry."""
    return lookup(config.protocol).load("link")(config, manifest)
