"""Every format builds or is refused at load (issue 19 item 1): int16 and int32 with
``lsb: auto`` at 1 to 8 kHz over flights of 0.1 s to 10 s either compile and verify, or
the profile is refused when it is loaded (exit 2, one line naming the fix)."""

import itertools
import math
import os
import re

import pytest

from hopper_fw.cli import main
from hopper_fw.compiler import verify
from hopper_fw.compiler.config import THETA_TOLERANCE, THETA_ZOH_C
from hopper_fw.compiler.manifest import read_build
from hopper_fw.errors import ProfileError
from hopper_fw.profile import load_profile

from .conftest import PAPER_PROFILE

TYPES = ("int16", "int32")
RATES = (1000, 2000, 4000, 8000)
DURATIONS = (0.1, 0.3, 1.0, 10.0)


def _profile(tmp_path, duration, rate, psi="{type: int16, lsb: auto}", l_axis=None) -> str:
    """paper_example with another duration, rate and axis formats."""
    text = open(PAPER_PROFILE).read()
    for old, new in (
        ("duration: 5.0", f"duration: {duration}"),
        ("rate_hz: 1000", f"rate_hz: {rate}"),
        ("{type: int16, lsb: 1.0e-4}", psi),
        ("{type: int16, lsb: 1.0e-5}", l_axis or psi),
    ):
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"p_{duration}_{rate}_{abs(hash((psi, l_axis)))}.yaml"
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """The paper's maneuver planned once per duration (the plan does not depend on the
    firmware section; 8 kHz loads at every duration)."""
    d = tmp_path_factory.mktemp("plans")
    out = {}
    for duration in DURATIONS:
        out[duration] = str(d / f"plan_{duration}.json")
        assert main(["plan", _profile(d, duration, 8000), "-o", out[duration]]) == 0
    return out


@pytest.fixture
def host_verify(monkeypatch):
    """verify without the Cortex-M4 build and the QEMU run (their own tests cover them):
    every host check, through gcc, on what the build wrote."""
    host = tuple(c for c in verify.CHECKS if c not in (verify._cortex_m4, verify._on_target))
    monkeypatch.setattr(verify, "CHECKS", host)


@pytest.mark.parametrize(
    "ctype,rate,duration", list(itertools.product(TYPES, RATES, DURATIONS)), ids=str
)
def test_auto_builds_and_verifies_or_is_refused_at_load(
    plans, host_verify, tmp_path, capsys, ctype, rate, duration
):
    prof = _profile(tmp_path, duration, rate, f"{{type: {ctype}, lsb: auto}}")
    ticks = round(duration * rate)
    refused = THETA_ZOH_C / ticks**2 > THETA_TOLERANCE
    assert refused == (ticks < 317)  # 100, 200 and 300 ticks: the theta(T) estimate
    out = tmp_path / "b"
    capsys.readouterr()
    code = main(["compile", plans[duration], "--profile", prof, "-o", str(out)])
    err = capsys.readouterr().err
    if refused:
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
        assert f"{os.path.basename(prof)}:" in err and "firmware.rate_hz:" in err, err
        need = int(re.search(r"use rate_hz: (\d+) or more", err).group(1))
        assert need > rate and math.isclose(need * duration, round(need * duration))
        with pytest.raises(ProfileError):
            load_profile(prof)  # at load, not at compile
        load_profile(_profile(tmp_path, duration, need, f"{{type: {ctype}, lsb: auto}}"))
        assert not out.exists()
        return
    assert code == 0, err
    assert main(["verify", str(out), "--plan", plans[duration]]) == 0
    text = capsys.readouterr().out
    assert "FAIL" not in text and "PASS  theta(T), zero-order-hold re-simulation" in text
    man = read_build(out)
    for axis in ("psi", "l"):
        a = man.axes[axis]
        assert a.type == ctype and a.lsb_auto
        assert a.tables[0][0] == 0 and a.tables[0][-1] == 0
        form = man.form_values(0)[axis]
        assert form[0] == 0 and form[-1] == 0  # zero ends, exactly, in both streams


@pytest.mark.parametrize(
    "psi,words",
    [
        ("{type: int16, lsb: 1.0e-9}", "would pass int16; use lsb: auto, int32, or an lsb above"),
        ("{type: int32, lsb: 1.0e-9}", "0.4 LSB per tick (5000 ticks); use lsb: auto, or an lsb"),
    ],
)
def test_a_given_lsb_no_plan_builds_with_is_refused_at_load(tmp_path, capsys, psi, words):
    prof = _profile(tmp_path, 5.0, 1000, psi, "{type: int16, lsb: 1.0e-5}")
    with pytest.raises(ProfileError, match="firmware.axes.psi.lsb: 1e-09 rad/s per LSB"):
        load_profile(prof)
    assert main(["plan", prof, "-o", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "p.json").exists()


def test_a_plan_whose_hold_misses_theta_is_refused_at_compile_naming_the_rate(
    tmp_path, capsys, host_verify
):
    """touchdown_prep's path is a little harder on the zero-order hold than the load's
    estimate (C = 1.2 rad against 1): at 720 Hz (324 ticks) the profile loads, and the
    compile refuses it before verify would, naming a rate that then builds and verifies."""
    from .conftest import PROFILES

    src = open(os.path.join(PROFILES, "touchdown_prep.yaml")).read()
    slow = tmp_path / "slow.yaml"
    slow.write_text(src.replace("rate_hz: 2000", "rate_hz: 720"))
    load_profile(str(slow))
    plan = str(tmp_path / "td.json")
    assert main(["plan", str(slow), "-o", plan]) == 0
    capsys.readouterr()
    assert main(["compile", plan, "--profile", str(slow), "-o", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "firmware.rate_hz: the zero-order hold at 720 Hz" in err
    need = int(re.search(r"use rate_hz: (\d+) or more", err).group(1))
    assert not (tmp_path / "b").exists() and need > 720
    fixed = tmp_path / "fixed.yaml"
    fixed.write_text(src.replace("rate_hz: 2000", f"rate_hz: {need}"))
    assert main(["compile", plan, "--profile", str(fixed), "-o", str(tmp_path / "b")]) == 0
    assert main(["verify", str(tmp_path / "b"), "--plan", plan]) == 0


@pytest.mark.parametrize("ctype", TYPES)
def test_the_one_second_library_builds_with_lsb_auto(tmp_path, capsys, host_verify, ctype):
    """library_example flown in 1 s over a 3 x 3 grid: int16 auto failed verify (psi(T)
    off by 1.17e-5, the coefficient form's sum unmatched), int32 auto was refused at
    compile; both build and verify now, with every entry's ends exactly zero."""
    from .conftest import PROFILES

    text = open(os.path.join(PROFILES, "library_example.yaml")).read()
    for old, new in (
        ("duration: 5.0", "duration: 1.0"),
        ("steps: 40}", "steps: 3}"),
        ("steps: 25}", "steps: 3}"),
        ("type: int16, lsb: auto}     # one", f"type: {ctype}, lsb: auto}}     # one"),
        ("type: int16, lsb: auto}     # that", f"type: {ctype}, lsb: auto}}     # that"),
    ):
        assert old in text, old
        text = text.replace(old, new)
    prof = tmp_path / "lib1s.yaml"
    prof.write_text(text)
    out = tmp_path / "b"
    assert main(["library", str(prof), "-o", str(out)]) == 0, capsys.readouterr().err
    assert "FAIL" not in capsys.readouterr().out
    man = read_build(out)
    assert man.count == 9 and all(man.axes[a].type == ctype for a in ("psi", "l"))
    for i in range(9):
        for axis, form in man.form_values(i).items():
            assert form[0] == 0 and form[-1] == 0, (i, axis)
