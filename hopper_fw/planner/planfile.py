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
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hopper_fw import __version__
from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import (
    BOOL,
    NUMBER,
    TEXT,
    WHOLE,
    at,
    boolean,
    c_name,
    choice,
    comment_text,
    items,
    keyed,
    real,
    record,
    shaped,
    shown,
    whole,
)
from hopper_fw.checks import text as one_line
from hopper_fw.errors import InputError, PlanFileError, PlanningError
from hopper_fw.fileio import content_checksum, parse_json, read_input, signed_document
from hopper_fw.library import GRID_KEYS, MAX_POINTS, STORAGES, GridAxis, LibrarySpec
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
from hopper_fw.planner.sensitivity import RECORD as SENSITIVITY_RECORD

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
    the maneuver the grid varies (a single plan's own maneuver); ``robust``: the box a
    robust plan was planned for as recorded (``planner.robust``), None for a nominal one.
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
    robust: dict | None = None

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
    from hopper_fw.planner.sensitivity import sensitivity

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
            "sensitivity": sensitivity(traj).as_dict(),
            **({} if result.robust is None else {"robust": result.robust.as_dict()}),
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
            **_robust_options(cfg),
        },
        "provenance": provenance(profile_sha256),
    }
    doc["checksum"] = content_checksum(doc)
    return doc


def _robust_options(config: PlannerConfig) -> dict:
    """The planner record's ``robust`` (the box as given), only for a robust plan."""
    return {} if config.robust is None else {"robust": config.robust.as_dict()}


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
            **_robust_options(config),
        },
        "provenance": provenance(profile_sha256),
    }
    doc["checksum"] = content_checksum(doc)
    return doc


def _entry_doc(k: int, r: PlanResult) -> dict:
    from hopper_fw.planner.sensitivity import sensitivity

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
        "sensitivity": sensitivity(traj).as_dict(),
        **({} if r.robust is None else {"robust": _robust_entry(r.robust)}),
    }


def _robust_entry(robust) -> dict:
    """A library entry's ``robust``: its misses (rad) and energy ratio."""
    full = robust.as_dict()
    return {k: full[k] for k in ROBUST_ENTRY}


def dumps_library(doc: dict) -> str:
    """The file's text (one entry per line block; no timestamps)."""
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


# --- reading -------------------------------------------------------------------

REACH_CHANGES = ("duration", *LIMIT_NAMES)
"""What a reach search may loosen (:class:`~.result.Reach`)."""
PROVENANCE = {k: TEXT for k in ("hopper_fw", "numpy", "scipy", "python", "profile_sha256")}
PLANNER_RECORD = {
    "parametrization": {"basis": TEXT, "segments": (WHOLE, None), "degree": WHOLE,
                        "smooth_ends": BOOL},
    "pso": {"particles": WHOLE, "iterations": WHOLE, "c1": NUMBER, "c2": NUMBER,
            "inertia": [NUMBER], "bounds": [NUMBER], "velocity_clamp": (NUMBER, None),
            "vmax": (NUMBER, None), "seed": WHOLE},
    "penalty": NUMBER,
    "swarm_best_cost": NUMBER,
    "swarm_history": {"iterations": [WHOLE], "best_cost": [NUMBER]},
    "evaluations": WHOLE,
    "refine_iterations": WHOLE,
    "batch": {k: WHOLE for k in ("seeds", "continued", "fallbacks", "local_solves")},
    "robust": {"inertia_ratio": NUMBER, "upper_leg_length": NUMBER, "relative": [TEXT],
               "mode": TEXT, "tolerance": (NUMBER, None), "weight": (NUMBER, None)},
}  # fmt: skip
"""The planner's record of how it planned (read by no stage: each field checked only)."""
RESULT_RECORD = {
    "peak_rate": {"psi": NUMBER, "l": NUMBER},
    "l_range": [NUMBER],
    "message": TEXT,
    "local_optima": [NUMBER],
    "sensitivity": SENSITIVITY_RECORD,
}
"""A single plan's figures beyond energy, final state and terminal error (checked only)."""
ROBUST_RECORD = {
    "box": {"inertia_ratio": NUMBER, "upper_leg_length": NUMBER},
    "mode": TEXT,
    "tolerance": (NUMBER, None),
    "weight": (NUMBER, None),
    "first_order_miss": NUMBER,
    "corners": [[NUMBER]],
    "corner_miss": [NUMBER],
    "worst_corner_miss": NUMBER,
    "nominal_energy": NUMBER,
    "energy_ratio": NUMBER,
}
"""A robust plan's ``result.robust`` (:class:`~.robust.Robust`; checked only): every key
required, the mode one of the two, four corners."""
ROBUST_ENTRY = ("first_order_miss", "worst_corner_miss", "energy_ratio")
"""What a library entry records of its robust plan."""


def _check_robust(value, key: str, fields) -> None:
    """A robust record at ``key``: ``fields`` (keys of :data:`ROBUST_RECORD`) all there
    with their shapes; where recorded, the mode one of the two and four corners."""
    shape = {k: ROBUST_RECORD[k] for k in fields}
    shaped(key, value, shape)
    for name in fields:
        if name not in value:
            raise InputError("missing (required in a robust record)", f"{key}.{name}")
    if "mode" in value:
        choice(f"{key}.mode", value["mode"], ("tolerance", "weight"))
    for name in ("corners", "corner_miss"):
        if name in value and len(value[name]) != 4:
            raise InputError(
                f"expected the box's 4 corners, got {len(value[name])}", f"{key}.{name}"
            )


def _number(doc: dict, path: str, low: float = -math.inf, high: float = math.inf) -> float:
    return real(path, at(doc, path), low, high)


def _made(path: str, make):
    """``make()`` (a model dataclass), its InputError naming the key below ``path`` (the
    limits' range by its own key)."""
    return keyed(path, make, {"l_range": "limits.l_range"})


def _state(doc: dict, path: str) -> State:
    values = [_number(doc, f"{path}.{k}") for k in STATE_NAMES]
    return _made(path, lambda: State(*values))


def _maneuver(doc: dict, path: str, robot: Robot, limits: Limits) -> Maneuver:
    """The maneuver whose duration, start and goal are at ``path`` (a prefix ending in a
    dot, or empty for the top level)."""
    duration = _number(doc, f"{path}duration")
    start, goal = _state(doc, f"{path}start"), _state(doc, f"{path}goal")
    return _made(path.rstrip("."), lambda: Maneuver(robot, duration, start, goal, limits))


def _poly(doc: dict, axis: str, smooth: bool) -> tuple[float, ...]:
    path = f"controls.{axis}.poly_tau"
    coef = items(path, at(doc, path), 3, MAX_COEFFICIENTS)
    c = np.array([real(f"{path}[{i}]", v) for i, v in enumerate(coef)], dtype=float)
    checks = [("u(0)", c[0]), ("u(T)", horner(c, 1.0)), ("u(T) (sum)", math.fsum(c))]
    if smooth:
        d = c[1:] * np.arange(1, len(c))
        checks += [("du/dt(0)", c[1]), ("du/dt(T)", math.fsum(d))]
    for what, value in checks:
        if value != 0.0:
            raise InputError(f"{what} = {float(value)!r}, not exactly zero", path)
    controls = at(doc, f"controls.{axis}")
    if "unit" in controls and controls["unit"] != VELOCITY_UNIT[axis]:
        raise InputError(f"expected {VELOCITY_UNIT[axis]!r}", f"controls.{axis}.unit")
    if "degree" in controls and controls["degree"] != len(c) - 1:
        raise InputError(f"expected {len(c) - 1}, the poly_tau's", f"controls.{axis}.degree")
    return tuple(float(v) for v in c)


def loads_plan(text: str, source: str = "<plan>") -> PlanSet:
    """Parses and validates a plan file's text, either format (the parsed ``format`` field
    decides): the document as a whole (:func:`~hopper_fw.fileio.signed_document`: nesting,
    numbers in float range, one-line texts, the checksum), then every field, each named by
    its key where it is wrong; raises :class:`PlanFileError` (exit 2)."""
    doc = parse_json(text, source, PlanFileError, "plan file")
    tag = signed_document(doc, source, PlanFileError, "plan file", _READERS)
    try:
        plan = _READERS[tag](doc)
        shaped("planner", at(doc, "planner"), PLANNER_RECORD)
        return plan
    except InputError as exc:
        raise PlanFileError(f"{source}: {exc}") from None
    except (TypeError, ValueError, OverflowError, KeyError, AttributeError, IndexError) as exc:
        # a field no check above reaches: still one line (and a bug to fix in the checks)
        raise PlanFileError(f"{source}: malformed field ({type(exc).__name__}: {exc})") from None


def _name(doc: dict) -> str:
    return c_name("name", at(doc, "name"))


def _robot(doc: dict) -> Robot:
    values = [_number(doc, f"model.{k}") for k in ("body_inertia", "leg_mass", "upper_leg_length")]
    return _made("model", lambda: Robot(*values))


def _limits(doc: dict) -> Limits:
    lim = {} if doc.get("limits") is None else record("limits", doc["limits"])
    rates = [
        None if lim.get(k) is None else real(f"limits.{k}", lim[k]) for k in ("psi_rate", "l_rate")
    ]
    span = lim.get("l_range")
    if span is not None:
        items("limits.l_range", span, 2, 2)
        span = tuple(real(f"limits.l_range[{i}]", v) for i, v in enumerate(span))
    return _made("limits", lambda: Limits(*rates, span))


def _smooth(doc: dict) -> bool:
    return boolean("smooth_ends", at(doc, "smooth_ends"))


def _method(doc: dict) -> str:
    from hopper_fw.planner.config import METHODS  # no numerics: the reader stays light

    return choice("planner.method", at(doc, "planner.method"), METHODS)


def _provenance(doc: dict) -> dict:
    """What made the plan (versions, the profile's hash), where recorded."""
    return dict(shaped("provenance", doc.get("provenance"), (PROVENANCE, None)) or {})


def _robust_box(doc: dict) -> dict | None:
    """``planner.robust`` (its shape: :data:`PLANNER_RECORD`), None where not recorded."""
    return shaped("planner.robust", record("planner", at(doc, "planner")).get("robust"),
                  (PLANNER_RECORD["robust"], None))  # fmt: skip


def _single(doc: dict) -> PlanSet:
    """A ``hopper-plan/1`` document: the set of one maneuver."""
    name, robot = _name(doc), _robot(doc)
    smooth, limits = _smooth(doc), _limits(doc)
    maneuver = _maneuver(doc, "", robot, limits)
    polys = (_poly(doc, "psi", smooth), _poly(doc, "l", smooth))
    entry = PlanEntry(
        0,
        maneuver,
        *polys,
        _number(doc, "result.energy", 0.0),
        _number(doc, "result.terminal_error", 0.0),
    )
    _state(doc, "result.final")
    shaped("result", at(doc, "result"), RESULT_RECORD)
    if "robust" in doc["result"]:
        _check_robust(doc["result"]["robust"], "result.robust", tuple(ROBUST_RECORD))
    return PlanSet(
        FORMAT, name, "", maneuver, smooth, _method(doc), None, (entry,), (),
        doc["checksum"], _provenance(doc), (), _robust_box(doc),
    )  # fmt: skip


def _grid(doc: dict, base: Maneuver) -> LibrarySpec:
    """The grid section: its axes (each end a valid value of the base maneuver), the gap
    policy and the storage, the count and the order as recorded."""
    axes = []
    for i, a in enumerate(items("grid.axes", at(doc, "grid.axes"), 1, len(GRID_KEYS))):
        where = f"grid.axes[{i}]"
        record(where, a)
        key = choice(f"{where}.key", at(a, "key", where), GRID_KEYS)
        ends = [real(f"{where}.{k}", at(a, k, where)) for k in ("start", "stop")]
        for end, value in zip(("start", "stop"), ends, strict=True):
            bad = _end_problem(base, key, value)
            if bad:
                raise InputError(bad, f"{where}.{end}")
        steps = whole(f"{where}.steps", at(a, "steps", where), 2, MAX_POINTS)
        axes.append(_made(where, partial(GridAxis, key, *ends, steps)))
    gaps = "allow" if boolean("gaps_allowed", at(doc, "gaps_allowed")) else "refuse"
    storage = choice("storage", at(doc, "storage"), STORAGES)
    try:
        spec = LibrarySpec(tuple(axes), gaps, storage)
    except InputError as exc:  # each key once, and not too many points
        raise InputError(exc.detail, "grid.axes") from None
    if whole("grid.count", at(doc, "grid.count"), 1) != spec.count:
        raise InputError(f"{doc['grid']['count']}, but the axes make {spec.count}", "grid.count")
    if "order" in doc["grid"]:
        one_line("grid.order", doc["grid"]["order"])
    return spec


def _end_problem(base: Maneuver, key: str, value: float) -> str | None:
    """Why ``value`` cannot end the grid axis ``key`` over ``base`` (the range of the field
    it sets), None when it can.  Every grid value lies between the ends: checked first, a
    span no float holds (-1e308 to 1e308) is never computed."""
    try:
        if key == "duration":
            replace(base, duration=value)
        else:
            which, name = key.split(".")
            replace(base, **{which: replace(getattr(base, which), **{name: value})})
    except InputError as exc:
        return exc.detail
    return None


def _library(doc: dict) -> PlanSet:
    """A ``hopper-library-plan/1`` document: the grid's maneuvers and gaps."""
    name, robot, limits = _name(doc), _robot(doc), _limits(doc)
    description = comment_text("description", doc.get("description", ""))
    base = _maneuver(doc, "base.", robot, limits)
    spec = _grid(doc, base)
    smooth = _smooth(doc)
    raw = items("maneuvers", at(doc, "maneuvers"), spec.count, spec.count)
    listed = items("unreachable", at(doc, "unreachable"), 0, spec.count)
    gaps = tuple(_gap(g, i, spec) for i, g in enumerate(listed))
    empty = [k for k, e in enumerate(raw) if e is None]
    if [g.index for g in gaps] != empty:
        raise PlanFileError(
            "unreachable: expected one record per empty entry, in index order"
            f" ({len(empty)} empty, {len(gaps)} listed)"
        )
    if gaps and spec.gaps != "allow":
        raise PlanFileError(f"{len(gaps)} unreachable points, and gaps are not allowed")
    entries = [None if e is None else _entry(e, k, spec, base, smooth) for k, e in enumerate(raw)]
    regions = items("gap_regions", doc.get("gap_regions", []))  # an older plan has none
    regions = tuple(_region(r, i, gaps) for i, r in enumerate(regions))
    seen = [k for r in regions for k in r.indices]
    if len(seen) != len(set(seen)):
        raise PlanFileError("gap_regions: a gap in two regions")
    return PlanSet(
        LIBRARY_FORMAT, name, description, base, smooth, _method(doc), spec, tuple(entries),
        gaps, doc["checksum"], _provenance(doc), regions, _robust_box(doc),
    )  # fmt: skip


def _region(r, i: int, gaps: tuple[Gap, ...]) -> GapRegion:
    """Region record i, checked against the gaps it names (each an unreachable gap)."""
    where = f"gap_regions[{i}]"
    record(where, r)
    unreachable = {g.index for g in gaps if g.kind in (None, UNREACHABLE)}
    points = items(f"{where}.points", at(r, "points", where), 1)
    points = tuple(whole(f"{where}.points[{j}]", k, 0) for j, k in enumerate(points))
    if list(points) != sorted(set(points)) or not set(points) <= unreachable:
        raise InputError("expected unreachable gaps' indices, ascending", f"{where}.points")
    closest = items(f"{where}.closest", at(r, "closest", where), 2, 2)
    lo, hi = (real(f"{where}.closest[{j}]", v, 0.0) for j, v in enumerate(closest))
    if not lo <= hi:
        raise InputError(f"expected [least, largest], got [{lo!r}, {hi!r}]", f"{where}.closest")
    binding = _limit_names(f"{where}.binding", at(r, "binding", where))
    nearest = at(r, "nearest", where)
    if type(nearest) is not int or nearest not in points:
        raise InputError(f"expected one of its points, got {shown(nearest)}", f"{where}.nearest")
    reach = at(r, "reach", where)
    reach = None if reach is None else _reach(reach, f"{where}.reach")
    if "summary" in r:
        one_line(f"{where}.summary", r["summary"])
    return GapRegion(points, (lo, hi), binding, nearest, reach)


def _reach(reach, where: str) -> Reach:
    """A region's record of what would reach its nearest point."""
    record(where, reach)
    changes = []
    for j, c in enumerate(items(f"{where}.changes", at(reach, "changes", where))):
        pair = items(f"{where}.changes[{j}]", c, 2, 2)
        what = choice(f"{where}.changes[{j}][0]", pair[0], REACH_CHANGES)
        changes.append((what, real(f"{where}.changes[{j}][1]", pair[1])))
    searched = items(f"{where}.searched", at(reach, "searched", where))
    searched = [choice(f"{where}.searched[{j}]", v, REACH_CHANGES) for j, v in enumerate(searched)]
    looser = real(f"{where}.looser", at(reach, "looser", where), 1.0)
    return Reach(tuple(changes), tuple(searched), looser)


def _limit_names(key: str, value) -> tuple[str, ...]:
    """A list of distinct limit names (:data:`~.result.LIMIT_NAMES`)."""
    names = tuple(choice(f"{key}[{j}]", b, LIMIT_NAMES) for j, b in enumerate(items(key, value)))
    if len(set(names)) != len(names):
        raise InputError("a limit named twice", key)
    return names


def _gap(g, i: int, spec: LibrarySpec) -> Gap:
    """Gap record i: a grid point's index, its values as the grid has them, the reason
    (one line), the kind, the binding limits and the closest distance where recorded."""
    where = f"unreachable[{i}]"
    record(where, g)
    index = whole(f"{where}.index", at(g, "index", where), 0, spec.count - 1)
    kind = g.get("kind")  # optional: a library plan may not record it
    if kind is not None:
        choice(f"{where}.kind", kind, KINDS)
    point = record(f"{where}.point", at(g, "point", where))
    given = {k: real(f"{where}.point.{k}", v) for k, v in point.items()}
    if given != spec.point(index):
        raise InputError(f"not grid point {index}'s values", f"{where}.point")
    reason = one_line(f"{where}.reason", at(g, "reason", where))
    binding = _limit_names(f"{where}.binding", g.get("binding", []))
    closest = g.get("closest")
    if closest is not None:
        closest = real(f"{where}.closest", closest, 0.0)
    return Gap(index, spec.point(index), reason, kind, binding, closest)


def _entry(e, k: int, spec: LibrarySpec, base: Maneuver, smooth: bool) -> PlanEntry:
    where = f"maneuvers[{k}]"
    record(where, e)
    if e.get("index") != k or type(e.get("index")) is not int:
        raise InputError(f"expected the entry of grid point {k}", f"{where}.index")
    m = spec.maneuver(base, k)
    try:
        given = (_number(e, "duration"), _state(e, "start"), _state(e, "goal"))
        if given != (m.duration, m.start, m.goal):
            raise InputError(f"not grid point {k}'s maneuver", "goal")
        polys = [_poly(e, axis, smooth) for axis in AXES]
        energy = _number(e, "energy", 0.0)
        terminal = _number(e, "terminal_error", 0.0)
        if "source" in e:
            one_line("source", e["source"])
        shaped("sensitivity", e.get("sensitivity", {}), SENSITIVITY_RECORD)
        if "robust" in e:
            _check_robust(e["robust"], "robust", ROBUST_ENTRY)
    except InputError as exc:
        raise InputError(exc.detail, f"{where}.{exc.key}") from None
    return PlanEntry(k, m, *polys, energy, terminal)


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
