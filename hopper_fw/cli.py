"""The ``hopper-fw`` command line: parse, call one library function, print, map errors.

The work is :mod:`hopper_fw.compiler.workflow`'s (plan, compile, verify, build), the
streamer's and the simulator's; here only the arguments, the output and the exit status:
0 ok, 2 bad input, 3 planning failed, 4 a verification check failed, 5 streaming
aborted, 130 interrupted (1: a bug, said in one line).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys

from hopper_fw.checks import escaped
from hopper_fw.cliargs import STATE_KEYS
from hopper_fw.errors import HopperError, InputError, PlanningError, VerifyError

EXIT_INTERRUPTED = 130
EXIT_INTERNAL = 1
"""A bug (a numpy floating-point error no reader foresaw): one line, never a traceback."""


class _Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self) -> None:
        self.enabled = sys.stderr.isatty()
        self.shown = False

    def __call__(self, fraction: float, stage: str) -> None:
        if self.enabled:
            done = int(round(fraction * 30))
            sys.stderr.write(f"\r{stage:>6} [{'#' * done}{'.' * (30 - done)}] {fraction:4.0%}")
            sys.stderr.flush()
            self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * 50 + "\r")
            sys.stderr.flush()


def _planned(work, profile, *args):
    """``work(profile, *args, progress)`` (a :mod:`hopper_fw.compiler.workflow` function
    that plans) with a progress bar; a library's gaps go to stderr as a table, whether
    they fail it or not."""
    from hopper_fw.planner.planfile import gap_table

    progress, gaps, regions = _Progress(), (), ()
    try:
        done = work(profile, *args, progress=progress)
        planned = getattr(done, "planned", done)
        gaps, regions = planned.gaps, getattr(planned.stats, "regions", ())
        return done
    except PlanningError as exc:
        gaps, regions = getattr(exc, "gaps", ()), getattr(exc, "regions", ())
        raise
    finally:
        progress.close()
        if gaps:
            lines = [
                f"{profile.name}: {len(gaps)} of {profile.library.count} grid points could not"
                f" be planned:",
                gap_table(gaps),
            ]
            if regions:
                lines.append(
                    f"  {len(regions)} gap region{'s' if len(regions) != 1 else ''} (what would"
                    " reach each was searched once, at its nearest point; --explain INDEX for"
                    " one point):"
                )
                lines += [
                    f"    region {i}: {r.text(profile.library.point)}"
                    for i, r in enumerate(regions, 1)
                ]
            print("\n".join(lines), file=sys.stderr)


def _print_plan(planned, model_error: float = 0.10) -> None:
    from hopper_fw.planner.sensitivity import sensitivity

    profile = planned.profile
    if planned.result is None:
        done = [r for r in planned.results if not isinstance(r, PlanningError)]
        worst = max((r.terminal_error for r in done), default=float("nan"))
        s = planned.stats
        print(
            f"{profile.name}: {len(done)} of {profile.library.count} maneuvers planned"
            f" ({s.seeds} swarm seeds, {s.continued} continued from neighbours,"
            f" {s.fallbacks} planned alone, {s.gaps} gaps); worst terminal error {worst:.2g}"
        )
        held = [r.robust for r in done if r.robust is not None]
        if held:
            ratios = [h.energy_ratio for h in held]
            print(
                f"  robust          worst miss at the box's corners"
                f" {math.degrees(max(h.worst_corner for h in held)):.4f} deg (re-simulated);"
                f" energy {min(ratios):.3f}x to {max(ratios):.3f}x the nominal"
            )
        return
    r, traj = planned.result, planned.result.trajectory
    peak, (lo, hi) = traj.peak_rates(), traj.l_range()
    print(f"  energy          {r.energy:.10g}  (integral of |u|^2 dt)")
    print(f"  terminal error  {r.terminal_error:.3g}  (max |q(T) - qf|, rad or m)")
    print(f"  peak |u|        psi {peak[0]:.6g} rad/s, l {peak[1]:.6g} m/s")
    print(f"  l range         [{lo:.6g}, {hi:.6g}] m")
    for line in sensitivity(traj).lines(model_error) + (r.robust.lines() if r.robust else []):
        print(line)
    print(f"  time            {planned.seconds * 1e3:.0f} ms ({r.nfev} evaluations)")


def _cmd_plan(args) -> int:
    from hopper_fw.compiler.workflow import plan_profile
    from hopper_fw.fileio import check_output, inputs, write_atomic
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile).with_overrides(seed=args.seed, method=args.method)
    if args.explain is not None:
        return _explain(profile, args.explain)
    out, given = args.output or f"{profile.name}.plan.json", inputs(profile=args.profile)
    check_output(out, given)  # before planning, not after
    planned = _planned(plan_profile, profile)
    write_atomic(out, planned.text, given)
    if planned.result is None:
        _print_plan(planned)
        print(f"  written to {out} in {planned.seconds:.1f} s")
    else:
        print(f"{profile.name}: {profile.planner.method} plan written to {out}")
        _print_plan(planned, args.model_error / 100)
    return 0


def _explain(profile, index: int) -> int:
    """``plan --explain INDEX``: one grid point planned alone; a failure raises (exit 3)."""
    import time

    from hopper_fw.planner import plan_library_point

    progress, start = _Progress(), time.perf_counter()
    try:
        r = plan_library_point(profile, index, progress)
    finally:
        progress.close()
    where = ", ".join(f"{k} = {v:.6g}" for k, v in profile.library.point(index).items())
    print(f"{profile.name}: grid point {index} ({where}) planned alone; no file written")
    print(f"  energy          {r.energy:.10g}  (integral of |u|^2 dt)")
    print(f"  terminal error  {r.terminal_error:.3g}  (max |q(T) - qf|, rad or m)")
    print(f"  time            {time.perf_counter() - start:.2f} s")
    return 0


def _cmd_plot(args) -> int:
    from pathlib import Path

    from hopper_fw.fileio import check_output, inputs, write_atomic

    try:
        from hopper_fw.plot import load_input, plot_input
    except ImportError:
        raise InputError(
            "needs matplotlib; install it with: pip install 'hopper-fw[plot]'"
        ) from None
    data = load_input(args.plan)
    out = args.output or f"{data.plan.name}.png"
    fmt = out.rsplit(".", 1)[-1].lower() if "." in Path(out).name else "png"
    given = inputs(**{"plan" if data.source == "plan file" else "manifest": args.plan})
    check_output(out, given)  # before the drawing: refuse at once
    write_atomic(out, plot_input(data, fmt=fmt), given)
    print(f"{data.plan.name}: plot of the {data.source} written to {out}")
    return 0


def _print_build(compiled, outdir) -> None:
    files, b = compiled.files, compiled.build
    print(f"{b.name}: {len(files)} files written to {outdir}/ ({', '.join(sorted(files))})")
    if not b.is_library:
        print(f"  ticks           N = {b.ticks[0]} at {b.rate_hz} Hz, CRC32 0x{b.crc32:08x}")
    for name, a in b.axes.items():
        if b.is_library:
            print(
                f"  {name:<4} {a.fmt.type:<6} lsb {a.lsb:g}: {a.coefficients.shape[1]} x"
                f" {a.coef_type} Q{a.frac_bits} per maneuver, max |vel_at - u|"
                f" {a.max_error_lsb:.3f} LSB"
            )
            continue
        err = int(a.tables[0].sum()) * a.lsb * b.dt - a.displacement[0]
        print(
            f"  {name:<4} {a.fmt.type:<6} lsb {a.lsb:g}: max |entry - u| {a.table_error_lsb:.3f}"
            f" LSB, sum error {err:+.2e} (limit {0.5 * a.lsb * b.dt:.1e}),"
            f" coefficient form Q{a.frac_bits} within {a.form_diff_lsb} LSB"
        )


def _cmd_compile(args) -> int:
    from hopper_fw.compiler.workflow import compile_into, load_plan
    from hopper_fw.fileio import inputs

    plan, profile = load_plan(args.plan, args.profile)
    given = inputs(plan=args.plan, profile=args.profile)
    compiled = compile_into(plan, profile, args.output, args.header_only, given)
    _print_build(compiled, args.output)
    return 0


def _print_report(report) -> None:
    width = max(len(c.name) for c in report.checks)
    print(f"verify {report.build}:")
    for c in report.checks:
        print(f"  {'PASS' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.detail}")
    for note in report.notes:
        print(f"  note  {note}")


def _reported(call, *args, **kw):
    """``call``'s result; a failed verification's report is printed before its error."""
    try:
        return call(*args, **kw)
    except VerifyError as exc:
        if getattr(exc, "report", None) is not None:
            _print_report(exc.report)
        raise


def _cmd_verify(args) -> int:
    from hopper_fw.compiler.workflow import verify_into

    report = _reported(verify_into, args.build, args.plan, args.theta_tol, args.record,
                       model_error=args.model_error / 100)  # fmt: skip
    _print_report(report)
    print(f"all {len(report.checks)} checks passed")
    if args.record:
        print(f"verification recorded in {args.build}/{report.manifest.path.name}")
    return 0


def _print_log_report(report) -> None:
    width = max(len(c.name) for c in report.checks)
    which = f", maneuver {report.maneuver}" if report.figures.get("library") else ""
    print(f"check-log {report.log} ({report.protocol}, build {report.build}{which}):")
    for c in report.checks:
        print(f"  {'PASS' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.detail}")
    for note in report.notes:
        print(f"  note  {note}")


def _cmd_check_log(args) -> int:
    from pathlib import Path

    from hopper_fw.canbus.logcheck import LogTolerances, check_log
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.fileio import check_output, inputs, write_atomic

    man = read_build(args.build)
    profile = _matching_profile(man, args.profile)
    config = _bus_config(args, profile)
    tol = LogTolerances(args.late / 1e3, args.final_tol, args.theta_tol, args.tracking_tol)
    given = inputs(log=args.log, build=args.build, profile=args.profile)
    if args.plot:  # refused before the check: its verdict is the exit status
        check_output(args.plot, given)
        try:
            from hopper_fw.plot import check_format, plot_log
        except ImportError:
            raise InputError("--plot needs matplotlib: pip install 'hopper-fw[plot]'") from None
        check_format(_suffix(args.plot))
        if not Path(args.plot).resolve().parent.is_dir():
            raise InputError(f"--plot {args.plot}: no such directory")
    try:
        report = check_log(args.log, man, config, tol, args.maneuver)
    except VerifyError as exc:
        report = getattr(exc, "report", None)
        if report is not None:
            _print_log_report(report)
            if args.plot:
                write_atomic(args.plot, plot_log(report, _suffix(args.plot)), given)
        raise
    _print_log_report(report)
    if args.plot:
        write_atomic(args.plot, plot_log(report, _suffix(args.plot)), given)
        print(f"plot written to {args.plot}")
    print(f"all {len(report.checks)} checks passed")
    return 0


def _suffix(path: str) -> str:
    from pathlib import Path

    name = Path(path).name
    return name.rsplit(".", 1)[-1].lower() if "." in name else "png"


def _cmd_build(args) -> int:
    from hopper_fw.compiler.workflow import build_into
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile)
    if args.command == "library" and profile.library is None:
        raise InputError(f"{args.profile}: no library section (one maneuver: use hopper-fw build)")
    profile = profile.with_overrides(seed=args.seed)
    header_only = getattr(args, "header_only", False)
    built = _reported(_planned, build_into, profile, args.output, header_only)
    planned, out = built.planned, args.output
    if planned.result is not None:
        r = planned.result
        print(
            f"{profile.name}: planned (energy {r.energy:.10g}, terminal error"
            f" {r.terminal_error:.2g}), plan {out}/{profile.name}.plan.json"
        )
        if r.robust is not None:
            print(r.robust.lines()[1])
    else:
        _print_plan(planned)
    _print_build(built.compiled, out)
    _print_report(built.report)
    print(f"verification recorded in {out}/{profile.name}.json")
    c = "" if built.compiled.build.header_only else f" and {out}/{profile.name}.c"
    print(f"firmware sources: {out}/{profile.name}.h{c}; manifest {out}/{profile.name}.json")
    return 0


def _bus_config(args, profile):
    """The profile's bus section (defaults without --profile), with -b overriding the bitrate
    and --estop setting estop_on_abort."""
    from dataclasses import replace

    from hopper_fw.canbus.config import BusConfig

    config = profile.bus if profile is not None else BusConfig()
    if getattr(args, "bitrate", None) is not None:  # -b 0 is refused, not ignored
        try:
            config = replace(config, bitrate=args.bitrate)
        except InputError as exc:
            raise InputError(f"-b/--bitrate: {exc.detail}") from None
    if getattr(args, "estop", False):
        try:
            config = replace(config, estop_on_abort=True)
        except InputError as exc:
            raise InputError(f"--estop: {exc.detail}") from None
    return _fd_options(args, config)


def _fd_options(args, config):
    """``config`` with python-can's --data-bitrate (checked, and used by the pre-flight);
    --fd and --data-bitrate refused for a protocol of classic frames."""
    from dataclasses import replace

    from hopper_fw.canbus.registry import lookup

    if getattr(args, "fd", False) and not lookup(config.protocol).fd:
        raise InputError(f"--fd: protocol {config.protocol} sends classic CAN frames")
    if getattr(args, "data_bitrate", None) is not None:
        try:
            config = replace(config, data_bitrate=args.data_bitrate)
        except InputError as exc:
            raise InputError(f"--data-bitrate: {exc.detail}") from None
    return config


def _matching_profile(manifest, profile_path: str | None):
    """The profile at ``profile_path`` (None without one), refused unless ``manifest``'s
    build was made from it as it is now."""
    from hopper_fw.consistency import manifest_mismatch
    from hopper_fw.profile import load_profile

    if not profile_path:
        return None
    profile = load_profile(profile_path)
    if profile.name != manifest.name:
        raise InputError(
            f"{profile_path}: profile {profile.name!r} does not match the build {manifest.name!r}"
        )
    diff = manifest_mismatch(manifest, profile)
    if diff:
        raise InputError(
            f"{manifest.directory}: not built from {profile_path} as it is now ({diff})"
        )
    return profile


def _open_bus(args, config):
    """A python-can bus from can.cli's arguments, the profile's bus section or python-can's
    own configuration (environment, ~/.canrc)."""
    import can
    import can.cli

    from hopper_fw.canbus.registry import lookup

    if lookup(config.protocol).fd:  # CAN-FD frames: python-can's fd=True
        args.fd = True
    if getattr(args, "interface", None) is None and config.interface:
        args.interface = config.interface
    if getattr(args, "channel", None) is None and config.channel:
        args.channel = config.channel
    try:
        return can.cli.create_bus_from_namespace(args)
    except (can.CanError, OSError, ValueError, ImportError, argparse.ArgumentError) as exc:
        cause = exc.__cause__ if isinstance(exc, argparse.ArgumentError) and exc.__cause__ else exc
        where = f"{args.interface or 'default'}/{args.channel or 'default'}"
        # the environment, before anything was sent: exit 2, like a missing compiler
        raise InputError(f"cannot open the CAN bus ({where}): {cause}") from None


def _playback(args):
    """The build's manifest, the profile it was made from (or None), and what to play: a
    single build's, or a library's entry (--maneuver or --goal)."""
    from hopper_fw.compiler.manifest import read_build

    if args.clamp and args.goal is None:
        raise InputError("--clamp: only with --goal (it plays a goal outside the grid)")
    man = read_build(args.build)
    if args.liftoff is not None:
        return _replanned(args, man)
    if args.goal is not None and any(k in args.goal for k in STATE_KEYS):
        raise InputError("--goal psi=..,l=..,theta=..: the goal state is for --liftoff")
    if not man.is_library and (args.maneuver is not None or args.goal is not None):
        raise InputError(f"{args.build}: --maneuver/--goal: not a library build")
    profile = _matching_profile(man, args.profile)
    index = args.maneuver
    if args.goal is not None:
        index = man.nearest(args.goal, clamp=args.clamp)
        for outside in man.off_grid(args.goal):  # only with --clamp
            print(f"{man.name}: --goal: {outside}: clamped to its nearest end (--clamp)")
        print(f"{man.name}: --goal is nearest to maneuver {index}")
    return man, profile, man.playback(index)


ANGLE_SPAN = 2 * math.pi
"""--liftoff's angles (and the goal's) within +-this: float32 keeps them to 5e-7 rad."""
LENGTH_SPAN = 10.0
"""--liftoff's l0 and the goal's l within +-this (m)."""


def _replanned(args, man):
    """(manifest, profile, playback) of --liftoff: the re-plan's (its mirror's) for the
    measured state, T and --goal psi=..,l=..,theta=..; a plan the re-plan flags is
    refused (exit 3, its status in words)."""
    from hopper_fw.canbus.streamer import check_verified
    from hopper_fw.compiler import replan as rp

    if args.maneuver is not None or args.clamp:
        raise InputError("--liftoff: plays the re-plan (no --maneuver or --clamp)")
    goal = args.goal or {}
    wrong = sorted(set(goal) - set(STATE_KEYS))
    missing = [k for k in STATE_KEYS if k not in goal]
    if wrong or missing:
        raise InputError(
            "--liftoff needs --goal psi=..,l=..,theta=.. (the goal state; "
            + (f"not {', '.join(wrong)}" if wrong else f"{', '.join(missing)} missing")
            + ")"
        )
    lift = args.liftoff
    for key, value in (*((k, lift[k]) for k in ("psi0", "l0", "theta0")), *goal.items()):
        span, unit = (LENGTH_SPAN, "m") if key in ("l0", "l") else (ANGLE_SPAN, "rad")
        if abs(value) > span:
            what = "--liftoff" if key.endswith("0") else "--goal"
            raise InputError(
                f"{what}: {key} = {value:g} {unit} is beyond +-{span:g} {unit}"
                + (" (wrap the angle: float32 keeps 5e-7 rad within it)" if unit == "rad" else "")
            )
    if man.replan is None:
        raise InputError(
            f"{man.directory}: --liftoff: the build has no re-plan (firmware.replan: true)"
        )
    T = lift["T"]
    n = math.floor(T * man.rate_hz + 0.5) if 0 < T < 1e9 else 0
    if not 2 <= n <= rp.MAX_TICKS:
        raise InputError(
            f"--liftoff: T = {T!r} s is {n} ticks at {man.rate_hz} Hz: the re-plan plays 2 to"
            f" {rp.MAX_TICKS} ticks"
        )
    check_verified(man)  # before anything of the build is used
    profile = _matching_profile(man, args.profile)
    playback, m = man.replanned((lift["psi0"], lift["l0"], lift["theta0"]), n,
                                [goal[k] for k in STATE_KEYS])  # fmt: skip
    print(
        f"{man.name}: --liftoff T = {T!r} s plays N = {n} ticks (T * rate rounded to the"
        f" nearest, halves up: {n / man.rate_hz!r} s at {man.rate_hz} Hz; setpoints at ticks"
        f" 0..N)"
    )
    status = int(m.status[0])
    if status != rp.CONVERGED:
        raise PlanningError(
            f"{man.name}: the re-plan for this liftoff is flagged ({rp.status_text(status)})"
            f" after {int(m.iterations[0])} Newton steps: nothing streamed (the library's"
            " own maneuvers: --goal goal.KEY=..)"
        )
    print(
        f"{man.name}: re-planned in {int(m.iterations[0])} Newton steps"
        f" (theta residual {float(m.residual[0]):.2g} rad), limits met"
    )
    return man, profile, playback


def _cmd_stream(args) -> int:
    import signal

    from hopper_fw.canbus import Streamer, StreamOptions, preflight, preflight_notes
    from hopper_fw.fileio import check_output, inputs

    man, profile, playback = _playback(args)
    config = _bus_config(args, profile)
    options = StreamOptions(
        late_abort=args.late_abort / 1e3,
        max_bus_load=args.max_bus_load / 100,
        spin=args.spin / 1e6,
        cpu_latency_us=args.cpu_latency,
        stop_deadline=args.stop_deadline,
        listen=args.listen,
    )
    load = preflight(playback, config, options)
    for line in preflight_notes(playback, config):
        print(f"  pre-flight      {line}")
    if args.dry_run and not args.log:
        raise InputError("--dry-run needs --log FILE")
    if args.log:
        check_output(args.log, inputs(build=args.build, profile=args.profile))
    bus = None if args.dry_run else _open_bus(args, config)
    streamer = Streamer(bus, playback, config, options, args.log, args.log_format)

    def on_signal(signum, _frame):
        streamer.request_stop(signal.Signals(signum).name, interrupted=signum == signal.SIGINT)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        stats = streamer.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if bus is not None:
            bus.shutdown()
    print(
        f"{playback.name}: streamed {stats.ticks} ticks x 2 axes at {playback.rate_hz} Hz "
        f"({config.protocol} protocol, worst-case bus load {load:.0%})"
    )
    print(f"  frames sent     {stats.frames_sent} (send retries {stats.send_retries})")
    if bus is None:
        print(f"  dry run: no bus, no timing; log {args.log}")
        return 0
    for line in stats.timing_lines(options.cpu_latency_us):
        print(line)
    if args.log:
        print(f"  log             {args.log}")
    return 0


def _cmd_sim_driver(args) -> int:
    import json
    import signal
    import threading

    from hopper_fw.canbus.config import BusConfig
    from hopper_fw.canbus.loop import LoopSettings
    from hopper_fw.canbus.registry import PROTOCOLS, lookup
    from hopper_fw.canbus.simulator import driver_filters, make_driver

    entry = lookup(args.protocol)
    problem = entry.check_node(args.node)
    if problem is not None:
        raise InputError(f"--node: {problem}")
    for other in PROTOCOLS.values():  # another protocol's option would do nothing
        given = [o.flag for o in other.sim_options if getattr(args, o.keyword) is not None]
        if other is not entry and given:
            raise InputError(f"{given[0]}: only with --protocol {other.name}")
    if args.protocol in ("mit", "moteus"):  # their own control laws; they answer each frame
        given = [flag for flag, value in (("--position-every", args.position_every),
                                          ("--loop-bandwidth", args.loop_bandwidth),
                                          ("--max-accel", args.max_accel),
                                          ("--encoder-counts", args.encoder_counts))
                 if value is not None]  # fmt: skip
        if given:
            raise InputError(
                f"{given[0]}: not with --protocol {args.protocol}: the simulated controller"
                f" runs its own control law and answers every frame that asks"
            )
    if args.position_every is not None and args.protocol == "cia402":
        raise InputError("--position-every: a cia402 drive reports as its TPDO mapping says")
    own_every = {} if args.position_every is None else {"position_every": args.position_every}
    if args.encoder_counts is not None and args.protocol == "hopper":
        raise InputError("--encoder-counts: the hopper driver reports whole LSB ticks")
    if args.loop != "first-order" and args.loop_bandwidth is None:
        raise InputError("--loop: only with --loop-bandwidth")
    loop = LoopSettings(
        bandwidth_hz=args.loop_bandwidth,
        max_accel=args.max_accel,
        encoder_counts=args.encoder_counts,
        kind=args.loop,
    )
    quiet = args.protocol in ("mit", "moteus")  # they answer frames, and send nothing else
    if quiet and args.heartbeat_period is not None:
        raise InputError(f"--heartbeat-period: a {args.protocol} drive sends no heartbeat")
    if getattr(args, "master_id", None) is not None and args.master_id == args.node:
        raise InputError(f"--master-id {args.master_id}: the motor's own id (--node)")
    bus = _open_bus(args, _fd_options(args, BusConfig(protocol=args.protocol)))
    bus.set_filters(driver_filters(args.protocol, args.node))
    stop, got = threading.Event(), []

    def on_signal(signum, _frame):
        got.append(signum)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(
        f"hopper-fw sim-driver: {args.protocol} node {args.node} running (SIGINT stops it)",
        file=sys.stderr,
        flush=True,
    )
    own = {
        o.keyword: o.default if getattr(args, o.keyword) is None else getattr(args, o.keyword)
        for o in entry.sim_options
    }
    driver = make_driver(
        args.protocol, bus, args.node, rate_hz=args.rate,
        heartbeat_period=0.1 if args.heartbeat_period is None else args.heartbeat_period,
        watchdog_timeout=args.watchdog_timeout, fault_after_ticks=args.fault_after_ticks,
        loop=loop, **own, **own_every,
    )  # fmt: skip
    try:
        state = driver.run(stop=stop, once=args.once, timeout=args.timeout)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bus.shutdown()
    print(json.dumps(state, sort_keys=True), flush=True)
    return EXIT_INTERRUPTED if signal.SIGINT in got else 0


def _cmd_dbc(args) -> int:
    from hopper_fw.axes import AXES
    from hopper_fw.canbus.dbc import generate_dbc
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.fileio import inputs, write_atomic
    from hopper_fw.profile import load_profile

    if args.build:
        man = read_build(args.build)  # a single build's or a library's: the same LSBs
        profile = _matching_profile(man, args.profile)
        lsb, rate = {a: man.axes[a].lsb for a in AXES}, man.rate_hz
    else:
        profile = load_profile(args.profile)
        fw = profile.firmware
        if fw.psi.lsb is None or fw.l.lsb is None:
            raise InputError(
                f"{args.profile}: firmware lsb is auto; give --build DIR so the "
                f"DBC uses the LSB the compiler chose"
            )
        lsb, rate = {"psi": fw.psi.lsb, "l": fw.l.lsb}, fw.rate_hz
    given = inputs(build=args.build, profile=args.profile)
    write_atomic(args.output, generate_dbc(profile.bus, lsb, rate), given)
    print(f"{profile.name}: {profile.bus.protocol} DBC written to {args.output}")
    return 0


COMMANDS = {
    "plan": _cmd_plan,
    "plot": _cmd_plot,
    "compile": _cmd_compile,
    "verify": _cmd_verify,
    "build": _cmd_build,
    "library": _cmd_build,
    "stream": _cmd_stream,
    "sim-driver": _cmd_sim_driver,
    "dbc": _cmd_dbc,
    "check-log": _cmd_check_log,
}


def main(argv: list[str] | None = None) -> int:
    """Runs one command; returns its exit status (argparse's 0 or 2 included)."""
    from hopper_fw.cliargs import build_parser

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a bad option: one line, already printed
        return exc.code if isinstance(exc.code, int) else 2
    try:
        with _numpy_warnings_raise():
            return COMMANDS[args.command](args)
    except HopperError as exc:
        print(f"hopper-fw {args.command}: error: {escaped(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except RuntimeWarning as exc:  # a numpy floating-point error no check foresaw: a bug
        print(f"hopper-fw {args.command}: internal error: {_where(exc)}", file=sys.stderr)
        return EXIT_INTERNAL
    except KeyboardInterrupt:
        print(f"hopper-fw {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `hopper-fw verify build | head`: stop quietly, like SIGPIPE
        _drop_stdout()
        return 141
    except OSError as exc:  # the environment: e.g. stdout on a full disk (`> /dev/full`)
        _drop_stdout()
        where = f"{exc.filename}: " if exc.filename else "cannot write its output: "
        text = escaped(f"{where}{exc.strerror or exc}")
        print(f"hopper-fw {args.command}: error: {text}", file=sys.stderr)
        return InputError.exit_code


@contextlib.contextmanager
def _numpy_warnings_raise():
    """Runs a command with every RuntimeWarning (numpy's floating-point errors: overflow,
    invalid value, division by zero; its warnings on empty reductions) raised as an
    error instead of printed: the readers refuse at load what would overflow, so one that
    is raised is a bug, said in one line with exit status 1 (the fuzz tests fail on it),
    not a warning among the output.  Code that expects such values says so where it
    computes them (``np.errstate``, or ``warnings.catch_warnings`` around a solver)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


def _where(exc: BaseException) -> str:
    """``exc`` and the innermost line of hopper-fw it was raised from, as one line."""
    import traceback

    ours = [f for f in traceback.extract_tb(exc.__traceback__) if "hopper_fw" in f.filename]
    at = f" in {ours[-1].filename.rpartition('hopper_fw')[2][1:]}:{ours[-1].lineno}" if ours else ""
    return escaped(f"{type(exc).__name__}: {exc}{at} (a bug: please report it)")


def _drop_stdout() -> None:
    """Points stdout at /dev/null, so that the interpreter's last flush of what could
    not be written neither fails nor prints."""
    import os

    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no real stdout (captured in tests)
        pass


if __name__ == "__main__":
    sys.exit(main())
