"""MIT mode's frames (issue 23) against a peer nobody on this project wrote: the PyPI
package mini-cheetah-motor-driver-socketcan, its motor presets and its own conversion
functions (float_to_uint, uint_to_float, decode_motor_status), and its bit layout."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from motor_driver import canmotorlib as peer

from hopper_fw.canbus import mit
from hopper_fw.errors import InputError

PEER_PRESETS = {
    "AK80-6 V1": peer.AK80_6_V1_PARAMS,
    "AK80-6 V1.1": peer.AK80_6_V1p1_PARAMS,
    "AK80-6 V2": peer.AK80_6_V2_PARAMS,
    "AK80-9 V1.1": peer.AK80_9_V1p1_PARAMS,
    "AK80-9 V2": peer.AK80_9_V2_PARAMS,
    "AK70-10 V1.1": peer.AK70_10_V1p1_params,
    "AK10-9 V1.1": peer.AK10_9_V1p1_PARAMS,
}
R = mit.PRESETS["AK80-6 V1.1"]


def test_every_preset_is_the_peer_package_s():
    assert set(mit.PRESETS) == set(PEER_PRESETS)
    for name, theirs in PEER_PRESETS.items():
        ours = mit.PRESETS[name]
        for key in ("P", "V", "KP", "KD", "T"):
            for end in ("MIN", "MAX"):
                assert getattr(ours, f"{key.lower()}_{end.lower()}") == theirs[f"{key}_{end}"]


@given(st.floats(-12.5, 12.5), st.floats(-22.5, 22.5), st.floats(0, 500), st.floats(0, 5),
       st.floats(-12, 12))  # fmt: skip
def test_a_command_packs_as_the_peer_lays_its_bits(p, v, kp, kd, t):
    """The 8 bytes: p 16 | v 12 | kp 12 | kd 12 | t 12, big-endian, as the peer packs the
    same codes (its BitArray layout); each code decodes with the peer's uint_to_float to
    within half a code of the value asked for."""
    from bitstring import BitArray

    c = mit.command(R, p, v, kp, kd, t)
    bits = BitArray()
    for code, n in ((c.p, 16), (c.v, 12), (c.kp, 12), (c.kd, 12), (c.t, 12)):
        bits.append(BitArray(uint=code, length=n))
    assert c.pack() == bits.bytes
    assert mit.unpack_command(c.pack()) == c
    for name, x, lo, hi, n in (("p", p, -12.5, 12.5, 16), ("v", v, -22.5, 22.5, 12),
                               ("t", t, -12.0, 12.0, 12)):  # fmt: skip
        got = peer.uint_to_float(getattr(c, name), lo, hi, n)
        assert abs(got - x) <= 0.5 * (hi - lo) / ((1 << n) - 1) * (1 + 1e-9)


@given(st.floats(-22.5, 22.5))
def test_the_firmware_s_code_is_the_peer_s(x):
    assert mit.firmware_code(x, -22.5, 22.5, 12) == peer.float_to_uint(x, -22.5, 22.5, 12)


def test_zero_velocity_is_no_code():
    """v_des = 0 has no code: the firmware's (truncated) code for 0 decodes to
    -V/4095; the nearest codes are 2047 and 2048, at -V/4095 and +V/4095."""
    code = peer.float_to_uint(0.0, R.v_min, R.v_max, 12)
    assert code == 2047 and peer.uint_to_float(code, R.v_min, R.v_max, 12) == pytest.approx(
        -22.5 / 4095 * 1.0, rel=1e-12
    )
    assert mit.nearest_code(0.0, R.v_min, R.v_max, 12) == 2047
    assert all(mit.decode_value(c, R.v_min, R.v_max, 12) != 0.0 for c in range(4096))


def test_a_reply_decodes_with_the_peer_s_own_parser():
    reply = mit.Reply(motor=1, p=40000, v=2100, i=1900)
    cmc = object.__new__(peer.CanMotorController)  # its parser, without its socket
    from bitstring import BitArray

    cmc._recv_bytes = BitArray(uint=0, length=48)
    cmc.motorParams = peer.AK80_6_V1p1_PARAMS
    raw = cmc.decode_motor_status(reply.pack())
    assert raw == (40000, 2100, 1900) and mit.unpack_reply(reply.pack()) == reply
    pos, vel, cur = cmc.convert_raw_to_physical_rad(*raw)
    ours = reply.values(R)
    direction = peer.AK80_6_V1p1_PARAMS["AXIS_DIRECTION"]  # the peer's own sign convention
    assert (pos, vel, cur) == pytest.approx(tuple(direction * x for x in ours), rel=1e-12)


@given(st.floats(-12.0, 12.0), st.floats(1.0, 500.0), st.floats(0.0, 5.0))
def test_a_rest_frame_rests_the_motor_within_half_a_position_code(position, kp, kd):
    """The end frames: kp > 0, v_des and t_ff at the codes nearest 0; the PD law
    t = kp (p_des - p) + kd (v_des - v) + t_ff then has one rest (v = 0, t = 0), within
    half a position code (plus the offset the kp code can move) of the position asked."""
    c = mit.rest_command(R, position, kp, kd)
    rest = mit.rest_position(R, c)
    vals = c.values(R)
    torque = vals["kp"] * (vals["p"] - rest) + vals["kd"] * (vals["v"] - 0.0) + vals["t"]
    assert abs(torque) < 1e-9
    half = 0.5 * 25.0 / 65535
    assert abs(rest - position) <= half * (1 + 1e-9), (rest, position)


def test_values_outside_the_motor_s_range_are_refused_not_clipped():
    with pytest.raises(InputError, match=r"v 23 is outside the motor's range \[-22.5, 22.5\]"):
        mit.command(R, 0.0, 23.0, 0.0, 1.0, 0.0)
    for bad in (math.nan, math.inf):
        with pytest.raises(InputError):
            mit.nearest_code(bad, -1.0, 1.0, 12)
    with pytest.raises(InputError, match="kp"):
        mit.rest_command(R, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="enter motor mode"):
        mit.unpack_command(mit.ENTER_MOTOR_MODE)


def test_velocity_codes_carry_the_error_so_the_drift_stays_within_half_a_code():
    """A table played as v_des codes: each tick within one code of its velocity, and the
    position the codes integrate to within half a code times dt of the table's at every
    tick (the error carried); without the carry the same table drifts by far more."""
    import numpy as np

    dt = 1e-3
    t = np.linspace(0.0, 1.0, 1001)
    v = 3.0 * np.sin(np.pi * t) ** 2 + 0.0013  # a slow offset the codes cannot hold alone
    q = mit.velocity_codes(v, R, dt)
    step = 45.0 / 4095
    sent = np.array([mit.decode_value(c, R.v_min, R.v_max, 12) for c in q.codes])
    assert q.worst_velocity_error <= step * (1 + 1e-9)
    gap = np.abs(np.cumsum(sent - v) * dt)
    assert gap.max() <= 0.5 * step * dt * (1 + 1e-9) and q.drift == pytest.approx(gap.max())
    assert q.drift_without_carry > 10 * q.drift  # 22x here
    with pytest.raises(InputError, match="tick 3: v_des 30"):
        mit.velocity_codes([0.0, 1.0, 2.0, 30.0], R, dt)


# --- the simulated motor ----------------------------------------------------------------


@pytest.fixture
def motor():
    """A simulated AK80-6 V1.1 at motor id 1 and a host, on one virtual channel; the
    motor is driven frame by frame (``handle``), a frame every millisecond."""
    import itertools

    import can

    from hopper_fw.canbus.mit_motor import MitMotor

    channel = f"mit{next(_channels)}"
    host = can.Bus(interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    m = MitMotor(bus, 1, rate_hz=1000.0)
    clock = itertools.count()

    def send(data):
        at = next(clock) / 1000.0
        m.handle(can.Message(arbitration_id=1, is_extended_id=False, data=data), at)
        reply = host.recv(1.0)
        assert reply is not None and reply.arbitration_id == 0 and len(reply.data) == 6
        return peer_reply(reply.data)

    yield m, send
    host.shutdown()
    bus.shutdown()


_channels = iter(range(10**6))


def peer_reply(data):
    """(position rad, velocity rad/s, torque Nm) of a reply, by the peer's own parser and
    conversion (its sign convention undone)."""
    from bitstring import BitArray

    cmc = object.__new__(peer.CanMotorController)
    cmc._recv_bytes = BitArray(uint=0, length=48)
    cmc.motorParams = peer.AK80_6_V1p1_PARAMS
    direction = cmc.motorParams["AXIS_DIRECTION"]
    assert data[0] == 1  # the motor id
    return tuple(
        direction * x
        for x in cmc.convert_raw_to_physical_rad(*cmc.decode_motor_status(bytes(data)))
    )


def test_the_simulated_motor_answers_every_frame_and_moves_only_in_motor_mode(motor):
    m, send = motor
    cmd = mit.command(R, 0.0, 5.0, 0.0, 1.0, 0.0).pack()
    assert send(cmd)[1] == pytest.approx(0.0, abs=0.006)  # rest mode: it answers, stands
    assert not m.motor_mode and m.v == 0.0
    send(mit.ENTER_MOTOR_MODE)
    for _ in range(200):
        pos, vel, torque = send(cmd)
    # kd = 1 on 0.002 kg m^2: a first-order lag of 2 ms, settled after 200 ms at the
    # velocity where the torque is 0: v_des + t_ff / kd (t_ff too has no code for 0)
    want = mit.unpack_command(cmd).values(R)
    settled = want["v"] + want["t"] / want["kd"]
    assert m.v == pytest.approx(settled, abs=1e-9)
    assert vel == pytest.approx(settled, abs=0.5 * 45.0 / 4095 + 1e-12)
    assert pos == pytest.approx(m.p, abs=25.0 / 65535)
    send(mit.EXIT_MOTOR_MODE)
    assert send(cmd)[2] == pytest.approx(0.0, abs=12.0 / 4095)  # no torque out of motor mode
    assert m.accepted == 200


def test_a_rest_frame_brings_the_simulated_motor_to_rest_where_it_says(motor):
    """From 5 rad/s, the rest frame (kp 50, kd 1) for 0.05 rad ahead stops the motor at
    the position ``rest_position`` states: velocity 0 to 1e-9, position to 1e-9 rad."""
    m, send = motor
    send(mit.ENTER_MOTOR_MODE)
    for _ in range(100):
        send(mit.command(R, 0.0, 5.0, 0.0, 1.0, 0.0).pack())
    rest = mit.rest_command(R, m.p + 0.05, 50.0, 1.0)
    for _ in range(3000):
        send(rest.pack())
    assert abs(m.v) < 1e-9 and m.p == pytest.approx(mit.rest_position(R, rest), abs=1e-9)


@pytest.mark.parametrize("kp, kd", [(0.0, 1.0), (20.0, 1.0), (500.0, 5.0), (5.0, 0.01)])
def test_the_simulated_motor_s_exact_step_is_scipy_s_matrix_exponential(kp, kd):
    """The one-tick map of the unsaturated PD law (pure Python, so that a simulated drive
    loads no numpy), against scipy.linalg.expm of the same augmented matrix."""
    import numpy as np
    from scipy.linalg import expm

    from hopper_fw.canbus.mit_motor import _expm3

    j, dt = 0.002, 1 / 1500
    m = [[0.0, dt, 0.0], [-kp / j * dt, -kd / j * dt, dt / j], [0.0, 0.0, 0.0]]
    want = expm(np.array(m))
    assert np.abs(np.array(_expm3(m)) - want).max() <= 1e-12 * np.abs(want).max()
