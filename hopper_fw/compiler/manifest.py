"""The build manifest (``hopper-build/1``, JSON): the contract with the CAN streamer.

This module is the only place that writes or reads it.  It carries the
tables themselves (so the streamer never parses C), their formats, the
CRC, the quantisation figures and the hashes of the generated sources.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zlib
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import (
    NUMBER,
    TEXT,
    WHOLE,
    at,
    boolean,
    c_name,
    choice,
    items,
    keyed,
    real,
    record,
    shaped,
    shown,
    whole,
)
from hopper_fw.checks import text as one_line
from hopper_fw.compiler.config import COEF_RANGE, INT_TYPES, LSB_RANGE, MAX_TICKS, tick_count
from hopper_fw.compiler.view import Build, BuildLayout
from hopper_fw.errors import InputError, ManifestError
from hopper_fw.fileio import (
    content_checksum,
    json_format,
    parse_json,
    read_input,
    signed_document,
)
from hopper_fw.library import (
    GRID_KEYS,
    MAX_POINTS,
    GridAxis,
    GridConstant,
    LibrarySpec,
    nearest_index,
    off_grid,
    to_micro,
)
from hopper_fw.model import DURATION, Limits, Maneuver, Robot, State
from hopper_fw.planner.sensitivity import RECORD as SENSITIVITY_RECORD
from hopper_fw.planner.sensitivity import sensitivity

FORMAT = "hopper-build/1"
LIBRARY_FORMAT = "hopper-library-build/1"
COEF_DTYPES = {"int32": "<i4", "int64": "<i8"}
TABLE_DTYPES = {"int16": "<i2", "int32": "<i4"}


def table_crc32(tables: list[tuple[np.ndarray, str]]) -> int:
    """CRC-32 (zlib) of the tables in order, each as little-endian bytes of its type."""
    crc = 0
    for values, ctype in tables:
        crc = zlib.crc32(np.asarray(values, dtype=TABLE_DTYPES[ctype]).tobytes(), crc)
    return crc & 0xFFFFFFFF


def full_rows(rows: np.ndarray, planned: np.ndarray) -> np.ndarray:
    """Per-maneuver rows (planned ones only) as the library's (COUNT, ...) array, a gap's
    row all zeros (the C arrays' layout)."""
    out = np.zeros((len(planned),) + rows.shape[1:], dtype=np.int64)
    out[np.asarray(planned, dtype=bool)] = rows
    return out


def stored_crc32(build: Build) -> int:
    """CRC-32 (zlib) of what the build's C stores, psi then l, as little-endian bytes in
    their C type, (COUNT, ...) rows with a gap's zero: the tables where it stores them (a
    single build: its two tables), else the coefficients."""
    crc = 0
    for name in AXES:
        a = build.axes[name]
        if a.tables is not None:
            rows = a.tables[:, : build.ticks[0] + 1]
            data = full_rows(rows, build.planned_mask).astype(TABLE_DTYPES[a.fmt.type])
        else:
            data = full_rows(a.coefficients, build.planned_mask).astype(COEF_DTYPES[a.coef_type])
        crc = zlib.crc32(data.tobytes(), crc)
    return crc & 0xFFFFFFFF


def dumps_manifest(doc: dict, fmt: str = FORMAT) -> str:
    doc = dict(doc)
    doc["format"] = fmt
    doc["checksum"] = content_checksum(doc)
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


def dumps_build(build: Build, sources: dict[str, str], replan=None) -> str:
    """The manifest's text for ``build``, whose C ``sources`` (file name -> text) it
    records by hash (no timestamps: same input, same bytes); ``replan``: the
    :class:`~hopper_fw.compiler.replan.ReplanView` its re-plan was generated from."""
    hashes = {
        fn: "sha256:" + hashlib.sha256(text.encode()).hexdigest() for fn, text in sources.items()
    }
    if build.is_library:
        doc = _library_document(build, hashes, replan)
        return dumps_manifest(doc, LIBRARY_FORMAT)
    return dumps_manifest(_single_document(build, hashes, replan), FORMAT)


def _single_document(build: Build, hashes: dict, replan=None) -> dict:
    plan, entry = build.plan, build.plan.entry
    m = entry.maneuver
    return {
        "name": build.name,
        "generator": f"hopper-fw {__version__}",
        "plan": {"checksum": plan.checksum, "method": plan.method, "energy": entry.energy},
        "profile_sha256": build.profile_sha256,
        "rate_hz": build.rate_hz,
        "ticks": build.ticks[0],
        "duration": m.duration,
        "smooth_ends": plan.smooth_ends,
        "model": m.robot.as_dict(),
        "start": m.start.as_dict(),
        "goal": m.goal.as_dict(),
        "limits": m.limits.as_dict(),
        "header_only": build.header_only,
        "crc32": build.crc32,
        "crc32_hex": f"0x{build.crc32:08x}",
        "axes": {a: _single_axis(build, build.axes[a]) for a in AXES},
        "sensitivity": sensitivity(entry.trajectory).as_dict(),
        **({} if plan.robust is None else {"robust": plan.robust}),
        **_replan_doc(build, replan),
        "files": hashes,
        "verification": None,  # hopper-fw verify records its checks here
    }


def _replan_doc(build: Build, view) -> dict:
    """The re-plan's record (``firmware.replan``): its files, constants and the float32
    tables (and a single build's start) its C holds, from its ``view``."""
    if not build.replan:
        return {}
    from hopper_fw.compiler import replan as rp

    return {
        "replan": {
            "files": [f"{build.name}_replan.h", f"{build.name}_replan.c"],
            **rp.record_constants(),
            **view.record(),
        }
    }


def _single_axis(build: Build, a) -> dict:
    table, dt = a.tables[0], build.dt
    played = int(table.sum())
    return {
        "type": a.fmt.type,
        "lsb": a.lsb,
        "lsb_auto": a.fmt.lsb is None,
        "unit": VELOCITY_UNIT[a.name],
        "length": len(table),
        "min": int(table.min()),
        "max": int(table.max()),
        "peak": float(abs(table).max() * a.lsb),
        "sum": played,
        "displacement_planned": float(a.displacement[0]),
        "displacement_table": float(played * a.lsb * dt),
        "displacement_error": float(played * a.lsb * dt - a.displacement[0]),
        "max_quantisation_error_lsb": a.table_error_lsb,
        "moved_entries": int(a.moved[0]),
        "coefficient_form": {
            "frac_bits": a.frac_bits,
            "coefficients": [int(v) for v in a.coefficients[0]],
            "s_mul": build.s_mul[0],
            "w_mul": build.w_mul[0],
            "cap_lsb": a.cap,
            "max_diff_lsb": a.form_diff_lsb,
            "max_error_lsb": a.max_error_lsb,
        },
        "table": [int(v) for v in table],
    }


def _displacement_errors(build: Build, a) -> np.ndarray:
    """Per maneuver: the played sum * lsb * dt minus the planned displacement (SI)."""
    played = a.tables if a.tables is not None else a.values
    return np.array(
        [
            int(played[i, :n].sum()) * a.lsb * build.dt - a.displacement[i]
            for i, n in enumerate(a.ticks.tolist())
        ]
    )


def _library_document(build: Build, hashes: dict, replan=None) -> dict:
    plan = build.plan
    errors = {a: _displacement_errors(build, build.axes[a]) for a in AXES}
    return {
        "name": build.name,
        "generator": f"hopper-fw {__version__}",
        "library_plan": {"checksum": plan.checksum, "name": plan.name},
        "profile_sha256": build.profile_sha256,
        "rate_hz": build.rate_hz,
        "durations": list(build.durations),
        "ticks": list(build.ticks),
        "s_mul": list(build.s_mul),
        "w_mul": list(build.w_mul),
        "duration_stride": build.duration_stride,
        "smooth_ends": plan.smooth_ends,
        "storage": build.storage,
        "model": plan.robot.as_dict(),
        "limits": plan.limits.as_dict(),
        "duration": plan.base.duration,  # the base maneuver; each entry has its own below
        "start": plan.base.start.as_dict(),
        "goal": plan.base.goal.as_dict(),
        "grid": [_grid_doc(g) for g in build.grid],
        "count": build.count,
        "planned": int(build.planned_mask.sum()),
        "unreachable": [
            {"index": g.index, "point": g.point, "reason": g.reason} for g in plan.gaps
        ],
        "crc32": build.crc32,
        "crc32_hex": f"0x{build.crc32:08x}",
        "blend": {"available": build.can_blend, **build.blend},
        "axes": {a: _library_axis(build.axes[a], errors[a]) for a in AXES},
        "maneuvers": [_maneuver_doc(build, i, e, errors) for i, e in enumerate(plan.planned)],
        **({} if plan.robust is None else {"robust": plan.robust}),
        **_replan_doc(build, replan),
        "dt": build.dt,
        "files": hashes,
        "verification": None,
    }


GRID_FIELDS = (
    ("key", "key"), ("unit", "unit"), ("micro_unit", "micro_unit"), ("steps", "steps"),
    ("stride", "stride"), ("from", "start"), ("to", "stop"), ("from_u", "start_u"),
    ("to_u", "stop_u"),
)  # fmt: skip
"""A grid axis' record in the manifest: (its key in the file, the GridConstant field)."""


def _grid_doc(g) -> dict:
    return {key: getattr(g, name) for key, name in GRID_FIELDS}


def _library_axis(a, errors: np.ndarray) -> dict:
    return {
        "type": a.fmt.type,
        "lsb": a.lsb,
        "lsb_auto": a.fmt.lsb is None,
        "unit": VELOCITY_UNIT[a.name],
        "coefficient_type": a.coef_type,
        "frac_bits": a.frac_bits,
        "cap_lsb": a.cap,
        "coefficients_per_maneuver": int(a.coefficients.shape[1]),
        "max_error_lsb": a.max_error_lsb,
        "max_displacement_error": float(np.max(np.abs(errors))),
        "peak": float(np.max(np.abs(a.values)) * a.lsb),
    }


def _maneuver_doc(build: Build, i: int, e, errors: dict) -> dict:
    axes = build.axes
    m = e.maneuver
    doc = {
        "index": e.index,
        "duration": m.duration,
        "start": m.start.as_dict(),
        "goal": m.goal.as_dict(),
        "coefficients": {a: [int(v) for v in axes[a].coefficients[i]] for a in AXES},
    }
    if build.storage == "tables":
        doc["tables"] = {a: [int(v) for v in axes[a].tables[i]] for a in AXES}
    doc["displacement_error"] = {a: float(errors[a][i]) for a in AXES}
    doc["played_sum"] = {
        a: int((axes[a].tables if axes[a].tables is not None else axes[a].values)[i].sum())
        for a in AXES
    }
    doc["sensitivity"] = sensitivity(e.trajectory).as_dict()
    return doc


# --- reading -------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisRecord:
    """One control axis of a build as its manifest records it: setpoint type, LSB (SI per
    count), unit; the coefficient form's type, Q format and rate cap (LSB, None without a
    limit); per planned maneuver its ``coefficients`` (M, K) int64 and, where the build
    stores tables (a single build; a library of tables), its ``tables`` (M, N + 1)."""

    name: str
    type: str
    lsb: float
    lsb_auto: bool
    unit: str
    coef_type: str
    frac_bits: int
    cap: int | None
    coefficients: np.ndarray
    tables: np.ndarray | None


@dataclass(frozen=True)
class ManeuverRecord:
    """One planned maneuver of a build: its grid index (0 in a single build), the
    maneuver's duration (s), start and goal, and its planned displacement per axis (SI,
    recorded by a single build; None in a library's record)."""

    index: int
    duration: float
    start: State
    goal: State
    displacement: dict[str, float] | None = None


@dataclass(frozen=True)
class BuildManifest(BuildLayout):
    """A loaded, validated build manifest of either format: a single build
    (``hopper-build/1``, the set of one) or a library (``hopper-library-build/1``), its
    layout (:class:`~hopper_fw.compiler.view.BuildLayout`, ``axes`` its AxisRecords)
    and what it records of the plan: ``robot``, ``limits``, ``base`` (the maneuver a
    library's grid varies, a single build's own), ``planned`` (the indices of the planned
    maneuvers, ascending) and ``maneuvers`` their records, the ``unreachable`` points;
    the source ``files``' hashes and ``verification``, the record a passed verify wrote
    (None before)."""

    format: str
    """FORMAT (a single build) or LIBRARY_FORMAT."""
    smooth_ends: bool
    robot: Robot
    limits: Limits
    """The plan's limits: the rate limits and l_range the checks hold the setpoints to."""
    base: ManeuverRecord
    count: int
    """Maneuvers (grid points), planned or gaps."""
    planned: tuple[int, ...]
    maneuvers: tuple[ManeuverRecord, ...]
    unreachable: tuple[dict, ...]
    """Per gap: index, point, reason."""
    plan_checksum: str
    files: dict[str, str]
    """Source file name -> 'sha256:<hex>' of its bytes as the build wrote them."""
    verification: dict | None
    document: dict
    """The parsed file, kept to rewrite it with a verification record (read attributes)."""
    directory: Path
    path: Path | None = None
    replan: dict | None = None
    """The re-plan's record (``NAME_replan.h``/``.c`` generated: ``firmware.replan``), None
    without one."""
    robust: dict | None = None
    """The box of I/m and d the plan was made robust for (``planner.robust`` as given),
    None for a nominal plan (or a build made before the manifest recorded it)."""

    @property
    def is_library(self) -> bool:
        return self.format == LIBRARY_FORMAT

    @property
    def planned_mask(self) -> np.ndarray:
        """(count,) bool: which maneuvers are planned (the others are gaps)."""
        mask = np.zeros(self.count, dtype=bool)
        mask[list(self.planned)] = True
        return mask

    def duration_step(self, index: int) -> int:
        return (index // self.duration_stride) % len(self.ticks)

    def ticks_of(self, index: int) -> int:
        return self.ticks[self.duration_step(index)]

    def row(self, index: int) -> int:
        """The row of maneuver ``index`` in the per-maneuver arrays; InputError for an
        index out of range or a gap."""
        if not 0 <= index < self.count:
            raise InputError(f"maneuver {index}: the library has maneuvers 0..{self.count - 1}")
        row = int(np.searchsorted(self.planned, index))
        if row >= len(self.planned) or self.planned[row] != index:
            reasons = {g["index"]: g["reason"] for g in self.unreachable}
            raise InputError(
                f"maneuver {index} is a gap of the library (not planned: "
                f"{reasons.get(index, 'unreachable')})"
            )
        return row

    def form_values(self, index: int) -> dict[str, np.ndarray]:
        """Maneuver ``index``'s coefficient form at every tick per axis, (N + 1,) int64 LSB:
        the bit-exact mirror of the generated ``vel_at``."""
        from hopper_fw.compiler.form import eval_form

        row, d = self.row(index), self.duration_step(index)
        return {
            name: eval_form(
                a.coefficients[row : row + 1],
                a.frac_bits,
                self.ticks[d],
                self.s_mul[d],
                self.w_mul[d],
                self.smooth_ends,
                a.cap,
            )[0]
            for name, a in self.axes.items()
        }

    def setpoints(self, index: int) -> dict[str, np.ndarray]:
        """Maneuver ``index``'s setpoints per axis, (N + 1,) int64 LSB: its table where the
        build stores one, else the coefficient form (as ``vel_at`` gives it)."""
        if self.storage == "coefficients":
            return self.form_values(index)
        row = self.row(index)
        return {name: a.tables[row].copy() for name, a in self.axes.items()}

    def playback(self, index: int | None = None) -> Playback:
        """What the streamer plays: maneuver ``index`` (None: a single build's one) as
        tables, bound to this manifest (its verification record and source hashes)."""
        if index is None:
            if self.is_library:
                raise InputError(
                    f"{self.directory}: a library of {self.count} maneuvers: name one with"
                    f" --maneuver INDEX or --goal KEY=VALUE,..."
                )
            index = 0
        values = self.setpoints(index)
        axes = {a: PlaybackAxis(a, r.type, r.lsb, r.unit, values[a]) for a, r in self.axes.items()}
        crc = table_crc32([(values[a], self.axes[a].type) for a in AXES])
        name = f"{self.name}[{index}]" if self.is_library else self.name
        return Playback(name, index, self.rate_hz, self.ticks_of(index), crc, axes, self)

    def replanned(self, liftoff, ticks: int, goal) -> tuple[Playback, object]:
        """What the generated re-plan plays (through its mirror) for the liftoff state
        (psi0 rad, l0 m, theta0 rad), N = ``ticks`` (2..replan.MAX_TICKS) and the ``goal``
        (psi, l, theta): (the playback, the :class:`~hopper_fw.compiler.replan.Replanned`
        of the one state).  InputError for a build without the re-plan
        (``firmware.replan``) or N out of range."""
        from hopper_fw.compiler import replan as rp
        from hopper_fw.compiler import replan_verify as rv

        if self.replan is None:
            raise InputError(
                f"{self.directory}: --liftoff: the build has no re-plan (firmware.replan: true)"
            )
        n = int(ticks)
        if not 2 <= n <= rp.MAX_TICKS:
            raise InputError(f"the re-plan plays 2 to {rp.MAX_TICKS} ticks, got {n}")
        states = rv.LiftoffStates(
            np.array([liftoff], dtype=float), np.array([goal], dtype=float), np.array([n])
        )
        m = rv.mirror(self, states)
        values = m.setpoints(0) if m.status[0] == 0 else np.zeros((2, max(n, 1) + 1), np.int64)
        axes = {
            a: PlaybackAxis(a, r.type, r.lsb, r.unit, values[i])
            for i, (a, r) in enumerate(self.axes.items())
        }
        crc = table_crc32([(values[i], self.axes[a].type) for i, a in enumerate(AXES)])
        return Playback(f"{self.name}[re-plan]", -1, self.rate_hz, n, crc, axes, self), m

    def nearest(self, goal: dict[str, float], clamp: bool = False) -> int:
        """The index the generated ``index_of`` gives for ``goal`` (key -> SI value, one
        per grid axis).  A value more than half a step past an end of its axis is
        refused (InputError naming the key, the value and the axis' ``from`` and ``to``)
        unless ``clamp``: then it plays that end, as ``index_of`` does."""
        varied = ", ".join(g.key for g in self.grid)
        missing = [g.key for g in self.grid if g.key not in goal]
        if missing:
            raise InputError(f"--goal: needs {missing[0]} (the library varies {varied})")
        extra = set(goal) - {g.key for g in self.grid}
        if extra:
            raise InputError(
                f"--goal: {', '.join(sorted(extra))} is not varied by the library (it varies"
                f" {varied})"
            )
        outside = self.off_grid(goal)
        if outside and not clamp:
            raise InputError(f"--goal: {outside[0]}; --clamp plays the nearest end")
        return nearest_index(self.grid, [to_micro(goal[g.key]) for g in self.grid])

    def off_grid(self, goal: dict[str, float]) -> list[str]:
        """Per grid axis whose value in ``goal`` lies more than half a step past an end:
        the key, the value and the axis' ``from`` and ``to`` (as text)."""
        out = []
        for g in self.grid:
            if g.key in goal and off_grid(g, to_micro(goal[g.key])):
                out.append(
                    f"{g.key} = {_quantity(goal[g.key], g.unit)} is outside the grid"
                    f" (library.grid.{g.key} from {_quantity(g.start, g.unit)} to"
                    f" {_quantity(g.stop, g.unit)}, {g.steps} steps)"
                )
        return out


def _quantity(value: float, unit: str) -> str:
    """``value`` (SI) with its unit, an angle also in degrees: '-0.698132 rad (-40 deg)'."""
    text = f"{value:.6g} {unit}"
    return f"{text} ({math.degrees(value):.6g} deg)" if unit == "rad" else text


@dataclass(frozen=True)
class PlaybackAxis:
    """One axis of what the streamer plays: setpoint type, LSB, unit, ``table`` (N + 1,)."""

    name: str
    type: str
    lsb: float
    unit: str
    table: np.ndarray


@dataclass(frozen=True)
class Playback:
    """One maneuver's setpoints as the streamer plays them, from the build ``manifest``."""

    name: str
    index: int
    rate_hz: int
    ticks: int
    crc32: int
    axes: dict[str, PlaybackAxis]
    manifest: BuildManifest

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


def read_manifest(build_dir: str | Path) -> Playback:
    """What the streamer plays from a single build's directory (see :func:`read_build`)."""
    man = read_build(build_dir)
    if man.is_library:
        raise ManifestError(
            f"{build_dir}: a maneuver library ({man.count} maneuvers), not a single build"
        )
    return man.playback()


def verification_subject(doc: dict) -> str:
    """'sha256:<hex>' of a manifest's content without its verification record (and
    checksum): what a verification record vouches for."""
    return content_checksum({k: v for k, v in doc.items() if k != "verification"})


def with_verification(manifest: BuildManifest, record: dict) -> str:
    """The manifest's text with ``record`` (what verify checked) as its verification
    record, bound to the manifest's content."""
    doc = dict(manifest.document)
    doc["verification"] = {**record, "subject": verification_subject(doc)}
    return dumps_manifest(doc, manifest.format)


NEVER_VERIFIED = "the build was never verified"


def verification_problem(manifest: BuildManifest) -> str | None:
    """Why ``manifest`` does not count as verified, or None when its record vouches for
    exactly its content (the sources are checked by :func:`source_mismatches`)."""
    record = manifest.verification
    if record is None:
        return NEVER_VERIFIED
    if record.get("subject") != verification_subject(manifest.document):
        return "its verification record is for other contents (the manifest was changed)"
    return None


def source_mismatches(manifest: BuildManifest) -> list[str]:
    """The build's source files whose bytes differ from the hashes its manifest records
    (or that are missing): [] when the directory holds what the build wrote."""
    bad = []
    for name, digest in sorted(manifest.files.items()):
        try:
            data = (manifest.directory / name).read_bytes()
        except OSError:
            bad.append(f"{name} (missing)")
            continue
        if "sha256:" + hashlib.sha256(data).hexdigest() != digest:
            bad.append(name)
    return bad


# --- reading -------------------------------------------------------------------------

HASH = re.compile(r"sha256:[0-9a-f]{64}\Z")
GRID_UNITS = {"s": "us", "m": "um", "rad": "urad"}
"""A grid axis' SI unit and the micro-unit of its C constants."""
VERIFICATION_RECORD = {
    "subject": TEXT, "tool": TEXT, "compiler": TEXT, "flags": TEXT, "checks": [TEXT],
    "theta_tolerance": NUMBER, "theta_error": (NUMBER, None),
    "flash": ({"psi_data": NUMBER, "l_data": NUMBER, "code": NUMBER, "other_constants": NUMBER,
               "total": NUMBER, "per_maneuver": NUMBER}, None),
    "target": ({"machine": TEXT, "qemu": TEXT, "instructions_per_vel_at": (NUMBER, None)}, None),
    "blend": {},
    "sensitivity": ({"maneuver": WHOLE, "inertia_ratio": NUMBER, "upper_leg_length": NUMBER,
                     "relative_error": NUMBER,
                     "miss": {"inertia_ratio": NUMBER, "upper_leg_length": NUMBER,
                              "both": NUMBER}}, None),
}  # fmt: skip
"""What a passed verify recorded (read by no stage but its subject: checked only)."""
AXIS_FIGURES = {
    "peak": NUMBER, "max_error_lsb": NUMBER, "max_displacement_error": NUMBER,
    "displacement_table": NUMBER, "displacement_error": NUMBER,
    "max_quantisation_error_lsb": NUMBER, "moved_entries": WHOLE,
}  # fmt: skip
FORM_FIGURES = {"max_diff_lsb": WHOLE, "max_error_lsb": NUMBER}
BLEND_RECORD = {
    "safety": NUMBER, "method": TEXT, "cells": WHOLE, "samples": WHOLE,
    "worst_at": ({"cell": [WHOLE], "offset": [NUMBER]}, None),
}  # fmt: skip
ROBUST_BOX = {"inertia_ratio": NUMBER, "upper_leg_length": NUMBER, "relative": [TEXT],
              "mode": TEXT, "tolerance": (NUMBER, None), "weight": (NUMBER, None)}  # fmt: skip
"""A robust build's ``robust``: the plan's ``planner.robust`` (the box as given)."""
REPLAN_RECORD = {"files": [TEXT], "max_iterations": WHOLE, "nodes": WHOLE,
                 "coarse_nodes": WHOLE, "frac_bits": WHOLE}  # fmt: skip
"""A build's ``replan`` (``firmware.replan``): its files and the solver's constants."""
ENTRY_FIGURES = {"displacement_error": {a: NUMBER for a in AXES},
                 "played_sum": {a: WHOLE for a in AXES},
                 "sensitivity": SENSITIVITY_RECORD}  # fmt: skip
"""The figures a manifest records beside the values (read by no stage: checked only)."""


def _whole_list(value, path: str, low: int, high: int, length: int | None = None) -> list[int]:
    items(path, value, length or 0, length)
    if not all(type(v) is int and low <= v <= high for v in value):  # the fast path
        for i, v in enumerate(value):
            whole(f"{path}[{i}]", v, low, high)
    return value


def _state(node, path: str) -> State:
    """The state recorded as ``node``, at ``path`` in the file."""
    values = [real(f"{path}.{k}", at(node, k, path), -1e6, 1e6) for k in ("psi", "l", "theta")]
    return keyed(path, lambda: State(*values))


def _muls(ticks: tuple[int, ...], s_mul: list, w_mul: list, where: str = ""):
    """s_mul and w_mul per duration step (recorded at ``where``), checked against each N."""
    for n, s, w in zip(ticks, s_mul, w_mul, strict=True):
        if s != round(Fraction(2**62, n)) or w != round(Fraction(2**64, n * n)):
            raise InputError(f"s_mul/w_mul do not belong to N = {n}", where or None)
    return tuple(s_mul), tuple(w_mul)


def _axis(name: str, a: dict, form: tuple[str, dict], coefficients, tables, n: int):
    """An AxisRecord from the axis' fields ``a``, its coefficient form's fields (type, Q,
    cap: ``form`` is (their key, their record)) and its rows of coefficients and tables
    (lists of (key, row)), each checked."""
    where, (fw, f) = f"axes.{name}", form
    ctype = choice(f"{where}.type", at(a, "type", where), tuple(INT_TYPES))
    lsb = real(f"{where}.lsb", at(a, "lsb", where), *LSB_RANGE)
    coef_type = choice(f"{fw}.coefficient_type", f.get("coefficient_type", "int64"), COEF_DTYPES)
    frac = whole(f"{fw}.frac_bits", at(f, "frac_bits", fw), 8, 40)
    cap = f.get("cap_lsb")
    if cap is not None:
        cap = whole(f"{fw}.cap_lsb", cap, 1, 2**31 - 1)
    lo, hi = COEF_RANGE[coef_type]
    first, row = coefficients[0]
    k = len(items(first, row, 1, 16))
    coefs = np.array([_whole_list(c, key, lo, hi, k) for key, c in coefficients], dtype=np.int64)
    rows = None
    if tables is not None:
        low, high, _ = INT_TYPES[ctype]
        rows = np.array([_whole_list(t, key, low, high, n + 1) for key, t in tables], np.int64)
        bad = np.flatnonzero((rows[:, 0] != 0) | (rows[:, -1] != 0))
        if len(bad):
            raise InputError("a table's ends are not zero", tables[bad[0]][0])
    unit = at(a, "unit", where)
    if unit != VELOCITY_UNIT[name]:
        raise InputError(f"expected {VELOCITY_UNIT[name]!r}, got {shown(unit)}", f"{where}.unit")
    lsb_auto = boolean(f"{where}.lsb_auto", at(a, "lsb_auto", where))
    shaped(where, a, AXIS_FIGURES)
    shaped(fw, f, FORM_FIGURES)
    return AxisRecord(name, ctype, lsb, lsb_auto, unit, coef_type, frac, cap, coefs, rows)


def _axis_records(doc: dict) -> dict:
    """The manifest's ``axes`` object: one record per axis."""
    axes = at(doc, "axes")
    return {name: record(f"axes.{name}", at(axes, name, "axes")) for name in AXES}


def _single(doc: dict, base: ManeuverRecord, rate_hz: int) -> dict:
    """The BuildManifest fields of a ``hopper-build/1`` document."""
    n = whole("ticks", at(doc, "ticks"), 2, MAX_TICKS)
    if _ticks(base.duration, rate_hz, "duration") != n:
        raise InputError(f"{n}, but duration * rate_hz makes {base.duration * rate_hz:g}", "ticks")
    axes, muls, planned = {}, set(), {}
    for name, a in _axis_records(doc).items():
        where = f"axes.{name}"
        fw = f"{where}.coefficient_form"
        cf = record(fw, at(a, "coefficient_form", where))
        table = (f"{where}.table", at(a, "table", where))
        form = (f"{fw}.coefficients", at(cf, "coefficients", fw))
        axes[name] = _axis(name, a, (fw, cf), [form], [table], n)
        values = axes[name].tables[0]
        figures = {"length": len(values), "min": int(values.min()), "max": int(values.max()),
                   "sum": int(values.sum())}  # fmt: skip
        for key, value in figures.items():
            if whole(f"{where}.{key}", at(a, key, where), -(2**63)) != value:
                raise InputError(f"{a[key]}, but the table's is {value}", f"{where}.{key}")
        # each axis records them: each must belong to N
        s_mul = whole(f"{fw}.s_mul", at(cf, "s_mul", fw), 1, 2**62)
        muls.add(_muls((n,), [s_mul], [whole(f"{fw}.w_mul", at(cf, "w_mul", fw), 1, 2**64)], fw))
        key = f"{where}.displacement_planned"
        planned[name] = real(key, at(a, "displacement_planned", where), -1e12, 1e12)
    ((s_mul, w_mul),) = muls
    header_only = boolean("header_only", at(doc, "header_only"))
    record_ = ManeuverRecord(0, base.duration, base.start, base.goal, planned)
    plan = record("plan", at(doc, "plan"))
    checksum = one_line("plan.checksum", at(plan, "checksum", "plan"))
    shaped("plan", plan, {"method": TEXT, "energy": NUMBER})
    shaped("sensitivity", doc.get("sensitivity", {}), SENSITIVITY_RECORD)
    return _layout((n,), s_mul, w_mul, 1, "tables and coefficients", header_only, 1, (0,),
                   (record_,), (), (), axes, checksum, None)  # fmt: skip


def _ticks(duration: float, rate_hz: int, key: str) -> int:
    try:
        return tick_count(duration, rate_hz)
    except InputError as exc:
        raise InputError(exc.detail, key) from None


def _library(doc: dict, base: ManeuverRecord, rate_hz: int, robot, limits) -> dict:
    """The BuildManifest fields of a ``hopper-library-build/1`` document."""
    count = whole("count", at(doc, "count"), 1, MAX_POINTS)
    ticks = tuple(_whole_list(items("ticks", at(doc, "ticks"), 1), "ticks", 2, MAX_TICKS))
    s_mul, w_mul = _muls(
        ticks,
        _whole_list(at(doc, "s_mul"), "s_mul", 1, 2**62, len(ticks)),
        _whole_list(at(doc, "w_mul"), "w_mul", 1, 2**64, len(ticks)),
    )
    stride = whole("duration_stride", at(doc, "duration_stride"), 1, count)
    storage = choice("storage", at(doc, "storage"), ("coefficients", "tables"))
    if storage == "tables" and len(ticks) != 1:
        raise InputError("tables need one duration", "storage")
    entries = items("maneuvers", at(doc, "maneuvers"), 1, count)
    for i, e in enumerate(entries):
        record(f"maneuvers[{i}]", e)
    planned = [whole(f"maneuvers[{i}].index", at(e, "index", f"maneuvers[{i}]"), 0, count - 1)
               for i, e in enumerate(entries)]  # fmt: skip
    if planned != sorted(set(planned)):
        raise InputError("indices must ascend, each once", "maneuvers")
    if whole("planned", at(doc, "planned"), 0) != len(planned):
        raise InputError(f"{doc['planned']}, but {len(planned)} maneuvers are listed", "planned")
    rows = {name: [] for name in AXES}
    tables = {name: [] for name in AXES} if storage == "tables" else None
    for i, e in enumerate(entries):
        where = f"maneuvers[{i}]"
        coefs = at(e, "coefficients", where)
        for name in AXES:
            rows[name].append(
                (f"{where}.coefficients.{name}", at(coefs, name, f"{where}.coefficients"))
            )
            if tables is not None:
                t = at(e, "tables", where)
                tables[name].append((f"{where}.tables.{name}", at(t, name, f"{where}.tables")))
        shaped(where, e, ENTRY_FIGURES)
    axes = {}
    for name, a in _axis_records(doc).items():
        axes[name] = _axis(name, a, (f"axes.{name}", a), rows[name],
                           None if tables is None else tables[name], ticks[0])  # fmt: skip
        k = axes[name].coefficients.shape[1]
        if whole(f"axes.{name}.coefficients_per_maneuver",
                 at(a, "coefficients_per_maneuver", f"axes.{name}"), 1) != k:  # fmt: skip
            raise InputError(
                f"not the {k} of each maneuver", f"axes.{name}.coefficients_per_maneuver"
            )
    grid = _grid_axes(at(doc, "grid"), count, stride, len(ticks))
    spec = LibrarySpec(tuple(GridAxis(g.key, g.start, g.stop, g.steps) for g in grid))
    plan_base = keyed("", lambda: Maneuver(robot, base.duration, base.start, base.goal, limits))
    _durations(doc, spec, plan_base, ticks, rate_hz)
    records = []
    for i, (k, e) in enumerate(zip(planned, entries, strict=True)):
        where = f"maneuvers[{i}]"
        m = spec.maneuver(plan_base, k)
        given = ManeuverRecord(
            k,
            real(f"{where}.duration", at(e, "duration", where), *DURATION),
            _state(at(e, "start", where), f"{where}.start"),
            _state(at(e, "goal", where), f"{where}.goal"),
        )
        if (given.duration, given.start, given.goal) != (m.duration, m.start, m.goal):
            raise InputError(f"not grid point {k}'s maneuver", where)
        records.append(given)
    unreachable = _unreachable(at(doc, "unreachable"), spec, planned)
    blend = record("blend", at(doc, "blend"))
    can_blend = storage == "coefficients"  # with a duration axis too: within its nearest value
    made = can_blend and all(a.coef_type == "int32" for a in axes.values())
    if boolean("blend.available", at(blend, "available", "blend")) != made:
        raise InputError("not what the build's storage and types make", "blend.available")
    _blend_record(blend, grid)
    plan = record("library_plan", at(doc, "library_plan"))
    checksum = one_line("library_plan.checksum", at(plan, "checksum", "library_plan"))
    shaped("library_plan", plan, {"name": TEXT})
    if "dt" in doc and real("dt", doc["dt"]) != 1.0 / rate_hz:
        raise InputError(f"{doc['dt']!r}, but 1 / rate_hz is {1.0 / rate_hz!r}", "dt")
    return _layout(ticks, s_mul, w_mul, stride, storage, False, count, tuple(planned),
                   tuple(records), grid, unreachable, axes, checksum, blend)  # fmt: skip


def _durations(doc: dict, spec: LibrarySpec, base: Maneuver, ticks, rate_hz: int) -> None:
    """The ``durations`` recorded, checked: the duration axis' values (the base maneuver's
    one without it), each N = T * rate_hz as in ``ticks``."""
    given = items("durations", at(doc, "durations"), len(ticks), len(ticks))
    given = [real(f"durations[{i}]", v, *DURATION) for i, v in enumerate(given)]
    axis = next((a for a in spec.axes if a.key == "duration"), None)
    expected = [base.duration] if axis is None else [float(v) for v in axis.values()]
    if given != expected:
        raise InputError("not the grid's durations", "durations")
    for i, (t, n) in enumerate(zip(given, ticks, strict=True)):
        if _ticks(t, rate_hz, f"durations[{i}]") != n:
            raise InputError(f"{n}, but durations[{i}] * rate_hz makes {t * rate_hz:g}", "ticks")


def _unreachable(listed, spec: LibrarySpec, planned: list[int]) -> tuple[dict, ...]:
    """The gap records: one per grid point not planned, ascending, each its index, its
    point's values as the grid has them, the reason (one line)."""
    gaps = []
    for j, g in enumerate(items("unreachable", listed, 0, spec.count)):
        where = f"unreachable[{j}]"
        index = whole(f"{where}.index", at(g, "index", where), 0, spec.count - 1)
        point = record(f"{where}.point", at(g, "point", where))
        given = {k: real(f"{where}.point.{k}", v) for k, v in point.items()}
        if given != spec.point(index):
            raise InputError(f"not grid point {index}'s values", f"{where}.point")
        gaps.append({"index": index, "point": given,
                     "reason": one_line(f"{where}.reason", at(g, "reason", where))})  # fmt: skip
    if [g["index"] for g in gaps] != sorted(set(range(spec.count)) - set(planned)):
        raise InputError("not the grid points that are not planned, ascending", "unreachable")
    return tuple(gaps)


def _blend_record(blend: dict, grid) -> None:
    """Checks what the plot and verify read of a library's blend record: its errors and
    bound (rad, >= 0 or null), the safety factor the bound was stated with, and one largest
    error per cell (null for a cell with a gap; row-major over
    :func:`~hopper_fw.compiler.blend.cell_shape`: along a duration axis one per value),
    where recorded (a manifest of an earlier version has neither)."""
    from hopper_fw.compiler.blend import cell_shape  # not at import: the streamer reads manifests

    for key in ("max_theta_error", "theta_bound"):
        if blend.get(key) is not None:
            real(f"blend.{key}", blend[key], 0.0)
    if blend.get("theta_bound") is not None:
        real("blend.safety", at(blend, "safety", "blend"), 1.0)
    shaped("blend", blend, BLEND_RECORD)
    cells = blend.get("cell_errors")
    if cells is not None:
        n = math.prod(cell_shape(grid))
        for i, v in enumerate(items("blend.cell_errors", cells, n, n)):
            if v is not None:
                real(f"blend.cell_errors[{i}]", v, 0.0)


LAYOUT = (
    "ticks", "s_mul", "w_mul", "duration_stride", "storage", "header_only", "count",
    "planned", "maneuvers", "grid", "unreachable", "axes", "plan_checksum", "blend",
)  # fmt: skip
"""The BuildManifest fields whose reading differs between the two formats."""


def _layout(*values) -> dict:
    return dict(zip(LAYOUT, values, strict=True))


def _grid_axes(grid, count: int, duration_stride: int, durations: int):
    """The grid's axes, each checked, and together checked against ``count`` (the product
    of the steps), the strides (row-major) and the duration axis."""
    axes = tuple(
        _grid(g, f"grid[{i}]", count) for i, g in enumerate(items("grid", grid, 1, len(GRID_KEYS)))
    )
    keys = [g.key for g in axes]
    if len(set(keys)) != len(keys):
        raise InputError(f"each key once, got {', '.join(keys)}", "grid")
    if math.prod(g.steps for g in axes) != count:
        raise InputError(f"the steps do not make the {count} maneuvers", "grid")
    for i, g in enumerate(axes):
        if g.stride != math.prod(h.steps for h in axes[i + 1 :]):
            raise InputError(f"stride {g.stride} is not row-major", f"grid[{i}].stride")
    if durations > 1 and not any(
        g.key == "duration" and g.stride == duration_stride and g.steps == durations for g in axes
    ):
        raise InputError("no duration axis of that stride and steps", "duration_stride")
    return axes


def _grid(g, where: str, count: int) -> GridConstant:
    key = choice(f"{where}.key", at(g, "key", where), GRID_KEYS)
    unit = "s" if key == "duration" else ("m" if key.endswith(".l") else "rad")
    for field, expected in (("unit", unit), ("micro_unit", GRID_UNITS[unit])):
        given = at(g, field, where)
        if given != expected:
            raise InputError(
                f"expected {expected!r} for {key}, got {shown(given)}", f"{where}.{field}"
            )
    steps = whole(f"{where}.steps", at(g, "steps", where), 2, count)
    stride = whole(f"{where}.stride", at(g, "stride", where), 1, count)
    start, stop = (real(f"{where}.{k}", at(g, k, where), -1e7, 1e7) for k in ("from", "to"))
    if not start < stop:
        raise InputError(f"from must be below to, got {start!r}, {stop!r}", f"{where}.to")
    start_u, stop_u = (
        whole(f"{where}.{k}", at(g, k, where), -(2**31) + 1, 2**31 - 1) for k in ("from_u", "to_u")
    )
    for k, value, micro in (("from_u", start, start_u), ("to_u", stop, stop_u)):
        if micro != to_micro(value):
            raise InputError(
                f"{micro}, but {value!r} is {to_micro(value)} micro-units", f"{where}.{k}"
            )
    return GridConstant(key, unit, GRID_UNITS[unit], steps, stride, start, stop, start_u, stop_u)


_READERS = {FORMAT: _single, LIBRARY_FORMAT: _library}


def loads_build(
    text: str, source: str, directory: Path | None = None, path: Path | None = None
) -> BuildManifest:
    """Parses and validates a manifest of either format (its parsed ``format`` field
    decides): the document as a whole (a number no float holds, a text of two lines, by
    its key), the checksum, then every field."""
    return _load(_parse(text, source), source, directory, path)


def _parse(text: str, source: str):
    return parse_json(text, source, ManifestError, "manifest")


def _load(doc, source: str, directory: Path | None, path: Path | None) -> BuildManifest:
    tag = signed_document(doc, source, ManifestError, "manifest", _READERS)
    try:  # a re-signed manifest is still checked field by field
        return _manifest(doc, tag, directory, path)
    except InputError as exc:
        raise ManifestError(f"{source}: {exc}") from None
    except (KeyError, TypeError, ValueError, OverflowError, AttributeError, IndexError) as exc:
        # a field no check reaches: still one line (and a bug to fix in the checks)
        raise ManifestError(f"{source}: malformed field ({type(exc).__name__}: {exc})") from None


def _manifest(doc: dict, tag: str, directory: Path | None, path: Path | None) -> BuildManifest:
    name = c_name("name", at(doc, "name"))
    rate_hz = whole("rate_hz", at(doc, "rate_hz"), 1, 10**6)
    model = at(doc, "model")
    values = [real(f"model.{k}", at(model, k, "model")) for k in ROBOT_FIELDS]
    robot = keyed("model", lambda: Robot(*values))
    limits = _limits(at(doc, "limits"))
    base = ManeuverRecord(
        -1,
        real("duration", at(doc, "duration"), *DURATION),
        _state(at(doc, "start"), "start"),
        _state(at(doc, "goal"), "goal"),
    )
    if tag == LIBRARY_FORMAT:
        fields = _library(doc, base, rate_hz, robot, limits)
    else:
        fields = _single(doc, base, rate_hz)
    crc32 = whole("crc32", at(doc, "crc32"), 0, 2**32 - 1)
    if "crc32_hex" in doc and doc["crc32_hex"] != f"0x{crc32:08x}":
        raise InputError(f"expected '0x{crc32:08x}', the crc32's", "crc32_hex")
    record_ = doc.get("verification")
    if record_ is not None:
        one_line("verification.subject", at(record_, "subject", "verification"))
        shaped("verification", record_, VERIFICATION_RECORD)
    files = record("files", at(doc, "files"))
    sources = {f"{name}.h"} | (set() if fields["header_only"] else {f"{name}.c"})
    replan = shaped("replan", doc.get("replan"), (REPLAN_RECORD, None))
    if replan is not None:
        sources |= {f"{name}_replan.h", f"{name}_replan.c"}
    if set(files) != sources:
        raise InputError(f"expected the hashes of {', '.join(sorted(sources))}", "files")
    for key, digest in files.items():
        if not isinstance(digest, str) or not HASH.match(digest):
            raise InputError(f"expected 'sha256:' and 64 hex digits, got {shown(digest)}",
                             f"files.{key}")  # fmt: skip
    shaped("", doc, {"generator": TEXT, "profile_sha256": TEXT})
    robust = shaped("robust", doc.get("robust"), (ROBUST_BOX, None))
    return BuildManifest(
        format=tag,
        name=name,
        rate_hz=rate_hz,
        smooth_ends=boolean("smooth_ends", at(doc, "smooth_ends")),
        robot=robot,
        limits=limits,
        base=base,
        crc32=crc32,
        profile_sha256=doc.get("profile_sha256", ""),
        files=files,
        verification=record_,
        document=doc,
        directory=directory or Path("."),
        path=path,
        robust=None if robust is None else dict(robust),
        replan=None if replan is None else dict(replan),
        **fields,
    )


ROBOT_FIELDS = ("body_inertia", "leg_mass", "upper_leg_length")


def _limits(lim) -> Limits:
    record("limits", lim)
    rates = [
        None if lim.get(k) is None else real(f"limits.{k}", lim[k], 0, 1e12)
        for k in ("psi_rate", "l_rate")
    ]
    span = lim.get("l_range")
    if span is not None:
        items("limits.l_range", span, 2, 2)
        span = tuple(real(f"limits.l_range[{i}]", v, -1e6, 1e6) for i, v in enumerate(span))
    return keyed("limits", lambda: Limits(*rates, span))


def read_build(build_dir: str | Path) -> BuildManifest:
    """The manifest of a build directory, a single build's or a library's: the one
    ``*.json`` whose parsed ``format`` field is a manifest's (the plan file beside it is
    not; the text is never searched)."""
    d = Path(build_dir)
    if not d.is_dir():
        raise ManifestError(f"{d}: not a build directory")
    found, broken = [], []
    for p in sorted(d.glob("*.json")):
        try:
            text = read_input(p, "manifest", MAX_LIBRARY_MANIFEST).decode("utf-8")
            doc = _parse(text, str(p))
        except ManifestError as exc:  # not JSON: said if nothing else is a manifest
            broken.append(exc)
            continue
        except (InputError, UnicodeDecodeError):
            continue
        if json_format(doc) in _READERS:
            found.append((p, doc))
    if not found and broken:
        raise broken[0]
    if len(found) != 1:
        raise ManifestError(f"{d}: expected one build manifest, found {len(found)}")
    path, doc = found[0]
    return _load(doc, str(path), d, path)


MAX_LIBRARY_MANIFEST = 1 << 28
"""Largest manifest read (bytes): a 100,000-maneuver library's is about 70 MB."""
