"""Real-time helpers for the streamer's tick loop (Linux; harmless no-ops elsewhere).

* :func:`tight_timer_slack`: PR_SET_TIMERSLACK = 1 ns, or every wake-up is
  up to 50 us late by design;
* :class:`DeadlineSleeper`: sleeps until an absolute ``time.monotonic()``
  deadline with ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)``, so the
  deadline is exact (``time.sleep(d - now)`` adds the time between reading
  ``now`` and the sleep starting, which is a system call's worth of jitter);
* :class:`CpuLatencyRequest`: holds ``/dev/cpu_dma_latency`` at 0 us for the
  run (the kernel's PM QoS), so idle CPUs poll instead of entering sleep
  states whose exit latency delays the next tick; cyclictest does the same.
  It needs write access to the device (root), and is skipped without it.
"""

from __future__ import annotations

import ctypes
import errno
import os
import struct
import sys
import time

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_PR_SET_TIMERSLACK = 29


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True)
    except OSError:  # pragma: no cover - no C library to load
        return None


def tight_timer_slack() -> bool:
    """Asks the kernel to wake this thread on time (timer slack 1 ns); True when it took."""
    libc = _libc()
    try:
        return libc is not None and libc.prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except AttributeError:  # pragma: no cover
        return False


class DeadlineSleeper:
    """``sleep_until(t)``: returns at (not before) monotonic time ``t`` (s); at once if past."""

    def __init__(self) -> None:
        libc = _libc()
        self._sleep = getattr(libc, "clock_nanosleep", None) if libc is not None else None
        if (
            self._sleep is not None
            and time.get_clock_info("monotonic").implementation != "clock_gettime(CLOCK_MONOTONIC)"
        ):
            self._sleep = None  # pragma: no cover - time.monotonic is another clock here
        self._ts = _Timespec()
        self._ref = ctypes.byref(self._ts)

    @property
    def absolute(self) -> bool:
        """True when sleeps go to the kernel as absolute deadlines."""
        return self._sleep is not None

    def sleep_until(self, deadline: float) -> None:
        if self._sleep is None:
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            return
        ns = int(deadline * 1e9)
        self._ts.tv_sec, self._ts.tv_nsec = divmod(ns, 1_000_000_000)
        while self._sleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, self._ref, None) == errno.EINTR:
            pass  # a signal: its handler has run (Python's run at the next bytecode); sleep on


class CpuLatencyRequest:
    """/dev/cpu_dma_latency held at ``us`` microseconds from :meth:`acquire` to
    :meth:`release` (also a context manager); ``took`` tells whether it was in force."""

    PATH = "/dev/cpu_dma_latency"

    def __init__(self, us: int = 0) -> None:
        self.us = us
        self.took = False
        self._fd: int | None = None

    def acquire(self) -> bool:
        """Makes the request; False (and nothing changes) without write access."""
        if self._fd is not None:
            return True
        try:
            fd = os.open(self.PATH, os.O_WRONLY | os.O_CLOEXEC)
        except OSError:
            return False
        try:
            os.write(fd, struct.pack("=i", self.us))
        except OSError:
            os.close(fd)
            return False
        self._fd = fd
        self.took = True
        return True

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the file drops the request
            self._fd = None

    def __enter__(self) -> CpuLatencyRequest:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()
