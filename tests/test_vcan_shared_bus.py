"""The shared bus (issue 21) on real SocketCAN (vcan0, under tools/vcan-run): another
master (a forging sender, a second streamer), two drivers on one node id, a forged
state, a link taken down and up with ``ip link``, a stop before arming.

The streamer, the simulated drivers and can-utils' candump are separate processes;
the forger is python-can in this one.  candump is the judge of what reached the bus.
"""

import signal
import subprocess
import threading
import time

import can
import pytest

from hopper_fw.canbus import protocol as p
from hopper_fw.compiler.manifest import read_manifest

from .conftest import PAPER_PROFILE
from .test_vcan import (
    FIRST_SETPOINT,
    Bench,
    _cia402_profile,
    _stream,
)
from .test_vcan import (
    _odrive_profile as _odrive,
)

pytestmark = pytest.mark.vcan


@pytest.fixture(scope="module")
def build(golden_build):
    return golden_build


PROTOCOLS = ["hopper", "odrive", "cia402"]
HOST_IDS = {
    "hopper": {0x101, 0x102, 0x0C1, 0x0C2},
    "odrive": {p.odrive_id(n, c) for n in (1, 2) for c in (0x02, 0x07, 0x0B, 0x0D, 0x18)},
    "cia402": {0x000, 0x080, 0x201, 0x202, 0x601, 0x602},
}
"""The IDs the streamer sends, per protocol."""
SETPOINT = {"hopper": 0x101, "odrive": p.odrive_id(1, p.ODRIVE_SET_INPUT_VEL), "cia402": 0x201}
"""psi's setpoint ID, per protocol."""


def _profile(protocol, tmp_path):
    return {
        "hopper": lambda: PAPER_PROFILE,
        "odrive": lambda: _odrive(tmp_path),
        "cia402": lambda: _cia402_profile(tmp_path),
    }[protocol]()


def _host_frames(bench, protocol, since=0.0):
    """(time, id, data) of what candump recorded on the streamer's IDs from ``since``."""
    return [f for f in bench.frames() if f[1] in HOST_IDS[protocol] and f[0] >= since]


def _forger():
    return can.Bus(interface="socketcan", channel="vcan0")


def _link(state):
    subprocess.run(["ip", "link", "set", "vcan0", state], check=True)


def _is_stop(protocol, cid, data):
    """Whether a frame of the streamer is part of its safe stop (a zero, or the
    protocol's stop command), not a setpoint that moves."""
    if protocol == "hopper":
        return cid not in (0x101, 0x102) or p.decode_setpoint(_M(data)).value == 0
    if protocol == "odrive":
        node_cmd = cid & 0x1F
        if node_cmd == p.ODRIVE_SET_INPUT_VEL:
            return data[:4] == b"\0\0\0\0"
        return node_cmd == p.ODRIVE_SET_AXIS_STATE and data[0] == p.ODRIVE_IDLE
    if cid in (0x201, 0x202):
        return data[2:6] == b"\0\0\0\0"
    return True  # SYNC


class _M:
    def __init__(self, data):
        self.data = data


# --- another master ---------------------------------------------------------------------


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_forged_setpoint_mid_run_is_another_master_and_a_safe_stop(build, tmp_path, protocol):
    """A second sender's setpoint on psi's own ID (hopper: valid CRC, the next tick and
    its alive counter) stops the run within the ticks between two reads of the bus; the
    last frames of each axis are the safe stop, and no setpoint that moves follows it."""
    bench = Bench(tmp_path, protocol=protocol)
    s = _stream(build, profile=_profile(protocol, tmp_path))
    bench.wait_streaming(setpoint=FIRST_SETPOINT[protocol])
    time.sleep(0.5)
    if protocol == "hopper":
        tick = max(p.decode_setpoint(_M(d)).tick for _t, c, d in bench.frames() if c == 0x101) + 1
        forged = p.encode_setpoint(1, 12345, tick, tick & 0x0F, 0)
    elif protocol == "odrive":
        forged = p.odrive_set_input_vel(1, 3.0)
    else:
        forged = can.Message(
            arbitration_id=0x201, is_extended_id=False, data=bytes.fromhex("0f00e8030000")
        )
    bus = _forger()
    bus.send(forged)
    bus.shutdown()
    _, err = s.communicate(timeout=30)
    results = bench.finish()
    assert s.returncode == 5, err
    assert f"another master on the bus: a frame on 0x{forged.arbitration_id:03X}" in err, err
    assert "zero setpoints delivered to every axis" in err and err.count("\n") == 1, err
    frames = bench.frames()
    at = next(
        i
        for i, (_t, c, d) in enumerate(frames)
        if c == SETPOINT[protocol] and d == bytes(forged.data)
    )
    ours = [f for f in frames[at + 1 :] if f[1] == SETPOINT[protocol]]
    moving = [f for f in ours if not _is_stop(protocol, f[1], f[2])]
    assert len(moving) <= 6, len(moving)  # the bus is read every 5 ticks at 1 kHz
    first_stop = len(moving)
    assert all(_is_stop(protocol, c, d) for _t, c, d in ours[first_stop:]), ours[first_stop:]
    if protocol == "hopper":
        assert results[2]["state"] == "aborted", results[2]


def _listening(cid: int) -> bool:
    """Whether a socket on vcan0 has a filter for ``cid`` (the kernel's receive lists:
    only a streamer filters on its drivers' heartbeats)."""
    with open("/proc/net/can/rcvlist_fil") as f:  # "   vcan0     701    800007ff ..."
        return any(line.split()[:2] == ["vcan0", f"{cid:03x}"] for line in f)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_second_streamer_refuses_to_arm_and_sends_nothing(build, tmp_path, protocol):
    """Two streamers on one bus.  The second listens (``--listen 60``: until it hears
    someone) from before the first arms, so it hears the first's very first frame (the
    ARM, Clear_Errors or the SDO probe) on one of its own IDs: it stops before arming
    and sends nothing, no ARM to a running driver; the first run ends as if alone."""
    bench = Bench(tmp_path, protocol=protocol)
    heartbeat = 0x021 if protocol == "odrive" else 0x701
    bench.wait_for(f" {heartbeat:03X}#")
    profile = _profile(protocol, tmp_path)
    second = _stream(build, "--listen", "60", profile=profile)
    end = time.monotonic() + 60  # a bound for a process that never gets there
    while not _listening(heartbeat):
        assert second.poll() is None and time.monotonic() < end, second.communicate()
        time.sleep(0.01)
    first = _stream(build, profile=profile)
    _, err2 = second.communicate(timeout=60)
    _, err1 = first.communicate(timeout=60)
    results = bench.finish()
    assert first.returncode == 0, err1
    assert second.returncode == 5, err2
    assert "stopped before arming: another master on the bus: a frame on 0x" in err2, err2
    assert err2.rstrip().endswith("nothing was armed; no setpoint was sent"), err2
    assert err2.count("\n") == 1, err2
    man = read_manifest(build)
    frames = bench.frames()
    if protocol == "hopper":
        arms = [f for f in frames if f[1] in (0x0C1, 0x0C2)]
        assert len(arms) == 2, arms  # the first streamer's, one per node
        for node in (1, 2):
            assert results[node]["state"] == "done" and results[node]["rejected"] == 0
    elif protocol == "odrive":
        arming = [f for f in frames if f[1] & 0x1F in (0x07, 0x0B, 0x18)]
        assert len(arming) == 3 * 2 + 2, arming  # 3 per node to arm, and IDLE at the end
    else:
        probes = [f for f in frames if f[1] in (0x601, 0x602) and f[2][:4] == b"\x40\x00\x10\x00"]
        assert len(probes) == 2, probes  # the first streamer's probe: the second sent none
    for node in (1, 2):
        assert results[node]["accepted"] == man.ticks + 1, results[node]


# --- two drivers on one node ------------------------------------------------------------


def _wait_doubled(bench, twice: int, once: int, window: float = 0.6, timeout: float = 30.0):
    """Until candump shows both drivers of one node beating: in the last ``window`` s of
    the log, ``twice``'s heartbeats (the node with two drivers) at least 3 more than
    ``once``'s, and ``once``'s at least 3 (one driver per id beats at the same period, so
    a single driver on ``twice`` stays within about one frame of ``once``).  The drivers
    are separate processes: on a loaded host the second may start a second late, and a
    streamer started before it hears one sender only."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        frames = bench.frames()
        if frames:
            last = frames[-1][0]
            recent = [cid for t, cid, _d in frames if t >= last - window]
            if recent.count(once) >= 3 and recent.count(twice) >= recent.count(once) + 3:
                return
        time.sleep(0.05)
    raise AssertionError(f"the two drivers of 0x{twice:03x} did not both beat")


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_two_drivers_on_one_node_id_are_refused_before_arming(build, tmp_path, protocol):
    bench = Bench(tmp_path, protocol=protocol, duplicates=(1,))
    _wait_doubled(bench, *((0x701, 0x702) if protocol != "odrive" else (0x021, 0x041)))
    t0 = time.time()
    s = _stream(build, profile=_profile(protocol, tmp_path))
    _, err = s.communicate(timeout=60)
    bench.stop_drivers()
    results = bench.finish()
    assert s.returncode == 5, err
    assert "stopped before arming: two senders for psi (node 1): " in err, err
    assert (
        err.rstrip().endswith("nothing was armed; no setpoint was sent") and err.count("\n") == 1
    ), err
    words = {
        "hopper": "heartbeat alive counter",
        "odrive": "two drives answer to node 1",
        "cia402": "two drives answer SDO requests to node 1: a duplicate node id",
    }[protocol]
    assert words in err, err
    host = _host_frames(bench, protocol, t0)
    if protocol == "cia402":  # only the probe: an SDO read of the device type per node
        assert host and all(d[:4] == b"\x40\x00\x10\x00" for _t, _c, d in host), host
    else:
        assert host == [], host
    for key in (1, 101, 2):
        assert results[key].get("accepted") == 0, results[key]


# --- a state the streamer did not cause ---------------------------------------------------


@pytest.mark.parametrize("how", ["armed for a frozen driver", "interleaved with the driver"])
def test_a_forged_heartbeat_is_refused_before_arming(build, tmp_path, how):
    """A forger sends node 2's heartbeats: claiming 'armed' while the real driver is
    frozen (SIGSTOP), its counter continuing the driver's; or its own counter, alongside
    the live driver.  Either way nothing is armed, and the frozen driver, once it runs
    again, has nothing buffered to replay."""
    bench = Bench(tmp_path)
    bench.wait_for(" 701#", " 702#")
    frozen = how.startswith("armed")
    if frozen:
        bench.sims[2].send_signal(signal.SIGSTOP)
        time.sleep(0.3)
    beats = [d for _t, c, d in bench.frames() if c == 0x702]
    alive = (beats[-1][6] + 1) & 0x0F if frozen else (beats[-1][6] + 8) & 0x0F
    state = p.STATE["armed" if frozen else "idle"]
    stop = threading.Event()

    def forge():
        bus, a = _forger(), alive
        while not stop.is_set():
            bus.send(p.encode_heartbeat(2, state, 0, 0, 0, a))
            a = (a + 1) & 0x0F
            time.sleep(0.05)
        bus.shutdown()

    forger = threading.Thread(target=forge)
    forger.start()
    t0 = time.time()
    try:
        s = _stream(build)
        _, err = s.communicate(timeout=60)
    finally:
        stop.set()
        forger.join()
        if frozen:
            bench.sims[2].send_signal(signal.SIGCONT)
    time.sleep(0.3)
    bench.stop_drivers()
    results = bench.finish()
    assert s.returncode == 5, err
    words = (
        "stopped before arming: l (node 2) is armed before this run armed it: another master"
        if frozen
        else "stopped before arming: two senders for l (node 2): heartbeat alive counter"
    )
    assert words in err and err.count("\n") == 1, err
    assert _host_frames(bench, "hopper", t0) == []
    assert results[2]["accepted"] == 0 and results[2]["state"] == "idle", results[2]


def test_a_stop_before_arming_sends_nothing_and_says_so(build, tmp_path):
    """A driver is silent before arming: nothing is armed, nothing is sent (not even
    an abort frame), and the line says so."""
    bench = Bench(tmp_path, nodes=(1,))
    bench.wait_for(" 701#")
    t0 = time.time()
    s = _stream(build)
    _, err = s.communicate(timeout=60)
    bench.stop_drivers()
    bench.finish()
    assert s.returncode == 5, err
    assert "stopped before arming: no heartbeat from l (node 2) within 2.0 s;" in err, err
    assert err.rstrip().endswith("nothing was armed; no setpoint was sent"), err
    assert _host_frames(bench, "hopper", t0) == []


# --- a link that drops --------------------------------------------------------------------


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_link_down_and_up_gets_the_safe_stop_delivered(build, tmp_path, protocol):
    """``ip link set vcan0 down``, up 0.3 s later: the safe stop goes out once the bus
    takes frames again, to drivers without a watchdog (nothing else would stop them);
    candump, which outlives the link (-D), and the streamer's own log both have it."""
    sims = {n: ["--watchdog-timeout", "off"] for n in (1, 2)}
    bench = Bench(tmp_path, protocol=protocol, sim_args=sims)
    log = tmp_path / "stream.log"
    s = _stream(build, "--log", str(log), profile=_profile(protocol, tmp_path))
    bench.wait_streaming(setpoint=FIRST_SETPOINT[protocol])
    time.sleep(0.5)
    _link("down")
    t_down = time.time()
    time.sleep(0.3)
    _link("up")
    t_up = time.time()
    _, err = s.communicate(timeout=30)
    results = bench.finish()
    assert s.returncode == 5, err
    assert "Network is down" in err and err.count("\n") == 1, err
    # (", 0.31 s later, once the bus took frames again" when the streamer met the link
    # down; a streamer the rig did not run until the link was back finds it at its next
    # read of the bus, and delivers at once)
    assert "zero setpoints delivered to every axis" in err, err
    print(err.strip())
    after = _host_frames(bench, protocol, t_up - 0.05)
    assert after and all(_is_stop(protocol, c, d) for _t, c, d in after), after
    before = _host_frames(bench, protocol)
    assert [f for f in before if t_down + 0.01 < f[0] < t_up - 0.05] == []  # the link was down
    logged = [
        (m.arbitration_id, bytes(m.data))
        for m in can.LogReader(str(log))
        if m.arbitration_id in HOST_IDS[protocol]
    ]
    assert logged[-len(after) :] == [(c, d) for _t, c, d in after]  # the log has the stop too
    if protocol == "hopper":
        for node, cid in ((1, 0x101), (2, 0x102)):
            last = p.decode_setpoint(_M([d for _t, c, d in after if c == cid][-1]))
            assert last.value == 0 and last.flags & p.FLAG_ABORT
            assert results[node]["state"] == "aborted", results[node]
    elif protocol == "odrive":
        assert all(results[n]["state"] == "idle" for n in (1, 2)), results
    else:
        assert {results[n]["state"] for n in (1, 2)} == {"switch on disabled"}, results


def test_a_link_that_stays_down_is_reported_as_such(build, tmp_path):
    """The link stays down past ``--stop-deadline``: the line says the safe stop could
    not be delivered, and that the drivers' watchdogs must stop them; theirs do."""
    sims = {n: ["--watchdog-timeout", "default"] for n in (1, 2)}
    bench = Bench(tmp_path, sim_args=sims)
    s = _stream(build, "--stop-deadline", "0.5")
    bench.wait_streaming()
    time.sleep(0.5)
    flags = "/sys/class/net/vcan0/flags"
    ip = subprocess.Popen(["ip", "link", "set", "vcan0", "down"])
    try:
        while int(open(flags).read(), 16) & 0x1:  # IFF_UP: the moment the kernel takes it down
            time.sleep(0.0002)
        t_down = time.monotonic()
        s.wait(timeout=10)
        elapsed = time.monotonic() - t_down
    finally:
        ip.wait()
        time.sleep(0.2)
        _link("up")
    print(f"link down -> streamer exit: {elapsed * 1e3:.1f} ms")  # measured, not asserted
    _, err = s.communicate()
    results = bench.finish()
    assert s.returncode == 5, err
    assert err.count("\n") == 1 and "Network is down" in err, err
    assert (
        "could not deliver the safe stop (0 of 2 frames went out within 0.5 s): the bus is"
        " down; the drivers' watchdogs must stop them"
    ) in err, err
    for node in (1, 2):
        assert results[node]["fault"] == "watchdog", results[node]


def test_the_port_hides_the_socket_s_own_frames_for_the_run_and_gives_them_back():
    """A bus opened with receive_own_messages (CAN_RAW_RECV_OWN_MSGS) would hand the
    streamer its own setpoints: the port turns it off while open, and back on after."""
    import socket

    from hopper_fw.canbus.port import open_port

    bus = can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=True)
    level, opt = socket.SOL_CAN_RAW, socket.CAN_RAW_RECV_OWN_MSGS
    try:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert bus.recv(1.0).arbitration_id == 0x123  # echoed, as asked
        port = open_port(bus)
        assert port.hide_own_frames() is None
        assert bus.socket.getsockopt(level, opt) == 0
        port.send(port.prepare(can.Message(arbitration_id=0x124, data=b"", is_extended_id=False)))
        time.sleep(0.05)
        assert port.recv(0) is None  # not echoed: a frame received is another sender's
        port.close()
        assert bus.socket.getsockopt(level, opt) == 1
    finally:
        bus.shutdown()
