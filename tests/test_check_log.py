"""check-log (issue 22, item 4): a bus log of a run checked against its build, on python-
can's virtual bus with the production streamer and the simulated drivers (ideal, and with
a 20 Hz velocity loop).  The same on real SocketCAN with candump as the recorder is in
tests/test_vcan_check_log.py.  Every edited copy of a true log (tests/logedit.py) must
fail the check its edit breaks, on every protocol."""

import dataclasses
import math
import struct
import time

import can
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from hopper_fw.canbus import Streamer, StreamOptions
from hopper_fw.canbus.logcheck import (
    CHECKS,
    LogCheckError,
    LogTolerances,
    check_log,
)
from hopper_fw.canbus.loop import LoopSettings
from hopper_fw.cli import main
from hopper_fw.compiler.manifest import read_build
from hopper_fw.errors import InputError, StreamError
from hopper_fw.profile import load_profile

from . import logedit
from .conftest import PROFILES
from .test_canbus import Rig

PROTOCOLS = ("hopper", "odrive", "cia402")
TICKED = ("hopper", "cia402")
"""The protocols whose position reports name their tick (hopper's frame; a CiA 402 TPDO
after every tpdo_every SYNCs).  An ODrive's encoder estimate names none: check-log places
it after the last setpoint before it on the bus, and a simulated drive whose thread the
host stalls sends a burst of late reports, which then look like tracking error.  So the
figures of its reports are asserted only where a stall cannot move them (after the end)."""
REPORT_EVERY = 10
"""The simulated drivers report their position every 10 setpoints (hopper, odrive);
cia402 after every bus.cia402.tpdo_every SYNCs."""
LATE = 1.0
"""The streamer's --late-abort in these runs (s): a loaded host stalls it, which is no
fault a test injects.  A run it completes has no tick later than that, so check-log's
timing tolerance is LATE too, and the edited late tick comes 3 s late."""
TOLERANCES = LogTolerances(late=LATE)


def bus_config(protocol):
    import os

    base = load_profile(os.path.join(PROFILES, "touchdown_prep.yaml")).bus
    return dataclasses.replace(base, protocol=protocol)


def _candump(frames) -> str:
    """The frames as candump -L text, through python-can's writer (as can-utils writes
    them, with python-can's direction mark)."""
    import os
    import tempfile

    fd, path = tempfile.mkstemp(suffix=".log")
    os.close(fd)
    writer = can.CanutilsLogWriter(path)
    for m in frames:
        writer.on_message_received(m)
    writer.stop()
    with open(path) as f:
        text = f.read()
    os.unlink(path)
    return text


def record(playback, protocol, tmp_path, loop=None, fault_after=None, fmt="candump"):
    """Streams ``playback`` to two simulated drivers; (the recorder's log text, the
    streamer's own --log path (in ``fmt``), the stream's error or None)."""
    driver = {"position_every": REPORT_EVERY}
    if loop is not None:
        driver["loop"] = loop
    rig = Rig(playback, protocol, fault_after=fault_after, driver=driver)
    own = tmp_path / f"{protocol}-own.{'log' if fmt == 'candump' else fmt}"
    error = None
    try:
        Streamer(rig.bus, playback, bus_config(protocol), StreamOptions(late_abort=LATE),
                 str(own), fmt).run()  # fmt: skip
    except StreamError as exc:
        error = str(exc)
    time.sleep(0.05)
    rig.close()
    return _candump(rig.frames), own, error


@pytest.fixture(scope="module")
def short_dir(tmp_path_factory):
    from hopper_fw.compiler.manifest import read_manifest

    out = tmp_path_factory.mktemp("short-cl")
    assert main(["build", f"{PROFILES}/touchdown_prep.yaml", "-o", str(out)]) == 0
    return out, read_manifest(out)


@pytest.fixture(scope="module")
def runs(short_dir, tmp_path_factory):
    """Per protocol: the ideal run's log text and the streamer's own log."""
    _out, playback = short_dir
    tmp = tmp_path_factory.mktemp("runs")
    return {protocol: record(playback, protocol, tmp) for protocol in PROTOCOLS}


@pytest.fixture(scope="module")
def lagging(short_dir, tmp_path_factory):
    """Per protocol: a run to drivers whose velocity loop has a 20 Hz bandwidth."""
    _out, playback = short_dir
    tmp = tmp_path_factory.mktemp("lagging")
    loop = LoopSettings(bandwidth_hz=20.0)
    return {protocol: record(playback, protocol, tmp, loop=loop) for protocol in PROTOCOLS}


def _check(short_dir, protocol, text, tmp_path, tolerances=TOLERANCES):
    path = tmp_path / "run.log"
    path.write_text(text)
    return check_log(path, read_build(short_dir[0]), bus_config(protocol), tolerances)


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_the_true_log_of_a_run_passes_every_check(short_dir, runs, protocol, tmp_path):
    """The recorder's log and the streamer's own --log both pass: every setpoint is the
    build's, in order and framed as the protocol frames it, zero at both ends, armed and
    ended as the protocol does; ideal drivers end on the goal, and theta(T) integrated
    over their reports is the goal's."""
    text, own, error = runs[protocol]
    assert error is None, error
    for report in (_check(short_dir, protocol, text, tmp_path), check_log(
            own, read_build(short_dir[0]), bus_config(protocol), TOLERANCES)):  # fmt: skip
        assert [c.name for c in report.checks] == list(CHECKS)
        assert report.ok, [(c.name, c.detail) for c in report.checks if not c.passed]
        f = report.figures
        assert f["ticks"] == 900 and f["late_ticks"] == 0
        # ideal drivers: the reports are the commanded path (odrive: up to the latency of
        # the simulated drive's thread, a few ticks of motion; cia402: whole increments)
        assert abs(f["final_error"]["psi"]) < 1e-4 and abs(f["final_error"]["l"]) < 1e-5
        assert abs(f["theta_commanded"] - f["theta_predicted"]) < 1e-4 or protocol not in TICKED
        assert abs(f["theta_miss"]) < 1e-4 or protocol not in TICKED, f["theta_miss"]


@pytest.mark.parametrize("edit", logedit.EDITS)
@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_every_edited_log_fails_the_check_it_breaks(short_dir, runs, protocol, edit, tmp_path):
    text = logedit.edited(protocol, runs[protocol][0], edit, ticks=900)
    with pytest.raises(LogCheckError) as info:
        _check(short_dir, protocol, text, tmp_path)
    report = info.value.report
    assert logedit.FAILS[edit] in report.failed, [(c.name, c.detail) for c in report.checks]
    # what the edit did not touch still holds
    untouched = {"setpoint framing", "arming sequence", "final position"}
    if edit != "late tick":
        untouched.add("timing")
    if edit not in ("changed setpoint", "dropped frame", "swapped ticks"):
        untouched.add("setpoints equal the build")
    assert not untouched & set(report.failed), report.failed
    assert str(info.value).count("\n") == 0


def test_check_log_on_the_command_line(short_dir, runs, tmp_path, capsys):
    """Exit 0 with every check printed; 4 naming the failed check; 2 for a log of
    another build and for a file that is no log; --plot draws a PNG either way."""
    out, _ = short_dir
    good, bad = tmp_path / "good.log", tmp_path / "bad.log"
    good.write_text(runs["hopper"][0])
    bad.write_text(logedit.edited("hopper", runs["hopper"][0], "late tick", ticks=900))
    plot = tmp_path / "run.png"
    late = ["--late", str(LATE * 1e3)]
    assert main(["check-log", str(good), "--build", str(out), "--plot", str(plot), *late]) == 0
    printed = capsys.readouterr().out
    assert (
        printed.count("  PASS  ") == len(CHECKS) and f"all {len(CHECKS)} checks passed" in printed
    )
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plot.unlink()
    assert main(["check-log", str(bad), "--build", str(out), "--plot", str(plot), *late]) == 4
    captured = capsys.readouterr()
    assert "  FAIL  timing " in captured.out and captured.err.count("\n") == 1
    assert "check(s) failed: timing" in captured.err and plot.exists()
    junk = tmp_path / "junk.log"
    junk.write_text("not a log\n")
    assert main(["check-log", str(junk), "--build", str(out)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_log_of_another_build_is_refused(short_dir, runs, golden_build, tmp_path, capsys):
    path = tmp_path / "run.log"
    path.write_text(runs["hopper"][0])
    assert main(["check-log", str(path), "--build", str(golden_build)]) == 2
    err = capsys.readouterr().err
    assert "not this build's" in err and err.count("\n") == 1, err
    with pytest.raises(InputError, match="no odrive setpoint frame"):
        check_log(path, read_build(short_dir[0]), bus_config("odrive"))


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_an_aborted_run_shows_its_safe_stop(short_dir, protocol, tmp_path):
    """A driver faults at its 300th setpoint: the log fails "whole maneuver played" and
    says the safe stop followed; the end of stream is that safe stop, as the protocol
    delivers it."""
    text, _own, error = record(short_dir[1], protocol, tmp_path, fault_after=300)
    assert error is not None and "zero setpoints delivered" in error, error
    with pytest.raises(LogCheckError) as info:
        _check(short_dir, protocol, text, tmp_path)
    checks = {c.name: c for c in info.value.report.checks}
    assert not checks["whole maneuver played"].passed
    assert "aborted: the safe stop followed" in checks["whole maneuver played"].detail
    assert checks["end of stream"].passed and checks["end of stream"].detail == "the safe stop"
    assert checks["setpoints equal the build"].passed and checks["arming sequence"].passed


def _independent_theta(protocol, text, playback, config, start):
    """theta(T) integrated over the drivers' reported positions, decoded here with
    struct: each report placed at the end of the tick it follows (hopper: its tick
    field; odrive: the last Set_Input_Vel of its node before it; cia402: the m-th
    TPDO1 after tpdo_every * m SYNCs), the paths a cubic spline through the start and
    the reports, theta' = -k(l) psi' by solve_ivp."""
    lines = logedit.lines_of(text)
    dt = playback.dt
    reports = {1: [], 2: []}
    last_tick = {1: -1, 2: -1}
    count = {1: 0, 2: 0}
    started = False
    for ln in lines:
        cid = ln.can_id
        if protocol == "hopper" and cid in (0x181, 0x182) and len(ln.data) == 8:
            pos, tick, _ = struct.unpack_from("<iHB", ln.data)
            node = cid - 0x180
            lsb = playback.axes["psi" if node == 1 else "l"].lsb
            reports[node].append((tick, pos * lsb * dt))
        elif protocol == "odrive":
            node, cmd = cid >> 5, cid & 0x1F
            if cmd == 0x0D and node in (1, 2):
                last_tick[node] += 1
            elif cmd == 0x09 and node in (1, 2):
                rev = struct.unpack("<f", ln.data[:4])[0]
                ax = config.axis("psi" if node == 1 else "l")
                si = rev * 2 * math.pi / ax.gear_ratio if node == 1 else rev * ax.lead
                reports[node].append((min(last_tick[node], playback.ticks), si))
        elif protocol == "cia402":
            started |= cid == 0x080
            if cid in (0x181, 0x182) and started and len(ln.data) == 6:
                node = cid - 0x180
                count[node] += 1
                inc = struct.unpack_from("<i", ln.data, 2)[0]
                ax = config.axis("psi" if node == 1 else "l")
                per = ax.increments_per_rev * (ax.gear_ratio / (2 * math.pi) if node == 1
                                               else 1.0 / ax.lead)  # fmt: skip
                tick = min(count[node] * config.cia402.tpdo_every - 1, playback.ticks)
                reports[node].append((tick, inc / per))
    paths = []
    for node, s0 in ((1, start[0]), (2, start[1])):
        ticks = np.array([-1] + [t for t, _ in reports[node]], dtype=float)
        pos = np.array([0.0] + [v for _, v in reports[node]]) + s0
        keep = np.r_[ticks[1:] != ticks[:-1], True]
        paths.append(CubicSpline((ticks[keep] + 1) * dt, pos[keep]))
    psi, l_path = paths
    robot = playback.manifest.robot
    r, d = robot.body_inertia / robot.leg_mass, robot.upper_leg_length

    def rhs(t, _y):
        s = l_path(t) + d
        return [-s * s / (r + s * s) * psi(t, 1)]

    end = (playback.ticks + 1) * dt
    sol = solve_ivp(rhs, (0.0, end), [start[2]], rtol=1e-10, atol=1e-12, max_step=dt * 5)
    return float(sol.y[0, -1])


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_drivers_that_lag_are_reported_and_theta_agrees_with_an_independent_integration(
    short_dir, lagging, protocol, tmp_path
):
    """With a 20 Hz velocity loop the reports lag the commanded path by millimetres and
    milliradians: check-log reports the tracking error, the final error and the theta(T)
    miss they predict; the miss agrees with an independent integration of the reports
    (tests/logedit's decoding, a spline, solve_ivp).  The default final tolerances fail
    it; stated tolerances pass it."""
    text, _own, error = lagging[protocol]
    assert error is None, error
    with pytest.raises(LogCheckError) as info:
        _check(short_dir, protocol, text, tmp_path)
    report = info.value.report
    assert "final position" in report.failed, report.failed
    assert set(report.failed) <= {"final position", "theta(T) from the reported positions"}
    f = report.figures
    assert f["tracking_error"]["psi"] > 5e-3 and f["tracking_error"]["l"] > 3e-3
    assert abs(f["final_error"]["l"]) > 1e-3
    assert any(n.startswith("tracking error (largest |reported - commanded|)")
               for n in report.notes)  # fmt: skip
    if protocol not in TICKED:
        return
    assert report.failed == ["final position"], report.failed
    playback = short_dir[1]
    start = playback.manifest.base.start.as_array()
    theirs = _independent_theta(protocol, text, playback, bus_config(protocol), start)
    assert f["theta_predicted"] == pytest.approx(theirs, abs=5e-5), (f["theta_predicted"], theirs)
    assert abs(f["theta_miss"]) > 1e-4  # the lag moves theta(T): more than the ideal 1e-6
    tol = LogTolerances(late=LATE, final=(5e-3, 5e-3), tracking=(2e-2, 1e-2))
    report = _check(short_dir, protocol, text, tmp_path, tolerances=tol)
    assert report.ok and "tracking" in [c.name for c in report.checks]


def test_a_library_run_is_checked_against_the_maneuver_it_played(small_build, tmp_path):
    """check-log finds the maneuver a library run played among the build's; named with
    --maneuver, another maneuver is refused as not this log's."""
    man = read_build(small_build)
    index = man.planned[-1]
    playback = man.playback(index)
    rig = Rig(playback, "hopper", driver={"position_every": REPORT_EVERY})
    from hopper_fw.canbus import BusConfig

    Streamer(rig.bus, playback, BusConfig(), StreamOptions(late_abort=LATE)).run()
    rig.close()
    path = tmp_path / "lib.log"
    path.write_text(_candump(rig.frames))
    report = check_log(path, man, BusConfig(), TOLERANCES)
    assert report.ok and report.maneuver == index, report.failed
    other = next(i for i in man.planned if i != index)
    with pytest.raises(InputError, match="not this build's"):
        check_log(path, man, BusConfig(), TOLERANCES, maneuver=other)


@pytest.mark.parametrize("fmt", ["asc", "blf", "csv", "trc"])
def test_the_streamer_s_own_log_in_each_of_python_can_s_formats(short_dir, fmt, tmp_path):
    """check-log reads the log by its suffix with python-can's reader: the streamer's own
    --log in asc, blf, csv or trc passes as its candump form does."""
    _text, own, error = record(short_dir[1], "hopper", tmp_path, fmt=fmt)
    assert error is None, error
    report = check_log(own, read_build(short_dir[0]), bus_config("hopper"), TOLERANCES)
    assert report.ok and report.figures["ticks"] == 900, report.failed


# --- hostile logs: forged or broken in ways a true run is not -------------------------


def _lines_edit(protocol, text, change):
    lines = logedit.lines_of(text)
    change(lines, logedit.setpoint_ticks(protocol, lines))
    return "\n".join(ln.text() for ln in lines) + "\n"


def _quiet_after(tick):
    """Every position report after ``tick`` deleted: a drive that went quiet."""

    def change(lines, where):
        cut = min(where[tick, 1], where[tick, 2])
        report_ids = {0x181, 0x182, (1 << 5) | 0x09, (2 << 5) | 0x09}
        lines[:] = [ln for i, ln in enumerate(lines) if i < cut or ln.can_id not in report_ids]

    return change


def _last_flag_at(tick):
    def change(lines, where):
        ln = lines[where[tick, 1]]
        data7 = ln.data[:6] + bytes([ln.data[6] | 0x20])
        ln.data = data7 + bytes([logedit.frame_crc(ln.can_id, data7)])

    return change


def _inserted(tick, can_id, data):
    def change(lines, where):
        at = where[tick, 2] + 1
        new = logedit.Line(lines[at - 1].text())
        new.can_id, new.data, new.rest = can_id, data, []
        lines.insert(at, new)

    return change


def _after_end(lines, _where):
    last = lines[-1]
    for k in range(20):
        ln = logedit.Line(last.text())
        ln.can_id, ln.data, ln.rest = (1 << 5) | 0x0D, struct.pack("<ff", 1.5, 0.0), []
        ln.t += 0.001 * (k + 1)
        lines.append(ln)


def _l_late(lines, where):
    for (tick, node), i in where.items():
        if node == 2 and tick >= 300:
            lines[i].t += 3.0  # beyond the tests' LATE


def _spike(lines, _where):
    reports = [ln for ln in lines if ln.can_id == 0x181]
    ln = reports[len(reports) // 2]
    pos, tick, b6 = struct.unpack_from("<iHB", ln.data)
    lsb = 4.22e-05  # the build's psi LSB: 1 rad of position is 1 / (lsb dt) LSB ticks
    data7 = struct.pack("<iHB", pos + round(1.0 / (lsb * 5e-4)), tick, b6)
    ln.data = data7 + bytes([logedit.frame_crc(ln.can_id, data7)])


def _nan_report(lines, _where):
    ln = next(ln for ln in lines[len(lines) // 2 :] if ln.can_id == (1 << 5) | 0x09)
    ln.data = struct.pack("<ff", math.nan, 0.0)


def _doubled(lines, where):
    i = where[300, 1]
    lines.insert(i + 1, logedit.Line(lines[i].text()))


HOSTILE = [
    ("hopper", "quiet drive", _quiet_after(100), "position reports"),
    ("odrive", "quiet drive", _quiet_after(100), "position reports"),
    ("cia402", "quiet drive", _quiet_after(100), "position reports"),
    ("hopper", "last flag at tick 300", _last_flag_at(300), "setpoint framing"),
    ("cia402", "NMT reset amid the stream", _inserted(300, 0x000, bytes([0x81, 1])),
     "ticks in order, one setpoint per axis"),
    ("cia402", "EMCY amid the stream", _inserted(300, 0x081, bytes([0, 0x50, 1, 0, 0, 0, 0, 0])),
     "drives report no fault"),
    ("odrive", "axis error amid the stream",
     _inserted(300, (1 << 5) | 0x01, struct.pack("<IBBBB", 0x2000, 8, 0, 0, 0)),
     "drives report no fault"),
    ("odrive", "setpoints after IDLE", _after_end, "ticks in order, one setpoint per axis"),
    ("hopper", "l 3 s behind psi", _l_late, "timing"),
    ("hopper", "a report 1 rad off", _spike, "position reports"),
    ("odrive", "a NaN report", _nan_report, "position reports"),
    ("odrive", "a setpoint doubled", _doubled, "ticks in order, one setpoint per axis"),
]  # fmt: skip


@pytest.mark.parametrize(
    "protocol, what, change, check", HOSTILE, ids=[f"{c[0]}: {c[1]}" for c in HOSTILE]
)
def test_a_hostile_log_fails_the_check_it_breaks(short_dir, runs, protocol, what, change,
                                                 check, tmp_path):  # fmt: skip
    text = _lines_edit(protocol, runs[protocol][0], change)
    with pytest.raises(LogCheckError) as info:
        _check(short_dir, protocol, text, tmp_path)
    assert check in info.value.report.failed, [(c.name, c.detail) for c in info.value.report.checks]


def test_what_cannot_be_read_is_refused_in_one_line(short_dir, runs, tmp_path, capsys):
    """A frame time that is not a number, and a CAN FD setpoint (framing), and --plot over
    the log itself: one line, the log left as it was."""
    out = short_dir[0]
    lines = runs["hopper"][0].splitlines()
    lines[100] = "(nan)" + lines[100][lines[100].index(")") + 1 :]
    bad = tmp_path / "nan.log"
    bad.write_text("\n".join(lines) + "\n")
    assert main(["check-log", str(bad), "--build", str(out)]) == 2
    assert "time nan, not a number of seconds" in capsys.readouterr().err
    fd = runs["hopper"][0].replace(" 101#", " 101##0", 1)
    with pytest.raises(LogCheckError) as info:
        _check(short_dir, "hopper", fd, tmp_path)
    assert info.value.report.failed == ["setpoint framing"]
    log = tmp_path / "run.png"
    log.write_text(runs["hopper"][0])
    assert main(["check-log", str(log), "--build", str(out), "--plot", str(log)]) == 2
    assert "refusing to write: it is the input log" in capsys.readouterr().err
    assert log.read_text() == runs["hopper"][0]
    assert main(["check-log", str(log), "--build", str(out), "--plot", "x.xyz"]) == 2
    assert capsys.readouterr().out == ""  # refused before the check
