"""The ``hopper-fw`` command line: parse, call one library function, write files, map errors.

Exit status: 0 ok, 2 bad input, 3 planning failed, 4 a verification check
failed, 5 streaming aborted, 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from hopper_fw import __version__
from hopper_fw.errors import HopperError, InputError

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
    from hopper_fw.fileio import check_output, write_atomic
    from hopper_fw.planner import plan_profile
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile).with_overrides(seed=args.seed, method=args.method)
    out = args.output or f"{profile.name}.plan.json"
    check_output(out, (args.profile,))  # before planning, not after
    if profile.library is not None:
        start = time.perf_counter()
        results, stats, text, _ = _plan_library(profile)
        write_atomic(out, text, (args.profile,))
        _print_library_plan(profile, results, stats)
        print(f"  written to {out} in {time.perf_counter() - start:.1f} s")
        return 0
    progress = _Progress()
    start = time.perf_counter()
    try:
        result, text = plan_profile(profile, progress)
    finally:
        progress.close()
    elapsed = time.perf_counter() - start
    write_atomic(out, text, (args.profile,))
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
    from pathlib import Path

    from hopper_fw.planner.planfile import read_plan

    plan = read_plan(args.plan)
    try:
        from hopper_fw.plot import plot_plan
    except ImportError:
        raise InputError(
            "needs matplotlib; install it with: pip install 'hopper-fw[plot]'"
        ) from None
    from hopper_fw.fileio import check_output, write_atomic

    out = args.output or f"{plan.name}.png"
    fmt = out.rsplit(".", 1)[-1].lower() if "." in Path(out).name else "png"
    check_output(out, (args.plan,))  # before the drawing: refuse at once
    write_atomic(out, plot_plan(plan, fmt=fmt), (args.plan,))
    print(f"{plan.name}: plot written to {out}")
    return 0


def _write_build(stage, outdir: str, files: dict[str, str], inputs=()) -> None:
    """Writes a build's files into the staging directory ``stage`` of ``outdir`` (see
    :func:`hopper_fw.fileio.staged_build`); none may replace an input."""
    from pathlib import Path

    from hopper_fw.fileio import check_output, write_atomic

    for name in files:  # every target first: nothing is written if one is refused
        check_output(Path(outdir) / name, inputs)
    for name, text in files.items():
        write_atomic(stage / name, text, inputs)


def _print_compile_summary(compiled, outdir: str) -> None:
    files, build = compiled.files, compiled.build
    print(f"{build.name}: {len(files)} files written to {outdir}/ ({', '.join(sorted(files))})")
    if build.is_library:
        _print_library_build(build)
        return
    print(
        f"  ticks           N = {build.ticks[0]} at {build.rate_hz} Hz, CRC32 0x{build.crc32:08x}"
    )
    for a in build.axes.values():
        dt = build.dt
        err = int(a.tables[0].sum()) * a.lsb * dt - a.displacement[0]
        print(
            f"  {a.name:<4} {a.fmt.type:<6} lsb {a.lsb:g}: max |entry - u|"
            f" {a.table_error_lsb:.3f} LSB, sum error {err:+.2e} (limit {0.5 * a.lsb * dt:.1e}),"
            f" coefficient form Q{a.frac_bits} within {a.form_diff_lsb} LSB"
        )


def _load_plan_and_profile(plan_path: str, profile_path: str):
    """The plan (either kind) and the profile it must have been planned from."""
    from hopper_fw.consistency import kind_mismatch, plan_mismatch
    from hopper_fw.planner.planfile import read_plan
    from hopper_fw.profile import load_profile

    plan = read_plan(plan_path)
    profile = load_profile(profile_path)
    why = kind_mismatch(plan, profile, profile_path)
    if why:
        raise InputError(f"{plan_path}: {why}")
    if plan.name != profile.name:
        raise InputError(f"{plan_path}: plan is for profile {plan.name!r}, not {profile.name!r}")
    diff = plan_mismatch(plan, profile)
    if diff:
        raise InputError(f"{plan_path}: not planned from {profile_path} as it is now ({diff})")
    return plan, profile


def _cmd_compile(args) -> int:
    from hopper_fw.compiler.build import compile_set
    from hopper_fw.fileio import staged_build

    plan, profile = _load_plan_and_profile(args.plan, args.profile)
    out = compile_set(plan, profile.firmware, profile.sha256, args.header_only, profile.description)
    with staged_build(args.output, profile.name) as stage:
        _write_build(stage, args.output, out.files, (args.plan, args.profile))
    _print_compile_summary(out, args.output)
    return 0


def _print_report(report) -> None:
    width = max(len(c.name) for c in report.checks)
    print(f"verify {report.build}:")
    for c in report.checks:
        print(f"  {'PASS' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.detail}")
    for note in report.notes:
        print(f"  note  {note}")


def _record_verification(report, directory) -> None:
    """Rewrites the manifest verified by ``report`` with its verification record."""
    from hopper_fw.compiler.manifest import with_verification
    from hopper_fw.fileio import write_atomic

    man = report.manifest
    text = with_verification(man, report.record())
    if man.path.read_text() != text:
        write_atomic(man.path, text)
    print(f"verification recorded in {directory}/{man.path.name}")


def _accept_staged(report, output: str) -> None:
    """Prints the staged build's verification; records it, or refuses the build (exit 4:
    the staging directory is dropped and ``output`` left as it was)."""
    from hopper_fw.errors import VerifyError

    report.build = output
    _print_report(report)
    if not report.ok:
        raise VerifyError(
            f"{len(report.failed)} check(s) failed: {', '.join(report.failed)};"
            f" {output} left as it was"
        )
    _record_verification(report, output)


def _cmd_verify(args) -> int:
    import contextlib

    from hopper_fw.compiler.manifest import LibraryManifest, read_build
    from hopper_fw.compiler.verify import verify_build
    from hopper_fw.errors import VerifyError
    from hopper_fw.fileio import build_lock
    from hopper_fw.planner.planfile import read_plan

    man = read_build(args.build)  # a missing build is refused before anything is locked
    if isinstance(man, LibraryManifest):
        from hopper_fw.compiler.libverify import find_library_plan

        lib = find_library_plan(man, args.plan)
        plan = None
    else:
        plan = read_plan(args.plan) if args.plan else None
    with build_lock(args.build) if args.record else contextlib.nullcontext():
        if isinstance(man, LibraryManifest):
            from hopper_fw.compiler.libverify import verify_library

            report = verify_library(read_build(args.build), lib, args.theta_tol)
        else:
            report = verify_build(args.build, plan, args.theta_tol)
        _print_report(report)
        if not report.ok:
            raise VerifyError(f"{len(report.failed)} check(s) failed: {', '.join(report.failed)}")
        print(f"all {len(report.checks)} checks passed")
        if args.record:
            _record_verification(report, args.build)
    return 0


def _cmd_build(args) -> int:
    from hopper_fw.compiler import verify_build
    from hopper_fw.compiler.build import compile_set
    from hopper_fw.fileio import staged_build
    from hopper_fw.planner import plan_profile
    from hopper_fw.planner.planfile import loads_plan
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile)
    if profile.library is not None:
        if args.header_only:
            raise InputError(f"{args.profile}: --header-only: a library is one .h and one .c")
        return _build_library(profile, args)
    profile = profile.with_overrides(seed=args.seed)
    progress = _Progress()
    try:
        result, plan_text = plan_profile(profile, progress)
    finally:
        progress.close()
    plan = loads_plan(plan_text, f"{profile.name}.plan.json")
    out = compile_set(plan, profile.firmware, profile.sha256, args.header_only, profile.description)
    files = {f"{profile.name}.plan.json": plan_text, **out.files}
    with staged_build(args.output, profile.name) as stage:  # in place only once verified
        _write_build(stage, args.output, files, (args.profile,))
        print(
            f"{profile.name}: planned (energy {result.energy:.10g}, terminal error "
            f"{result.terminal_error:.2g}), plan {args.output}/{profile.name}.plan.json"
        )
        _print_compile_summary(out, args.output)
        _accept_staged(verify_build(stage, plan), args.output)
    h = f"{args.output}/{profile.name}.h"
    c = "" if args.header_only else f" and {args.output}/{profile.name}.c"
    print(f"firmware sources: {h}{c}; manifest {args.output}/{profile.name}.json")
    return 0


def _cmd_library(args) -> int:
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile)
    if profile.library is None:
        raise InputError(f"{args.profile}: no library section (one maneuver: use hopper-fw build)")
    return _build_library(profile, args)


def _plan_library(profile):
    """Plans a library profile: (results, stats, library plan text, LibraryPlan).  The
    unreachable points go to stderr as a table; unless the profile allows gaps, they
    fail the command (exit 3) before anything is written."""
    from hopper_fw.errors import PlanningError
    from hopper_fw.planner import plan_library_profile
    from hopper_fw.planner.libraryfile import gap_table, gaps_of
    from hopper_fw.planner.planfile import loads_plan

    spec = profile.library
    progress = _Progress()
    try:
        results, stats, text = plan_library_profile(profile, progress)
    finally:
        progress.close()
    lib = (
        loads_plan(text, f"{profile.name}.plan.json")
        if not stats.gaps or (spec.gaps == "allow")
        else None
    )
    if stats.gaps:
        gaps = gaps_of(results)
        print(
            f"{profile.name}: {len(gaps)} of {spec.count} grid points could not be planned:\n"
            + gap_table(gaps),
            file=sys.stderr,
        )
        if lib is None:
            raise PlanningError(
                f"{len(gaps)} of {spec.count} grid points not planned (listed above); nothing"
                f" written (library.gaps: allow builds the library without them)"
            )
    return results, stats, text, lib


def _print_library_plan(profile, results, stats) -> None:
    from hopper_fw.errors import PlanningError

    spec = profile.library
    done = [r for r in results if not isinstance(r, PlanningError)]
    worst = max((r.terminal_error for r in done), default=float("nan"))
    print(
        f"{profile.name}: {len(done)} of {spec.count} maneuvers planned"
        f" ({stats.seeds} swarm seeds, {stats.continued} continued from neighbours,"
        f" {stats.fallbacks} planned alone, {stats.gaps} gaps); worst terminal error"
        f" {worst:.2g}"
    )


def _print_library_build(build) -> None:
    for name, a in build.axes.items():
        print(
            f"  {name:<4} {a.fmt.type:<6} lsb {a.lsb:g}: {a.coefficients.shape[1]} x {a.coef_type}"
            f" Q{a.frac_bits} per maneuver, max |vel_at - u| {a.max_error_lsb:.3f} LSB"
        )


def _build_library(profile, args) -> int:
    """Plans, compiles and verifies a library profile into ``args.output``: nothing is
    written unless every step passes (gaps only where the profile allows them)."""
    from hopper_fw.compiler.build import compile_set
    from hopper_fw.compiler.libverify import verify_library
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.fileio import staged_build

    profile = profile.with_overrides(seed=args.seed)
    results, stats, text, lib = _plan_library(profile)
    out = compile_set(lib, profile.firmware, profile.sha256, False, profile.description)
    files = {f"{profile.name}.plan.json": text, **out.files}
    with staged_build(args.output, profile.name) as stage:
        _write_build(stage, args.output, files, (args.profile,))
        _print_library_plan(profile, results, stats)
        _print_library_build(out.build)
        _accept_staged(verify_library(read_build(stage), lib), args.output)
    print(
        f"firmware sources: {args.output}/{profile.name}.h and {args.output}/{profile.name}.c;"
        f" manifest {args.output}/{profile.name}.json"
    )
    return 0


def _bus_config(args, manifest=None):
    """The profile's bus section (defaults without --profile), with -b overriding the bitrate
    and --estop setting estop_on_abort."""
    from dataclasses import replace

    from hopper_fw.canbus.config import BusConfig
    from hopper_fw.profile import load_profile

    config = BusConfig()
    if getattr(args, "profile", None):
        profile = load_profile(args.profile)
        if manifest is not None and not getattr(args, "profile_checked", False):
            _check_build_matches(manifest, profile, args.profile)
        config = profile.bus
    if getattr(args, "bitrate", None) is not None:  # -b 0 is refused, not ignored
        try:
            config = replace(config, bitrate=args.bitrate)
        except InputError as exc:
            raise InputError(f"-b/--bitrate: {exc.detail}") from None
    if getattr(args, "estop", False):
        config = replace(config, estop_on_abort=True)
    return config


def _check_build_matches(manifest, profile, profile_path: str) -> None:
    from hopper_fw.consistency import manifest_mismatch

    if profile.name != manifest.name:
        raise InputError(
            f"{profile_path}: profile {profile.name!r} does not match the build {manifest.name!r}"
        )
    diff = manifest_mismatch(manifest, profile)
    if diff:
        raise InputError(
            f"{manifest.directory}: not built from {profile_path} as it is now ({diff})"
        )


def _open_bus(args, config):
    """A python-can bus from can.cli's arguments, the profile's bus section or python-can's
    own configuration (environment, ~/.canrc)."""
    import can
    import can.cli

    if getattr(args, "interface", None) is None and config.interface:
        args.interface = config.interface
    if getattr(args, "channel", None) is None and config.channel:
        args.channel = config.channel
    try:
        return can.cli.create_bus_from_namespace(args)
    except (can.CanError, OSError, ValueError, ImportError, argparse.ArgumentError) as exc:
        cause = exc.__cause__ if isinstance(exc, argparse.ArgumentError) and exc.__cause__ else exc
        where = (
            f"{getattr(args, 'interface', None) or 'default'}/"
            f"{getattr(args, 'channel', None) or 'default'}"
        )
        # the environment, before anything was sent: exit 2, like a missing compiler
        raise InputError(f"cannot open the CAN bus ({where}): {cause}") from None


def _positive(text: str) -> float:
    """A finite number > 0 (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _seconds_or_off(text: str) -> float | str | None:
    """Seconds > 0, 'off' (None) or 'default' (the protocol's own; argparse type)."""
    if text in ("off", "default"):
        return None if text == "off" else text
    return _positive(text)


def _whole_at_least_one(text: str) -> int:
    """A whole number in [1, 2^31 - 1] (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 2**31 - 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}")
    return value


def _node_id(text: str) -> int:
    """A CAN node id, 0..63 (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 63:
        raise argparse.ArgumentTypeError(f"expected a node id in [0, 63], got {text!r}")
    return value


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (no usage block) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _microseconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected microseconds >= 0, got {text!r}")
    return value


def _cpu_latency(text: str) -> int | None:
    if text == "off":
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected microseconds >= 0 or 'off', got {text!r}")
    return value


def _cmd_stream(args) -> int:
    import signal

    from hopper_fw.canbus import Streamer, StreamOptions, preflight
    from hopper_fw.compiler.manifest import read_build

    manifest = _stream_subject(read_build(args.build), args)
    config = _bus_config(args, manifest)
    options = StreamOptions(
        late_abort=args.late_abort / 1e3,
        max_bus_load=args.max_bus_load / 100,
        spin=args.spin / 1e6,
        cpu_latency_us=args.cpu_latency,
    )
    load = preflight(manifest, config, options)
    if args.dry_run and not args.log:
        raise InputError("--dry-run needs --log FILE")
    if args.log:
        from hopper_fw.fileio import check_output

        check_output(args.log, (args.profile,))
    bus = None if args.dry_run else _open_bus(args, config)
    streamer = Streamer(bus, manifest, config, options, args.log, args.log_format)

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
        f"{manifest.name}: streamed {stats.ticks} ticks x 2 axes at {manifest.rate_hz} Hz "
        f"({config.protocol} protocol, worst-case bus load {load:.0%})"
    )
    print(f"  frames sent     {stats.frames_sent} (send retries {stats.send_retries})")
    if bus is None:
        print(f"  dry run: no bus, no timing; log {args.log}")
        return 0
    print(f"  duration        {stats.duration:.6f} s (nominal {stats.expected_duration:.6f} s)")
    print(
        f"  late ticks      {stats.late_ticks} (largest lateness {stats.max_lateness * 1e6:.0f} us)"
    )
    print(
        f"  period error    p50 {stats.period_error_p50 * 1e6:.0f} us, p99 "
        f"{stats.period_error_p99 * 1e6:.0f} us, max {stats.period_error_max * 1e6:.0f} us"
    )
    if options.cpu_latency_us is not None:
        print(
            "  cpu latency     "
            + (
                f"held at {options.cpu_latency_us} us (PM QoS)"
                if stats.cpu_latency_held
                else "not held (no write access to /dev/cpu_dma_latency)"
            )
        )
    if stats.positions:
        print("  driver position " + ", ".join(f"{a} {v}" for a, v in stats.positions.items()))
    if args.log:
        print(f"  log             {args.log}")
    return 0


def _stream_subject(build, args):
    """The manifest to stream: a single build's, or a library build's entry (--maneuver or
    --goal), checked against --profile as the library it came from."""
    from hopper_fw.compiler.manifest import LibraryManifest

    if not isinstance(build, LibraryManifest):
        if args.maneuver is not None or args.goal is not None:
            raise InputError(f"{args.build}: --maneuver/--goal: not a library build")
        return build
    if args.maneuver is None and args.goal is None:
        raise InputError(
            f"{args.build}: a library of {build.count} maneuvers: name one with --maneuver"
            f" INDEX or --goal KEY=VALUE,..."
        )
    if getattr(args, "profile", None):
        from hopper_fw.profile import load_profile

        _check_build_matches(build, load_profile(args.profile), args.profile)
        args.profile_checked = True
    index = args.maneuver if args.maneuver is not None else build.nearest(args.goal)
    entry = build.entry(index)
    if args.goal is not None:
        print(f"{build.name}: --goal is nearest to maneuver {index}")
    return entry


def _maneuver_index(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def _goal_values(text: str) -> dict[str, float]:
    out = {}
    for part in text.split(","):
        key, sep, value = part.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {part!r}")
        scale = 1.0
        if value.endswith("deg"):
            value, scale = value[:-3].strip(), math.pi / 180.0
        try:
            number = float(value) * scale
        except ValueError:
            raise argparse.ArgumentTypeError(f"{key}: expected a number, got {value!r}") from None
        if not math.isfinite(number) or abs(number) > 1e6:
            raise argparse.ArgumentTypeError(f"{key}: expected a finite number, got {value!r}")
        if key in out:
            raise argparse.ArgumentTypeError(f"{key} given twice")
        out[key] = number
    return out


def _protocol_options(args) -> dict:
    """The simulator options only this protocol has (the registry's sim_options)."""
    from hopper_fw.canbus.registry import lookup

    return {o.keyword: getattr(args, o.keyword) for o in lookup(args.protocol).sim_options}


def _cmd_sim_driver(args) -> int:
    import json
    import signal
    import threading

    from hopper_fw.canbus.config import BusConfig
    from hopper_fw.canbus.simulator import driver_filters, make_driver

    bus = _open_bus(args, BusConfig())
    bus.set_filters(driver_filters(args.protocol, args.node))
    stop = threading.Event()
    got: list[int] = []

    def on_signal(signum, _frame):
        got.append(signum)
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(
        f"hopper-fw sim-driver: {args.protocol} node {args.node} running (SIGINT stops it)",
        file=sys.stderr,
        flush=True,
    )
    driver = make_driver(
        args.protocol,
        bus,
        args.node,
        rate_hz=args.rate,
        heartbeat_period=args.heartbeat_period,
        watchdog_timeout=args.watchdog_timeout,
        fault_after_ticks=args.fault_after_ticks,
        **_protocol_options(args),
    )
    try:
        state = driver.run(stop=stop, once=args.once, timeout=args.timeout)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bus.shutdown()
    print(json.dumps(state, sort_keys=True), flush=True)
    if signal.SIGINT in got:
        return EXIT_INTERRUPTED
    return 0


def _cmd_dbc(args) -> int:
    from hopper_fw.axes import AXES
    from hopper_fw.canbus.dbc import generate_dbc
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.fileio import write_atomic
    from hopper_fw.profile import load_profile

    profile = load_profile(args.profile)
    if args.build:
        man = read_build(args.build)  # a single build's or a library's: the same LSBs
        _check_build_matches(man, profile, args.profile)
        lsb = {a: man.axes[a].lsb for a in AXES}
        rate = man.rate_hz
    else:
        fw = profile.firmware
        if fw.psi.lsb is None or fw.l.lsb is None:
            raise InputError(
                f"{args.profile}: firmware lsb is auto; give --build DIR so the "
                f"DBC uses the LSB the compiler chose"
            )
        lsb, rate = {"psi": fw.psi.lsb, "l": fw.l.lsb}, fw.rate_hz
    write_atomic(args.output, generate_dbc(profile.bus, lsb, rate), (args.profile,))
    print(f"{profile.name}: {profile.bus.protocol} DBC written to {args.output}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The command line: one sub-parser per command (``_parser_*``)."""
    parser = _Parser(
        prog="hopper-fw",
        description="Motor commands for the flight phase of a one-legged hopping robot.",
    )
    parser.add_argument("--version", action="version", version=f"hopper-fw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _parser_plan(sub)
    _parser_plot(sub)
    _parser_compile(sub)
    _parser_verify(sub)
    _parser_build(sub)
    _parser_library(sub)
    _parser_stream(sub)
    _parser_sim_driver(sub)
    _parser_dbc(sub)
    return parser


def _parser_plan(sub) -> None:
    p = sub.add_parser("plan", help="plan a maneuver: profile (YAML) -> plan file (JSON)")
    p.add_argument("profile", help="profile YAML file, e.g. profiles/paper_example.yaml")
    p.add_argument(
        "-o", "--output", metavar="PLAN.json", help="plan file to write (default: NAME.plan.json)"
    )
    p.add_argument("--seed", type=int, help="override planner.pso.seed")
    p.add_argument("--method", choices=("refined", "paper"), help="override planner.method")
    p.set_defaults(func=_cmd_plan)


def _parser_plot(sub) -> None:
    p = sub.add_parser("plot", help="plot a plan: configuration and controls over time")
    p.add_argument("plan", help="plan file (JSON)")
    p.add_argument("-o", "--output", metavar="PLOT.png", help="image to write (default NAME.png)")
    p.set_defaults(func=_cmd_plot)


def _parser_compile(sub) -> None:
    p = sub.add_parser("compile", help="compile a plan into fixed-point tables and C sources")
    p.add_argument("plan", help="plan file (JSON) from hopper-fw plan")
    p.add_argument("--profile", required=True, help="the profile (its firmware section)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument(
        "--header-only",
        action="store_true",
        help="one header with static const definitions instead of .h + .c",
    )
    p.set_defaults(func=_cmd_compile)


def _parser_verify(sub) -> None:
    p = sub.add_parser("verify", help="check a build through the C compiler (exit 4 on failure)")
    p.add_argument("build", metavar="OUTDIR", help="build directory from hopper-fw compile")
    p.add_argument("--plan", help="the plan file the build was made from")
    p.add_argument(
        "--theta-tol",
        type=_positive,
        default=1e-5,
        metavar="RAD",
        help="largest accepted theta(T) error of the ZOH re-simulation (1e-5)",
    )
    p.add_argument(
        "--no-record",
        dest="record",
        action="store_false",
        help="check only: leave the manifest without a verification record (stream needs one)",
    )
    p.set_defaults(func=_cmd_verify)


def _parser_build(sub) -> None:
    p = sub.add_parser("build", help="plan, compile and verify a profile in one go")
    p.add_argument("profile", help="profile YAML file")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument("--seed", type=int, help="override planner.pso.seed")
    p.add_argument("--header-only", action="store_true", help="single-header output")
    p.set_defaults(func=_cmd_build)


def _parser_library(sub) -> None:
    p = sub.add_parser(
        "library", help="plan, compile and verify a maneuver library (a profile with a grid)"
    )
    p.add_argument("profile", help="library profile YAML file (with a library section)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output directory")
    p.add_argument("--seed", type=int, help="override planner.pso.seed")
    p.set_defaults(func=_cmd_library)


def _parser_stream(sub) -> None:
    import can.cli

    p = sub.add_parser("stream", help="stream a build's setpoints to the drivers over CAN")
    p.add_argument("build", metavar="BUILD_DIR", help="build directory (its manifest)")
    p.add_argument("--profile", help="profile with the bus section (protocol, nodes, ...)")
    can.cli.add_bus_arguments(p)
    p.add_argument("--log", metavar="FILE", help="also write every frame to a log (candump)")
    p.add_argument(
        "--log-format",
        choices=("candump", "asc", "blf", "csv", "trc"),
        default="candump",
        help="the log's format, whatever FILE's suffix (default candump: can-utils' -L)",
    )
    p.add_argument("--dry-run", action="store_true", help="write the log without a bus")
    pick = p.add_mutually_exclusive_group()
    pick.add_argument(
        "--maneuver",
        type=_maneuver_index,
        metavar="INDEX",
        help="a library build: the maneuver to play (its grid index)",
    )
    pick.add_argument(
        "--goal",
        type=_goal_values,
        metavar="KEY=VALUE,...",
        help="a library build: play the grid point nearest these values, e.g."
        " goal.psi=-40deg,goal.theta=0.2 (rad, m or s; 'deg' allowed on angles)",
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
        "--max-bus-load",
        type=_positive,
        default=70.0,
        metavar="PCT",
        help="pre-flight limit of the worst-case bus load (default 70 %%)",
    )
    p.add_argument(
        "--spin",
        type=_microseconds,
        default=100.0,
        metavar="US",
        help="sleep until US before each tick, then poll the clock (default 100 us, "
        "at most a quarter period; 0: sleep only)",
    )
    p.add_argument(
        "--cpu-latency",
        type=_cpu_latency,
        default=0,
        metavar="US|off",
        help="hold the kernel's CPU wake-up latency (PM QoS, /dev/cpu_dma_latency) "
        "at US microseconds while streaming, when permitted (default 0)",
    )
    p.set_defaults(func=_cmd_stream)


def _parser_sim_driver(sub) -> None:
    import can.cli

    from hopper_fw.canbus.registry import PROTOCOLS

    p = sub.add_parser("sim-driver", help="simulate a motor driver on the bus")
    p.add_argument("--protocol", choices=tuple(PROTOCOLS), default="hopper")
    p.add_argument("--node", type=_node_id, required=True)
    can.cli.add_bus_arguments(p)
    p.add_argument(
        "--rate",
        type=_positive,
        default=1000.0,
        metavar="HZ",
        help="setpoint rate, for the watchdog (default 1000)",
    )
    p.add_argument("--heartbeat-period", type=_positive, default=0.1, metavar="S")
    p.add_argument(
        "--watchdog-timeout",
        type=_seconds_or_off,
        default="default",
        metavar="S|off|default",
        help="fault when nothing comes for S seconds while running (hopper: 0.1;"
        " odrive: off, as a new ODrive; any valid frame feeds it)",
    )
    _add_sim_options(p)
    p.add_argument("--fault-after-ticks", type=int, metavar="K", help="inject a fault")
    p.add_argument(
        "--once",
        action="store_true",
        help="exit when the stream has ended (done, aborted or faulted)",
    )
    p.add_argument("--timeout", type=_positive, metavar="S", help="exit after S seconds")
    p.set_defaults(func=_cmd_sim_driver)


def _add_sim_options(p) -> None:
    """The options that only one protocol's simulated driver takes, from the registry."""
    from hopper_fw.canbus.registry import PROTOCOLS, resolve

    types = {"positive": _positive, "whole": _whole_at_least_one}
    for entry in PROTOCOLS.values():
        for o in entry.sim_options:
            kw = {"choices": resolve(o.choices)} if o.kind == "choice" else {"type": types[o.kind]}
            if o.metavar is not None:
                kw["metavar"] = o.metavar
            p.add_argument(o.flag, dest=o.keyword, default=o.default, help=o.help, **kw)


def _parser_dbc(sub) -> None:
    p = sub.add_parser("dbc", help="write a DBC file of the bus with the build's scales")
    p.add_argument("--profile", required=True)
    p.add_argument("--build", metavar="DIR", help="build whose LSBs to use (needed for lsb: auto)")
    p.add_argument("-o", "--output", required=True, metavar="FILE.dbc")
    p.set_defaults(func=_cmd_dbc)


def main(argv: list[str] | None = None) -> int:
    """Runs one command; returns its exit status (argparse's 0 or 2 included)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "seed", None) is not None and args.seed < 0:
            parser.error("--seed must be >= 0")
    except SystemExit as exc:  # --help, or a bad option: one line, already printed
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
    except HopperError as exc:
        print(f"hopper-fw {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"hopper-fw {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. `hopper-fw verify build | head`: stop quietly, like SIGPIPE
        _drop_stdout()
        return 141
    except OSError as exc:  # the environment: e.g. stdout on a full disk (`> /dev/full`)
        _drop_stdout()
        where = f"{exc.filename}: " if exc.filename else "cannot write its output: "
        print(f"hopper-fw {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return InputError.exit_code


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
