"""The commands' work as library functions, for one maneuver and for a library alike.

* :func:`plan_profile`: a profile (single or library) -> its plan file's text, validated;
* :func:`load_plan`: a plan file and the profile it must have been planned from;
* :func:`compile_into`: a plan -> a build directory (staged, put in place whole);
* :func:`verify_into`: a build directory's checks, and the verification record;
* :func:`build_into`: plan, compile and verify in one go: nothing is written unless every
  step passed (the staging directory takes OUTDIR's place only then).

Nothing here prints: each returns what it did (or raises one of :mod:`hopper_fw.errors`),
and the CLI says it.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path

from hopper_fw.compiler.build import Compiled, compile_set
from hopper_fw.compiler.manifest import read_build, with_verification
from hopper_fw.compiler.verify import THETA_TOLERANCE, VerifyReport, find_plan, verify_build
from hopper_fw.errors import InputError, PlanningError, VerifyError
from hopper_fw.fileio import (
    NO_INPUTS,
    Inputs,
    build_lock,
    inputs,
    staged_build,
    write_atomic,
)
from hopper_fw.planner.planfile import Gap, PlanSet, loads_plan, read_plan


@dataclass(frozen=True)
class Planned:
    """A planned profile: its plan file's ``text`` and the validated ``plan``; a single
    plan's ``result`` (PlanResult), or a library's ``results`` (per grid point, PlanResult
    or PlanningError), batch ``stats`` and ``gaps``; and the ``seconds`` it took."""

    profile: object
    text: str
    plan: PlanSet
    result: object = None
    results: list | None = None
    stats: object = None
    gaps: tuple[Gap, ...] = ()
    seconds: float = 0.0


def plan_profile(profile, progress=None) -> Planned:
    """Plans ``profile``; a library's unreachable points fail it (PlanningError, exit 3,
    ``gaps`` attached) unless the profile allows gaps."""
    from hopper_fw.planner import plan_library_profile
    from hopper_fw.planner import plan_profile as plan_one

    start = time.perf_counter()
    name = f"{profile.name}.plan.json"
    if profile.library is None:
        result, text = plan_one(profile, progress)
        return Planned(profile, text, loads_plan(text, name), result, seconds=_since(start))
    from hopper_fw.planner.planfile import gaps_of

    results, stats, text = plan_library_profile(profile, progress)
    gaps = tuple(gaps_of(results))
    if gaps and profile.library.gaps != "allow":
        error = PlanningError(
            f"{len(gaps)} of {profile.library.count} grid points not planned (listed above);"
            f" nothing written (library.gaps: allow builds the library without them)"
        )
        error.gaps, error.regions = gaps, stats.regions
        raise error
    plan = loads_plan(text, name)
    return Planned(profile, text, plan, None, results, stats, gaps, _since(start))


def _since(start: float) -> float:
    return time.perf_counter() - start


def load_plan(plan_path: str, profile_path: str):
    """(PlanSet, Profile): the plan file, either kind, and the profile it must have been
    planned from as it is now (InputError naming the first field that differs)."""
    from hopper_fw.consistency import kind_mismatch, plan_mismatch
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


def compile_plan(plan: PlanSet, profile, header_only: bool = False) -> Compiled:
    """``plan`` compiled with ``profile``'s firmware section, its sources headed by the
    profile's description."""
    return compile_set(plan, profile.firmware, profile.sha256, header_only, profile.description)


def _stage(stage: Path, files: dict[str, str]) -> None:
    """Writes a build's files into its staging directory ``stage`` (see
    :func:`hopper_fw.fileio.staged_build`)."""
    for name, text in files.items():
        write_atomic(stage / name, text)


def compile_into(
    plan: PlanSet, profile, outdir, header_only: bool, given: Inputs = NO_INPUTS
) -> Compiled:
    """Compiles ``plan`` into ``outdir`` (staged: in place whole, or not at all); an
    ``outdir`` that is or holds one of the command's inputs ``given`` is refused before
    anything is compiled (:func:`hopper_fw.fileio.check_output_dir`)."""
    with staged_build(outdir, profile.name, given) as stage:
        compiled = compile_plan(plan, profile, header_only)
        _stage(stage, compiled.files)
        _drop_stale_plan(stage / f"{profile.name}.plan.json", plan)
    return compiled


def _drop_stale_plan(carried: Path, plan: PlanSet) -> None:
    """Removes the plan file ``staged_build`` carried over from the earlier build unless it
    is the plan compiled now: another plan beside the new manifest would not match it."""
    if not carried.is_file():
        return
    try:
        same = read_plan(carried).checksum == plan.checksum
    except InputError:
        same = False
    if not same:
        carried.unlink()


def _record(report: VerifyReport) -> None:
    """Rewrites the verified manifest with its verification record."""
    man = report.manifest
    text = with_verification(man, report.record())
    if man.path.read_text() != text:
        write_atomic(man.path, text)


def _failed(report: VerifyReport, tail: str = "") -> VerifyError:
    error = VerifyError(f"{len(report.failed)} check(s) failed: {', '.join(report.failed)}{tail}")
    error.report = report
    return error


def verify_into(
    build_dir,
    plan_path: str | None = None,
    theta_tolerance: float = THETA_TOLERANCE,
    record: bool = True,
    model_error: float = 0.10,
) -> VerifyReport:
    """Verifies a build directory (the plan: ``plan_path``, or its own plan file) and, with
    ``record``, writes the verification record into its manifest, under the build lock;
    ``model_error``: the relative error of I/m and d its theta(T) miss is stated for.
    A failed check raises VerifyError (exit 4) with the ``report`` attached."""
    man = read_build(build_dir)  # a missing build is refused before anything is locked
    plan = find_plan(man, plan_path)
    with build_lock(build_dir) if record else contextlib.nullcontext():
        report = verify_build(read_build(build_dir), plan, theta_tolerance, model_error)
        if not report.ok:
            raise _failed(report)
        if record:
            _record(report)
    return report


@dataclass(frozen=True)
class Built:
    """A built profile: how it was planned, compiled and verified (into ``outdir``)."""

    planned: Planned
    compiled: Compiled
    report: VerifyReport


def build_into(profile, outdir, header_only: bool = False, progress=None) -> Built:
    """Plans, compiles and verifies ``profile`` into ``outdir``: the staging directory
    takes its place only when every check passed (VerifyError with the ``report``
    attached, and ``outdir`` left as it was, otherwise).  ``outdir`` is checked and
    locked before planning: one that holds the profile, for one, is refused at once."""
    if header_only and profile.library is not None:
        raise InputError(f"{profile.source}: --header-only: a library is one .h and one .c")
    with staged_build(outdir, profile.name, inputs(profile=profile.source)) as stage:
        planned = plan_profile(profile, progress)
        compiled = compile_plan(planned.plan, profile, header_only)
        _stage(stage, {f"{profile.name}.plan.json": planned.text, **compiled.files})
        report = verify_build(stage, planned.plan)
        report.build = str(outdir)
        if not report.ok:
            raise _failed(report, f"; {outdir} left as it was")
        _record(report)
    return Built(planned, compiled, report)
