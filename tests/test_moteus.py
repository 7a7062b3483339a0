"""moteus (issue 23) against its makers' own package: our reading of the register
protocol against ``moteus.parse_registers``, and streaming on python-can's virtual bus
(CAN-FD frames) to two simulated controllers, every frame decoded by the package."""

import math
import struct
import sys
from dataclasses import replace

import can
import moteus
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hopper_fw.canbus import Streamer, StreamOptions, preflight
from hopper_fw.canbus import moteus as m
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig, MoteusConfig
from hopper_fw.canbus.moteus_drive import MoteusDriver
from hopper_fw.errors import InputError, StreamError, StreamInterruptedError, VerifyError

from .simrig import SimRig

CONFIG = BusConfig(protocol="moteus")  # psi at id 1 (gear ratio 10), l at id 2 (lead 0.01)
OPTIONS = StreamOptions(late_abort=5.0, max_bus_load=1.0)  # 2 kHz: 96 % of 1/5 Mbit/s


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --- the register protocol ----------------------------------------------------------------


@given(st.one_of(st.just(0.0), st.floats(-400, 400)), st.floats(0.1, 1e4))
def test_our_reading_of_a_command_is_the_package_s(velocity, accel):
    c = moteus.Controller(id=3)
    for cmd in (c.make_position(position=math.nan, velocity=velocity, accel_limit=accel,
                                query=True),
                c.make_stop(query=True), c.make_query()):  # fmt: skip
        theirs = moteus.parse_registers(cmd.data)
        ours = m.parse(m.pad(cmd.data))
        writes = {reg: v for kind, reg, _t, v in ours if kind == "write"}
        assert writes.keys() == theirs.command.keys()
        for reg, value in theirs.command.items():
            assert (math.isnan(value) and math.isnan(writes[reg])) or writes[reg] == value
        assert [(reg, t) for kind, reg, t, _v in ours if kind == "read"] == theirs.query


@given(st.floats(-1e3, 1e3, allow_nan=False), st.floats(-100, 100), st.sampled_from([0, 1, 10]),
       st.integers(0, 127), st.sampled_from([m.INT8, m.INT16, m.INT32, m.F32]))  # fmt: skip
def test_our_replies_decode_with_the_package_s_parser(position, velocity, mode, fault, kind):
    values = [(m.MODE, m.INT8, mode), (m.POSITION, kind, position), (m.VELOCITY, kind, velocity),
              (m.TORQUE, kind, 0.0), (m.VOLTAGE, m.INT8, 24.0), (m.TEMPERATURE, m.INT8, 30.0),
              (m.FAULT, m.INT8, fault)]  # fmt: skip
    got = moteus.parse_registers(m.pad(m.reply(values))).response
    assert got[m.MODE] == mode and got[m.FAULT] == fault and got[m.VOLTAGE] == 24.0
    scale = {m.INT8: (0.01, 0.1), m.INT16: (1e-4, 2.5e-4), m.INT32: (1e-5, 1e-5)}
    for reg, x, i in ((m.POSITION, position, 0), (m.VELOCITY, velocity, 1)):
        if kind == m.F32:
            assert got[reg] == f32(x)
        else:  # saturated at the type's largest, as moteus writes it
            top = (1 << (8 << kind) - 1) - 1
            want = max(-top, min(top, int(x / scale[kind][i]))) * scale[kind][i]
            assert got[reg] == pytest.approx(want, abs=1e-12)


def test_the_frame_ids_and_lengths_are_moteus_transport_s():
    from hopper_fw.canbus.moteus_link import message

    cmd = moteus.Controller(id=5).make_position(position=math.nan, velocity=1.0, query=True)
    msg = message(cmd)
    assert msg.arbitration_id == 0x8005 and msg.is_extended_id and msg.is_fd
    assert msg.bitrate_switch and len(msg.data) == m.fd_length(len(cmd.data)) == 20
    assert bytes(msg.data).endswith(b"\x50") and m.split_id(0x0500) == (5, 0, False)
    assert [m.fd_length(n) for n in (0, 8, 9, 13, 25, 49, 64)] == [0, 8, 12, 16, 32, 64, 64]
    # a 32-byte frame at 1 and 5 Mbit/s: 56 bits of arbitration and tail, 360 of data
    assert m.fd_frame_time(25, 1_000_000, 5_000_000) == pytest.approx(56e-6 + 360 / 5e6)


def test_without_the_moteus_package_the_protocol_says_which_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "moteus", None)
    with pytest.raises(InputError, match=r"pip install 'hopper-fw\[moteus\]'"):
        m.require_moteus()


def test_the_bus_settings_of_a_can_fd_protocol():
    assert CONFIG.fd_data_bitrate == 5_000_000
    with pytest.raises(InputError, match="only for a CAN-FD protocol"):
        BusConfig(protocol="odrive", data_bitrate=5_000_000)
    with pytest.raises(InputError, match=r"data_bitrate: must be in \[1000000, 8000000\]"):
        BusConfig(protocol="moteus", data_bitrate=500_000)
    with pytest.raises(InputError, match="accel_limit"):
        MoteusConfig(accel_limit=0.0)


# --- streaming on the virtual bus -------------------------------------------------------


def MoteusRig(playback, drivers=None):
    """Two simulated controllers (ids 1 and 2) and a recorder on one virtual channel."""
    return SimRig(playback, MoteusDriver, drivers)


def commands(frames, node):
    """The package's reading of every frame to ``node``: its writes and queries."""
    return [moteus.parse_registers(bytes(f.data)) for f in frames
            if f.arbitration_id & 0x7F == node and f.arbitration_id & 0x8000]  # fmt: skip


def test_a_stream_is_the_table_in_float32_with_exact_zero_ends(short_build):
    """A query, make_stop (faults cleared), then one make_position per tick whose
    velocity is the table's motor rev/s as float32 (position nan), tick 0 and N exactly
    0.0, then make_stop; every command asks for a reply and gets one; each controller
    ends where the plan does."""
    rig = MoteusRig(short_build)
    stats = Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    frames = rig.close()
    n = short_build.ticks
    assert stats.ticks == n + 1
    for node, axis in ((1, "psi"), (2, "l")):
        got = commands(frames, node)
        assert got[0].query and not got[0].command  # the probe: a query
        assert got[1].command == {m.MODE: m.STOPPED} and got[-1].command == {m.MODE: m.STOPPED}
        stream = got[2:-1]
        assert len(stream) == n + 1
        ax = CONFIG.axis(axis)
        scale = p.motor_rev_per_s(axis, short_build.axes[axis].lsb, ax.gear_ratio, ax.lead)
        want = [f32(v * scale) for v in short_build.axes[axis].table.tolist()]
        for c, v in zip(stream, want, strict=True):
            assert c.command[m.MODE] == m.POSITION_MODE and math.isnan(
                c.command[m.COMMAND_POSITION]
            )
            assert c.command[m.COMMAND_VELOCITY] == v and m.COMMAND_ACCEL_LIMIT not in c.command
            assert (m.FAULT, m.INT8) in c.query
        first, last = stream[0].command[m.COMMAND_VELOCITY], stream[-1].command[m.COMMAND_VELOCITY]
        assert first == 0.0 and last == 0.0 and math.copysign(1, last) == 1.0
        replies = [moteus.parse_registers(bytes(f.data)).response for f in frames
                   if f.arbitration_id == node << 8]  # fmt: skip
        assert len(replies) == len(got) and all(r[m.FAULT] == 0 for r in replies)
        res = rig.results[node]
        assert res["state"] == "stopped" and res["accepted"] == n + 1 and res["rejected"] == 0
        assert res["position_rev"] == pytest.approx(sum(want) / short_build.rate_hz, abs=1e-12)


def test_an_acceleration_limit_is_sent_and_checked_at_pre_flight(short_build):
    ramp = replace(CONFIG, moteus=MoteusConfig(accel_limit=500.0))
    rig = MoteusRig(short_build)
    Streamer(rig.bus, short_build, ramp, OPTIONS).run()
    got = commands(rig.close(), 1)[2:-1]
    assert all(c.command[m.COMMAND_ACCEL_LIMIT] == 500.0 for c in got)
    with pytest.raises(VerifyError, match=r"psi: the table steps at up to [\d.]+ rev/s\^2, faster"
                       r" than bus.moteus.accel_limit 0.1 rev/s\^2"):  # fmt: skip
        preflight(short_build, replace(CONFIG, moteus=MoteusConfig(accel_limit=0.1)), OPTIONS)


def _safe_stop_on(frames):
    """The last frames to each controller: zero velocity, then make_stop."""
    for node in (1, 2):
        stop_velocity, stop = commands(frames, node)[-2:]
        assert stop_velocity.command[m.COMMAND_VELOCITY] == 0.0
        assert stop.command == {m.MODE: m.STOPPED}


def test_a_reply_in_fault_mode_ends_in_the_safe_stop(short_build):
    rig = MoteusRig(short_build, {1: {"fault_after_ticks": 300}})
    with pytest.raises(StreamError, match=r"driver fault on psi \(node 1\): mode fault, fault 33"):
        Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    _safe_stop_on(rig.close())
    assert rig.results[1]["state"] == "stopped" and rig.results[1]["fault"] == 0


def test_an_interrupt_ends_in_the_safe_stop(short_build):
    rig = MoteusRig(short_build)
    streamer = Streamer(rig.bus, short_build, CONFIG, OPTIONS)
    rig.interrupt(streamer, 0x8002, 200)
    with pytest.raises(StreamInterruptedError, match="SIGINT"):
        streamer.run()
    _safe_stop_on(rig.close())
    assert all(r["state"] == "stopped" for r in rig.results.values())


def test_a_controller_already_moving_is_another_master_s(short_build):
    """Set moving by a frame the streamer did not see (sent before its bus was opened):
    the probe's reply says position mode, and nothing is armed."""
    from hopper_fw.canbus.moteus_link import message

    rig = MoteusRig(short_build)
    other = can.Bus(interface="virtual", channel=rig.channel)
    cmd = moteus.Controller(id=2).make_position(position=math.nan, velocity=0.5, query=False)
    other.send(message(cmd))  # queued to the controller before the probe: handled first
    late = can.Bus(interface="virtual", channel=rig.channel)
    with pytest.raises(StreamError, match=r"l \(node 2\) is in position mode before this run"
                       r" armed it"):  # fmt: skip
        Streamer(late, short_build, CONFIG, OPTIONS).run()
    rig.close()
    late.shutdown()
    other.shutdown()


def test_the_bus_moteus_section_of_a_profile(tmp_path):
    from hopper_fw.profile import load_profile

    from .conftest import PAPER_PROFILE

    text = open(PAPER_PROFILE).read().replace("protocol: hopper", "protocol: moteus")
    prof = tmp_path / "moteus.yaml"
    extra = "  data_bitrate: 8000000\n  moteus: {accel_limit: 50}\n  heartbeat_timeout:"
    prof.write_text(text.replace("  heartbeat_timeout:", extra))
    bus = load_profile(str(prof)).bus
    assert bus.protocol == "moteus" and bus.fd_data_bitrate == 8_000_000
    assert bus.moteus.accel_limit == 50.0
    prof.write_text(text.replace("protocol: moteus", "protocol: odrive").replace(
        "  heartbeat_timeout:", "  data_bitrate: 5000000\n  heartbeat_timeout:"))  # fmt: skip
    with pytest.raises(InputError, match=r"bus\.data_bitrate: only for a CAN-FD protocol"):
        load_profile(str(prof))


def test_the_stream_s_data_bitrate_is_checked_and_used_by_the_pre_flight(
    short_build, tmp_path, capsys
):
    from hopper_fw.cli import main

    from .conftest import PROFILES

    text = open(f"{PROFILES}/touchdown_prep.yaml").read()
    prof = tmp_path / "touchdown_prep.yaml"
    prof.write_text(text.replace("protocol: hopper", "protocol: moteus").replace(
        "  heartbeat_timeout:", "  moteus: {accel_limit: null}\n  heartbeat_timeout:"))  # fmt: skip
    build = str(short_build.manifest.directory)
    log = str(tmp_path / "x.log")
    base = ["stream", build, "--profile", str(prof), "--dry-run", "--log", log]
    for extra, code, words in (
        (["--data-bitrate", "9000000"], 2, "--data-bitrate: must be in [1000000, 8000000]"),
        (["--data-bitrate", "1000000"], 4, "bus load 301% at 1000000 bit/s, data phase 1000000"),
        (["--max-bus-load", "100"], 0, ""),
    ):
        assert main(base + extra) == code
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == (code != 0), err


def test_a_second_sender_on_the_controllers_ids_is_refused_before_anything_moves(short_build):
    """Another master's make_position to a controller (a 29-bit CAN-FD ID among the
    master IDs), on the bus as the streamer listens: it sends nothing."""
    from hopper_fw.canbus.moteus_link import message

    rig = MoteusRig(short_build)
    mine = rig.streamer_sends()
    other = can.Bus(interface="virtual", channel=rig.channel)
    cmd = moteus.Controller(id=1).make_position(position=math.nan, velocity=1.0, query=True)
    other.send(message(cmd))
    with pytest.raises(StreamError, match=r"stopped before arming: another master on the bus:"
                       r" a frame on 0x8001 \(psi's command"):  # fmt: skip
        Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    rig.close()
    other.shutdown()
    assert mine == []
