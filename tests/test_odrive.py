"""ODrive CANSimple (firmware 0.6.x) judged by ODrive's own DBC, odrive-cansimple-0.6.10.dbc
(shipped in the PyPI package odrive-can), through cantools: every frame the streamer and
the simulator send or read, and the simulator's behaviour as a new ODrive's."""

import struct
import threading
import time

import can
import cantools
import numpy as np
import pytest

from hopper_fw.canbus import BusConfig, Streamer, StreamOptions, make_driver
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import OdriveConfig
from hopper_fw.canbus.dbc import generate_dbc
from hopper_fw.errors import InputError, StreamError

from .conftest import odrive_dbc_path
from .test_canbus import Rig, _channel


@pytest.fixture(scope="module")
def odrive_db():
    return cantools.database.load_file(odrive_dbc_path())


def _by_dbc(db, msg: can.Message) -> dict:
    """Decodes ``msg`` by ODrive's DBC, insisting on its exact length."""
    spec = db.get_message_by_frame_id(msg.arbitration_id)
    assert len(msg.data) == spec.length, (spec.name, len(msg.data), spec.length)
    return spec.name, db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)


@pytest.mark.parametrize(
    "frame, name, values",
    [
        (p.odrive_set_axis_state(1, 8), "Axis1_Set_Axis_State", {"Axis_Requested_State": 8}),
        (
            p.odrive_set_controller_mode(1, 2, 2),
            "Axis1_Set_Controller_Mode",
            {"Control_Mode": 2, "Input_Mode": 2},
        ),
        (p.odrive_clear_errors(2), "Axis2_Clear_Errors", {"Identify": 0}),
        (
            p.odrive_set_input_vel(2, -1.5, 0.25),
            "Axis2_Set_Input_Vel",
            {"Input_Vel": -1.5, "Input_Torque_FF": 0.25},
        ),
        (p.odrive_estop(1), "Axis1_Estop", {}),
        (
            p.odrive_heartbeat(1, 0x1000000, 1, 0, True),
            "Axis1_Heartbeat",
            {
                "Axis_Error": 0x1000000,
                "Axis_State": 1,
                "Procedure_Result": 0,
                "Trajectory_Done_Flag": 1,
            },
        ),
        (
            p.odrive_encoder_estimates(2, 12.5, -0.75),
            "Axis2_Get_Encoder_Estimates",
            {"Pos_Estimate": 12.5, "Vel_Estimate": -0.75},
        ),
    ],
)
def test_every_frame_has_the_layout_of_odrives_dbc(odrive_db, frame, name, values):
    got, decoded = _by_dbc(odrive_db, frame)
    assert got == name
    assert {k: decoded[k] for k in values} == values
    named = odrive_db.decode_message(frame.arbitration_id, bytes(frame.data))
    if "Axis_Requested_State" in named:  # the DBC's own value names
        assert named["Axis_Requested_State"] == "CLOSED_LOOP_CONTROL"
    if "Control_Mode" in named:
        assert (named["Control_Mode"], named["Input_Mode"]) == ("VELOCITY_CONTROL", "VEL_RAMP")
    # and the DBC's own encoding is byte for byte ours
    assert odrive_db.encode_message(name, {**{k: 0 for k in decoded}, **values}) == bytes(
        frame.data
    )


def test_our_dbc_for_odrive_is_a_subset_of_odrives(odrive_db):
    cfg = BusConfig(protocol="odrive")
    ours = cantools.database.load_string(generate_dbc(cfg, {"psi": 1e-4, "l": 1e-5}, 1000))
    assert len(ours.messages) == 2 * 7
    for m in ours.messages:
        ref = odrive_db.get_message_by_frame_id(m.frame_id)
        assert (m.name, m.length) == (ref.name, ref.length)
        layout = {
            s.name: (s.start, s.length, s.byte_order, s.is_signed, s.is_float) for s in m.signals
        }
        assert layout == {
            s.name: (s.start, s.length, s.byte_order, s.is_signed, s.is_float) for s in ref.signals
        }


def test_a_stream_speaks_only_odrives_dbc(odrive_db, short_build):
    # everything on the bus, both ways, decodes by the DBC with its exact lengths; the
    # startup follows ODrive's documented order and the end idles the axes
    rig = Rig(short_build, "odrive")
    cfg = BusConfig(protocol="odrive")
    Streamer(rig.bus, short_build, cfg, StreamOptions(late_abort=5.0)).run()
    rig.close()
    names = [_by_dbc(odrive_db, m)[0] for m in rig.frames]
    host = [n for n, m in zip(names, rig.frames, strict=True) if "Heartbeat" not in n]
    host = [n for n in host if "Encoder" not in n]
    for node in (1, 2):
        mine = [n.split("_", 1)[1] for n in host if n.startswith(f"Axis{node}_")]
        assert mine[:3] == ["Clear_Errors", "Set_Controller_Mode", "Set_Axis_State"]
        assert mine[3:-1] == ["Set_Input_Vel"] * (short_build.ticks + 1)
        assert mine[-1] == "Set_Axis_State"
    modes = [
        odrive_db.decode_message(m.arbitration_id, bytes(m.data), decode_choices=False)
        for m, n in zip(rig.frames, names, strict=True)
        if n.endswith("Set_Controller_Mode")
    ]
    assert all(d["Control_Mode"] == 2 and d["Input_Mode"] == 1 for d in modes), modes
    for node in (1, 2):
        assert rig.results[node]["ignored"] == 0 and rig.results[node]["rejected"] == 0


class _Drive:
    """One simulated ODrive on its own virtual channel, and a host bus to talk to it."""

    def __init__(self, **kw):
        ch = f"od{next(_channel)}"
        self.host = can.Bus(interface="virtual", channel=ch)
        self.bus = can.Bus(interface="virtual", channel=ch)
        self.drv = make_driver("odrive", self.bus, 3, rate_hz=1000, **kw)
        self.stop = threading.Event()
        self.out = {}
        self.t = threading.Thread(
            target=lambda: self.out.update(self.drv.run(stop=self.stop, timeout=20))
        )
        self.t.start()

    def send(self, *frames):
        for f in frames:
            self.host.send(f)
        self.sync()

    MARK = "command 0x0d of 1 bytes (the DBC has 8)"

    def sync(self):
        """Until the drive has handled everything sent before: a malformed frame is sent
        and waited for, rejected after the rest (frames are handled in order), so the
        test waits on progress, not on time."""
        before = self.drv.rejections.count(self.MARK)
        self.host.send(
            can.Message(
                arbitration_id=p.odrive_id(3, p.ODRIVE_SET_INPUT_VEL),
                is_extended_id=False,
                data=b"\0",
            )
        )
        end = time.monotonic() + 10
        while self.drv.rejections.count(self.MARK) == before and time.monotonic() < end:
            time.sleep(0.001)
        assert self.drv.rejections.count(self.MARK) == before + 1, self.drv.rejections

    def close(self):
        self.stop.set()
        self.t.join(timeout=10)
        self.host.shutdown()
        self.bus.shutdown()
        return self.out


def test_the_simulated_odrive_starts_idle_in_position_control_like_a_new_one():
    d = _Drive()
    d.send(p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP))
    d.send(*[p.odrive_set_input_vel(3, 2.0)] * 100)  # position control: nothing moves
    assert d.drv.position == 0.0 and d.drv.ignored == 100 and d.drv.accepted == 0
    d.send(p.odrive_set_controller_mode(3, p.ODRIVE_VELOCITY_CONTROL, p.ODRIVE_PASSTHROUGH))
    d.send(*[p.odrive_set_input_vel(3, 2.0)] * 100)  # 0.1 s at 2 rev/s
    out = d.close()
    assert out["control_mode"] == "velocity" and out["accepted"] == 100
    assert out["position_rev"] == pytest.approx(0.2, rel=1e-12)
    assert out["rejections"] == ["command 0x0d of 1 bytes (the DBC has 8)"] * 4


def test_the_simulated_odrive_refuses_frames_of_another_length():
    d = _Drive()
    # firmware 0.5-era 4-byte Set_Axis_State: refused, the drive stays idle
    short = can.Message(
        arbitration_id=p.odrive_id(3, p.ODRIVE_SET_AXIS_STATE),
        is_extended_id=False,
        data=struct.pack("<I", p.ODRIVE_CLOSED_LOOP),
    )
    d.send(short)
    assert d.drv.axis_state == p.ODRIVE_IDLE
    assert d.drv.rejections[0] == "command 0x07 of 4 bytes (the DBC has 8)"
    d.close()


def test_odrive_error_codes_are_those_of_firmware_0_6():
    assert p.ODRIVE_ERROR["WATCHDOG_TIMER_EXPIRED"] == 0x1000000
    assert p.ODRIVE_ERROR["ESTOP_REQUESTED"] == 0x2000000
    assert p.ODRIVE_ERRORS[0x800] == "DC_BUS_OVER_REGEN_CURRENT"
    d = _Drive()
    d.send(p.odrive_estop(3))
    assert d.drv.axis_error == 0x2000000
    d.send(p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP))  # refused while in error
    assert d.drv.axis_state == p.ODRIVE_IDLE
    d.send(p.odrive_clear_errors(3), p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP))
    assert d.drv.axis_error == 0 and d.drv.axis_state == p.ODRIVE_CLOSED_LOOP
    out = d.close()
    assert p.odrive_error_text(0x2000000) == "0x2000000 (ESTOP_REQUESTED)"
    assert out["rejections"][1].startswith("closed loop refused: axis error 0x2000000")
    assert out["errors"] == ["0x2000000 (ESTOP_REQUESTED): estop"]


def test_the_odrive_watchdog_is_off_by_default_and_fed_by_any_valid_frame():
    # off, as axis.config.enable_watchdog: a silent host leaves the axis in closed loop
    d = _Drive()
    d.send(p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP))
    time.sleep(0.05)
    d.sync()
    assert d.drv.axis_state == p.ODRIVE_CLOSED_LOOP and d.drv.axis_error == 0
    d.close()
    # configured: it fires after its timeout without a valid frame...
    d = _Drive(watchdog_timeout=0.02)
    d.send(p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP))
    end = time.monotonic() + 10
    while d.drv.axis_error == 0 and time.monotonic() < end:
        time.sleep(0.002)
    assert d.drv.axis_error == p.ODRIVE_ERROR["WATCHDOG_TIMER_EXPIRED"]
    assert d.drv.axis_state == p.ODRIVE_IDLE
    d.close()
    # ...and any valid frame feeds it (the drive's clock is the frames' own stamps)
    d = _Drive(watchdog_timeout=0.02)
    drv = d.drv
    drv.handle(p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP), 100.0)
    for k in range(1, 50):  # a Clear_Errors every 10 ms for 0.5 s
        drv.handle(p.odrive_clear_errors(3), 100.0 + 0.01 * k)
        drv.housekeeping(100.0 + 0.01 * k + 0.005)
    assert drv.axis_error == 0 and drv.axis_state == p.ODRIVE_CLOSED_LOOP
    drv.housekeeping(100.0 + 0.49 + 0.021)
    assert drv.axis_error == p.ODRIVE_ERROR["WATCHDOG_TIMER_EXPIRED"]
    d.close()


def test_vel_ramp_input_mode_ramps_at_the_configured_rate():
    d = _Drive(vel_ramp_rate=10.0)  # rev/s^2: 0.01 rev/s per 1 ms tick
    d.send(
        p.odrive_set_controller_mode(3, p.ODRIVE_VELOCITY_CONTROL, p.ODRIVE_VEL_RAMP),
        p.odrive_set_axis_state(3, p.ODRIVE_CLOSED_LOOP),
    )
    d.send(*[p.odrive_set_input_vel(3, 1.0)] * 50)
    assert d.drv.vel == pytest.approx(0.5, rel=1e-12)
    d.close()


def test_a_latched_error_is_cleared_at_arming_and_the_stream_runs(short_build):
    # a drive left in ESTOP_REQUESTED by an earlier run: Clear_Errors, then closed loop
    rig = Rig(short_build, "odrive")
    rig.bus.send(p.odrive_estop(1))
    Streamer(
        rig.bus, short_build, BusConfig(protocol="odrive"), StreamOptions(late_abort=5.0)
    ).run()
    rig.close()
    assert rig.results[1]["axis_error"] == 0 and rig.results[1]["accepted"] > 0


def test_an_odrive_that_leaves_closed_loop_aborts_the_stream(short_build):
    rig = Rig(short_build, "odrive")

    def idle(m):
        hb = m.arbitration_id == p.odrive_id(2, p.ODRIVE_HEARTBEAT)
        return hb and p.decode_odrive_heartbeat(m).axis_state == p.ODRIVE_IDLE

    def leave_closed_loop():  # in the streamer's thread at tick 150; it waits for the drive
        since = len(rig.sent[2])
        rig.drivers[2]._idle()  # the drive's own doing (a command from elsewhere is a master)
        rig.wait_sent(2, idle, "an idle heartbeat", since)

    rig.at_tick(150, leave_closed_loop)
    with pytest.raises(StreamError, match=r"driver fault on l \(node 2\): left closed loop"):
        Streamer(
            rig.bus, short_build, BusConfig(protocol="odrive"), StreamOptions(late_abort=5.0)
        ).run()
    rig.close()


def test_odrive_options_are_checked():
    assert OdriveConfig("vel_ramp", 50.0).vel_ramp_rate == 50.0
    for kw, words in (
        ({"input_mode": "trap_traj"}, "passthrough, vel_ramp"),
        ({"input_mode": "vel_ramp"}, "needs the drive's vel_ramp_rate"),
        ({"vel_ramp_rate": 5.0}, "only with input_mode: vel_ramp"),
        ({"input_mode": "vel_ramp", "vel_ramp_rate": -1.0}, "must be"),
        ({"heartbeat_ms": 0}, "must be"),
        ({"heartbeat_ms": 1.5}, "whole"),
    ):
        with pytest.raises(InputError, match=words):
            OdriveConfig(**kw)
    # the streamer tells two drives on one node by the heartbeat period: it must come
    # within the heartbeat timeout
    with pytest.raises(InputError, match="heartbeat every 400 ms must come within"):
        BusConfig(protocol="odrive", odrive=OdriveConfig(heartbeat_ms=400))
    assert BusConfig(
        protocol="odrive", heartbeat_timeout=0.5, odrive=OdriveConfig(heartbeat_ms=400)
    )


def test_preflight_refuses_a_vel_ramp_slower_than_the_table(short_build):
    from dataclasses import replace

    from hopper_fw.canbus import preflight
    from hopper_fw.canbus.links import OdriveLink
    from hopper_fw.errors import VerifyError

    cfg = BusConfig(protocol="odrive")
    link = OdriveLink(cfg, short_build)
    need = max(
        float(np.abs(np.diff(short_build.axes[a].table)).max())
        * abs(link.rev_per_s(a, 1))
        * short_build.rate_hz
        for a in ("psi", "l")
    )
    fast = replace(cfg, odrive=OdriveConfig("vel_ramp", need * 1.01))
    assert preflight(short_build, fast, StreamOptions()) > 0
    slow = replace(cfg, odrive=OdriveConfig("vel_ramp", need * 0.99))
    with pytest.raises(VerifyError, match="faster than the drive's vel_ramp_rate"):
        preflight(short_build, slow, StreamOptions())


def test_a_vel_ramp_stream_ends_where_the_plan_goes(short_build):
    # vel_ramp with a rate the table never exceeds plays the table as passthrough does
    from dataclasses import replace

    rate = 1e6
    cfg = replace(BusConfig(protocol="odrive"), odrive=OdriveConfig("vel_ramp", rate))
    rig = Rig(short_build, "odrive", driver={"vel_ramp_rate": rate})
    Streamer(rig.bus, short_build, cfg, StreamOptions(late_abort=5.0)).run()
    rig.close()
    for node, axis in ((1, "psi"), (2, "l")):
        ax = cfg.axis(axis)
        scale = p.motor_rev_per_s(axis, short_build.axes[axis].lsb, ax.gear_ratio, ax.lead)
        want = float(short_build.axes[axis].table.sum()) * scale / short_build.rate_hz
        assert rig.results[node]["position_rev"] == pytest.approx(want, rel=1e-6, abs=1e-9)


def test_the_host_commands_are_those_odrive_s_dbc_has_only_the_master_send(odrive_db):
    """Another master's command to a drive: every message of ODrive's DBC whose only
    sender is Master (Address, sent by both, is left out)."""
    master = {
        m.frame_id & 0x1F: m.name.split("_", 1)[1]
        for m in odrive_db.messages
        if m.name.startswith("Axis0_") and m.senders == ["Master"]
    }
    assert master == p.ODRIVE_HOST_COMMANDS
