"""Plan -> fixed-point setpoints, C sources and manifest (strings only; the caller writes).

One path for one maneuver and for a library of many: a single plan is the set of one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.checks import c_name, comment_text
from hopper_fw.compiler.blend import blend_error
from hopper_fw.compiler.cgen import generate
from hopper_fw.compiler.cgen_replan import generate_replan
from hopper_fw.compiler.config import (
    THETA_TOLERANCE,
    FirmwareConfig,
    check_table_bytes,
    valid_rate,
)
from hopper_fw.compiler.manifest import dumps_build, stored_crc32
from hopper_fw.compiler.quantize import (
    LIBRARY_COEF_TYPES,
    SINGLE_COEF_TYPES,
    Quantized,
    Row,
    quantize,
    s_mul,
    ticks_of,
    w_mul,
)
from hopper_fw.compiler.replan import build_view
from hopper_fw.compiler.view import Build
from hopper_fw.errors import CompileError, InputError
from hopper_fw.library import grid_constants
from hopper_fw.model import zoh_final_state
from hopper_fw.planner.planfile import PlanSet


@dataclass(frozen=True)
class Compiled:
    """A compiled plan: the typed ``build`` and ``files`` (file name -> content)."""

    build: Build
    files: dict[str, str]

    @property
    def name(self) -> str:
        return self.build.name


def compile_set(
    plan: PlanSet,
    firmware: FirmwareConfig,
    profile_sha256: str = "",
    header_only: bool = False,
    description: str | None = None,
) -> Compiled:
    """Quantises every maneuver of ``plan`` and generates ``NAME.h`` (+ ``NAME.c``) and the
    manifest ``NAME.json``; ``description`` (default: the plan's) heads the sources.

    Raises :class:`~hopper_fw.errors.CompileError` (bad input, exit 2) before producing
    anything when a value does not fit or misses a check, T * rate is not whole, or the
    name or description could not stand in C as they are.
    """
    try:
        name = c_name("name", plan.name)
        given = plan.description if description is None else description
        description = comment_text("description", given) if given else ""
    except InputError as exc:
        raise CompileError(str(exc)) from None
    if header_only and plan.is_library:
        raise CompileError("--header-only: a library is one .h and one .c")
    build = _quantized_build(plan, firmware, name, description, profile_sha256, header_only)
    files = generate(build)
    view = build_view(build) if build.replan else None
    if view is not None:  # one view: the C and the manifest hold the same tables
        files.update(generate_replan(view))
    files[f"{name}.json"] = dumps_build(build, files, view)
    return Compiled(build, files)


def _duration_steps(plan: PlanSet) -> tuple[list[float], int]:
    """(durations, stride) of the grid's duration axis (one duration: stride 1)."""
    if plan.grid is not None:
        for i, a in enumerate(plan.grid.axes):
            if a.key == "duration":
                return [float(v) for v in a.values()], math.prod(plan.grid.shape[i + 1 :])
    return [plan.base.duration], 1


def _storage(plan: PlanSet, ticks: tuple[int, ...]) -> str:
    if not plan.is_library:
        return "tables and coefficients"
    storage = plan.grid.storage  # tables: one duration (LibrarySpec)
    if storage == "tables":
        try:
            check_table_bytes(plan.count, ticks[0])
        except InputError as exc:
            raise CompileError(f"library.{exc}") from None
    return storage


def _quantized_build(
    plan: PlanSet,
    firmware: FirmwareConfig,
    name: str,
    description: str,
    profile_sha256: str,
    header_only: bool,
) -> Build:
    durations, stride = _duration_steps(plan)
    ticks = tuple(ticks_of(t, firmware.rate_hz) for t in durations)
    entries = plan.planned
    if not entries:
        raise CompileError("the library has no planned maneuver")
    storage = _storage(plan, ticks)
    steps = len(ticks)
    rows = [
        (e, ticks[(e.index // stride) % steps]) for e in entries
    ]  # each maneuver's N: its duration step's
    limits = {"psi": plan.limits.psi_rate, "l": plan.limits.l_rate}
    peaks = np.array([e.trajectory.peak_rates() for e in entries])  # (M, 2)
    axes = {
        axis: _quantize_axis(
            plan, axis, rows, firmware, float(peaks[:, i].max()), limits[axis], storage
        )
        for i, axis in enumerate(AXES)
    }
    _check_theta(plan, entries, axes, firmware.rate_hz, durations)
    blend = blend_error(plan) if storage == "coefficients" else {"max_theta_error": None}
    build = Build(
        name=name,
        description=description,
        plan=plan,
        rate_hz=firmware.rate_hz,
        durations=tuple(durations),
        ticks=ticks,
        s_mul=tuple(s_mul(n) for n in ticks),
        w_mul=tuple(w_mul(n) for n in ticks),
        duration_stride=stride,
        storage=storage,
        header_only=header_only,
        axes=axes,
        planned_mask=np.array([e is not None for e in plan.entries]),
        grid=grid_constants(plan.grid),
        crc32=0,  # of what the C stores, just below
        blend=blend,
        profile_sha256=profile_sha256,
        replan=firmware.replan,
    )
    if build.replan:
        _check_replan(build)
    return replace(build, crc32=stored_crc32(build))


def _check_replan(build: Build) -> None:
    """A re-plan's start table is solved from the library's blend (int32 coefficients) and
    varies goals."""
    if build.is_library and not build.can_blend:
        raise CompileError(
            "firmware.replan: the re-plan's start table is solved from the library's blend,"
            " which needs library.storage: coefficients with int32 coefficients"
        )
    for g in build.grid:
        if g.key != "duration" and not g.key.startswith("goal."):
            raise CompileError(
                f"firmware.replan: the re-plan shifts the start (liftoff); a library over"
                f" {g.key} cannot start it"
            )
    if build.header_only:
        raise CompileError("firmware.replan: the re-plan is a .c of its own (not header-only)")


def _check_theta(plan: PlanSet, entries, axes: dict[str, Quantized], rate: int, durations):
    """theta(T) of every stored stream through the zero-order hold, as verify re-simulates
    it: a miss past THETA_TOLERANCE is refused now (CompileError naming the rate that
    would do, from the error's 1 / rate^2), not by verify."""
    library_tables = plan.is_library and plan.grid.storage == "tables"
    kinds = [k for k in ("tables", "values") if getattr(axes["psi"], k) is not None]
    kinds = [k for k in kinds if not (k == "values" and library_tables)]  # not stored there
    worst, at = 0.0, None
    for i, e in enumerate(entries):
        n, m = int(axes["psi"].ticks[i]), e.maneuver
        for kind in kinds:
            u = [getattr(axes[a], kind)[i, :n].astype(float) * axes[a].lsb for a in AXES]
            final = zoh_final_state(plan.robot, m.start.as_array(), *u, m.duration / n)
            err = float(final[2] - m.goal.theta)
            if abs(err) > abs(worst):
                worst, at = err, e.index
    if abs(worst) > THETA_TOLERANCE:
        need = valid_rate(rate * math.sqrt(abs(worst) / (THETA_TOLERANCE / 2)), durations)
        where = f"maneuver {at}: " if plan.is_library else ""
        raise CompileError(
            f"firmware.rate_hz: {where}the zero-order hold at {rate} Hz misses theta(T) by"
            f" {worst:.2e} rad (verify's limit {THETA_TOLERANCE:g}); use rate_hz: {need} or more"
        )


def _quantize_axis(plan, axis, rows, firmware, peak, rate_limit, storage) -> Quantized:
    single = not plan.is_library
    return quantize(
        axis,
        [Row(e.index, e.poly(axis), e.maneuver.duration, n) for e, n in rows],
        plan.smooth_ends,
        firmware.axis(axis),
        peak,
        rate_limit,
        tables=storage != "coefficients",
        coef_types=SINGLE_COEF_TYPES if single else LIBRARY_COEF_TYPES,
        form_stored=storage != "tables",
        where=(lambda r: "") if single else (lambda r: f": maneuver {r.index}"),
    )
