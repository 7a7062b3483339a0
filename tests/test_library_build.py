"""Maneuver libraries end to end: batched planning, the C module, verify (host and QEMU),
the firmware example, gaps, storage as tables, and a duration axis."""

import itertools
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hopper_fw.cli import main
from hopper_fw.compiler.manifest import read_build
from hopper_fw.planner.planfile import read_plan

from .conftest import LIBRARY_PROFILE, ROOT

SMALL = os.path.join(ROOT, "tests", "data", "small_library.yaml")
GOLDEN_LIB = os.path.join(ROOT, "tests", "golden_lib")
BLEND_CHECKS = (
    "blend: C equals the mirror, ends exactly zero",
    "blend: within 1 LSB of the weighted corners",
    "blend: theta(T) within the stated bound",
)
"""verify's checks of a library's blend."""


def require(*tools: str) -> None:
    """Skips without ``tools``, except in CI (HOPPER_REQUIRE_QEMU=1, set by .ci/run, where
    tools/test has installed them): there a missing tool fails the test."""
    missing = [t for t in tools if shutil.which(t) is None]
    if not missing:
        return
    if os.environ.get("HOPPER_REQUIRE_QEMU") == "1":
        pytest.fail(f"HOPPER_REQUIRE_QEMU=1 but {', '.join(missing)} is missing")
    pytest.skip(f"{', '.join(missing)} not installed (tools/test installs it as root)")


def require_qemu():
    require("qemu-system-arm", "arm-none-eabi-gcc")


def _variant(tmp_path, replace: dict, name: str = "lib.yaml") -> str:
    text = open(SMALL).read()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def example_build(tmp_path_factory):
    """profiles/library_example.yaml built once: 1000 maneuvers, verified and recorded."""
    out = tmp_path_factory.mktemp("example") / "lib"
    assert main(["library", LIBRARY_PROFILE, "-o", str(out)]) == 0
    return out


def test_the_example_library_builds_verifies_and_fits_the_flash_target(example_build):
    man = read_build(example_build)
    assert man.is_library and man.count == 1000
    assert len(man.planned) == 1000 and man.document["unreachable"] == []
    record = man.document["verification"]
    assert record is not None and record["compiler"]
    flash = record["flash"]
    assert flash["per_maneuver"] <= 128 and flash["total"] <= 160 * 1024
    assert flash["psi_data"] + flash["l_data"] == 1000 * flash["per_maneuver"]
    for name in (
        "psi: within 1 LSB of the plan",
        "l: ends exactly zero",
        "theta(T), zero-order-hold re-simulation",
        "index_of: every grid point finds itself",
    ):
        assert name in record["checks"]
    lib = read_plan(example_build / "hop_library.plan.json")
    assert max(abs(e.maneuver.goal.theta) for e in lib.planned) > 0.4  # the grid is covered
    if shutil.which("qemu-system-arm") or os.environ.get("HOPPER_REQUIRE_QEMU") == "1":
        assert "runs on an emulated Cortex-M4 (mps2-an386)" in record["checks"]
        assert 50 < record["target"]["instructions_per_vel_at"] < 2000


def test_the_blend_bound_is_measured_and_stated(example_build):
    man = read_build(example_build)
    blend = man.document["blend"]
    assert blend["available"] and blend["cells"] == 39 * 24 and blend["samples"] == 21 * 936
    assert 0 < blend["max_theta_error"] < 1e-3  # rad, between grid points 0.77 x 0.83 deg apart
    assert blend["theta_bound"] == blend["safety"] * blend["max_theta_error"]
    assert len(blend["cell_errors"]) == 936
    assert max(blend["cell_errors"]) == blend["max_theta_error"]
    header = " ".join((example_build / "hop_library.h").read_text().replace(" * ", " ").split())
    assert f"<= {blend['theta_bound']:.3e} rad, {blend['method']}" in header
    assert all(c in man.document["verification"]["checks"] for c in BLEND_CHECKS)


def _random_goals(man, count: int, seed: int) -> list[list[int]]:
    rng = np.random.default_rng(seed)
    return [[int(rng.integers(g.start_u, g.stop_u + 1)) for g in man.grid] for _ in range(count)]


def test_the_blend_is_within_one_lsb_of_the_weighted_corners_at_random_goals(example_build):
    """Through the mirror (which verify holds bit for bit to the C, at 64 random goals of
    its own): 300 more random goals, every tick of both axes, against the weighted corners'
    setpoints with the blend's own weights, which sum to exactly 2^16; and psi(T), l(T) as
    played against the blend of the corners' goals."""
    from hopper_fw.compiler.blend import blend_coefficients, corners, slack_lsb
    from hopper_fw.compiler.form import eval_form
    from hopper_fw.compiler.manifest import full_rows

    man = read_build(example_build)
    mask, n = man.planned_mask, man.ticks[0]
    coefs = {a: full_rows(man.axes[a].coefficients, mask) for a in ("psi", "l")}

    def play(a, c):
        r = man.axes[a]
        return eval_form(c, r.frac_bits, n, man.s_mul[0], man.w_mul[0], man.smooth_ends, r.cap)

    values = {a: play(a, coefs[a]) for a in coefs}
    worst = dict.fromkeys(coefs, 0.0)
    for goal in _random_goals(man, 300, seed=5):
        cs = corners(man.grid, goal)
        assert sum(w for _, w in cs) == 2**16
        ok, blended = blend_coefficients(man.grid, mask, coefs, goal)
        assert ok
        for a in coefs:
            v = play(a, blended[a][None, :])[0]
            weighted = sum(w * values[a][i] for i, w in cs) / 2**16
            worst[a] = max(worst[a], float(np.max(np.abs(v - weighted))))
            disp = v[:n].sum() * man.axes[a].lsb * man.dt
            want = goal[0] * 1e-6 if a == "psi" else 0.25  # the grid varies goal.psi, not l
            assert abs(disp - want) < 5e-6
    for a in coefs:
        assert worst[a] <= 1.0 + slack_lsb(man.axes[a])
        assert worst[a] > 0.5  # the comparison is not vacuous
    through_c = man.document["verification"]["blend"]  # verify's 64 random goals, as the C plays
    for a in coefs:
        assert 0.5 < through_c[f"{a}_deviation_lsb"] <= 1.0 + slack_lsb(man.axes[a])
    assert 0 < through_c["theta_ratio"] <= 1.0


def test_the_theta_bound_holds_at_random_points(example_build):
    """The stated bound (1.5 x the largest error sampled) over the whole grid, and each
    cell's 1.5 x its own sampled largest, at 4000 random points (fixed seed)."""
    from hopper_fw.compiler.blend import SAFETY, theta_errors

    blend = read_build(example_build).document["blend"]
    lib = read_plan(example_build / "hop_library.plan.json")
    shape = lib.grid.shape
    rng = np.random.default_rng(7)
    cells = np.stack([rng.integers(0, s - 1, 4000) for s in shape], axis=1)
    offsets = rng.random((4000, len(shape)))
    err = theta_errors(lib, cells, offsets)
    per_cell = np.array(blend["cell_errors"]).reshape([s - 1 for s in shape])[tuple(cells.T)]
    assert np.max(err) <= blend["theta_bound"]
    assert np.max(err / (SAFETY * per_cell)) < 1.0
    assert np.max(err / per_cell) > 0.9  # the samples are near the largest, not far above


def test_every_entry_ends_exactly_zero_and_matches_its_plan(example_build):
    """Independent of verify: the manifest's entries, through the bit-exact mirror, against
    the plan's polynomials in float."""
    man = read_build(example_build)
    lib = read_plan(example_build / "hop_library.plan.json")
    n = man.ticks[0]
    tau = np.arange(n + 1) / n
    for k in (0, 1, 24, 25, 512, 999):
        values = man.setpoints(k)
        e = lib.entries[k]
        for axis in ("psi", "l"):
            v = values[axis]
            assert v[0] == 0 and v[n] == 0
            u = np.polynomial.polynomial.polyval(tau, e.poly(axis)) / man.axes[axis].lsb
            assert np.max(np.abs(v - u)) < 1.0


def _firmware(build, tmp_path, *defines: str) -> list[str]:
    """tools/firmware/playback.c built against ``build`` and run on mps2-an386: its lines."""
    elf = tmp_path / "fw.elf"
    subprocess.run([os.path.join(ROOT, "tools", "firmware", "build"), str(build), str(elf),
                    *defines], check=True)  # fmt: skip
    out = tmp_path / "fw.out"
    subprocess.run(
        [
            "qemu-system-arm",
            "-M",
            "mps2-an386",
            "-nographic",
            "-monitor",
            "none",
            "-serial",
            "none",
            "-chardev",
            f"file,id=s,path={out}",
            "-semihosting-config",
            "enable=on,target=native,chardev=s",
            "-icount",
            "shift=0,sleep=off",
            "-kernel",
            str(elf),
        ],  # fmt: skip
        check=True,
        timeout=300,
    )
    lines = out.read_text().splitlines()
    assert lines[-1] == "END"
    return lines


def _played(lines: list[str]) -> np.ndarray:
    writes = int(lines[1].split()[3])
    played = np.array([[int(v) for v in line.split()[1:]] for line in lines[2:-1]])
    assert len(played) == writes and np.array_equal(played[:, 0], np.arange(writes))
    return played[:, 1:]


def test_the_firmware_example_replans_at_liftoff_tick_for_tick(example_build, tmp_path):
    """At liftoff the example re-plans for its measured state (0.02 rad, 3 cm, -0.05 rad; 4.6 s
    where the library has 5 s) to (-0.6 rad, 0.25 m, 0.25 rad): it plays, tick for tick, what
    `stream --liftoff` plays (the mirror), from 0 to 0, and reaches the goal under ZOH."""
    require_qemu()
    from hopper_fw.model import zoh_final_state

    man = read_build(example_build)
    lines = _firmware(example_build, tmp_path)
    assert lines[0].split()[:3] == ["REPLAN", "STATUS", "0"]
    lift, goal = (0.02, 0.03, -0.05), (-0.6, 0.25, 0.25)
    playback, m = man.replanned(
        np.float32(lift).astype(float), 4600, np.float32(goal).astype(float)
    )
    assert int(m.status[0]) == 0 and int(lines[0].split()[4]) == int(m.iterations[0])
    played = _played(lines)
    assert played.shape == (4601, 2)
    assert np.array_equal(played[:, 0], playback.axes["psi"].table)
    assert np.array_equal(played[:, 1], playback.axes["l"].table)
    assert np.all(played[[0, -1]] == 0)
    u = [played[:-1, a] * man.axes[n].lsb for a, n in enumerate(("psi", "l"))]
    q = zoh_final_state(man.robot, np.float32(lift).astype(float), u[0], u[1], 1e-3)
    assert np.max(np.abs(q - np.float32(goal).astype(float))) <= 2e-6


def test_the_firmware_example_falls_back_to_the_blend_when_the_replan_is_flagged(
    example_build, tmp_path
):
    """A 3 s flight (the library's are 5 s) is too fast for the int16 setpoints at the
    library's LSB: the re-plan says so (integer range) and the example plays the library's
    blend at the same displacement instead, tick for tick the mirror's blend."""
    require_qemu()
    from hopper_fw.compiler import replan as rp
    from hopper_fw.compiler.blend import blend_coefficients
    from hopper_fw.compiler.form import eval_form

    man = read_build(example_build)
    lines = _firmware(example_build, tmp_path, "-DFLIGHT_TICKS=3000u")
    head = lines[0].split()
    assert head[0] == "BLEND" and int(head[2]) & rp.RANGE
    f = np.float32
    goal_u = [int((f(-0.6) - f(0.02)) * f(1e6)), int((f(0.25) - f(-0.05)) * f(1e6))]
    ok, c = blend_coefficients(man.grid, man.planned_mask, rp.coefficient_arrays(man)[0], goal_u)
    assert ok
    played = _played(lines)
    n = man.ticks[0]
    for a, name in enumerate(("psi", "l")):
        ax = man.axes[name]
        v = eval_form(c[name][None], ax.frac_bits, n, man.s_mul[0], man.w_mul[0], False, ax.cap)
        assert np.array_equal(played[:, a], v[0])


def test_the_example_replans_every_random_liftoff_state_it_is_verified_on(example_build):
    """verify's record of the re-plan on 1000 random liftoff states of library_example (l0
    within 5 cm, psi0 and theta0 anywhere, T within 20 %): at least 99 % converge, those it
    passes reach the goal within 2e-6 with the host optimum's energy within 0.1 %, and the
    worst call takes at most 120,000 instructions on the emulated Cortex-M4."""
    record = read_build(example_build).document["verification"]
    replan = record["replan"]
    assert replan["states"] == 1000 and replan["converged"] >= 0.99
    assert replan["goal_error"] <= 2e-6
    assert replan["energy"][1] <= 1e-3
    for name in ("re-plan: gcc gives the mirror's plans bit for bit",
                 "re-plan: the limit test is right whenever it passes a plan"):  # fmt: skip
        assert name in record["checks"]
    if shutil.which("qemu-system-arm") or os.environ.get("HOPPER_REQUIRE_QEMU") == "1":
        assert replan["instructions"]["worst"] <= 120_000


def test_batched_optima_equal_the_unbatched_ones(small_build):
    from hopper_fw.planner import plan_many
    from hopper_fw.profile import load_profile

    prof = load_profile(SMALL)
    lib = read_plan(small_build / "small_lib.plan.json")
    alone = plan_many(prof.library.maneuvers(prof.maneuver), prof.planner)
    for e, r in zip(lib.entries, alone, strict=True):
        assert abs(e.energy - r.energy) <= 1e-9 * r.energy
        assert e.terminal_error <= 1e-9


def test_small_library_sources_are_golden_and_reproducible(tmp_path):
    """The committed library plan compiles to the golden sources, twice the same bytes."""
    plan = os.path.join(GOLDEN_LIB, "small_lib.plan.json")
    texts = []
    for run in ("a", "b"):
        out = tmp_path / run
        assert main(["compile", plan, "--profile", SMALL, "-o", str(out)]) == 0
        texts.append({n: (out / n).read_text() for n in ("small_lib.h", "small_lib.c")})
    assert texts[0] == texts[1]
    for name, text in texts[0].items():
        assert text == open(os.path.join(GOLDEN_LIB, name)).read(), f"{name} differs from golden"


@pytest.mark.parametrize(
    "compiler",
    [
        ["gcc", "-std=c99", "-pedantic"],
        ["g++", "-x", "c++", "-std=c++11"],
        ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-std=c99", "-Os"],
    ],
)
@pytest.mark.parametrize("build", ["small_build", "duration_build"])
def test_library_sources_compile_warning_free(build, tmp_path, compiler, request):
    """The small library and its variant with a duration axis (and its blend)."""
    require(compiler[0])
    small_build = request.getfixturevalue(build)
    flags = ["-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wsign-conversion"]
    res = subprocess.run(
        [
            *compiler,
            *flags,
            "-I",
            str(small_build),
            "-c",
            str(small_build / "small_lib.c"),
            "-o",
            str(tmp_path / "o.o"),
        ],  # fmt: skip
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr


def test_unreachable_points_fail_the_build_with_a_table_unless_allowed(tmp_path, capsys):
    # a rate limit the far corner cannot keep within 1 s
    limited = {"limits: {psi_rate: null,": "limits: {psi_rate: 40 deg/s,"}
    refuse = _variant(tmp_path, limited, "refuse.yaml")
    out = tmp_path / "out"
    assert main(["library", refuse, "-o", str(out)]) == 3
    err = capsys.readouterr().err
    assert "grid points could not be planned:" in err and "goal.psi = " in err
    assert err.strip().splitlines()[-1].startswith("hopper-fw library: error:")
    assert "nothing written" in err and not out.exists()
    allow = _variant(
        tmp_path, {**limited, "goal.theta: {from: 1 deg, to: 3 deg, steps: 2}\n":
                   "goal.theta: {from: 1 deg, to: 3 deg, steps: 2}\n  gaps: allow\n"},
        "allow.yaml",
    )  # fmt: skip
    assert main(["library", allow, "-o", str(out)]) == 0
    man = read_build(out)
    gaps = man.document["unreachable"]
    assert gaps and len(man.planned) + len(gaps) == man.count
    assert all("unreachable" in g["reason"] or "limit" in g["reason"] for g in gaps)
    capsys.readouterr()
    with pytest.raises(Exception, match="is a gap of the library"):
        man.setpoints(gaps[0]["index"])
    assert (
        main(
            [
                "stream",
                str(out),
                "--maneuver",
                str(gaps[0]["index"]),
                "--dry-run",
                "--log",
                str(tmp_path / "x.log"),
            ]
        )
        == 2  # fmt: skip
    )
    assert "is a gap of the library" in capsys.readouterr().err


def test_storage_tables_and_a_duration_axis(tmp_path):
    tables = _variant(
        tmp_path, {"goal.theta: {from: 1 deg, to: 3 deg, steps: 2}\n":
                   "goal.theta: {from: 1 deg, to: 3 deg, steps: 2}\n  storage: tables\n"},
        "tables.yaml",
    )  # fmt: skip
    out = tmp_path / "tables"
    assert main(["library", tables, "-o", str(out)]) == 0
    man = read_build(out)
    assert man.storage == "tables"
    for k in man.planned:  # each table's sum is its planned displacement, as a single build's
        entry = man.document["maneuvers"][man.planned.index(k)]
        lsb_dt = man.axes["psi"].lsb / man.rate_hz
        assert abs(entry["displacement_error"]["psi"]) <= 0.5 * lsb_dt * (1 + 1e-9)
    durations = _variant(
        tmp_path, {"goal.psi:   {from: -40 deg, to: -20 deg, steps: 3}":
                   "duration:   {from: 0.8, to: 1.2, steps: 3}"},
        "durations.yaml",
    )  # fmt: skip
    out = tmp_path / "durations"
    assert main(["library", durations, "-o", str(out)]) == 0
    man = read_build(out)
    assert man.ticks == (400, 500, 600)
    assert [len(man.setpoints(k)["psi"]) for k in range(man.count)] == [
        401,
        401,
        501,
        501,
        601,
        601,
    ]


def test_stream_picks_an_entry_by_index_or_goal(small_build, tmp_path, capsys):
    log = tmp_path / "s.log"
    argv = ["stream", str(small_build), "--dry-run", "--log", str(log), "--profile", SMALL]
    assert main(argv + ["--goal", "goal.psi=-31deg,goal.theta=2.9deg"]) == 0
    assert "nearest to maneuver 3" in capsys.readouterr().out  # psi step 1, theta step 1
    assert main(argv[:-2]) == 2
    assert "name one with --maneuver" in capsys.readouterr().err
    assert main(argv + ["--maneuver", "6"]) == 2
    assert "maneuvers 0..5" in capsys.readouterr().err
    assert main(argv + ["--goal", "goal.l=0.1"]) == 2
    assert "needs goal.psi" in capsys.readouterr().err


def test_a_goal_outside_the_grid_is_refused_or_played_at_its_end_with_clamp(
    small_build, tmp_path, capsys
):
    """Within half a step past an end a goal plays that end (the nearest point); beyond it the goal
    is refused, unless --clamp, which plays the end and says so (issue 20)."""
    log = tmp_path / "s.log"
    argv = ["stream", str(small_build), "--dry-run", "--log", str(log), "--profile", SMALL]
    assert main(argv + ["--goal", "goal.psi=-15.2deg,goal.theta=2deg"]) == 0  # within half
    out = capsys.readouterr().out
    assert "nearest to maneuver 5" in out and "clamped" not in out
    goal = ["--goal", "goal.psi=40deg,goal.theta=2deg"]  # psi 60 deg past the grid's to
    log.unlink()
    assert main(argv + goal) == 2
    err = capsys.readouterr().err
    assert "goal.psi = 0.698132 rad (40 deg) is outside the grid" in err and "--clamp" in err
    assert not log.exists()  # refused before anything is written
    assert main(argv + [*goal, "--clamp"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "clamped to its nearest end (--clamp)" in out[0] and "to -0.349066 rad" in out[0]
    assert "nearest to maneuver 5" in out[1]
    assert main(argv + ["--goal", "goal.psi=-60deg,goal.theta=-9deg", "--clamp"]) == 0
    out = capsys.readouterr().out
    assert out.count("clamped") == 2 and "nearest to maneuver 0" in out


def test_an_edited_library_plan_or_manifest_is_refused(small_build, tmp_path, capsys):
    plan = json.loads((small_build / "small_lib.plan.json").read_text())
    plan["maneuvers"][2]["controls"]["psi"]["poly_tau"][0] = 1e-9
    edited = tmp_path / "edited.plan.json"
    edited.write_text(json.dumps(plan))
    assert main(["compile", str(edited), "--profile", SMALL, "-o", str(tmp_path / "o")]) == 2
    assert "checksum does not match" in capsys.readouterr().err
    man = json.loads((small_build / "small_lib.json").read_text())
    man["maneuvers"][0]["coefficients"]["psi"][0] += 1
    copy = tmp_path / "copy"
    shutil.copytree(small_build, copy)
    (copy / "small_lib.json").write_text(json.dumps(man))
    assert main(["verify", str(copy)]) == 2
    assert "checksum does not match" in capsys.readouterr().err


def test_single_builds_run_on_the_target_too_and_a_wrong_value_fails(golden_build, tmp_path):
    require_qemu()
    from hopper_fw.compiler.form import eval_form
    from hopper_fw.compiler.target import check_on_target, expected_line
    from hopper_fw.compiler.verify import VerifyReport, verify_build

    report = verify_build(golden_build)
    assert report.ok, report.failed
    check = [c for c in report.checks if c.name.startswith("runs on an emulated Cortex-M4")]
    assert check and "4 of 4" in check[0].detail
    assert report.record()["target"]["instructions_per_vel_at"] > 0
    man = read_build(golden_build)
    n = man.ticks[0]
    expected = {}
    for j, a in enumerate(("psi", "l")):
        cf = man.document["axes"][a]["coefficient_form"]
        muls = (cf["s_mul"], cf["w_mul"])
        form = eval_form([cf["coefficients"]], cf["frac_bits"], n, *muls, False)[0]
        for k, values in ((j, form), (j + 2, man.axes[a].tables[0])):
            v = np.zeros(n + 2, dtype=np.int64)
            v[: n + 1] = values
            expected[(0, k)] = expected_line(v, n)
    v = np.zeros(n + 2, dtype=np.int64)
    v[: n + 1] = man.axes["psi"].tables[0]
    v[n // 2] += 1  # one LSB at one tick
    expected[(0, 2)] = expected_line(v, n)
    wrong = VerifyReport("x")
    check_on_target(wrong, man.name, man.directory, False, expected)
    assert not wrong.ok and "axis 2" in wrong.checks[0].detail


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    ticks=st.integers(2, 3000),
    smooth=st.booleans(),
    frac=st.integers(8, 40),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_numpy_mirror_equals_python_integers_bit_for_bit(ticks, smooth, frac, seed):
    """compiler/form.py (numpy arrays) against the same arithmetic on Python integers
    (unbounded, written here independently from the C templates), on random coefficients up
    to the Horner range: the same integers at every tick."""
    from fractions import Fraction

    from hopper_fw.compiler.form import eval_form
    from hopper_fw.compiler.quantize import round_half_away

    def shift(x, s):  # x / 2^s, halves away from zero
        m = (abs(x) + (1 << (s - 1))) >> s
        return -m if x < 0 else m

    def mul(a, b):  # a * b / 2^31 as two partial products, as the C does
        m = (abs(a) >> 31) * abs(b) + (((abs(a) & 0x7FFFFFFF) * abs(b) + (1 << 30)) >> 31)
        return -m if (a < 0) != (b < 0) else m

    def at(row, tick):
        s = shift((2 * tick - ticks) * s_mul, 31)
        w = shift(tick * (ticks - tick) * w_mul, 34)
        if smooth:
            w = shift(w * w, 30)
        acc = row[-1]
        for c in reversed(row[:-1]):
            acc = mul(acc, s) + c
        return shift(mul(acc, w), frac - 1)

    rng = np.random.default_rng(seed)
    k = int(rng.integers(2, 9))
    coefs = rng.integers(-(2**52), 2**52, size=(3, k)) >> rng.integers(0, 40)
    s_mul = round_half_away(Fraction(2**62, ticks))
    w_mul = round_half_away(Fraction(2**64, ticks * ticks))
    got = eval_form(coefs, frac, ticks, s_mul, w_mul, smooth)
    for row, values in zip(coefs, got, strict=True):
        row = [int(c) for c in row]
        assert values.tolist() == [at(row, t) for t in range(ticks + 1)]


def _goals_program(src, goals, body: str):
    """Writes ``src``, a C program over small_lib.h with the table ``goals`` (micro-units
    per grid axis) and ``body`` as main's; returns its path."""
    rows = ",\n".join("{" + ", ".join(f"INT32_C({int(v)})" for v in p) + "}" for p in goals)
    src.write_text(
        '#include <stdio.h>\n#include "small_lib.h"\n'
        f"static const int32_t goals[{len(goals)}][SMALL_LIB_GRID_AXES] = {{{rows}}};\n"
        f"int main(void) {{ {body} }}\n"
    )
    return src


def test_index_of_in_c_equals_the_python_nearest_at_any_goal(small_build, tmp_path):
    """Midpoints, values off the grid and random goals: the C index_of and the manifest's
    nearest() (what stream --goal uses) pick the same maneuver."""
    from hopper_fw.library import grid_constants, nearest_index
    from hopper_fw.profile import load_profile

    man = read_build(small_build)
    grid = man.document["grid"]
    constants = grid_constants(load_profile(SMALL).library)
    rng = np.random.default_rng(7)
    goals = []
    for g in grid:
        lo, hi, n = g["from_u"], g["to_u"], g["steps"]
        mids = [lo + (2 * i + 1) * (hi - lo) // (2 * (n - 1)) for i in range(n - 1)]
        goals.append(
            [lo - 10**6, lo, hi, hi + 10**6, *mids, *rng.integers(lo - 1000, hi + 1000, 12)]
        )
    points = list(itertools.product(*goals))  # every combination of the values per axis
    src = _goals_program(
        tmp_path / "t.c",
        points,
        "unsigned i; for (i = 0; i < sizeof goals / sizeof goals[0]; i++)"
        ' printf("%lu\\n", (unsigned long)small_lib_index_of(goals[i])); return 0;',
    )
    exe = tmp_path / "t"
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-I",
            str(small_build),
            str(src),
            str(small_build / "small_lib.c"),
            "-o",
            str(exe),
        ],  # fmt: skip
        check=True,
    )
    got = [int(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                          check=True).stdout.split()]  # fmt: skip
    want = [nearest_index(constants, [int(v) for v in p]) for p in points]
    assert got == want
    si = [{g["key"]: v / 1e6 for g, v in zip(grid, p, strict=True)} for p in points]
    assert [man.nearest(goal, clamp=True) for goal in si] == want  # index_of clamps


# --- typed origins and gaps ------------------------------------------------------------


def _small_grid():
    from hopper_fw.planner.batch import plan_grid
    from hopper_fw.profile import load_profile

    prof = load_profile(SMALL)
    spec = prof.library
    grid = plan_grid(spec.maneuvers(prof.maneuver), spec.shape, prof.planner, point=spec.point)
    return prof, *grid


def test_a_continued_plan_says_so_and_names_its_neighbours(small_build):
    from hopper_fw.planner.batch import seed_positions
    from hopper_fw.planner.result import CONTINUED, Origin

    prof, results, stats = _small_grid()
    shape = prof.library.shape
    seeds = {prof.library.index(p) for p in seed_positions(shape, 8)}
    doc = json.loads((small_build / "small_lib.plan.json").read_text())
    assert stats.continued == len(results) - len(seeds) > 0
    for k, r in enumerate(results):
        source = doc["maneuvers"][k]["source"]
        if k in seeds:
            assert r.origin == Origin() and r.swarm is not None
            assert source == "swarm and multi-start"
            continue
        assert r.origin.how == CONTINUED and r.swarm is None and r.refinement.nit > 0
        assert source == "continuation from grid neighbours"
        assert 1 <= len(r.origin.neighbours) <= 2
        for j in r.origin.neighbours:  # grid neighbours, each planned
            step = np.subtract(np.unravel_index(j, shape), np.unravel_index(k, shape))
            assert np.abs(step).sum() == 1 and results[j].energy > 0.0


def test_gaps_are_written_and_read_from_typed_records_never_parsed(tmp_path):
    from dataclasses import replace

    from hopper_fw.errors import PlanFileError
    from hopper_fw.fileio import content_checksum
    from hopper_fw.planner.planfile import Gap, dumps_library, gap_table, gaps_of, library_document
    from hopper_fw.planner.planfile import loads_plan as loads_library
    from hopper_fw.planner.result import UNREACHABLE, Evidence, Failure

    prof, results, stats = _small_grid()
    spec = replace(prof.library, gaps="allow")
    reason = "maneuver 7: a reason: with colons"  # read as given, never split
    evidence = Evidence(distance=0.25, binding=("psi_rate", "l_max"))
    failure = Failure(UNREACHABLE, reason, evidence, index=1, point=spec.point(1))
    results[1] = failure.error()
    assert str(results[1]) == f"maneuver 1: {reason}" and results[1].failure is failure
    (gap,) = gaps_of(results)
    assert gap == Gap(1, spec.point(1), reason, UNREACHABLE, ("psi_rate", "l_max"), 0.25)
    assert gap_table([gap]).endswith(f": {reason}")
    doc = library_document(
        prof.name, "", prof.maneuver, spec, prof.planner, results, stats, prof.sha256
    )
    assert doc["unreachable"] == [
        {
            "index": 1,
            "point": spec.point(1),
            "kind": UNREACHABLE,
            "reason": reason,
            "binding": ["psi_rate", "l_max"],
            "closest": 0.25,
        }
    ]
    assert loads_library(dumps_library(doc)).gaps == (gap,)
    for key in ("kind", "binding", "closest"):  # a library plan need not record them
        del doc["unreachable"][0][key]
    doc["checksum"] = content_checksum(doc)
    bare = replace(gap, kind=None, binding=(), closest=None)
    assert loads_library(dumps_library(doc)).gaps == (bare,)
    for key, bad, match in (
        ("kind", "lost", r"unreachable\[0\]\.kind: .*'lost'"),  # the record's key in the file
        ("binding", ["psi_rate", "gravity"], r"unreachable\[0\]\.binding\[1\]"),
        ("binding", "psi_rate", r"unreachable\[0\]\.binding"),
        ("closest", -1.0, r"unreachable\[0\]\.closest"),
        ("closest", "0.2", r"unreachable\[0\]\.closest"),
    ):
        doc["unreachable"][0][key] = bad
        doc["checksum"] = content_checksum(doc)
        with pytest.raises(PlanFileError, match=match):
            loads_library(dumps_library(doc))
        del doc["unreachable"][0][key]


def test_gap_regions_are_written_and_read_as_typed_records(tmp_path):
    from dataclasses import replace

    from hopper_fw.errors import PlanFileError
    from hopper_fw.fileio import content_checksum
    from hopper_fw.planner.planfile import dumps_library, library_document
    from hopper_fw.planner.planfile import loads_plan as loads_library
    from hopper_fw.planner.result import UNREACHABLE, Evidence, Failure, GapRegion, Reach

    prof, results, stats = _small_grid()
    spec = replace(prof.library, gaps="allow")
    for k in (1, 2):
        ev = Evidence(distance=0.25 * k, binding=("psi_rate",))
        results[k] = Failure(UNREACHABLE, f"why {k}", ev, index=k, point=spec.point(k)).error()
    reach = Reach((("duration", 1.5), ("psi_rate", 0.9)), ("duration", "psi_rate"), 4.0)
    region = GapRegion((1, 2), (0.25, 0.5), ("psi_rate",), 1, reach)
    stats = replace(stats, regions=(region,))
    doc = library_document(
        prof.name, "", prof.maneuver, spec, prof.planner, results, stats, prof.sha256
    )
    (record,) = doc["gap_regions"]
    assert record["summary"] == region.text(spec.point)
    assert "2 unreachable points" in record["summary"] and "at its nearest point 1:" in record[
        "summary"
    ] and "with duration 1.5 s or with psi_rate 0.9" in record["summary"]  # fmt: skip
    assert loads_library(dumps_library(doc)).regions == (region,)
    del doc["gap_regions"]  # optional: a library plan need not record them
    doc["checksum"] = content_checksum(doc)
    assert loads_library(dumps_library(doc)).regions == ()
    for bad, match in (
        ({**record, "points": [1, 3]}, "unreachable gaps' indices"),  # 3 is planned
        ({**record, "nearest": 0}, r"gap_regions\[0\]\.nearest: expected one of its points"),
        ({**record, "closest": [0.5, 0.25]}, r"gap_regions\[0\]\.closest: expected \[least"),
        ({**record, "binding": ["gravity"]}, r"gap_regions\[0\]\.binding\[0\]"),
        ({**record, "reach": {"changes": 3}}, r"gap_regions\[0\]\.reach\.changes"),
        ("region", r"gap_regions\[0\]: expected an object"),
    ):
        doc["gap_regions"] = [bad]
        doc["checksum"] = content_checksum(doc)
        with pytest.raises(PlanFileError, match=match):
            loads_library(dumps_library(doc))


def test_explain_plans_one_grid_point_alone_with_its_full_evidence(tmp_path):
    prof = tmp_path / "td.yaml"
    text = open(os.path.join(ROOT, "profiles", "touchdown_prep.yaml")).read()
    prof.write_text(
        text.replace(
            "bus:\n",
            "library:\n  grid:\n    goal.psi: {from: 5 deg, to: 15 deg, steps: 3}\n"
            "    goal.theta: {from: -12 deg, to: -4 deg, steps: 3}\n  gaps: allow\nbus:\n",
            1,
        )
    )
    run = lambda *a: subprocess.run(  # noqa: E731
        [sys.executable, "-m", "hopper_fw.cli", "plan", str(prof), *a],
        capture_output=True, text=True, cwd=tmp_path,
    )  # fmt: skip
    gap = run("--explain", "0")
    assert gap.returncode == 3 and gap.stderr.count("\n") == 1 and not list(tmp_path.glob("*.json"))
    assert "maneuver 0: goal unreachable" in gap.stderr and "KKT residual" in gap.stderr
    assert "reachable, as found, with duration" in gap.stderr
    ok = run("--explain", "2")
    assert ok.returncode == 0 and "grid point 2 (goal.psi = 0.0872665" in ok.stdout
    assert "no file written" in ok.stdout and not list(tmp_path.glob("*.json"))
    bad = run("--explain", "9")
    assert bad.returncode == 2 and "the grid has points 0 to 8" in bad.stderr
    bad = run("--explain", "-1")  # ASCII digits only: refused by the command line
    assert bad.returncode == 2 and "argument --explain: expected a whole number" in bad.stderr
    single = subprocess.run(
        [sys.executable, "-m", "hopper_fw.cli", "plan", os.path.join(ROOT, "profiles",
         "touchdown_prep.yaml"), "--explain", "0"], capture_output=True, text=True, cwd=tmp_path,
    )  # fmt: skip
    assert single.returncode == 2 and "takes a library profile" in single.stderr


# --- the blend with a duration axis -----------------------------------------------------

DURATION_AXIS = {
    "goal.theta: {from: 1 deg, to: 3 deg, steps: 2}": "duration:   {from: 0.8, to: 1.2, steps: 2}"
}
"""The small library with goal.psi x duration (3 x 2): N 400 and 600 at 500 Hz."""


@pytest.fixture(scope="module")
def duration_build(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dblend")
    out = tmp / "lib"
    assert main(["library", _variant(tmp, DURATION_AXIS, "duration.yaml"), "-o", str(out)]) == 0
    return out


def _blend_in_c(build, tmp_path, goals) -> list[dict]:
    """The C blend of each goal (micro-units) through a program of the public API: its
    result, dstep, ticks, coefficients and setpoints at ticks 0..TICKS_MAX + 1."""
    src = _goals_program(
        tmp_path / "b.c",
        goals,
        "unsigned i, k; uint32_t t; for (i = 0; i < sizeof goals / sizeof"
        " goals[0]; i++) { small_lib_blend_t b; int32_t r = small_lib_blend(goals[i], &b);"
        ' printf("%ld %lu %lu", (long)r, (unsigned long)b.dstep, (unsigned long)b.ticks);'
        ' for (k = 0; k < SMALL_LIB_PSI_COEFFICIENTS; k++) printf(" %ld", (long)b.psi[k]);'
        ' for (k = 0; k < SMALL_LIB_L_COEFFICIENTS; k++) printf(" %ld", (long)b.l[k]);'
        " for (k = 0; k < 2u; k++) for (t = 0; t <= SMALL_LIB_TICKS_MAX + 1u; t++)"
        ' printf(" %ld", (long)small_lib_blend_vel_at(&b, k, t)); printf("\\n"); }'
        " return 0;",
    )
    exe = tmp_path / "b"
    flags = ["-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wsign-conversion"]
    subprocess.run(["gcc", "-std=c99", "-pedantic", *flags, "-I", str(build), str(src),
                    str(build / "small_lib.c"), "-o", str(exe)], check=True)  # fmt: skip
    man = read_build(build)
    k = {a: man.axes[a].coefficients.shape[1] for a in ("psi", "l")}
    n = max(man.ticks) + 2
    out = []
    for line in subprocess.run([str(exe)], capture_output=True, text=True,
                               check=True).stdout.splitlines():  # fmt: skip
        v = np.array(line.split(), dtype=np.int64)
        c = 3 + k["psi"] + k["l"]
        out.append({
            "ok": v[0] == 0, "dstep": int(v[1]), "ticks": int(v[2]),
            "psi": v[3 : 3 + k["psi"]], "l": v[3 + k["psi"] : c],
            "vel": {"psi": v[c : c + n], "l": v[c + n : c + 2 * n]},
        })  # fmt: skip
    return out


def _mirror_blend(man, goal):
    """The Python mirror of one blend: (ok, duration step, coefficients, setpoints (N + 1,)
    per axis)."""
    from hopper_fw.compiler.blend import blend_coefficients, blend_step
    from hopper_fw.compiler.form import eval_form
    from hopper_fw.compiler.manifest import full_rows

    mask = man.planned_mask
    coefs = {a: full_rows(man.axes[a].coefficients, mask) for a in ("psi", "l")}
    ok, blended = blend_coefficients(man.grid, mask, coefs, goal)
    d = blend_step(man.grid, goal)
    n = man.ticks[d]
    vel = {
        a: eval_form(blended[a][None, :], man.axes[a].frac_bits, n, man.s_mul[d],
                     man.w_mul[d], man.smooth_ends, man.axes[a].cap)[0]
        for a in coefs
    }  # fmt: skip
    return ok, d, blended, vel


def _duration_goals(man, count: int, seed: int) -> list[list[int]]:
    """Random goals over every axis, the duration's halfway point (halves go up) and both
    ends, and values off the grid."""
    goals = _random_goals(man, count, seed)
    psi, dur = man.grid
    mid = (dur.start_u + dur.stop_u) // 2
    for p in (psi.start_u, (psi.start_u + psi.stop_u) // 2 + 7, psi.stop_u + 10**5):
        goals += [[p, v] for v in (mid - 1, mid, dur.start_u - 10**5, dur.stop_u, dur.stop_u + 1)]
    return goals


def test_a_duration_axis_blends_within_the_nearest_duration(duration_build):
    """The blend is available with a duration axis: the bound per slice, one cell_errors
    entry per psi cell and duration value, verify's blend checks through the C."""
    man = read_build(duration_build)
    blend = man.document["blend"]
    assert man.ticks == (400, 600) and blend["available"]
    assert blend["cells"] == 2 * 2 and len(blend["cell_errors"]) == 4  # (3 - 1) psi x 2 durations
    assert (
        0 < blend["max_theta_error"] < 5e-3
        and max(blend["cell_errors"]) == blend["max_theta_error"]
    )
    assert blend["worst_at"]["offset"][1] == 0  # never between durations
    header = (duration_build / "small_lib.h").read_text()
    assert "uint32_t dstep;" in header and "uint32_t ticks;" in header
    assert all(c in man.document["verification"]["checks"] for c in BLEND_CHECKS)


def test_the_duration_blend_in_c_equals_the_mirror_bit_for_bit(duration_build, tmp_path):
    """At random goals (durations off the grid snap to the nearest, halves up) the C and
    the mirror agree on result, duration step, N, coefficients and every setpoint (0 past
    N); psi(T) as played is the blend of the corners' goals at the duration played."""
    from hopper_fw.compiler.blend import corners, duration_step

    man = read_build(duration_build)
    goals = _duration_goals(man, 60, seed=11)
    dur = man.grid[1]
    got = _blend_in_c(duration_build, tmp_path, goals)
    mid = (dur.start_u + dur.stop_u) // 2
    assert duration_step(dur, mid) == 1 and duration_step(dur, mid - 1) == 0  # halves up
    steps = set()
    for goal, c in zip(goals, got, strict=True):
        ok, d, blended, vel = _mirror_blend(man, goal)
        n = man.ticks[d]
        assert c["ok"] == ok and c["dstep"] == (d if ok else 0) and c["ticks"] == (n if ok else 0)
        for a in ("psi", "l"):
            assert np.array_equal(c[a], blended[a])
            assert np.array_equal(c["vel"][a][: n + 1], vel[a]) and not np.any(c["vel"][a][n + 1 :])
        assert c["vel"]["psi"][0] == 0 and c["vel"]["psi"][n] == 0
        cs = [(i, w) for i, w in corners(man.grid, goal) if w]
        assert all((i // man.duration_stride) % 2 == d for i, _ in cs)  # one duration's slice
        want = sum(w * man.maneuvers[man.planned.index(i)].goal.psi for i, w in cs) / 2**16
        played = vel["psi"][:n].sum() * man.axes["psi"].lsb / man.rate_hz
        assert abs(played - want) < 5e-6  # rad: psi(T) is the blend of the corners' goals
        steps.add(d)
    assert steps == {0, 1}


def test_a_gap_corner_in_the_duration_slice_gives_minus_one(duration_build, tmp_path):
    """Grid point 0 (psi step 0, the 0.8 s duration) a gap: a goal of the first psi cell
    at 0.8 s gives -1 and plays 0; the same cell at 1.2 s blends (the gap is across the
    duration axis, weight 0, never read); verify passes on the build."""
    from hopper_fw.fileio import content_checksum

    doc = json.loads((duration_build / "small_lib.plan.json").read_text())
    point = doc["maneuvers"][0]
    doc["maneuvers"][0] = None
    doc["unreachable"] = [{
        "index": 0, "point": {"goal.psi": point["goal"]["psi"], "duration": point["duration"]},
        "kind": "unreachable", "reason": "goal unreachable", "binding": [], "closest": None,
    }]  # fmt: skip
    doc["gaps_allowed"] = True
    doc["checksum"] = content_checksum(doc)
    plan = tmp_path / "small_lib.plan.json"
    plan.write_text(json.dumps(doc, indent=2))
    profile = _variant(
        tmp_path,
        {**DURATION_AXIS, "steps: 2}\n": "steps: 2}\n  gaps: allow\n"},
        "gaps.yaml",
    )
    out = tmp_path / "build"
    assert main(["compile", str(plan), "--profile", profile, "-o", str(out)]) == 0
    man = read_build(out)
    assert man.blend["available"] and man.blend["cell_errors"][0] is None
    psi, dur = man.grid
    inside = psi.start_u + (psi.stop_u - psi.start_u) // 4
    goals = [[inside, dur.start_u], [inside, dur.stop_u], [psi.start_u, dur.start_u + 1]]
    got = _blend_in_c(out, tmp_path, goals)
    assert [c["ok"] for c in got] == [False, True, False]
    assert not np.any(got[0]["vel"]["psi"]) and got[0]["ticks"] == 0
    assert got[1]["ticks"] == 600 and got[1]["dstep"] == 1
    assert [_mirror_blend(man, g)[0] for g in goals] == [False, True, False]
    assert main(["verify", str(out), "--plan", str(plan)]) == 0


def test_the_duration_theta_bound_uses_each_slices_duration(duration_build):
    """theta_errors at a cell's corners is the grid point's own terminal error (tiny) in
    both slices, which only each point's duration gives; at random points of each slice
    within the bound and each cell's 1.5 x its sampled largest."""
    from hopper_fw.compiler.blend import SAFETY, cell_shape, theta_errors

    blend = read_build(duration_build).document["blend"]
    lib = read_plan(duration_build / "small_lib.plan.json")
    shape = cell_shape(lib.grid.axes)
    corner = theta_errors(lib, [[0, 0], [0, 1], [1, 1]], [[0, 0], [0, 0], [1, 0]])
    assert np.max(corner) < 1e-6
    rng = np.random.default_rng(3)
    cells = np.stack([rng.integers(0, n, 500) for n in shape], axis=1)
    offsets = np.stack([rng.random(500), np.zeros(500)], axis=1)
    err = theta_errors(lib, cells, offsets)
    per_cell = np.array(blend["cell_errors"]).reshape(shape)[tuple(cells.T)]
    assert np.max(err) <= blend["theta_bound"]
    assert np.max(err / (SAFETY * per_cell)) < 1.0
