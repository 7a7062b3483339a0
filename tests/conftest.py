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


@pytest.fixture(scope="session")
def paper_maneuver():
    return Maneuver(Robot(16.66, 10.0, 0.5), 5.0, State(), State(-math.pi / 4, 0.25, math.pi / 12))


@pytest.fixture(scope="session")
def paper_plan(paper_maneuver):
    from hopper_fw.planner import plan
    from hopper_fw.profile import load_profile

    profile = load_profile(os.path.join(PROFILES, "paper_example.yaml"))
    assert profile.maneuver == paper_maneuver
    return plan(profile.maneuver, profile.planner)
