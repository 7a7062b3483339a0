"""Library plan -> one C module of many maneuvers, and its manifest (strings only).

Storage ``coefficients`` (the default): each maneuver is the integer coefficient
form of its two controls (:mod:`hopper_fw.compiler.quantize`), with one LSB,
one coefficient type and one Q format per axis for the whole library, so that a
maneuver costs only its coefficients: 2 axes x K x 4 bytes (int32 when the
coefficients fit with at least :data:`MIN_INT32_FRAC` fraction bits, else int64).
Storage ``tables``: each maneuver's two setpoint tables, as a single build has
them (one duration only; for small libraries).

Every entry is evaluated here with the bit-exact mirror of the C evaluator and
checked before anything is returned: exactly 0 at tick 0 and tick N, within
1 LSB of the plan's u(k dt) at every tick, within the axis type and the rate
limit.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import c_name, comment_text
from hopper_fw.compiler.blend import blend_error
from hopper_fw.compiler.config import FirmwareConfig
from hopper_fw.compiler.form import eval_form
from hopper_fw.compiler.manifest import LIBRARY_FORMAT, dumps_manifest, library_crc32
from hopper_fw.compiler.quantize import (
    HORNER_LIMIT,
    MAX_FRAC_BITS,
    MIN_FRAC_BITS,
    W_MUL_SHIFT,
    W_SHIFT,
    auto_lsb,
    p_coefficients,
    quantize_axis,
    round_half_away,
    ticks_of,
)
from hopper_fw.errors import CompileError, InputError
from hopper_fw.planner.libraryfile import LibraryPlan

MIN_INT32_FRAC = MIN_FRAC_BITS
"""int32 coefficients need at least this many fraction bits, else int64: an error of
2^-9 LSB per coefficient moves u = w p by at most K 2^-11 LSB (|s| <= 1, w <= 1/4)."""
MAX_TABLE_BYTES = 1 << 20
"""Largest library stored as tables (bytes of tables); larger ones use coefficients."""
GRID_SCALE = 1_000_000
"""Grid values in the C constants are integers in micro-units (urad, um, us)."""


@dataclass(frozen=True)
class LibraryAxis:
    """One control axis of a compiled library: format, and per maneuver its coefficients
    (M, K) int64 (Q ``frac_bits`` LSB) and setpoints (M, N_max + 1) int64 (0 past N)."""

    name: str
    type: str
    lsb: float
    lsb_auto: bool
    coef_type: str
    frac_bits: int
    cap: int | None  # the rate limit in LSB (rounded down), None without one
    coefficients: np.ndarray
    values: np.ndarray
    max_error_lsb: float
    displacement_error: np.ndarray  # played sum * lsb * dt - planned, SI, (M,)
    tables: np.ndarray | None = None  # storage "tables": (M, N + 1)


@dataclass(frozen=True)
class CompiledLibrary:
    name: str
    files: dict[str, str]
    axes: dict[str, LibraryAxis]
    ticks: tuple[int, ...]
    rate_hz: int
    planned: np.ndarray  # bool (M,)


def _duration_steps(lib: LibraryPlan) -> tuple[list[float], int, int]:
    """(durations, stride, steps) of the duration axis (one duration: stride 1, steps 1)."""
    spec = lib.spec
    for i, a in enumerate(spec.axes):
        if a.key == "duration":
            stride = math.prod(spec.shape[i + 1 :])
            return [float(v) for v in a.values()], stride, a.steps
    return [lib.base.duration], 1, 1


def duration_step(index: int, stride: int, steps: int) -> int:
    return (index // stride) % steps


def _forms(polys: list, smooth: bool, lsb: float, axis: str):
    """Exact s-coefficients in LSB, shape (M, K) of Fractions, and the bound of their
    Horner sums (LSB) and largest coefficient (LSB), over the library."""
    d = [[v / Fraction(lsb) for v in p_coefficients(p, smooth)] for p in polys]
    tail = max(
        (float(sum(abs(v) for v in row[j:])) for row in d for j in range(len(row))), default=0.0
    )
    big = max((float(abs(v)) for row in d for v in row), default=0.0)
    return d, tail, big


def _frac_and_type(tail: float, big: float, axis: str) -> tuple[int, str]:
    frac64 = MAX_FRAC_BITS if tail == 0 else math.floor(math.log2(HORNER_LIMIT / 2 / tail))
    frac64 = min(MAX_FRAC_BITS, frac64)
    if frac64 < MIN_FRAC_BITS:
        raise CompileError(
            f"firmware.axes.{axis}: the coefficient form needs more than 64 bits "
            f"(p reaches {tail:.3g} LSB); use a coarser lsb"
        )
    frac32 = MAX_FRAC_BITS if big == 0 else math.floor(math.log2((2**31 - 1) / big))
    if min(frac32, frac64) >= MIN_INT32_FRAC:
        return min(frac32, frac64), "int32"
    return frac64, "int64"


def _samples(d_rows, smooth: bool, ticks: int) -> np.ndarray:
    """u(k / N) / lsb at k = 0..N for every maneuver, (M, N + 1), from the s-form."""
    d = np.array([[float(v) for v in row] for row in d_rows])
    tau = np.arange(ticks + 1, dtype=float) / ticks
    s = 2.0 * tau - 1.0
    p = np.zeros((len(d), ticks + 1))
    for j in range(d.shape[1] - 1, -1, -1):
        p = p * s[None, :] + d[:, j : j + 1]
    w = tau * (1.0 - tau)
    if smooth:
        w = w * w
    out = p * w[None, :]
    out[:, 0] = out[:, -1] = 0.0
    return out


def compile_library(
    lib: LibraryPlan,
    firmware: FirmwareConfig,
    name: str | None = None,
    profile_sha256: str = "",
) -> CompiledLibrary:
    """Quantises every maneuver of ``lib`` and generates ``NAME.h``, ``NAME.c`` and
    ``NAME.json``; raises :class:`CompileError` (exit 2) before producing anything
    when an entry does not fit or misses a check."""
    from hopper_fw.compiler.libgen import generate_library

    try:
        name = c_name("name", name or lib.name)
        description = comment_text("description", lib.description) if lib.description else ""
    except InputError as exc:
        raise CompileError(str(exc)) from None
    durations, d_stride, d_steps = _duration_steps(lib)
    ticks = tuple(ticks_of(t, firmware.rate_hz) for t in durations)
    count = lib.spec.count
    planned = np.array([e is not None for e in lib.entries])
    entries = lib.planned
    if not entries:
        raise CompileError("the library has no planned maneuver")
    dstep = np.array([duration_step(e.index, d_stride, d_steps) for e in entries])
    storage = lib.spec.storage
    if storage == "tables":
        if d_steps > 1:
            raise CompileError("library.storage: tables need one duration; use coefficients")
        size = count * 2 * (ticks[0] + 1) * 4
        if size > MAX_TABLE_BYTES:
            raise CompileError(
                f"library.storage: tables would take {size} B (more than {MAX_TABLE_BYTES});"
                f" use coefficients"
            )
    s_mul = [round_half_away(Fraction(2**62, n)) for n in ticks]
    w_mul = [round_half_away(Fraction(2 ** (W_SHIFT + W_MUL_SHIFT), n * n)) for n in ticks]
    limits = {"psi": lib.limits.psi_rate, "l": lib.limits.l_rate}
    axes = {}
    for axis in AXES:
        fmt = firmware.axis(axis)
        polys = [e.poly(axis) for e in entries]
        if fmt.lsb is not None:
            lsb = fmt.lsb
        else:
            peak = max(_peak(e, axis) for e in entries)
            _, tail_si, _ = _forms(polys, lib.smooth_ends, 1.0, axis)
            lsb = auto_lsb(peak, tail_si, fmt)
        d, tail, big = _forms(polys, lib.smooth_ends, lsb, axis)
        frac, coef_type = _frac_and_type(tail, big, axis)
        cap = None if limits[axis] is None else math.floor(limits[axis] / lsb * (1 + 1e-12))
        coefs = np.array([[round_half_away(v * 2**frac) for v in row] for row in d], np.int64)
        n_max = max(ticks)
        values = np.zeros((len(entries), n_max + 1), dtype=np.int64)
        exact = np.zeros((len(entries), n_max + 1))
        for j, n in enumerate(ticks):
            rows = np.flatnonzero(dstep == j)
            if len(rows) == 0:
                continue
            try:
                values[rows, : n + 1] = eval_form(
                    coefs[rows], frac, n, s_mul[j], w_mul[j], lib.smooth_ends, cap
                )
            except OverflowError as exc:
                raise CompileError(f"firmware.axes.{axis}: {exc}") from None
            exact[rows, : n + 1] = _samples([d[r] for r in rows], lib.smooth_ends, n)
        tables = None
        if storage == "tables":
            tables = np.array(
                [
                    quantize_axis(
                        axis,
                        p,
                        lib.smooth_ends,
                        e.maneuver.duration,
                        ticks[0],
                        replace(fmt, lsb=lsb),
                        0.0,
                        limits[axis],
                    ).table
                    for e, p in zip(entries, polys, strict=True)
                ]
            )
        _check_axis(axis, entries, values, exact, ticks, dstep, fmt, lsb, limits[axis])
        played = tables if tables is not None else values
        dt = 1.0 / firmware.rate_hz
        disp = np.array(
            [
                int(played[i, : ticks[dstep[i]]].sum()) * lsb * dt - _integral(e, axis)
                for i, e in enumerate(entries)
            ]
        )
        axes[axis] = LibraryAxis(
            axis,
            fmt.type,
            lsb,
            fmt.lsb is None,
            coef_type,
            frac,
            cap,
            coefs,
            values,
            float(np.max(np.abs(values - exact))),
            disp,
            tables,
        )
    crc = library_crc32(axes, planned)
    meta = {
        "name": name,
        "description": description or f"{count} maneuvers",
        "profile_sha": profile_sha256 or "n/a",
        "plan_sha": lib.checksum,
        "rate": firmware.rate_hz,
        "durations": durations,
        "ticks": ticks,
        "d_stride": d_stride,
        "d_steps": d_steps,
        "s_mul": s_mul,
        "w_mul": w_mul,
        "smooth": lib.smooth_ends,
        "storage": storage,
        "crc": crc,
        "coefficients": {a: int(axes[a].coefficients.shape[1]) for a in AXES},
        "blend": blend_error(lib) if storage == "coefficients" else {"max_theta_error": None},
    }
    files = generate_library(name, lib, axes, planned, meta)
    doc = _manifest_doc(name, lib, firmware, axes, planned, meta, profile_sha256, files)
    files[f"{name}.json"] = dumps_manifest(doc, LIBRARY_FORMAT)
    return CompiledLibrary(name, files, axes, ticks, firmware.rate_hz, planned)


def _peak(entry, axis: str) -> float:
    from hopper_fw.planner.trajectory import Trajectory

    m = entry.maneuver
    traj = Trajectory(m.robot, m.duration, m.start, entry.psi_poly, entry.l_poly)
    return traj.peak_rates()[AXES.index(axis)]


def _integral(entry, axis: str) -> float:
    poly = entry.poly(axis)
    return float(
        Fraction(entry.maneuver.duration) * sum(Fraction(c) / (i + 1) for i, c in enumerate(poly))
    )


def _check_axis(axis, entries, values, exact, ticks, dstep, fmt, lsb, rate) -> None:
    lo, hi = fmt.range
    for i, e in enumerate(entries):
        n = ticks[dstep[i]]
        v = values[i, : n + 1]
        where = f"firmware.axes.{axis}: maneuver {e.index}"
        if v[0] != 0 or v[n] != 0:  # cannot happen (w is exactly 0 there): stated
            raise CompileError(f"{where}: the form is not exactly zero at its ends")
        worst = int(np.argmax(np.abs(v - exact[i, : n + 1])))
        if abs(v[worst] - exact[i, worst]) > 1.0:
            raise CompileError(
                f"{where}: tick {worst} is {v[worst] - exact[i, worst]:+.3f} LSB off the plan"
                f" (limit 1)"
            )
        if v.min() < lo or v.max() > hi:
            k = int(np.argmax((v < lo) | (v > hi)))
            raise CompileError(
                f"{where}: tick {k} needs {int(v[k])} LSB at lsb {lsb:g}, outside {fmt.type}"
                f" range [{lo}, {hi}]; use a coarser lsb or int32"
            )
        if rate is not None and np.max(np.abs(v)) * lsb > rate:
            raise CompileError(
                f"{where}: a setpoint of {np.max(np.abs(v)) * lsb:.6g}"
                f" {VELOCITY_UNIT[axis]} passes the rate limit {rate:g} after rounding;"
                f" use a finer lsb"
            )


def grid_constants(lib: LibraryPlan) -> list[dict]:
    """Per grid axis: key, unit, steps, stride, and from/to in micro-units (integers)."""
    out = []
    shape = lib.spec.shape
    for i, a in enumerate(lib.spec.axes):
        for end in (a.start, a.stop):
            if abs(end) * GRID_SCALE > 2**31 - 1:
                raise CompileError(
                    f"library.grid.{a.key}: {end!r} does not fit the C constants"
                    f" (int32 micro-units: |value| <= 2147.48)"
                )
        unit = "s" if a.key == "duration" else ("m" if a.key.endswith(".l") else "rad")
        out.append(
            {
                "key": a.key,
                "unit": unit,
                "micro_unit": {"s": "us", "m": "um", "rad": "urad"}[unit],
                "steps": a.steps,
                "stride": math.prod(shape[i + 1 :]),
                "from": a.start,
                "to": a.stop,
                "from_u": int(round_half_away(Fraction(a.start) * GRID_SCALE)),
                "to_u": int(round_half_away(Fraction(a.stop) * GRID_SCALE)),
            }
        )
    return out


def nearest_index(grid: list[dict], goal_u) -> int:
    """The grid index nearest to ``goal_u`` (one integer per grid axis, micro-units), as
    the generated ``<prefix>_index_of`` computes it (clamped to the grid)."""
    index = 0
    for g, x in zip(grid, goal_u, strict=True):
        lo, hi, n = g["from_u"], g["to_u"], g["steps"]
        if x <= lo:
            i = 0
        elif x >= hi:
            i = n - 1
        else:
            i = ((x - lo) * (n - 1) * 2 + (hi - lo)) // (2 * (hi - lo))
        index += i * g["stride"]
    return index


def _manifest_doc(name, lib, firmware, axes, planned, meta, profile_sha256, files) -> dict:
    from hopper_fw.compiler.libgen import can_blend

    entries = lib.planned
    dt = 1.0 / firmware.rate_hz
    return {
        "name": name,
        "generator": f"hopper-fw {__version__}",
        "library_plan": {"checksum": lib.checksum, "name": lib.name},
        "profile_sha256": profile_sha256,
        "rate_hz": firmware.rate_hz,
        "durations": meta["durations"],
        "ticks": list(meta["ticks"]),
        "s_mul": meta["s_mul"],
        "w_mul": meta["w_mul"],
        "duration_stride": meta["d_stride"],
        "smooth_ends": lib.smooth_ends,
        "storage": meta["storage"],
        "model": lib.robot.as_dict(),
        "limits": lib.limits.as_dict(),
        "duration": lib.base.duration,  # the base maneuver; each entry has its own below
        "start": lib.base.start.as_dict(),
        "goal": lib.base.goal.as_dict(),
        "grid": grid_constants(lib),
        "count": lib.spec.count,
        "planned": int(planned.sum()),
        "unreachable": [{"index": g.index, "point": g.point, "reason": g.reason} for g in lib.gaps],
        "crc32": meta["crc"],
        "crc32_hex": f"0x{meta['crc']:08x}",
        "blend": {"available": can_blend(axes, meta), **meta["blend"]},
        "axes": {
            a: {
                "type": ax.type,
                "lsb": ax.lsb,
                "lsb_auto": ax.lsb_auto,
                "unit": VELOCITY_UNIT[a],
                "coefficient_type": ax.coef_type,
                "frac_bits": ax.frac_bits,
                "cap_lsb": ax.cap,
                "coefficients_per_maneuver": int(ax.coefficients.shape[1]),
                "max_error_lsb": ax.max_error_lsb,
                "max_displacement_error": float(np.max(np.abs(ax.displacement_error))),
                "peak": float(np.max(np.abs(ax.values)) * ax.lsb),
            }
            for a, ax in axes.items()
        },
        "maneuvers": [
            {
                "index": e.index,
                "duration": e.maneuver.duration,
                "start": e.maneuver.start.as_dict(),
                "goal": e.maneuver.goal.as_dict(),
                "coefficients": {a: [int(v) for v in axes[a].coefficients[i]] for a in AXES},
                **(
                    {"tables": {a: [int(v) for v in axes[a].tables[i]] for a in AXES}}
                    if meta["storage"] == "tables"
                    else {}
                ),
                "displacement_error": {a: float(axes[a].displacement_error[i]) for a in AXES},
                "played_sum": {
                    a: int(
                        (axes[a].tables if axes[a].tables is not None else axes[a].values)[i].sum()
                    )
                    for a in AXES
                },
            }
            for i, e in enumerate(entries)
        ],
        "dt": dt,
        "files": {
            fn: "sha256:" + hashlib.sha256(text.encode()).hexdigest() for fn, text in files.items()
        },
        "verification": None,
    }
