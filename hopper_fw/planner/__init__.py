"""Stage 1: plan minimum-energy, zero-boundary velocity profiles (PSO + exact refinement).

Names are imported on use (scipy is heavy and only the planning needs it).
"""

from hopper_fw._lazy import lazy_getattr

__all__ = [
    "Parametrization",
    "ZeroEndBasis",
    "PlannerConfig",
    "PlanResult",
    "plan",
    "plan_many",
    "PlanFile",
    "dumps_plan",
    "loads_plan",
    "read_plan",
    "PSOOptions",
    "RefineOptions",
    "SolverResult",
    "Trajectory",
    "plan_profile",
]

_WHERE = {
    "Parametrization": "config",
    "ZeroEndBasis": "basis",
    "PlannerConfig": "config",
    "PlanResult": "solve",
    "plan": "solve",
    "plan_many": "solve",
    "PlanFile": "planfile",
    "dumps_plan": "planfile",
    "loads_plan": "planfile",
    "read_plan": "planfile",
    "PSOOptions": "config",
    "RefineOptions": "config",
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
