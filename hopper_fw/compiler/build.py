"""Plan file -> fixed-point tables, C sources and manifest (strings only; the CLI writes)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import c_name, comment_text
from hopper_fw.compiler.cgen import generate
from hopper_fw.compiler.config import FirmwareConfig
from hopper_fw.compiler.manifest import dumps_manifest, table_crc32
from hopper_fw.compiler.quantize import AxisTable, quantize_axis, ticks_of
from hopper_fw.errors import CompileError, InputError
from hopper_fw.planner.planfile import PlanFile


@dataclass(frozen=True)
class CompiledPlan:
    """A compiled plan: ``files`` maps file name to content; ``axes`` the quantised axes."""

    name: str
    files: dict[str, str]
    axes: list[AxisTable]
    crc32: int
    ticks: int
    rate_hz: int


def compile_plan(
    plan: PlanFile,
    firmware: FirmwareConfig,
    name: str | None = None,
    profile_sha256: str = "",
    header_only: bool = False,
    description: str = "",
) -> CompiledPlan:
    """Quantises ``plan`` and generates ``NAME.h`` (+ ``NAME.c``) and ``NAME.json``.

    Raises :class:`~hopper_fw.errors.CompileError` (bad input, exit 2) before
    producing anything when a value does not fit or T * rate is not whole, or when
    the name or description could not stand in C as they are.
    """
    try:
        name = c_name("name", name or plan.name)
        description = comment_text("description", description) if description else ""
    except InputError as exc:
        raise CompileError(str(exc)) from None
    ticks = ticks_of(plan.duration, firmware.rate_hz)
    peaks = plan.trajectory.peak_rates()
    limits = {"psi": plan.limits.psi_rate, "l": plan.limits.l_rate}
    axes = [
        quantize_axis(
            axis,
            plan.poly(axis),
            plan.smooth_ends,
            plan.duration,
            ticks,
            firmware.axis(axis),
            peak,
            limits[axis],
        )
        for axis, peak in zip(AXES, peaks, strict=True)
    ]
    crc = table_crc32([(a.table, a.fmt.type) for a in axes])
    meta = {
        "rate": firmware.rate_hz,
        "duration": plan.duration,
        "poly": {"psi": plan.psi_poly, "l": plan.l_poly},
        "description": description or f"{plan.duration:g} s, {ticks} ticks",
        "name": name,
        "profile_sha": profile_sha256 or "n/a",
        "plan_sha": plan.checksum,
    }
    files = generate(name, axes, crc, meta, header_only)
    dt = 1.0 / firmware.rate_hz
    doc = {
        "name": name,
        "generator": f"hopper-fw {__version__}",
        "plan": {"checksum": plan.checksum, "method": plan.method, "energy": plan.energy},
        "profile_sha256": profile_sha256,
        "rate_hz": firmware.rate_hz,
        "ticks": ticks,
        "duration": plan.duration,
        "smooth_ends": plan.smooth_ends,
        "model": plan.robot.as_dict(),
        "start": plan.start.as_dict(),
        "goal": plan.goal.as_dict(),
        "limits": plan.limits.as_dict(),
        "header_only": header_only,
        "crc32": crc,
        "crc32_hex": f"0x{crc:08x}",
        "axes": {a.name: _axis_doc(a, dt) for a in axes},
        "files": {
            fn: "sha256:" + hashlib.sha256(text.encode()).hexdigest() for fn, text in files.items()
        },
        "verification": None,  # hopper-fw verify records its checks here
    }
    files[f"{name}.json"] = dumps_manifest(doc)
    return CompiledPlan(name, files, axes, crc, ticks, firmware.rate_hz)


def _axis_doc(a: AxisTable, dt: float) -> dict:
    table = a.table
    return {
        "type": a.fmt.type,
        "lsb": a.lsb,
        "lsb_auto": a.fmt.lsb is None,
        "unit": VELOCITY_UNIT[a.name],
        "length": len(table),
        "min": int(table.min()),
        "max": int(table.max()),
        "peak": float(abs(table).max() * a.lsb),
        "sum": int(table.sum()),
        "displacement_planned": a.displacement,
        "displacement_table": float(int(table.sum()) * a.lsb * dt),
        "displacement_error": float(int(table.sum()) * a.lsb * dt - a.displacement),
        "max_quantisation_error_lsb": a.max_error_lsb,
        "moved_entries": a.moved,
        "coefficient_form": {
            "frac_bits": a.form.frac_bits,
            "coefficients": list(a.form.coefficients),
            "s_mul": a.form.s_mul,
            "w_mul": a.form.w_mul,
            "max_diff_lsb": a.form_diff_lsb,
        },
        "table": [int(v) for v in table],
    }
