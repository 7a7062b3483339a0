"""MIT mode (issue 23) end to end on real SocketCAN (vcan0, under tools/vcan-run): a
hopping maneuver of profiles/hop_gait.yaml streamed by ``hopper-fw stream`` to two
``hopper-fw sim-driver --protocol mit`` processes, candump as the recorder, and every
frame it recorded decoded by the peer package mini-cheetah-motor-driver-socketcan's own
conversion functions and reply parser."""

import signal
import time

import numpy as np
import pytest
from motor_driver import canmotorlib as peer

from hopper_fw.canbus import mit
from hopper_fw.compiler.manifest import read_manifest

from .test_mit_stream import HALF_P, peer_command
from .test_vcan import Bench, _stream

pytestmark = pytest.mark.vcan
NO_WATCHDOG = ["--watchdog-timeout", "off"]  # the motors hold their rest after the stream
BUS = """bus:
  protocol: mit
  bitrate: 1000000
  heartbeat_timeout: 0.15            # a reply comes every tick
  mit: {motor: AK80-6 V1.1, kd: 1.0, hold_kp: 20}
  axes:
    psi: {node: 1, gear_ratio: 1.0}  # the hip on the motor's output shaft
    l:   {node: 2, lead: 0.3}        # 0.3 m of leg travel per motor turn
"""


@pytest.fixture(scope="module")
def hop(hop_gait_on):
    """(profile with the MIT bus, build directory)."""
    return hop_gait_on(BUS)


def _motor_frames(bench):
    """{motor id: [data of each frame to it]}, and [(motor id, position, velocity, torque)]
    of every reply, by the peer's own parser and conversion."""
    from bitstring import BitArray

    cmc = object.__new__(peer.CanMotorController)  # its parser, without its socket
    cmc._recv_bytes = BitArray(uint=0, length=48)
    cmc.motorParams = peer.AK80_6_V1p1_PARAMS
    sign = cmc.motorParams["AXIS_DIRECTION"]
    sent, replies = {1: [], 2: []}, []
    for _t, cid, data in bench.frames():
        if cid in sent:
            sent[cid].append(data)
        elif cid == 0:
            values = cmc.convert_raw_to_physical_rad(*cmc.decode_motor_status(data))
            replies.append((data[0], *(sign * x for x in values)))
    return sent, replies


def stream_answered(build, prof):
    """The stream to drives that answer every frame: at 1.5 kHz, mit's two commands and
    two replies a tick take 75 % of 1 Mbit/s, moteus' 72 % of 1/5 Mbit/s (worst case)."""
    return _stream(build, "--max-bus-load", "80", profile=prof)


def _velocity(man, axis):
    lsb = man.axes[axis].lsb
    return man.axes[axis].table * (lsb if axis == "psi" else 2.0 * np.pi * lsb / 0.3)


def test_a_hop_gait_maneuver_streams_to_two_mit_motors(hop, tmp_path):
    """Every command candump recorded is, by the peer's functions, the build's: rest
    frames at ticks 0 and N within half a position code of 0 and of the plan's end, the
    velocities between within one code of the table's and their zero-order hold within
    half a code times dt; every frame is answered; each motor, held by its last frame,
    settles where the plan ends, within half a position code."""
    prof, build = hop
    man = read_manifest(build)
    bench = Bench(tmp_path, protocol="mit", rate=man.rate_hz,
                  sim_args={n: NO_WATCHDOG for n in (1, 2)})  # fmt: skip
    try:
        s = stream_answered(build, prof)
        out, err = s.communicate(timeout=60)
    finally:  # they hold their rest: stopped, they report where it put them (and a failed
        bench.stop_drivers()  # run leaves no motor on the bus for the next test)
        results = bench.finish()
    assert s.returncode == 0, err
    assert out.count("pre-flight      ") == 3 and "v_des codes off by at most" in out
    assert "gains as the 12-bit codes carry them: kd 1 -> 1, kp 0 -> 0" in out
    sent, replies = _motor_frames(bench)
    dt, n = man.dt, man.ticks
    for node, axis in ((1, "psi"), (2, "l")):
        frames = sent[node]
        assert frames[:3] == [mit.EXIT_MOTOR_MODE, mit.ZERO_POSITION, mit.ENTER_MOTOR_MODE]
        cmds = [peer_command(d) for d in frames[3:]]
        assert len(cmds) == n + 1
        v = _velocity(man, axis)
        end = float(v[:-1].sum()) * dt
        for c, where in ((cmds[0], 0.0), (cmds[-1], end)):
            assert c["kp"] > 19.0 and abs(c["v"]) < 0.006 and abs(c["t"]) < 0.003
            assert abs(c["p"] + (c["kd"] * c["v"] + c["t"]) / c["kp"] - where) <= HALF_P * 1.000001
        got = np.array([c["v"] + c["t"] / c["kd"] for c in cmds[1:-1]])
        assert all(c["kp"] == 0.0 for c in cmds[1:-1])
        assert np.abs(got - v[1:-1]).max() <= 45.0 / 4095 * 1.000001
        assert np.abs(np.cumsum(got - v[1:-1]) * dt).max() <= 0.5 * 45.0 / 4095 * dt * 1.000001
        mine = [r for r in replies if r[0] == node]
        assert len(mine) == len(frames)  # one reply to every frame
        res = results[node]
        assert res["accepted"] == n + 1 and res["rejected"] == 0, res
        assert abs(res["settled_position_rad"] - end) <= HALF_P + 1e-9, (res, end)
        # the last reply, to tick N, decoded by the peer: where the motor was then
        assert abs(mine[-1][1] - res["position_rad"]) <= 25.0 / 65535


def _assert_safe_stop(bench, results):
    """The last four frames to the motors: zero torque to each (kp = kd = 0), then
    EXIT_MOTOR_MODE to each; both motors back in rest mode."""
    sent, _ = _motor_frames(bench)
    for node in (1, 2):
        stop, leave = sent[node][-2:]
        c = peer_command(stop)
        assert c["kp"] == 0.0 and c["kd"] == 0.0 and abs(c["t"]) < 0.003
        assert leave == mit.EXIT_MOTOR_MODE
        assert results[node]["state"] == "rest mode", results[node]


@pytest.mark.parametrize("how", ["silent", "range", "SIGINT"])
def test_each_fault_ends_in_the_safe_stop(hop, tmp_path, how):
    """A motor that stops replying, one whose reply has its position at the end of its
    range, and SIGINT: zero torque, then leave motor mode, on the bus."""
    prof, build = hop
    man = read_manifest(build)
    args = {1: NO_WATCHDOG, 2: NO_WATCHDOG}
    if how == "silent":
        args[1] = NO_WATCHDOG + ["--fault-after-ticks", "100"]
    elif how == "range":
        args[2] = NO_WATCHDOG + ["--fault-after-ticks", "100", "--reply-fault", "range"]
    bench = Bench(tmp_path, protocol="mit", rate=man.rate_hz, sim_args=args)
    try:
        s = stream_answered(build, prof)
        if how == "SIGINT":  # once l is in motor mode (" 002#" alone is the probe's EXIT)
            bench.wait_streaming(setpoint=" 002#FFFFFFFFFFFFFFFC")
            time.sleep(0.1)
            s.send_signal(signal.SIGINT)
        _, err = s.communicate(timeout=60)
        bench.wait_for(" 002#FFFFFFFFFFFFFFFD", why="no EXIT_MOTOR_MODE after the stop")
    finally:  # --once: each motor ends itself once it has left motor mode
        results = bench.finish()  # (one that never does is killed: none is left running)
    words = {
        "silent": "lost heartbeat of psi (node 1)",
        "range": "driver fault on l (node 2): reply with position 12.5 rad at the end",
        "SIGINT": "SIGINT",
    }[how]
    assert s.returncode == (130 if how == "SIGINT" else 5), err
    assert words in err and err.count("\n") == 1, err
    _assert_safe_stop(bench, results)
