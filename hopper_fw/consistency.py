"""Does a plan file or build manifest belong to this profile?  Compared field by field.

The stages meet through their files, and a file outlives the profile it was made
from: a profile edited since (other inertia, another goal, other LSBs) under the
same name must not be combined with the old plan or build.  Each function returns
the first field that differs, with both values, or None; the caller refuses on it.
Both sides are read through attributes (a plan set, a manifest, a profile), so that no
stage's internals are imported.
"""

from __future__ import annotations

from hopper_fw.axes import AXES


def _maneuver_fields(m) -> dict[str, object]:
    """A maneuver's fields as a file records them: robot, duration, start, goal, limits."""
    return {
        "robot": m.robot.as_dict(),
        "duration": m.duration,
        "start": m.start.as_dict(),
        "goal": m.goal.as_dict(),
        "limits": m.limits.as_dict(),
    }


def _grid_fields(axes) -> dict[str, dict]:
    return {
        str(i): {"key": a.key, "start": a.start, "stop": a.stop, "steps": a.steps}
        for i, a in enumerate(axes)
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


def kind_mismatch(plan, profile, path: str) -> str | None:
    """Why ``plan`` (one maneuver or a library) does not go with the profile at ``path``
    (the other kind), or None."""
    if plan.grid is not None and profile.library is None:
        return f"a library plan, but {path} has no library section"
    if plan.grid is None and profile.library is not None:
        return f"a single plan, but {path} is a library profile"
    return None


def plan_mismatch(plan, profile) -> str | None:
    """The first field in which ``plan`` (a :class:`~hopper_fw.planner.planfile.PlanSet`)
    was not made from ``profile``: name, base maneuver, smoothness and, for a library, the
    grid, the gap policy and the storage; a robust plan's box."""
    robust = profile.planner.robust
    mine = {
        "name": profile.name,
        **_maneuver_fields(profile.maneuver),
        "smooth_ends": profile.planner.parametrization.smooth_ends,
        "robust": None if robust is None else robust.as_dict(),
    }
    theirs = {
        "name": plan.name,
        **_maneuver_fields(plan.base),
        "smooth_ends": plan.smooth_ends,
        "robust": plan.robust,
    }
    if plan.grid is not None and profile.library is not None:
        for side, spec in ((mine, profile.library), (theirs, plan.grid)):
            side["grid"] = _grid_fields(spec.axes)
            side["gaps_allowed"] = spec.gaps == "allow"
            side["storage"] = spec.storage
    return _first_difference(mine, theirs)


def manifest_mismatch(manifest, profile) -> str | None:
    """The first field in which ``manifest`` (a
    :class:`~hopper_fw.compiler.manifest.BuildManifest`) was not made from ``profile``:
    name, base maneuver, rate, each axis' type and (unless ``lsb: auto``) LSB, and a
    library's grid; a robust build's box (where the build or the profile has one)."""
    if manifest.is_library and profile.library is None:
        return "library: the build is a maneuver library, the profile has no library section"
    base, fw = manifest.base, profile.firmware
    theirs = {
        "name": manifest.name,
        "robot": manifest.robot.as_dict(),
        "duration": base.duration,
        "start": base.start.as_dict(),
        "goal": base.goal.as_dict(),
        "limits": manifest.limits.as_dict(),
        "firmware": {
            "rate_hz": manifest.rate_hz,
            **{a: {"type": manifest.axes[a].type, "lsb": manifest.axes[a].lsb} for a in AXES},
        },
    }
    mine = {
        "name": profile.name,
        **_maneuver_fields(profile.maneuver),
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
    if manifest.is_library:
        mine["grid"] = _grid_fields(profile.library.axes)
        theirs["grid"] = _grid_fields(manifest.grid)
    if manifest.robust is not None or profile.planner.robust is not None:
        # a build that records its box (or a profile that asks for one): the same box
        robust = profile.planner.robust
        mine["robust"] = None if robust is None else robust.as_dict()
        theirs["robust"] = manifest.robust
    return _first_difference(mine, theirs)
