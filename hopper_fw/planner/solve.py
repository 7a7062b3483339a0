"""The planner's orchestration: a plan flows swarm -> refinement starts -> refine -> finish.

:func:`plan` plans one maneuver, :func:`plan_many` K maneuvers with one vectorised swarm
of shape (K, particles, D), :func:`continue_from` a maneuver from known optima (a
library's grid neighbours, :mod:`.batch`).  Each step calls down and returns: the swarm
(:mod:`.pso`), the refinement (:mod:`.refine`), the evidence of a failure
(:mod:`.evidence`), the emitted polynomials (:mod:`.emit`).  A plan is a
:class:`~.result.PlanResult` whose trajectory has zero ends exactly; a maneuver that
cannot be planned is a :class:`~.result.Failure`, raised as the
:class:`~hopper_fw.errors.PlanningError` that carries it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from hopper_fw.errors import PlanningError
from hopper_fw.model import Maneuver
from hopper_fw.planner.config import Parametrization, PlannerConfig, RefineOptions
from hopper_fw.planner.emit import trajectory_of
from hopper_fw.planner.evidence import (
    missed,
    not_accepted,
    robust_failed,
    unreachable,
    violation,
)
from hopper_fw.planner.feasibility import ClosestSolver, closest
from hopper_fw.planner.objective import PenaltyObjective
from hopper_fw.planner.physics import FastPath
from hopper_fw.planner.pso import SwarmState, minimize_pso
from hopper_fw.planner.refine import Refiner
from hopper_fw.planner.result import CONTINUED, Failure, Origin, PlanResult, SolverResult
from hopper_fw.planner.robust import record, robust_solve

LIMITED_STARTS = 4
"""Multiple of ``refine.starts`` tried on the grid for a limited plan."""
CLOSEST_POOL = 6
"""Points the feasibility problem is solved from (besides standing still): the ends of the
refinement's solves that missed the goal, then its first starts (the swarm's best first)."""
GOAL_TOLERANCE = 1e-9
"""Largest |q(T) - qf| (rad, m) a refined plan may have, checked on its final polynomials."""

Progress = Callable[[float, str], None]
"""progress(fraction done in [0, 1], stage name)."""


_blas_held = False
"""Whether a :func:`one_blas_thread` context is open."""


@contextmanager
def one_blas_thread():
    """A context with one BLAS thread; inside another one it does nothing, so that a
    batch sets the limit once (setting it costs about 1 ms, and setting it again
    between the plans of a batch was seen to change the rounding of the BLAS calls
    after it).  The planner's linear algebra is small (SLSQP's LAPACK subproblem on
    <= a few hundred rows, the swarm's matrices): there BLAS threads only cost, and on
    a 2-core machine under load OpenBLAS's two threads made a limited plan 2-3x
    slower (touchdown_prep 1.9 s against 0.8 s, in one process)."""
    global _blas_held
    if _blas_held:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        _blas_held = True
        try:
            yield
        finally:
            _blas_held = False


def plan(
    maneuver: Maneuver, config: PlannerConfig | None = None, progress: Progress | None = None
) -> PlanResult:
    """Plans one maneuver; raises :class:`PlanningError` (``.failure``: the typed record)
    when the goal is unreachable or no plan passes the checks."""
    config = config or PlannerConfig()
    with one_blas_thread():
        swarm, state, rng = _swarm(maneuver, config, progress)
        if progress and config.method == "refined":
            progress(1.0, "refine")
        out = _after_swarm(maneuver, config, swarm, state, rng)
    if isinstance(out, Failure):
        raise out.error()
    return out


def plan_many(
    maneuvers: Sequence[Maneuver],
    config: PlannerConfig | None = None,
    progress: Progress | None = None,
    gaps: bool = False,
    explain: bool = True,
) -> list[PlanResult | PlanningError]:
    """Plans K maneuvers with one vectorised swarm of shape (K, particles, D), then
    refines each from its own swarm.

    A maneuver that cannot be planned raises the :class:`PlanningError` of its
    :class:`~.result.Failure` (``index``: its position); with ``gaps`` that error takes
    its place in the list instead and the others are planned (a library lists its
    unreachable points).  Without ``gaps`` every entry is a PlanResult.  ``explain``: an
    unreachable goal's evidence includes what would reach it (a search of several
    feasibility solves; a library does it once per gap region instead).
    """
    maneuvers = list(maneuvers)
    if not maneuvers:
        return []
    config = config or PlannerConfig()
    results: list[PlanResult | PlanningError] = []
    with one_blas_thread():
        swarm, state, rng = _swarm(maneuvers, config, progress)
        for k, maneuver in enumerate(maneuvers):
            out = _after_swarm(maneuver, config, _member(swarm, k), _member(state, k), rng, explain)
            if isinstance(out, Failure):
                out = replace(out, index=k).error()
                if not gaps:
                    raise out
            results.append(out)
            if progress:
                progress((k + 1) / len(maneuvers), "refine")
    return results


def continue_from(
    maneuver: Maneuver, config: PlannerConfig, starts: list[np.ndarray], neighbours: Sequence[int]
) -> PlanResult | None:
    """The refined plan of one exact local solve from each warm start (the optima of the
    grid points ``neighbours``, coefficients of shape (2 size,)), the lowest energy
    accepted; None when none is accepted or the finished plan fails its checks."""
    with one_blas_thread():
        refiner = Refiner(config.parametrization.zero_end, maneuver, config.refine)
        refinement = refiner.warm(starts)
        if refinement is None:
            return None
        origin = Origin(CONTINUED, tuple(neighbours))
        out = _finish(
            maneuver,
            config,
            refinement.x,
            None,
            refiner,
            refinement,
            (refinement.fun,),
            origin,
            tuple(starts),
        )
    return out if isinstance(out, PlanResult) else None


def reaches(maneuver: Maneuver, config: PlannerConfig, z0: np.ndarray) -> bool:
    """Whether the feasibility problem's sampled relaxation, from ``z0`` (a neighbour's
    optimum, shape (2 size,)), gets within the goal tolerance: a cheap local test before
    warm solves, which spend their whole iteration budget on an unreachable goal.  False
    only says that this start does not reach it (:func:`settle` decides)."""
    with one_blas_thread():
        solver = ClosestSolver(Refiner(config.parametrization.zero_end, maneuver, config.refine))
        z, _, _ = solver.approximate(z0)
        return float(np.max(np.abs(solver.ref.residual(z)))) <= config.refine.tolerance


def settle(
    maneuver: Maneuver, config: PlannerConfig, starts: list[np.ndarray], neighbours: Sequence[int]
) -> PlanResult | Failure | None:
    """A library point its neighbours' optima did not reach: the closest point within the
    limits from ``starts`` (the neighbours' optima and closest points, shape (2 size,)
    each) and from standing still.  Out of reach: its certified unreachable failure,
    without the search of what would reach it (a library searches once per gap region).
    Within reach: the plan of warm solves from there, or None where none is accepted
    (then the point is planned alone)."""
    with one_blas_thread():
        refiner = Refiner(config.parametrization.zero_end, maneuver, config.refine)
        near = closest(refiner, starts[:CLOSEST_POOL])
        if near.residual > config.refine.tolerance:
            return unreachable(maneuver, config, refiner, near, explain=False)
        return continue_from(maneuver, config, [near.x, *starts], neighbours)


def _swarm(maneuvers, config: PlannerConfig, progress: Progress | None):
    """The paper's PSO on one maneuver, or on a list of K as one (K, particles, D) swarm:
    (SolverResult, SwarmState, the generator the refinement continues with)."""
    par = config.parametrization
    rng = np.random.default_rng(config.pso.seed)
    path = FastPath(par.zero_end, par.decode, nodes=config.nodes)
    objective = PenaltyObjective(path, maneuvers, config.penalty)
    batch = (len(maneuvers),) if isinstance(maneuvers, list) else ()
    swarm, state = minimize_pso(
        objective,
        2 * par.dim,
        config.pso,
        rng,
        batch=batch,
        callback=_swarm_progress(progress, config.pso.iterations),
    )
    return swarm, state, rng


def _member(batch: SolverResult | SwarmState, k: int):
    """Maneuver k's own swarm result or state, out of a batch of K."""
    if isinstance(batch, SwarmState):
        return SwarmState(*(getattr(batch, f)[k] for f in SwarmState.__dataclass_fields__))
    return replace(batch, x=batch.x[k], fun=float(batch.fun[k]), history=batch.history[:, k])


def _after_swarm(
    maneuver: Maneuver,
    config: PlannerConfig,
    swarm: SolverResult,
    state: SwarmState,
    rng: np.random.Generator,
    explain: bool = True,
) -> PlanResult | Failure:
    """The paper method's plan from the swarm's best, or the refined plan from its swarm
    (``explain``: see :func:`_refine`)."""
    par = config.parametrization
    if config.method == "paper":
        return _finish(maneuver, config, par.block_decode @ swarm.x, swarm)
    refiner = Refiner(par.zero_end, maneuver, config.refine)
    starts = _starts(par, state, swarm.x, config.refine, rng, maneuver.limits.any)
    refined = _refine(maneuver, config, refiner, starts, explain)
    if isinstance(refined, Failure):
        return refined
    refinement, optima = refined
    return _finish(maneuver, config, refinement.x, swarm, refiner, refinement, optima)


def _starts(
    par: Parametrization,
    state: SwarmState,
    best: np.ndarray,
    options: RefineOptions,
    rng: np.random.Generator,
    limited: bool = False,
) -> list[np.ndarray]:
    """Refinement starts: the swarm's best, the best distinct particles, then random draws
    at three scales; limited plans take LIMITED_STARTS times as many (their first phase,
    on the grid, is cheap, and limits make more local optima)."""
    count = options.starts * (LIMITED_STARTS if limited else 1)
    decode = par.block_decode
    order = np.argsort(state.best_cost)
    starts = [decode @ best]
    for i in order:
        z = decode @ state.best_position[i]
        if len(starts) >= max(1, options.starts // 2):
            break
        if all(np.max(np.abs(z - s)) > 1e-6 for s in starts):
            starts.append(z)
    scale = float(np.sqrt(np.mean(starts[0] ** 2))) or 0.1
    spread = (1.0, 0.3, 3.0)  # the swarm's scale, then smaller and larger (limits bend it)
    while len(starts) < count:
        starts.append(rng.normal(0.0, scale * spread[len(starts) % 3], starts[0].shape))
    return starts


def _refine(
    maneuver: Maneuver,
    config: PlannerConfig,
    refiner: Refiner,
    starts: list[np.ndarray],
    explain: bool = True,
) -> tuple[SolverResult, tuple[float, ...]] | Failure:
    """The best optimum from ``starts`` and the energies of the distinct local optima
    found, or the failure with its evidence (``explain``: with what would reach an
    unreachable goal)."""
    result, found, near = refiner.run(starts, lambda pool: closest(refiner, pool[:CLOSEST_POOL]))
    if not result.success:
        if near.residual <= config.refine.tolerance:
            return not_accepted(refiner, near, starts)
        return unreachable(maneuver, config, refiner, near, explain)
    optima: list[float] = []
    for energy, _ in found:
        if all(abs(energy - e) > 1e-7 * max(1.0, e) for e in optima):
            optima.append(energy)
    return result, tuple(optima)


def _finish(
    maneuver: Maneuver,
    config: PlannerConfig,
    z: np.ndarray,
    swarm: SolverResult | None,
    refiner: Refiner | None = None,
    refinement: SolverResult | None = None,
    optima: tuple[float, ...] = (),
    origin: Origin | None = None,
    warm: tuple[np.ndarray, ...] = (),
) -> PlanResult | Failure:
    """The plan of coefficients ``z``, shape (2 size,), emitted and checked: every limit
    exactly, and for the refined method the goal within GOAL_TOLERANCE.  With
    ``config.robust``, ``z`` is the nominal optimum the robust solve starts from (and
    ``warm`` the grid neighbours' robust optima it tries first, :mod:`.robust`)."""
    par = config.parametrization
    nominal = None
    if config.robust is not None and refiner is not None:
        nominal = refiner.energy(z)
        z, nit, nfev, reached = robust_solve(refiner, z, config.robust, warm)
        if z is None:
            return robust_failed(config.robust, reached)
        refinement = replace(refinement, x=z, nit=refinement.nit + nit, nfev=refinement.nfev + nfev)
    traj = trajectory_of(maneuver, par, z, refiner if config.method == "refined" else None)
    final = traj.final_state()
    bad = [b for b in traj.limit_excess(maneuver.limits) if b[2] > 0.0]
    if bad:
        name, tau, excess = max(bad, key=lambda b: b[2])
        refiner = refiner or Refiner(par.zero_end, maneuver, config.refine)
        return violation(config, refiner, z, name, tau * maneuver.duration, excess)
    residual = final - maneuver.goal.as_array()
    if config.method == "refined" and float(np.max(np.abs(residual))) > GOAL_TOLERANCE:
        return missed(residual)
    message = (
        refinement.message
        if refinement is not None
        else f"penalty PSO (mu = {config.penalty:g}); goal not enforced"
    )
    energy, origin = traj.energy(), origin or Origin()
    held = None if nominal is None else record(traj, maneuver, config.robust, nominal)
    return PlanResult(
        maneuver,
        config,
        traj,
        z,
        True,
        message,
        energy,
        final,
        swarm,
        refinement,
        optima,
        origin,
        held,
    )


def _swarm_progress(progress: Progress | None, iterations: int):
    if progress is None:
        return None
    step = max(1, iterations // 100)

    def callback(i: int, _state: SwarmState) -> None:
        if i % step == 0 or i == iterations:
            progress(i / iterations, "swarm")

    return callback
