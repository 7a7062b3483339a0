"""The streamer's side of mjbots moteus controllers (``protocol: moteus``): CAN-FD, the
register protocol, every command built by the PyPI package ``moteus`` itself
(``Controller.make_position``, ``make_stop``, ``make_query``) and every reply read by its
parser (``moteus.parse_registers``); imported only by this protocol, with the one-line
error naming the extra ``hopper-fw[moteus]``.

Before anything moves, once the streamer has heard no other master: a query to each
controller (mode, position, velocity, torque, voltage, temperature, fault), which every
controller answers.  Arming: ``make_stop`` (mode stopped, which clears a fault), armed
at a reply in mode stopped without a fault.  Each tick: ``make_position(position=nan,
velocity=..., accel_limit=..., query=True)``, velocity control in position mode, the
table's motor rev/s as float32 (0 exactly 0.0); every command asks for the reply that is
this link's heartbeat and position report.  End: tick N's zero velocity, then
``make_stop``.  Abort: zero velocity, then ``make_stop``, to every controller.  A reply
in mode fault, with a fault code, in mode timeout (the controller's own watchdog), or
stopped while it streams is a fault.
"""

from __future__ import annotations

import math
import time

import can
import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.canbus import moteus as m
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig
from hopper_fw.canbus.links import EFF, AnsweringLink, ramp_problem
from hopper_fw.compiler.manifest import Playback


def message(cmd) -> can.Message:
    """The CAN-FD frame of a ``moteus.Command``, as moteus' own transport frames it: ID
    ``0x8000 (reply) | source << 8 | destination | prefix << 16``, 29-bit once above
    0x7FF, the data padded with 0x50 to a CAN-FD length, bit rate switched."""
    cid = (0x8000 if cmd.reply_required else 0) | (cmd.source << 8) | cmd.destination
    cid |= cmd.can_prefix << 16
    return can.Message(arbitration_id=cid, is_extended_id=cid > 0x7FF, is_fd=True,
                       bitrate_switch=True, data=m.pad(cmd.data))  # fmt: skip


def _key(cid: int) -> int:
    return cid | (EFF if cid > 0x7FF else 0)


class MoteusLink(AnsweringLink):
    """moteus: one ``make_position`` per controller and tick, its reply the report."""

    drives = "controllers"

    def __init__(self, config: BusConfig, manifest: Playback) -> None:
        self._moteus = m.require_moteus()
        self._scale = {}  # motor rev/s per table LSB
        for a in AXES:
            ax = config.axis(a)
            self._scale[a] = p.motor_rev_per_s(a, manifest.axes[a].lsb, ax.gear_ratio, ax.lead)
        self.accel_limit = config.moteus.accel_limit
        self._vmax = {
            a: float(np.abs(manifest.axes[a].table).max()) * abs(self._scale[a]) for a in AXES
        }
        super().__init__(config, manifest)
        self._controllers = {a: self._moteus.Controller(id=n) for a, n in self.nodes.items()}

    def reset(self) -> None:
        super().reset()
        self._moving: set[str] = set()
        self._finishing = False
        self._parsed: tuple = (None, None)  # (the frame last read, what it was)

    def master_ids(self) -> dict[int, str]:
        ids = {}
        for a, n in self.nodes.items():
            for reply in (True, False):
                ids[_key(m.arbitration_id(0, n, reply))] = f"{a}'s command"
        return ids

    def _watched_ids(self, node: int) -> list[int]:
        return [_key(m.arbitration_id(node, 0, False))]

    def velocity(self, axis: str, value: int) -> float:
        """Table entry ``value`` of ``axis`` in motor rev/s."""
        return value * self._scale[axis]

    def _position(self, axis: str, rev_s: float) -> can.Message:
        cmd = self._controllers[axis].make_position(
            position=math.nan, velocity=rev_s, accel_limit=self.accel_limit, query=True
        )
        return message(cmd)

    def _stop(self, axis: str) -> can.Message:
        return message(self._controllers[axis].make_stop(query=True))

    probe_name = "a query"

    def _probe_frames(self) -> list[can.Message]:
        return [message(self._controllers[a].make_query()) for a in AXES]

    def preflight_problem(self) -> str | None:
        """With an acceleration limit, the controller ramps to each velocity at it: a table
        that steps faster would not be played as compiled."""
        if self.accel_limit is None:
            return super().preflight_problem()
        return super().preflight_problem() or ramp_problem(
            self.manifest, self._scale, self.accel_limit, "bus.moteus.accel_limit",
            "raise accel_limit, or leave it out",
        )  # fmt: skip

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        return self._position(axis, self.velocity(axis, value))

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        self._finishing = True
        return [self._position(axis, 0.0), self._stop(axis)]

    def safe_stop_frames(self, tick: int) -> list[can.Message]:
        """Zero velocity to every controller, then each stops."""
        self._finishing = True
        return [self._position(a, 0.0) for a in AXES] + [self._stop(a) for a in AXES]

    def arm(self) -> list[can.Message]:
        return [self._stop(a) for a in AXES]  # mode stopped clears a fault

    def finish(self) -> list[can.Message]:
        self._finishing = True
        return [self._stop(a) for a in AXES]

    @classmethod
    def frames_per_second(cls, config: BusConfig, rate_hz: int) -> float:
        """A command per controller and tick, and its reply."""
        return 2.0 * len(AXES) * rate_hz

    @classmethod
    def bus_load(cls, config: BusConfig, rate_hz: int) -> float:
        """Per controller and tick a command and its reply, each a CAN-FD frame timed at
        the nominal and the data bitrate (:func:`~hopper_fw.canbus.moteus.fd_frame_time`),
        at the lengths the moteus package makes them (with an acceleration limit, the
        longer command)."""
        mo = m.require_moteus()
        cmd = mo.Controller(id=1).make_position(position=math.nan, velocity=0.0,
                                                accel_limit=1.0, query=True)  # fmt: skip
        per_tick = m.fd_frame_time(len(cmd.data), config.bitrate, config.fd_data_bitrate)
        per_tick += m.fd_frame_time(cmd.expected_reply_size, config.bitrate,
                                    config.fd_data_bitrate)  # fmt: skip
        return len(AXES) * rate_hz * per_tick

    def _reply(self, msg: can.Message):
        """(axis, the reply's registers by the package's parser) of a reply, else None;
        parsed once for :meth:`heartbeat` and :meth:`position` both."""
        if self._parsed[0] is msg:
            return self._parsed[1]
        got = None
        source, dest, _ = m.split_id(msg.arbitration_id)
        axis = self._axis_of_node(source)
        fit = msg.is_fd and not msg.arbitration_id & 0x8000 and not msg.arbitration_id >> 16
        if fit and axis is not None and dest == 0:
            got = axis, self._moteus.parse_registers(bytes(msg.data)).response
        self._parsed = (msg, got)
        return got

    def heartbeat(self, msg):
        got = self._reply(msg)
        if got is None:
            return None
        axis, regs = got
        conflict = self._count_reply(axis)
        if conflict is not None:
            return conflict
        if m.MODE not in regs:
            return axis, "other", "a reply without its mode"
        mode, fault = int(regs[m.MODE]), int(regs.get(m.FAULT, 0))
        name = m.MODES.get(mode, str(mode))
        state = f"mode {name}" + (f", fault {fault}" if fault else "")
        if mode == m.MODE_FAULT or fault:
            return axis, ("fault" if self.commanded else "other"), state
        if not self.commanded:
            if mode == m.POSITION_MODE:
                return axis, "busy", "in position mode before this run armed it"
            return axis, "ready", state
        if mode == m.POSITION_MODE:
            self._moving.add(axis)
            return axis, "armed", state
        if mode == m.STOPPED:
            if self._finishing:
                return axis, "ready", state
            if axis in self._moving:
                return axis, "fault", f"{state} while it streams"
            return axis, "armed", state
        if self._finishing:
            return axis, "ready", state
        return axis, "fault", state  # timeout (its watchdog), or a mode nobody asked for

    def position(self, msg):
        got = self._reply(msg)
        if got is None or m.POSITION not in got[1]:
            return None
        axis, regs = got
        pos = float(regs[m.POSITION])
        at = msg.timestamp or time.time()
        # the controller follows the stream within 20 ms, and a stopped one within 0.05 rev
        slack = 2.0 * self._vmax[axis] * 0.02 + 0.05
        return axis, pos, self._jump(axis, at, pos, self._vmax[axis], slack, "rev in s")
