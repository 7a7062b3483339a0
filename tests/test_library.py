"""The maneuver library's profile section (issue 12, first part): the grid and its points."""

import math

import numpy as np
import pytest

from hopper_fw.errors import InputError, ProfileError
from hopper_fw.library import GridAxis, LibrarySpec
from hopper_fw.profile import parse_profile

from .conftest import PAPER_PROFILE

LIBRARY = """
library:
  grid:
    goal.psi:   {from: -60 deg, to: -30 deg, steps: 4}
    goal.theta: {from: 5 deg, to: 25 deg, steps: 3}
  gaps: allow
"""


def _profile(extra: str = LIBRARY):
    return parse_profile(open(PAPER_PROFILE).read() + extra, "lib.yaml")


def test_a_plain_profile_has_no_library():
    assert _profile("").library is None


def test_the_grid_is_row_major_with_exact_ends():
    prof = _profile()
    lib = prof.library
    assert lib.shape == (4, 3) and lib.count == 12 and lib.gaps == "allow"
    assert lib.storage == "coefficients"
    psi = lib.axes[0].values()
    assert psi[0] == -60 * math.pi / 180 and psi[-1] == -30 * math.pi / 180
    assert lib.point(0) == {"goal.psi": psi[0], "goal.theta": 5 * math.pi / 180}
    assert lib.point(5) == {"goal.psi": psi[1], "goal.theta": 25 * math.pi / 180}  # 1 * 3 + 2
    assert lib.index((1, 2)) == 5
    m = lib.maneuver(prof.maneuver, 5)
    assert m.goal.psi == psi[1] and m.goal.theta == 25 * math.pi / 180
    assert m.goal.l == prof.maneuver.goal.l and m.start == prof.maneuver.start
    assert len(lib.maneuvers(prof.maneuver)) == 12
    with pytest.raises(IndexError):
        lib.point(12)


@pytest.mark.parametrize(
    "extra, words",
    [
        ("library:\n  grid: {}\n", "library.grid: expected one or more of"),
        ("library:\n  grid:\n    goal.x: {from: 0, to: 1, steps: 2}\n", "unknown key"),
        ("library:\n  grid:\n    goal.l: {from: 0, to: 1, steps: 1}\n", "steps"),
        ("library:\n  grid:\n    goal.l: {from: 0.3, to: 0.1, steps: 3}\n", "below stop"),
        (
            "library:\n  grid:\n    goal.psi: {from: 0, to: 1, steps: 1000}\n"
            "    goal.theta: {from: 0, to: 1, steps: 1000}\n",
            "1000 x 1000 = 1000000 maneuvers, more than the 100000",
        ),
        (  # the leg would pass the hip at one corner: refused at load, naming the point
            "library:\n  grid:\n    goal.l: {from: -0.6, to: 0.2, steps: 5}\n",
            "grid point 0 (goal.l = -0.6)",
        ),
        (  # 0.4333 s at 1 kHz is no whole number of ticks
            "library:\n  grid:\n    duration: {from: 4.0, to: 5.0, steps: 4}\n",
            "not a whole number of ticks",
        ),
        ("library:\n  grid:\n    goal.l: {from: 0, to: 1, steps: 2}\n  gaps: maybe\n", "gaps"),
        ("library:\n  grid:\n    goal.psi: {from: 1 m, to: 2, steps: 2}\n", "unit"),
    ],
)
def test_bad_grids_are_refused_at_load_with_the_key(extra, words):
    with pytest.raises(ProfileError) as info:
        _profile(extra)
    msg = str(info.value)
    assert words in msg and msg.startswith("lib.yaml:") and "\n" not in msg, msg


def test_grid_objects_check_their_own_fields():
    with pytest.raises(InputError, match="expected one of"):
        GridAxis("goal.q", 0.0, 1.0, 2)
    with pytest.raises(InputError, match="each key once"):
        LibrarySpec((GridAxis("goal.l", 0.0, 0.1, 2), GridAxis("goal.l", 0.0, 0.2, 2)))
    axis = GridAxis("duration", 4.0, 5.0, 5)
    assert np.array_equal(axis.values(), [4.0, 4.25, 4.5, 4.75, 5.0])


def test_compile_refuses_a_single_plan_with_a_library_profile(tmp_path, capsys):
    from hopper_fw.cli import main

    from .conftest import GOLDEN_PLAN

    prof = tmp_path / "lib.yaml"
    prof.write_text(open(PAPER_PROFILE).read() + LIBRARY)
    out = tmp_path / "out"
    assert main(["compile", GOLDEN_PLAN, "--profile", str(prof), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "a single plan, but" in err and "is a library profile" in err
    assert err.count("\n") == 1 and not out.exists()
