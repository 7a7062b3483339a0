"""Robust plans (issue 22, item 2): the nominal goal exact, theta(T) held over a box of
robots.  The corners are re-simulated here independently of the planner: solve_ivp on
eq. 3 written out below, with the controls' polynomials evaluated by numpy."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly
from scipy.integrate import solve_ivp

from hopper_fw.errors import InputError, ProfileError
from hopper_fw.planner.config import ROBUST_TOLERANCE, RobustOptions
from hopper_fw.planner.planfile import loads_plan, read_plan
from hopper_fw.planner.sensitivity import sensitivity
from hopper_fw.planner.solve import plan
from hopper_fw.profile import load_profile, parse_profile

from .conftest import PAPER_PROFILE, PROFILES, SMALL_LIBRARY

ROBUST_PROFILE = f"{PROFILES}/paper_robust.yaml"
PAPER_BOX = RobustOptions(0.10, 0.01, ("inertia_ratio",))
"""The issue's box: I/m within 10 %, d within 1 cm; the default tolerance."""


def _theta_end(traj, inertia, mass, d):
    """theta(T) of ``traj``'s controls on a robot of ``inertia``, ``mass`` and ``d``."""
    c1, c2, T = np.asarray(traj.psi_poly), np.asarray(traj.l_poly), traj.duration

    def rhs(t, q):
        u1, u2 = npoly.polyval(t / T, c1), npoly.polyval(t / T, c2)
        s = q[1] + d
        return (u1, u2, -mass * s * s / (inertia + mass * s * s) * u1)

    q0 = [traj.start.psi, traj.start.l, traj.start.theta]
    sol = solve_ivp(rhs, (0.0, T), q0, method="DOP853", rtol=1e-13, atol=1e-15)
    return float(sol.y[2, -1])


def _corner_misses(traj, goal_theta, dr, dd):
    """|theta(T) - theta_f| (rad) at the box's 4 corners, I/m moved through I."""
    rb = traj.robot
    r, m, d = rb.body_inertia / rb.leg_mass, rb.leg_mass, rb.upper_leg_length
    return [
        abs(_theta_end(traj, (r + i * dr) * m, m, d + j * dd) - goal_theta)
        for i in (1, -1)
        for j in (1, -1)
    ]


@pytest.fixture(scope="module")
def paper():
    return load_profile(PAPER_PROFILE)


@pytest.fixture(scope="module")
def robust_paper():
    """The shipped robust paper plan (profiles/paper_robust.yaml) and its profile."""
    profile = load_profile(ROBUST_PROFILE)
    return profile, plan(profile.maneuver, profile.planner)


@pytest.fixture(scope="module")
def weighted(paper):
    """Weight-mode plans of the paper maneuver, two weights."""
    out = {}
    for w in (1e4, 1e6):
        options = RobustOptions(0.10, 0.01, ("inertia_ratio",), weight=w)
        out[w] = plan(paper.maneuver, replace(paper.planner, robust=options))
    return out


# --- the schema --------------------------------------------------------------------


def _robust_profile(section: str) -> str:
    base = open(PAPER_PROFILE).read()
    return base.replace("  penalty: 1.0e4\n", "  penalty: 1.0e4\n  robust: " + section + "\n")


def test_the_shipped_profile_reads_as_the_issue_s_box():
    options = load_profile(ROBUST_PROFILE).planner.robust
    assert options == PAPER_BOX and options.mode == "tolerance"
    assert options.tolerance == ROBUST_TOLERANCE == math.radians(0.01)
    assert options.box(16.66 / 10.0, 0.5) == pytest.approx((0.1666, 0.01))


@pytest.mark.parametrize(
    "section,expected",
    [
        ("{inertia_ratio: 0.2}", RobustOptions(0.2)),
        ("{upper_leg_length: 2 %, weight: 10}",
         RobustOptions(0, 0.02, ("upper_leg_length",), None, 10.0)),
        ("{inertia_ratio: 5%, tolerance: 0.001}",
         RobustOptions(0.05, 0, ("inertia_ratio",), 0.001)),
        ("{inertia_ratio: 0.1, tolerance: 0}", RobustOptions(0.1, tolerance=0.0)),
        ("{inertia_ratio: 0.1, tolerance: 0.5 deg}",
         RobustOptions(0.1, tolerance=math.radians(0.5))),
    ],
)  # fmt: skip
def test_robust_sections_that_read(section, expected):
    assert parse_profile(_robust_profile(section), "p.yaml").planner.robust == expected


@pytest.mark.parametrize(
    "section,words",
    [
        ("{inertia_ratio: -0.1}", "planner.robust.inertia_ratio: must be >= 0"),
        ("{inertia_ratio: ten}", "planner.robust.inertia_ratio: expected a number"),
        ("{inertia_ratio: x %}", "planner.robust.inertia_ratio: expected a number before '%'"),
        ("{inertia_ratio: 100 %}", "planner.robust.inertia_ratio: must be in [0, 0.99]"),
        ("{inertia_ratio: 2.0}", "planner.robust.inertia_ratio: 2 reaches past zero from 1.666"),
        ("{upper_leg_length: 0.6}", "planner.robust.upper_leg_length: 0.6 reaches past zero"),
        ("{inertia_ratio: 0.1, tolerance: -1 deg}", "planner.robust.tolerance: must be in [0"),
        ("{inertia_ratio: 0.1, tolerance: 1 m}", "planner.robust.tolerance: unknown unit 'm'"),
        ("{inertia_ratio: 0.1, weight: 0}", "planner.robust.weight: must be > 0"),
        ("{inertia_ratio: 0.1, weight: 1, tolerance: 0.01}", "give tolerance or weight, not both"),
        ("{}", "planner.robust: a box of no width"),
        ("{inertia_ratio: 0}", "planner.robust: a box of no width"),
        ("{inertia: 0.1}", "planner.robust.inertia: unknown key (did you mean 'inertia_ratio'?)"),
        ("[0.1, 0.01]", "planner.robust: expected a mapping of keys"),
    ],
)
def test_bad_robust_sections_are_refused_naming_the_key(section, words):
    with pytest.raises(ProfileError) as info:
        parse_profile(_robust_profile(section), "p.yaml")
    assert words in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_the_paper_method_cannot_be_robust(capsys):
    text = _robust_profile("{inertia_ratio: 0.1}").replace("method: refined", "method: paper")
    with pytest.raises(ProfileError, match="planner.robust: a robust plan needs method: refined"):
        parse_profile(text, "p.yaml")
    with pytest.raises(InputError, match="robust: a robust plan needs method: refined"):
        load_profile(ROBUST_PROFILE).with_overrides(method="paper")


# --- the plan ----------------------------------------------------------------------


def test_the_robust_plan_meets_the_nominal_goal_exactly_with_zero_ends(robust_paper):
    profile, r = robust_paper
    traj = r.trajectory
    assert traj.psi_poly[0] == traj.l_poly[0] == 0.0
    assert npoly.polyval(1.0, traj.psi_poly) == 0.0 and math.fsum(traj.l_poly) == 0.0
    sim = traj.simulate()  # the nominal robot
    assert np.max(np.abs(sim.y[:, -1] - profile.maneuver.goal.as_array())) <= 1e-9
    assert r.terminal_error <= 1e-9


def test_the_first_order_miss_is_within_the_tolerance(robust_paper):
    profile, r = robust_paper
    sens = sensitivity(r.trajectory)
    dr, dd = r.robust.box
    first = abs(sens.inertia_ratio) * dr + abs(sens.upper_leg_length) * dd
    assert first == pytest.approx(r.robust.first_order, rel=1e-12)
    assert first <= profile.planner.robust.tolerance
    assert first >= 0.99 * profile.planner.robust.tolerance  # the tolerance binds: it costs


def test_the_robust_paper_plan_holds_0_05_deg_at_the_corners(robust_paper, paper):
    """The issue's done-when line, by an independent simulation: at most 0.05 deg at each
    corner of I/m +-10 %, d +-1 cm, where the nominal optimum misses by about a degree;
    the energy ratio is recorded and > 1."""
    profile, r = robust_paper
    dr, dd = 0.1 * 16.66 / 10.0, 0.01
    misses = _corner_misses(r.trajectory, profile.maneuver.goal.theta, dr, dd)
    assert max(misses) <= math.radians(0.05), [math.degrees(m) for m in misses]
    # the planner's own re-simulation of the corners agrees
    assert np.abs(r.robust.corners) == pytest.approx(misses, abs=1e-9)
    nominal = plan(paper.maneuver, paper.planner)
    before = _corner_misses(nominal.trajectory, profile.maneuver.goal.theta, dr, dd)
    assert max(before) > math.radians(0.5)
    assert r.robust.nominal_energy == pytest.approx(nominal.energy, rel=1e-9)
    ratio = r.robust.energy_ratio
    assert ratio == pytest.approx(r.energy / nominal.energy, rel=1e-9) and ratio > 1.0
    print(
        f"robust paper plan: corners {', '.join(f'{math.degrees(m):.4f}' for m in misses)} deg"
        f" (nominal: worst {math.degrees(max(before)):.3f} deg); energy {r.energy:.6g} ="
        f" {ratio:.3f} x the nominal {nominal.energy:.6g}"
    )


def test_a_larger_weight_misses_less_at_more_energy(weighted):
    low, high = weighted[1e4].robust, weighted[1e6].robust
    assert low.options.mode == high.options.mode == "weight"
    assert high.first_order < low.first_order and high.worst_corner < low.worst_corner
    assert 1.0 <= low.energy_ratio < high.energy_ratio
    for r in weighted.values():
        assert r.terminal_error <= 1e-9


# --- the plan file -----------------------------------------------------------------


def test_the_plan_file_records_the_robust_plan_and_round_trips(tmp_path, robust_paper):
    from hopper_fw.planner.planfile import dumps_plan, plan_document

    profile, r = robust_paper
    text = dumps_plan(r, profile.name, profile.sha256)
    assert text == dumps_plan(r, profile.name, profile.sha256)  # the same bytes
    doc = json.loads(text)
    rec = doc["result"]["robust"]
    assert rec == json.loads(json.dumps(r.robust.as_dict()))
    assert rec["mode"] == "tolerance" and rec["tolerance"] == ROBUST_TOLERANCE
    assert rec["box"] == {"inertia_ratio": pytest.approx(0.1666), "upper_leg_length": 0.01}
    assert len(rec["corner_miss"]) == 4 and rec["worst_corner_miss"] <= math.radians(0.05)
    assert rec["energy_ratio"] > 1.0
    assert doc["planner"]["robust"] == PAPER_BOX.as_dict()
    back = loads_plan(text, "p.plan.json").entry
    assert back.trajectory.psi_poly == r.trajectory.psi_poly
    assert back.trajectory.l_poly == r.trajectory.l_poly
    # a nominal plan has no robust record at all
    nominal = plan_document(replace(r, robust=None), profile.name)
    assert "robust" not in nominal["result"]


@pytest.mark.parametrize(
    "edit,key",
    [
        (lambda rec: rec.pop("corner_miss"), "result.robust.corner_miss: missing"),
        (lambda rec: rec.update(mode="both"), "result.robust.mode: expected one of"),
        (lambda rec: rec.update(energy_ratio="big"), "result.robust.energy_ratio"),
        (lambda rec: rec["corner_miss"].pop(), "result.robust.corner_miss: expected the box's 4"),
        (lambda rec: rec["box"].update(upper_leg_length=None), "result.robust.box.upper_leg"),
        (lambda rec: rec.update(tolerance=[1]), "result.robust.tolerance"),
    ],
)
def test_the_reader_refuses_a_malformed_robust_record(robust_paper, edit, key):
    from hopper_fw.errors import PlanFileError
    from hopper_fw.fileio import content_checksum
    from hopper_fw.planner.planfile import plan_document

    profile, r = robust_paper
    doc = plan_document(r, profile.name)
    edit(doc["result"]["robust"])
    del doc["checksum"]
    doc["checksum"] = content_checksum(doc)  # re-signed: the check is of the field
    with pytest.raises(PlanFileError) as info:
        loads_plan(json.dumps(doc), "bad.plan.json")
    assert key in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_plan_and_build_print_the_robust_figures(tmp_path, capsys):
    from hopper_fw.cli import main

    out = tmp_path / "p.plan.json"
    assert main(["plan", ROBUST_PROFILE, "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "  robust          I/m +-0.1666 m^2, d +-0.01 m (first order <= 0.01 deg): energy " in (
        printed
    )
    assert "  robust miss     first order 0.0100 deg, at the corners 0.03" in printed
    assert read_plan(out).entry.energy > 1.0
    assert main(["build", ROBUST_PROFILE, "-o", str(tmp_path / "b")]) == 0
    assert "  robust miss     first order 0.0100 deg" in capsys.readouterr().out


def test_bad_robust_input_is_one_line_and_exit_2(tmp_path, capsys):
    from hopper_fw.cli import main

    bad = tmp_path / "bad.yaml"
    bad.write_text(_robust_profile("{inertia_ratio: 10 %, weight: 1, tolerance: 0.01 deg}"))
    assert main(["plan", str(bad), "-o", str(tmp_path / "p.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "planner.robust.weight: give tolerance or weight" in err, err
    assert main(["plan", ROBUST_PROFILE, "--method", "paper", "-o", str(tmp_path / "q")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "robust plan needs method: refined" in err, err


# --- a library ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def robust_library(tmp_path_factory):
    """The tests' 3 x 2 library, robust to I/m 10 % and d 1 cm, planned through the CLI."""
    from hopper_fw.cli import main

    text = (
        open(SMALL_LIBRARY)
        .read()
        .replace(
            "  penalty: 1.0e4\n",
            "  penalty: 1.0e4\n  robust: {inertia_ratio: 10 %, upper_leg_length: 0.01}\n",
        )
    )
    d = tmp_path_factory.mktemp("robust-lib")
    (d / "lib.yaml").write_text(text)
    assert main(["plan", str(d / "lib.yaml"), "-o", str(d / "lib.plan.json")]) == 0
    return d / "lib.yaml", d / "lib.plan.json"


def test_a_robust_library_plans_every_entry_robustly(robust_library, capsys):
    profile_path, plan_path = robust_library
    profile = load_profile(profile_path)
    doc = json.loads(plan_path.read_text())
    plans = read_plan(plan_path)
    assert doc["planner"]["robust"] == PAPER_BOX.as_dict()
    assert doc["planner"]["batch"]["continued"] >= 1  # warm starts from neighbours
    dr, dd = 0.1 * 1.666, 0.01
    for entry, e in zip(plans.entries, doc["maneuvers"], strict=True):
        rec = e["robust"]
        assert set(rec) == {"first_order_miss", "worst_corner_miss", "energy_ratio"}
        assert rec["first_order_miss"] <= profile.planner.robust.tolerance
        assert rec["energy_ratio"] >= 1.0
        traj = entry.trajectory
        misses = _corner_misses(traj, entry.maneuver.goal.theta, dr, dd)
        assert max(misses) == pytest.approx(rec["worst_corner_miss"], abs=1e-9)
        sim = traj.simulate()
        assert np.max(np.abs(sim.y[:, -1] - entry.maneuver.goal.as_array())) <= 1e-9


def test_the_reader_refuses_a_malformed_robust_library_entry(robust_library):
    from hopper_fw.errors import PlanFileError
    from hopper_fw.fileio import content_checksum

    doc = json.loads(robust_library[1].read_text())
    doc["maneuvers"][2]["robust"].pop("energy_ratio")
    del doc["checksum"]
    doc["checksum"] = content_checksum(doc)
    with pytest.raises(PlanFileError, match=r"maneuvers\[2\]\.robust\.energy_ratio: missing"):
        loads_plan(json.dumps(doc), "bad.plan.json")


def test_the_box_miss_gradient_is_the_finite_difference_one(robust_paper):
    """a(z), b(z)'s analytic Jacobian against central differences, at the robust optimum
    and the nominal one; and a, b themselves against the sensitivity's quadrature."""
    from hopper_fw.planner.refine import Refiner
    from hopper_fw.planner.robust import BoxMiss

    profile, r = robust_paper
    refiner = Refiner(profile.planner.parametrization.zero_end, profile.maneuver, r.config.refine)
    miss = BoxMiss(refiner, r.robust.box)
    rng = np.random.default_rng(0)
    for z in (r.x, r.x + 0.1 * rng.normal(size=r.x.shape)):
        _, jac = miss.evaluate(z)
        h = 1e-6
        fd = np.array(
            [
                (miss.evaluate(z + h * e)[0] - miss.evaluate(z - h * e)[0]) / (2 * h)
                for e in np.eye(len(z))
            ]
        ).T
        assert np.max(np.abs(fd - jac)) <= 1e-7 * np.max(np.abs(jac))
    sens = sensitivity(r.trajectory)
    (a, b), _ = miss.evaluate(r.x)
    assert a == pytest.approx(sens.inertia_ratio * r.robust.box[0], abs=1e-12)
    assert b == pytest.approx(sens.upper_leg_length * r.robust.box[1], abs=1e-12)


def test_a_box_the_limits_cannot_hold_fails_in_one_line_exit_3(tmp_path, capsys):
    """touchdown_prep's optimum has all three limits active: no plan within them moves its
    first-order miss (about 0.97 deg) to 0.01 deg; said as a planning failure."""
    from hopper_fw.cli import main

    text = open(f"{PROFILES}/touchdown_prep.yaml").read()
    assert "  penalty: 1.0e5\n" in text
    robust = "  penalty: 1.0e5\n  robust: {inertia_ratio: 10 %, upper_leg_length: 0.01}\n"
    (tmp_path / "td.yaml").write_text(text.replace("  penalty: 1.0e5\n", robust))
    assert main(["plan", str(tmp_path / "td.yaml"), "-o", str(tmp_path / "td.json")]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no robust plan (first-order miss over the box within" in err
    assert "reached a first-order miss of 0.9" in err, err
    assert not (tmp_path / "td.json").exists()


def test_compile_refuses_a_plan_made_for_another_box(tmp_path, capsys):
    """A nominal plan with a robust profile, and a robust plan with the nominal profile or
    another box, are another version of the profile: refused in one line (exit 2)."""
    from hopper_fw.cli import main

    from .conftest import GOLDEN_PLAN

    robust = tmp_path / "paper_example.yaml"  # the golden plan's name, with a box
    text = open(ROBUST_PROFILE).read()  # its l LSB fits the robust plan
    robust.write_text(text.replace("name: paper_robust", "name: paper_example"))
    assert main(["compile", GOLDEN_PLAN, "--profile", str(robust), "-o", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "robust.inertia_ratio: profile 0.1, file None" in err and err.count("\n") == 1, err
    out = tmp_path / "r.plan.json"
    assert main(["plan", str(robust), "-o", str(out)]) == 0
    other = tmp_path / "other.yaml"
    other.write_text(
        robust.read_text().replace("upper_leg_length: 0.01 ", "upper_leg_length: 2 % ")
    )
    for profile, words in ((PAPER_PROFILE, "robust: profile None"), (other, "upper_leg_length")):
        capsys.readouterr()
        assert (
            main(["compile", str(out), "--profile", str(profile), "-o", str(tmp_path / "b")]) == 2
        )
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1, err
    assert main(["compile", str(out), "--profile", str(robust), "-o", str(tmp_path / "c")]) == 0


def test_a_robust_build_records_its_box_and_stream_refuses_another(tmp_path, capsys):
    """The manifest records the box (its plan's planner.robust); stream and dbc refuse a
    profile without that box (one line, exit 2) and take the one it was built from."""
    import json

    from hopper_fw.cli import main

    build = tmp_path / "build"
    assert main(["build", ROBUST_PROFILE, "-o", str(build)]) == 0
    doc = json.loads((build / "paper_robust.json").read_text())
    assert doc["robust"]["inertia_ratio"] == 0.1 and doc["robust"]["mode"] == "tolerance"
    nominal = tmp_path / "nominal.yaml"
    text = open(ROBUST_PROFILE).read()
    nominal.write_text(text[: text.index("  robust:")] + text[text.index("firmware:") :])
    log = tmp_path / "run.log"
    capsys.readouterr()
    for profile, code in ((nominal, 2), (ROBUST_PROFILE, 0)):
        args = ["stream", str(build), "--profile", str(profile), "--dry-run", "--log", str(log)]
        assert main(args) == code
        err = capsys.readouterr().err
        assert ("robust: profile None" in err and err.count("\n") == 1) == (code == 2), err
    dbc = ["dbc", "--profile", str(nominal), "--build", str(build), "-o", str(tmp_path / "x.dbc")]
    assert main(dbc) == 2
