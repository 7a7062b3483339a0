"""The sensitivity of theta(T) to the robot (issue 22, item 1) against finite differences
of an independent simulation: solve_ivp on eq. 3 written out here, with the controls'
polynomials evaluated by numpy."""

import math

import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly
from scipy.integrate import solve_ivp

from hopper_fw.planner.planfile import read_plan
from hopper_fw.planner.sensitivity import Sensitivity, sensitivity

from .conftest import GOLDEN_PLAN


@pytest.fixture(scope="module")
def paper():
    return read_plan(GOLDEN_PLAN).entry.trajectory


def _theta_end(traj, inertia, mass, d):
    """theta(T) of ``traj``'s controls on a robot of ``inertia``, ``mass`` and ``d``."""
    c1 = np.asarray(traj.psi_poly)
    c2 = np.asarray(traj.l_poly)
    T = traj.duration

    def rhs(t, q):
        tau = t / T
        u1, u2 = npoly.polyval(tau, c1), npoly.polyval(tau, c2)
        s = q[1] + d
        return (u1, u2, -mass * s * s / (inertia + mass * s * s) * u1)

    q0 = [traj.start.psi, traj.start.l, traj.start.theta]
    sol = solve_ivp(rhs, (0.0, T), q0, method="DOP853", rtol=1e-13, atol=1e-15)
    return float(sol.y[2, -1])


def test_the_paper_plan_s_sensitivity_matches_finite_differences(paper):
    """Within 1 % (the issue's bound); central differences of 1e-4 relative."""
    robot = paper.robot
    inertia, mass, d = robot.body_inertia, robot.leg_mass, robot.upper_leg_length
    sens = sensitivity(paper)
    assert isinstance(sens, Sensitivity) and sens.ratio == pytest.approx(inertia / mass)
    h = 1e-4
    r = inertia / mass
    fd_r = (
        _theta_end(paper, inertia * (1 + h), mass, d)
        - _theta_end(paper, inertia * (1 - h), mass, d)
    ) / (2 * h * r)
    fd_d = (
        _theta_end(paper, inertia, mass, d * (1 + h))
        - _theta_end(paper, inertia, mass, d * (1 - h))
    ) / (2 * h * d)
    # the issue asks for 1 %; central differences of 1e-4 and solve_ivp at 1e-13 agree to 1e-6
    assert sens.inertia_ratio == pytest.approx(fd_r, rel=1e-6)
    assert sens.upper_leg_length == pytest.approx(fd_d, rel=1e-6)
    print(
        f"paper: dtheta/d(I/m) {sens.inertia_ratio:.6g} rad/m^2 (finite differences"
        f" {fd_r:.6g}), dtheta/dd {sens.upper_leg_length:.6g} rad/m ({fd_d:.6g})"
    )
    assert sens.late_touchdown == 0.0  # the motors have stopped: exactly, by the zero ends


def test_the_first_order_miss_is_the_simulated_miss_of_a_10_percent_error(paper):
    """The issue's measurement: a 10 % error in I, m or d makes the optimal plan miss
    theta by about a degree; the first-order miss agrees with simulation to within the
    second-order term (here 10 % of it)."""
    robot = paper.robot
    inertia, mass, d = robot.body_inertia, robot.leg_mass, robot.upper_leg_length
    sens = sensitivity(paper)
    nominal = _theta_end(paper, inertia, mass, d)
    misses = {
        "I": abs(_theta_end(paper, 1.1 * inertia, mass, d) - nominal),
        "m": abs(_theta_end(paper, inertia, 1.1 * mass, d) - nominal),
        "d": abs(_theta_end(paper, inertia, mass, 1.1 * d) - nominal),
    }
    first = sens.miss(0.10)
    assert first["both"] == first["inertia_ratio"] + first["upper_leg_length"]
    # I/m off by +10 % (I) and by 1/1.1 - 1 (m); d by 10 %
    assert misses["I"] == pytest.approx(first["inertia_ratio"], rel=0.1)
    assert misses["m"] == pytest.approx(first["inertia_ratio"] / 1.1, rel=0.1)
    assert misses["d"] == pytest.approx(first["upper_leg_length"], rel=0.1)
    deg = {k: math.degrees(v) for k, v in misses.items()}
    assert all(0.5 < v < 2.0 for v in deg.values()), deg  # about a degree each
    print(
        "paper, 10 % errors: simulated miss "
        + ", ".join(f"{k} {v:.3f} deg" for k, v in deg.items())
        + f"; first order I/m {math.degrees(first['inertia_ratio']):.3f} deg,"
        f" d {math.degrees(first['upper_leg_length']):.3f} deg"
    )


def test_an_early_touchdown_costs_the_square_of_how_early(paper):
    sens = sensitivity(paper)
    T = paper.duration
    full = paper.final_state()
    for delta in (0.01, 0.02):  # the same controls, the flight cut delta s short
        moved = paper.at_time(T - delta, nodes=512)[0][2] - full[2]
        assert moved == pytest.approx(sens.early_touchdown * delta**2, rel=0.05), (delta, moved)


def test_plan_writes_and_prints_the_sensitivity_and_readers_check_it(tmp_path, capsys):
    """`plan` records result.sensitivity (the derivatives, and the first-order miss at
    10 %) and prints it; a re-signed plan whose record has the wrong type is refused in
    one line naming the key."""
    import json

    from hopper_fw.cli import main
    from hopper_fw.fileio import content_checksum

    from .conftest import PAPER_PROFILE

    out = tmp_path / "p.plan.json"
    assert main(["plan", PAPER_PROFILE, "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "  sensitivity     dtheta/d(I/m) " in printed and "  miss at 10%     I/m " in printed
    doc = json.loads(out.read_text())
    sens = sensitivity(read_plan(out).entry.trajectory)
    assert doc["result"]["sensitivity"] == json.loads(json.dumps(sens.as_dict()))
    assert doc["result"]["sensitivity"]["late_touchdown"] == 0.0
    assert math.degrees(doc["result"]["sensitivity"]["miss"]["both"]) > 1.0
    doc["result"]["sensitivity"]["miss"]["both"] = "small"
    del doc["checksum"]
    doc["checksum"] = content_checksum(doc)
    bad = tmp_path / "bad.plan.json"
    bad.write_text(json.dumps(doc))
    assert main(["compile", str(bad), "--profile", PAPER_PROFILE, "-o", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "result.sensitivity.miss.both" in err and err.count("\n") == 1, err


def test_the_manifest_and_verify_report_the_sensitivity(golden_build, small_build):
    """The manifest records the plan's sensitivity (a single build's, and each library
    maneuver's, as the library plan file does); verify reports the sensitivity of what the
    table plays (zero-order hold), which is the plan's within 1e-4, and records it."""
    import json

    from hopper_fw.planner.sensitivity import DEFAULT_RELATIVE

    paper = read_plan(GOLDEN_PLAN).entry.trajectory
    man = json.loads((golden_build / "paper_example.json").read_text())
    want = json.loads(json.dumps(sensitivity(paper).as_dict()))
    assert man["sensitivity"] == want
    played = man["verification"]["sensitivity"]
    for key in ("inertia_ratio", "upper_leg_length"):
        assert played[key] == pytest.approx(want[key], rel=1e-4)
        assert played[key] != want[key]  # computed from the table, not copied
    assert played["relative_error"] == DEFAULT_RELATIVE and played["maneuver"] == 0

    lib = json.loads((small_build / "small_lib.json").read_text())
    plan = read_plan(small_build / "small_lib.plan.json")
    doc = json.loads((small_build / "small_lib.plan.json").read_text())
    for e, m, entry in zip(plan.planned, lib["maneuvers"], doc["maneuvers"], strict=True):
        s = json.loads(json.dumps(sensitivity(e.trajectory).as_dict()))
        assert m["sensitivity"] == s == entry["sensitivity"]
    worst = max(lib["maneuvers"], key=lambda m: m["sensitivity"]["miss"]["both"])
    rec = lib["verification"]["sensitivity"]
    assert rec["maneuver"] == worst["index"]
    assert rec["miss"]["both"] == pytest.approx(worst["sensitivity"]["miss"]["both"], rel=1e-4)


def test_a_malformed_manifest_sensitivity_is_refused(golden_build, tmp_path, capsys):
    import json
    import shutil

    from hopper_fw.cli import main
    from hopper_fw.fileio import content_checksum

    build = tmp_path / "b"
    shutil.copytree(golden_build, build)
    path = build / "paper_example.json"
    doc = json.loads(path.read_text())
    doc["sensitivity"]["inertia_ratio"] = None
    del doc["checksum"]
    doc["checksum"] = content_checksum(doc)
    path.write_text(json.dumps(doc))
    assert main(["verify", str(build), "--no-record"]) == 2
    err = capsys.readouterr().err
    assert "sensitivity.inertia_ratio" in err and err.count("\n") == 1, err


def test_model_error_states_the_relative_error_of_the_printed_miss(golden_build, tmp_path, capsys):
    """plan and verify print the first-order miss for --model-error PCT (10 % unless
    given): linear in it; verify records it; 0 or more than 100 is refused (exit 2)."""
    import shutil

    from hopper_fw.cli import main

    build = tmp_path / "b"
    shutil.copytree(golden_build, build)
    sens = sensitivity(read_plan(GOLDEN_PLAN).entry.trajectory)
    assert main(["verify", str(build), "--model-error", "20"]) == 0
    out = capsys.readouterr().out
    both = math.degrees(sens.miss(0.20)["both"])
    assert "first-order miss at 20%: " in out and f"both {both:.3f} deg" in out, out
    import json

    record = json.loads((build / "paper_example.json").read_text())["verification"]
    assert record["sensitivity"]["relative_error"] == 0.20
    for bad in ("0", "101", "nan"):
        assert main(["verify", str(build), "--model-error", bad]) == 2
        assert capsys.readouterr().err.count("\n") == 1
