"""The plan file (JSON): the contract with the profile compiler, in two formats.

``hopper-plan/1`` holds one maneuver, ``hopper-library-plan/1`` a grid of them (the base
maneuver, the grid of the profile's ``library`` section, one entry per grid point in
index order, row-major with the first axis slowest, and the points that could not be
planned, each a typed record).  This module is the only place that writes or reads
either; both are read into one :class:`PlanSet`, the format decided by the parsed
``format`` field.  ``controls.<axis>.poly_tau`` holds the ascending coefficients in
tau = t / T of each control in SI units (rad/s, m/s) at full float64 precision
(``repr`` round-trips), both ends exactly zero.  A ``checksum`` (SHA-256 of the
canonical JSON of everything else) lets a reader reject a hand-edited or damaged file.
"""

from __future__ import annotations

import json
import math
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.errors import InputError, PlanFileError, PlanningError
from hopper_fw.fileio import content_checksum, nonfinite_key, read_input
from hopper_fw.library import GridAxis, LibrarySpec
from hopper_fw.model import STATE_NAMES, Limits, Maneuver, Robot, State
from hopper_fw.planner.poly import horner
from hopper_fw.planner.result import (
    CONTINUED,
    LIMIT_NAMES,
    PLANNER_FAILED,
    UNREACHABLE,
    GapRegion,
    Reach,
)

if TYPE_CHECKING:  # the reader (compiler, streamer) must not load the planner's solvers
    from hopper_fw.planner.batch import BatchStats
    from hopper_fw.planner.config import PlannerConfig
    from hopper_fw.planner.solve import PlanResult
    from hopper_fw.planner.trajectory import Trajectory

FORMAT = "hopper-plan/1"
"""One maneuver."""
LIBRARY_FORMAT = "hopper-library-plan/1"
"""A maneuver library: a grid of maneuvers."""
KINDS = (UNREACHABLE, PLANNER_FAILED)
"""Kinds of a gap."""
MAX_COEFFICIENTS = 16
MAX_LIBRARY_PLAN = 1 << 28
"""Largest plan file (bytes): about 1.3 kB per maneuver, 100,000 maneuvers."""


@dataclass(frozen=True)
class PlanEntry:
    """One planned maneuver of a plan: its grid index (0 in a single plan), the maneuver,
    the controls (ascending poly_tau coefficients, rad/s and m/s, both ends exactly 0),
    the energy (integral of |u|^2 dt) and max |q(T) - qf| (rad or m)."""

    index: int
    maneuver: Maneuver
    psi_poly: tuple[float, ...]
    l_poly: tuple[float, ...]
    energy: float
    terminal_error: float

    def poly(self, axis: str) -> tuple[float, ...]:
        return {"psi": self.psi_poly, "l": self.l_poly}[axis]

    @property
    def trajectory(self) -> Trajectory:
        from hopper_fw.planner.trajectory import Trajectory

        m = self.maneuver
        return Trajectory(m.robot, m.duration, m.start, self.psi_poly, self.l_poly)


@dataclass(frozen=True)
class Gap:
    """A grid point that could not be planned: index, its values (key -> SI), why, the
    failure's kind ("unreachable" or "planner failed"; None in a file without it), the
    limits that bind at the closest point found (empty where none or not recorded) and
    that point's max |q(T) - qf| (rad or m; None where not recorded)."""

    index: int
    point: dict
    reason: str
    kind: str | None = None
    binding: tuple[str, ...] = ()
    closest: float | None = None


@dataclass(frozen=True)
class PlanSet:
    """A loaded, validated plan file: the maneuvers it holds, one (``hopper-plan/1``) or a
    grid of them (``hopper-library-plan/1``).

    ``entries[k]`` is grid point k's entry, or None for a gap (listed in ``gaps``; the
    connected regions of unreachable ones, with what would reach each, in ``regions``,
    empty where not recorded); a single plan has one entry and no ``grid``.  ``base`` is
    the maneuver the grid varies (a single plan's own maneuver).
    """

    format: str
    name: str
    description: str
    base: Maneuver
    smooth_ends: bool
    method: str
    grid: LibrarySpec | None
    entries: tuple[PlanEntry | None, ...]
    gaps: tuple[Gap, ...]
    checksum: str
    provenance: dict
    regions: tuple[GapRegion, ...] = ()

    @property
    def is_library(self) -> bool:
        return self.grid is not None

    @property
    def count(self) -> int:
        return len(self.entries)

    @property
    def robot(self) -> Robot:
        return self.base.robot

    @property
    def limits(self) -> Limits:
        return self.base.limits

    @property
    def planned(self) -> list[PlanEntry]:
        return [e for e in self.entries if e is not None]

    @property
    def entry(self) -> PlanEntry:
        """The maneuver of a single plan (ValueError for a library plan)."""
        if self.is_library:
            raise ValueError(f"{self.name}: a library plan of {self.count} maneuvers")
        return self.entries[0]


def _history_summary(history: np.ndarray) -> dict:
    n = len(history) - 1
    marks = sorted({0, *(round(n * f / 10) for f in range(1, 11))})
    return {"iterations": marks, "best_cost": [float(history[i]) for i in marks]}


def plan_document(result: PlanResult, name: str, profile_sha256: str = "") -> dict:
    """The plan file's content as a JSON-ready dict (no timestamps: same input, same bytes)."""

    m = result.maneuver
    cfg = result.config
    traj = result.trajectory
    peak = traj.peak_rates()
    l_lo, l_hi = traj.l_range()
    doc = {
        "format": FORMAT,
        "name": name,
        "model": m.robot.as_dict(),
        "duration": m.duration,
        "start": m.start.as_dict(),
        "goal": m.goal.as_dict(),
        "limits": m.limits.as_dict(),
        "controls": {
            axis: {
                "poly_tau": [float(c) for c in poly],
                "unit": VELOCITY_UNIT[axis],
                "degree": len(poly) - 1,
            }
            for axis, poly in zip(AXES, (traj.psi_poly, traj.l_poly), strict=True)
        },
        "smooth_ends": cfg.parametrization.smooth_ends,
        "result": {
            "energy": result.energy,
            "final": State.from_array(result.final).as_dict(),
            "terminal_error": result.terminal_error,
            "peak_rate": {"psi": peak[0], "l": peak[1]},
            "l_range": [l_lo, l_hi],
            "message": result.message,
            "local_optima": list(result.optima),
        },
        "planner": {
            "method": cfg.method,
            "parametrization": cfg.parametrization.as_dict(),
            "pso": cfg.pso.as_dict(),
            "penalty": cfg.penalty,
            "swarm_best_cost": float(result.swarm.fun),
            "swarm_history": _history_summary(result.swarm.history),
            "evaluations": result.nfev,
            "refine_iterations": result.refinement.nit if result.refinement else 0,
        },
        "provenance": provenance(profile_sha256),
    }
    doc["checksum"] = content_checksum(doc)
    return doc


def provenance(profile_sha256: str) -> dict:
    """What made a plan: hopper-fw, numpy, scipy and Python versions, and the profile."""
    import scipy

    return {
        "hopper_fw": __version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "python": platform.python_version(),
        "profile_sha256": profile_sha256,
    }


def dumps_plan(result: PlanResult, name: str, profile_sha256: str = "") -> str:
    """The plan file's text."""
    return json.dumps(plan_document(result, name, profile_sha256), indent=2, allow_nan=False) + "\n"


# --- writing a library plan ------------------------------------------------------------


_SOURCE = {CONTINUED: "continuation from grid neighbours"}
"""An entry's "source" by how its plan was made (:class:`~.result.Origin`); else the swarm's."""


def gaps_of(results) -> list[Gap]:
    """The gaps of a planned grid, in index order: ``results[k]`` is a PlanResult or the
    PlanningError whose ``failure`` records grid point k (index, values, kind, message)."""
    failures = [r.failure for r in results if isinstance(r, PlanningError)]
    return [
        Gap(f.index, dict(f.point), f.message, f.kind, f.evidence.binding, f.evidence.distance)
        for f in failures
    ]


def gap_table(gaps) -> str:
    """The unreachable points as text lines: index, values, reason (for stderr)."""
    lines = []
    for g in gaps:
        where = ", ".join(f"{k} = {v:.6g}" for k, v in g.point.items())
        lines.append(f"  {g.index:>6}  {where}: {g.reason}")
    return "\n".join(lines)


def _region_doc(region: GapRegion, spec: LibrarySpec) -> dict:
    reach = region.reach
    return {
        "points": list(region.indices),
        "closest": list(region.closest),
        "binding": list(region.binding),
        "nearest": region.nearest,
        "reach": None
        if reach is None
        else {
            "changes": [[what, value] for what, value in reach.changes],
            "searched": list(reach.searched),
            "looser": reach.looser,
        },
        "summary": region.text(spec.point),
    }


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
        {
            "index": g.index,
            "point": g.point,
            "kind": g.kind,
            "reason": g.reason,
            "binding": list(g.binding),
            "closest": g.closest,
        }
        for g in gaps_of(results)
    ]
    doc = {
        "format": LIBRARY_FORMAT,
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
        "gap_regions": [_region_doc(r, spec) for r in stats.regions],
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


def _get(doc: dict, path: str):
    node = doc
    for key in path.split("."):
        if not isinstance(node, dict) or key not in node:
            raise PlanFileError(f"missing key {path!r}")
        node = node[key]
    return node


def _number(doc: dict, path: str) -> float:
    value = _get(doc, path)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlanFileError(f"{path}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise PlanFileError(f"{path}: not finite ({value!r})")
    return float(value)


def _finite(value, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlanFileError(f"{path}: expected a number, got {value!r}")
    value = float(value)  # OverflowError for a huge int: caught in loads_plan
    if not math.isfinite(value):
        raise PlanFileError(f"{path}: not finite ({value!r})")
    return value


def _state(doc: dict, path: str) -> State:
    return State(*(_number(doc, f"{path}.{k}") for k in STATE_NAMES))


def _poly(doc: dict, axis: str, smooth: bool) -> tuple[float, ...]:
    path = f"controls.{axis}.poly_tau"
    coef = _get(doc, path)
    if not isinstance(coef, list) or not 3 <= len(coef) <= MAX_COEFFICIENTS:
        raise PlanFileError(f"{path}: expected a list of 3 to {MAX_COEFFICIENTS} numbers")
    for i, c in enumerate(coef):
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c):
            raise PlanFileError(f"{path}[{i}]: expected a finite number, got {c!r}")
    c = np.array(coef, dtype=float)
    checks = [("u(0)", c[0]), ("u(T)", horner(c, 1.0)), ("u(T) (sum)", math.fsum(c))]
    if smooth:
        d = c[1:] * np.arange(1, len(c))
        checks += [("du/dt(0)", c[1]), ("du/dt(T)", math.fsum(d))]
    for what, value in checks:
        if value != 0.0:
            raise PlanFileError(
                f"controls.{axis}.poly_tau: {what} = {float(value)!r}, not exactly zero"
            )
    return tuple(float(v) for v in c)


def loads_plan(text: str, source: str = "<plan>") -> PlanSet:
    """Parses and validates a plan file's text, either format (the parsed ``format`` field
    decides); raises :class:`PlanFileError` (exit 2) when it is damaged."""
    try:
        doc = json.loads(text, parse_constant=lambda s: float("nan"))
    except RecursionError:
        raise PlanFileError(f"{source}: nested too deeply to be a plan file") from None
    except json.JSONDecodeError as exc:
        raise PlanFileError(
            f"{source}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}"
        ) from None
    try:
        if not isinstance(doc, dict):
            raise PlanFileError("expected a JSON object")
        tag = doc.get("format")
        if tag not in _READERS:
            raise PlanFileError(f"format is {tag!r}, expected {FORMAT!r} or {LIBRARY_FORMAT!r}")
        bad = nonfinite_key(doc)
        if bad:
            raise PlanFileError(f"{bad}: not finite")
        if doc.get("checksum") != content_checksum(doc):
            raise PlanFileError(
                "checksum does not match the content: the file was edited or damaged"
            )
        return _READERS[tag](doc)
    except (PlanFileError, InputError) as exc:
        raise PlanFileError(f"{source}: {exc}") from None
    except (TypeError, ValueError, OverflowError, KeyError, AttributeError) as exc:
        raise PlanFileError(f"{source}: malformed field ({type(exc).__name__}: {exc})") from None


def _name(doc: dict) -> str:
    name = _get(doc, "name")
    if not isinstance(name, str) or not name:
        raise PlanFileError("name: expected a non-empty string")
    return name


def _robot(doc: dict) -> Robot:
    return Robot(
        *(_number(doc, f"model.{k}") for k in ("body_inertia", "leg_mass", "upper_leg_length"))
    )


def _limits(doc: dict) -> Limits:
    lim = doc.get("limits") or {}
    if not isinstance(lim, dict):
        raise PlanFileError("limits: expected an object")
    rates = [None if lim.get(k) is None else _number(lim, k) for k in ("psi_rate", "l_rate")]
    span = lim.get("l_range")
    if span is not None:
        if not isinstance(span, list) or len(span) != 2:
            raise PlanFileError(f"limits.l_range: expected [low, high] or null, got {span!r}")
        span = tuple(_finite(v, f"limits.l_range[{i}]") for i, v in enumerate(span))
    return Limits(*rates, span)


def _smooth(doc: dict) -> bool:
    smooth = _get(doc, "smooth_ends")
    if not isinstance(smooth, bool):
        raise PlanFileError("smooth_ends: expected true or false")
    return smooth


def _single(doc: dict) -> PlanSet:
    """A ``hopper-plan/1`` document: the set of one maneuver."""
    name, robot = _name(doc), _robot(doc)
    duration = _number(doc, "duration")
    if duration <= 0.0:
        raise PlanFileError(f"duration: must be > 0, got {duration}")
    smooth, limits = _smooth(doc), _limits(doc)
    polys = (_poly(doc, "psi", smooth), _poly(doc, "l", smooth))
    maneuver = Maneuver(robot, duration, _state(doc, "start"), _state(doc, "goal"), limits)
    entry = PlanEntry(
        0,
        maneuver,
        *polys,
        _number(doc, "result.energy"),
        _number(doc, "result.terminal_error"),
    )
    _state(doc, "result.final")
    return PlanSet(
        FORMAT,
        name,
        "",
        maneuver,
        smooth,
        str(_get(doc, "planner.method")),
        None,
        (entry,),
        (),
        str(doc.get("checksum")),
        doc.get("provenance") or {},
    )


def _library(doc: dict) -> PlanSet:
    """A ``hopper-library-plan/1`` document: the grid's maneuvers and gaps."""
    name, robot, limits = _name(doc), _robot(doc), _limits(doc)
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
    smooth = _smooth(doc)
    raw = _get(doc, "maneuvers")
    if not isinstance(raw, list) or len(raw) != spec.count:
        raise PlanFileError(f"maneuvers: expected {spec.count} entries (the grid's points)")
    listed = _get(doc, "unreachable")
    if not isinstance(listed, list):
        raise PlanFileError("unreachable: expected a list of gap records")
    gaps = tuple(_gap(g, spec) for g in listed)
    empty = [k for k, e in enumerate(raw) if e is None]
    if [g.index for g in gaps] != empty:
        raise PlanFileError(
            "unreachable: expected one record per empty entry, in index order"
            f" ({len(empty)} empty, {len(gaps)} listed)"
        )
    entries = [None if e is None else _entry(e, k, spec, base, smooth) for k, e in enumerate(raw)]
    if gaps and spec.gaps != "allow":
        raise PlanFileError(f"{len(gaps)} unreachable points, and gaps are not allowed")
    regions = doc.get("gap_regions", [])  # optional: a library plan may not record them
    if not isinstance(regions, list):
        raise PlanFileError("gap_regions: expected a list of region records")
    regions = tuple(_region(r, i, gaps) for i, r in enumerate(regions))
    return PlanSet(
        LIBRARY_FORMAT,
        name,
        str(doc.get("description", "")),
        base,
        smooth,
        str(_get(doc, "planner.method")),
        spec,
        tuple(entries),
        gaps,
        str(doc.get("checksum")),
        doc.get("provenance") or {},
        regions,
    )


def _region(r, i: int, gaps: tuple[Gap, ...]) -> GapRegion:
    """Region record i, checked against the gaps it names (each an unreachable gap)."""
    where = f"gap_regions[{i}]"
    unreachable = {g.index for g in gaps if g.kind in (None, UNREACHABLE)}
    try:
        points = tuple(r["points"])
        lo, hi = (float(v) for v in r["closest"])
        binding = tuple(r["binding"])
        nearest, reach = r["nearest"], r["reach"]
        if reach is not None:
            changes = tuple((str(w), float(v)) for w, v in reach["changes"])
            reach = Reach(changes, tuple(map(str, reach["searched"])), float(reach["looser"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanFileError(f"{where}: expected points, closest, binding, nearest, reach") from exc
    if not points or not set(points) <= unreachable or nearest not in points:
        raise PlanFileError(f"{where}: expected unreachable gaps' indices, the nearest among them")
    if not all(b in LIMIT_NAMES for b in binding) or not 0.0 <= lo <= hi:
        raise PlanFileError(f"{where}: expected binding limits and closest distances lo <= hi")
    return GapRegion(points, (lo, hi), binding, nearest, reach)


def _gap(g: dict, spec: LibrarySpec) -> Gap:
    kind = g.get("kind")  # optional: a library plan may not record it
    if kind is not None and kind not in KINDS:
        raise PlanFileError(f"unreachable: kind {kind!r}, expected one of {', '.join(KINDS)}")
    index = g["index"]
    if type(index) is not int or not 0 <= index < spec.count:
        raise PlanFileError(f"unreachable: index {index!r} is no grid point")
    if not isinstance(g["reason"], str) or g["point"] != spec.point(index):
        raise PlanFileError(f"unreachable[{index}]: expected its reason and its grid point")
    binding = g.get("binding", [])  # optional: a library plan may not record them
    if not isinstance(binding, list) or not all(b in LIMIT_NAMES for b in binding):
        raise PlanFileError(
            f"unreachable[{index}].binding: expected a list of {', '.join(LIMIT_NAMES)}"
        )
    closest = g.get("closest")
    if closest is not None and (
        type(closest) is not float or not math.isfinite(closest) or closest < 0.0
    ):
        raise PlanFileError(f"unreachable[{index}].closest: expected a distance >= 0 or null")
    return Gap(index, spec.point(index), g["reason"], kind, tuple(binding), closest)


def _entry(e: dict, k: int, spec: LibrarySpec, base: Maneuver, smooth: bool) -> PlanEntry:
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
    return PlanEntry(k, m, *polys, _number(e, "energy"), _number(e, "terminal_error"))


_READERS = {FORMAT: _single, LIBRARY_FORMAT: _library}


def read_plan(path: str | Path) -> PlanSet:
    """Reads and validates a plan file of either format."""
    return loads_plan(read_text(path, "plan", MAX_LIBRARY_PLAN), str(path))


def read_text(path: str | Path, what: str, limit: int) -> str:
    """A plan's text: a regular UTF-8 file of at most ``limit`` bytes, or a PlanFileError
    (exit 2) naming it."""
    try:
        return read_input(path, what, limit).decode("utf-8")
    except InputError as exc:
        raise PlanFileError(str(exc)) from None
    except UnicodeDecodeError:
        raise PlanFileError(f"{path}: cannot read {what}: not UTF-8 text") from None
