"""moteus (issue 23) end to end on real SocketCAN with CAN-FD (vcan0 at MTU 72, under
tools/vcan-run): a hopping maneuver of profiles/hop_gait.yaml streamed by ``hopper-fw
stream`` to two ``hopper-fw sim-driver --protocol moteus`` processes, candump recording
the CAN-FD frames, and every command and reply decoded by the moteus package's own
parser (``moteus.parse_registers``)."""

import math
import signal
import struct
import time

import moteus
import pytest

from hopper_fw.canbus import moteus as m
from hopper_fw.canbus import protocol as p
from hopper_fw.compiler.manifest import read_manifest

from .test_vcan import Bench
from .test_vcan_mit import stream_answered

pytestmark = pytest.mark.vcan
BUS = """bus:
  protocol: moteus
  bitrate: 1000000                   # arbitration phase
  data_bitrate: 5000000              # data phase, moteus' default
  heartbeat_timeout: 0.15            # a reply comes every tick
  axes:
    psi: {node: 1, gear_ratio: 10.0}
    l:   {node: 2, lead: 0.01}
"""
GEAR, LEAD = 10.0, 0.01


@pytest.fixture(scope="module")
def hop(hop_gait_on):
    """(profile with the moteus bus, build directory)."""
    return hop_gait_on(BUS)


def _fd_frames(log):
    """(time, ID, data, is CAN-FD) of each frame of a candump -L log (CAN-FD: ID##F data)."""
    out = []
    for line in log.read_text().splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        cid, _, rest = parts[2].partition("#")
        fd = rest.startswith("#")
        data = bytes.fromhex(rest[2:] if fd else rest)
        out.append((float(parts[0].strip("()")), int(cid, 16), data, fd))
    return out


def _decoded(bench, node):
    """The package's reading of every frame to ``node`` and of each of its replies."""
    frames = _fd_frames(bench.log)
    assert all(fd for _t, cid, _d, fd in frames if cid in (0x8001, 0x8002, 0x100, 0x200))
    sent = [moteus.parse_registers(d) for _t, cid, d, _fd in frames if cid == 0x8000 | node]
    replies = [moteus.parse_registers(d).response for _t, cid, d, _fd in frames
               if cid == node << 8]  # fmt: skip
    return sent, replies


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


def test_a_hop_gait_maneuver_streams_to_two_moteus_controllers(hop, tmp_path):
    """candump's CAN-FD record, decoded by moteus.parse_registers: a query, make_stop,
    then one make_position per tick whose velocity is the table's motor rev/s as float32,
    exactly 0.0 at both ends, then make_stop; a reply to each; each controller ends where
    the plan does."""
    prof, build = hop
    man = read_manifest(build)
    bench = Bench(tmp_path, protocol="moteus", rate=man.rate_hz)
    try:
        s = stream_answered(build, prof)
        out, err = s.communicate(timeout=60)
    finally:  # --once: each ends at its make_stop after the stream (or is killed)
        results = bench.finish()
    assert s.returncode == 0, err
    for node, axis in ((1, "psi"), (2, "l")):
        sent, replies = _decoded(bench, node)
        assert sent[0].query and not sent[0].command
        assert sent[1].command == {m.MODE: m.STOPPED} and sent[-1].command == {m.MODE: m.STOPPED}
        stream = sent[2:-1]
        assert len(stream) == man.ticks + 1
        scale = p.motor_rev_per_s(axis, man.axes[axis].lsb, GEAR, LEAD)
        want = [f32(v * scale) for v in man.axes[axis].table.tolist()]
        got = [c.command[m.COMMAND_VELOCITY] for c in stream]
        assert got == want and got[0] == 0.0 and got[-1] == 0.0
        assert all(math.isnan(c.command[m.COMMAND_POSITION]) for c in stream)
        assert len(replies) == len(sent) and all(r[m.FAULT] == 0 for r in replies)
        assert [r[m.MODE] for r in replies[-2:]] == [m.POSITION_MODE, m.STOPPED]
        res = results[node]
        assert res["state"] == "stopped" and res["accepted"] == man.ticks + 1, res
        planned = man.manifest.document["axes"][axis]["displacement_planned"]
        assert res["position_rev"] == pytest.approx(sum(want) / man.rate_hz, abs=1e-12)
        assert res["position_rev"] == pytest.approx(
            p.motor_rev_per_s(axis, planned, GEAR, LEAD), rel=1e-6
        )
        # the last reply, to the make_stop, decoded by the package: where it ended
        assert replies[-1][m.POSITION] == pytest.approx(res["position_rev"], abs=1e-6)


@pytest.mark.parametrize("how", ["fault", "killed", "SIGINT"])
def test_each_fault_ends_in_the_safe_stop(hop, tmp_path, how):
    """A reply in fault mode (code 33), a controller that died, and SIGINT: zero velocity,
    then make_stop, to each controller on the bus."""
    prof, build = hop
    man = read_manifest(build)
    args = {1: ["--fault-after-ticks", "100"]} if how == "fault" else None
    bench = Bench(tmp_path, protocol="moteus", rate=man.rate_hz, sim_args=args)
    try:
        s = stream_answered(build, prof)
        if how != "fault":
            # l's first make_position (CAN-FD with BRS, "##5"; mode 10 first): its first
            # frame, the probe's query, would come before arming
            bench.wait_streaming(setpoint=" 00008002##501000A")
            time.sleep(0.1)
            if how == "killed":
                bench.sims[2].kill()
            else:
                s.send_signal(signal.SIGINT)
        _, err = s.communicate(timeout=60)
    finally:  # (a controller that never ends is killed: none is left running)
        results = bench.finish()
    words = {
        "fault": "driver fault on psi (node 1): mode fault, fault 33",
        "killed": "lost heartbeat of l (node 2)",
        "SIGINT": "SIGINT",
    }[how]
    assert s.returncode == (130 if how == "SIGINT" else 5), err
    assert words in err and err.count("\n") == 1, err
    for node in (1, 2):
        sent, _ = _decoded(bench, node)
        zero, stop = sent[-2:]
        assert zero.command[m.COMMAND_VELOCITY] == 0.0 and stop.command == {m.MODE: m.STOPPED}
        if not (how == "killed" and node == 2):
            assert results[node]["state"] == "stopped", results[node]
