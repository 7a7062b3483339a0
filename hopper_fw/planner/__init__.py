"""Stage 1: plan minimum-energy, zero-boundary velocity profiles (PSO + exact refinement).

Names are imported on use (scipy is heavy and only the planning needs it).
"""

from hopper_fw._lazy import lazy_getattr

__all__ = [
    "Parametrization",
    "ZeroEndBasis",
    "PlannerConfig",
    "PlanResult",
    "Failure",
    "Origin",
    "plan",
    "plan_many",
    "PlanSet",
    "dumps_plan",
    "loads_plan",
    "read_plan",
    "PSOOptions",
    "RefineOptions",
    "RobustOptions",
    "SolverResult",
    "Trajectory",
    "plan_profile",
]

_WHERE = {
    "Parametrization": "config",
    "ZeroEndBasis": "basis",
    "PlannerConfig": "config",
    "PlanResult": "result",
    "Failure": "result",
    "Origin": "result",
    "plan": "solve",
    "plan_many": "solve",
    "PlanSet": "planfile",
    "dumps_plan": "planfile",
    "loads_plan": "planfile",
    "read_plan": "planfile",
    "PSOOptions": "config",
    "RefineOptions": "config",
    "RobustOptions": "config",
    "SolverResult": "result",
    "Trajectory": "trajectory",
}

__getattr__ = lazy_getattr(__name__, _WHERE)


def plan_profile(profile, progress=None):
    """Plans a loaded :class:`~hopper_fw.profile.Profile`; returns the result and the plan text."""
    from hopper_fw.planner.planfile import dumps_plan
    from hopper_fw.planner.solve import plan

    result = plan(profile.maneuver, profile.planner, progress)
    return result, dumps_plan(result, profile.name, profile.sha256)


def plan_library_point(profile, index: int, progress=None):
    """Grid point ``index`` of a library profile planned alone, as a single plan and with
    the full evidence of a failure (what would reach an unreachable goal included); the
    PlanResult, or PlanningError whose failure records the point's index and values."""
    from dataclasses import replace

    from hopper_fw.errors import InputError, PlanningError
    from hopper_fw.planner.solve import plan

    spec = profile.library
    if spec is None:
        raise InputError(f"{profile.name}: --explain takes a library profile (one with a grid)")
    if not 0 <= index < spec.count:
        raise InputError(
            f"{profile.name}: --explain {index}: the grid has points 0 to {spec.count - 1}"
        )
    try:
        return plan(spec.maneuver(profile.maneuver, index), profile.planner, progress)
    except PlanningError as exc:
        raise replace(exc.failure, index=index, point=spec.point(index)).error() from None


def plan_library_profile(profile, progress=None):
    """Plans a library profile's grid in one batch; returns (results, stats, library plan
    text), ``results[k]`` grid point k's PlanResult or PlanningError (``.failure``: the
    typed record, with the point's index and values)."""
    from hopper_fw.planner.batch import plan_grid
    from hopper_fw.planner.planfile import dumps_library, library_document

    spec = profile.library
    results, stats = plan_grid(
        spec.maneuvers(profile.maneuver),
        spec.shape,
        profile.planner,
        progress=progress,
        point=spec.point,
    )
    doc = library_document(
        profile.name,
        profile.description,
        profile.maneuver,
        spec,
        profile.planner,
        results,
        stats,
        profile.sha256,
    )
    return results, stats, dumps_library(doc)
