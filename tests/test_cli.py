import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hopper_fw.cli import main
from hopper_fw.planner.paper import PAPER_GOAL, published_result
from hopper_fw.planner.planfile import read_plan

from .conftest import PROFILES, ROOT, SINGLE_PROFILES

PAPER = os.path.join(PROFILES, "paper_example.yaml")
GOOD = open(PAPER).read()


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "hopper_fw.cli", *args], capture_output=True, text=True, cwd=ROOT
    )


def _edit(old, new):
    assert old in GOOD, old
    return GOOD.replace(old, new)


# (profile text, words the one-line message must contain)
BROKEN = [
    ("name: [unclosed\n", ["YAML syntax error", ":1:"]),
    (_edit("robot: {", "robot: {colour: red, "), ["robot.colour", "unknown key"]),
    (_edit("duration: 5.0", "duraton: 5.0"), ["maneuver.duraton", "did you mean 'duration'"]),
    (_edit("body_inertia: 16.66", "body_inertia: 0"), ["robot.body_inertia", "> 0"]),
    (_edit("leg_mass: 10.0", "leg_mass: -1"), ["robot.leg_mass", "> 0"]),
    (_edit("duration: 5.0", "duration: -5"), ["maneuver.duration", "> 0"]),
    (_edit("duration: 5.0", "duration: .nan"), ["maneuver.duration", "finite"]),
    (_edit("duration: 5.0", "duration: five"), ["maneuver.duration", "number"]),
    (_edit("degree: 5,", "degree: 6,"), ["parametrization.degree", "segments"]),
    (_edit("degree: 5,", "degree: 12,"), ["parametrization.degree"]),
    (_edit("name: paper_example", "name: Paper-Example"), ["name", "C identifier"]),
    (_edit("psi: -45 deg", "psi: -45 grad"), ["maneuver.goal.psi", "unit"]),
    (_edit("method: refined", "method: refind"), ["planner.method", "did you mean 'refined'"]),
    (_edit("particles: 15", "particles: 1"), ["planner.pso.particles"]),
    (_edit("particles: 15", "particles: 15.5"), ["planner.pso.particles", "whole number"]),
    (_edit("bounds: [-1.0, 1.0]", "bounds: [1.0, -1.0]"), ["planner.pso.bounds"]),
    (_edit("inertia: [0.9, 0.4]", "inertia: 0.9"), ["planner.pso.inertia", "two numbers"]),
    (_edit("smooth_ends: false", "smooth_ends: maybe"), ["smooth_ends", "true or false"]),
    (_edit("l_range: null", "l_range: [0.3, 0.1]"), ["limits.l_range"]),
    (_edit("l_range: null", "l_range: [0.1, 0.3]"), ["l_range", "start.l"]),
    (_edit("psi_rate: null", "psi_rate: -1"), ["limits.psi_rate", "> 0"]),
    (_edit("penalty: 1.0e4", "penalty: 0"), ["planner.penalty", "> 0"]),
    (_edit("  goal:  {psi: -45 deg, l: 0.25, theta: 15 deg}\n", ""), ["maneuver.goal", "missing"]),
    (
        _edit("start: {psi: 0, l: 0, theta: 0}", "start: {psi: 0, l: -0.6, theta: 0}"),
        ["start.l", "l + d"],
    ),
    (_edit("name: paper_example", "name: stdint"), ["name", "shadow", "<stdint.h>"]),
    (_edit("name: paper_example", "name: " + "n" * 60), ["name", "at most 48"]),
    (
        _edit("description: Yang", 'description: "ok */ #define X 1 /* ok"\n#'),
        ["description", "'*/' cannot stand in a C comment"],
    ),
    (_edit("description: Yang", 'description: "two\\nlines"\n#'), ["description", "printable"]),
    (_edit("description: Yang", 'description: "what??/"\n#'), ["description", "'??'"]),
    (_edit("rate_hz: 1000", "rate_hz: 01000"), ["firmware.rate_hz", "YAML 1.1 and 1.2"]),
    (_edit("duration: 5.0", "duration: 1:30"), ["maneuver.duration", "sexagesimal"]),
    (_edit("rate_hz: 1000", "rate_hz: 1_000"), ["firmware.rate_hz", "plain decimal"]),
    (_edit("psi: -45 deg", 'psi: "--45 deg"'), ["maneuver.goal.psi", "expected a number"]),
    (_edit("smooth_ends: false", "smooth_ends: no"), ["smooth_ends", "only in YAML 1.1"]),
    ("name: x\nrobot: " + "[" * 5000, ["nested too deeply"]),
    (
        _edit("{node: 1, gear_ratio: 10.0}", "{node: 1, gear_ratio: 1.0e300}"),
        ["bus.axes.psi.gear_ratio", "1e+06"],
    ),
    (_edit("lsb: 1.0e-4}", "lsb: 1.0e300}"), ["firmware.axes.psi.lsb", "float32"]),
    (_edit("body_inertia: 16.66", "body_inertia: 1.0e-300"), ["robot.body_inertia", "1e-06"]),
    (_edit("duration: 5.0", "duration: 1.0e-300"), ["maneuver.duration", "0.001"]),
    (_edit("bounds: [-1.0, 1.0]", "bounds: [-1.0e308, 1.0e308]"), ["planner.pso.bounds"]),
    (_edit("duration: 5.0", "duration: 1.0e6"), ["firmware.rate_hz", "1000000 a build"]),
    (_edit("rate_hz: 1000", "rate_hz: 1000000"), ["firmware.rate_hz", "ticks, more than"]),
    ("", ["empty"]),
    ("- just\n- a list\n", ["mapping"]),
]


@pytest.mark.parametrize("text,words", BROKEN, ids=[str(i) for i in range(len(BROKEN))])
def test_broken_profile_gives_exit_2_and_one_line(tmp_path, capsys, text, words):
    prof = tmp_path / "broken.yaml"
    prof.write_text(text)
    out = tmp_path / "plan.json"
    assert main(["plan", str(prof), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [prof]


def test_broken_profile_through_the_real_process(tmp_path):
    prof = tmp_path / "p.yaml"
    prof.write_text(BROKEN[2][0])
    r = run_cli("plan", str(prof), "-o", str(tmp_path / "x.json"))
    assert r.returncode == 2
    assert r.stderr.startswith("hopper-fw plan: error: ") and r.stderr.count("\n") == 1
    assert f"{prof}:" in r.stderr  # file and line
    r = run_cli("plan", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "cannot read" in r.stderr


def test_plan_command_writes_a_valid_plan(tmp_path):
    out = tmp_path / "plan.json"
    r = run_cli("plan", PAPER, "-o", str(out))
    assert r.returncode == 0, r.stderr
    for word in ("energy", "terminal error", "peak |u|", "l range", "ms"):
        assert word in r.stdout
    assert r.stderr == ""  # no progress bar when stderr is not a terminal
    plan = read_plan(out).entry
    doc = json.loads(out.read_text())
    assert doc["format"] == "hopper-plan/1" and doc["name"] == "paper_example"
    assert doc["controls"]["psi"]["poly_tau"][0] == 0.0
    sim = plan.trajectory.simulate()
    assert np.max(np.abs(sim.y[:, -1] - PAPER_GOAL.as_array())) <= 1e-9
    # identical input, identical bytes
    out2 = tmp_path / "plan2.json"
    assert run_cli("plan", PAPER, "-o", str(out2)).returncode == 0
    assert out.read_bytes() == out2.read_bytes()


def test_overrides_and_paper_method(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert main(["plan", PAPER, "-o", str(out), "--method", "paper", "--seed", "3"]) == 0
    doc = json.loads(out.read_text())
    assert doc["planner"]["method"] == "paper" and doc["planner"]["pso"]["seed"] == 3
    assert doc["result"]["terminal_error"] > 1e-6


def test_unwritable_output_is_bad_input_and_leaves_nothing(tmp_path, capsys):
    assert main(["plan", PAPER, "-o", str(tmp_path / "no" / "such" / "dir.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_planning_failure_is_exit_3(tmp_path, capsys):
    prof = tmp_path / "tight.yaml"
    prof.write_text(
        _edit("psi_rate: null", "psi_rate: 0.05").replace("iterations: 600", "iterations: 50")
    )
    out = tmp_path / "plan.json"
    assert main(["plan", str(prof), "-o", str(out)]) == 3
    err = capsys.readouterr().err
    assert "closest" in err and "binding there: psi_rate" in err and err.count("\n") == 1
    assert "reachable, as found, with duration" in err
    assert not out.exists()


def test_plot(tmp_path, capsys):
    out = tmp_path / "plan.json"
    assert main(["plan", PAPER, "-o", str(out)]) == 0
    png = tmp_path / "plan.png"
    assert main(["plot", str(out), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("profile", SINGLE_PROFILES)
def test_every_shipped_profile_plans(tmp_path, profile):
    out = tmp_path / "plan.json"
    assert main(["plan", os.path.join(PROFILES, profile), "-o", str(out)]) == 0
    plan = read_plan(out).entry
    sim = plan.trajectory.simulate()
    assert np.max(np.abs(sim.y[:, -1] - plan.maneuver.goal.as_array())) <= 1e-9
    doc = json.loads(out.read_text())
    limits = plan.maneuver.limits
    if limits.psi_rate:
        assert doc["result"]["peak_rate"]["psi"] <= limits.psi_rate


def test_published_coefficients_miss_the_goal():
    r = published_result()
    # simulated under the stated model, the printed quintics end here
    assert np.allclose(r["final"], [-0.7733, 0.1398, 0.1421], atol=5e-4)
    assert r["u_end"][1] == pytest.approx(-0.1245, abs=5e-4)  # u2(T) is not zero
    assert np.max(np.abs(r["goal_error"])) > 0.1


def test_plot_without_matplotlib_says_how_to_install(tmp_path, capsys, monkeypatch):
    out = tmp_path / "plan.json"
    assert main(["plan", PAPER, "-o", str(out)]) == 0
    capsys.readouterr()
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.delitem(sys.modules, "hopper_fw.plot", raising=False)
    assert main(["plot", str(out), "-o", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'hopper-fw[plot]'" in err
    assert not (tmp_path / "p.png").exists()


def test_progress_bar_only_on_a_terminal(tmp_path):
    import pty

    out = tmp_path / "plan.json"
    pid, fd = pty.fork()
    if pid == 0:  # child: stderr is the pseudo-terminal
        os.chdir(ROOT)
        os.execv(
            sys.executable, [sys.executable, "-m", "hopper_fw.cli", "plan", PAPER, "-o", str(out)]
        )
    chunks = []
    while True:
        try:
            data = os.read(fd, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    _, status = os.waitpid(pid, 0)
    text = b"".join(chunks).decode(errors="replace")
    assert os.waitstatus_to_exitcode(status) == 0
    assert "swarm [" in text and "100%" in text and "energy" in text


@pytest.mark.parametrize(
    "old,new,key",
    [
        ("particles: 15", "particles: 1", "planner.pso.particles"),
        ("l_range: null", "l_range: [0.1, 0.3]", "limits.l_range"),
        (
            "start: {psi: 0, l: 0, theta: 0}",
            "start: {psi: 0, l: -0.6, theta: 0}",
            "maneuver.start.l",
        ),
        ("rate_hz: 1000", "rate_hz: 0", "firmware.rate_hz"),
        ("{node: 2, lead: 0.01}", "{node: 99, lead: 0.01}", "bus.axes.l.node"),
        ("duration: 5.0", "duration: -5", "maneuver.duration"),
    ],
)
def test_a_dataclass_error_points_at_the_line_of_its_key(old, new, key):
    # the key travels with the error (InputError.key), not parsed out of its text
    from hopper_fw.errors import ProfileError
    from hopper_fw.profile import parse_profile

    text = _edit(old, new)
    line = next(i + 1 for i, ln in enumerate(text.splitlines()) if new in ln)
    with pytest.raises(ProfileError) as info:
        parse_profile(text, "p.yaml")
    assert str(info.value).startswith(f"p.yaml:{line}: {key}: "), str(info.value)


def test_the_profile_hash_is_of_the_file_bytes():
    import hashlib

    from hopper_fw.profile import load_profile

    profile = load_profile(PAPER)
    assert profile.sha256 == hashlib.sha256(open(PAPER, "rb").read()).hexdigest()


# --- hostile outputs and inputs (issue 10) --------------------------------------------


def _one_line_exit_2(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_outputs_that_are_not_regular_files_or_are_the_input_are_refused(tmp_path, capsys):
    prof = tmp_path / "p.yaml"
    prof.write_bytes(open(PAPER, "rb").read())
    before = prof.read_bytes()
    err = _one_line_exit_2(capsys, ["plan", str(prof), "-o", str(prof)])
    assert "it is the input" in err and prof.read_bytes() == before
    fifo = tmp_path / "out.json"
    os.mkfifo(fifo)
    err = _one_line_exit_2(capsys, ["plan", str(prof), "-o", str(fifo)])
    assert "not a regular file" in err and stat_is_fifo(fifo)
    err = _one_line_exit_2(capsys, ["dbc", "--profile", str(prof), "-o", str(fifo)])
    assert "not a regular file" in err and stat_is_fifo(fifo)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json", "p.yaml"]


def stat_is_fifo(path) -> bool:
    import stat

    return stat.S_ISFIFO(os.stat(path).st_mode)


def test_inputs_that_are_not_regular_files_are_refused_without_waiting(tmp_path):
    fifo = tmp_path / "p.yaml"
    os.mkfifo(fifo)  # reading it would block forever
    r = subprocess.run(
        [sys.executable, "-m", "hopper_fw.cli", "plan", str(fifo), "-o", str(tmp_path / "x.json")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "not a regular file" in r.stderr
    assert r.stderr.count("\n") == 1


def test_a_fifo_in_a_build_directory_does_not_hang_verify(golden_build, tmp_path):
    import shutil

    d = tmp_path / "b"
    shutil.copytree(golden_build, d)
    os.mkfifo(d / "stray.json")
    r = subprocess.run(
        [sys.executable, "-m", "hopper_fw.cli", "verify", str(d)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr


def test_the_log_format_is_candump_whatever_the_suffix(golden_build, tmp_path, capsys):
    log = tmp_path / "run.csv"
    argv = ["stream", str(golden_build), "--profile", PAPER, "--dry-run", "--log", str(log)]
    assert main(argv) == 0
    first = log.read_text().splitlines()[0]
    assert first.startswith("(") and "#" in first and "," not in first, first  # candump -L
    capsys.readouterr()
    csv = tmp_path / "run2.csv"
    assert main(argv[:-1] + [str(csv), "--log-format", "csv"]) == 0
    assert "," in csv.read_text().splitlines()[0]
    err = _one_line_exit_2(capsys, argv[:-1] + [str(tmp_path / "no" / "dir.log")])
    assert "cannot write the log" in err


def test_header_only_into_a_build_removes_its_stale_source(golden_build, tmp_path, capsys):
    import shutil

    from .conftest import GOLDEN_PLAN

    d = tmp_path / "b"
    shutil.copytree(golden_build, d)
    assert (d / "paper_example.c").exists()
    argv = ["compile", GOLDEN_PLAN, "--profile", PAPER, "-o", str(d), "--header-only"]
    assert main(argv) == 0
    assert not (d / "paper_example.c").exists()
    assert main(["verify", str(d)]) == 0


@pytest.mark.parametrize(
    "old,new,field",
    [
        ("body_inertia: 16.66", "body_inertia: 17.0", "robot.body_inertia"),
        ("goal:  {psi: -45 deg", "goal:  {psi: -40 deg", "goal.psi"),
        ("limits: {psi_rate: null", "limits: {psi_rate: 5.0", "limits.psi_rate"),
    ],
)
def test_compile_refuses_a_plan_from_another_version_of_the_profile(
    tmp_path, capsys, old, new, field
):
    from .conftest import GOLDEN_PLAN

    prof = tmp_path / "p.yaml"
    prof.write_text(_edit(old, new))
    out = tmp_path / "b"
    err = _one_line_exit_2(capsys, ["compile", GOLDEN_PLAN, "--profile", str(prof), "-o", str(out)])
    assert "not planned from" in err and field in err, err
    assert not out.exists()


@pytest.mark.parametrize(
    "old,new,field",
    [
        ("lsb: 1.0e-4}", "lsb: 2.0e-4}", "firmware.psi.lsb"),
        ("rate_hz: 1000", "rate_hz: 500", "firmware.rate_hz"),
        ("leg_mass: 10.0", "leg_mass: 11.0", "robot.leg_mass"),
    ],
)
def test_dbc_and_stream_refuse_a_build_from_another_version_of_the_profile(
    golden_build, tmp_path, capsys, old, new, field
):
    prof = tmp_path / "p.yaml"
    prof.write_text(_edit(old, new))
    dbc = tmp_path / "x.dbc"
    err = _one_line_exit_2(
        capsys, ["dbc", "--profile", str(prof), "--build", str(golden_build), "-o", str(dbc)]
    )
    assert "not built from" in err and field in err, err
    log = tmp_path / "x.log"
    err = _one_line_exit_2(
        capsys,
        ["stream", str(golden_build), "--profile", str(prof), "--dry-run", "--log", str(log)],
    )
    assert "not built from" in err and field in err, err
    assert not dbc.exists() and not log.exists()


@pytest.mark.parametrize(
    "argv,words",
    [
        (["verify", "{build}", "--theta-tol", "nan"], "--theta-tol"),
        (["verify", "{build}", "--theta-tol", "-1"], "--theta-tol"),
        (["sim-driver", "--node", "999", "-i", "virtual", "-c", "x"], "--node"),
        (["sim-driver", "--node", "1", "--rate", "nan", "-i", "virtual", "-c", "x"], "--rate"),
        (["sim-driver", "--node", "1", "--rate", "0", "-i", "virtual", "-c", "x"], "--rate"),
        (
            ["sim-driver", "--node", "1", "--heartbeat-period", "0", "-i", "virtual"],
            "--heartbeat-period",
        ),
        (["sim-driver", "--node", "1", "--timeout", "nan", "-i", "virtual"], "--timeout"),
        (["stream", "{build}", "-b", "0", "--dry-run", "--log", "{tmp}/x.log"], "bitrate"),
        (["plan", PAPER, "--seed", "-1"], "--seed"),
        (
            ["stream", "{build}", "--dry-run", "--log", "{tmp}/x.log", "--log-format", "xyz"],
            "--log-format",
        ),
        (
            ["stream", "{build}", "--dry-run", "--log", "{tmp}/x.log", "--late-abort", "inf"],
            "--late-abort",
        ),
    ],
)
def test_bad_options_are_one_line_and_exit_2(golden_build, tmp_path, capsys, argv, words):
    argv = [a.format(build=golden_build, tmp=tmp_path) for a in argv]
    with pytest.raises(SystemExit) as info:  # main's status, argparse's errors included
        raise SystemExit(main(argv))
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err
    assert list(tmp_path.iterdir()) == []


def test_sim_driver_exits_130_on_sigint(tmp_path):
    import signal

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hopper_fw.cli",
            "sim-driver",
            "--node",
            "1",
            "-i",
            "virtual",
            "-c",
            "sigint-test",
            "--timeout",
            "60",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert "running" in proc.stderr.readline()  # its handlers are in place
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def test_a_build_that_fails_verify_leaves_outdir_as_it_was(
    golden_build, tmp_path, capsys, monkeypatch
):
    import shutil

    import hopper_fw.compiler.workflow as compiler

    out = tmp_path / "b"
    shutil.copytree(golden_build, out)
    before = _snapshot(out)
    real = compiler.verify_build

    def failing(*a, **kw):
        report = real(*a, **kw)
        report.add("injected failure", False, "for the test")
        return report

    monkeypatch.setattr(compiler, "verify_build", failing)
    assert main(["build", PAPER, "-o", str(out)]) == 4
    err = capsys.readouterr().err
    assert "left as it was" in err and err.count("\n") == 1
    assert _snapshot(out) == before  # byte for byte, no file added or removed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no staging, no lock left


def test_outdir_with_other_files_or_a_running_build_is_refused(golden_build, tmp_path, capsys):
    import fcntl

    from .conftest import GOLDEN_PLAN

    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "notes.txt").write_text("mine")
    err = _one_line_exit_2(capsys, ["compile", GOLDEN_PLAN, "--profile", PAPER, "-o", str(shared)])
    assert "holds files of no build named 'paper_example'" in err
    assert _snapshot(shared) == {"notes.txt": b"mine"}
    out = tmp_path / "b"
    with open(tmp_path / ".b.lock", "w") as lock:  # another build is running
        fcntl.flock(lock, fcntl.LOCK_EX)
        err = _one_line_exit_2(capsys, ["compile", GOLDEN_PLAN, "--profile", PAPER, "-o", str(out)])
    assert "another build into it is running" in err and not out.exists()


def test_compile_keeps_its_input_plan_in_outdir(tmp_path, capsys):
    import shutil

    from .conftest import GOLDEN_PLAN

    out = tmp_path / "b"
    out.mkdir()
    plan = out / "paper_example.plan.json"
    shutil.copy(GOLDEN_PLAN, plan)
    assert main(["compile", str(plan), "--profile", PAPER, "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "paper_example.c",
        "paper_example.h",
        "paper_example.json",
        "paper_example.plan.json",
    ]
    assert plan.read_bytes() == open(GOLDEN_PLAN, "rb").read()


def test_verify_and_stream_see_a_source_edited_after_the_build(golden_build, tmp_path, capsys):
    import shutil

    d = tmp_path / "b"
    shutil.copytree(golden_build, d)
    h = d / "paper_example.h"
    h.write_text(h.read_text().replace("DO NOT EDIT", "EDITED ANYWAY"))  # still compiles
    assert main(["verify", str(d)]) == 4
    out = capsys.readouterr()
    assert "FAIL  sources match the manifest's hashes" in out.out, out.out
    assert "paper_example.h" in out.out
    log = tmp_path / "x.log"
    assert main(["stream", str(d), "--profile", PAPER, "--dry-run", "--log", str(log)]) == 4
    err = capsys.readouterr().err
    assert "files changed since it was made (paper_example.h)" in err and err.count("\n") == 1
    assert not log.exists()


def test_stream_plays_only_a_verified_build_and_verify_records_it(compiled_build, tmp_path, capsys):
    import json
    import shutil

    from hopper_fw.compiler.manifest import dumps_manifest

    d = tmp_path / "b"
    shutil.copytree(compiled_build, d)
    manifest = d / "paper_example.json"
    log = tmp_path / "x.log"
    stream = ["stream", str(d), "--profile", PAPER, "--dry-run", "--log", str(log)]
    err = _one_line_exit_2(capsys, stream)
    assert "never verified" in err and "hopper-fw verify" in err and not log.exists()

    before = manifest.read_bytes()
    assert main(["verify", str(d), "--no-record"]) == 0  # checks only
    assert manifest.read_bytes() == before
    assert main(["verify", str(d)]) == 0
    assert "verification recorded in" in capsys.readouterr().out
    record = json.loads(manifest.read_text())["verification"]
    assert record["checks"][0] == "sources match the manifest's hashes"
    assert record["compiler"].startswith("gcc") and record["theta_tolerance"] == 1e-5
    assert json.loads(before)["verification"] is None
    recorded = manifest.read_bytes()
    assert main(["verify", str(d)]) == 0  # verifying again records the same bytes
    assert manifest.read_bytes() == recorded
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]  # no lock file left
    assert main(stream) == 0 and log.exists()
    log.unlink()

    # a manifest changed and re-signed keeps a record that is not for its contents
    doc = json.loads(recorded)
    doc["description"] = "changed after verify"
    manifest.write_text(dumps_manifest(doc))
    assert main(stream) == 4
    err = capsys.readouterr().err
    assert "verification record is for other contents" in err and err.count("\n") == 1
    assert not log.exists()


def test_a_failed_verify_records_nothing(golden_build, tmp_path, capsys):
    import shutil

    d = tmp_path / "b"
    shutil.copytree(golden_build, d)
    (d / "paper_example.json").write_bytes(
        (d / "paper_example.json").read_bytes().replace(b'"verification": {', b'"verification":{')
    )
    before = _snapshot(d)
    assert main(["verify", str(d), "--theta-tol", "1e-300"]) == 4
    assert "theta(T)" in capsys.readouterr().err
    assert _snapshot(d) == before
