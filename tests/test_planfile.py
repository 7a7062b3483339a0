import json

import pytest

from hopper_fw.cli import main
from hopper_fw.errors import PlanFileError
from hopper_fw.fileio import content_checksum
from hopper_fw.planner.planfile import FORMAT, dumps_plan, loads_plan


@pytest.fixture(scope="module")
def text(paper_plan):
    return dumps_plan(paper_plan, "paper_example", "abc")


def test_round_trip_is_exact(text, paper_plan):
    plan = loads_plan(text)
    entry = plan.entry
    assert entry.psi_poly == paper_plan.trajectory.psi_poly
    assert entry.l_poly == paper_plan.trajectory.l_poly
    assert entry.energy == paper_plan.energy
    assert plan.provenance["profile_sha256"] == "abc"
    assert "time" not in text.lower().replace("timestamp", "")


def _resign(doc):
    doc["checksum"] = content_checksum(doc)
    return json.dumps(doc)


def _damage(text, how):
    doc = json.loads(text)
    if how == "truncated":
        return text[: len(text) // 2]
    if how == "format":
        doc["format"] = "hopper-plan/2"
        return _resign(doc)
    if how == "nan":
        return _resign(doc).replace('"duration": 5.0', '"duration": NaN')
    if how == "end_nonzero":
        doc["controls"]["l"]["poly_tau"][3] += 1e-6
        return _resign(doc)
    if how == "start_nonzero":
        doc["controls"]["psi"]["poly_tau"][0] = 1e-300
        return _resign(doc)
    if how == "edited":
        doc["goal"]["theta"] = 0.3
        return json.dumps(doc)
    if how == "missing":
        del doc["controls"]["psi"]
        return _resign(doc)
    if how == "type":
        doc["model"]["leg_mass"] = "ten"
        return _resign(doc)
    if how == "not_object":
        return "[1, 2, 3]"
    raise AssertionError(how)


@pytest.mark.parametrize(
    "how,words",
    [
        ("truncated", "not valid JSON"),
        ("format", FORMAT),
        ("nan", "duration"),
        ("end_nonzero", "not exactly zero"),
        ("start_nonzero", "u(0)"),
        ("edited", "checksum"),
        ("missing", "controls.psi"),
        ("type", "model.leg_mass"),
        ("not_object", "JSON object"),
    ],
)
def test_damaged_plan_is_rejected(tmp_path, capsys, text, how, words):
    bad = _damage(text, how)
    with pytest.raises(PlanFileError, match=None) as info:
        loads_plan(bad, "x.json")
    assert words in str(info.value)
    p = tmp_path / "bad.json"
    p.write_text(bad)
    assert main(["plot", str(p), "-o", str(tmp_path / "o.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err
    assert not (tmp_path / "o.png").exists()
