"""stream --liftoff on real SocketCAN: the re-plan at liftoff (firmware.replan) played to
simulated drives, candump's record judged through the standards' own DBCs against the
mirror's setpoints tick for tick; and the same stream on every protocol."""

import os

import cantools
import numpy as np
import pytest

from hopper_fw.canbus import protocol as p
from hopper_fw.cli import main
from hopper_fw.compiler.manifest import read_build

from .conftest import ROOT, odrive_dbc_path
from .test_vcan import Bench, _by_odrive_dbc, _played_as_expected, _stream

pytestmark = pytest.mark.vcan
SMALL = os.path.join(ROOT, "tests", "data", "small_library.yaml")
LIFTOFF = "psi0=0.1,l0=0.02,theta0=-0.05,T=0.92"
GOAL = "psi=-0.5,l=0.1,theta=0.0"
"""A measured liftoff (2 cm extended, 0.92 s where the library has 1 s) to a goal between
the grid points: the displacement -0.6 rad, 8 cm, 0.05 rad."""
BUSES = {
    "odrive": "protocol: odrive",
    "cia402": "protocol: cia402",
    "mit": """protocol: mit
  bitrate: 1000000
  heartbeat_timeout: 0.15
  mit: {motor: AK80-6 V1.1, kd: 1.0, hold_kp: 20}
  axes:
    psi: {node: 1, gear_ratio: 1.0}
    l:   {node: 2, lead: 0.3}
""",
    "moteus": """protocol: moteus
  bitrate: 1000000
  data_bitrate: 5000000
  heartbeat_timeout: 0.15
  axes:
    psi: {node: 1, gear_ratio: 10.0}
    l:   {node: 2, lead: 0.01}
""",
}
"""Each protocol's bus section (mit and moteus replace the whole section)."""


def _profile(prof: str, tmp_path, protocol: str) -> str:
    text = open(prof).read()
    head, _, _ = text.partition("bus:\n")
    body = BUSES[protocol]
    out = tmp_path / f"{protocol}.yaml"
    if protocol in ("mit", "moteus"):
        out.write_text(head + "bus:\n  " + body)
    else:
        out.write_text(text.replace("protocol: hopper", body))
    return str(out)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """The small library with its re-plan, built and verified: (profile, build)."""
    tmp = tmp_path_factory.mktemp("replan-lib")
    prof = tmp / "small_lib.yaml"
    prof.write_text(open(SMALL).read().replace("firmware:\n", "firmware:\n  replan: true\n"))
    out = tmp / "lib"
    assert main(["library", str(prof), "-o", str(out)]) == 0
    return str(prof), out


def _expected(build):
    man = read_build(build)
    lift = (0.1, 0.02, -0.05)
    playback, m = man.replanned(lift, 460, (-0.5, 0.1, 0.0))
    assert int(m.status[0]) == 0
    return man, {a: playback.axes[a].table for a in ("psi", "l")}


def test_the_replan_streams_tick_for_tick_decoded_by_the_dbc(lib, tmp_path):
    prof, build = lib
    man, expected = _expected(build)
    n = man.rate_hz * 92 // 100
    assert len(expected["psi"]) == n + 1
    dbc = tmp_path / "hopper.dbc"
    assert main(["dbc", "--profile", prof, "--build", str(build), "-o", str(dbc)]) == 0
    db = cantools.database.load_file(str(dbc))
    bench = Bench(tmp_path, rate=man.rate_hz)
    s = _stream(build, "--liftoff", LIFTOFF, "--goal", GOAL, profile=prof)
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    assert f"plays N = {n} ticks" in out and f"small_lib[re-plan]: streamed {n + 1} ticks" in out
    _played_as_expected(bench, db, man, expected)


def test_the_replan_streams_to_odrives_as_odrive_dbc_reads_it(lib, tmp_path):
    prof, build = lib
    man, expected = _expected(build)
    bench = Bench(tmp_path, protocol="odrive", rate=man.rate_hz)
    s = _stream(build, "--liftoff", LIFTOFF, "--goal", GOAL,
                profile=_profile(prof, tmp_path, "odrive"))  # fmt: skip
    out, err = s.communicate(timeout=60)
    assert s.returncode == 0, err
    results = bench.finish()
    decoded = _by_odrive_dbc(cantools.database.load_file(odrive_dbc_path()), bench.frames())
    for node, axis in ((1, "psi"), (2, "l")):
        vel = np.array(
            [v["Input_Vel"] for _t, name, v in decoded if name == f"Axis{node}_Set_Input_Vel"]
        )
        assert len(vel) == len(expected[axis]) and vel[0] == 0.0 and vel[-1] == 0.0
        back = np.array([p.joint_from_motor(axis, v, 10.0, 0.01) for v in vel])
        table = expected[axis]
        assert np.all(np.abs(back / man.axes[axis].lsb - table) <= np.abs(table) * 2**-23 + 1e-9)
        assert results[node]["accepted"] == len(table), results[node]


@pytest.mark.parametrize("protocol", ["cia402", "mit", "moteus"])
def test_the_replan_streams_on_the_other_protocols(lib, tmp_path, protocol):
    """CiA 402 drives, MIT-mode motors and moteus controllers take the re-plan as any
    maneuver: the stream ends done with every tick sent (their own end-to-end tests judge
    their frames against their standards' code)."""
    prof, build = lib
    man, expected = _expected(build)
    extra = {1: ["--watchdog-timeout", "off"], 2: ["--watchdog-timeout", "off"]}
    bench = Bench(tmp_path, protocol=protocol, rate=man.rate_hz,
                  sim_args=extra if protocol == "mit" else None)  # fmt: skip
    s = _stream(build, "--liftoff", LIFTOFF, "--goal", GOAL,
                profile=_profile(prof, tmp_path, protocol))  # fmt: skip
    out, err = s.communicate(timeout=90)
    assert s.returncode == 0, err
    assert f"small_lib[re-plan]: streamed {len(expected['psi'])} ticks" in out
    bench.stop_drivers()
    bench.finish()
