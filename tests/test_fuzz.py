"""Hostile files through the CLI, in-process: only the documented statuses, one line, no
traceback (issue 10).  Derandomised: the same examples every run (a counterexample is a
bug to fix, and CI must not depend on luck)."""

import json
import math
import shutil
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopper_fw.cli import main
from hopper_fw.compiler.manifest import verification_subject
from hopper_fw.fileio import content_checksum

from .conftest import GOLDEN_PLAN, PAPER_PROFILE

STATUSES = {0, 2, 3, 4, 5}

HOSTILE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(
        [
            0,
            -1,
            1e-300,
            1e300,
            -1e308,
            2**63,
            2**40,
            "",
            "auto",
            "nan",
            "1e999",
            "-45 deg",
            "pi/0",
            "--1",
            "0x10",
            "é",
            "*/",
            [],
            {},
            [1, 2, 3],
            {"x": 1},
            [[[[]]]],
        ]
    ),
    st.text(max_size=20),
)

FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _leaves(node, path=()):
    """(path, value) of every scalar in a JSON-like tree."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))
    else:
        yield path, node


def _set(tree, path, value):
    node = tree
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _run(argv, capsys):
    status = main(argv)
    out = capsys.readouterr()
    assert status in STATUSES, (status, out.err)
    assert "Traceback" not in out.err
    lines = out.err.splitlines()
    if status == 3 and len(lines) > 1:  # a library's points not planned: their table first
        assert "grid points could not be planned:" in lines[0], out.err
        lines = lines[-1:]
    if status != 0:
        assert len(lines) == 1 and out.err.endswith("\n"), out.err
    return status


PROFILE = yaml.safe_load(open(PAPER_PROFILE))
# every protocol's settings are there to be mutated too
PROFILE["bus"]["odrive"] = {"input_mode": "vel_ramp", "vel_ramp_rate": 50.0}
PROFILE["bus"]["cia402"] = {"mode": "csv", "tpdo_every": 10, "heartbeat_ms": 100}
PROFILE["bus"]["axes"]["psi"].update(increments_per_rev=4096, velocity_unit="inc/s")
PROFILE_LEAVES = [p for p, _ in _leaves(PROFILE)]


@FUZZ
@given(st.sampled_from(PROFILE_LEAVES), HOSTILE, st.sampled_from(["hopper", "odrive", "cia402"]))
def test_a_mutated_profile_gets_a_status_and_one_line(tmp_path, capsys, path, value, protocol):
    doc = json.loads(json.dumps(PROFILE))
    doc["bus"]["protocol"] = protocol
    _set(doc, path, value)
    prof = tmp_path / "p.yaml"
    prof.write_text(yaml.safe_dump(doc, allow_unicode=True))
    _run(["dbc", "--profile", str(prof), "-o", str(tmp_path / "x.dbc")], capsys)
    out = tmp_path / "b"
    status = _run(["compile", GOLDEN_PLAN, "--profile", str(prof), "-o", str(out)], capsys)
    assert status != 0 or (out / "paper_example.json").exists()


QUICK = json.loads(json.dumps(PROFILE))
QUICK["planner"]["pso"].update(particles=6, iterations=40)  # the swarm is not under test


@FUZZ
@given(st.sampled_from(PROFILE_LEAVES), HOSTILE)
def test_a_mutated_profile_plans_or_gets_a_status_and_one_line(tmp_path, capsys, path, value):
    doc = json.loads(json.dumps(QUICK))
    _set(doc, path, value)
    here = Path(tempfile.mkdtemp(dir=tmp_path))  # tmp_path is shared by the examples
    prof = here / "p.yaml"
    prof.write_text(yaml.safe_dump(doc, allow_unicode=True))
    out = here / "plan.json"
    status = _run(["plan", str(prof), "-o", str(out)], capsys)
    assert out.exists() == (status == 0)  # a plan, or nothing at all


QUICK_TEXT = yaml.safe_dump(QUICK, allow_unicode=True, sort_keys=False)

SPLICES = st.one_of(
    st.binary(min_size=1, max_size=8),
    st.sampled_from(
        [
            b"\x00",
            b"\xff\xfe",
            b"\xef\xbb\xbf",
            b"\t",
            b"\r",
            b": ",
            b"- ",
            b"{",
            b"&a",
            b"*a",
            b"!!python/object:os.system",
            b"9" * 400,
            b"[" * 5000,
            b"\xe2\x80\xa8",
        ]
    ),
)


@FUZZ
@given(
    st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "utf-32", "latin-1"]),
    st.integers(min_value=0, max_value=len(QUICK_TEXT.encode())),
    SPLICES,
)
def test_a_profile_re_encoded_or_with_bytes_spliced_in_gets_a_status_and_one_line(
    tmp_path, capsys, encoding, at, splice
):
    data = QUICK_TEXT.encode(encoding, errors="replace")
    at = min(at, len(data))
    data = data[:at] + splice + data[at:]
    here = Path(tempfile.mkdtemp(dir=tmp_path))
    prof = here / "p.yaml"
    prof.write_bytes(data)
    out = here / "plan.json"
    status = _run(["plan", str(prof), "-o", str(out)], capsys)
    assert out.exists() == (status == 0)


PLAN = json.load(open(GOLDEN_PLAN))
PLAN_LEAVES = [p for p, _ in _leaves(PLAN) if p[0] != "checksum"]


@FUZZ
@given(st.sampled_from(PLAN_LEAVES), HOSTILE)
def test_a_mutated_re_signed_plan_gets_a_status_and_one_line(tmp_path, capsys, path, value):
    doc = json.loads(json.dumps(PLAN))
    _set(doc, path, value)
    try:
        doc["checksum"] = content_checksum(doc)  # re-signed: past the checksum, into the fields
    except ValueError:  # NaN or infinity: not valid JSON, so it cannot be re-signed
        return
    plan = tmp_path / "p.json"
    plan.write_text(json.dumps(doc, allow_nan=False))
    out = tmp_path / "b"
    _run(["compile", str(plan), "--profile", PAPER_PROFILE, "-o", str(out)], capsys)


@pytest.fixture(scope="module")
def golden_manifest(golden_build):
    name = next(p for p in golden_build.iterdir() if p.name == "paper_example.json")
    doc = json.load(open(name))
    leaves = [
        p
        for p, _ in _leaves(doc)
        if p[0] not in ("checksum",)
        and not (p[0] == "axes" and p[2:3] == ("table",) and p[3] not in (0, 1, 5000))
    ]
    return doc, leaves


@FUZZ
@given(st.data(), HOSTILE)
def test_a_mutated_re_signed_manifest_gets_a_status_and_one_line(
    golden_build, golden_manifest, tmp_path, capsys, data, value
):
    doc, leaves = golden_manifest
    path = data.draw(st.sampled_from(leaves))
    doc = json.loads(json.dumps(doc))
    _set(doc, path, value)
    if isinstance(value, float) and not math.isfinite(value):
        return
    if isinstance(doc.get("verification"), dict):  # forged, so the streamer reads it
        doc["verification"]["subject"] = verification_subject(doc)
    doc["checksum"] = content_checksum(doc)
    d = tmp_path / "b"
    shutil.copytree(golden_build, d, dirs_exist_ok=True)
    (d / "paper_example.json").write_text(json.dumps(doc))
    _run(
        [
            "stream",
            str(d),
            "--profile",
            PAPER_PROFILE,
            "--dry-run",
            "--log",
            str(tmp_path / "x.log"),
        ],
        capsys,
    )


LIBRARY = yaml.safe_load(open(Path(__file__).parent / "data" / "small_library.yaml"))
LIBRARY["planner"]["pso"].update(particles=6, iterations=40)  # the swarm is not under test
LIBRARY_PLAN = Path(__file__).parent / "golden_lib" / "small_lib.plan.json"
LIBRARY_LEAVES = [p for p, _ in _leaves(LIBRARY)]


@FUZZ
@given(st.sampled_from(LIBRARY_LEAVES), HOSTILE)
def test_a_mutated_library_profile_gets_a_status_and_one_line(capsys, path, value):
    """Issue 12's library section among the leaves: plan (a batch of up to 6 maneuvers),
    and compile of the committed library plan against the mutated profile."""
    doc = json.loads(json.dumps(LIBRARY))
    _set(doc, path, value)
    with tempfile.TemporaryDirectory() as tmp:  # a fresh directory per example
        prof = Path(tmp) / "lib.yaml"
        prof.write_text(yaml.safe_dump(doc, allow_unicode=True))
        out = Path(tmp) / "b"
        status = _run(
            ["compile", str(LIBRARY_PLAN), "--profile", str(prof), "-o", str(out)], capsys
        )
        assert status != 0 or (out / "small_lib.json").exists()
        plan = Path(tmp) / "lib.plan.json"
        status = _run(["plan", str(prof), "-o", str(plan)], capsys)
        assert (status == 0) == plan.exists()
