"""End to end on real Linux SocketCAN (vcan0): run under tools/vcan-run (tools/test does).

The streamer, two simulated drivers and can-utils' candump are separate
processes on the bus, as they would be on a bench.
"""

import json
import os
import signal
import struct
import subprocess
import sys
import time

import cantools
import numpy as np
import pytest

from hopper_fw.canbus import protocol as p
from hopper_fw.cli import main
from hopper_fw.compiler.manifest import read_manifest

from .conftest import PAPER_PROFILE, PROFILES, ROOT, cia301_kind, odrive_dbc_path

pytestmark = pytest.mark.vcan
CLI = [sys.executable, "-m", "hopper_fw.cli"]
BUS = ["-i", "socketcan", "-c", "vcan0"]
# the recorder must not drop frames, nor stop when the interface goes down (-D)
CANDUMP = ["candump", "-L", "-D", "-r", str(4 << 20)]


def _spawn(args, **kw):
    return subprocess.Popen(
        args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw
    )


class Bench:
    """candump -L and two sim-drivers on vcan0, started before the streamer."""

    def __init__(
        self, tmp_path, protocol="hopper", rate=1000, sim_args=None, nodes=(1, 2), duplicates=()
    ):
        """``nodes``: the drivers started; ``duplicates``: nodes that get a second driver
        (its key in ``sims``: 100 + node)."""
        self.log = tmp_path / "candump.log"
        self.dump = subprocess.Popen(
            CANDUMP + ["vcan0"], stdout=open(self.log, "w"), stderr=subprocess.PIPE
        )
        self.sims = {}
        for key in (*nodes, *(100 + n for n in duplicates)):
            node = key % 100
            extra = (sim_args or {}).get(key, [])
            self.sims[key] = _spawn(
                CLI
                + [
                    "sim-driver",
                    "--protocol",
                    protocol,
                    "--node",
                    str(node),
                    *BUS,
                    "--rate",
                    str(rate),
                    "--once",
                    # 0.5 s: the rig's host stalls (2-5 ms, once > 50 ms)
                    # must not trip it in CI (the hopper default is 0.1 s)
                    "--timeout",
                    "60",
                    "--watchdog-timeout",
                    "0.5",
                    *extra,
                ]
            )
        time.sleep(1.0)  # imports and first heartbeats

    def stop_drivers(self):
        """Ends the drivers of a run that never streamed (``--once`` drivers wait for one)."""
        for sim in self.sims.values():
            if sim.poll() is None:
                sim.send_signal(signal.SIGINT)

    def finish(self):
        results = {}
        for node, proc in self.sims.items():
            try:
                out, err = proc.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, err = proc.communicate()
            lines = [ln for ln in out.splitlines() if ln.startswith("{")]
            results[node] = json.loads(lines[-1]) if lines else {"stderr": err}
        time.sleep(0.2)
        self.dump.send_signal(signal.SIGINT)
        self.dump.wait(timeout=5)
        return results

    def wait_streaming(self, timeout=30.0, setpoint=" 101#"):
        """Until the first setpoint is on the bus (process start-up is slow in the rig)."""
        self.wait_for(setpoint, timeout=timeout, why="the stream did not start")

    def wait_for(self, *texts, timeout=30.0, why="candump did not record it"):
        """Until candump has recorded each of ``texts`` (e.g. ' 701#')."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            log = self.log.read_text()
            if all(t in log for t in texts):
                return
            time.sleep(0.05)
        raise AssertionError(f"{why}: {texts}")

    def frames(self):
        out = []
        for line in self.log.read_text().splitlines():
            parts = line.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            cid, data = parts[2].split("#")
            out.append((float(parts[0].strip("()")), int(cid, 16), bytes.fromhex(data)))
        return out


@pytest.fixture(scope="module")
def build(golden_build):
    return golden_build


def _stream(build, *extra, profile=PAPER_PROFILE):
    # The rig shares one virtual CPU with candump, two drivers and the test: a tick can be
    # tens of ms late when a process starts (ip, cansend), so the late-tick bound is relaxed
    # here; tests/test_canbus.py checks the bound itself.
    return _spawn(
        CLI + ["stream", str(build), "--profile", profile, *BUS, "--late-abort", "5000", *extra]
    )


def _last_setpoints(frames):
    last = {}
    for _t, cid, data in frames:
        if cid in (0x101, 0x102):
            last[cid] = data
    return last


def test_paper_profile_end_to_end_decoded_with_cantools(build, tmp_path):
    dbc = tmp_path / "hopper.dbc"
    assert main(["dbc", "--profile", PAPER_PROFILE, "--build", str(build), "-o", str(dbc)]) == 0
    db = cantools.database.load_file(str(dbc))
    bench = Bench(tmp_path)
    s = _stream(build)
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    results = bench.finish()
    man = read_manifest(build)
    frames = bench.frames()
    for node, axis in ((1, "psi"), (2, "l")):
        msg = db.get_message_by_name(f"setpoint_{axis}")
        table = man.axes[axis].table
        decoded = [db.decode_message(cid, data) for _t, cid, data in frames if cid == msg.frame_id]
        assert len(decoded) == man.ticks + 1
        values = [round(d["velocity"] / man.axes[axis].lsb) for d in decoded]
        assert values == table.tolist()  # every setpoint is the compiled entry
        assert values[0] == 0 and values[-1] == 0
        assert [d["tick"] for d in decoded] == list(range(man.ticks + 1))
        assert results[node]["state"] == "done", results[node]
        assert results[node]["position"] == int(table.sum())  # exact
        assert results[node]["rejected"] == 0
    assert "period error" in out and "late ticks" in out


@pytest.mark.parametrize("how", ["fault", "killed"])
def test_driver_fault_or_death_ends_with_zero_setpoints(build, tmp_path, how):
    sim_args = {1: ["--fault-after-ticks", "800"]} if how == "fault" else None
    bench = Bench(tmp_path, sim_args=sim_args)
    s = _stream(build)
    if how == "killed":
        bench.wait_streaming()
        time.sleep(0.5)
        bench.sims[2].kill()
    _, err = s.communicate(timeout=30)
    results = bench.finish()
    assert s.returncode == 5, err
    assert ("driver fault on psi" if how == "fault" else "lost heartbeat of l") in err
    last = _last_setpoints(bench.frames())
    for data in last.values():
        sp = p.decode_setpoint(type("M", (), {"data": data})())
        assert sp.value == 0 and sp.flags & p.FLAG_ABORT
    if how == "fault":
        assert results[1]["fault"] == "injected"


@pytest.mark.parametrize("protocol", ["hopper", "odrive"])
def test_a_streamer_killed_outright_trips_the_drivers_watchdogs(build, tmp_path, protocol):
    # SIGKILL: no safe stop is possible, so the drives' own watchdogs must act.  The
    # hopper drivers' default (0.1 s) fires; an ODrive's fires where it was configured,
    # and one left at ODrive's default (off) stays in closed loop, as a real one would
    if protocol == "hopper":
        sim_args = {n: ["--watchdog-timeout", "default"] for n in (1, 2)}
        profile, setpoint = PAPER_PROFILE, " 101#"
    else:
        sim_args = {1: ["--watchdog-timeout", "0.5"], 2: ["--watchdog-timeout", "off"]}
        sim_args[2] += ["--timeout", "4"]  # it never ends on its own: it would stay moving
        profile, setpoint = _odrive_profile(tmp_path), " 02D#"
    bench = Bench(tmp_path, protocol=protocol, sim_args=sim_args)
    s = _stream(build, profile=profile)
    bench.wait_streaming(setpoint=setpoint)
    time.sleep(0.5)
    s.kill()
    s.wait(timeout=10)
    results = bench.finish()
    if protocol == "hopper":
        for node in (1, 2):
            assert results[node]["state"] == "fault", results[node]
            assert results[node]["fault"] == "watchdog", results[node]
    else:
        assert results[1]["axis_error"] == p.ODRIVE_ERROR["WATCHDOG_TIMER_EXPIRED"], results[1]
        assert results[1]["state"] == "idle"
        assert results[2]["state"] == "closed_loop" and results[2]["axis_error"] == 0


def test_sigint_sends_zero_setpoints_and_exits_130(build, tmp_path):
    bench = Bench(tmp_path)
    s = _stream(build)
    bench.wait_streaming()
    time.sleep(0.5)
    s.send_signal(signal.SIGINT)
    _, err = s.communicate(timeout=10)
    results = bench.finish()
    assert s.returncode == 130, err
    assert "SIGINT" in err and err.count("\n") == 1
    last = _last_setpoints(bench.frames())
    assert len(last) == 2
    for data in last.values():
        sp = p.decode_setpoint(type("M", (), {"data": data})())
        assert sp.value == 0 and sp.flags & p.FLAG_ABORT
    assert all(r["state"] == "aborted" for r in results.values()), results
    assert all(r["rejected"] == 0 for r in results.values()), results


def _assert_safe_stop_recorded(bench, results, build, stopped_after: int):
    """candump's record: every setpoint up to the failure is the compiled entry, and the
    last setpoint of each axis is a zero with the abort flag."""
    man = read_manifest(build)
    frames = bench.frames()
    for cid, axis in ((0x101, "psi"), (0x102, "l")):
        sps = [p.decode_setpoint(type("M", (), {"data": d})()) for _t, c, d in frames if c == cid]
        assert sps[-1].value == 0 and sps[-1].flags & p.FLAG_ABORT, sps[-1]
        played = sps[:-1]
        assert len(played) >= stopped_after  # it was streaming, not refused before arming
        table = man.axes[axis].table
        assert [sp.value for sp in played] == table[: len(played)].tolist()
    assert all(r["state"] == "aborted" for r in results.values()), results
    assert all(r["rejected"] == 0 for r in results.values()), results


def test_a_frame_that_cannot_be_built_stops_before_anything_moves(
    build, tmp_path, monkeypatch, capsys
):
    # every frame is built before arming: a conversion error puts nothing on the bus
    from hopper_fw.canbus.links import HopperLink

    real = HopperLink.setpoint

    def failing(self, axis, tick, value, last):
        if tick == 3000:
            raise OverflowError("float too large to pack with f format")
        return real(self, axis, tick, value, last)

    monkeypatch.setattr(HopperLink, "setpoint", failing)
    bench = Bench(tmp_path)
    bench.wait_for(" 701#", " 702#")  # the drivers are up and candump records them
    argv = ["stream", str(build), "--profile", PAPER_PROFILE, *BUS, "--late-abort", "5000"]
    status = main(argv)
    err = capsys.readouterr().err
    for sim in bench.sims.values():
        sim.terminate()  # --once drivers wait for a stream that never comes
    bench.finish()
    assert status == 5 and err.count("\n") == 1 and "nothing was sent" in err, err
    frames = bench.frames()
    assert {p.HEARTBEAT_BASE + 1, p.HEARTBEAT_BASE + 2} <= {f[1] for f in frames}  # recorded
    assert not [f for f in frames if f[1] in (0x101, 0x102)]  # no setpoint, no arming
    commands = {f[1] for f in frames} & {p.COMMAND_BASE + 1, p.COMMAND_BASE + 2}
    assert not commands, commands


@pytest.mark.parametrize("where", ["send", "log write", "SIGTERM"])
def test_any_failure_after_arming_ends_with_zero_setpoints_on_the_bus(
    build, tmp_path, monkeypatch, capsys, where
):
    # issue 10: a send that raises, a log on a full disk, a signal: the streamer runs on
    # real SocketCAN (in this process, with the failure injected, or as a process that
    # gets SIGTERM) and candump, another process, records what reached the bus
    import can

    from hopper_fw.canbus.port import SocketcanPort

    bench = Bench(tmp_path)
    if where == "SIGTERM":
        s = _stream(build)
        bench.wait_streaming()
        time.sleep(0.5)
        s.send_signal(signal.SIGTERM)
        _, err = s.communicate(timeout=10)
        status = s.returncode
    else:
        calls = {"n": 0}
        if where == "send":
            real_send = SocketcanPort.send

            def send(self, prepared, timeout=None):
                calls["n"] += 1
                if calls["n"] == 1500:  # a setpoint some 700 ticks in
                    raise RuntimeError("injected: the driver library raised")
                real_send(self, prepared, timeout)

            monkeypatch.setattr(SocketcanPort, "send", send)
            extra = []
        else:

            class FullDisk(can.CanutilsLogWriter):
                def on_message_received(self, msg):
                    calls["n"] += 1
                    if calls["n"] > 1500:
                        raise OSError(28, "No space left on device")
                    super().on_message_received(msg)

            monkeypatch.setattr(can, "CanutilsLogWriter", FullDisk)
            extra = ["--log", str(tmp_path / "run.log")]
        argv = ["stream", str(build), "--profile", PAPER_PROFILE, *BUS, "--late-abort", "5000"]
        status = main(argv + extra)
        err = capsys.readouterr().err
    results = bench.finish()
    assert status == 5, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "zero setpoints delivered to every axis" in err
    words = {"send": "injected", "log write": "No space left", "SIGTERM": "SIGTERM"}[where]
    assert words in err, err
    _assert_safe_stop_recorded(bench, results, build, 1 if where == "SIGTERM" else 500)


def _cansend(msg):
    frame = f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"
    subprocess.run(["cansend", "vcan0", frame], check=True)


@pytest.mark.parametrize("bad", ["crc", "repeated_tick"])
def test_simulator_rejects_frames_sent_with_cansend(tmp_path, bad):
    log = tmp_path / "dump.log"
    dump = subprocess.Popen(CANDUMP + ["vcan0"], stdout=open(log, "w"))
    sim = _spawn(
        CLI
        + [
            "sim-driver",
            "--node",
            "9",
            *BUS,
            "--once",
            "--timeout",
            "30",
            "--watchdog-timeout",
            "off",
        ]
    )
    end = time.monotonic() + 20
    while " 709#" not in log.read_text() and time.monotonic() < end:
        time.sleep(0.05)  # until the driver is up (its first heartbeat)
    _cansend(p.encode_command(9, p.CMD_ARM))
    time.sleep(0.1)
    _cansend(p.encode_setpoint(9, 100, 0, 0, p.FLAG_FIRST))
    time.sleep(0.1)
    if bad == "crc":
        m = p.encode_setpoint(9, 100, 1, 1)
        data = bytearray(m.data)
        data[7] ^= 0x5A
        subprocess.run(["cansend", "vcan0", f"109#{bytes(data).hex().upper()}"], check=True)
    else:
        _cansend(p.encode_setpoint(9, 100, 0, 1))  # tick 0 again
    out, _ = sim.communicate(timeout=20)
    time.sleep(0.2)
    dump.send_signal(signal.SIGINT)
    dump.wait(timeout=5)
    state = json.loads(out.strip().splitlines()[-1])
    assert state["state"] == "fault" and state["rejected"] == 1 and state["accepted"] == 1
    assert state["fault"] == ("crc" if bad == "crc" else "sequence")
    # and the fault is on the bus, in the driver's heartbeat
    hb = [ln for ln in log.read_text().splitlines() if " 709#" in ln]
    assert any(bytes.fromhex(ln.split("#")[1])[0] == p.STATE["fault"] for ln in hb)


def _odrive_profile(tmp_path):
    prof = tmp_path / "odrive.yaml"
    prof.write_text(open(PAPER_PROFILE).read().replace("protocol: hopper", "protocol: odrive"))
    return str(prof)


def _by_odrive_dbc(db, frames):
    """(time, message name, signals) of every frame, decoded by ODrive's DBC with its exact
    lengths (a frame it does not know, or of another length, fails the test)."""
    out = []
    for t, cid, data in frames:
        spec = db.get_message_by_frame_id(cid)
        assert len(data) == spec.length, (spec.name, data.hex())
        out.append((t, spec.name, db.decode_message(cid, data, decode_choices=False)))
    return out


def test_odrive_end_to_end(build, tmp_path):
    # drives that start in position control, as real ones, and frames judged by
    # ODrive's own DBC as candump recorded them
    db = cantools.database.load_file(odrive_dbc_path())
    bench = Bench(tmp_path, protocol="odrive")
    s = _stream(build, profile=_odrive_profile(tmp_path))
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    results = bench.finish()
    man = read_manifest(build)
    decoded = _by_odrive_dbc(db, bench.frames())
    gear, lead = 10.0, 0.01
    for node, axis in ((1, "psi"), (2, "l")):
        mine = [(n.split("_", 1)[1], v) for _t, n, v in decoded if n.startswith(f"Axis{node}_")]
        host = [(n, v) for n, v in mine if n not in ("Heartbeat", "Get_Encoder_Estimates")]
        assert [n for n, _ in host[:3]] == ["Clear_Errors", "Set_Controller_Mode", "Set_Axis_State"]
        assert host[1][1] == {"Control_Mode": 2, "Input_Mode": 1}  # velocity, passthrough
        assert host[2][1] == {"Axis_Requested_State": 8}  # closed loop
        assert host[-1] == ("Set_Axis_State", {"Axis_Requested_State": 1})  # idle at the end
        vel = np.array([v["Input_Vel"] for n, v in host if n == "Set_Input_Vel"])
        table = man.axes[axis].table
        assert len(vel) == man.ticks + 1
        assert vel[0] == 0.0 and vel[-1] == 0.0  # exactly zero on the wire
        back = np.array([p.joint_from_motor(axis, v, gear, lead) for v in vel])
        # float32 keeps 24 bits: the conversion back agrees with the table to that precision
        lsb_values = back / man.axes[axis].lsb
        assert np.all(np.abs(lsb_values - table) <= np.abs(table) * 2**-23 + 1e-9)
        # the drive ends where the plan goes, in motor turns
        planned = man.manifest.document["axes"][axis]["displacement_planned"]
        want = p.motor_rev_per_s(axis, planned, gear, lead)
        assert results[node]["position_rev"] == pytest.approx(want, rel=1e-6)
        # and, judged without the simulator: the DBC-decoded velocities, held one tick each
        assert float(vel.sum()) / man.rate_hz == pytest.approx(want, rel=1e-6)
        assert results[node]["accepted"] == man.ticks + 1
        assert results[node]["ignored"] == 0 and results[node]["rejected"] == 0, results[node]
        beats = [v for n, v in mine if n == "Heartbeat"]
        assert beats and all(b["Axis_Error"] == 0 for b in beats)


FIRST_SETPOINT = {"hopper": " 101#", "odrive": " 02D#", "cia402": " 201#"}


def _fault_run(build, tmp_path, how, protocol, profile):
    """Streams to two simulated drives of ``protocol`` and makes it fail ``how``: node 1
    faults after 800 setpoints, node 2 is killed, or the streamer gets SIGINT, half a
    second into the stream.  Checks the exit status; returns (bench, stderr, results)."""
    sim_args = {1: ["--fault-after-ticks", "800"]} if how == "fault" else None
    bench = Bench(tmp_path, protocol=protocol, sim_args=sim_args)
    s = _stream(build, profile=profile)
    if how != "fault":
        bench.wait_streaming(setpoint=FIRST_SETPOINT[protocol])
        time.sleep(0.5)
        if how == "killed":
            bench.sims[2].kill()
        else:
            s.send_signal(signal.SIGINT)
    _, err = s.communicate(timeout=30)
    results = bench.finish()
    assert s.returncode == (130 if how == "SIGINT" else 5), err
    return bench, err, results


@pytest.mark.parametrize("how", ["fault", "killed", "SIGINT"])
def test_odrive_faults_end_with_zero_then_idle_on_the_bus(build, tmp_path, how):
    db = cantools.database.load_file(odrive_dbc_path())
    bench, err, results = _fault_run(build, tmp_path, how, "odrive", _odrive_profile(tmp_path))
    words = {
        "fault": "driver fault on psi (node 1): axis error 0x2000 (MOTOR_OVER_TEMP)",
        "killed": "lost heartbeat of l",
        "SIGINT": "SIGINT",
    }[how]
    assert words in err and err.count("\n") == 1, err
    decoded = _by_odrive_dbc(db, bench.frames())
    for node in (1, 2):  # the killed drive's too: the streamer cannot know it is gone
        host = [
            (n.split("_", 1)[1], v)
            for _t, n, v in decoded
            if n.startswith(f"Axis{node}_") and "Heartbeat" not in n and "Encoder" not in n
        ]
        assert host[-2] == ("Set_Input_Vel", {"Input_Vel": 0.0, "Input_Torque_FF": 0.0})
        assert host[-1] == ("Set_Axis_State", {"Axis_Requested_State": 1})
        if not (how == "killed" and node == 2):
            assert results[node]["state"] == "idle", results[node]
    if how == "fault":
        assert results[1]["axis_error"] == p.ODRIVE_ERROR["MOTOR_OVER_TEMP"]


def _cia402_profile(tmp_path):
    prof = tmp_path / "cia402.yaml"
    prof.write_text(open(PAPER_PROFILE).read().replace("protocol: hopper", "protocol: cia402"))
    return str(prof)


def _cia301_kinds(frames):
    """(CiA 301 service, COB-ID, data) of every recorded frame."""
    return [(cia301_kind(cid), cid, data) for _t, cid, data in frames]


def test_cia402_end_to_end(build, tmp_path):
    # two simulated CiA 402 drives (canopen LocalNode, the shipped EDS) in CSV mode with
    # SYNC, as separate processes, and candump as the recorder
    from hopper_fw.canbus import cia402 as c
    from hopper_fw.canbus.config import BusConfig

    bench = Bench(tmp_path, protocol="cia402")
    s = _stream(build, profile=_cia402_profile(tmp_path))
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    results = bench.finish()
    man = read_manifest(build)
    kinds = _cia301_kinds(bench.frames())
    assert {"NMT", "SYNC", "RPDO1", "TPDO1", "TPDO2", "SDO_RX", "SDO_TX", "HEARTBEAT"} <= {
        k for k, _c, _d in kinds
    }
    pending, syncs = [], 0
    for kind, cid, _d in kinds:  # each tick's RPDOs go out before its SYNC
        if kind == "RPDO1":
            pending.append(cid)
        elif kind == "SYNC":
            assert sorted(pending) == [0x201, 0x202], (syncs, pending)
            pending, syncs = [], syncs + 1
    assert syncs == man.ticks + 2  # every tick, and the disable at the end
    cfg = BusConfig(protocol="cia402")
    for node, axis in ((1, "psi"), (2, "l")):
        res = results[node]
        assert res["accepted"] == man.ticks + 1 and res["rejected"] == 0, res
        assert res["mode"] == 9 and res["state"] == "switched on"
        assert res["cycle_s"] == pytest.approx(1e-3)  # 0x60C2, written by the streamer
        rpdos = [d for k, cid, d in kinds if cid == 0x200 + node]
        velocity = [int.from_bytes(d[2:6], "little", signed=True) for d in rpdos]
        assert velocity[0] == 0 and velocity[man.ticks] == 0  # exactly zero on the wire
        factor = c.units_per_si(axis, cfg.axis(axis))
        m = man.axes[axis]
        assert velocity[: man.ticks + 1] == c.drive_velocities(m.table, m.lsb, factor).tolist()
        planned = man.manifest.document["axes"][axis]["displacement_planned"]
        assert abs(res["position"] - planned * factor) <= 1.0, (res["position"], planned * factor)


@pytest.mark.parametrize("how", ["fault", "killed", "SIGINT"])
def test_cia402_faults_end_with_zero_then_quick_stop_on_the_bus(build, tmp_path, how):
    from hopper_fw.canbus import cia402 as c

    bench, err, results = _fault_run(build, tmp_path, how, "cia402", _cia402_profile(tmp_path))
    words = {
        "fault": "driver fault on psi (node 1): EMCY 0x5000",
        "killed": "lost heartbeat of l",
        "SIGINT": "SIGINT",
    }[how]
    assert words in err and err.count("\n") == 1, err
    kinds = _cia301_kinds(bench.frames())
    for node in (1, 2):
        rpdos = [d for _k, cid, d in kinds if cid == 0x200 + node]
        last = [(d[0] | d[1] << 8, int.from_bytes(d[2:6], "little", signed=True)) for d in rpdos]
        assert last[-2:] == [(c.ENABLE_OPERATION, 0), (c.QUICK_STOP, 0)], last[-2:]
    last_stop = max(i for i, (_k, cid, d) in enumerate(kinds) if cid == 0x202 and d[0] == 0x02)
    assert "SYNC" in [k for k, _c, _d in kinds[last_stop:]]  # applied at a SYNC
    if how == "fault":
        assert results[1]["state"] == "fault" and results[1]["fault"] == "0x5000"
        assert any(k == "EMCY" and d[:3] == b"\x00\x50\x01" for k, _c, d in kinds)
    if how == "SIGINT":
        assert {results[n]["state"] for n in (1, 2)} == {"switch on disabled"}


def test_can_utils_are_real_peers(tmp_path):
    """A frame from the streamer's protocol sent with cansend is seen by candump."""
    log = tmp_path / "d.log"
    dump = subprocess.Popen(["candump", "-L", "-n", "1", "vcan0"], stdout=open(log, "w"))
    time.sleep(0.3)
    _cansend(p.encode_setpoint(1, -5, 3, 2))
    dump.wait(timeout=5)
    line = log.read_text().split()
    assert line[1] == "vcan0" and line[2].startswith("101#")
    assert os.path.exists(os.path.join(PROFILES, "paper_example.yaml"))


def test_socketcan_port_reads_one_frame_per_call_and_gives_the_socket_back():
    import socket

    import can

    from hopper_fw.canbus.port import SocketcanPort, open_port

    rx = can.Bus(interface="socketcan", channel="vcan0")
    tx = can.Bus(interface="socketcan", channel="vcan0")
    rx.set_filters([{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}])
    rcvtimeo = rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, 16)
    rcvbuf = rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    try:
        port = open_port(rx)  # wait=None: never blocks
        assert isinstance(port, SocketcanPort)
        assert port.recv(0) is None
        tx.send(can.Message(arbitration_id=0x124, data=b"\x01", is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x123, data=bytes(range(8)), is_extended_id=False))
        time.sleep(0.05)
        got = port.recv(0)  # the kernel filter dropped 0x124
        assert got.arbitration_id == 0x123 and bytes(got.data) == bytes(range(8))
        assert got.channel == "vcan0" and got.timestamp > 1e9  # the kernel's receive stamp
        assert port.recv(0) is None
        port.close()
        assert rx.socket.gettimeout() is None  # blocking again, as python-can left it

        port = SocketcanPort(rx, wait=0.02)  # blocks up to 20 ms, whatever the timeout
        assert rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) > rcvbuf  # backlog room
        start = time.monotonic()
        assert port.recv(0) is None
        assert time.monotonic() - start >= 0.015  # the kernel's timeout never returns early
        assert rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, 16) == struct.pack(
            "ll", 0, 20000
        )  # what the port asked for: 20 ms
        frame = port.prepare(can.Message(arbitration_id=0x123, data=b"\x07", is_extended_id=False))
        open_port(tx).send(frame)
        assert bytes(port.recv(0).data) == b"\x07"
        port.close()
        assert rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, 16) == rcvtimeo
        assert rx.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) == rcvbuf
    finally:
        rx.shutdown()
        tx.shutdown()


SMALL_LIBRARY = os.path.join(ROOT, "tests", "data", "small_library.yaml")


def _played_as_expected(bench, db, man, expected) -> None:
    """Every setpoint candump recorded, decoded through the DBC, is ``expected`` (LSB per
    axis) tick for tick, zero at both ends and moving between; both drivers done, at the
    expected position."""
    results = bench.finish()
    frames = bench.frames()
    for node, axis in ((1, "psi"), (2, "l")):
        msg = db.get_message_by_name(f"setpoint_{axis}")
        decoded = [db.decode_message(cid, data) for _t, cid, data in frames if cid == msg.frame_id]
        values = [round(d["velocity"] / man.axes[axis].lsb) for d in decoded]
        assert values == expected[axis].tolist()
        assert values[0] == 0 and values[-1] == 0 and max(map(abs, values)) > 0
        assert results[node]["state"] == "done", results[node]
        assert results[node]["position"] == int(expected[axis].sum())


def test_stream_plays_one_library_maneuver(tmp_path):
    """stream --maneuver on real SocketCAN: every setpoint candump recorded, decoded by
    cantools through the DBC, is the library entry's, tick for tick, zero at both ends."""
    from hopper_fw.compiler.manifest import read_build

    lib = tmp_path / "lib"
    assert main(["library", SMALL_LIBRARY, "-o", str(lib)]) == 0
    dbc = tmp_path / "hopper.dbc"
    assert main(["dbc", "--profile", SMALL_LIBRARY, "--build", str(lib), "-o", str(dbc)]) == 0
    db = cantools.database.load_file(str(dbc))
    man = read_build(lib)
    index = 4
    expected = man.setpoints(index)
    bench = Bench(tmp_path, rate=man.rate_hz)
    s = _stream(lib, "--maneuver", str(index), profile=SMALL_LIBRARY)
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    assert f"small_lib[{index}]: streamed {man.ticks[0] + 1} ticks" in out
    _played_as_expected(bench, db, man, expected)


HOP_GAIT = os.path.join(ROOT, "profiles", "hop_gait.yaml")


def test_the_gait_library_builds_verifies_and_streams_a_short_flight(tmp_path):
    """profiles/hop_gait.yaml end to end in the rig: the library builds and verifies (the
    Cortex-M4 and QEMU checks included where installed), and its shortest flight with the
    largest swing that was planned (0.3 s, 601 ticks at 2 kHz, limits active) streams on
    real SocketCAN: candump's record, decoded through the DBC, is the entry tick for tick."""
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.planner.planfile import read_plan

    lib = tmp_path / "gait"
    assert main(["library", HOP_GAIT, "-o", str(lib)]) == 0
    man = read_build(lib)
    plan = read_plan(lib / "hop_gait.plan.json")
    assert man.count == 324 and 0 < len(plan.gaps) < 324
    short = [e for e in plan.planned if e.maneuver.duration == 0.3]
    index = max(short, key=lambda e: e.maneuver.goal.psi - e.maneuver.start.psi).index
    dbc = tmp_path / "hopper.dbc"
    assert main(["dbc", "--profile", HOP_GAIT, "--build", str(lib), "-o", str(dbc)]) == 0
    db = cantools.database.load_file(str(dbc))
    expected = man.setpoints(index)
    assert len(expected["psi"]) == 601
    bench = Bench(tmp_path, rate=man.rate_hz)
    s = _stream(lib, "--maneuver", str(index), profile=HOP_GAIT)
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    assert f"hop_gait[{index}]: streamed 601 ticks" in out
    _played_as_expected(bench, db, man, expected)
