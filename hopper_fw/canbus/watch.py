"""What the streamer reads from the bus between ticks, and what it trusts of it.

The bus is shared: another master (a second laptop, a second streamer, a logger
replaying a capture), two drivers flashed with one node id, a forged frame.  The
protocols' CRC and alive counters catch corruption, loss, reordering and stale
frames of the one sender they expect; they cannot tell a second sender that gets
them right.  What gives it away is that it is there:

* **a frame on an ID this streamer sends** (setpoints, commands, SYNC, NMT, RPDOs,
  SDO requests) that it did not send.  SocketCAN hands a socket the frames of every
  other socket on the bus but not its own unless asked (``CAN_RAW_RECV_OWN_MSGS``,
  python-can's ``receive_own_messages``; :meth:`~hopper_fw.canbus.port.BusPort.
  hide_own_frames` turns it off for the run), so every such frame received is
  another master's;
* **two senders of one node's frames**: heartbeats whose alive counters interleave
  or whose states go back (the link's rules, reported as ``"conflict"``), heartbeats
  closer together than the drive's period allows (:meth:`BusWatch.interval_problem`,
  before arming), or a position report that jumps further than the stream could
  have moved it.

:class:`BusWatch` keeps the first of each as the cause; the streamer's checks turn
it into a refusal to arm (nothing sent) before arming, and a safe stop after.
"""

from __future__ import annotations

import time

import can

from hopper_fw.axes import AXES
from hopper_fw.canbus.links import DriverLink, frame_key

INTERVAL_FRACTION = 0.75
"""Before arming, two heartbeats of one node closer than this fraction of the drive's
heartbeat period are two senders: two senders of period P at any phase give gaps
whose smaller is at most P / 2, and one sender's never shrink below P (it schedules
the next from the last)."""


class BusWatch:
    """Collects heartbeats, position reports and alarms, drained from the bus between
    ticks; times in seconds.

    The streamer polls in its own thread rather than running python-can's
    Notifier: a second Python thread would compete for the GIL right when a
    tick's deadline comes.
    """

    def __init__(self, link: DriverLink, log=None) -> None:
        self.link = link
        self.log = log
        self.master_ids = link.master_ids()
        self.last: dict[str, float] = {}
        self.status: dict[str, tuple[str, str]] = {}
        self.positions: dict[str, float | int] = {}
        self.errors: list[str] = []
        self.master: str | None = None  # the first frame another master sent
        self.conflict: dict[str, str] = {}  # axis: the first sign of two senders
        self.listening: float | None = None  # since when (wall clock, s) beats are kept
        self.beats: dict[str, list[tuple[float, bytes]]] = {a: [] for a in AXES}

    def on_message_received(self, msg: can.Message) -> None:
        if self.log is not None:
            self.log(msg)
        name = self.master_ids.get(frame_key(msg))
        if name is not None or msg.is_remote_frame:  # drivers answer requests, never ask
            if self.master is None:
                what = (
                    "a remote request" if msg.is_remote_frame else f"data {bytes(msg.data).hex()}"
                )
                name = f" ({name}, {what})" if name else f" ({what})"
                self.master = (
                    f"another master on the bus: a frame on 0x{msg.arbitration_id:03X}{name}"
                    f" that this streamer did not send"
                )
            return
        hb = self.link.heartbeat(msg)
        if hb is not None:
            axis, kind, detail = hb
            self.last[axis] = time.monotonic()
            if kind == "conflict":
                self.conflict.setdefault(axis, detail)
                return
            if self.listening is not None and not self.link.commanded:
                self.beats[axis].append((_arrival(msg), bytes(msg.data)))
            if self.status.get(axis, ("",))[0] != "fault":  # the first fault is the cause
                self.status[axis] = (kind, detail)
            if not self.link.reports_position_in_heartbeat or kind == "fault":
                return  # (a fault's report is not a position to judge)
        pos = self.link.position(msg)
        if pos is not None:
            axis, value, problem = pos
            self.positions[axis] = value
            if problem is not None:
                self.conflict.setdefault(axis, problem)

    def on_error(self, exc: Exception) -> None:
        self.errors.append(str(exc))

    def drain(self, port, limit: int | None = 32) -> None:
        """Reads what the bus has already received, without waiting: at most ``limit``
        frames (None: all).  On a port whose bus marks the echo of its own frames
        (``port.marks_echo``: ``is_rx`` False), those are passed over."""
        n = 0
        while limit is None or n < limit:
            n += 1
            try:
                msg = port.recv(0)
            except (can.CanError, OSError) as exc:
                self.on_error(exc)
                return
            if msg is None:
                return
            if port.marks_echo and not msg.is_rx:
                continue  # this streamer's own frame, handed back by the adapter
            self.on_message_received(msg)

    def arming(self) -> None:
        """From now on only what the drivers report after this run's arm command counts:
        every status read so far but a fault is forgotten."""
        for axis in AXES:
            if self.status.get(axis, ("",))[0] != "fault":
                self.status.pop(axis, None)

    def listen(self, port) -> None:
        """Reads what waits on the bus, then keeps every heartbeat's arrival time and
        data from now until arming (frames that waited would all arrive at once)."""
        self.drain(port, None)
        self.listening = time.time()

    def interval_problem(self) -> tuple[str, str] | None:
        """(axis, why) when a node's heartbeats since :meth:`listen` cannot be one
        drive's (None otherwise): two alike closer together than the drive sends them
        (the link's ``heartbeat_interval``, s), or a state that flips back (A, B, A) while
        nothing commands it.  A drive's own change of state may send one at once: a gap
        counts only between two heartbeats alike to the one before them."""
        period = self.link.heartbeat_interval
        if period is None:
            return None
        node = "two drives answer to node {}"
        for axis in AXES:
            beats = sorted(self.beats[axis])
            # a pair of alike heartbeats counts only after one alike too: the first after a
            # change may be the drive's at-once report of it, and the next periodic one close
            close = [
                b[0] - a[0]
                for before, a, b in zip(beats, beats[1:], beats[2:], strict=False)
                if before[1] == a[1] == b[1] and b[0] - a[0] < INTERVAL_FRACTION * period
            ]
            if close:
                return axis, (
                    f"two heartbeats alike {min(close) * 1e3:.0f} ms apart, but its drive sends"
                    f" one every {period * 1e3:.0f} ms ({self.link.heartbeat_interval_setting}): "
                    + node.format(self.link.nodes[axis])
                )
            states = [data for _t, data in beats]
            changes = [b for a, b in zip(states, states[1:], strict=False) if a != b]
            seen = states[:1] + changes
            if len(seen) != len(set(seen)):
                return axis, (
                    f"its heartbeats flip between states ({len(changes)} changes in"
                    f" {len(beats)} heartbeats) while nothing commands it: "
                    + node.format(self.link.nodes[axis])
                )
        return None


def _arrival(msg: can.Message) -> float:
    """When ``msg`` arrived (wall clock, s): its receive stamp when that is on this
    host's wall clock (SocketCAN's kernel stamp, the virtual bus'), else now (an
    adapter that stamps frames with its own clock, or not at all)."""
    now = time.time()
    stamp = msg.timestamp
    return stamp if stamp and abs(stamp - now) < 1.0 else now
