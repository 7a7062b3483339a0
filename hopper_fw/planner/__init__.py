"""Stage 1: plan minimum-energy, zero-boundary velocity profiles (PSO + exact refinement)."""

from hopper_fw.planner.basis import Parametrization, ZeroEndBasis
from hopper_fw.planner.plan import PlannerConfig, PlanResult, plan, plan_many
from hopper_fw.planner.planfile import PlanFile, dumps_plan, loads_plan, read_plan
from hopper_fw.planner.pso import PSOOptions
from hopper_fw.planner.refine import RefineOptions
from hopper_fw.planner.result import SolverResult
from hopper_fw.planner.trajectory import Trajectory

__all__ = [
    "Parametrization", "ZeroEndBasis", "PlannerConfig", "PlanResult", "plan", "plan_many",
    "PlanFile", "dumps_plan", "loads_plan", "read_plan", "PSOOptions", "RefineOptions",
    "SolverResult", "Trajectory", "plan_profile",
]


def plan_profile(profile, progress=None) -> tuple[PlanResult, str]:
    """Plans a loaded :class:`~hopper_fw.profile.Profile`; returns the result and the plan text."""
    result = plan(profile.maneuver, profile.planner, progress)
    return result, dumps_plan(result, profile.name, profile.sha256)
