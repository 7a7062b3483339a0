#!/usr/bin/env python3
"""Robust-plan benchmark (issue 22, item 2): every figure measured in this one run.

    .venv/bin/python tools/bench_robust.py [--plot OUT.png]

1. every shipped single-maneuver profile (profiles/*.yaml without a library section),
   planned nominally and robustly for the default box (I/m +-10 %, d +-1 cm, the default
   first-order tolerance): energies and their ratio, and the worst theta(T) miss at the
   box's 4 corners, re-simulated with solve_ivp (DOP853, rtol 1e-12) on the corner robot;
2. the trade-off on the paper example: five first-order tolerances, the miss at the
   corners against the energy, as a table (and, with --plot, a figure: needs matplotlib,
   the ``plot`` extra).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

from hopper_fw.errors import PlanningError
from hopper_fw.planner.config import ROBUST_TOLERANCE, RobustOptions
from hopper_fw.planner.result import CORNERS
from hopper_fw.planner.robust import box_of, corner_robot
from hopper_fw.planner.solve import plan
from hopper_fw.planner.trajectory import Trajectory
from hopper_fw.profile import load_profile

ROOT = Path(__file__).resolve().parent.parent
BOX = RobustOptions(0.10, 0.01, ("inertia_ratio",))
"""The default box: I/m within 10 %, d within 1 cm (the default tolerance)."""
TRADE = (1.0, 0.3, 0.1, 0.03, 0.01)
"""The trade-off's first-order tolerances (deg)."""


def corner_miss(traj: Trajectory, theta_goal: float, box: tuple[float, float]) -> float:
    """The worst |theta(T) - theta_f| (rad) over the box's corners, by solve_ivp."""
    worst = 0.0
    for corner in CORNERS:
        moved = replace(traj, robot=corner_robot(traj.robot, box, corner))
        worst = max(worst, abs(float(moved.simulate().y[2, -1]) - theta_goal))
    return worst


def timed_plan(maneuver, config):
    start = time.perf_counter()
    try:
        return plan(maneuver, config), time.perf_counter() - start
    except PlanningError as exc:
        return exc, time.perf_counter() - start


def profiles_table() -> list[str]:
    """Nominal against robust, one row per shipped single-maneuver profile."""
    rows = [
        f"{'profile':<18} {'nominal E':>10} {'robust E':>10} {'ratio':>8} {'nominal miss':>13}"
        f" {'robust miss':>12} {'first order':>12} {'robust s':>9}",
        f"{'':<18} {'':>10} {'':>10} {'':>8} {'deg (corners)':>13} {'deg (corners)':>12}"
        f" {'deg':>12} {'':>9}",
    ]
    for path in sorted((ROOT / "profiles").glob("*.yaml")):
        profile = load_profile(path)
        if profile.library is not None:
            continue
        m, cfg = profile.maneuver, replace(profile.planner, robust=None)
        box = box_of(BOX, m)
        nominal, _ = timed_plan(m, cfg)
        robust, seconds = timed_plan(m, replace(cfg, robust=BOX))
        before = math.degrees(corner_miss(nominal.trajectory, m.goal.theta, box))
        if isinstance(robust, PlanningError):
            rows.append(
                f"{profile.name:<18} {nominal.energy:>10.5g} {'-':>10} {'-':>8} {before:>13.4f}"
                f"  no robust plan: {robust}"
            )
            continue
        after = math.degrees(corner_miss(robust.trajectory, m.goal.theta, box))
        rows.append(
            f"{profile.name:<18} {nominal.energy:>10.5g} {robust.energy:>10.5g}"
            f" {robust.robust.energy_ratio:>8.3f} {before:>13.4f} {after:>12.4f}"
            f" {math.degrees(robust.robust.first_order):>12.4f} {seconds:>9.2f}"
        )
    return rows


def trade_off() -> tuple[list[str], list[tuple[float, float, float, float]]]:
    """The paper example at each tolerance of :data:`TRADE`: rows of text and
    (tolerance deg, first order deg, corner miss deg, energy ratio)."""
    profile = load_profile(ROOT / "profiles" / "paper_example.yaml")
    m, cfg = profile.maneuver, profile.planner
    box = box_of(BOX, m)
    nominal = plan(m, cfg)
    start = math.degrees(corner_miss(nominal.trajectory, m.goal.theta, box))
    points = [(math.inf, math.nan, start, 1.0)]
    rows = [
        f"{'tolerance deg':>13} {'first order deg':>15} {'corner miss deg':>15} {'energy':>10}"
        f" {'ratio':>8}",
        f"{'(nominal)':>13} {'':>15} {start:>15.4f} {nominal.energy:>10.5g} {1.0:>8.3f}",
    ]
    for tol in TRADE:
        r = plan(m, replace(cfg, robust=replace(BOX, tolerance=math.radians(tol))))
        miss = math.degrees(corner_miss(r.trajectory, m.goal.theta, box))
        first = math.degrees(r.robust.first_order)
        points.append((tol, first, miss, r.robust.energy_ratio))
        rows.append(
            f"{tol:>13g} {first:>15.4f} {miss:>15.4f} {r.energy:>10.5g}"
            f" {r.robust.energy_ratio:>8.3f}"
        )
    return rows, points


def draw(points, out: str) -> None:
    try:
        import matplotlib
    except ImportError:
        sys.exit("--plot needs matplotlib; install it with: pip install 'hopper-fw[plot]'")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ratio = [p[3] for p in points]
    ax.plot(ratio, [p[2] for p in points], "o-", label="worst miss at the corners (solve_ivp)")
    ax.plot(ratio[1:], [p[1] for p in points[1:]], "s--", label="first-order worst miss")
    for tol, _, miss, r in points[1:]:
        ax.annotate(f"tol {tol:g} deg", (r, miss), textcoords="offset points", xytext=(6, 4))
    ax.axhline(0.05, color="k", lw=0.6, ls=":", label="0.05 deg")
    ax.set_yscale("log")
    ax.set_xlabel("energy / nominal optimum's")
    ax.set_ylabel(r"$|\theta(T) - \theta_f|$ (deg)")
    ax.set_title("paper example, I/m ±10 %, d ±1 cm: miss against energy")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=100, metadata={"Software": None})
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", metavar="OUT.png", help="draw the trade-off curve")
    args = ap.parse_args(argv)
    print(
        f"box: I/m +-{BOX.inertia_ratio:.0%}, d +-{BOX.upper_leg_length:g} m; robust plans hold"
        f" the first-order miss within {math.degrees(ROBUST_TOLERANCE):g} deg"
    )
    print("\n".join(profiles_table()))
    rows, points = trade_off()
    print("\ntrade-off, paper example:")
    print("\n".join(rows))
    if args.plot:
        draw(points, args.plot)
        print(f"trade-off curve written to {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
