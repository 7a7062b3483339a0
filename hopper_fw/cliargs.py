"""The ``hopper-fw`` command line's arguments: the parser and its value types.

Every command's options, and the one-line errors of a bad value (argparse's, exit 2);
:mod:`hopper_fw.cli` runs what they ask for.
"""

from __future__ import annotations

import argparse
import math
import re

from hopper_fw import __version__
from hopper_fw.checks import escaped

_DIGITS = re.compile(r"[0-9]{1,30}")
_DECIMAL = re.compile(r"-?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]{1,4})?")
"""What a numeric option takes: ASCII digits only (int() and float() also read other
scripts' digits, ``1_0``, surrounding whitespace, a sign, ``nan`` and ``inf``)."""


def ascii_number(text: str) -> float:
    """``text`` as a float if it is a plain ASCII decimal (ValueError otherwise)."""
    if not _DECIMAL.fullmatch(text):
        raise ValueError(text)
    return float(text)


def _ascii_whole(text: str) -> int:
    if not _DIGITS.fullmatch(text):
        raise ValueError(text)
    return int(text)


def _value(parse, rule: str):
    """An argparse type: ``parse(text)``, or the one line 'expected <rule>, got <text>'
    where it fails or gives None."""

    def convert(text: str):
        try:
            value = parse(text)
        except (ValueError, OverflowError):
            value = None
        if value is None:
            raise argparse.ArgumentTypeError(f"expected {rule}, got {text!r}")
        return value

    return convert


def _real(low: float, strict: bool = True, high: float = math.inf):
    def parse(text: str):
        v = ascii_number(text)
        return v if math.isfinite(v) and (v > low if strict else v >= low) and v <= high else None

    return parse


def _whole(low: int, high: int):
    def parse(text: str):
        v = _ascii_whole(text)
        return v if low <= v <= high else None

    return parse


_positive = _value(_real(0.0), "a finite number > 0")
_microseconds = _value(_real(0.0, strict=False), "microseconds >= 0")
_percent = _value(_real(0.0, high=100.0), "a percentage in (0, 100]")
_rate = _value(_real(0.0, high=1e6), "a rate in (0, 1000000] Hz")
_period = _value(_real(1e-3, strict=False, high=10.0), "seconds in [0.001, 10]")
_node_id = _value(_whole(0, 127), "a node id in [0, 127]")
_index = _value(_whole(0, 2**63 - 1), "a whole number >= 0")
_whole_at_least_one = _value(_whole(1, 2**31 - 1), "a whole number >= 1")
_can_id = _value(_whole(0, 0x7FF), "an 11-bit CAN ID in [0, 2047]")
_latency = _value(_whole(0, 2**31 - 1), "microseconds >= 0 or 'off'")
_bitrate = _value(_whole(1, 2**31 - 1), "a bitrate in bit/s (a whole number >= 1)")


def _path(text: str) -> str:
    """A path option's value: an empty one is refused, not taken for 'not given'."""
    if not text:
        raise argparse.ArgumentTypeError("expected a path, got ''")
    return text


def _cpu_latency(text: str) -> int | None:
    return None if text == "off" else _latency(text)


def _seconds_or_off(text: str) -> float | str | None:
    """Seconds > 0, 'off' (None) or 'default' (the protocol's own)."""
    return (
        {"off": None, "default": "default"}[text] if text in ("off", "default") else _positive(text)
    )


STATE_KEYS = ("psi", "l", "theta")
"""--goal's keys with --liftoff: the goal state (rad, m, rad)."""
LIFTOFF_KEYS = ("psi0", "l0", "theta0", "T")
"""--liftoff's keys: the measured state (rad, m, rad) and the flight time (s)."""


def _goal_values(text: str) -> dict[str, float]:
    """``KEY=VALUE,...`` (SI; 'deg' allowed on angles) as key -> value: grid keys, or the
    goal state's (psi, l, theta) for --liftoff."""
    from hopper_fw.library import ANGLE_KEYS, GRID_KEYS

    return _key_values(text, GRID_KEYS + STATE_KEYS, ANGLE_KEYS + ("psi", "theta"))


def _liftoff_values(text: str) -> dict[str, float]:
    """--liftoff's ``psi0=..,l0=..,theta0=..,T=..`` (SI; 'deg' on angles), all four."""
    out = _key_values(text, LIFTOFF_KEYS, ("psi0", "theta0"))
    missing = [k for k in LIFTOFF_KEYS if k not in out]
    if missing:
        raise argparse.ArgumentTypeError(
            f"needs {', '.join(missing)} (of {', '.join(LIFTOFF_KEYS)})"
        )
    return out


def _key_values(text: str, keys, angles) -> dict[str, float]:
    out = {}
    for part in text.split(","):
        key, sep, value = (s.strip(" ") for s in part.partition("="))
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {part!r}")
        if key not in keys:
            raise argparse.ArgumentTypeError(f"expected a key among {', '.join(keys)}, got {key!r}")
        number = value.removesuffix("deg").rstrip(" ")
        scale = math.pi / 180.0 if number != value else 1.0
        if scale != 1.0 and key not in angles:
            raise argparse.ArgumentTypeError(f"{key}: 'deg' is for angles, got {value!r}")
        try:
            number = ascii_number(number) * scale  # not 1_0, other scripts' digits, nan
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{key}: expected a number (SI{', or deg' if key in angles else ''}), got {value!r}"
            ) from None
        if not math.isfinite(number):
            raise argparse.ArgumentTypeError(f"{key}: expected a finite number, got {value!r}")
        if key in out:
            raise argparse.ArgumentTypeError(f"{key} given twice")
        out[key] = number
    return out


def _bus_arguments(p) -> None:
    """python-can's bus options (``can.cli``), its bitrates read as ASCII digits too."""
    import can.cli

    can.cli.add_bus_arguments(p)
    for action in p._actions:
        if action.dest in ("bitrate", "data_bitrate"):
            action.type = _bitrate


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (no usage block) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {escaped(message)}\n")


OUTDIR = {"required": True, "type": _path, "metavar": "OUTDIR", "help": "output directory"}
SEED = {"type": _index, "metavar": "N", "help": "override planner.pso.seed"}
MODEL_ERROR = {
    "type": _percent,
    "default": 10.0,
    "metavar": "PCT",
    "help": "the relative error of I/m and d that the printed theta(T) miss is for (10 %%)",
}


def _commands(sub) -> None:
    """Every command but stream and sim-driver (their own functions)."""
    from hopper_fw.planner.config import METHODS

    p = sub.add_parser("plan", help="plan a maneuver: profile (YAML) -> plan file (JSON)")
    p.add_argument(
        "profile", type=_path, help="profile YAML file, e.g. profiles/paper_example.yaml"
    )
    p.add_argument(
        "-o",
        "--output",
        type=_path,
        metavar="PLAN.json",
        help="plan file to write (default: NAME.plan.json)",
    )
    p.add_argument("--seed", **SEED)
    p.add_argument("--method", choices=METHODS, help="override planner.method")
    p.add_argument(
        "--explain",
        metavar="INDEX",
        type=_index,
        help="library profiles: plan grid point INDEX alone, as a single plan, and print its"
        " evidence in full (an unreachable one: its certified closest point and what would"
        " reach it); writes no file",
    )
    p.add_argument("--model-error", **MODEL_ERROR)
    p = sub.add_parser(
        "plot",
        help="plot a plan (configuration and controls over time) or a library's grid"
        " (energy, gaps, terminal and blend errors)",
    )
    p.add_argument(
        "plan",
        type=_path,
        metavar="PLAN",
        help="plan file (JSON), or a build directory or its manifest",
    )
    p.add_argument(
        "-o", "--output", type=_path, metavar="PLOT.png", help="image to write (default NAME.png)"
    )
    p = sub.add_parser("compile", help="compile a plan into fixed-point tables and C sources")
    p.add_argument("plan", type=_path, help="plan file (JSON) from hopper-fw plan")
    p.add_argument(
        "--profile", required=True, type=_path, help="the profile (its firmware section)"
    )
    p.add_argument("-o", "--output", **OUTDIR)
    p.add_argument(
        "--header-only",
        action="store_true",
        help="one header with static const definitions instead of .h + .c",
    )
    p = sub.add_parser("verify", help="check a build through the C compiler (exit 4 on failure)")
    p.add_argument(
        "build", type=_path, metavar="OUTDIR", help="build directory from hopper-fw compile"
    )
    p.add_argument(
        "--plan",
        type=_path,
        help="the plan file the build was made from (default: OUTDIR's own)",
    )
    p.add_argument(
        "--theta-tol",
        type=_positive,
        default=1e-5,
        metavar="RAD",
        help="largest accepted theta(T) error of the ZOH re-simulation (1e-5)",
    )
    p.add_argument("--model-error", **MODEL_ERROR)
    p.add_argument(
        "--no-record",
        dest="record",
        action="store_false",
        help="check only: leave the manifest without a verification record (stream needs one)",
    )
    p = sub.add_parser("build", help="plan, compile and verify a profile in one go")
    p.add_argument("profile", type=_path, help="profile YAML file")
    p.add_argument("-o", "--output", **OUTDIR)
    p.add_argument("--seed", **SEED)
    p.add_argument("--header-only", action="store_true", help="single-header output")
    p = sub.add_parser(
        "library", help="plan, compile and verify a maneuver library (a profile with a grid)"
    )
    p.add_argument("profile", type=_path, help="library profile YAML file (with a library section)")
    p.add_argument("-o", "--output", **OUTDIR)
    p.add_argument("--seed", **SEED)
    _check_log_command(sub)
    p = sub.add_parser("dbc", help="write a DBC file of the bus with the build's scales")
    p.add_argument("--profile", required=True, type=_path)
    p.add_argument(
        "--build",
        type=_path,
        metavar="DIR",
        help="build whose LSBs to use (needed for lsb: auto)",
    )
    p.add_argument("-o", "--output", required=True, type=_path, metavar="FILE.dbc")


def _pair(text: str) -> tuple[float, float]:
    """'PSI,L': two positive numbers (rad, m)."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected PSI,L (rad,m), got {text!r}")
    return (_positive(parts[0]), _positive(parts[1]))


def _check_log_command(sub) -> None:
    p = sub.add_parser(
        "check-log",
        help="check a bus log of a run (candump -L, asc, blf, csv, trc) against its build"
        " (exit 4 naming the failed checks)",
    )
    p.add_argument("log", type=_path, metavar="LOG", help="the log (its suffix names the format;"
                   " candump -L for any other)")  # fmt: skip
    p.add_argument("--build", required=True, type=_path, metavar="DIR", help="the build played")
    p.add_argument(
        "--profile",
        type=_path,
        help="the profile the run used: its bus section (protocol, nodes, gear ratios)",
    )
    p.add_argument(
        "--maneuver",
        type=_index,
        metavar="INDEX",
        help="a library build: the maneuver played (default: found from the setpoints)",
    )
    p.add_argument(
        "--late", type=_positive, default=20.0, metavar="MS",
        help="a tick whose last frame comes later than this after its slot fails the timing"
        " (20 ms)",
    )  # fmt: skip
    p.add_argument(
        "--final-tol", type=_pair, default=(1e-3, 1e-4), metavar="PSI,L",
        help="largest accepted final position error, rad and m (1e-3,1e-4)",
    )  # fmt: skip
    p.add_argument(
        "--theta-tol", type=_positive, default=1e-3, metavar="RAD",
        help="largest accepted theta(T) miss predicted from the reported positions, the"
        " tracking error in it (1e-3; verify's 1e-5 is the table's alone)",
    )  # fmt: skip
    p.add_argument(
        "--tracking-tol", type=_pair, default=None, metavar="PSI,L",
        help="also check the largest |reported - commanded| position, rad and m (default:"
        " reported only)",
    )  # fmt: skip
    p.add_argument(
        "--plot", type=_path, metavar="OUT.png",
        help="draw the commanded and reported positions and the tracking error",
    )  # fmt: skip


def _stream_command(sub) -> None:
    from hopper_fw.canbus.config import LOG_FORMATS

    p = sub.add_parser("stream", help="stream a build's setpoints to the drivers over CAN")
    p.add_argument("build", type=_path, metavar="BUILD_DIR", help="build directory (its manifest)")
    p.add_argument(
        "--profile", type=_path, help="profile with the bus section (protocol, nodes, ...)"
    )
    _bus_arguments(p)
    p.add_argument(
        "--log", type=_path, metavar="FILE", help="also write every frame to a log (candump)"
    )
    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default="candump",
        help="the log's format, whatever FILE's suffix (default candump: can-utils' -L)",
    )
    p.add_argument("--dry-run", action="store_true", help="write the log without a bus")
    pick = p.add_mutually_exclusive_group()
    pick.add_argument(
        "--maneuver",
        type=_index,
        metavar="INDEX",
        help="a library build: the maneuver to play (its grid index)",
    )
    pick.add_argument(
        "--goal",
        type=_goal_values,
        metavar="KEY=VALUE,...",
        help="a library build: play the grid point nearest these values, e.g."
        " goal.psi=-40deg,goal.theta=0.2 (rad, m or s; 'deg' allowed on angles); a goal"
        " more than half a step outside the grid is refused",
    )
    p.add_argument(
        "--clamp",
        action="store_true",
        help="with --goal: play a goal outside the grid at its nearest end (and say so)",
    )
    p.add_argument(
        "--liftoff",
        type=_liftoff_values,
        metavar="psi0=..,l0=..,theta0=..,T=..",
        help="a build with firmware.replan: play the re-plan for this measured liftoff state"
        " and flight time T (s; played as whole ticks) to --goal psi=..,l=..,theta=.. (the"
        " goal state; 'deg' allowed on angles)",
    )
    p.add_argument("--estop", action="store_true", help="send Estop (odrive) after an abort")
    p.add_argument(
        "--late-abort",
        type=_positive,
        default=20.0,
        metavar="MS",
        help="abort when a tick starts later than this (default 20 ms)",
    )
    p.add_argument(
        "--listen",
        type=_positive,
        default=None,
        metavar="S",
        help="listen to the bus this long before arming, at least two of the drives'"
        " heartbeat periods (the default); another master heard stops it at once",
    )
    p.add_argument(
        "--stop-deadline",
        type=_positive,
        default=2.0,
        metavar="S",
        help="how long the safe stop retries a bus that takes no frames (down) before it"
        " says it could not deliver (default 2 s)",
    )
    p.add_argument(
        "--max-bus-load",
        type=_percent,
        default=70.0,
        metavar="PCT",
        help="pre-flight limit of the worst-case bus load (default 70 %%)",
    )
    p.add_argument(
        "--spin",
        type=_microseconds,
        default=100.0,
        metavar="US",
        help="sleep until US before each tick, then poll the clock (default 100 us,"
        " at most a quarter period; 0: sleep only)",
    )
    p.add_argument(
        "--cpu-latency",
        type=_cpu_latency,
        default=0,
        metavar="US|off",
        help="hold the kernel's CPU wake-up latency (PM QoS, /dev/cpu_dma_latency)"
        " at US microseconds while streaming, when permitted (default 0)",
    )


def _sim_driver_command(sub) -> None:
    from hopper_fw.canbus.registry import PROTOCOLS, resolve

    p = sub.add_parser("sim-driver", help="simulate a motor driver on the bus")
    p.add_argument("--protocol", choices=tuple(PROTOCOLS), default="hopper")
    ranges = ", ".join(f"{e.name} {e.nodes[0]} to {e.nodes[1]}" for e in PROTOCOLS.values())
    p.add_argument("--node", type=_node_id, required=True, help=f"its node id: {ranges}")
    _bus_arguments(p)
    p.add_argument(
        "--rate",
        type=_rate,
        default=1000.0,
        metavar="HZ",
        help="setpoint rate, for the watchdog (default 1000)",
    )
    p.add_argument(
        "--heartbeat-period",
        type=_period,
        default=None,
        metavar="S",
        help="seconds between heartbeats (0.001 to 10; default 0.1, the hopper protocol's;"
        " not for mit and moteus, which send none)",
    )
    p.add_argument(
        "--watchdog-timeout",
        type=_seconds_or_off,
        default="default",
        metavar="S|off|default",
        help="fault when nothing comes for S seconds while running (hopper: 0.1;"
        " odrive: off, as a new ODrive; any valid frame feeds it)",
    )
    types = {"positive": _positive, "whole": _whole_at_least_one, "can_id": _can_id}
    for o in (o for entry in PROTOCOLS.values() for o in entry.sim_options):  # from the registry
        kw = {"choices": resolve(o.choices)} if o.kind == "choice" else {"type": types[o.kind]}
        p.add_argument(
            o.flag,
            dest=o.keyword,
            help=o.help,
            metavar=o.metavar,
            **kw,  # None: not given
        )
    p.add_argument(
        "--position-every",
        type=_whole_at_least_one,
        metavar="N",
        help="hopper, odrive: report the position after every N setpoints (100); cia402"
        " reports after every bus.cia402.tpdo_every SYNCs, as the streamer maps its TPDOs",
    )
    p.add_argument(
        "--loop-bandwidth",
        type=_positive,
        metavar="HZ",
        help="run a velocity loop of this bandwidth instead of following each setpoint at"
        " once (default: ideal); its position reports are what the loop did",
    )
    p.add_argument(
        "--loop",
        choices=("first-order", "pi"),
        default="first-order",
        help="the loop: first-order, or PI on a motor inertia (default first-order)",
    )
    p.add_argument(
        "--max-accel",
        type=_positive,
        metavar="A",
        help="saturate the acceleration at A, in the drive's velocity unit per second"
        " (hopper: table LSB/s; odrive: rev/s^2; cia402: its velocity unit per s)",
    )
    p.add_argument(
        "--encoder-counts",
        type=_whole_at_least_one,
        metavar="N",
        help="odrive, cia402: report positions in whole counts of an N-count-per-turn encoder",
    )
    p.add_argument("--fault-after-ticks", type=_index, metavar="K", help="inject a fault")
    p.add_argument(
        "--once",
        action="store_true",
        help="exit when the stream has ended (done, aborted or faulted)",
    )
    p.add_argument("--timeout", type=_positive, metavar="S", help="exit after S seconds")


def build_parser() -> argparse.ArgumentParser:
    """The command line: one sub-parser per command."""
    parser = _Parser(
        prog="hopper-fw",
        description="Motor commands for the flight phase of a one-legged hopping robot.",
    )
    parser.add_argument("--version", action="version", version=f"hopper-fw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _commands(sub)
    _stream_command(sub)
    _sim_driver_command(sub)
    return parser
