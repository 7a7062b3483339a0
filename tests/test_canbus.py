"""The streamer and the driver simulators on python-can's in-process virtual bus."""

import errno
import math
import threading
import time
from dataclasses import replace

import can
import cantools
import numpy as np
import pytest

from hopper_fw.canbus import BusConfig, Streamer, StreamOptions, make_driver, preflight
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.dbc import generate_dbc
from hopper_fw.canbus.port import BusPort
from hopper_fw.cli import main
from hopper_fw.compiler.manifest import read_manifest
from hopper_fw.errors import InputError, StreamError, StreamInterruptedError, VerifyError

from .conftest import PAPER_PROFILE

_channel = iter(range(10**6))


@pytest.fixture(scope="module")
def build(golden_build):
    return read_manifest(golden_build)


SETPOINT_IDS = (
    {p.SETPOINT_BASE + n for n in (1, 2)}
    | {p.odrive_id(n, p.ODRIVE_SET_INPUT_VEL) for n in (1, 2)}
    | {0x200 + n for n in (1, 2)}  # cia402: RPDO1
)


NODES = (1, 2)
"""The rig's drivers: psi at node 1, l at node 2; the stream sends one setpoint to each per
tick, in this order."""


def _is_heartbeat(node):
    """Whether a frame is the heartbeat of the driver at ``node`` (any protocol's)."""
    ids = {p.HEARTBEAT_BASE + node, p.odrive_id(node, p.ODRIVE_HEARTBEAT)}  # cia402: 0x700 + n
    return lambda m: m.arbitration_id in ids


class Rig:
    """Two simulated drivers and a recorder on one virtual channel.

    Faults are injected at a tick of the stream, in the streamer's own thread
    (:meth:`at_tick`): the rig's ``bus``, the one the streamer is given, counts the
    setpoints the streamer sends, so an action runs between two ticks however far the
    recorder (or a driver) lags the bus on a loaded host.  Each driver's frames go out
    through the rig (``sent``), which can cut a driver off the bus at once (:meth:`kill`).
    The drivers' watchdog is off unless a test asks for it (``watchdog``): the hooks hold
    the streamer between ticks, and a loaded host stalls it; neither is a fault a test
    injects.
    """

    def __init__(self, manifest, protocol="hopper", fault_after=None, **kw):
        self.channel = f"t{next(_channel)}"
        self.stop = threading.Event()
        self.results = {}
        self.recorder = can.Bus(interface="virtual", channel=self.channel)
        self.bus = can.Bus(interface="virtual", channel=self.channel)  # sees the first heartbeats
        self._bus_send = self.bus.send
        self.bus.send = self._streamer_send
        self._hooks = {}  # tick: [action]; progress of the stream, not wall-clock time
        self._setpoints = 0  # setpoint frames the streamer has sent
        self.frames = []
        self._rec = threading.Thread(target=self._record, daemon=True)
        self._rec.start()
        self.threads = {}
        self.drivers = {}
        self.sent = {}  # node (key): the frames its driver put on the bus, in order
        self._wires = {}  # node: the lock each of its sends holds
        self._cut = set()  # nodes cut off the bus
        # key: the node, or 100 + node for a second driver on it (``duplicates``)
        keyed = [(n, n) for n in NODES] + [(100 + n, n) for n in kw.get("duplicates", ())]
        for key, node in keyed:
            bus = can.Bus(interface="virtual", channel=self.channel)
            self._wire(key, bus)  # before the driver exists: canopen sends from __init__
            drv = make_driver(
                protocol,
                bus,
                node,
                rate_hz=manifest.rate_hz,
                watchdog_timeout=kw.get("watchdog"),
                fault_after_ticks=fault_after if key == 1 else None,
                **kw.get("driver", {}),
            )
            self.drivers[key] = drv
            t = threading.Thread(target=self._run, args=(key, drv, bus), daemon=True)
            self.threads[key] = (t, threading.Event())
            t.start()

    def _wire(self, node, bus):
        """Every frame of the driver at ``node`` (its thread's, canopen's heartbeat
        producer's) goes out holding one lock, and is kept in ``sent``; once the node is
        cut, none goes out."""
        send, lock, sent = bus.send, threading.Lock(), []
        self._wires[node], self.sent[node] = lock, sent

        def wired(msg, timeout=None):
            with lock:
                if node in self._cut:
                    return
                send(msg, timeout)
                sent.append(msg)

        bus.send = wired

    def _run(self, node, drv, bus):
        own = self.threads[node][1] if node in self.threads else None
        while own is None:
            time.sleep(0.001)
            own = self.threads.get(node, (None, None))[1]
        stop = threading.Event()

        def watch():
            while not (self.stop.is_set() or own.is_set()):
                time.sleep(0.002)
            stop.set()

        threading.Thread(target=watch, daemon=True).start()
        self.results[node] = drv.run(stop=stop, once=True, timeout=30)
        bus.shutdown()

    def kill(self, node):
        """The driver at ``node`` dies: once this returns, nothing of it reaches the bus
        (its wire is cut under the lock its sends hold) and its thread has ended."""
        with self._wires[node]:
            self._cut.add(node)
        thread, own = self.threads[node]
        own.set()
        thread.join(timeout=30)
        assert not thread.is_alive(), f"the driver at node {node} did not stop"

    def at_tick(self, tick, action):
        """Runs ``action`` in the streamer's thread just before tick ``tick`` goes out:
        every frame of ticks 0 .. tick - 1 is on the bus, none of tick's.  The streamer
        waits for it; an action that raises aborts the stream (the safe stop)."""
        self._hooks.setdefault(tick, []).append(action)

    def _streamer_send(self, msg, timeout=None):
        if msg.arbitration_id in SETPOINT_IDS:
            tick, first = divmod(self._setpoints, len(NODES))
            self._setpoints += 1
            if first == 0:
                for action in self._hooks.pop(tick, []):
                    action()
        self._bus_send(msg, timeout)

    def wait_sent(self, node, match, what, since=0):
        """From a hook: waits until the driver at ``node`` has put a frame that ``match``
        accepts on the bus (among ``sent[node][since:]``).  It is then in the streamer's
        receive queue, which the streamer reads to its end at the checks of its next few
        ticks: the stream waits for the driver, however far the driver lags."""
        end = time.monotonic() + 30  # a bound for a driver that never does, not a margin
        while not any(match(m) for m in self.sent[node][since:]):
            assert time.monotonic() < end, f"the driver at node {node} never sent {what}"
            time.sleep(0.001)

    def _pending(self, node):
        """Whether a frame of the driver at ``node`` waits in the streamer's receive queue."""
        ids = {m.arbitration_id for m in self.sent[node]}
        queue = self.bus.queue  # python-can's virtual bus: the frames not yet received
        with queue.mutex:
            return any(m.arbitration_id in ids for m in queue.queue)

    def lose_heartbeat(self, node, tick, timeout):
        """At tick ``tick`` the driver at ``node`` dies (:meth:`kill`); at the first tick
        after which the streamer has read every frame it ever sent (none waits in its
        receive queue), the streamer is held there once for more than ``timeout``, its
        heartbeat timeout, and until every other driver has sent a heartbeat since the
        hold began.  The heartbeat it last read of the dead node was read before the hold,
        the others' wait to be read after it: its check at the next tick that drains the
        bus (at most 5 ms of stream later) finds that node's heartbeat lost, and only
        that one's; no wall-clock margin against the stream's end.  The hold makes those
        ticks late by as much, far within the tests' late_abort."""

        def hold(k):
            if self._pending(node):  # the streamer has not read them yet: a tick later
                self.at_tick(k + 1, lambda: hold(k + 1))
                return
            others = {n: len(self.sent[n]) for n in NODES if n not in self._cut}
            end = time.monotonic() + 1.1 * timeout
            while (left := end - time.monotonic()) > 0:
                time.sleep(left)
            for other, since in others.items():
                self.wait_sent(other, _is_heartbeat(other), "a heartbeat", since)

        def die():
            self.kill(node)
            hold(tick)

        self.at_tick(tick, die)

    def _record(self):
        while not self.stop.is_set():
            m = self.recorder.recv(timeout=0.01)
            if m is not None:
                self._keep(m)

    def _keep(self, m):
        self.frames.append(m)

    def close(self):
        """Once the streamer has returned: waits for the drivers' threads, then reads the
        recorder's queue to its end (the recorder thread may lag the bus on a loaded host:
        a pause before stopping it would lose the last frames)."""
        for t, _ in self.threads.values():
            t.join(timeout=5)
        self.stop.set()
        self._rec.join()
        while (m := self.recorder.recv(0)) is not None:
            self._keep(m)
        self.recorder.shutdown()
        self.bus.shutdown()

    def setpoints(self, node):
        return [
            p.decode_setpoint(m) for m in self.frames if m.arbitration_id == p.SETPOINT_BASE + node
        ]


def test_crc8_j1850_check_value():
    assert p.crc8_j1850(b"123456789") == 0x4B  # the catalogued check value
    m = p.encode_setpoint(1, -1234, 7, 3, p.FLAG_FIRST)
    assert p.crc_ok(m)
    bad = bytearray(m.data)
    bad[0] ^= 1
    assert not p.crc_ok(can.Message(arbitration_id=m.arbitration_id, data=bad))
    # the ID is covered too
    assert not p.crc_ok(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data))


def test_dbc_decodes_with_cantools(build):
    dbc = generate_dbc(BusConfig(), {a: build.axes[a].lsb for a in ("psi", "l")}, build.rate_hz)
    db = cantools.database.load_string(dbc, "dbc")
    sp = db.get_message_by_name("setpoint_psi")
    assert [s.name for s in sp.signals][:2] == ["velocity", "tick"]
    m = p.encode_setpoint(1, -1234, 77, 3, p.FLAG_LAST)
    d = db.decode_message(m.arbitration_id, m.data)
    assert d["velocity"] == pytest.approx(-1234 * 1e-4) and d["tick"] == 77 and d["last"] == 1
    pos = db.decode_message(
        *(lambda m: (m.arbitration_id, m.data))(p.encode_position(2, 25_000_000, 5000, 1))
    )
    assert pos["position"] == pytest.approx(0.25)
    hb = db.decode_message(0x701, p.encode_heartbeat(1, 4, 2, 1, 9, 0).data)
    assert hb["state"] == "fault" and hb["fault"] == "sequence"


@pytest.mark.parametrize("protocol", ["hopper", "odrive"])
def test_end_to_end_on_the_virtual_bus(short_build, protocol):
    rig = Rig(short_build, protocol)
    cfg = BusConfig(protocol=protocol)
    stats = Streamer(rig.bus, short_build, cfg, StreamOptions(late_abort=5.0)).run()
    rig.close()
    n = short_build.ticks
    assert stats.ticks == n + 1 and stats.frames_sent >= 2 * (n + 1)
    for node, axis in ((1, "psi"), (2, "l")):
        table = short_build.axes[axis].table
        res = rig.results[node]
        assert res["accepted"] == n + 1 and res["rejected"] == 0, res
        if protocol == "hopper":
            assert res["state"] == "done"
            assert res["position"] == int(table.sum())  # exact: integer zero-order hold
            sps = rig.setpoints(node)
            assert [s.value for s in sps] == table.tolist()
            assert [s.tick for s in sps] == list(range(n + 1))
        else:
            ax = cfg.axis(axis)
            scale = p.motor_rev_per_s(axis, short_build.axes[axis].lsb, ax.gear_ratio, ax.lead)
            want = float(table.sum()) * scale / short_build.rate_hz
            assert res["position_rev"] == pytest.approx(want, rel=1e-6, abs=1e-9)


def _last_setpoints(rig):
    out = {}
    for node in (1, 2):
        sps = rig.setpoints(node)
        out[node] = sps[-1]
    return out


def _fault_heartbeat(node):
    """Whether a frame is the hopper driver at ``node``'s heartbeat in state fault."""
    return lambda m: (
        m.arbitration_id == p.HEARTBEAT_BASE + node and p.decode_heartbeat(m)[0] == p.STATE["fault"]
    )


def test_driver_fault_aborts_with_zero_setpoints(short_build):
    rig = Rig(short_build, fault_after=200)  # node 1 faults at its 200th setpoint, tick 199
    rig.at_tick(200, lambda: rig.wait_sent(1, _fault_heartbeat(1), "a fault heartbeat"))
    with pytest.raises(StreamError, match="driver fault on psi"):
        Streamer(rig.bus, short_build, BusConfig(), StreamOptions(late_abort=5.0)).run()
    rig.close()
    last = _last_setpoints(rig)
    assert all(sp.value == 0 and sp.flags & p.FLAG_ABORT for sp in last.values())
    assert rig.results[1]["fault"] == "injected"
    assert rig.results[2]["state"] == "aborted"


def test_lost_heartbeat_aborts(short_build):
    rig = Rig(short_build)
    cfg = BusConfig()  # heartbeat timeout 0.3 s
    streamer = Streamer(rig.bus, short_build, cfg, StreamOptions(late_abort=5.0))
    rig.lose_heartbeat(2, 50, cfg.heartbeat_timeout)  # the stream waits for the timeout
    with pytest.raises(StreamError, match="lost heartbeat of l"):
        streamer.run()
    rig.close()
    assert all(sp.value == 0 and sp.flags & p.FLAG_ABORT for sp in _last_setpoints(rig).values())


def test_request_stop_is_an_interrupt_with_zero_setpoints(short_build):
    rig = Rig(short_build)
    streamer = Streamer(rig.bus, short_build, BusConfig(), StreamOptions(late_abort=5.0))
    rig.at_tick(100, lambda: streamer.request_stop("SIGINT", True))
    with pytest.raises(StreamInterruptedError, match="aborted at tick 101: SIGINT") as info:
        streamer.run()
    assert info.value.exit_code == 130
    rig.close()
    assert all(sp.value == 0 and sp.flags & p.FLAG_ABORT for sp in _last_setpoints(rig).values())


class _InjectedError(Exception):
    """An unexpected failure, injected."""


@pytest.mark.parametrize("where", ["frame building", "send", "log write", "KeyboardInterrupt"])
def test_any_failure_once_armed_ends_in_the_safe_stop(short_build, tmp_path, monkeypatch, where):
    # issue 10: not only the streamer's own aborts: whatever raises after arming
    rig = Rig(short_build)
    log = str(tmp_path / "run.log") if where == "log write" else None
    streamer = Streamer(rig.bus, short_build, BusConfig(), StreamOptions(late_abort=5.0), log)
    calls = {"n": 0}
    if where == "frame building":  # a frame that cannot be built: nothing may move
        setpoint = streamer.link.setpoint

        def failing(axis, k, value, last):
            if k == 300:
                raise OverflowError("float too large to pack with f format")
            return setpoint(axis, k, value, last)

        monkeypatch.setattr(streamer.link, "setpoint", failing)
    elif where in ("send", "KeyboardInterrupt"):
        port_send = BusPort.send

        def send(self, prepared, timeout=None):
            calls["n"] += 1
            if calls["n"] == 400:  # once, in the middle of the stream
                raise _InjectedError("injected") if where == "send" else KeyboardInterrupt
            port_send(self, prepared, timeout)

        monkeypatch.setattr(BusPort, "send", send)
    else:  # the log's disk fills up 150 ticks in
        rig.at_tick(150, lambda: calls.update(n=1))

        class FullDisk(can.Printer):
            def on_message_received(self, msg):
                if calls["n"]:
                    raise OSError(28, "No space left on device")

        monkeypatch.setattr(can, "CanutilsLogWriter", lambda path: FullDisk())
    expected = StreamInterruptedError if where == "KeyboardInterrupt" else StreamError
    with pytest.raises(expected) as info:
        streamer.run()
    rig.close()
    msg = str(info.value)
    assert "\n" not in msg
    if where == "frame building":
        assert "nothing was sent" in msg
        assert not rig.setpoints(1) and not rig.setpoints(2)  # built before arming
        commands = (p.COMMAND_BASE + 1, p.COMMAND_BASE + 2)
        assert not [m for m in rig.frames if m.arbitration_id in commands]
        return
    assert "zero setpoints delivered to every axis" in msg
    last = _last_setpoints(rig)
    assert all(sp.value == 0 and sp.flags & p.FLAG_ABORT for sp in last.values()), last
    assert all(r["state"] == "aborted" for r in rig.results.values()), rig.results


def test_no_heartbeat_aborts_before_streaming(short_build):
    bus = can.Bus(interface="virtual", channel=f"t{next(_channel)}")
    with pytest.raises(StreamError, match="no heartbeat from psi"):
        Streamer(bus, short_build, BusConfig(), StreamOptions(arm_timeout=0.2)).run()
    bus.shutdown()


class FlakyBus(can.BusABC):
    """Fails with ENOBUFS on some sends, like a full socketcan transmit queue."""

    def __init__(self, fail_every=7, **kw):
        super().__init__(channel="flaky", **kw)
        self.sent = []
        self.calls = 0
        self.fail_every = fail_every

    def send(self, msg, timeout=None):
        self.calls += 1
        if self.calls % self.fail_every == 0:
            raise can.CanOperationError("Transmit buffer full", error_code=errno.ENOBUFS)
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        time.sleep(timeout or 0)
        return None, False


def test_full_transmit_buffer_is_retried_within_the_tick(short_build):
    bus = FlakyBus()
    streamer = Streamer(bus, short_build, BusConfig(), StreamOptions(late_abort=5.0))
    streamer._wait_for = lambda *a: None  # no drivers on this bus
    streamer.link.arm = lambda: []
    stats = streamer.run()
    assert stats.send_retries > 0
    sp = [m for m in bus.sent if m.arbitration_id == p.SETPOINT_BASE + 1]
    assert [p.decode_setpoint(m).value for m in sp] == short_build.axes["psi"].table.tolist()


def test_a_transmit_buffer_that_stays_full_aborts_the_stream(short_build):
    bus = FlakyBus(fail_every=1)  # every send: ENOBUFS
    streamer = Streamer(bus, short_build, BusConfig(), StreamOptions(late_abort=5.0))
    streamer._wait_for = lambda *a: None  # no drivers on this bus
    streamer.link.arm = lambda: []
    with pytest.raises(StreamError, match="transmit buffer full for a whole tick"):
        streamer.run()
    assert bus.sent == [] and streamer.retries >= 1


def test_preflight_refuses_heavy_bus_load_and_bad_artifacts(build):
    cfg = BusConfig()
    assert preflight(build, cfg, StreamOptions()) == pytest.approx((2 * 1000 + 220) * 135 / 1e6)
    fast = replace(build, rate_hz=5000)
    with pytest.raises(VerifyError, match="bus load"):
        preflight(fast, cfg, StreamOptions())
    assert preflight(replace(build, rate_hz=2000), cfg, StreamOptions()) < 0.70
    with pytest.raises(InputError, match="bitrate: must be in"):  # classic CAN: 1 Mbit/s
        replace(cfg, bitrate=2_000_000)
    broken = replace(
        build,
        axes={
            **build.axes,
            "psi": replace(
                build.axes["psi"], table=np.concatenate([[1], build.axes["psi"].table[1:]])
            ),
        },
    )
    with pytest.raises(VerifyError, match="CRC32"):
        preflight(broken, cfg, StreamOptions())


def test_preflight_refuses_a_table_whose_position_sum_leaves_int32(build):
    """The hopper drivers report the sum of the applied setpoints as an int32: a table
    that would take it past that is refused before anything moves (issue 20)."""
    from hopper_fw.compiler.manifest import table_crc32

    table = np.full(70_001, 32_767, dtype=np.int64)  # 70,000 ticks at int16's largest
    table[0] = table[-1] = 0
    axes = {**build.axes, "l": replace(build.axes["l"], table=table)}
    crc = table_crc32([(axes[a].table, axes[a].type) for a in ("psi", "l")])
    long = replace(build, axes=axes, crc32=crc)
    with pytest.raises(VerifyError, match=r"l \(node 2\): tick 65539: the sum of the setpoints"):
        preflight(long, BusConfig(), StreamOptions())
    assert preflight(long, BusConfig(protocol="odrive"), StreamOptions()) < 0.70  # rev/s


def test_dry_run_writes_a_candump_log(build, tmp_path, capsys):
    log = tmp_path / "dry.log"
    assert (
        main(
            [
                "stream",
                str(build.manifest.directory),
                "--profile",
                PAPER_PROFILE,
                "--dry-run",
                "--log",
                str(log),
            ]
        )
        == 0
    )
    frames = list(can.LogReader(str(log)))
    assert len(frames) == 2 * (build.ticks + 1)
    psi = [p.decode_setpoint(m) for m in frames if m.arbitration_id == 0x101]
    assert [s.value for s in psi] == build.axes["psi"].table.tolist()
    times = np.array([m.timestamp for m in frames if m.arbitration_id == 0x101])
    assert np.allclose(np.diff(times), 1e-3, atol=1e-6)


def test_odrive_velocity_conversion_round_trips():
    for axis, si in (("psi", 0.3), ("l", -0.2)):
        rev = p.motor_rev_per_s(axis, si, 10.0, 0.01)
        assert p.joint_from_motor(axis, rev, 10.0, 0.01) == pytest.approx(si, rel=1e-15)
    assert p.motor_rev_per_s("psi", 2 * math.pi, 10.0, 0.01) == pytest.approx(10.0)
    assert p.motor_rev_per_s("l", 0.01, 10.0, 0.01) == pytest.approx(1.0)


def test_simulator_rejects_bad_crc_repeated_tick_and_watchdog():
    ch = f"t{next(_channel)}"
    host = can.Bus(interface="virtual", channel=ch)

    def driver(**kw):
        bus = can.Bus(interface="virtual", channel=ch)
        return make_driver("hopper", bus, 5, rate_hz=1000, **kw), bus

    for case in ("crc", "sequence", "watchdog"):
        drv, bus = driver(watchdog_timeout=0.003)
        stop = threading.Event()
        out = {}
        t = threading.Thread(
            target=lambda d=drv, o=out, s=stop: o.update(d.run(stop=s, once=True, timeout=5))
        )
        t.start()
        time.sleep(0.05)
        host.send(p.encode_command(5, p.CMD_ARM))
        time.sleep(0.02)
        host.send(p.encode_setpoint(5, 10, 0, 0, p.FLAG_FIRST))
        if case == "crc":
            m = p.encode_setpoint(5, 11, 1, 1)
            m.data[7] ^= 0xFF
            host.send(m)
        elif case == "sequence":
            host.send(p.encode_setpoint(5, 10, 0, 1))  # tick 0 again
        t.join(timeout=5)
        stop.set()
        bus.shutdown()
        assert out["state"] == "fault" and out["fault"] == case, out
        assert out["accepted"] == 1
        if case != "watchdog":
            assert out["rejected"] == 1
    host.shutdown()


def test_a_late_tick_aborts(short_build, monkeypatch):
    import hopper_fw.canbus.streamer as streamer_mod

    rig = Rig(short_build)

    class SlowSleeper(streamer_mod.DeadlineSleeper):
        calls = 0

        def sleep_until(self, deadline):
            SlowSleeper.calls += 1
            super().sleep_until(deadline + (0.05 if SlowSleeper.calls == 300 else 0.0))

    monkeypatch.setattr(streamer_mod, "DeadlineSleeper", SlowSleeper)
    with pytest.raises(StreamError, match="ms late"):
        Streamer(rig.bus, short_build, BusConfig(), StreamOptions(late_abort=0.02)).run()
    monkeypatch.undo()
    rig.close()
    assert all(sp.value == 0 and sp.flags & p.FLAG_ABORT for sp in _last_setpoints(rig).values())


def test_deadline_sleeper_never_wakes_early():
    from hopper_fw.canbus.realtime import DeadlineSleeper

    sleeper = DeadlineSleeper()
    assert sleeper.absolute  # Linux: clock_nanosleep on CLOCK_MONOTONIC
    start = time.monotonic()
    for k in range(1, 40):
        deadline = start + k * 0.0005
        sleeper.sleep_until(deadline)
        assert time.monotonic() >= deadline
    calls = []
    real = sleeper._sleep
    sleeper._sleep = lambda clock, flags, ts, rem: (
        calls.append((clock, flags)) or real(clock, flags, ts, rem)
    )
    sleeper.sleep_until(time.monotonic() - 1.0)  # a deadline in the past: returns at once,
    assert calls == [(1, 1)]  # as an absolute CLOCK_MONOTONIC deadline (TIMER_ABSTIME) does


def test_cpu_latency_request_holds_and_drops_the_pm_qos_target():
    import os
    import struct

    from hopper_fw.canbus.realtime import CpuLatencyRequest

    path = CpuLatencyRequest.PATH
    if not os.access(path, os.W_OK):
        req = CpuLatencyRequest(0)
        assert req.acquire() is False and not req.took
        return

    def target():
        with open(path, "rb") as f:
            return struct.unpack("=i", f.read(4))[0]

    before = target()
    with CpuLatencyRequest(7) as req:
        assert req.took
        assert target() == min(7, before)
    assert target() == before


def test_stream_options_are_checked():
    with pytest.raises(InputError, match="spin"):
        StreamOptions(spin=-1e-6)
    with pytest.raises(InputError, match="late_abort"):
        StreamOptions(late_abort=0)
    with pytest.raises(InputError, match="cpu_latency_us"):
        StreamOptions(cpu_latency_us=-3)


def test_spin_polls_only_the_last_part_of_each_period(short_build, monkeypatch):
    import hopper_fw.canbus.streamer as streamer_mod

    rig = Rig(short_build)
    asked = []

    class RecordingSleeper(streamer_mod.DeadlineSleeper):
        def sleep_until(self, deadline):
            asked.append(deadline)
            super().sleep_until(deadline)

    monkeypatch.setattr(streamer_mod, "DeadlineSleeper", RecordingSleeper)
    dt = 1.0 / short_build.rate_hz
    streamer = Streamer(rig.bus, short_build, BusConfig(), StreamOptions(spin=1.0, late_abort=5.0))
    assert streamer.spin_window == pytest.approx(dt / 4)  # capped at a quarter period
    assert Streamer(
        rig.bus, short_build, BusConfig(), StreamOptions(spin=20e-6)
    ).spin_window == pytest.approx(20e-6)
    stats = streamer.run()
    rig.close()
    assert stats.ticks == short_build.ticks + 1 and len(asked) == stats.ticks
    assert np.allclose(np.diff(asked), dt, atol=1e-9)  # one sleep per tick, on the grid


def test_tick_clock_sleeps_to_the_spin_window_then_polls_to_the_deadline(monkeypatch):
    """What the tick wait asks for, on a fake clock (no assertion on the scheduler)."""
    import hopper_fw.canbus.streamer as streamer_mod

    now = [100.0]
    reads = []

    def monotonic():
        now[0] += 1e-6  # every read of the clock takes 1 us
        reads.append(now[0])
        return now[0]

    class FakeSleeper:
        asked = []

        def sleep_until(self, deadline):
            self.asked.append(deadline)
            now[0] = max(now[0], deadline)

    monkeypatch.setattr(streamer_mod.time, "monotonic", monotonic)
    monkeypatch.setattr(streamer_mod, "DeadlineSleeper", FakeSleeper)
    clock = streamer_mod._TickClock(50e-6, StreamOptions())
    for k in range(3):
        deadline = 100.001 * (k + 1)
        reads.clear()
        started = clock.wait(k, deadline)
        assert FakeSleeper.asked[-1] == deadline - 50e-6  # sleeps to the spin window
        assert started >= deadline and reads[-2] < deadline  # polls until, not past, it
        assert len(reads) == 51  # 50 us of 1 us polls
    assert clock.times == sorted(clock.times) and clock.late == 0


@pytest.mark.parametrize(
    "flag, value, words",
    [
        ("--spin", "-3", "--spin: expected microseconds >= 0, got '-3'"),
        ("--spin", "fast", "--spin: expected microseconds >= 0, got 'fast'"),
        ("--cpu-latency", "bogus", "--cpu-latency: expected microseconds >= 0 or 'off'"),
        ("--cpu-latency", "-1", "--cpu-latency: expected microseconds >= 0 or 'off'"),
        ("--stop-deadline", "0", "--stop-deadline: expected a finite number > 0, got '0'"),
        ("--listen", "-1", "--listen: expected a finite number > 0, got '-1'"),
        ("--listen", "inf", "--listen: expected a finite number > 0, got 'inf'"),
    ],
)
def test_bad_timing_options_are_exit_2(build, capsys, flag, value, words):
    assert (
        main(["stream", str(build.manifest.directory), "--dry-run", "--log", "x.log", flag, value])
        == 2
    )
    err = capsys.readouterr().err
    assert words in err and err.count("\n") == 1


def test_timing_options_reach_the_streamer(build, tmp_path, capsys, monkeypatch):
    import hopper_fw.canbus as canbus

    seen = {}
    real = canbus.Streamer

    def spy(bus, manifest, config, options, log_path=None, log_format="candump"):
        seen["options"] = options
        return real(bus, manifest, config, options, log_path, log_format)

    monkeypatch.setattr(canbus, "Streamer", spy)
    log = tmp_path / "dry.log"
    assert (
        main(
            [
                "stream",
                str(build.manifest.directory),
                "--dry-run",
                "--log",
                str(log),
                "--spin",
                "40",
                "--cpu-latency",
                "off",
                "--stop-deadline",
                "0.7",
                "--listen",
                "1.5",
            ]
        )
        == 0
    )
    assert seen["options"].spin == pytest.approx(40e-6)
    assert seen["options"].cpu_latency_us is None
    assert seen["options"].stop_deadline == 0.7 and seen["options"].listen == 1.5


def test_every_protocol_of_the_registry_has_its_parts(build):
    import inspect

    from hopper_fw.canbus.config import ProtocolSettings
    from hopper_fw.canbus.links import DriverLink
    from hopper_fw.canbus.registry import PROTOCOLS, lookup
    from hopper_fw.canbus.simulator import SimulatedDriver
    from hopper_fw.cliargs import build_parser

    assert tuple(PROTOCOLS) == ("hopper", "odrive", "cia402", "mit", "moteus")
    lsb = {"psi": 1e-4, "l": 1e-5}
    for name, entry in PROTOCOLS.items():
        cfg = BusConfig(protocol=name)
        assert entry.name == name and issubclass(entry.load("link"), DriverLink)
        driver = entry.load("driver")
        assert issubclass(driver, SimulatedDriver) and driver.protocol == name
        # a setpoint per axis and tick: over 2000 frames/s, a tenth of the bus at least
        assert 0.1 < entry.load("bus_load")(cfg, 1000) < 1.0
        if name == "moteus":  # register subframes: no DBC, its register map instead
            with pytest.raises(InputError, match="moteus' register map"):
                entry.load("dbc_writer")(cfg, lsb, build.rate_hz)
        else:
            nodes, body, _tail = entry.load("dbc_writer")(cfg, lsb, build.rate_hz)
            assert nodes.split() and body.startswith("BO_ ")
        assert all(f["can_mask"] for f in entry.load("driver_filters")(1))
        settings = cfg.settings()
        assert (settings is None) == (entry.settings is None)
        if settings is not None:
            assert isinstance(settings, entry.load("settings"))
            assert isinstance(settings, ProtocolSettings)
        keywords = inspect.signature(driver.__init__).parameters
        assert all(o.keyword in keywords for o in entry.sim_options)
    with pytest.raises(
        InputError, match="expected one of hopper, odrive, cia402, mit, moteus, got 'can'"
    ):
        lookup("can")
    commands = next(a for a in build_parser()._actions if a.dest == "command").choices
    options = {a.dest: a for a in commands["sim-driver"]._actions}
    assert tuple(options["protocol"].choices) == tuple(PROTOCOLS)  # the CLI's, from the registry
    for entry in PROTOCOLS.values():
        # not given: None, the protocol's default then (another protocol's: refused)
        assert all(options[o.keyword].default is None for o in entry.sim_options)


def test_a_fault_on_the_last_setpoint_still_fails_the_run(short_build):
    """A driver that faults on the final zero (after the last drain of the tick loop) is
    no success: the run ends through the safe stop, naming the fault (issue 20)."""
    n = short_build.ticks
    rig = Rig(short_build, fault_after=n + 1)  # node 1 faults on tick N, the last frame
    with pytest.raises(StreamError, match="after the last setpoint: driver fault on psi"):
        Streamer(rig.bus, short_build, BusConfig(), StreamOptions(late_abort=5.0)).run()
    rig.close()
    assert rig.results[1]["fault"] == "injected"
    assert all(sp.value == 0 for sp in _last_setpoints(rig).values())


def _frame_ids(protocol: str, node: int) -> set[int]:
    """Every frame ID a node of ``protocol`` uses, from the codecs' own constants."""
    from hopper_fw.canbus import cia402 as c

    if protocol == "hopper":
        bases = (p.COMMAND_BASE, p.SETPOINT_BASE, p.POSITION_BASE, p.HEARTBEAT_BASE)
        return {base + node for base in bases}
    if protocol == "odrive":
        return {p.odrive_id(node, cmd) for cmd in p.ODRIVE_LENGTH}
    if protocol == "mit":  # a command to the motor's id; every reply on the master id
        return {node}
    if protocol == "moteus":  # from the host (id 0), a reply asked for or not; the reply
        return {0x8000 | node, node, node << 8}
    bases = (c.EMCY, c.TPDO1, c.TPDO2, c.RPDO1, c.SDO_RX, c.SDO_TX, c.HEARTBEAT)
    return {base + node for base in bases}


def test_each_protocol_s_node_range_is_where_no_two_frame_ids_collide():
    """Issue 20: the registry's node range of each protocol, checked over every pair of
    nodes in it, and what goes wrong just past it."""
    from hopper_fw.canbus import cia402 as c
    from hopper_fw.canbus.registry import PROTOCOLS

    shared = {"hopper": set(), "odrive": set(), "cia402": {c.NMT, c.SYNC}, "mit": {0},
              "moteus": {0x7F, 0x807F}}  # fmt: skip
    for name, entry in PROTOCOLS.items():
        lo, hi = entry.nodes
        ids = {n: _frame_ids(name, n) for n in range(lo, hi + 1)}
        for n, mine in ids.items():
            top = 0x1FFFFFFF if entry.fd else 0x7FF  # CAN-FD's moteus: 29-bit IDs
            assert max(mine) <= top and not mine & shared[name], (name, n)
            assert all(not mine & ids[m] for m in ids if m != n), (name, n)
        assert entry.check_node(lo) is None and entry.check_node(hi) is None
        assert entry.check_node(lo - 1) and entry.check_node(hi + 1)
    assert _frame_ids("hopper", 65) & _frame_ids("hopper", 1)  # command 0x101 = setpoint
    assert _frame_ids("hopper", 0) & _frame_ids("hopper", 64)
    assert max(_frame_ids("odrive", 64)) > 0x7FF
    assert c.EMCY + 0 == c.SYNC


@pytest.mark.parametrize("protocol", ["hopper", "odrive", "cia402", "mit"])
def test_a_dbc_at_the_ends_of_the_node_range_has_no_id_twice(protocol):
    import re

    from hopper_fw.canbus.config import AxisBus
    from hopper_fw.canbus.registry import lookup

    lo, hi = lookup(protocol).nodes
    lsb = {"psi": 1e-4, "l": 1e-5}
    for a, b in ((lo, hi), (hi, lo), (lo, lo + 1), (hi - 1, hi)):
        cfg = BusConfig(protocol=protocol, psi=AxisBus(a), l=AxisBus(b, lead=0.01))
        ids = [int(m) for m in re.findall(r"^BO_ (\d+) ", generate_dbc(cfg, lsb, 1000), re.M)]
        assert len(ids) == len(set(ids)), (protocol, a, b)
    with pytest.raises(InputError, match=f"protocol {protocol} takes node ids {lo} to {hi}"):
        BusConfig(protocol=protocol, psi=AxisBus(hi + 1))
