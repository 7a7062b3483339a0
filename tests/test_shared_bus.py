"""A shared bus (issue 21) on python-can's virtual bus: another master, two drivers on
one node, a forged or stale state, a bus that takes no frames.  The same cases on real
SocketCAN, with candump as the recorder, are in tests/test_vcan.py."""

import errno
import threading
import time

import can
import numpy as np
import pytest

from hopper_fw.axes import AXES
from hopper_fw.canbus import BusConfig, Streamer, StreamOptions
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.links import HopperLink, OdriveLink
from hopper_fw.canbus.port import BusPort, DryRunPort
from hopper_fw.canbus.watch import BusWatch
from hopper_fw.errors import StreamError

from .test_canbus import Rig, _channel

OPTIONS = StreamOptions(late_abort=5.0)
SENT_BY_HOST = {
    "hopper": {p.SETPOINT_BASE + n for n in (1, 2)} | {p.COMMAND_BASE + n for n in (1, 2)},
    "odrive": {
        p.odrive_id(n, c)
        for n in (1, 2)
        for c in (0x02, 0x07, 0x0B, 0x0D, 0x18)  # Estop, state, mode, velocity, clear
    },
    "cia402": {0x000, 0x080, 0x201, 0x202, 0x601, 0x602},
}


def _streamer_frames(rig, protocol, since=0):
    """The frames on the streamer's own IDs that the recorder saw, from ``since`` on."""
    return [m for m in rig.frames[since:] if m.arbitration_id in SENT_BY_HOST[protocol]]


def _refused(rig, protocol, match, config=None):
    """Runs a streamer that must stop before arming; returns its one line.  The drivers
    never get a stream: they are stopped, and the recorder's record kept."""
    cfg = config or BusConfig(protocol=protocol)
    with pytest.raises(StreamError) as info:
        Streamer(rig.bus, rig.manifest, cfg, OPTIONS).run()
    rig.stop.set()
    rig.close()
    msg = str(info.value)
    assert msg.startswith("stopped before arming: ") and "\n" not in msg, msg
    assert msg.endswith("; nothing was armed; no setpoint was sent"), msg
    assert match in msg, msg
    return msg


@pytest.fixture
def rig_for(short_build):
    made = []

    def make(protocol="hopper", **kw):
        rig = Rig(short_build, protocol, **kw)
        rig.manifest = short_build
        made.append(rig)
        return rig

    yield make
    for rig in made:
        rig.stop.set()


# --- another master ---------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["hopper", "odrive", "cia402"])
def test_a_foreign_frame_on_the_streamer_s_own_id_is_a_safe_stop(rig_for, protocol):
    """A second sender's setpoint, valid in every field (hopper: CRC, the next tick and
    its alive counter), is another master: the run ends in the safe stop, within the
    ticks until the next read of the bus, and nothing nonzero follows the stop."""
    rig = rig_for(protocol)
    tick = 100
    forged = {
        "hopper": p.encode_setpoint(1, 12345, tick, tick & 0x0F, 0),
        "odrive": p.odrive_set_input_vel(1, 3.0),
        "cia402": can.Message(arbitration_id=0x080, is_extended_id=False, data=b""),  # SYNC
    }[protocol]
    marks = []
    rig.at_tick(tick, lambda: (marks.append(len(rig.frames)), rig.recorder.send(forged)))
    with pytest.raises(StreamError) as info:
        Streamer(rig.bus, rig.manifest, BusConfig(protocol=protocol), OPTIONS).run()
    rig.close()
    msg = str(info.value)
    name = {"hopper": "psi's setpoint", "odrive": "psi's Set_Input_Vel", "cia402": "SYNC"}
    assert f"another master on the bus: a frame on 0x{forged.arbitration_id:03X}" in msg
    assert name[protocol] in msg and "that this streamer did not send" in msg
    assert msg.startswith(f"aborted at tick {tick + 1}: ")  # ticks 0 .. 100 went out
    assert "zero setpoints delivered" in msg
    # the streamer read the bus at tick 100 (every 10 ticks at 2 kHz): tick 100's frames
    # had gone out, none after; then the safe stop
    drain_every = max(1, rig.manifest.rate_hz // 200)
    if protocol == "hopper":
        after = [m for m in rig.frames if m.arbitration_id == 0x101]
        sps = [p.decode_setpoint(m) for m in after]
        stop = next(i for i, sp in enumerate(sps) if sp.flags & p.FLAG_ABORT)
        assert stop <= tick + drain_every and sps[stop].value == 0
        assert all(sp.value == 0 for sp in sps[stop:])
        assert rig.results[1]["state"] in ("aborted", "fault"), rig.results[1]


def test_a_second_streamer_refuses_to_arm_and_the_first_runs_on(rig_for):
    """Two streamers on one bus: the second hears the first's setpoints on its own IDs
    while it listens, and stops before arming; it sends nothing, and the first's run
    ends as if it were alone."""
    rig = rig_for("hopper")
    second = {}

    def start_second():
        bus = can.Bus(interface="virtual", channel=rig.channel)

        def run():
            try:
                Streamer(bus, rig.manifest, BusConfig(), OPTIONS).run()
            except StreamError as exc:
                second["error"] = str(exc)
            finally:
                bus.shutdown()

        second["thread"] = threading.Thread(target=run)
        second["thread"].start()

    rig.at_tick(100, start_second)
    stats = Streamer(rig.bus, rig.manifest, BusConfig(), OPTIONS).run()
    second["thread"].join(timeout=30)
    rig.close()
    assert stats.ticks == rig.manifest.ticks + 1
    assert second["error"].startswith("stopped before arming: another master on the bus: ")
    assert "(psi's setpoint" in second["error"] or "(l's setpoint" in second["error"]
    arms = [m for m in rig.frames if m.arbitration_id in (p.COMMAND_BASE + 1, 0x0C2)]
    assert len(arms) == 2  # the first streamer's ARM, one per node: none to a running driver
    for node in (1, 2):
        assert rig.results[node]["state"] == "done" and rig.results[node]["rejected"] == 0
        sps = rig.setpoints(node)
        assert len(sps) == rig.manifest.ticks + 1  # each tick once: the second sent none


# --- two drivers on one node ------------------------------------------------------------


@pytest.mark.parametrize(
    "protocol, words",
    [
        ("hopper", "heartbeat alive counter"),
        ("odrive", "two drives answer to node 1"),
        ("cia402", "two drives answer SDO requests to node 1: a duplicate node id"),
    ],
)
def test_two_drivers_on_one_node_are_refused_before_arming(rig_for, protocol, words):
    rig = rig_for(protocol, duplicates=(1,))
    start = len(rig.frames)
    msg = _refused(rig, protocol, "two senders for psi (node 1): ")
    assert words in msg, msg
    host = _streamer_frames(rig, protocol, start)
    if protocol == "cia402":  # the probe: an SDO read of 0x1000 per node, nothing else
        assert {m.arbitration_id for m in host} <= {0x601, 0x602}
        assert all(bytes(m.data[:4]) == b"\x40\x00\x10\x00" for m in host)
    else:
        assert host == []
    for key in (1, 101):
        assert rig.results[key]["accepted"] == 0


# --- a state the streamer did not cause -------------------------------------------------


def _forge_heartbeats(rig, node, state, alive, stop, period=0.05):
    """Sends hopper heartbeats for ``node`` in ``state`` with alive counters from
    ``alive`` on, every ``period`` s, until ``stop`` is set."""

    def run():
        a = alive
        while not stop.is_set():
            rig.recorder.send(p.encode_heartbeat(node, p.STATE[state], 0, 0, 0, a))
            a = (a + 1) & 0x0F
            time.sleep(period)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_an_armed_heartbeat_before_this_run_armed_is_refused(rig_for):
    """The real driver is gone; a forger claims 'armed' for it, its counter continuing
    the driver's: before this run's ARM that is another master's driver."""
    rig = rig_for("hopper")
    rig.wait_sent(2, lambda m: m.arbitration_id == 0x702, "a heartbeat")
    rig.kill(2)
    last = [m for m in rig.sent[2] if m.arbitration_id == 0x702][-1]
    stop = threading.Event()
    _forge_heartbeats(rig, 2, "armed", (last.data[6] + 1) & 0x0F, stop)
    try:
        _refused(rig, "hopper", "l (node 2) is armed before this run armed it: another master")
    finally:
        stop.set()
    assert _streamer_frames(rig, "hopper") == []


def test_heartbeats_of_two_senders_on_one_id_are_refused(rig_for):
    """A forger's heartbeats interleave with the driver's: its counters cannot be one's."""
    rig = rig_for("hopper")
    stop = threading.Event()
    _forge_heartbeats(rig, 2, "idle", 9, stop)
    try:
        _refused(rig, "hopper", "two senders for l (node 2): heartbeat alive counter")
    finally:
        stop.set()


def test_a_state_that_goes_back_once_armed_is_a_safe_stop(rig_for):
    """Mid-run, a heartbeat says 'armed' for a running driver: a second sender."""
    rig = rig_for("hopper")

    def forge():
        beats = [m for m in rig.sent[1] if m.arbitration_id == 0x701]
        alive = (beats[-1].data[6] + 1) & 0x0F
        rig.recorder.send(p.encode_heartbeat(1, p.STATE["armed"], 0, 0, 0, alive))

    rig.at_tick(200, forge)
    with pytest.raises(StreamError, match=r"aborted at tick 2\d\d: two senders for psi \(node 1\)"):
        Streamer(rig.bus, rig.manifest, BusConfig(), OPTIONS).run()
    rig.close()
    assert all(sp.value == 0 for sp in rig.setpoints(1)[-1:])


def test_the_hopper_link_s_rules_on_counters_states_and_positions(short_build):
    link = HopperLink(BusConfig(), short_build)
    vmax = int(np.abs(short_build.axes["psi"].table).max())

    def hb(state, alive):
        return link.heartbeat(p.encode_heartbeat(1, p.STATE[state], 0, 0, 0, alive))

    assert hb("idle", 3)[1] == "ready"
    assert hb("idle", 4)[1] == "ready"
    assert hb("idle", 6)[1] == "ready"  # a lost heartbeat: counter +2
    assert hb("idle", 6)[1] == "conflict"  # a repeat
    assert hb("idle", 5)[1] == "conflict"  # a step back
    assert hb("armed", 6)[1:] == ("busy", "armed before this run armed it")
    link.begin_arming()
    assert hb("armed", 7)[1] == "armed"
    assert hb("running", 8)[1] == "armed"
    kind, detail = hb("armed", 9)[1:]
    assert kind == "conflict" and "went from running to armed" in detail
    assert hb("running", 10)[1] == "armed"
    assert hb("done", 11)[1] == "ready"
    assert hb("idle", 12)[1] == "ready"  # a driver that disarms itself after its stream

    def pos(value, tick, alive):
        return link.position(p.encode_position(1, value, tick, alive))

    assert pos(0, 100, 0)[2] is None
    assert pos(vmax * 100, 200, 1)[2] is None  # as fast as the stream goes
    jump = pos(vmax * 100 + 2 * vmax * 100 + 3 * vmax, 300, 2)[2]
    assert jump is not None and "jumped" in jump and "LSB ticks in 100 ticks" in jump
    assert "alive counter 2 after 2" in pos(0, 301, 2)[2]


def test_odrive_heartbeats_closer_than_one_drive_sends_them_are_two_drives(short_build):
    link = OdriveLink(BusConfig(protocol="odrive"), short_build)
    watch = BusWatch(link)
    watch.listen(DryRunPort())
    t0 = watch.listening
    idle = p.odrive_heartbeat(1, 0, p.ODRIVE_IDLE)
    error = p.odrive_heartbeat(1, 0x02000000, p.ODRIVE_IDLE)

    def at(watch, msg, t):
        m = can.Message(
            arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False, timestamp=t
        )
        watch.on_message_received(m)

    for t in (0.0, 0.1, 0.2):  # one drive, every 100 ms
        at(watch, idle, t0 + t)
    assert watch.interval_problem() is None
    at(watch, error, t0 + 0.21)  # its own change of state, sent at once: not a second drive
    at(watch, error, t0 + 0.31)
    assert watch.interval_problem() is None
    at(watch, error, t0 + 0.36)  # alike, 50 ms after the last
    axis, why = watch.interval_problem()
    assert axis == "psi" and "two heartbeats alike 50 ms apart" in why
    assert "bus.odrive.heartbeat_ms" in why and "two drives answer to node 1" in why

    flip = BusWatch(OdriveLink(BusConfig(protocol="odrive"), short_build))
    flip.listen(DryRunPort())
    for i, msg in enumerate((idle, error, idle)):
        at(flip, msg, flip.listening + 0.1 * i)
    assert "flip between states" in flip.interval_problem()[1]
    assert all(flip.beats[a] == [] for a in AXES if a != "psi")

    # one drive whose own change of state is sent at once, 30 ms after a periodic one,
    # and whose next periodic heartbeat follows the change 70 ms later: one drive
    alone = BusWatch(OdriveLink(BusConfig(protocol="odrive"), short_build))
    alone.listen(DryRunPort())
    for msg, t in ((idle, 0.0), (idle, 0.1), (error, 0.13), (error, 0.2), (error, 0.3)):
        at(alone, msg, alone.listening + t)
    assert alone.interval_problem() is None


def test_heartbeats_stamped_on_another_clock_are_timed_when_read(short_build):
    """An adapter that stamps frames with its own clock (or 0) is timed by the host's
    clock at reading; frames that waited before the listen are read first, not timed."""
    from hopper_fw.canbus.watch import _arrival

    assert _arrival(can.Message(timestamp=0.0)) == pytest.approx(time.time(), abs=0.5)
    assert _arrival(can.Message(timestamp=12.5)) == pytest.approx(time.time(), abs=0.5)
    now = time.time()
    assert _arrival(can.Message(timestamp=now - 0.2)) == now - 0.2

    ch = f"t{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    beat = p.odrive_heartbeat(1, 0, p.ODRIVE_IDLE)
    for _ in range(5):  # five heartbeats that waited, each stamped 0
        tx.send(
            can.Message(
                arbitration_id=beat.arbitration_id,
                data=beat.data,
                is_extended_id=False,
                timestamp=0.0,
            )
        )
    watch = BusWatch(OdriveLink(BusConfig(protocol="odrive"), short_build))
    watch.listen(BusPort(bus))
    assert watch.beats["psi"] == [] and watch.status["psi"][0] == "ready"
    assert watch.interval_problem() is None
    bus.shutdown()
    tx.shutdown()


# --- stops before arming ----------------------------------------------------------------


def test_a_stop_before_arming_sends_nothing_and_says_so(short_build):
    ch = f"t{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=ch)
    rec = can.Bus(interface="virtual", channel=ch)
    with pytest.raises(StreamError) as info:
        Streamer(bus, short_build, BusConfig(), StreamOptions(arm_timeout=0.3)).run()
    assert str(info.value) == (
        "stopped before arming: no heartbeat from psi (node 1), l (node 2) within 0.3 s;"
        " nothing was armed; no setpoint was sent"
    )
    assert rec.recv(0.05) is None  # not even an abort frame
    bus.shutdown()
    rec.shutdown()


# --- a bus that takes no frames ---------------------------------------------------------


def _bus_down(monkeypatch, rig, tick, attempts):
    """From tick ``tick`` on, the next ``attempts`` sends fail as on an interface that is
    down (ENETDOWN); None: every one from then on."""
    state = {"down": False, "left": attempts}
    send = BusPort.send

    def failing(self, prepared, timeout=None):
        if state["down"] and (state["left"] is None or state["left"] > 0):
            if state["left"] is not None:
                state["left"] -= 1
            raise can.CanOperationError("Network is down", error_code=errno.ENETDOWN)
        send(self, prepared, timeout)

    monkeypatch.setattr(BusPort, "send", failing)
    rig.at_tick(tick, lambda: state.update(down=True))


def test_the_safe_stop_waits_for_a_bus_that_comes_back(rig_for, monkeypatch, tmp_path):
    """The bus is down for 40 attempts (about 0.2 s of retries): the safe stop goes out
    when it is back, every frame of it, in order, and in the streamer's own log."""
    rig = rig_for("hopper")
    _bus_down(monkeypatch, rig, 150, 40)
    log = tmp_path / "run.log"
    with pytest.raises(StreamError) as info:
        Streamer(rig.bus, rig.manifest, BusConfig(), OPTIONS, str(log)).run()
    rig.close()
    msg = str(info.value)
    assert msg.startswith("aborted at tick 150: bus error: ") and "Network is down" in msg
    assert "; zero setpoints delivered to every axis, " in msg and "s later, once the bus" in msg
    for node in (1, 2):
        last = rig.setpoints(node)[-1]
        assert last.value == 0 and last.flags & p.FLAG_ABORT
        assert rig.results[node]["state"] == "aborted"
    logged = [m for m in can.LogReader(str(log)) if m.arbitration_id in (0x101, 0x102)]
    assert [p.decode_setpoint(m).flags & p.FLAG_ABORT for m in logged[-2:]] == [0x40, 0x40]


def test_a_bus_that_stays_down_is_reported_as_such(rig_for, monkeypatch):
    rig = rig_for("hopper")
    _bus_down(monkeypatch, rig, 150, None)
    options = StreamOptions(late_abort=5.0, stop_deadline=0.2)
    with pytest.raises(StreamError) as info:
        Streamer(rig.bus, rig.manifest, BusConfig(), options).run()
    rig.stop.set()
    rig.close()
    assert str(info.value).endswith(
        "; could not deliver the safe stop (0 of 2 frames went out within 0.2 s): the bus is"
        " down; the drivers' watchdogs must stop them"
    )
    assert rig.setpoints(1)[-1].value != 0  # the last that went out: the drivers keep it


def test_a_bus_that_echoes_the_streamer_s_frames_is_told_not_to(rig_for):
    """python-can's receive_own_messages would hand the streamer its own setpoints, which
    it would take for another master's: it is off for the run, and back on after."""
    rig = rig_for("hopper")
    rig.bus.receive_own_messages = True
    stats = Streamer(rig.bus, rig.manifest, BusConfig(), OPTIONS).run()
    assert rig.bus.receive_own_messages is True
    rig.close()
    assert stats.ticks == rig.manifest.ticks + 1


# --- a driver already running -----------------------------------------------------------


def test_an_odrive_already_in_closed_loop_is_refused(rig_for):
    rig = rig_for("odrive")
    drive = rig.drivers[1]
    drive.control_mode, drive.axis_state = p.ODRIVE_VELOCITY_CONTROL, p.ODRIVE_CLOSED_LOOP
    _refused(rig, "odrive", "psi (node 1) is in closed loop before this run armed it: another")
    assert _streamer_frames(rig, "odrive") == []


def test_a_cia402_drive_already_enabled_is_refused_before_any_is_changed(rig_for):
    rig = rig_for("cia402")
    rig.drivers[2].state = "operation enabled"  # node 2: node 1's statusword is read first
    msg = _refused(rig, "cia402", "cia402 setup of l (node 2): the drive is already in")
    assert "operation enabled: another master is running it" in msg
    sent = _streamer_frames(rig, "cia402")  # SDO reads only: the probe and the statuswords
    assert {m.arbitration_id for m in sent} == {0x601, 0x602}
    assert all(m.data[0] == 0x40 for m in sent)  # every one an upload request: a read
    assert rig.drivers[1].state == "switch on disabled"


# --- positions that jump ---------------------------------------------------------------


def _at(msg, t):
    return can.Message(
        arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False, timestamp=t
    )


def test_odrive_and_cia402_position_reports_that_jump_are_two_senders(short_build):
    from hopper_fw.canbus.cia402_link import Cia402Link

    odrive = OdriveLink(BusConfig(protocol="odrive"), short_build)
    vmax = odrive._vmax["psi"]  # rev/s
    assert odrive.position(_at(p.odrive_encoder_estimates(1, 5.0, 0.0), 100.0))[2] is None
    odrive.begin_arming()  # only what follows this run's commands is judged
    assert odrive.position(_at(p.odrive_encoder_estimates(1, 0.0, 0.0), 100.0))[2] is None
    step = vmax * 0.1  # as fast as the stream moves it, for 0.1 s
    assert odrive.position(_at(p.odrive_encoder_estimates(1, step, 0.0), 100.1))[2] is None
    jump = odrive.position(_at(p.odrive_encoder_estimates(1, step + 1.0, 0.0), 100.11))[2]
    assert "position report jumped by 1 rev in 0.01 s" in jump
    nan = odrive.position(_at(p.odrive_encoder_estimates(1, float("nan"), 0.0), 100.2))[2]
    assert "not a position" in nan

    cia = Cia402Link(BusConfig(protocol="cia402"), short_build)
    cia.begin_arming()

    def tpdo1(position, t):
        data = (0x0027).to_bytes(2, "little") + position.to_bytes(4, "little", signed=True)
        return _at(can.Message(arbitration_id=0x181, data=data, is_extended_id=False), t)

    assert cia.position(tpdo1(1000, 10.0))[2] is None
    assert cia.position(tpdo1(1000 + int(cia._vmax["psi"] * 0.01), 10.01))[2] is None
    assert "increments in 0.01 s" in cia.position(tpdo1(10**8, 10.02))[2]


# --- the port ---------------------------------------------------------------------------


def test_a_read_that_does_not_wait_passes_over_frames_the_filters_drop():
    """python-can's recv(0) returns None at the first frame its software filters drop,
    with more queued behind it: the port reads past them."""
    ch = f"t{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=ch)
    tx = can.Bus(interface="virtual", channel=ch)
    bus.set_filters([{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}])
    for _ in range(100):
        tx.send(can.Message(arbitration_id=0x000, data=b"\x01\x00", is_extended_id=False))
    tx.send(can.Message(arbitration_id=0x101, data=b"\x07", is_extended_id=False))
    assert bus.recv(0) is None  # python-can's own: stops at the first
    got = BusPort(bus).recv(0)
    assert got is not None and got.arbitration_id == 0x101
    assert BusPort(bus).recv(0) is None
    bus.shutdown()
    tx.shutdown()


# --- what the review found ------------------------------------------------------------------


def test_a_send_that_would_block_cannot_hold_the_safe_stop_past_its_deadline(short_build):
    """A bus whose peer stops reading (python-can's virtual bus, a full queue) blocks a
    send for as long as it is asked to: the safe stop asks for at most its deadline."""
    from hopper_fw.canbus.port import open_port

    ch = f"t{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=ch)
    peer = can.Bus(interface="virtual", channel=ch, rx_queue_size=1)  # never read
    bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))  # its queue is full
    streamer = Streamer(bus, short_build, BusConfig(), StreamOptions(stop_deadline=0.2))
    streamer._port = open_port(bus)
    streamer.link.begin_arming()
    out = []
    t = threading.Thread(target=lambda: out.append(streamer._safe_stop()), daemon=True)
    t.start()
    t.join(timeout=30)  # a bound for a stop that never returns, not a margin
    assert not t.is_alive(), "the safe stop blocked in a send"
    assert out[0].startswith("could not deliver the safe stop (0 of 2 frames went out within")
    assert "the bus takes no frames (Could not send message" in out[0]
    bus.shutdown()
    peer.shutdown()


def test_a_streamer_that_runs_again_starts_from_nothing(rig_for):
    """One Streamer, two runs: the second knows nothing of the first (armed, counters,
    states), so with its drivers gone it stops before arming and sends nothing."""
    rig = rig_for("hopper")
    options = StreamOptions(late_abort=5.0, arm_timeout=0.3)
    streamer = Streamer(rig.bus, rig.manifest, BusConfig(), options)
    first = streamer.run()
    for thread, _ in rig.threads.values():  # the drivers end with the first stream
        thread.join(timeout=30)
    with pytest.raises(StreamError) as info:
        streamer.run()
    rig.close()
    # the drivers' last heartbeats may reach this run's listen in either order: the one
    # it names is a driver it did not hear within arm_timeout
    msg = str(info.value)
    assert msg.startswith("stopped before arming: no heartbeat from "), msg
    assert msg.endswith("; nothing was armed; no setpoint was sent"), msg
    assert "psi (node 1)" in msg or "l (node 2)" in msg, msg
    assert first.ticks == rig.manifest.ticks + 1
    sps = rig.setpoints(1)  # the first run's, and nothing after: not even a zero
    assert len(sps) == rig.manifest.ticks + 1 and sps[-1].flags & p.FLAG_LAST


def test_another_host_s_command_or_request_to_an_odrive_is_another_master(short_build):
    link = OdriveLink(BusConfig(protocol="odrive"), short_build)
    for msg, words in (
        (
            can.Message(arbitration_id=p.odrive_id(1, 0x0F), data=bytes(8), is_extended_id=False),
            "a frame on 0x02F (psi's Set_Limits, data 0000000000000000)",
        ),
        (
            can.Message(
                arbitration_id=p.odrive_id(2, 0x09),
                is_remote_frame=True,
                dlc=8,
                is_extended_id=False,
            ),
            "a frame on 0x049 (a remote request)",
        ),
    ):
        watch = BusWatch(link)
        watch.on_message_received(msg)
        assert watch.master == f"another master on the bus: {words} that this streamer did not send"


def test_an_echo_the_adapter_marks_as_the_streamer_s_own_is_not_another_master(short_build):
    """gs_usb, kvaser, pcan and python-can's virtual bus hand a bus' own frames back with
    is_rx False when asked to: those are the streamer's, not another master's."""
    ch = f"t{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=True)
    other = can.Bus(interface="virtual", channel=ch)
    bus.send(p.encode_setpoint(1, 5, 0, 0, p.FLAG_FIRST))  # its own, echoed
    watch = BusWatch(HopperLink(BusConfig(), short_build))
    watch.drain(BusPort(bus))
    assert watch.master is None
    other.send(p.encode_setpoint(1, 5, 0, 0, p.FLAG_FIRST))  # someone else's
    watch.drain(BusPort(bus))
    assert watch.master.startswith("another master on the bus: a frame on 0x101 (psi's setpoint")
    bus.shutdown()
    other.shutdown()


def test_another_master_during_the_cia402_setup_is_seen_too(rig_for, monkeypatch):
    """canopen's notifier reads the bus while it sets the drives up; it hands the
    streamer every frame as well, so a SYNC from elsewhere then stops the run (the drives
    may have been enabled by then: the safe stop)."""
    from hopper_fw.canbus.cia402_link import Cia402Link

    rig = rig_for("cia402")
    real = Cia402Link._configure_one
    sent = []

    def configure_one(self, node):
        if not sent:
            sync = can.Message(arbitration_id=0x080, is_extended_id=False, data=b"")
            rig.recorder.send(sync)
            sent.append(sync)
        real(self, node)

    monkeypatch.setattr(Cia402Link, "_configure_one", configure_one)
    with pytest.raises(StreamError) as info:
        Streamer(rig.bus, rig.manifest, BusConfig(protocol="cia402"), OPTIONS).run()
    rig.stop.set()
    rig.close()
    msg = str(info.value)
    assert msg.startswith("aborted while arming: another master on the bus: a frame on 0x080 (SYNC")
    assert "zero setpoints delivered" in msg
