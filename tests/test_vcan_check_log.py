"""check-log (issue 22, item 5) on real SocketCAN (vcan0, under tools/vcan-run): a run of
the 0.45 s touchdown_prep build to two simulated drivers whose velocity loop has a 20 Hz
bandwidth (``sim-driver --loop-bandwidth 20``), recorded by can-utils' candump, for each
protocol.  check-log passes the true log (at stated tolerances), names the check each
edited copy fails, and its theta(T) agrees with an independent integration of the
drivers' reports."""

import os

import pytest

from hopper_fw.canbus.logcheck import CHECKS, LogCheckError, LogTolerances, check_log
from hopper_fw.cli import main
from hopper_fw.compiler.manifest import read_build

from . import logedit
from .conftest import PROFILES
from .test_check_log import TICKED, _independent_theta, bus_config
from .test_vcan import BUS, CLI, Bench, _spawn

pytestmark = pytest.mark.vcan

PROTOCOLS = ("hopper", "odrive", "cia402")
LATE = 5.0
"""The rig's late-tick bound (s): it shares one virtual CPU with candump, two drivers and
the test (tests/test_vcan.py's streams use --late-abort 5000 too); the edited late tick
comes 10 s late."""
STATED = LogTolerances(late=LATE, final=(5e-3, 5e-3), tracking=(2e-2, 1e-2))
"""What a 20 Hz loop holds on this build (measured: final 1 mrad and 2.6 mm, tracking
10-14 mrad and 6.3 mm)."""
FIRST = {"hopper": " 101#", "odrive": " 02D#", "cia402": " 201#"}


def _profile(protocol, tmp_path):
    text = open(os.path.join(PROFILES, "touchdown_prep.yaml")).read()
    path = tmp_path / f"{protocol}.yaml"
    path.write_text(text.replace("protocol: hopper ", f"protocol: {protocol} "))
    return str(path)


@pytest.fixture(scope="module")
def recorded(short_build, tmp_path_factory):
    """Per protocol: (candump's log, the profile) of a run to lagging drivers."""
    build = short_build.manifest.directory
    out = {}
    for protocol in PROTOCOLS:
        tmp = tmp_path_factory.mktemp(f"cl-{protocol}")
        lag = ["--loop-bandwidth", "20"]
        if protocol != "cia402":
            lag += ["--position-every", "10"]
        bench = Bench(tmp, protocol=protocol, rate=2000, sim_args={1: lag, 2: lag})
        profile = _profile(protocol, tmp)
        s = _spawn(CLI + ["stream", str(build), "--profile", profile, *BUS,
                          "--late-abort", str(LATE * 1e3), "--max-bus-load", "100"])  # fmt: skip
        _out, err = s.communicate(timeout=60)
        bench.finish()
        assert s.returncode == 0, err
        out[protocol] = (bench.log, profile)
    return build, out


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_the_true_log_passes_at_stated_tolerances_and_the_lag_is_reported(
    recorded, protocol, capsys
):
    build, runs = recorded
    log, profile = runs[protocol]
    late = ["--late", str(LATE * 1e3)]
    args = ["check-log", str(log), "--build", str(build), "--profile", profile, *late]
    stated = ["--final-tol", "5e-3,5e-3"]
    if protocol in TICKED:  # an ODrive's reports name no tick (tests/test_check_log.py)
        stated += ["--tracking-tol", "2e-2,1e-2"]
        assert main([*args, *stated]) == 0
        printed = capsys.readouterr().out
        assert (
            "  PASS  tracking " in printed and f"all {len(CHECKS) + 1} checks passed" in printed
        ), printed
    else:
        main([*args, *stated])
        printed = capsys.readouterr().out
        assert printed.count("  FAIL  ") == printed.count("  FAIL  theta(T) from"), printed
    assert "  note  tracking error" in printed or "  PASS  tracking " in printed
    # at the default tolerances, the lag's final error fails the run
    assert main(args) == 4
    captured = capsys.readouterr()
    assert "  FAIL  final position " in captured.out
    assert "check(s) failed: final position" in captured.err, captured.err


@pytest.mark.parametrize("edit", logedit.EDITS)
@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_an_edited_candump_log_fails_the_check_it_breaks(recorded, protocol, edit, tmp_path):
    build, runs = recorded
    log, _profile_path = runs[protocol]
    path = tmp_path / "edited.log"
    path.write_text(logedit.edited(protocol, log.read_text(), edit, ticks=900, stall=2 * LATE))
    with pytest.raises(LogCheckError) as info:
        check_log(path, read_build(build), bus_config(protocol), STATED)
    failed = info.value.report.failed
    assert logedit.FAILS[edit] in failed, failed
    assert "final position" not in failed and "arming sequence" not in failed, failed
    assert "setpoint framing" not in failed and (edit == "late tick") == ("timing" in failed)


@pytest.mark.parametrize("protocol", TICKED)
def test_theta_predicted_agrees_with_an_independent_integration(recorded, short_build, protocol):
    build, runs = recorded
    log, _profile_path = runs[protocol]
    report = check_log(log, read_build(build), bus_config(protocol), STATED)
    f = report.figures
    start = short_build.manifest.base.start.as_array()
    config = bus_config(protocol)
    theirs = _independent_theta(protocol, log.read_text(), short_build, config, start)
    assert f["theta_predicted"] == pytest.approx(theirs, abs=5e-5), (f["theta_predicted"], theirs)
    assert 1e-4 < abs(f["theta_miss"]) < 2e-3, f["theta_miss"]
