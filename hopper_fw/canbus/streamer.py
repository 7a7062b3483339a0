"""Plays a compiled build to the motor drivers over any ``can.BusABC``.

Ticks run on absolute deadlines of a monotonic clock (tick k at t0 + k dt),
so the run does not drift: the streamer sleeps (``clock_nanosleep`` to an
absolute time) until ``spin`` before each deadline and polls the clock for
the rest, which takes the kernel's wake-up jitter out of the tick at the
cost of at most a quarter of each period; never a busy-wait that would
starve the drivers on a shared CPU.

Before it arms anything the streamer listens (:mod:`~hopper_fw.canbus.watch`) and
refuses a bus that is not its own: another master, a driver already running, two
drivers on one node.  Whatever ends a run early once something is armed
(SIGINT/SIGTERM through :meth:`Streamer.request_stop`, a driver fault, a lost
heartbeat, another master, a bus error, a late tick), :meth:`Streamer.run` delivers
the safe stop, a zero setpoint to every axis (with the abort flag, and Estop when
asked), retrying a bus that is down until ``options.stop_deadline``, then raises
:class:`StreamError` saying whether it was delivered; before, it sends nothing.
"""

from __future__ import annotations

import errno
import struct
import time
from dataclasses import dataclass, field

import can
import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.canbus.config import LOG_FORMATS, BusConfig, StreamOptions
from hopper_fw.canbus.links import LinkError, make_link
from hopper_fw.canbus.port import BusPort, open_port
from hopper_fw.canbus.realtime import CpuLatencyRequest, DeadlineSleeper, tight_timer_slack
from hopper_fw.canbus.registry import lookup
from hopper_fw.canbus.watch import BusWatch
from hopper_fw.compiler.manifest import (
    NEVER_VERIFIED,
    Playback,
    source_mismatches,
    table_crc32,
    verification_problem,
)
from hopper_fw.errors import InputError, StreamError, StreamInterruptedError, VerifyError

PROBE_WAIT = 0.1
"""How long (s) the streamer waits for a second answer to a probe, once every drive has
answered (for the first it waits up to ``options.arm_timeout``)."""


@dataclass(frozen=True)
class StreamStats:
    """What a finished run measured; times in seconds, from the monotonic clock."""

    frames_sent: int
    ticks: int
    late_ticks: int
    max_lateness: float
    period_error_p50: float
    period_error_p99: float
    period_error_max: float
    duration: float
    expected_duration: float
    send_retries: int
    positions: dict = field(default_factory=dict)
    cpu_latency_held: bool = False
    listened: float = 0.0

    def timing_lines(self, cpu_latency_us: int | None) -> list[str]:
        """The run's timing (and the drivers' last positions) as lines of text, for the
        CLI; ``cpu_latency_us``: the PM QoS latency asked for (None: not asked)."""
        us = 1e6
        lines = [
            f"  duration        {self.duration:.6f} s (nominal {self.expected_duration:.6f} s)",
            f"  late ticks      {self.late_ticks} (largest lateness"
            f" {self.max_lateness * us:.0f} us)",
            f"  period error    p50 {self.period_error_p50 * us:.0f} us, p99"
            f" {self.period_error_p99 * us:.0f} us, max {self.period_error_max * us:.0f} us",
        ]
        if cpu_latency_us is not None:
            held = f"held at {cpu_latency_us} us (PM QoS)"
            lines.append(
                "  cpu latency     "
                + (
                    held
                    if self.cpu_latency_held
                    else "not held (no write access to /dev/cpu_dma_latency)"
                )
            )
        if self.positions:
            lines.append(
                "  driver position " + ", ".join(f"{a} {v}" for a, v in self.positions.items())
            )
        if self.listened:
            lines.append(
                f"  shared bus      listened {self.listened:.2f} s before arming: no other"
                f" master, one driver per node"
            )
        return lines


class _AbortError(Exception):
    def __init__(self, reason: str, interrupted: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.interrupted = interrupted


class _TickClock:
    """Waits for each tick's deadline (monotonic, s) and keeps the record: the start
    time of every tick, how many were late and the largest lateness."""

    def __init__(self, spin: float, options: StreamOptions) -> None:
        self.sleeper = DeadlineSleeper()
        self.spin = spin
        self.late_abort = options.late_abort
        self.late_threshold = options.late_threshold
        self.times: list[float] = []
        self.late = 0
        self.worst = 0.0
        self.t0 = 0.0

    def wait(self, k: int, deadline: float) -> float:
        """Returns at tick ``k``'s deadline (the time then); a tick later than the bound
        raises :class:`_AbortError`."""
        self.sleeper.sleep_until(deadline - self.spin)
        now = time.monotonic()
        while now < deadline:  # the last ``spin`` seconds: poll the clock
            now = time.monotonic()
        lateness = now - deadline
        if lateness > self.late_abort:
            raise _AbortError(
                f"tick {k} started {lateness * 1e3:.1f} ms late "
                f"(bound {self.late_abort * 1e3:g} ms)"
            )
        if lateness > self.late_threshold:
            self.late += 1
        self.worst = max(self.worst, lateness)
        self.times.append(now)
        return now

    def stamp(self, now: float) -> float | None:
        """The log time of a frame sent at ``now``: None, the wall clock at sending."""
        return None

    def record(self, dt: float) -> dict:
        """The run's timing, as :class:`StreamStats` fields (``dt``: the period, s)."""
        times = np.array(self.times)
        periods = np.diff(times) if len(times) > 1 else np.zeros(1)
        err = np.abs(periods - dt)
        return {
            "ticks": len(times),
            "late_ticks": self.late,
            "max_lateness": self.worst,
            "period_error_p50": float(np.percentile(err, 50)),
            "period_error_p99": float(np.percentile(err, 99)),
            "period_error_max": float(err.max()),
            "duration": float(times[-1] - times[0]) if len(times) else 0.0,
        }


class _NominalClock(_TickClock):
    """A dry run's clock: every tick starts at its deadline, at once, and the log
    shows the nominal times (from 1e9 s, so that a log viewer sorts them)."""

    def wait(self, k: int, deadline: float) -> float:
        self.times.append(deadline)
        return deadline

    def stamp(self, now: float) -> float | None:
        return 1e9 + now - self.t0


def check_verified(build) -> None:
    """A build (BuildManifest) whose verification record vouches for exactly its content
    and files, or InputError (exit 2: never verified) or VerifyError (exit 4)."""
    unverified = verification_problem(build)
    if unverified == NEVER_VERIFIED:
        raise InputError(
            f"{build.directory}: refusing to stream: {unverified}; run `hopper-fw"
            f" verify {build.directory}` first (or make it with `hopper-fw build`)"
        )
    if unverified:
        raise VerifyError(f"pre-flight: {unverified}: verify it again")
    edited = source_mismatches(build)
    if edited:
        raise VerifyError(
            f"pre-flight: the build's files changed since it was made ({', '.join(edited)}):"
            f" rebuild it"
        )


def preflight(manifest: Playback, config: BusConfig, options: StreamOptions) -> float:
    """Checks the artifact (CRC, zero ends) and the bus load; returns the load (fraction).

    Raises :class:`InputError` (exit 2) for a build that was never verified and
    :class:`VerifyError` (exit 4) when something does not check.
    """
    check_verified(manifest.manifest)
    crc = table_crc32([(manifest.axes[a].table, manifest.axes[a].type) for a in AXES])
    if crc != manifest.crc32:
        raise VerifyError(
            f"pre-flight: the tables' CRC32 0x{crc:08x} does not match the "
            f"build's 0x{manifest.crc32:08x}"
        )
    for a in AXES:
        t = manifest.axes[a].table
        if t[0] != 0 or t[-1] != 0:
            raise VerifyError(
                f"pre-flight: {a} table does not start and end at exactly 0 ({t[0]}, {t[-1]})"
            )
    problem = make_link(config, manifest).preflight_problem()
    if problem:
        raise VerifyError(f"pre-flight: {problem}")
    entry = lookup(config.protocol)
    load = entry.load("bus_load")(config, manifest.rate_hz)  # fraction of the bus
    if load > options.max_bus_load:
        data = f", data phase {config.fd_data_bitrate} bit/s" if entry.fd else ""
        raise VerifyError(
            f"pre-flight: worst-case bus load {load:.0%} at {config.bitrate} bit/s{data}"
            f" (worst-case bit stuffing) exceeds {options.max_bus_load:.0%}; lower rate_hz"
            f" or raise the bitrate"
        )
    return load


def preflight_notes(manifest: Playback, config: BusConfig) -> list[str]:
    """What the protocol does to the build's values, for the pre-flight's report (MIT
    mode: the 12-bit velocity codes' error and drift, the rest frames' positions)."""
    return make_link(config, manifest).preflight_notes()


def open_log(path: str, fmt: str = "candump"):
    """A python-can writer of format ``fmt`` (never chosen by the file's suffix);
    InputError when the format is unknown or the file cannot be created."""
    writers = {
        "candump": "CanutilsLogWriter",
        "asc": "ASCWriter",
        "blf": "BLFWriter",
        "csv": "CSVWriter",
        "trc": "TRCWriter",
    }
    if fmt not in writers:
        raise InputError(f"unknown log format {fmt!r}; expected one of {', '.join(LOG_FORMATS)}")
    try:
        return getattr(can, writers[fmt])(path)
    except OSError as exc:
        raise InputError(f"{path}: cannot write the log: {exc.strerror or exc}") from None


def _buffer_full(exc: Exception) -> bool:
    code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
    return code in (errno.ENOBUFS, errno.EAGAIN) or "Transmit buffer full" in str(exc)


class Streamer:
    """Streams ``manifest``'s tables over ``bus`` (None: dry run, the log only)."""

    def __init__(
        self,
        bus: can.BusABC | None,
        manifest: Playback,
        config: BusConfig,
        options: StreamOptions | None = None,
        log_path: str | None = None,
        log_format: str = "candump",
    ) -> None:
        self.bus = bus
        self.manifest = manifest
        self.config = config
        self.options = options or StreamOptions()
        self.link = make_link(config, manifest)
        self.log_path = log_path
        self.log_format = log_format
        self._stop: tuple[str, bool] | None = None
        self._logger = None
        self.frames_sent = 0
        self.retries = 0
        self.next_tick = 0
        self._streaming = False  # tick 0 has gone out
        self._listened = 0.0  # how long (s) it listened before arming
        self._tick_timeout = 1.0 / manifest.rate_hz  # a send that waits longer: the bus
        self._port: BusPort = open_port(None)  # until run() opens the bus
        channel = getattr(bus, "channel", None) if bus is not None else "dryrun"
        self._channel = channel if isinstance(channel, str) and " " not in channel else "can0"

    @property
    def spin_window(self) -> float:
        """How long (s) before each deadline the streamer stops sleeping and polls the
        clock: ``options.spin``, at most a quarter of the period."""
        return min(self.options.spin, 0.25 / self.manifest.rate_hz)

    def request_stop(self, reason: str, interrupted: bool = False) -> None:
        """Asks a running stream to stop safely at the next tick (safe from signal handlers)."""
        self._stop = (reason, interrupted)

    # --- logging ------------------------------------------------------------
    def _log(self, msg: can.Message) -> None:
        if self._logger is None:
            return
        if not msg.timestamp:
            msg.timestamp = time.time()
        if not isinstance(msg.channel, str) or " " in msg.channel or not msg.channel:
            msg.channel = self._channel
        self._logger.on_message_received(msg)

    # --- sending ------------------------------------------------------------
    def _send(
        self, msg: can.Message, until: float, prepared=None, stamp: float | None = None
    ) -> None:
        """Sends, retrying a full transmit buffer until ``until`` (monotonic), and at least
        once whatever the clock says (a stall of this process is not a full buffer); the
        log shows ``stamp`` (None: the wall clock when sent)."""
        msg.is_rx = False
        if prepared is None:
            prepared = self._port.prepare(msg)
        first = True
        while True:
            try:
                self._port.send(prepared, self._tick_timeout)
                self.frames_sent += 1
                if self._logger is not None:
                    msg.timestamp = time.time() if stamp is None else stamp
                    self._log(msg)
                return
            except (can.CanError, OSError) as exc:
                if _buffer_full(exc) and (first or time.monotonic() < until):
                    first = False
                    self.retries += 1
                    time.sleep(0.00005)
                    continue
                if _buffer_full(exc):
                    raise _AbortError("transmit buffer full for a whole tick") from None
                raise _AbortError(f"bus error: {exc}") from None

    def _deliver(self, msg: can.Message, timeout: float) -> None:
        """Sends ``msg`` once, waiting at most ``timeout`` s for room (no retry); logs it
        once it is on the bus, and gives the log up when that fails (it must not keep the
        safe stop off the bus)."""
        msg.is_rx = False
        self._port.send(self._port.prepare(msg), timeout)
        self.frames_sent += 1
        if self._logger is not None:
            msg.timestamp = time.time()
            try:
                self._log(msg)
            except Exception:  # the log failed: the frames go on without it
                self._close_log()

    def _safe_stop(self) -> str:
        """Delivers the safe stop (each axis' zero setpoint with the abort flag, or the
        protocol's stop sequence; Estop if asked) in order, retrying a frame the bus does
        not take (down, full) until ``options.stop_deadline`` has passed; returns the
        words for the final line: delivered, or not.  Nothing here raises."""
        try:
            frames = self.link.safe_stop_frames(self.next_tick & 0xFFFF)
            if self.config.estop_on_abort:
                frames += self.link.estop()
        except Exception as exc:  # a bug: say so, the drivers' watchdogs must act
            return (
                f"could not build the safe stop ({type(exc).__name__}: {exc}); the drivers'"
                f" watchdogs must stop them"
            )
        start = time.monotonic()
        deadline = start + self.options.stop_deadline
        sent, failure = 0, None
        for m in frames:
            while True:
                try:
                    self._deliver(m, max(0.001, min(0.05, deadline - time.monotonic())))
                    sent += 1
                    break
                except Exception as exc:  # the bus does not take it (yet)
                    failure = exc
                    if time.monotonic() >= deadline:
                        break
                    time.sleep(0.005)
        if sent == len(frames):
            waited = time.monotonic() - start
            late = (
                f", {waited:.2f} s later, once the bus took frames again"
                if failure is not None and waited > 0.05
                else ""
            )
            return f"zero setpoints delivered to every axis{late}"
        down = (
            getattr(failure, "errno", None) == errno.ENETDOWN
            or getattr(failure, "error_code", None) == errno.ENETDOWN
            or "Network is down" in str(failure)
        )
        why = "the bus is down" if down else f"the bus takes no frames ({failure})"
        return (
            f"could not deliver the safe stop ({sent} of {len(frames)} frames went out within"
            f" {self.options.stop_deadline:g} s): {why}; the drivers' watchdogs must stop them"
        )

    def _close_log(self) -> None:
        """Stops the log writer; a log that cannot be flushed (full disk) is given up
        quietly: it must not replace the run's own outcome."""
        logger, self._logger = self._logger, None
        if logger is not None:
            try:
                logger.stop()
            except Exception:  # the run's result or error stands
                pass

    # --- the run ------------------------------------------------------------
    def _check(self, watch: BusWatch, now: float, running: bool) -> None:
        if self._stop is not None:
            raise _AbortError(*self._stop)
        if watch.errors:
            raise _AbortError(f"bus error: {watch.errors[0]}")
        if watch.master is not None:
            raise _AbortError(watch.master)
        for axis in AXES:
            node = self.link.nodes[axis]
            if axis in watch.conflict:
                raise _AbortError(f"two senders for {axis} (node {node}): {watch.conflict[axis]}")
            kind, detail = watch.status.get(axis, ("", ""))
            if kind == "busy":
                raise _AbortError(
                    f"{axis} (node {node}) is {detail}: another master is running it (or"
                    f" a run that was killed left it so: reset the drive)"
                )
            if kind == "fault":
                raise _AbortError(f"driver fault on {axis} (node {node}): {detail}")
            last = watch.last.get(axis)
            if running and last is not None and now - last > self.config.heartbeat_timeout:
                raise _AbortError(
                    f"lost heartbeat of {axis} (node {node}): none for "
                    f"{now - last:.2f} s (timeout {self.config.heartbeat_timeout} s)"
                )

    def _wait_for(self, watch: BusWatch, kind: str, what: str) -> None:
        deadline = time.monotonic() + self.options.arm_timeout
        while True:
            watch.drain(self._port)
            now = time.monotonic()
            self._check(watch, now, running=False)
            missing = [
                a
                for a in AXES
                if watch.status.get(a, ("",))[0] != kind
                and not (kind == "ready" and a in watch.status)
            ]
            if not missing:
                return
            if now > deadline:
                nodes = ", ".join(
                    f"{a} (node {self.link.nodes[a]}"
                    + (f"; last: {watch.status[a][1]}" if a in watch.status else "")
                    + ")"
                    for a in missing
                )
                raise _AbortError(f"no {what} from {nodes} within {self.options.arm_timeout} s")
            time.sleep(0.005)

    def run(self) -> StreamStats:
        """Streams every tick; raises StreamError (exit 5) or StreamInterruptedError (130)."""
        man = self.manifest
        n = man.ticks
        opts = self.options
        self.link.reset()  # a run's state is its own: a Streamer may run again
        self.frames_sent = self.retries = self.next_tick = 0
        self._streaming, self._listened = False, 0.0
        if self.log_path:
            self._logger = open_log(self.log_path, self.log_format)
        self._port = open_port(self.bus)
        live = self._port.live
        clock = (_TickClock if live else _NominalClock)(self.spin_window, opts)
        qos = CpuLatencyRequest(opts.cpu_latency_us or 0)
        try:
            try:
                frames = self._prepare_frames(n)  # before arming: nothing moves if one fails
            except (ValueError, ArithmeticError, struct.error) as exc:
                raise StreamError(
                    f"cannot build the setpoint frames ({exc}); nothing was sent"
                ) from None
            try:
                watch = BusWatch(self.link, self._log if self._logger else None)
                if live:
                    tight_timer_slack()
                    if opts.cpu_latency_us is not None:
                        qos.acquire()
                    self._arm(watch)
                else:  # a dry run arms nothing, but logs what a run would send
                    self.link.begin_arming()
                self._stream(watch, clock, frames)
                for m in self.link.finish():
                    self._send(m, time.monotonic() + 0.01)
                positions = self._final_positions(watch) if live else {}
            except _AbortError as abort:
                self._abort(abort.reason, abort.interrupted)
            except KeyboardInterrupt:
                self._abort("interrupted", True)
            except Exception as exc:  # whatever fails once armed: the safe stop
                self._abort(f"{type(exc).__name__}: {exc}", False)
        finally:
            qos.release()
            self._port.close()
            self._close_log()
            self._stop = None  # asked of this run (one asked before it started stops it)
        return StreamStats(
            frames_sent=self.frames_sent,
            expected_duration=n / man.rate_hz,
            send_retries=self.retries,
            positions=positions,
            cpu_latency_held=qos.took,
            listened=self._listened,
            **clock.record(1.0 / man.rate_hz),
        )

    def _abort(self, reason: str, interrupted: bool):
        """The safe stop once anything was armed, then the error (exit 5, or 130 when
        interrupted).  Before that nothing is sent: not even abort frames, to drives that
        may be another master's."""
        cls = StreamInterruptedError if interrupted else StreamError
        if not self.link.commanded:
            raise cls(
                f"stopped before arming: {reason}; nothing was armed; no setpoint was sent"
            ) from None
        outcome = self._safe_stop()
        if not self._streaming:
            where = "while arming"
        elif self.next_tick > self.manifest.ticks:
            where = "after the last setpoint"
        else:  # ticks 0 .. next_tick - 1 went out
            where = f"at tick {self.next_tick}"
        raise cls(f"aborted {where}: {reason}; {outcome}") from None

    def _arm(self, watch: BusWatch) -> None:
        """Filters the bus; listens (:meth:`_listen`) and refuses a shared bus; configures
        the drives; waits for every driver's heartbeat, arms them and waits until each
        reports armed after this run's arm command."""
        self.bus.set_filters(self.link.receive_filters())
        problem = self._port.hide_own_frames()
        if problem is not None:
            raise _AbortError(problem)
        self._listen(watch)
        try:  # (cia402: canopen reads the bus meanwhile, and hands the watch every frame)
            self.link.configure(self.bus, watch.on_message_received,
                                self._log if self._logger else None)  # fmt: skip
        except LinkError as exc:
            raise _AbortError(str(exc)) from None
        self._wait_for(watch, "ready", "heartbeat")
        watch.arming()
        self.link.begin_arming()
        for m in self.link.arm():
            self._send(m, time.monotonic() + 0.01)
        self._wait_for(watch, "armed", "armed heartbeat")

    def _listen(self, watch: BusWatch) -> None:
        """Before anything that arms: reads the bus for the link's listen period (two
        heartbeats of every drive, or ``options.listen``), then sends the link's probes
        and waits for their answers, and refuses (raises :class:`_AbortError`) a bus on
        which another master sends, a driver already runs, or two drivers answer to one
        node."""
        watch.listen(self._port)
        start = time.monotonic()
        self._read_for(watch, max(self.link.listen_period, self.options.listen or 0.0))
        probes = self.link.probe()  # only on a bus no other master was heard on
        for m in probes:
            self._send(m, time.monotonic() + 0.01)
        if probes:  # every drive's answer, then PROBE_WAIT more for a second one
            end = time.monotonic() + self.options.arm_timeout
            while (pending := self.link.probe_pending()) and time.monotonic() < end:
                self._read_for(watch, 0.005)
            if pending:
                nodes = ", ".join(f"{a} (node {self.link.nodes[a]})" for a in pending)
                raise _AbortError(
                    f"no answer from {nodes} to {self.link.probe_name} within"
                    f" {self.options.arm_timeout} s"
                )
            self._read_for(watch, PROBE_WAIT)
        duplicate = watch.interval_problem()
        if duplicate is not None:
            axis, why = duplicate
            raise _AbortError(f"two senders for {axis} (node {self.link.nodes[axis]}): {why}")
        self._listened = time.monotonic() - start

    def _read_for(self, watch: BusWatch, seconds: float) -> None:
        """Reads the bus for ``seconds``, checking as before arming."""
        end = time.monotonic() + seconds
        while (now := time.monotonic()) < end:
            watch.drain(self._port)
            self._check(watch, now, running=False)
            time.sleep(0.005)
        watch.drain(self._port)
        self._check(watch, time.monotonic(), running=False)

    def _stream(self, watch: BusWatch, clock: _TickClock, frames: list) -> None:
        """The tick loop: each tick's frames at its deadline; heartbeats and faults are
        read every ~5 ms, after the frames (never delaying a tick)."""
        rate = self.manifest.rate_hz
        dt = 1.0 / rate
        drain_every = max(1, rate // 200)
        t0 = clock.t0 = time.monotonic() + self.options.start_delay
        for k, row in enumerate(frames):
            self.next_tick = k
            deadline = t0 + k * dt
            now = clock.wait(k, deadline)
            until, stamp = max(deadline, now) + dt, clock.stamp(now)
            self._streaming = True
            for msg, prepared in row:
                self._send(msg, until, prepared, stamp)
            self.next_tick = k + 1  # tick k is out: a stop from here is the next frame
            if k % drain_every == 0:
                watch.drain(self._port)
                self._check(watch, now, running=True)
            elif self._stop is not None:
                raise _AbortError(*self._stop)
        watch.drain(self._port)  # a fault in the last ticks, since the last drain
        self._check(watch, time.monotonic(), running=True)

    def _prepare_frames(self, n: int) -> list:
        """Every setpoint frame of the run (ticks 0..n), built before tick 0:
        [(message, wire form)] per tick."""
        tables = {a: self.manifest.axes[a].table.tolist() for a in AXES}
        frames = []
        for k in range(n + 1):
            row = []
            for a in AXES:
                msg = self.link.setpoint(a, k, tables[a][k], k == n)
                row.append((msg, self._port.prepare(msg)))
            for msg in self.link.tick_tail(k):
                row.append((msg, self._port.prepare(msg)))
            frames.append(row)
        return frames

    def _final_positions(self, watch: BusWatch) -> dict:
        """Waits briefly for the drivers' final position reports; a fault reported after
        the last setpoint still fails the run (through the safe stop)."""
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            watch.drain(self._port)
            self._check(watch, time.monotonic(), running=False)
            if all(watch.status.get(a, ("",))[0] == "ready" for a in AXES):
                break
            time.sleep(0.005)
        return dict(watch.positions)
