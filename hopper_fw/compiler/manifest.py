"""The build manifest (``hopper-build/1``, JSON): the contract with the CAN streamer.

This module is the only place that writes or reads it.  It carries the
tables themselves (so the streamer never parses C), their formats, the
CRC, the quantisation figures and the hashes of the generated sources.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import c_name, whole
from hopper_fw.compiler.config import COEF_RANGE, INT_TYPES, LSB_RANGE, MAX_TICKS
from hopper_fw.errors import InputError, ManifestError
from hopper_fw.fileio import content_checksum, read_input

if TYPE_CHECKING:
    from hopper_fw.compiler.view import Build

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
            data = full_rows(rows, build.planned).astype(TABLE_DTYPES[a.fmt.type])
        else:
            data = full_rows(a.coefficients, build.planned).astype(COEF_DTYPES[a.coef_type])
        crc = zlib.crc32(data.tobytes(), crc)
    return crc & 0xFFFFFFFF


def library_crc32(axes: dict, planned: np.ndarray) -> int:
    """CRC-32 (zlib) of a library manifest's stored arrays, as :func:`stored_crc32`."""
    crc = 0
    for name in AXES:
        a = axes[name]
        if a.tables is not None:
            data = full_rows(a.tables, planned).astype(TABLE_DTYPES[a.type])
        else:
            data = full_rows(a.coefficients, planned).astype(COEF_DTYPES[a.coef_type])
        crc = zlib.crc32(data.tobytes(), crc)
    return crc & 0xFFFFFFFF


def dumps_manifest(doc: dict, fmt: str = FORMAT) -> str:
    doc = dict(doc)
    doc["format"] = fmt
    doc["checksum"] = content_checksum(doc)
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


def dumps_build(build: Build, sources: dict[str, str]) -> str:
    """The manifest's text for ``build``, whose C ``sources`` (file name -> text) it
    records by hash (no timestamps: same input, same bytes)."""
    hashes = {
        fn: "sha256:" + hashlib.sha256(text.encode()).hexdigest() for fn, text in sources.items()
    }
    if build.is_library:
        return dumps_manifest(_library_document(build, hashes), LIBRARY_FORMAT)
    return dumps_manifest(_single_document(build, hashes), FORMAT)


def _single_document(build: Build, hashes: dict) -> dict:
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
        "files": hashes,
        "verification": None,  # hopper-fw verify records its checks here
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


def _library_document(build: Build, hashes: dict) -> dict:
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
        "planned": int(build.planned.sum()),
        "unreachable": [
            {"index": g.index, "point": g.point, "reason": g.reason} for g in plan.gaps
        ],
        "crc32": build.crc32,
        "crc32_hex": f"0x{build.crc32:08x}",
        "blend": {"available": build.can_blend, **build.blend},
        "axes": {a: _library_axis(build.axes[a], errors[a]) for a in AXES},
        "maneuvers": [_maneuver_doc(build, i, e, errors) for i, e in enumerate(plan.planned)],
        "dt": build.dt,
        "files": hashes,
        "verification": None,
    }


def _grid_doc(g) -> dict:
    return {
        "key": g.key,
        "unit": g.unit,
        "micro_unit": g.micro_unit,
        "steps": g.steps,
        "stride": g.stride,
        "from": g.start,
        "to": g.stop,
        "from_u": g.start_u,
        "to_u": g.stop_u,
    }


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
    return doc


@dataclass(frozen=True)
class AxisBuild:
    """One axis of a build: its table (int64 array, shape (N + 1,)) and format."""

    name: str
    type: str
    lsb: float
    unit: str
    table: np.ndarray


@dataclass(frozen=True)
class Manifest:
    """A loaded, validated build manifest."""

    name: str
    rate_hz: int
    ticks: int
    crc32: int
    axes: dict[str, AxisBuild]
    header_only: bool
    plan_checksum: str
    document: dict
    directory: Path
    path: Path | None = None
    """The manifest file itself (None when loaded from text)."""

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


def loads_manifest(
    text: str,
    source: str = "<manifest>",
    directory: Path | None = None,
    path: Path | None = None,
) -> Manifest:
    try:
        doc = json.loads(text)
    except RecursionError:
        raise ManifestError(f"{source}: nested too deeply to be a manifest") from None
    except json.JSONDecodeError as exc:
        raise ManifestError(f"{source}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ManifestError(f"{source}: format is {got!r}, expected {FORMAT!r}")
    if doc.get("checksum") != content_checksum(doc):
        raise ManifestError(f"{source}: checksum does not match: the manifest was edited")
    try:  # a re-signed manifest is still checked field by field
        ticks = whole("ticks", doc["ticks"], 2, MAX_TICKS)
        axes = {}
        for name in AXES:
            a = doc["axes"][name]
            if (
                a["type"] not in INT_TYPES
                or isinstance(a["lsb"], bool)
                or not (LSB_RANGE[0] <= a["lsb"] <= LSB_RANGE[1])
            ):
                raise ManifestError(f"{source}: axes.{name}: bad type or lsb")
            table = a["table"]
            low, high, _ = INT_TYPES[a["type"]]
            if (
                not isinstance(table, list)
                or len(table) != ticks + 1
                or not all(type(v) is int and low <= v <= high for v in table)
            ):
                raise ManifestError(
                    f"{source}: axes.{name}.table: expected {ticks + 1} whole"
                    f" numbers in the range of {a['type']}"
                )
            axes[name] = AxisBuild(
                name, a["type"], float(a["lsb"]), str(a["unit"]), np.array(table, dtype=np.int64)
            )
        header_only = doc["header_only"]
        if not isinstance(header_only, bool):
            raise ManifestError(f"{source}: header_only: expected true or false")
        record = doc.get("verification")
        if record is not None and not (
            isinstance(record, dict) and isinstance(record.get("subject"), str)
        ):
            raise ManifestError(f"{source}: verification: expected null or a record")
        return Manifest(
            name=c_name("name", doc["name"]),
            rate_hz=whole("rate_hz", doc["rate_hz"], 1, 10**6),
            ticks=ticks,
            crc32=whole("crc32", doc["crc32"], 0, 2**32 - 1),
            axes=axes,
            header_only=header_only,
            plan_checksum=str(doc["plan"]["checksum"]),
            document=doc,
            directory=directory or Path("."),
            path=path,
        )
    except InputError as exc:
        raise ManifestError(f"{source}: {exc}") from None
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ManifestError(f"{source}: missing or malformed field ({exc})") from None


def read_manifest(build_dir: str | Path) -> Manifest:
    """The manifest of a single build's directory (see :func:`read_build`)."""
    man = read_build(build_dir)
    if isinstance(man, LibraryManifest):
        raise ManifestError(
            f"{build_dir}: a maneuver library ({man.count} maneuvers), not a single build"
        )
    return man


def verification_subject(doc: dict) -> str:
    """'sha256:<hex>' of a manifest's content without its verification record (and
    checksum): what a verification record vouches for."""
    return content_checksum({k: v for k, v in doc.items() if k != "verification"})


def with_verification(manifest: Manifest, record: dict) -> str:
    """The manifest's text with ``record`` (what verify checked) as its verification
    record, bound to the manifest's content."""
    doc = dict(manifest.document)
    doc["verification"] = {**record, "subject": verification_subject(doc)}
    return dumps_manifest(doc, doc["format"])


NEVER_VERIFIED = "the build was never verified"


def verification_problem(manifest: Manifest) -> str | None:
    """Why ``manifest`` does not count as verified, or None when its record vouches for
    exactly its content (the sources are checked by :func:`source_mismatches`)."""
    record = manifest.document.get("verification")
    if record is None:
        return NEVER_VERIFIED
    if record.get("subject") != verification_subject(manifest.document):
        return "its verification record is for other contents (the manifest was changed)"
    return None


def source_mismatches(manifest: Manifest) -> list[str]:
    """The build's source files whose bytes differ from the hashes its manifest records
    (or that are missing): [] when the directory holds what the build wrote."""
    import hashlib

    bad = []
    for name, digest in sorted((manifest.document.get("files") or {}).items()):
        try:
            data = (manifest.directory / name).read_bytes()
        except OSError:
            bad.append(f"{name} (missing)")
            continue
        if "sha256:" + hashlib.sha256(data).hexdigest() != digest:
            bad.append(name)
    return bad


# --- maneuver libraries ------------------------------------------------------------


@dataclass(frozen=True)
class LibraryAxisBuild:
    """One control axis of a library build: setpoint type and LSB, and the stored form:
    ``coefficients`` (planned maneuvers, K) int64 in Q ``frac_bits`` of type
    ``coef_type``, or ``tables`` (planned maneuvers, N + 1) for storage tables."""

    name: str
    type: str
    lsb: float
    unit: str
    coef_type: str
    frac_bits: int
    cap: int | None
    coefficients: np.ndarray
    tables: np.ndarray | None


@dataclass(frozen=True)
class LibraryManifest:
    """A loaded, validated library build manifest (``hopper-library-build/1``)."""

    name: str
    rate_hz: int
    count: int
    ticks: tuple[int, ...]
    s_mul: tuple[int, ...]
    w_mul: tuple[int, ...]
    duration_stride: int
    smooth_ends: bool
    storage: str
    planned: tuple[int, ...]
    """Indices of the planned maneuvers, ascending (the others are gaps)."""
    axes: dict[str, LibraryAxisBuild]
    crc32: int
    document: dict
    directory: Path
    path: Path | None = None
    header_only: bool = False

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def duration_step(self, index: int) -> int:
        return (index // self.duration_stride) % len(self.ticks)

    def setpoints(self, index: int) -> dict[str, np.ndarray]:
        """Maneuver ``index``'s setpoints per axis, (N + 1,) int64 LSB, as the generated
        ``vel_at`` gives them (the bit-exact mirror of its evaluator)."""
        from hopper_fw.compiler.form import eval_form

        row = self._row(index)
        d = self.duration_step(index)
        out = {}
        for name, a in self.axes.items():
            if a.tables is not None:
                out[name] = a.tables[row].copy()
            else:
                out[name] = eval_form(
                    a.coefficients[row : row + 1],
                    a.frac_bits,
                    self.ticks[d],
                    self.s_mul[d],
                    self.w_mul[d],
                    self.smooth_ends,
                    a.cap,
                )[0]
        return out

    def _row(self, index: int) -> int:
        if not 0 <= index < self.count:
            raise InputError(f"maneuver {index}: the library has maneuvers 0..{self.count - 1}")
        row = int(np.searchsorted(self.planned, index))
        if row >= len(self.planned) or self.planned[row] != index:
            reasons = {g["index"]: g["reason"] for g in self.document.get("unreachable", [])}
            raise InputError(
                f"maneuver {index} is a gap of the library (not planned: "
                f"{reasons.get(index, 'unreachable')})"
            )
        return row

    def entry(self, index: int) -> Manifest:
        """Maneuver ``index`` as a single build's manifest for the streamer: its setpoints
        as tables; the document (verification record, source hashes) is the library's."""
        values = self.setpoints(index)
        axes = {
            a: AxisBuild(a, self.axes[a].type, self.axes[a].lsb, self.axes[a].unit, values[a])
            for a in AXES
        }
        crc = table_crc32([(values[a], self.axes[a].type) for a in AXES])
        return Manifest(
            name=f"{self.name}[{index}]",
            rate_hz=self.rate_hz,
            ticks=self.ticks[self.duration_step(index)],
            crc32=crc,
            axes=axes,
            header_only=False,
            plan_checksum=str(self.document["library_plan"]["checksum"]),
            document=self.document,
            directory=self.directory,
            path=self.path,
        )

    def nearest(self, goal: dict[str, float]) -> int:
        """The index the generated ``index_of`` gives for ``goal`` (key -> SI value, one
        per grid axis)."""
        from hopper_fw.library import GridConstant, nearest_index, to_micro

        grid = [
            GridConstant(
                g["key"],
                g["unit"],
                g["micro_unit"],
                g["steps"],
                g["stride"],
                g["from"],
                g["to"],
                g["from_u"],
                g["to_u"],
            )
            for g in self.document["grid"]
        ]
        missing = [g.key for g in grid if g.key not in goal]
        if missing:
            raise InputError(f"--goal: needs {missing[0]} (the library varies it)")
        extra = set(goal) - {g.key for g in grid}
        if extra:
            raise InputError(f"--goal: {', '.join(sorted(extra))} is not varied by the library")
        return nearest_index(grid, [to_micro(goal[g.key]) for g in grid])


def _whole_list(value, path: str, low: int, high: int, length: int | None = None) -> list[int]:
    if not isinstance(value, list) or (length is not None and len(value) != length):
        raise ManifestError(f"{path}: expected a list of {length or 'some'} whole numbers")
    if not all(type(v) is int and low <= v <= high for v in value):
        raise ManifestError(f"{path}: expected whole numbers in [{low}, {high}]")
    return value


def loads_library_manifest(text: str, source: str, directory: Path, path: Path | None):
    """Parses and validates a library manifest (format, checksum, then each field)."""
    try:
        doc = json.loads(text)
    except (RecursionError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{source}: not valid JSON ({type(exc).__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != LIBRARY_FORMAT:
        raise ManifestError(f"{source}: format is not {LIBRARY_FORMAT!r}")
    if doc.get("checksum") != content_checksum(doc):
        raise ManifestError(f"{source}: checksum does not match: the manifest was edited")
    try:
        return _library_manifest(doc, source, directory, path)
    except InputError as exc:
        raise ManifestError(f"{source}: {exc}") from None
    except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as exc:
        raise ManifestError(f"{source}: missing or malformed field ({exc})") from None


def _library_manifest(doc: dict, source: str, directory: Path, path: Path | None):
    from fractions import Fraction

    count = whole("count", doc["count"], 1, 100_000)
    ticks = tuple(_whole_list(doc["ticks"], "ticks", 2, MAX_TICKS))
    if not ticks:
        raise ManifestError(f"{source}: ticks: empty")
    s_mul = tuple(_whole_list(doc["s_mul"], "s_mul", 1, 2**62, len(ticks)))
    w_mul = tuple(_whole_list(doc["w_mul"], "w_mul", 1, 2**64, len(ticks)))
    for n, s, w in zip(ticks, s_mul, w_mul, strict=True):
        if s != round(Fraction(2**62, n)) or w != round(Fraction(2**64, n * n)):
            raise ManifestError(f"{source}: s_mul/w_mul do not belong to N = {n}")
    stride = whole("duration_stride", doc["duration_stride"], 1, count)
    smooth = doc["smooth_ends"]
    storage = doc["storage"]
    if not isinstance(smooth, bool) or storage not in ("coefficients", "tables"):
        raise ManifestError(f"{source}: smooth_ends or storage malformed")
    entries = doc["maneuvers"]
    if not isinstance(entries, list) or not entries:
        raise ManifestError(f"{source}: maneuvers: expected a list of planned maneuvers")
    planned = [whole("maneuvers[].index", e["index"], 0, count - 1) for e in entries]
    if planned != sorted(set(planned)):
        raise ManifestError(f"{source}: maneuvers: indices must ascend, each once")
    if storage == "tables" and len(ticks) != 1:
        raise ManifestError(f"{source}: tables need one duration")
    axes = {}
    for name in AXES:
        a = doc["axes"][name]
        if a["type"] not in INT_TYPES or isinstance(a["lsb"], bool):
            raise ManifestError(f"{source}: axes.{name}: bad type")
        if not LSB_RANGE[0] <= a["lsb"] <= LSB_RANGE[1]:
            raise ManifestError(f"{source}: axes.{name}: bad lsb")
        coef_type = a["coefficient_type"]
        if coef_type not in COEF_RANGE:
            raise ManifestError(f"{source}: axes.{name}.coefficient_type: int32 or int64")
        frac = whole(f"axes.{name}.frac_bits", a["frac_bits"], 8, 40)
        k = whole(f"axes.{name}.coefficients_per_maneuver", a["coefficients_per_maneuver"], 1, 16)
        lo, hi = COEF_RANGE[coef_type]
        coefs = np.array(
            [
                _whole_list(
                    e["coefficients"][name], f"maneuvers[{i}].coefficients.{name}", lo, hi, k
                )
                for i, e in enumerate(entries)
            ],
            dtype=np.int64,
        )
        tables = None
        if storage == "tables":
            low, high, _ = INT_TYPES[a["type"]]
            tables = np.array(
                [
                    _whole_list(
                        e["tables"][name], f"maneuvers[{i}].tables.{name}", low, high, ticks[0] + 1
                    )
                    for i, e in enumerate(entries)
                ],
                dtype=np.int64,
            )
            if np.any(tables[:, 0] != 0) or np.any(tables[:, -1] != 0):
                raise ManifestError(f"{source}: axes.{name}: a table's ends are not zero")
        cap = a["cap_lsb"]
        if cap is not None:
            cap = whole(f"axes.{name}.cap_lsb", cap, 1, 2**31 - 1)
        axes[name] = LibraryAxisBuild(
            name, a["type"], float(a["lsb"]), str(a["unit"]), coef_type, frac, cap, coefs, tables
        )
    record = doc.get("verification")
    if record is not None and not (
        isinstance(record, dict) and isinstance(record.get("subject"), str)
    ):
        raise ManifestError(f"{source}: verification: expected null or a record")
    for g in doc["grid"]:
        for key in ("from_u", "to_u"):
            whole(f"grid.{key}", g[key], -(2**31) + 1, 2**31 - 1)
        whole("grid.steps", g["steps"], 2, count)
        whole("grid.stride", g["stride"], 1, count)
        if not g["from_u"] < g["to_u"]:
            raise ManifestError(f"{source}: grid.{g['key']}: from_u must be below to_u")
    return LibraryManifest(
        name=c_name("name", doc["name"]),
        rate_hz=whole("rate_hz", doc["rate_hz"], 1, 10**6),
        count=count,
        ticks=ticks,
        s_mul=s_mul,
        w_mul=w_mul,
        duration_stride=stride,
        smooth_ends=smooth,
        storage=storage,
        planned=tuple(planned),
        axes=axes,
        crc32=whole("crc32", doc["crc32"], 0, 2**32 - 1),
        document=doc,
        directory=directory,
        path=path,
    )


def read_build(build_dir: str | Path) -> Manifest | LibraryManifest:
    """The manifest of a build directory: a single build's or a library's (the one
    ``*.json`` whose format is hopper-build/1 or hopper-library-build/1)."""
    d = Path(build_dir)
    if not d.is_dir():
        raise ManifestError(f"{d}: not a build directory")
    found = []
    for p in sorted(d.glob("*.json")):
        try:
            text = read_input(p, "manifest", MAX_LIBRARY_MANIFEST).decode("utf-8")
        except (InputError, UnicodeDecodeError):
            continue
        if f'"format": "{FORMAT}"' in text or f'"format": "{LIBRARY_FORMAT}"' in text:
            found.append((p, text))
    if len(found) != 1:
        raise ManifestError(f"{d}: expected one build manifest, found {len(found)}")
    path, text = found[0]
    if f'"format": "{LIBRARY_FORMAT}"' in text:
        return loads_library_manifest(text, str(path), d, path)
    return loads_manifest(text, str(path), d, path)


MAX_LIBRARY_MANIFEST = 1 << 28
"""Largest manifest read (bytes): a 100,000-maneuver library's is about 70 MB."""
