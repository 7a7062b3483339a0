"""The ``hopper-fw`` command line: parse, call one library function, write files, map errors.

Exit status: 0 ok, 2 bad input, 3 planning failed, 4 a verification check
failed, 5 streaming aborted, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import time

from hopper_fw import __version__
from hopper_fw.errors import HopperError

EXIT_INTERRUPTED = 130


class _Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self) -> None:
        self.enabled = sys.stderr.isatty()
        self.shown = False

    def __call__(self, fraction: float, stage: str) -> None:
        if not self.enabled:
            return
        width = 30
        done = int(round(fraction * width))
        sys.stderr.write(f"\r{stage:>6} [{'#' * done}{'.' * (width - done)}] {fraction:4.0%}")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * 50 + "\r")
            sys.stderr.flush()


def _cmd_plan(args) -> int:
    from hopper_fw.fileio import write_atomic
    from hopper_fw.planner import plan_profile
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile).with_overrides(seed=args.seed, method=args.method)
    progress = _Progress()
    start = time.perf_counter()
    try:
        result, text = plan_profile(profile, progress)
    finally:
        progress.close()
    elapsed = time.perf_counter() - start
    out = args.output or f"{profile.name}.plan.json"
    write_atomic(out, text)
    traj = result.trajectory
    peak = traj.peak_rates()
    lo, hi = traj.l_range()
    print(f"{profile.name}: {profile.planner.method} plan written to {out}")
    print(f"  energy          {result.energy:.10g}  (integral of |u|^2 dt)")
    print(f"  terminal error  {result.terminal_error:.3g}  (max |q(T) - qf|, rad or m)")
    print(f"  peak |u|        psi {peak[0]:.6g} rad/s, l {peak[1]:.6g} m/s")
    print(f"  l range         [{lo:.6g}, {hi:.6g}] m")
    print(f"  time            {elapsed * 1e3:.0f} ms ({result.nfev} evaluations)")
    return 0


def _cmd_plot(args) -> int:
    from hopper_fw.planner.planfile import read_plan

    plan = read_plan(args.plan)
    try:
        from hopper_fw.plot import plot_plan
    except ImportError:
        print("hopper-fw plot: needs matplotlib; install it with: pip install 'hopper-fw[plot]'",
              file=sys.stderr)
        return 2
    from hopper_fw.fileio import write_atomic

    out = args.output or f"{plan.name}.png"
    write_atomic(out, plot_plan(plan, fmt=out.rsplit(".", 1)[-1] if "." in out else "png"))
    print(f"{plan.name}: plot written to {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hopper-fw",
        description="Motor commands for the flight phase of a one-legged hopping robot.",
    )
    parser.add_argument("--version", action="version", version=f"hopper-fw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("plan", help="plan a maneuver: profile (YAML) -> plan file (JSON)")
    p.add_argument("profile", help="profile YAML file, e.g. profiles/paper_example.yaml")
    p.add_argument("-o", "--output", metavar="PLAN.json",
                   help="plan file to write (default: NAME.plan.json)")
    p.add_argument("--seed", type=int, help="override planner.pso.seed")
    p.add_argument("--method", choices=("refined", "paper"), help="override planner.method")
    p.set_defaults(func=_cmd_plan)

    p = sub.add_parser("plot", help="plot a plan: configuration and controls over time")
    p.add_argument("plan", help="plan file (JSON)")
    p.add_argument("-o", "--output", metavar="PLOT.png", help="image to write (default NAME.png)")
    p.set_defaults(func=_cmd_plot)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "seed", None) is not None and args.seed < 0:
        parser.error("--seed must be >= 0")
    try:
        return args.func(args)
    except HopperError as exc:
        print(f"hopper-fw {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"hopper-fw {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
