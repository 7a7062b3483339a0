"""Streaming in MIT mode (issue 23) on python-can's virtual bus: the streamer's production
path to two simulated MIT motors, every frame judged by the conversion functions of the
peer package mini-cheetah-motor-driver-socketcan, the rest frames at both ends, the
safe stop (zero torque, then leave motor mode) on each fault."""

import threading
from dataclasses import replace

import can
import numpy as np
import pytest
from motor_driver import canmotorlib as peer

from hopper_fw.canbus import Streamer, StreamOptions, mit, preflight, preflight_notes
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import AxisBus, BusConfig, MitConfig
from hopper_fw.canbus.mit_motor import MitMotor
from hopper_fw.errors import InputError, StreamError, StreamInterruptedError, VerifyError

from .simrig import SimRig

R = mit.PRESETS["AK80-6 V1.1"]
HALF_P = 0.5 * 25.0 / 65535  # half a position code of the AK80-6 V1.1, rad
CONFIG = BusConfig(protocol="mit", psi=AxisBus(1, gear_ratio=1.0), l=AxisBus(2, lead=0.3))
"""psi on the motor's output shaft, l through 0.3 m of travel per motor turn."""
# two commands and two replies per tick: a 2 kHz build needs the whole of a 1 Mbit/s bus
OPTIONS = StreamOptions(late_abort=5.0, max_bus_load=1.0)


def peer_command(data: bytes) -> dict:
    """A command's values by the peer's own uint_to_float, over its bit layout."""
    from bitstring import BitArray

    bits = BitArray(uint=int.from_bytes(bytes(data), "big"), length=64)
    fields = {"p": (0, 16, R.p_min, R.p_max), "v": (16, 12, R.v_min, R.v_max),
              "kp": (28, 12, R.kp_min, R.kp_max), "kd": (40, 12, R.kd_min, R.kd_max),
              "t": (52, 12, R.t_min, R.t_max)}  # fmt: skip
    return {
        k: peer.uint_to_float(bits[at : at + n].uint, lo, hi, n)
        for k, (at, n, lo, hi) in fields.items()
    }


def motor_velocity(playback, axis: str, config=CONFIG) -> np.ndarray:
    """The table of ``axis`` in motor rad/s, computed here from the gear ratio or lead."""
    ax = config.axis(axis)
    lsb = playback.axes[axis].lsb
    per_lsb = lsb * ax.gear_ratio if axis == "psi" else 2.0 * np.pi * lsb / ax.lead
    return playback.axes[axis].table * per_lsb


def MitRig(playback, drivers=None):
    """Two simulated MIT motors (ids 1 and 2) and a recorder on one virtual channel."""
    return SimRig(playback, MitMotor, drivers)


def commands_to(frames, node):
    return [bytes(m.data) for m in frames if m.arbitration_id == node]


def test_a_stream_rests_at_both_ends_and_ends_where_the_plan_does(short_build):
    """touchdown_prep (0.45 s at 2 kHz, limits active) to two MIT motors: after EXIT and
    ZERO_POSITION, ENTER_MOTOR_MODE, then one command per tick.  By the peer's functions,
    ticks 0 and N are rest frames (kp > 0; v_des, t_ff the codes nearest 0) whose rest
    is within half a position code of 0 and of the plan's end; the ticks between carry
    kp 0, the profile's kd and velocities whose zero-order hold follows the table's within
    half a code times dt; the motor held by the last frame settles where the plan ends."""
    rig = MitRig(short_build)
    stats = Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    frames = rig.close()
    n, dt = short_build.ticks, short_build.dt
    assert stats.ticks == n + 1
    for node, axis in ((1, "psi"), (2, "l")):
        sent = commands_to(frames, node)
        assert sent[:3] == [mit.EXIT_MOTOR_MODE, mit.ZERO_POSITION, mit.ENTER_MOTOR_MODE]
        cmds = [peer_command(d) for d in sent[3:]]
        assert len(cmds) == n + 1  # nothing after tick N: the motor holds its rest
        v = motor_velocity(short_build, axis)
        end = float(np.sum(v[:-1])) * dt  # the table's zero-order hold, motor rad
        for c, where in ((cmds[0], 0.0), (cmds[-1], end)):
            assert c["kp"] == pytest.approx(20.0, abs=0.5 * 500 / 4095)
            assert abs(c["v"]) == pytest.approx(22.5 / 4095) and abs(c["t"]) == pytest.approx(
                12.0 / 4095
            )
            rest = c["p"] + (c["kd"] * c["v"] + c["t"]) / c["kp"]
            assert abs(rest - where) <= HALF_P * (1 + 1e-9)
        middle = cmds[1:-1]
        assert all(c["kp"] == 0.0 and c["kd"] == pytest.approx(1.0, abs=5.0 / 4095)
                   for c in middle)  # fmt: skip
        # the motor's steady velocity under kp = 0 is v_des + t_ff / kd
        got = np.array([c["v"] + c["t"] / c["kd"] for c in middle])
        gap = np.abs(np.cumsum(got - v[1:-1]) * dt)
        assert gap.max() <= 0.5 * 45.0 / 4095 * dt * (1 + 1e-6)
        res = rig.results[node]
        assert res["accepted"] == n + 1 and res["rejected"] == 0 and res["state"] == "motor mode"
        assert res["entered"] == 1
        assert abs(res["settled_position_rad"] - end) <= HALF_P + 1e-9
    replies = [m for m in frames if m.arbitration_id == 0]
    assert len(replies) == 2 * (3 + n + 1)  # one to every frame


def test_position_feed_forward_pins_the_plan_s_position(short_build):
    """kp 5 with p_des the plan's mid-tick position: the pre-flight states how close the
    PD law pins the motor to the plan; every p_des code is the nearest to that position."""
    cfg = replace(CONFIG, mit=MitConfig(kp=5.0))
    rig = MitRig(short_build)
    Streamer(rig.bus, short_build, cfg, OPTIONS).run()
    frames = rig.close()
    dt = short_build.dt
    notes = preflight_notes(short_build, cfg)
    assert notes[0].startswith("gains as the 12-bit codes carry them: kd 1 -> 1, kp 5 -> 5.00611")
    assert len(notes) == 3 and all("with kp 5 the PD law pins it within" in x for x in notes[1:])
    v = motor_velocity(short_build, "psi")
    plan = np.concatenate([[0.0], np.cumsum(v[:-1]) * dt])
    cmds = [peer_command(d) for d in commands_to(frames, 1)[3:]]
    for k, c in enumerate(cmds[1:-1], start=1):
        assert abs(c["p"] - (plan[k] + 0.5 * v[k] * dt)) <= HALF_P * (1 + 1e-9)
        assert c["kp"] == pytest.approx(5.0, abs=0.5 * 500 / 4095)
    assert abs(rig.results[1]["settled_position_rad"] - plan[-1]) <= HALF_P + 1e-9


def _safe_stop_on(frames, nodes=(1, 2)):
    """The last frames to the motors: zero torque to each (kp = kd = 0, t_ff the code
    nearest 0, by the peer's functions), then EXIT_MOTOR_MODE to each."""
    last = [m for m in frames if m.arbitration_id in nodes][-4:]
    assert [m.arbitration_id for m in last] == [*nodes, *nodes]
    for m in last[:2]:
        c = peer_command(m.data)
        assert c["kp"] == 0.0 and c["kd"] == 0.0 and abs(c["t"]) == pytest.approx(12.0 / 4095)
    assert all(bytes(m.data) == mit.EXIT_MOTOR_MODE for m in last[2:])


def test_a_motor_that_stops_replying_ends_in_the_safe_stop(short_build):
    rig = MitRig(short_build, {1: {"fault_after_ticks": 300}})
    cfg = replace(CONFIG, heartbeat_timeout=0.05)
    with pytest.raises(StreamError, match=r"lost heartbeat of psi \(node 1\)") as err:
        Streamer(rig.bus, short_build, cfg, OPTIONS).run()
    assert "zero setpoints delivered to every axis" in str(err.value)
    frames = rig.close()
    _safe_stop_on(frames)
    assert rig.results[1]["state"] == "rest mode" and rig.results[2]["state"] == "rest mode", (
        rig.results
    )


def test_a_reply_at_the_end_of_its_range_ends_in_the_safe_stop(short_build):
    rig = MitRig(short_build, {2: {"fault_after_ticks": 100, "reply_fault": "range"}})
    with pytest.raises(StreamError, match=r"driver fault on l \(node 2\): reply with position"
                       r" 12.5 rad at the end of its range"):  # fmt: skip
        Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    _safe_stop_on(rig.close())


def test_an_interrupt_ends_in_the_safe_stop(short_build):
    rig = MitRig(short_build)
    streamer = Streamer(rig.bus, short_build, CONFIG, OPTIONS)
    rig.interrupt(streamer, 2, 200)
    with pytest.raises(StreamInterruptedError, match="SIGINT"):
        streamer.run()
    _safe_stop_on(rig.close())


def test_two_motors_on_one_id_are_refused_before_anything_moves(short_build):
    """Both reply to the probe's frames: twice as many replies as frames."""
    rig = MitRig(short_build)
    twin = can.Bus(interface="virtual", channel=rig.channel)
    other = MitMotor(twin, 1, rate_hz=short_build.rate_hz)
    thread = threading.Thread(target=other.run, kwargs={"stop": rig.stop}, daemon=True)
    thread.start()
    with pytest.raises(StreamError, match=r"two senders for psi \(node 1\): \d replies to 2"
                       r" frames: two motors answer to id 1; nothing was armed"):  # fmt: skip
        Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    frames = rig.close()
    thread.join(timeout=30)
    twin.shutdown()
    assert mit.ENTER_MOTOR_MODE not in [bytes(m.data) for m in frames]


def test_the_pre_flight_refuses_what_the_motor_cannot_be_sent(short_build):
    """Nothing is clipped: a velocity beyond V_MAX, a position beyond P_MAX (the build's
    l through a finer lead), a bus that two commands and two replies per tick overload."""
    slow = MitConfig(motor="custom", p_max=12.5, v_max=5.0, kp_max=500, kd_max=5, t_max=12)
    with pytest.raises(VerifyError, match=r"l \(motor 2\): tick \d+: v_des -?5\.\d+ is outside"
                       r" the motor's range \[-5, 5\]"):  # fmt: skip
        preflight(short_build, replace(CONFIG, mit=slow), OPTIONS)
    far = replace(CONFIG, psi=AxisBus(1, gear_ratio=30.0))  # 0.44 rad of psi is 13 rad
    with pytest.raises(VerifyError, match=r"psi \(motor 1\): tick \d+: the plan's position 12.5"):
        preflight(short_build, far, OPTIONS)
    with pytest.raises(
        VerifyError, match=r"bus load 100% at 1000000 bit/s \(worst-case bit stuffing\)"
    ):
        preflight(short_build, CONFIG, StreamOptions())
    # per tick two 8-byte commands of 135 bits and two 6-byte replies of 115
    assert p.frame_bits(8) == 135 and p.frame_bits(6) == 115
    assert preflight(short_build, CONFIG, OPTIONS) == pytest.approx(2000 * 500 / 1e6)


def test_the_pre_flight_states_the_quantisation(short_build):
    notes = preflight_notes(short_build, CONFIG)
    assert [x.split(" ")[0] for x in notes] == ["gains", "psi", "l"]
    for line in notes[1:]:
        assert "v_des codes off by at most 0.01" in line and "with the error carried" in line
        assert "rest frames at 0.000151 and" in line and "within 0.00019" in line


def test_the_bus_mit_section_of_a_profile(tmp_path):
    from hopper_fw.profile import load_profile

    from .conftest import PAPER_PROFILE

    text = open(PAPER_PROFILE).read().replace("protocol: hopper", "protocol: mit")
    prof = tmp_path / "mit.yaml"

    def bus(section: str):
        prof.write_text(
            text.replace("  heartbeat_timeout:", f"  mit: {section}\n  heartbeat_timeout:")
        )
        return load_profile(str(prof)).bus

    assert "heartbeat_timeout:" in text
    cfg = bus("{motor: AK80-9 V2, kd: 2.0, kp: 3, hold_kp: 40, master_id: 5}")
    assert cfg.mit.ranges() == mit.PRESETS["AK80-9 V2"] and cfg.mit.kd == 2.0
    custom = bus("{motor: custom, p_max: 12.5, v_max: 45, kp_max: 500, kd_max: 5, t_max: 18}")
    assert custom.mit.ranges() == mit.MitRanges(-12.5, 12.5, -45, 45, 0, 500, 0, 5, -18, 18)
    for section, words in (
        ("{motor: custom, p_max: 12.5}", "bus.mit.v_max: motor: custom needs v_max"),
        ("{v_max: 30}", "bus.mit.v_max: only with motor: custom"),
        ("{kd: 0}", "bus.mit.kd: "),
        ("{kd: 6}", "bus.mit.kd: "),
        ("{master_id: 1}", "node 1 is bus.mit.master_id"),
        ("{motor: AK99}", "bus.mit.motor: expected one of AK80-6 V1, "),
    ):
        with pytest.raises(InputError, match=words.replace(".", r"\.").replace("(", r"\(")):
            bus(section)


def test_the_dbc_decodes_every_field_as_the_peer_does(short_build):
    """``hopper-fw dbc``'s MIT messages, loaded by cantools: each command of a stream and a
    reply decode to the peer's uint_to_float values."""
    import cantools

    from hopper_fw.canbus.dbc import generate_dbc
    from hopper_fw.canbus.mit_link import plan_streams

    db = cantools.database.load_string(generate_dbc(CONFIG, {"psi": 1e-4, "l": 1e-5}, 2000))
    streams = plan_streams(CONFIG, short_build)
    for node, axis in ((1, "psi"), (2, "l")):
        for c in streams[axis].commands[::50]:
            got = db.decode_message(node, c.pack())
            want = peer_command(c.pack())
            for ours, theirs in (("p_des", "p"), ("v_des", "v"), ("kp", "kp"), ("kd", "kd"),
                                 ("t_ff", "t")):  # fmt: skip
                assert got[ours] == pytest.approx(want[theirs], abs=1e-12)
    reply = mit.Reply(2, 40000, 2100, 1900).pack()
    got = db.decode_message(0, reply)
    assert got["motor_id"] == 2
    assert (got["position"], got["velocity"], got["torque"]) == pytest.approx(
        (peer.uint_to_float(40000, -12.5, 12.5, 16), peer.uint_to_float(2100, -22.5, 22.5, 12),
         peer.uint_to_float(1900, -12.0, 12.0, 12)), abs=1e-12)  # fmt: skip


def test_check_log_refuses_an_mit_log_in_one_line(short_build, tmp_path, capsys):
    from hopper_fw.cli import main

    from .conftest import PROFILES

    prof = tmp_path / "touchdown_prep.yaml"
    text = open(f"{PROFILES}/touchdown_prep.yaml").read()
    assert "protocol: hopper" in text
    prof.write_text(text.replace("protocol: hopper", "protocol: mit"))
    log = tmp_path / "run.log"
    log.write_text("(1.0) vcan0 001#FFFFFFFFFFFFFFFC\n")
    code = main(["check-log", str(log), "--build", str(short_build.manifest.directory),
                 "--profile", str(prof)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "check-log does not read MIT-mode logs yet" in err
    assert err.count("\n") == 1


def test_gains_the_codes_would_send_as_zero_are_refused_and_the_notes_say_what_is_sent(
    short_build,
):
    """Nothing is rounded away: a gain below half its 12-bit step would go out as 0; the
    pre-flight states each gain as its code carries it."""
    for key, value in (("hold_kp", 0.05), ("kd", 0.0001), ("kp", 0.01)):
        with pytest.raises(InputError, match=f"{key}: .* it would be sent as 0"):
            MitConfig(**{key: value})
    notes = preflight_notes(short_build, replace(CONFIG, mit=MitConfig(kd=0.7)))
    assert notes[0] == (
        "gains as the 12-bit codes carry them: kd 0.7 -> 0.699634, kp 0 -> 0, hold_kp 20 -> 20.0244"
    )


def test_a_heartbeat_timeout_within_two_ticks_is_refused(short_build):
    fast = replace(CONFIG, heartbeat_timeout=0.0009)  # 2 kHz: a reply every 0.5 ms
    with pytest.raises(VerifyError, match=r"heartbeat_timeout 0.0009 s: the mit drives reply"
                       r" once a tick \(0.5 ms\), so it must exceed two ticks"):  # fmt: skip
        preflight(short_build, fast, OPTIONS)


def test_motors_that_never_answer_stop_the_run_before_anything_moves(short_build):
    bus = can.Bus(interface="virtual", channel="mit-nobody")
    options = replace(OPTIONS, arm_timeout=0.2)
    words = r"no answer from psi \(node 1\), l \(node 2\) to EXIT_MOTOR_MODE and ZERO_POSITION"
    with pytest.raises(StreamError, match=words + r" within 0.2 s; nothing was armed"):
        Streamer(bus, short_build, CONFIG, options).run()
    bus.shutdown()


def test_sim_driver_refuses_what_an_mit_motor_does_not_do(capsys):
    from hopper_fw.cli import main

    for args, words in (
        (["--master-id", "1"], "--master-id 1: the motor's own id (--node)"),
        (["--heartbeat-period", "0.1"], "--heartbeat-period: a mit drive sends no heartbeat"),
        (["--fd"], "--fd: protocol mit sends classic CAN frames"),
    ):
        code = main(["sim-driver", "--protocol", "mit", "--node", "1", "-i", "virtual",
                     "-c", "mit-refused", "--timeout", "0.1", *args])  # fmt: skip
        err = capsys.readouterr().err
        assert code == 2 and words in err and err.count("\n") == 1, err


def test_a_second_sender_on_the_motors_ids_is_refused_before_anything_moves(short_build):
    """Another master's command to a motor, on the bus as the streamer listens: it sends
    nothing, not even the probe."""
    rig = MitRig(short_build)
    mine = rig.streamer_sends()
    other = can.Bus(interface="virtual", channel=rig.channel)
    other.send(can.Message(arbitration_id=2, is_extended_id=False,
                           data=mit.command(R, 0.0, 1.0, 0.0, 1.0, 0.0).pack()))  # fmt: skip
    with pytest.raises(StreamError, match=r"stopped before arming: another master on the bus:"
                       r" a frame on 0x002 \(l's command"):  # fmt: skip
        Streamer(rig.bus, short_build, CONFIG, OPTIONS).run()
    rig.close()
    other.shutdown()
    assert mine == []
