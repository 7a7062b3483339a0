"""Does a plan file or build manifest belong to this profile?  Compared field by field.

The stages meet through their files, and a file outlives the profile it was made
from: a profile edited since (other inertia, another goal, other LSBs) under the
same name must not be combined with the old plan or build.  Each function returns
the first field that differs, with both values, or None; the CLI refuses on it.
Duck-typed on the plan file's and manifest's documents, so that no stage is imported.
"""

from __future__ import annotations

from hopper_fw.axes import AXES


def _maneuver_fields(profile) -> dict[str, object]:
    m = profile.maneuver
    return {
        "robot": m.robot.as_dict(),
        "duration": m.duration,
        "start": m.start.as_dict(),
        "goal": m.goal.as_dict(),
        "limits": m.limits.as_dict(),
    }


def _document_fields(doc: dict) -> dict[str, object]:
    """The same fields as recorded in a plan file's or manifest's document."""
    return {
        "name": doc.get("name"),
        "robot": doc.get("model"),
        **{k: doc.get(k) for k in ("duration", "start", "goal", "limits")},
    }


def _first_difference(mine: dict, theirs: dict, where: str = "") -> str | None:
    for key, value in mine.items():
        other = theirs.get(key) if isinstance(theirs, dict) else None
        path = f"{where}{key}"
        if isinstance(value, dict):
            found = _first_difference(value, other if isinstance(other, dict) else {}, path + ".")
            if found:
                return found
        elif value != other:
            return f"{path}: profile {value!r}, file {other!r}"
    return None


def plan_mismatch(plan, profile) -> str | None:
    """The first field in which ``plan`` (a PlanFile) was not made from ``profile``."""
    doc = plan.document
    theirs = {**_document_fields(doc), "smooth_ends": doc.get("smooth_ends")}
    mine = {
        "name": profile.name,
        **_maneuver_fields(profile),
        "smooth_ends": profile.planner.parametrization.smooth_ends,
    }
    return _first_difference(mine, theirs)


def manifest_mismatch(manifest, profile) -> str | None:
    """The first field in which ``manifest`` (a build) was not made from ``profile``:
    name, maneuver, rate and each axis' type and (unless ``lsb: auto``) LSB."""
    doc = manifest.document
    theirs = {
        **_document_fields(doc),
        "firmware": {
            "rate_hz": doc.get("rate_hz"),
            **{a: {"type": manifest.axes[a].type, "lsb": manifest.axes[a].lsb} for a in AXES},
        },
    }
    fw = profile.firmware
    if "grid" in doc:  # a library build: its grid too
        theirs["grid"] = {
            str(i): {
                "key": g.get("key"),
                "start": g.get("from"),
                "stop": g.get("to"),
                "steps": g.get("steps"),
            }
            for i, g in enumerate(doc["grid"])
        }
    mine = {
        "name": profile.name,
        **_maneuver_fields(profile),
        "firmware": {
            "rate_hz": fw.rate_hz,
            **{
                a: {
                    "type": fw.axis(a).type,
                    "lsb": fw.axis(a).lsb if fw.axis(a).lsb is not None else manifest.axes[a].lsb,
                }
                for a in AXES
            },
        },
    }
    if "grid" in doc:
        if profile.library is None:
            return "library: the build is a maneuver library, the profile has no library section"
        mine["grid"] = {str(i): g for i, g in enumerate(_grid_fields(profile.library))}
    return _first_difference(mine, theirs)


def _grid_fields(spec) -> list[dict]:
    return [{"key": a.key, "start": a.start, "stop": a.stop, "steps": a.steps} for a in spec.axes]


def library_mismatch(doc: dict, profile) -> str | None:
    """The first field in which a library plan's document was not made from ``profile``:
    name, base maneuver, smoothness, the grid and the gap policy."""
    mine = {
        "name": profile.name,
        **_maneuver_fields(profile),
        "smooth_ends": profile.planner.parametrization.smooth_ends,
        "grid": {str(i): g for i, g in enumerate(_grid_fields(profile.library))},
        "gaps_allowed": profile.library.gaps == "allow",
        "storage": profile.library.storage,
    }
    base = doc.get("base") or {}
    theirs = {
        "name": doc.get("name"),
        "robot": doc.get("model"),
        "duration": base.get("duration"),
        "start": base.get("start"),
        "goal": base.get("goal"),
        "limits": doc.get("limits"),
        "smooth_ends": doc.get("smooth_ends"),
        "grid": {str(i): g for i, g in enumerate((doc.get("grid") or {}).get("axes") or [])},
        "gaps_allowed": doc.get("gaps_allowed"),
        "storage": doc.get("storage"),
    }
    return _first_difference(mine, theirs)
