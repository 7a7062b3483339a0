"""Re-planning at liftoff (hopper_fw.compiler.replan): the tables, Newton-KKT in float32
against float64, the cumulative form's exact ends and sums, and the played goal under an
independent zero-order-hold integration."""

import numpy as np
import pytest

from hopper_fw.compiler.manifest import read_build
from hopper_fw.compiler.replan import (
    CONVERGED,
    AxisScale,
    cumulative_form,
    manifest_view,
    newton,
    play_cumulative,
    replan_tables,
    table_starts,
)
from hopper_fw.model import Robot, zoh_final_state

FRAC = 24


@pytest.fixture(scope="module")
def small(replan_lib):
    """The small library built with its re-plan (its start table)."""
    return read_build(replan_lib[1])


def _states(man, count, seed):
    """Liftoff states over the library's domain: l0 within +-20 % of the leg's travel
    around the library's start, psi0 and theta0 anywhere (the goal is the liftoff plus a
    displacement the grid holds), T within +-20 %."""
    rng = np.random.default_rng(seed)
    base = man.base
    travel = abs(base.goal.l - base.start.l)
    liftoff = np.column_stack(
        [
            rng.uniform(-3, 3, count),
            base.start.l + rng.uniform(-0.2, 0.2, count) * travel,
            rng.uniform(-3, 3, count),
        ]
    )
    goal = liftoff.copy()
    for g in man.grid:
        if g.key == "duration":
            continue
        key = g.key.split(".")[1]
        k = {"psi": 0, "l": 1, "theta": 2}[key]
        goal[:, k] += rng.uniform(g.start, g.stop, count) - base.start.as_array()[k]
    goal[:, 1] = base.goal.l
    ticks = np.round(man.ticks[0] * rng.uniform(0.8, 1.2, count)).astype(int)
    return liftoff, goal, ticks


def test_rotated_basis_is_orthonormal_and_only_its_first_function_moves():
    t = replan_tables(Robot(16.66, 10.0, 0.5), 9, False)
    gram = (t.values * t.weights[:, None]).T @ t.values
    assert np.allclose(gram, np.eye(t.size), atol=1e-12)
    ends = t.cum_i.sum(axis=1) - (t.cum_i * (-1.0) ** np.arange(t.cum_i.shape[1])).sum(axis=1)
    assert abs(ends[0] - t.r0) < 1e-12
    assert np.all(np.abs(ends[1:]) < 1e-10)  # s-monomials cancel: 1e-11 seen


def _solve(man, dtype, count=60, seed=1):
    liftoff, goal, ticks = _states(man, count, seed)
    view = manifest_view(man)
    f = np.float32
    x0 = table_starts(view, liftoff, goal)
    delta, dtheta = (goal - liftoff)[:, :2].astype(f), (liftoff[:, 2] - goal[:, 2]).astype(f)
    t = view.tables(dtype)
    sol = newton(t, liftoff[:, 1].astype(f), dtheta, delta, x0, ticks)
    return t, sol, liftoff, goal, ticks, delta


def test_float32_newton_converges_to_the_float64_optimum(small):
    _, ref, *_ = _solve(small, np.float64)
    _, s32, *_ = _solve(small, np.float32)
    assert np.all(ref.status == CONVERGED)
    assert np.all(s32.status == CONVERGED)
    assert s32.iterations.max() <= 8
    e64 = (ref.x**2).sum(axis=(1, 2))
    e32 = (s32.x.astype(float) ** 2).sum(axis=(1, 2))
    assert np.max(np.abs(e32 / e64 - 1)) < 1e-5
    assert np.max(np.abs(s32.x - ref.x)) < 1e-5


def test_the_start_table_holds_the_replans_own_optima_and_its_blend_meets_them(small):
    """At the table's own grid goals the blend gives each entry (within float32's rounding
    of the coordinates), and Newton from there, in float64, converges in one step: every
    entry is the optimum the re-plan solves there."""
    view = manifest_view(small)
    table = np.asarray(view.start_table)
    assert view.start_solved == len(table) == rp.start_entries(view) > 1
    _, liftoff, goal = rp.start_points(view)
    x0 = table_starts(view, liftoff, goal)
    assert np.max(np.abs(x0 - table)) <= 1e-6 * np.abs(table).max()
    ticks = np.full(len(table), view.ticks[len(view.ticks) // 2])
    sol = newton(view.tables(np.float64), liftoff[:, 1], liftoff[:, 2] - goal[:, 2],
                 (goal - liftoff)[:, :2], table.astype(float), ticks)  # fmt: skip
    assert np.all(sol.status == CONVERGED) and sol.iterations.max() == 1


def test_an_entry_no_start_solves_holds_its_nearest_solved_neighbours(small, monkeypatch):
    """Entry 0 made to fail: it holds entry 1's (the nearest solved, lowest index of the
    ties), and the count of solved entries says one is not."""
    view = manifest_view(small)
    real = rp.newton

    def failing_first(*args, **kw):
        sol = real(*args, **kw)
        status = sol.status.copy()
        status[0] = rp.NOT_CONVERGED
        return rp.Solution(sol.x, sol.lam, status, sol.iterations, sol.residual)

    monkeypatch.setattr(rp, "newton", failing_first)
    values, solved = rp.solve_start_table(view, *rp.coefficient_arrays(small))
    assert solved == len(values) - 1
    assert np.array_equal(values[0], values[1]) and not np.array_equal(values[1], values[2])


def test_played_cumulative_form_ends_at_zero_and_reaches_the_goal(small):
    t, sol, liftoff, goal, ticks, delta = _solve(small, np.float32)
    axes = tuple(AxisScale(small.axes[n].lsb, FRAC, small.rate_hz) for n in ("psi", "l"))
    coefs, ok, *_ = cumulative_form(t, sol.x, delta, ticks, axes)
    assert ok.all()
    for i in range(len(ticks)):
        n = int(ticks[i])
        v = [play_cumulative(coefs[i, a][None], FRAC, n)[0] for a in range(2)]
        for a in range(2):
            assert v[a][0] == 0 and v[a][n] == 0
            # the held sum is the displacement the plan's float32 delta asks, within 1 LSB dt
            target = float(delta[i, a]) * small.rate_hz / axes[a].lsb
            assert abs(v[a][:n].sum() - target) <= 1.0
        u = [v[a][:n] * axes[a].lsb for a in range(2)]
        q = zoh_final_state(small.robot, liftoff[i], u[0], u[1], 1.0 / small.rate_hz)
        # against the goal in float64: float32's rounding of the inputs included
        assert np.max(np.abs(q - goal[i])) <= 2e-6, (i, q - goal[i])


# --- the re-plan of a build (firmware.replan), its verification and its stream ---------

import json  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402

import cantools  # noqa: E402

from hopper_fw.cli import main  # noqa: E402
from hopper_fw.compiler import replan as rp  # noqa: E402
from hopper_fw.compiler import replan_check as rc  # noqa: E402
from hopper_fw.compiler import replan_verify as rv  # noqa: E402
from hopper_fw.compiler.manifest import LIBRARY_FORMAT, dumps_manifest  # noqa: E402

from .conftest import PAPER_PROFILE, SMALL_LIBRARY  # noqa: E402
from .test_library_build import require_qemu  # noqa: E402

REPLAN_CHECKS = (
    "re-plan: gcc gives the mirror's plans bit for bit",
    "re-plan: mps2-an386 (Cortex-M4F) gives the mirror's plans bit for bit",
    "re-plan: every passed plan reaches the goal within 2e-06",
    "re-plan: energy within 0.1 % of the host planner's optimum",
    "re-plan: both ends exactly 0 (ticks 0, N, N + 1)",
    "re-plan: the limit test is right whenever it passes a plan",
)


def _with_replan(path: str, tmp, name: str) -> str:
    prof = tmp / name
    prof.write_text(open(path).read().replace("firmware:\n", "firmware:\n  replan: true\n", 1))
    return str(prof)


@pytest.fixture(scope="module")
def replan_lib(tmp_path_factory):
    """The small library with firmware.replan, built and verified: (profile, build dir)."""
    tmp = tmp_path_factory.mktemp("replan")
    prof = _with_replan(SMALL_LIBRARY, tmp, "small_lib.yaml")
    out = tmp / "lib"
    assert main(["library", prof, "-o", str(out)]) == 0
    return prof, out


def _checks(record) -> list[str]:
    names = list(REPLAN_CHECKS)
    if not shutil.which("qemu-system-arm") and os.environ.get("HOPPER_REQUIRE_QEMU") != "1":
        names.remove(REPLAN_CHECKS[1])
    return [n for n in names if n not in record["checks"]]


def test_a_library_with_replan_writes_its_sources_and_passes_every_replan_check(replan_lib):
    _, build = replan_lib
    man = read_build(build)
    assert (build / "small_lib_replan.c").is_file() and (build / "small_lib_replan.h").is_file()
    assert man.replan["max_iterations"] == rp.MAX_ITERATIONS
    record = man.document["verification"]
    assert _checks(record) == []
    fig = record["replan"]
    assert fig["states"] == rv.STATES and fig["converged"] >= 0.99
    assert fig["goal_error"] <= rv.GOAL_TOLERANCE and fig["energy"][1] <= rv.ENERGY_TOLERANCE
    view = rp.manifest_view(man)
    assert view.start_solved == rp.start_entries(view) == len(view.start_table)
    source = (build / "small_lib_replan.c").read_text()
    assert f"small_lib_rp_start_table_[{len(view.start_table)}][2][RP_N]" in source


def test_a_single_build_generates_its_replan_from_its_one_maneuver(tmp_path):
    prof = _with_replan(PAPER_PROFILE, tmp_path, "paper.yaml")
    out = tmp_path / "paper"
    assert main(["build", prof, "-o", str(out)]) == 0
    man = read_build(out)
    assert man.replan is not None and man.replan["start_solved"] == 1
    assert np.shape(man.replan["start_table"]) == (1, 2, rp.manifest_view(man).tables().size)
    assert _checks(man.document["verification"]) == []


def test_a_library_over_three_goals_and_a_duration_replans_as_its_mirror(tmp_path):
    """The start table over three goal axes (8 corners, strides 4, 2, 1; goal.l among
    them) of a library whose grid also varies the duration (none of the table's axes):
    the generated C gives the mirror's plans and every re-plan check passes."""
    text = open(SMALL_LIBRARY).read().replace("firmware:\n", "firmware:\n  replan: true\n", 1)
    text = text.replace(
        "    goal.theta: {from: 1 deg, to: 3 deg, steps: 2}",
        "    goal.l:     {from: 0.08, to: 0.12, steps: 2}\n"
        "    goal.theta: {from: 1 deg, to: 3 deg, steps: 2}\n"
        "    duration:   {from: 0.9, to: 1.1, steps: 2}",
    )
    prof = tmp_path / "three.yaml"
    prof.write_text(text)
    out = tmp_path / "three"
    assert main(["library", str(prof), "-o", str(out)]) == 0
    man = read_build(out)
    view = rp.manifest_view(man)
    assert [(a.k, a.count, a.stride) for a in rp.start_axes(view)] == [
        (0, 3, 4),
        (1, 2, 2),
        (2, 2, 1),
    ]
    assert view.start_solved == 12
    assert _checks(man.document["verification"]) == []


def test_the_mirror_uses_the_tables_the_build_recorded(replan_lib, tmp_path):
    """A recorded table moved by one float32 step: the C (which holds the original) and the
    mirror part, and verify says so (exit 4): the check can fail, and the mirror reads the
    manifest's tables, not its own."""
    _, build = replan_lib
    copy = tmp_path / "lib"
    shutil.copytree(build, copy)
    path = copy / "small_lib.json"
    doc = json.loads(path.read_text())
    w = doc["replan"]["tables"]["weights"]
    w[3] = float(np.nextafter(np.float32(w[3]), np.float32(1)))
    doc["verification"] = None
    doc.pop("checksum")
    path.write_text(dumps_manifest(doc, LIBRARY_FORMAT))  # a manifest whole, but moved
    assert main(["verify", str(copy)]) == 4


def test_a_build_whose_replan_another_version_made_is_refused(replan_lib, tmp_path, capsys):
    """verify (the stream stops earlier: the record no longer vouches for the manifest)."""
    _, build = replan_lib
    copy = tmp_path / "lib"
    shutil.copytree(build, copy)
    path = copy / "small_lib.json"
    doc = json.loads(path.read_text())
    doc["replan"]["max_iterations"] = rp.MAX_ITERATIONS + 1
    doc.pop("checksum")
    path.write_text(dumps_manifest(doc, LIBRARY_FORMAT))
    capsys.readouterr()
    code = main(["verify", str(copy)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "rebuild it with this version" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["--liftoff", "psi0=0,l0=0,theta0=0"], 2, "needs T"),
        (["--liftoff", "psi0=0,l0=0,theta0=0,T=1", "--goal", "goal.psi=-0.5"], 2, "goal state"),
        (["--liftoff", "psi0=0,l0=0,theta0=0,T=1", "--goal", "psi=-0.5,l=0.1"], 2, "goal state"),
        (["--goal", "psi=-0.5,l=0.1,theta=0"], 2, "is for --liftoff"),
        (["--liftoff", "psi0=0,l0=0,theta0=0,T=1", "--maneuver", "1"], 2, "--maneuver"),
        # 0.6 s where the library flies 1 s: too fast for its int16 setpoints
        (["--liftoff", "psi0=0,l0=0,theta0=0,T=0.6", "--goal", "psi=-0.6,l=0.1,theta=0.03"], 3,
         "integer range exceeded"),
    ],
)  # fmt: skip
def test_stream_liftoff_refuses_bad_or_flagged_input_in_one_line(
    replan_lib, tmp_path, capsys, args, code, words
):
    prof, build = replan_lib
    log = tmp_path / "x.log"
    capsys.readouterr()
    got = main(["stream", str(build), "--profile", prof, *args, "--dry-run", "--log", str(log)])
    err = capsys.readouterr().err.strip()
    assert got == code and words in err and len(err.splitlines()) == 1, err
    assert not log.exists()


def test_stream_liftoff_plays_the_mirrors_replan(replan_lib, tmp_path, capsys):
    prof, build = replan_lib
    man = read_build(build)
    log = tmp_path / "x.log"
    capsys.readouterr()
    assert main(["stream", str(build), "--profile", prof, "--liftoff",
                 "psi0=0.1,l0=0.02,theta0=-0.05,T=0.9213", "--goal",
                 "psi=-0.5,l=0.1,theta=0.0", "--dry-run", "--log", str(log)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert (
        "T = 0.9213 s plays N = 461 ticks (T * rate rounded to the nearest, halves up: 0.922 s"
        in out
    )
    playback, m = man.replanned((0.1, 0.02, -0.05), 461, (-0.5, 0.1, 0.0))
    assert int(m.status[0]) == rp.CONVERGED
    dbc = tmp_path / "hopper.dbc"
    assert main(["dbc", "--profile", prof, "--build", str(build), "-o", str(dbc)]) == 0
    db = cantools.database.load_file(str(dbc))
    frames = [ln.split()[2].split("#") for ln in log.read_text().splitlines()]
    for axis in ("psi", "l"):
        msg = db.get_message_by_name(f"setpoint_{axis}")
        data = [bytes.fromhex(d) for c, d in frames if int(c, 16) == msg.frame_id]
        vel = [round(db.decode_message(msg.frame_id, d)["velocity"] / man.axes[axis].lsb)
               for d in data]  # fmt: skip
        assert len(vel) == 462 and vel == playback.axes[axis].table.tolist()
        assert vel[0] == 0 and vel[-1] == 0


def test_without_the_contraction_pragma_the_target_fuses_and_parts_from_the_mirror(replan_lib):
    """The negative control of the bit-for-bit check: built as GNU C (-std=gnu99, whose
    default contracts a * b + c), the source keeps the mirror's plans; with its fp-contract
    pragma removed it fuses multiply-adds (vfma) and its plans differ."""
    require_qemu()
    _, build = replan_lib
    man = read_build(build)
    src = rv.sources(man)
    src["small_lib_replan.c"] = src["small_lib_replan.c"].replace(
        '#pragma GCC optimize("fp-contract=off")', ""
    )
    states = rv.liftoff_states(man, 40, 7)
    m = rv.mirror(man, states)
    gnu = ["-std=gnu99"]
    kept = rc.run_target(rv.sources(man), man.name, states.liftoff, states.goal, states.ticks, gnu)
    assert rv.same_as_mirror(kept, m).all()
    run = rc.run_target(src, man.name, states.liftoff, states.goal, states.ticks, gnu)
    assert not rv.same_as_mirror(run, m).all()


@pytest.mark.parametrize(
    "liftoff, goal, words",
    [
        ("psi0=0,l0=0,theta0=0,T=0", "psi=-0.5,l=0.1,theta=0.03", "0 ticks"),
        ("psi0=0,l0=0,theta0=0,T=-1", "psi=-0.5,l=0.1,theta=0.03", "0 ticks"),
        ("psi0=0,l0=0,theta0=0,T=0.002", "psi=-0.5,l=0.1,theta=0.03", "1 ticks"),
        ("psi0=0,l0=0,theta0=0,T=1e300", "psi=-0.5,l=0.1,theta=0.03", "2 to 10000000"),
        ("psi0=0,l0=0,theta0=0,T=20001", "psi=-0.5,l=0.1,theta=0.03", "2 to 10000000"),
        ("psi0=1e300,l0=0,theta0=0,T=1", "psi=-0.5,l=0.1,theta=0.03", "wrap the angle"),
        ("psi0=100,l0=0,theta0=0,T=1", "psi=99.5,l=0.1,theta=0.03", "wrap the angle"),
        ("psi0=0,l0=1e300,theta0=0,T=1", "psi=-0.5,l=0.1,theta=0.03", "l0 = 1e+300 m"),
        ("psi0=0,l0=0,theta0=0,T=1", "psi=-0.5,l=0.1,theta=1e300", "theta = 1e+300"),
        ("psi0=0,l0=0,theta0=0,T=1", "psi=-0.5,l=0.1", "theta missing"),
    ],
)
def test_stream_liftoff_refuses_values_it_cannot_play_exactly(
    replan_lib, tmp_path, capsys, liftoff, goal, words
):
    """A flight time outside 2..10^7 ticks, an angle beyond +-2 pi (float32 would round the
    goal off: 2.3e-6 rad at 100 rad) or an extension beyond +-10 m: exit 2 in one line."""
    prof, build = replan_lib
    log = tmp_path / "x.log"
    capsys.readouterr()
    got = main(["stream", str(build), "--profile", prof, "--liftoff", liftoff, "--goal", goal,
                "--dry-run", "--log", str(log)])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert got == 2 and words in err and len(err.splitlines()) == 1, err
    assert not log.exists()


@pytest.mark.parametrize(
    "edit, code, words",
    [
        (lambda r: r["tables"].pop("weights"), 2, "lacks its tables"),
        (lambda r: r["tables"].__setitem__("mass", "0.5"), 2, "expected finite numbers"),
        (lambda r: r["tables"].__setitem__("mass", True), 2, "expected finite numbers"),
        (lambda r: r["tables"]["values"][0].__setitem__(0, 1e39), 2, "float32"),
        (lambda r: r.pop("max_iterations"), 2, "max_iterations missing"),
        (lambda r: r.pop("start_steps"), 2, "start_steps missing"),
        (lambda r: r.pop("start_table"), 2, "replan.start_table"),
        (lambda r: r["start_table"].pop(), 2, "replan.start_table"),
        (lambda r: r["start_table"][0][0].__setitem__(0, 0.1), 2, "float32"),
        (lambda r: r.__setitem__("start_solved", 1e9), 2, "replan.start_solved"),
    ],
)
def test_a_damaged_replan_record_is_refused_in_one_line(
    replan_lib, tmp_path, capsys, edit, code, words
):
    prof, build = replan_lib
    copy = tmp_path / "lib"
    shutil.copytree(build, copy)
    path = copy / "small_lib.json"
    doc = json.loads(path.read_text())
    edit(doc["replan"])
    doc.pop("checksum")
    path.write_text(dumps_manifest(doc, LIBRARY_FORMAT))
    capsys.readouterr()
    got = main(["verify", str(copy)])  # the stream stops earlier: the record does not vouch
    err = capsys.readouterr().err.strip()
    assert got == code and words in err and len(err.splitlines()) == 1, err


def test_a_tampered_but_whole_manifest_is_refused_before_the_replan_runs(
    replan_lib, tmp_path, capsys
):
    """A table changed (the manifest's checksum redone, its verification record kept): the
    record no longer vouches for it, and the stream stops there (exit 4) without a word of
    the re-plan."""
    prof, build = replan_lib
    copy = tmp_path / "lib"
    shutil.copytree(build, copy)
    path = copy / "small_lib.json"
    doc = json.loads(path.read_text())
    doc["replan"]["tables"]["mass"] = 0.0
    doc.pop("checksum")
    path.write_text(dumps_manifest(doc, LIBRARY_FORMAT))
    capsys.readouterr()
    got = main(["stream", str(copy), "--profile", prof, "--liftoff",
                "psi0=0,l0=0,theta0=0,T=1", "--goal", "psi=-0.5,l=0.1,theta=0.03",
                "--dry-run", "--log", str(tmp_path / "x.log")])  # fmt: skip
    captured = capsys.readouterr()
    assert got == 4 and "other contents" in captured.err and "re-planned" not in captured.out
