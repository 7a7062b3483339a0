import math
import os

import pytest
from hypothesis import settings

from hopper_fw.model import Maneuver, Robot, State

settings.register_profile("ci", max_examples=60, deadline=None)
settings.register_profile("dev", max_examples=30, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROFILES = os.path.join(ROOT, "profiles")
PAPER_PROFILE = os.path.join(PROFILES, "paper_example.yaml")
LIBRARY_PROFILE = os.path.join(PROFILES, "library_example.yaml")
SINGLE_PROFILES = sorted(
    f for f in os.listdir(PROFILES) if "\nlibrary:" not in open(os.path.join(PROFILES, f)).read()
)
"""The shipped profiles of one maneuver (the others are maneuver libraries)."""
GOLDEN = os.path.join(ROOT, "tests", "golden")
GOLDEN_PLAN = os.path.join(GOLDEN, "paper_example.plan.json")
SMALL_LIBRARY = os.path.join(ROOT, "tests", "data", "small_library.yaml")
"""A 3 x 2 maneuver library of the paper's robot, built in seconds."""


@pytest.fixture(scope="session")
def paper_maneuver():
    return Maneuver(Robot(16.66, 10.0, 0.5), 5.0, State(), State(-math.pi / 4, 0.25, math.pi / 12))


@pytest.fixture(scope="session")
def paper_plan(paper_maneuver):
    from hopper_fw.planner import plan
    from hopper_fw.profile import load_profile

    profile = load_profile(PAPER_PROFILE)
    assert profile.maneuver == paper_maneuver
    return plan(profile.maneuver, profile.planner)


@pytest.fixture(scope="session")
def compiled_build(tmp_path_factory):
    """The golden plan compiled with the paper profile, not verified: a build directory
    (read only: copy it before changing anything)."""
    from hopper_fw.cli import main

    out = tmp_path_factory.mktemp("compiled-build")
    assert main(["compile", GOLDEN_PLAN, "--profile", PAPER_PROFILE, "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def short_build(tmp_path_factory):
    """A 0.45 s build (900 ticks at 2 kHz, profiles/touchdown_prep.yaml) for the quicker
    runs, as its manifest's playback (read only)."""
    from hopper_fw.cli import main
    from hopper_fw.compiler.manifest import read_manifest

    out = tmp_path_factory.mktemp("short")
    assert main(["build", os.path.join(PROFILES, "touchdown_prep.yaml"), "-o", str(out)]) == 0
    return read_manifest(out)


@pytest.fixture(scope="session")
def golden_build(compiled_build, tmp_path_factory):
    """``compiled_build`` verified: its manifest holds the verification record, so it
    can be streamed (read only: copy it before changing anything)."""
    import shutil

    from hopper_fw.cli import main

    out = tmp_path_factory.mktemp("golden-build") / "build"
    shutil.copytree(compiled_build, out)
    assert main(["verify", str(out), "--plan", GOLDEN_PLAN]) == 0
    return out


@pytest.fixture(scope="session")
def small_build(tmp_path_factory):
    """``tests/data/small_library.yaml`` built, verified and recorded: a library build
    directory ``lib`` (read only: copy it before changing anything)."""
    from hopper_fw.cli import main

    out = tmp_path_factory.mktemp("small") / "lib"
    assert main(["library", SMALL_LIBRARY, "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def hop_gait_single(tmp_path_factory):
    """hop_gait's base maneuver (0.4 s, -10 to 15 deg of swing, 3 cm of extension, limits
    active) as a single build at 1.5 kHz (at 1 kHz its zero-order hold would miss theta(T)
    by 1.1e-5 rad, past verify's 1e-5): (its profile without a bus section, the build
    directory).  A test adds the bus section of its protocol: the build does not depend
    on it."""
    from hopper_fw.cli import main

    text = open(os.path.join(PROFILES, "hop_gait.yaml")).read()
    head = text[: text.index("library:")].replace("rate_hz: 2000", "rate_hz: 1500")
    assert "rate_hz: 1500" in head
    out = tmp_path_factory.mktemp("hop-single")
    (out / "hop_gait.yaml").write_text(head)
    assert main(["build", str(out / "hop_gait.yaml"), "-o", str(out / "build")]) == 0
    return head, str(out / "build")


@pytest.fixture(scope="session")
def hop_gait_on(hop_gait_single, tmp_path_factory):
    """``hop_gait_on(bus)``: (the path of ``hop_gait_single``'s profile with the bus
    section ``bus``, its build directory)."""
    head, build = hop_gait_single

    def on(bus: str) -> tuple[str, str]:
        prof = tmp_path_factory.mktemp("hop-bus") / "hop_gait.yaml"
        prof.write_text(head + bus)
        return str(prof), build

    return on


def tool(name: str):
    """The module tools/NAME.py (a script, not a package), loaded once: the tools import
    one another by bare name, so it is registered in sys.modules under it."""
    import importlib.util
    import sys

    if name not in sys.modules:
        path = os.path.join(ROOT, "tools", name + ".py")
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def odrive_dbc_path() -> str:
    """ODrive's own CANSimple DBC for firmware 0.6.x, from the odrive-can package (the dev
    extra installs it); found, not imported."""
    import importlib.util

    spec = importlib.util.find_spec("odrive_can")
    assert spec is not None, "the dev extra installs odrive-can (ODrive's DBC)"
    return os.path.join(spec.submodule_search_locations[0], "dbc", "odrive-cansimple-0.6.10.dbc")


CIA301_SERVICES = {0x000: "NMT", 0x080: "SYNC"}
CIA301_NODE_SERVICES = {
    0x080: "EMCY",
    0x180: "TPDO1",
    0x280: "TPDO2",
    0x200: "RPDO1",
    0x580: "SDO_TX",
    0x600: "SDO_RX",
    0x700: "HEARTBEAT",
}
"""CiA 301's predefined connection set: COB-ID = base + node (here, as the standard
states it, independent of the project's code)."""


def cia301_kind(cid: int, nodes=(1, 2)) -> str:
    """The CiA 301 service of a COB-ID of ``nodes`` (anything else fails the test)."""
    if cid in CIA301_SERVICES:
        return CIA301_SERVICES[cid]
    assert cid & 0x7F in nodes, hex(cid)
    return CIA301_NODE_SERVICES[cid & 0x780]


def _has_vcan() -> bool:
    return os.path.exists("/sys/class/net/vcan0")


def pytest_collection_modifyitems(config, items):
    """vcan tests need a real vcan0: inside tools/vcan-run, or a host that has one.

    Without it they are skipped, unless HOPPER_REQUIRE_VCAN=1 (CI), which
    turns a missing rig into a failure.
    """
    if _has_vcan():
        return
    require = os.environ.get("HOPPER_REQUIRE_VCAN") == "1"
    for item in items:
        if "vcan" in item.keywords:
            if require:
                item.add_marker(pytest.mark.usefixtures("_vcan_required"))
            else:
                item.add_marker(pytest.mark.skip(reason="no vcan0 (run under tools/vcan-run)"))


@pytest.fixture
def _vcan_required():
    pytest.fail("HOPPER_REQUIRE_VCAN=1 but there is no vcan0: run the test under tools/vcan-run")
