"""Writing the library plan file (``hopper-library-plan/1``, JSON): a planned maneuver grid
(:mod:`hopper_fw.planner.planfile` reads it, as it reads every plan file).

It holds the base
maneuver, the grid (``library`` section of the profile), one entry per grid
point in index order (row-major, the first axis slowest) with the controls as
in a plan file (``controls.<axis>.poly_tau``, SI, ascending in tau = t / T,
``repr``-exact floats, both ends exactly zero), and the points that could not be
reached with the planner's reason.  A ``checksum`` guards the content.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.errors import PlanningError
from hopper_fw.fileio import content_checksum
from hopper_fw.library import LibrarySpec
from hopper_fw.model import Maneuver
from hopper_fw.planner.planfile import LIBRARY_FORMAT, Gap, provenance
from hopper_fw.planner.result import CONTINUED

if TYPE_CHECKING:
    from hopper_fw.planner.batch import BatchStats
    from hopper_fw.planner.config import PlannerConfig
    from hopper_fw.planner.solve import PlanResult

_SOURCE = {CONTINUED: "continuation from grid neighbours"}
"""An entry's "source" by how its plan was made (:class:`~.result.Origin`); else the swarm's."""


def gaps_of(results) -> list[Gap]:
    """The gaps of a planned grid, in index order: ``results[k]`` is a PlanResult or the
    PlanningError whose ``failure`` records grid point k (index, values, kind, message)."""
    failures = [r.failure for r in results if isinstance(r, PlanningError)]
    return [Gap(f.index, dict(f.point), f.message, f.kind) for f in failures]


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
