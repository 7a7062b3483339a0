"""The streamer's side of MIT-mode motors (``protocol: mit``): Ben Katz's mini-cheetah
protocol, as the CubeMars/T-motor AK series and Damiao motors speak it (frames:
:mod:`hopper_fw.canbus.mit`).

The motors send nothing unasked: every frame to a motor id gets one reply on
``bus.mit.master_id`` (motor id, position, velocity, current), and the replies are
what this link reads as heartbeats and position reports.  They state no mode and no
fault: a motor that stops replying, or a reply with a field at the end of its range
(the firmware clamps what it cannot express), is the fault.

Before anything moves, once the streamer has heard no other master: ``EXIT_MOTOR_MODE``
(no torque: a motor left holding by an earlier run is released) and ``ZERO_POSITION``
to each motor, so that the plan's positions count from where the leg is; every motor
answers both.  Arming: ``ENTER_MOTOR_MODE``, armed at its reply.  Each tick: one
command per motor (:func:`~hopper_fw.canbus.mit.stream_commands`): rest frames at ticks
0 and N, the velocity codes with their error carried between.  End: the motors stay in
motor mode, holding the end position under tick N's rest frame (a leg about to land
must not go limp).  Abort: a zero-torque command (kp = kd = 0, t_ff at the code nearest
0) to every motor, then ``EXIT_MOTOR_MODE``, which makes the current exactly 0.
"""

from __future__ import annotations

import math
import time

import can

from hopper_fw.axes import AXES
from hopper_fw.canbus import mit
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig
from hopper_fw.canbus.links import AnsweringLink
from hopper_fw.compiler.manifest import Playback
from hopper_fw.errors import InputError


def _frame(node: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=node, is_extended_id=False, data=data)


def motor_rad_per_lsb(config: BusConfig, manifest: Playback, axis: str) -> float:
    """Motor (output shaft) rad/s per table LSB of ``axis``: its gear ratio or lead."""
    ax = config.axis(axis)
    return 2.0 * math.pi * p.motor_rev_per_s(axis, manifest.axes[axis].lsb, ax.gear_ratio, ax.lead)


def plan_streams(config: BusConfig, manifest: Playback) -> dict[str, mit.MitStream]:
    """Each axis' command frames and their quantisation (InputError naming the axis for a
    value outside the motor's ranges)."""
    settings, out = config.mit, {}
    for a in AXES:
        scale = motor_rad_per_lsb(config, manifest, a)
        try:
            out[a] = mit.stream_commands(
                manifest.axes[a].table * scale, settings.ranges(), manifest.dt,
                settings.kd, settings.kp, settings.hold_kp,
            )  # fmt: skip
        except InputError as exc:
            raise InputError(f"{a} (motor {config.axis(a).node}): {exc.detail}") from None
    return out


class MitLink(AnsweringLink):
    """MIT mode: one command per motor and tick, its reply the motor's only report."""

    probe_frames = 2  # EXIT_MOTOR_MODE and ZERO_POSITION
    drives = "motors"

    def __init__(self, config: BusConfig, manifest: Playback) -> None:
        self.settings = config.mit
        self.ranges = self.settings.ranges()
        self.master_id = self.settings.master_id
        try:
            self.streams, self.problem = plan_streams(config, manifest), None
        except InputError as exc:
            self.streams, self.problem = {}, exc.detail
        self._vmax = {  # motor rad/s
            a: abs(motor_rad_per_lsb(config, manifest, a))
            * float(abs(manifest.axes[a].table).max())
            for a in AXES
        }
        super().__init__(config, manifest)

    def reset(self) -> None:
        super().reset()
        self._done = False

    def master_ids(self) -> dict[int, str]:
        return {n: f"{a}'s command" for a, n in self.nodes.items()}

    def _watched_ids(self, node: int) -> list[int]:
        return [self.master_id]

    probe_name = "EXIT_MOTOR_MODE and ZERO_POSITION"

    def _probe_frames(self) -> list[can.Message]:
        return [_frame(n, data) for n in self.nodes.values()
                for data in (mit.EXIT_MOTOR_MODE, mit.ZERO_POSITION)]  # fmt: skip

    def preflight_problem(self) -> str | None:
        return self.problem or super().preflight_problem()

    def preflight_notes(self) -> list[str]:
        if self.problem:
            return []
        r = self.ranges
        sent = self.settings.gains_sent()
        lines = [
            "gains as the 12-bit codes carry them: "
            + ", ".join(f"{k} {getattr(self.settings, k):g} -> {v:.6g}" for k, v in sent.items())
        ]
        half_p = 0.5 * (r.p_max - r.p_min) / ((1 << mit.P_BITS) - 1)
        for a in AXES:
            s, q = self.streams[a], self.streams[a].quantisation
            ff = (
                f"; with kp {self.settings.kp:g} the PD law pins it within"
                f" {s.feed_forward_error:.3g} rad of the plan"
                if s.feed_forward_error is not None
                else ""
            )
            lines.append(
                f"{a} (motor {self.nodes[a]}): v_des codes off by at most"
                f" {q.worst_velocity_error:.3g} rad/s per tick, integrating to"
                f" {q.drift:.3g} rad with the error carried ({q.drift_without_carry:.3g}"
                f" without){ff}; rest frames at {s.rests[0]:.3g} and {s.rests[1]:.6g} rad"
                f" (plan 0 and {s.positions[-1]:.6g}; within {half_p:.2g})"
            )
        return lines

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        if self.problem:
            raise ValueError(self.problem)
        return _frame(self.nodes[axis], self.streams[axis].commands[tick].pack())

    def _zero_torque(self) -> bytes:
        r = self.ranges
        near = {k: mit.nearest_code(0.0, *r.field(k)) for k in ("p", "v", "t")}
        return mit.Command(near["p"], near["v"], 0, 0, near["t"]).pack()

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        node = self.nodes[axis]
        return [_frame(node, self._zero_torque()), _frame(node, mit.EXIT_MOTOR_MODE)]

    def safe_stop_frames(self, tick: int) -> list[can.Message]:
        """Zero torque to every motor first, then each leaves motor mode."""
        stop = self._zero_torque()
        return [_frame(self.nodes[a], stop) for a in AXES] + [
            _frame(self.nodes[a], mit.EXIT_MOTOR_MODE) for a in AXES
        ]

    def arm(self) -> list[can.Message]:
        return [_frame(self.nodes[a], mit.ENTER_MOTOR_MODE) for a in AXES]

    def finish(self) -> list[can.Message]:
        self._done = True  # the motors hold tick N's rest: nothing more to send
        return []

    @classmethod
    def frames_per_second(cls, config: BusConfig, rate_hz: int) -> float:
        """A command per motor and tick, and its reply."""
        return 2.0 * len(AXES) * rate_hz

    @classmethod
    def bits_per_second(cls, config: BusConfig, rate_hz: int) -> float:
        """Per motor and tick an 8-byte command and a 6-byte reply, worst-case stuffing."""
        return len(AXES) * rate_hz * (p.frame_bits(8) + p.frame_bits(6))

    def _reply(self, msg: can.Message) -> tuple[str, mit.Reply] | None:
        if msg.arbitration_id != self.master_id or msg.is_extended_id or len(msg.data) < 6:
            return None
        reply = mit.unpack_reply(bytes(msg.data))
        axis = self._axis_of_node(reply.motor)
        return None if axis is None else (axis, reply)

    def heartbeat(self, msg):
        got = self._reply(msg)
        if got is None:
            return None
        axis, reply = got
        conflict = self._count_reply(axis)
        if conflict is not None:
            return conflict
        pos, vel, cur = reply.values(self.ranges)
        if self.commanded:
            ends = []
            fields = (("position", reply.p, mit.P_BITS, pos, "rad"),
                      ("velocity", reply.v, mit.V_BITS, vel, "rad/s"),
                      ("torque", reply.i, mit.I_BITS, cur, "Nm"))  # fmt: skip
            for name, code, bits, value, unit in fields:
                if code in (0, (1 << bits) - 1):
                    ends.append(f"{name} {value:.4g} {unit}")
            if ends:
                return (
                    axis,
                    "fault",
                    (
                        f"reply with {', '.join(ends)} at the end of its range (the firmware"
                        f" clamps what it cannot express): the motor is beyond it"
                    ),
                )
            if self._done:
                return axis, "ready", f"holding at {pos:.6g} rad"
            return axis, "armed", f"motor mode (reply at {pos:.6g} rad)"
        return axis, "ready", f"reply at {pos:.6g} rad"

    def position(self, msg):
        got = self._reply(msg)
        if got is None:
            return None
        axis, reply = got
        pos = reply.values(self.ranges)[0]
        at = msg.timestamp or time.time()
        # the motor follows the stream within 20 ms, and a held one within 0.05 rad
        slack = 2.0 * self._vmax[axis] * 0.02 + 0.05
        return axis, pos, self._jump(axis, at, pos, self._vmax[axis], slack, "rad in s")
