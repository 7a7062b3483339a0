"""The library plan file (``hopper-library-plan/1``, JSON): a planned maneuver grid.

This module is the only place that writes or reads it.  It holds the base
maneuver, the grid (``library`` section of the profile), one entry per grid
point in index order (row-major, the first axis slowest) with the controls as
in a plan file (``controls.<axis>.poly_tau``, SI, ascending in tau = t / T,
``repr``-exact floats, both ends exactly zero), and the points that could not be
reached with the planner's reason.  A ``checksum`` guards the content.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.errors import PlanFileError, PlanningError
from hopper_fw.fileio import content_checksum
from hopper_fw.library import GridAxis, LibrarySpec
from hopper_fw.model import Limits, Maneuver, Robot
from hopper_fw.planner.planfile import (
    _get,
    _number,
    _poly,
    _state,
    parse_and_validate,
    provenance,
    read_text,
)
from hopper_fw.planner.result import CONTINUED, PLANNER_FAILED, UNREACHABLE

if TYPE_CHECKING:
    from hopper_fw.planner.batch import BatchStats
    from hopper_fw.planner.config import PlannerConfig
    from hopper_fw.planner.solve import PlanResult

FORMAT = "hopper-library-plan/1"
_SOURCE = {CONTINUED: "continuation from grid neighbours"}
"""An entry's "source" by how its plan was made (:class:`~.result.Origin`); else the swarm's."""
KINDS = (UNREACHABLE, PLANNER_FAILED)
MAX_LIBRARY_PLAN = 1 << 28
"""Largest library plan file (bytes): about 1.3 kB per maneuver, 100,000 maneuvers."""


@dataclass(frozen=True)
class LibraryEntry:
    """One planned grid point: its maneuver and controls (poly_tau, SI)."""

    index: int
    maneuver: Maneuver
    psi_poly: tuple[float, ...]
    l_poly: tuple[float, ...]
    energy: float

    def poly(self, axis: str) -> tuple[float, ...]:
        return {"psi": self.psi_poly, "l": self.l_poly}[axis]


@dataclass(frozen=True)
class Gap:
    """A grid point that could not be planned: index, its values (key -> SI), why, and
    the failure's kind ("unreachable" or "planner failed"; None in a file without it)."""

    index: int
    point: dict
    reason: str
    kind: str | None = None


def gaps_of(results) -> list[Gap]:
    """The gaps of a planned grid, in index order: ``results[k]`` is a PlanResult or the
    PlanningError whose ``failure`` records grid point k (index, values, kind, message)."""
    failures = [r.failure for r in results if isinstance(r, PlanningError)]
    return [Gap(f.index, dict(f.point), f.message, f.kind) for f in failures]


@dataclass(frozen=True)
class LibraryPlan:
    """A loaded, validated library plan: ``entries[k]`` is grid point k's entry, or
    None when it is a gap (listed in ``gaps``)."""

    name: str
    description: str
    base: Maneuver
    spec: LibrarySpec
    smooth_ends: bool
    entries: tuple[LibraryEntry | None, ...]
    gaps: tuple[Gap, ...]
    checksum: str
    document: dict

    @property
    def robot(self) -> Robot:
        return self.base.robot

    @property
    def limits(self) -> Limits:
        return self.base.limits

    @property
    def planned(self) -> list[LibraryEntry]:
        return [e for e in self.entries if e is not None]


def gap_table(gaps) -> str:
    """The unreachable points as text lines: index, values, reason (for stderr)."""
    lines = []
    for g in gaps:
        where = ", ".join(f"{k} = {v:.6g}" for k, v in g.point.items())
        lines.append(f"  {g.index:>6}  {where}: {g.reason}")
    return "\n".join(lines)


def _maneuver_doc(m: Maneuver) -> dict:
    return {"duration": m.duration, "start": m.start.as_dict(), "goal": m.goal.as_dict()}


def library_document(
    name: str,
    description: str,
    base: Maneuver,
    spec: LibrarySpec,
    config: PlannerConfig,
    results: list,
    stats: BatchStats,
    profile_sha256: str = "",
) -> dict:
    """The file's content as a JSON-ready dict; ``results[k]`` is grid point k's
    PlanResult or PlanningError (see :func:`gaps_of`)."""

    entries = [
        None if isinstance(r, PlanningError) else _entry_doc(k, r) for k, r in enumerate(results)
    ]
    gaps = [
        {"index": g.index, "point": g.point, "kind": g.kind, "reason": g.reason}
        for g in gaps_of(results)
    ]
    doc = {
        "format": FORMAT,
        "name": name,
        "description": description,
        "model": base.robot.as_dict(),
        "limits": base.limits.as_dict(),
        "base": _maneuver_doc(base),
        "smooth_ends": config.parametrization.smooth_ends,
        "grid": {
            "axes": [
                {"key": a.key, "start": a.start, "stop": a.stop, "steps": a.steps}
                for a in spec.axes
            ],
            "count": spec.count,
            "order": "row-major, the first axis varies slowest",
        },
        "gaps_allowed": spec.gaps == "allow",
        "storage": spec.storage,
        "maneuvers": entries,
        "unreachable": gaps,
        "planner": {
            "method": config.method,
            "parametrization": config.parametrization.as_dict(),
            "pso": config.pso.as_dict(),
            "penalty": config.penalty,
            "batch": {
                "seeds": stats.seeds,
                "continued": stats.continued,
                "fallbacks": stats.fallbacks,
                "local_solves": stats.local_solves,
            },
        },
        "provenance": provenance(profile_sha256),
    }
    doc["checksum"] = content_checksum(doc)
    return doc


def _entry_doc(k: int, r: PlanResult) -> dict:
    traj = r.trajectory
    return {
        "index": k,
        **_maneuver_doc(r.maneuver),
        "controls": {
            axis: {"poly_tau": [float(c) for c in poly], "unit": VELOCITY_UNIT[axis]}
            for axis, poly in zip(AXES, (traj.psi_poly, traj.l_poly), strict=True)
        },
        "energy": r.energy,
        "terminal_error": r.terminal_error,
        "source": _SOURCE.get(r.origin.how, "swarm and multi-start"),
    }


def dumps_library(doc: dict) -> str:
    """The file's text (one entry per line block; no timestamps)."""
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


# --- reading -------------------------------------------------------------------


def loads_library(text: str, source: str = "<library plan>") -> LibraryPlan:
    """Parses and validates a library plan; raises :class:`PlanFileError` (exit 2)."""
    return parse_and_validate(text, source, "a library plan", _validate)


def _validate(doc) -> LibraryPlan:
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise PlanFileError(f"format is {got!r}, expected {FORMAT!r}")
    if doc.get("checksum") != content_checksum(doc):
        raise PlanFileError("checksum does not match the content: the file was edited or damaged")
    name = _get(doc, "name")
    if not isinstance(name, str) or not name:
        raise PlanFileError("name: expected a non-empty string")
    robot = Robot(
        *(_number(doc, f"model.{k}") for k in ("body_inertia", "leg_mass", "upper_leg_length"))
    )
    lim = _get(doc, "limits")
    span = lim.get("l_range")
    limits = Limits(
        None if lim.get("psi_rate") is None else _number(lim, "psi_rate"),
        None if lim.get("l_rate") is None else _number(lim, "l_rate"),
        None if span is None else (float(span[0]), float(span[1])),
    )
    base = Maneuver(
        robot,
        _number(doc, "base.duration"),
        _state(doc, "base.start"),
        _state(doc, "base.goal"),
        limits,
    )
    axes = tuple(
        GridAxis(str(a["key"]), a["start"], a["stop"], a["steps"]) for a in _get(doc, "grid.axes")
    )
    spec = LibrarySpec(
        axes, "allow" if _get(doc, "gaps_allowed") is True else "refuse", str(doc["storage"])
    )
    smooth = _get(doc, "smooth_ends")
    if not isinstance(smooth, bool):
        raise PlanFileError("smooth_ends: expected true or false")
    raw = _get(doc, "maneuvers")
    if not isinstance(raw, list) or len(raw) != spec.count:
        raise PlanFileError(f"maneuvers: expected {spec.count} entries (the grid's points)")
    gaps = tuple(_gap(g) for g in _get(doc, "unreachable"))
    gap_index = {g.index for g in gaps}
    entries: list[LibraryEntry | None] = []
    for k, e in enumerate(raw):
        if e is None:
            if k not in gap_index:
                raise PlanFileError(f"maneuvers[{k}]: empty but not listed as unreachable")
            entries.append(None)
            continue
        entries.append(_entry(e, k, spec, base, smooth))
    if gaps and spec.gaps != "allow":
        raise PlanFileError(f"{len(gaps)} unreachable points, and gaps are not allowed")
    return LibraryPlan(
        name=name,
        description=str(doc.get("description", "")),
        base=base,
        spec=spec,
        smooth_ends=smooth,
        entries=tuple(entries),
        gaps=gaps,
        checksum=doc["checksum"],
        document=doc,
    )


def _gap(g: dict) -> Gap:
    kind = g.get("kind")  # optional: a library plan may not record it
    if kind is not None and kind not in KINDS:
        raise PlanFileError(f"unreachable: kind {kind!r}, expected one of {', '.join(KINDS)}")
    return Gap(int(g["index"]), dict(g["point"]), str(g["reason"]), kind)


def _entry(e: dict, k: int, spec: LibrarySpec, base: Maneuver, smooth: bool) -> LibraryEntry:
    where = f"maneuvers[{k}]"
    if not isinstance(e, dict) or e.get("index") != k:
        raise PlanFileError(f"{where}: expected the entry of grid point {k}")
    m = spec.maneuver(base, k)
    given = (_number(e, "duration"), _state(e, "start"), _state(e, "goal"))
    if given != (m.duration, m.start, m.goal):
        raise PlanFileError(f"{where}: its maneuver is not grid point {k}'s")
    try:
        polys = [_poly(e, axis, smooth) for axis in AXES]
    except PlanFileError as exc:
        raise PlanFileError(f"{where}.{exc}") from None
    return LibraryEntry(k, m, polys[0], polys[1], _number(e, "energy"))


def read_library(path: str | Path) -> LibraryPlan:
    """Reads and validates a library plan file."""
    return loads_library(read_text(path, "library plan", MAX_LIBRARY_PLAN), str(path))


def is_library_file(path: str | Path) -> bool:
    """Whether ``path`` holds a library plan (its format tag opens the file); False for
    anything unreadable (the plan reader then says why)."""
    import os
    import stat

    try:  # a regular file only: a FIFO named like a plan must not hang us
        if not stat.S_ISREG(os.stat(path).st_mode):
            return False
        with open(path, "rb") as f:
            head = f.read(256)
    except OSError:
        return False
    return f'"format": "{FORMAT}"'.encode() in head
