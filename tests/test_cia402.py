"""CiA 402 drives through canopen: the streamer's link against the simulated drive on
canopen's LocalNode, on python-can's virtual bus (the production path)."""

import struct
import sys
from dataclasses import replace

import can
import canopen
import cantools
import numpy as np
import pytest

from hopper_fw.canbus import BusConfig, Streamer, StreamOptions, preflight
from hopper_fw.canbus import cia402 as c
from hopper_fw.canbus import cia402_link as link
from hopper_fw.canbus.cia402_drive import Cia402Driver
from hopper_fw.canbus.config import AxisBus, Cia402Config
from hopper_fw.canbus.dbc import generate_dbc
from hopper_fw.compiler.manifest import read_manifest
from hopper_fw.errors import InputError, StreamError, StreamInterruptedError

from .conftest import cia301_kind
from .test_canbus import Rig

CFG = BusConfig(protocol="cia402")
HOST_SERVICES = {"NMT", "SYNC", "RPDO1", "SDO_RX"}
"""What the streamer sends (the drives send the rest)."""


def test_the_shipped_eds_has_every_object_the_protocol_uses():
    od = canopen.import_od(c.eds_path(), 1)
    for index in (0x1000, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x6040, 0x6041, 0x6060):
        assert index in od, hex(index)
    for index in (0x6061, 0x60FF, 0x606C, 0x6064):
        assert index in od, hex(index)
    assert od[0x1000].default == 0x00020192  # CiA 402 drive
    assert od[0x60FF].data_type == canopen.objectdictionary.INTEGER32
    assert od[0x1400][1].default == 0x201  # $NODEID+0x200


def test_a_stream_configures_the_drives_and_ends_where_the_plan_goes(short_build):
    rig = Rig(short_build, "cia402")
    stats = Streamer(rig.bus, short_build, CFG, StreamOptions(late_abort=5.0)).run()
    rig.close()
    n = short_build.ticks
    assert stats.ticks == n + 1
    for node, axis in ((1, "psi"), (2, "l")):
        res = rig.results[node]
        assert res["accepted"] == n + 1 and res["rejected"] == 0, res
        assert res["mode"] == 9 and res["state"] == "switched on"  # disabled at the end
        assert res["cycle_s"] == pytest.approx(1.0 / short_build.rate_hz)  # 0x60C2
        m = short_build.axes[axis]
        factor = c.units_per_si(axis, CFG.axis(axis))
        sent = c.drive_velocities(m.table, m.lsb, factor)
        assert res["position_units"] == int(sent.sum())  # every setpoint applied once
        # the drive ends where the plan goes, to one increment
        planned = short_build.manifest.document["axes"][axis]["displacement_planned"]
        want = planned * factor / short_build.rate_hz * short_build.rate_hz
        assert abs(res["position"] - want) <= 1.0, (res["position"], want)


def test_every_frame_has_its_cia301_cob_id_and_each_rpdo_precedes_its_sync(short_build):
    rig = Rig(short_build, "cia402")
    Streamer(rig.bus, short_build, CFG, StreamOptions(late_abort=5.0)).run()
    rig.close()
    kinds = [cia301_kind(m.arbitration_id) for m in rig.frames]
    assert {"NMT", "SYNC", "RPDO1", "TPDO1", "TPDO2", "SDO_RX", "SDO_TX", "HEARTBEAT"} <= set(kinds)
    # between consecutive SYNCs: exactly one RPDO1 per drive, sent before the SYNC
    rpdos_since = []
    syncs = 0
    for m, kind in zip(rig.frames, kinds, strict=True):
        if kind == "RPDO1":
            rpdos_since.append(m.arbitration_id)
        elif kind == "SYNC":
            assert sorted(rpdos_since) == [0x201, 0x202], (syncs, rpdos_since)
            rpdos_since, syncs = [], syncs + 1
    assert syncs == short_build.ticks + 1 + 1  # every tick, and the disable at the end
    # NMT: pre-operational, then operational, for each node
    nmt = [bytes(m.data) for m in rig.frames if m.arbitration_id == 0]
    assert nmt == [b"\x80\x01", b"\x01\x01", b"\x80\x02", b"\x01\x02"]


def test_rpdos_decode_by_the_dbc_to_the_table(short_build):
    rig = Rig(short_build, "cia402")
    Streamer(rig.bus, short_build, CFG, StreamOptions(late_abort=5.0)).run()
    rig.close()
    db = cantools.database.load_string(generate_dbc(CFG, {"psi": 1, "l": 1}, 1))
    for node, axis in ((1, "psi"), (2, "l")):
        rpdos = [m for m in rig.frames if m.arbitration_id == 0x200 + node]
        decoded = [db.decode_message(m.arbitration_id, bytes(m.data)) for m in rpdos]
        stream = decoded[: short_build.ticks + 1]
        assert all(d["Controlword"] == c.ENABLE_OPERATION for d in stream)
        m = short_build.axes[axis]
        unit = 1.0 / c.units_per_si(axis, CFG.axis(axis))  # joint velocity of one unit
        got = np.array([d["Target_velocity"] for d in stream])
        assert np.all(np.abs(got - m.table * m.lsb) <= unit * (1 + 1e-9))  # within one unit
        assert got[0] == 0 and got[-1] == 0
        assert decoded[-1] == {"Controlword": c.DISABLE_OPERATION, "Target_velocity": 0}


def test_drive_velocities_carry_the_rounding_and_keep_the_ends_zero():
    table = np.array([0, 3, 7, 7, -2, 5, 0])
    v = c.drive_velocities(table, 1.0, 0.4)
    assert v[0] == 0 and v[-1] == 0
    exact = np.cumsum(table[:-1] * 0.4)
    assert np.all(np.abs(np.cumsum(v[:-1]) - exact) <= 0.5 + 1e-12)  # carried, not lost
    with pytest.raises(OverflowError, match=r"tick 1: target velocity 3e\+09 rpm does not fit"):
        c.drive_velocities(np.array([0, 1, 0]), 1.0, 3e9, "rpm")
    with pytest.raises(OverflowError, match="every target velocity rounds to 0"):
        c.drive_velocities(np.array([0, 1, -1, 0]), 1.0, 0.4)  # a move rounded away
    assert not c.drive_velocities(np.zeros(4, dtype=np.int64), 1.0, 0.4).any()  # no move


def _rpdo1(m):
    """(COB-ID, controlword, target velocity) of an RPDO1 as the streamer maps it."""
    data = bytes(m.data)
    return m.arbitration_id, struct.unpack_from("<H", data)[0], struct.unpack_from("<i", data, 2)[0]


@pytest.mark.parametrize("how", ["emcy", "lost heartbeat", "interrupt"])
def test_faults_end_with_zero_then_quick_stop(short_build, how):
    # the drives' watchdog off: a host stall of 0.2 s would be a fault the test did not inject
    rig = Rig(short_build, "cia402", fault_after=200 if how == "emcy" else None, watchdog=None)
    streamer = Streamer(rig.bus, short_build, CFG, StreamOptions(late_abort=5.0))
    # each injected in the streamer's thread, between two ticks (progress, not time)
    if how == "emcy":  # at its 200th SYNC, tick 199's: the stream waits for the EMCY
        emcy = "an EMCY"
        rig.at_tick(200, lambda: rig.wait_sent(1, lambda m: m.arbitration_id == 0x081, emcy))
    elif how == "lost heartbeat":  # the stream waits for the heartbeat timeout
        rig.lose_heartbeat(2, 150, CFG.heartbeat_timeout)
    elif how == "interrupt":
        rig.at_tick(150, lambda: streamer.request_stop("SIGINT", interrupted=True))
    expected, words = {
        "emcy": (StreamError, r"driver fault on psi \(node 1\): EMCY 0x5000"),
        "lost heartbeat": (StreamError, "lost heartbeat of l"),
        "interrupt": (StreamInterruptedError, "aborted at tick 151: SIGINT"),
    }[how]
    with pytest.raises(expected, match=words):
        streamer.run()
    rig.close()
    # the host's last frames: zero to both at a SYNC, then Quick stop to both at another.
    # Only the host's: the drives' own frames (TPDOs, heartbeats, from their threads and
    # canopen's) interleave with them on the virtual bus in any order
    host = [m for m in rig.frames if cia301_kind(m.arbitration_id) in HOST_SERVICES]
    tail = ["SYNC" if m.arbitration_id == c.SYNC else _rpdo1(m) for m in host[-6:]]
    zero = [(0x201, c.ENABLE_OPERATION, 0), (0x202, c.ENABLE_OPERATION, 0), "SYNC"]
    stop = [(0x201, c.QUICK_STOP, 0), (0x202, c.QUICK_STOP, 0), "SYNC"]
    assert tail == zero + stop, tail
    # each drive still serving the bus applied the quick stop at that SYNC
    alive = {"emcy": (2,), "lost heartbeat": (1,), "interrupt": (1, 2)}[how]
    assert {rig.results[n]["state"] for n in alive} == {"switch on disabled"}
    if how == "emcy":
        assert rig.results[1]["state"] == "fault" and rig.results[1]["fault"] == "0x5000"
        emcy = [m for m in rig.frames if m.arbitration_id == 0x081]
        assert emcy and bytes(emcy[0].data[:3]) == b"\x00\x50\x01"


def test_the_drive_refuses_a_setpoint_outside_operation_enabled():
    import threading

    ch = "cia-refuse"
    host = can.Bus(interface="virtual", channel=ch)
    drv_bus = can.Bus(interface="virtual", channel=ch)
    drv = Cia402Driver(drv_bus, 5, rate_hz=1000)
    stop = threading.Event()
    out = {}
    t = threading.Thread(target=lambda: out.update(drv.run(stop=stop, timeout=10)))
    t.start()
    net = canopen.Network(host)
    net.connect()
    node = net.add_node(canopen.RemoteNode(5, c.eds_path()))
    node.nmt.state = "OPERATIONAL"
    node.sdo[0x6060].raw = 9
    assert node.sdo[0x6061].raw == 9 and c.state_of(node.sdo[0x6041].raw) == "switch on disabled"
    # the factory mapping: RPDO1 carries only the controlword; map target velocity too
    node.rpdo.read()
    node.rpdo[1].clear()
    node.rpdo[1].add_variable(0x6040)
    node.rpdo[1].add_variable(0x60FF)
    node.rpdo[1].enabled = True
    node.rpdo.save()
    node.rpdo[1]["Controlword"].raw = c.SHUTDOWN
    node.rpdo[1]["Target velocity"].raw = 500
    node.rpdo[1].transmit()
    net.sync.transmit()
    assert node.sdo[0x6041].raw is not None  # a round trip: the SYNC was handled
    assert drv.rejections and "target velocity 500 while ready to switch on" in drv.rejections[0]
    assert drv.position_units == 0
    net.disconnect()
    stop.set()
    t.join(timeout=10)
    drv_bus.shutdown()


def test_without_canopen_the_protocol_names_the_extra(short_build, monkeypatch):
    monkeypatch.setitem(sys.modules, "canopen", None)
    with pytest.raises(InputError, match=r"pip install 'hopper-fw\[cia402\]'"):
        Streamer(None, short_build, CFG, StreamOptions())


def test_preflight_counts_sync_rpdos_and_tpdos(golden_build, short_build):
    paper = read_manifest(golden_build)  # 1 kHz
    fps = (2 + 1) * 1000 + 2 * 2 * 1000 / 10 + 2 * 1000 / 100
    assert preflight(paper, CFG, StreamOptions()) == pytest.approx(fps * 135 / 1e6)  # 46 %
    with pytest.raises(Exception, match="bus load 92%"):  # 2 kHz: SYNC and PDOs add up
        preflight(short_build, CFG, StreamOptions())


def test_cia402_options_are_checked():
    with pytest.raises(InputError, match="csv or pv"):
        Cia402Config(mode="cst")
    with pytest.raises(InputError, match="tpdo_every"):
        Cia402Config(tpdo_every=0)
    with pytest.raises(InputError, match="within heartbeat_timeout"):
        BusConfig(protocol="cia402", heartbeat_timeout=0.05)
    with pytest.raises(InputError, match="inc/s, rpm"):
        AxisBus(1, velocity_unit="deg/s")
    rpm = replace(CFG, psi=AxisBus(1, gear_ratio=10.0, velocity_unit="rpm"))
    assert c.units_per_si("psi", rpm.psi) == pytest.approx(60 * 10 / (2 * np.pi))


def test_profile_velocity_mode_and_rpm_units(short_build):
    # pv instead of csv, and a drive whose target velocity is in rpm (e.g. EPOS4)
    axes = {
        "psi": AxisBus(1, gear_ratio=10.0, velocity_unit="rpm"),
        "l": AxisBus(2, lead=0.01, velocity_unit="rpm"),
    }
    cfg = replace(CFG, cia402=Cia402Config(mode="pv"), **axes)
    driver = {"velocity_unit": "rpm"}
    rig = Rig(short_build, "cia402", driver=driver)
    rig.results.clear()
    Streamer(rig.bus, short_build, cfg, StreamOptions(late_abort=5.0)).run()
    rig.close()
    for node, axis in ((1, "psi"), (2, "l")):
        res = rig.results[node]
        assert res["mode"] == 3 and res["accepted"] == short_build.ticks + 1, res
        m = short_build.axes[axis]
        factor = c.units_per_si(axis, cfg.axis(axis))  # rpm per rad/s or per m/s
        sent = c.drive_velocities(m.table, m.lsb, factor)
        assert res["position_units"] == int(sent.sum())
        planned = short_build.manifest.document["axes"][axis]["displacement_planned"]
        motor_rev = planned * factor / 60.0  # rpm * s / 60 = turns
        # the simulated drives count 4096 increments per turn (its default)
        assert abs(res["position"] - motor_rev * 4096) <= 1.0 + 4096 / 60 / short_build.rate_hz


def test_a_drive_that_does_not_answer_sdo_aborts_the_setup_safely(short_build):
    # only node 1 is on the bus: node 2's SDO times out before anything moves
    import threading

    ch = "cia-one"
    bus = can.Bus(interface="virtual", channel=ch)
    rec = can.Bus(interface="virtual", channel=ch)
    drv_bus = can.Bus(interface="virtual", channel=ch)
    drv = Cia402Driver(drv_bus, 1, rate_hz=short_build.rate_hz)
    stop = threading.Event()
    t = threading.Thread(target=lambda: drv.run(stop=stop, timeout=20))
    t.start()
    # node 2 does not answer the probe (an SDO read of 0x1000) the streamer sends before
    # it changes anything: it stops there, and nothing was armed, so nothing more is sent
    with pytest.raises(
        StreamError,
        match=r"stopped before arming: no answer from l \(node 2\) to an SDO read within"
        r" 2.0 s; nothing was armed; no setpoint was sent",
    ):
        Streamer(bus, short_build, CFG, StreamOptions()).run()
    stop.set()
    t.join(timeout=10)
    frames = []
    while (m := rec.recv(0)) is not None:
        frames.append(m)
    for b in (bus, rec, drv_bus):
        b.shutdown()
    assert drv.position_units == 0 and drv.accepted == 0
    assert drv.state == "switch on disabled"
    # no RPDO, no SYNC, no NMT: only the probe's SDO reads
    sent = {m.arbitration_id for m in frames} - {0x701, 0x581}
    assert sent <= {0x601, 0x602}, sorted(map(hex, sent))


def test_the_interpolation_period_is_written_exactly_or_refused():
    assert link.interpolation_period(1000) == (1, -3)
    assert link.interpolation_period(2000) == (5, -4)
    assert link.interpolation_period(4000) == (25, -5)
    assert link.interpolation_period(250) == (4, -3)
    with pytest.raises(link.LinkError, match="cannot be written exactly"):
        link.interpolation_period(3000)


def test_the_402_tables_are_consistent():
    for cw in range(0x10000):  # no controlword is two commands
        assert sum(cw & mask == bits for mask, bits in c.CW_MASK.values()) <= 1, hex(cw)
    for state, (_mask, bits) in c.SW_MASK.items():
        assert c.state_of(bits) == state
    commands = set(c.CW_MASK) | {"fault reset", c.STOPPED}
    for (state, command), target in c.TRANSITIONS.items():
        assert state in c.SW_MASK and target in c.SW_MASK and command in commands
    assert c.command_of(c.FAULT_RESET, 0) == "fault reset"
    assert c.command_of(c.FAULT_RESET, c.FAULT_RESET) is None  # a level is not an edge
    assert c.command_of(c.SHUTDOWN | 0x100, 0) == "shutdown"  # bit 8 (halt) is not decoded


def test_the_simulated_drive_follows_the_transition_table():
    bus = can.Bus(interface="virtual", channel="cia-table")
    drv = Cia402Driver(bus, 7, rate_hz=1000)
    words = {"disable voltage": 0x00, "quick stop": c.QUICK_STOP, "shutdown": c.SHUTDOWN}
    words |= {"switch on": c.SWITCH_ON, "enable operation": c.ENABLE_OPERATION}
    words |= {"fault reset": c.FAULT_RESET}
    unreachable = ("not ready to switch on", "fault reaction active")  # never entered
    try:
        for state in (s for s in c.SW_MASK if s not in unreachable):
            for command, cw in words.items():
                drv.state, drv.controlword, drv.velocity = state, 0, 0 if state == "fault" else 9
                drv._on_write(0x6040, 0, None, struct.pack("<H", cw))
                want = c.TRANSITIONS.get((state, command), state)
                assert drv.state == want, (state, command, drv.state)
                assert drv.velocity == (9 if want == "operation enabled" else 0)
        drv.state, drv.controlword = "fault", c.FAULT_RESET
        drv._on_write(0x6040, 0, None, struct.pack("<H", c.FAULT_RESET))
        assert drv.state == "fault"  # bit 7 held: no edge, no reset
    finally:
        drv.local.nmt.stop_heartbeat()
        bus.shutdown()
