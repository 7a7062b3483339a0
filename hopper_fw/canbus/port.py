"""The bus as the streamer and the driver simulator use it: python-can's API, with a
fast path for python-can's SocketCAN bus.

On a one-CPU bench (or a busy flight computer) every system call is time taken
from the next tick: python-can's socketcan ``send`` adds a select() and a clock
read to each frame, and ``recv`` a select() and two clock reads.  The fast path
makes a frame one send() or one recvmsg() on the bus' own socket; any other
``can.BusABC`` goes through its own ``send``/``recv``.
"""

from __future__ import annotations

import errno
import socket
import struct

import can

_TIMEVAL = struct.Struct("@ll")
RECEIVE_BUFFER = 4 << 20  # bytes
SKIPPED_PER_READ = 256
"""Frames a non-waiting read of a software-filtered bus passes over at most."""


class BusPort:
    """Any python-can bus: frames go through ``bus.send`` and ``bus.recv``.

    ``live``: frames reach drivers (False only for :class:`DryRunPort`).
    """

    live = True
    marks_echo = True
    """Whether a frame this port sent and the bus hands back reads ``is_rx`` False (python-
    can's virtual bus, gs_usb, kvaser, pcan); SocketCAN marks every frame from this host
    so, its other sockets' too (a second streamer's)."""

    def __init__(self, bus: can.BusABC | None) -> None:
        self.bus = bus

    def prepare(self, msg: can.Message):
        """The frame in the form :meth:`send` takes (built once, before the run)."""
        return msg

    def send(self, prepared, timeout: float | None = None) -> None:
        """Sends, waiting at most ``timeout`` s for room (None: as the bus does)."""
        self.bus.send(prepared, timeout=timeout)

    def recv(self, timeout: float) -> can.Message | None:
        """A received frame, or None after ``timeout`` seconds (0: do not wait, and read
        past frames the bus' software filters drop, which python-can's ``recv(0)`` stops
        at: a flood of frames nobody reads must not hide the next one)."""
        if timeout:
            return self.bus.recv(timeout=timeout)
        bus = self.bus
        for _ in range(SKIPPED_PER_READ):
            msg, filtered = bus._recv_internal(timeout=0)
            if msg is None:
                return None
            if filtered or bus._matches_filters(msg):
                return msg
        return None

    def hide_own_frames(self) -> str | None:
        """Makes sure the bus does not hand this port its own frames back, for the run
        (python-can's ``receive_own_messages``), so that a frame received on one of the
        streamer's own IDs is another master's; returns why not when it cannot."""
        bus = self.bus
        if getattr(bus, "receive_own_messages", False):
            try:
                bus.receive_own_messages = False  # the virtual bus reads it at each send
            except AttributeError:
                pass
            self._restore = lambda: setattr(bus, "receive_own_messages", True)
        if getattr(bus, "receive_own_messages", False):
            return (
                "the bus hands the streamer its own frames back (receive_own_messages):"
                " another master could not be told from it; open the bus without it"
            )
        return None

    _restore = None

    def close(self) -> None:
        """Gives the bus back as it was."""
        if self._restore is not None:
            self._restore()


class DryRunPort(BusPort):
    """No bus: every frame is taken at once and nothing is ever received (a dry run,
    which runs the streamer's production path with the log as its only output)."""

    live = False

    def __init__(self) -> None:
        super().__init__(None)

    def send(self, prepared, timeout: float | None = None) -> None:
        pass

    def recv(self, timeout: float) -> can.Message | None:
        return None


class SocketcanPort(BusPort):
    """python-can's socketcan bus, on its own socket.

    ``wait`` None: :meth:`recv` never waits (the socket is non-blocking while the
    port is open); otherwise :meth:`recv` waits up to ``wait`` seconds (SO_RCVTIMEO,
    set once) whatever its ``timeout``.  A frame the bus' filters reject reads as None.
    """

    marks_echo = False

    def __init__(self, bus: can.BusABC, wait: float | None = None) -> None:
        from can.interfaces.socketcan.socketcan import build_can_frame, capture_message

        super().__init__(bus)
        self._build = build_can_frame
        self._capture = capture_message
        self._sock: socket.socket = bus.socket
        self._channel = bus.channel
        self._saved = (
            self._sock.gettimeout(),
            self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.size),
        )
        self._saved_rcvbuf: int | None = None
        if wait is None:
            self._sock.setblocking(False)
        else:
            self._grow_receive_buffer()
            sec, usec = divmod(max(1, round(wait * 1e6)), 1_000_000)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _TIMEVAL.pack(sec, usec))

    def _grow_receive_buffer(self, size: int = RECEIVE_BUFFER) -> None:
        """A waiting reader is a driver: let its socket hold ``size`` bytes of frames
        (about a second at 5 kHz), so a reader that a shared CPU holds up for a
        moment catches up instead of losing frames (SO_RCVBUFFORCE when permitted)."""
        self._saved_rcvbuf = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) // 2
        for opt in (getattr(socket, "SO_RCVBUFFORCE", 33), socket.SO_RCVBUF):
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, opt, size)
                return
            except OSError:
                continue

    def hide_own_frames(self) -> str | None:
        """CAN_RAW_RECV_OWN_MSGS off on the bus' socket while the port is open."""
        level, opt = (
            getattr(socket, "SOL_CAN_RAW", 101),
            getattr(socket, "CAN_RAW_RECV_OWN_MSGS", 4),
        )
        try:
            if self._sock.getsockopt(level, opt):
                self._sock.setsockopt(level, opt, 0)
                self._saved_own = 1
        except OSError as exc:
            return f"cannot read the socket's CAN_RAW_RECV_OWN_MSGS: {exc}"
        return None

    _saved_own = None

    def prepare(self, msg: can.Message):
        return self._build(msg)

    def send(self, prepared, timeout: float | None = None) -> None:
        """One send() on the non-blocking socket (``timeout`` has nothing to wait for)."""
        if self._sock.send(prepared) != len(prepared):
            raise OSError(errno.ENOBUFS, "short write")

    def recv(self, timeout: float) -> can.Message | None:
        try:
            msg = self._capture(self._sock)
        except can.CanOperationError as exc:
            if exc.error_code in (errno.EAGAIN, errno.EWOULDBLOCK):
                return None
            raise
        bus = self.bus
        if msg is None or not (getattr(bus, "_is_filtered", False) or bus._matches_filters(msg)):
            return None
        msg.channel = self._channel
        return msg

    def close(self) -> None:
        timeout, rcvtimeo = self._saved
        try:
            self._sock.settimeout(timeout)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, rcvtimeo)
            if self._saved_rcvbuf is not None:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._saved_rcvbuf)
            if self._saved_own is not None:
                self._sock.setsockopt(
                    getattr(socket, "SOL_CAN_RAW", 101),
                    getattr(socket, "CAN_RAW_RECV_OWN_MSGS", 4),
                    self._saved_own,
                )
        except OSError:
            pass  # the bus has been shut down meanwhile


def open_port(bus: can.BusABC | None, wait: float | None = None) -> BusPort:
    """The fastest port for ``bus`` (None: a :class:`DryRunPort`); ``wait`` as in
    :class:`SocketcanPort`."""
    if bus is None:
        return DryRunPort()
    try:
        from can.interfaces.socketcan.socketcan import SocketcanBus
    except ImportError:  # pragma: no cover - python-can without socketcan
        return BusPort(bus)
    if isinstance(bus, SocketcanBus) and getattr(bus, "socket", None) is not None:
        return SocketcanPort(bus, wait)
    return BusPort(bus)
