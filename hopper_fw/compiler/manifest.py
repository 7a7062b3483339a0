"""The build manifest (``hopper-build/1``, JSON): the contract with the CAN streamer.

This module is the only place that writes or reads it.  It carries the
tables themselves (so the streamer never parses C), their formats, the
CRC, the quantisation figures and the hashes of the generated sources.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.checks import c_name, whole
from hopper_fw.compiler.config import INT_TYPES, LSB_RANGE, MAX_TICKS
from hopper_fw.errors import InputError, ManifestError
from hopper_fw.fileio import content_checksum, read_input

FORMAT = "hopper-build/1"


def table_crc32(tables: list[tuple[np.ndarray, str]]) -> int:
    """CRC-32 (zlib) of the tables in order, each as little-endian bytes of its type."""
    crc = 0
    for values, ctype in tables:
        dtype = {"int16": "<i2", "int32": "<i4"}[ctype]
        crc = zlib.crc32(np.asarray(values, dtype=dtype).tobytes(), crc)
    return crc & 0xFFFFFFFF


def dumps_manifest(doc: dict) -> str:
    doc = dict(doc)
    doc["format"] = FORMAT
    doc["checksum"] = content_checksum(doc)
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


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
    """The manifest of a build directory (the one ``*.json`` with format hopper-build/1)."""
    d = Path(build_dir)
    if not d.is_dir():
        raise ManifestError(f"{d}: not a build directory")
    found = []
    for p in sorted(d.glob("*.json")):
        try:  # a regular file of bounded size (a FIFO named *.json must not hang us)
            text = read_input(p, "manifest").decode("utf-8")
        except (InputError, UnicodeDecodeError):
            continue
        if f'"format": "{FORMAT}"' in text:
            found.append((p, text))
    if len(found) != 1:
        raise ManifestError(f"{d}: expected one {FORMAT} manifest, found {len(found)}")
    path, text = found[0]
    return loads_manifest(text, str(path), d, path)


def verification_subject(doc: dict) -> str:
    """'sha256:<hex>' of a manifest's content without its verification record (and
    checksum): what a verification record vouches for."""
    return content_checksum({k: v for k, v in doc.items() if k != "verification"})


def with_verification(manifest: Manifest, record: dict) -> str:
    """The manifest's text with ``record`` (what verify checked) as its verification
    record, bound to the manifest's content."""
    doc = dict(manifest.document)
    doc["verification"] = {**record, "subject": verification_subject(doc)}
    return dumps_manifest(doc)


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
