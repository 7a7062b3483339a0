"""Batched planning of a maneuver library: a grid of maneuvers planned together.

1. **Seeds.**  A coarse subgrid (every few steps along each axis, both ends
   included) is planned as one vectorised swarm with the full multi-start
   refinement (:func:`~hopper_fw.planner.solve.plan_many`): those are the
   global-ish optima the rest continue from.
2. **Continuation.**  The other points are reached breadth-first from the seeds
   over grid neighbours; each is solved by one exact local solve warm-started
   from its solved neighbours' optima (up to :data:`GUARD_STARTS` of them, the
   lowest energy kept: a guard against following a worse local optimum).
3. **Fallback.**  A point whose warm starts do not give an accepted plan, or a
   seed the batched swarm did not plan, is planned on its own, swarm and
   multi-start, exactly as ``plan`` plans it; one that still fails is a gap, with
   the planner's reason.

Every plan is finished and checked on its own, as a single plan is (goal within
:data:`~hopper_fw.planner.solve.GOAL_TOLERANCE`, ends exactly zero, limits exact).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hopper_fw.errors import PlanningError
from hopper_fw.model import Maneuver
from hopper_fw.planner.config import PlannerConfig
from hopper_fw.planner.refine import Refiner
from hopper_fw.planner.result import SolverResult
from hopper_fw.planner.solve import PlanResult, Progress, _finish, _one_blas_thread, _plan_many

SEED_STRIDE = 8
"""Grid steps between seeds along each axis (ends always seeds)."""
GUARD_STARTS = 2
"""Solved neighbours each continued point is warm-started from (lowest energy kept)."""


@dataclass(frozen=True)
class BatchOptions:
    """How a grid is planned: ``seed_stride`` steps between swarm seeds per axis,
    ``guard_starts`` warm starts per continued point."""

    seed_stride: int = SEED_STRIDE
    guard_starts: int = GUARD_STARTS


@dataclass(frozen=True)
class BatchStats:
    """What the batch did: seeds (swarm + multi-start), points continued from a
    neighbour, fallbacks (planned alone), gaps (unreachable), local solves."""

    seeds: int
    continued: int
    fallbacks: int
    gaps: int
    local_solves: int


def seed_positions(shape: tuple[int, ...], stride: int) -> list[tuple[int, ...]]:
    """Grid positions of the seeds: every ``stride`` steps along each axis, ends included."""
    per_axis = []
    for n in shape:
        m = max(2, math.ceil((n - 1) / stride) + 1) if n > 1 else 1
        per_axis.append(sorted({int(round(v)) for v in np.linspace(0, n - 1, m)}))
    grid = np.meshgrid(*per_axis, indexing="ij")
    return sorted(zip(*(g.ravel().tolist() for g in grid), strict=True))


def _neighbours(pos: tuple[int, ...], shape: tuple[int, ...]):
    for ax in range(len(shape)):
        for step in (-1, 1):
            j = pos[ax] + step
            if 0 <= j < shape[ax]:
                yield pos[:ax] + (j,) + pos[ax + 1 :]


def plan_grid(
    maneuvers: Sequence[Maneuver],
    shape: tuple[int, ...],
    config: PlannerConfig,
    options: BatchOptions | None = None,
    progress: Progress | None = None,
) -> tuple[list[PlanResult | PlanningError], BatchStats]:
    """Plans the maneuvers of a grid (row-major, ``len(maneuvers) == prod(shape)``).

    Returns one entry per maneuver in index order, a :class:`PlanResult` or the
    :class:`PlanningError` saying why that point cannot be reached, and the stats.
    """
    maneuvers = list(maneuvers)
    if len(maneuvers) != math.prod(shape):
        raise ValueError(f"{len(maneuvers)} maneuvers for a grid of {shape}")
    with _one_blas_thread():
        return _plan_grid(maneuvers, shape, config, options or BatchOptions(), progress)


def _plan_grid(maneuvers, shape, config, options, progress):
    count = len(maneuvers)
    results: list[PlanResult | PlanningError | None] = [None] * count
    if config.method != "refined":  # the paper's method has no refinement to continue
        return _plan_many(maneuvers, config, progress, True), BatchStats(count, 0, 0, 0, 0)
    seeds = seed_positions(shape, options.seed_stride)
    seed_index = [int(np.ravel_multi_index(p, shape)) for p in seeds]

    def seed_progress(fraction: float, stage: str) -> None:
        if progress:
            progress(fraction * len(seeds) / count, f"seeds: {stage}")

    seeded = _plan_many([maneuvers[k] for k in seed_index], config, seed_progress, True)
    solves = fallbacks = continued = 0
    for k, r in zip(seed_index, seeded, strict=True):
        if not _solved(r):  # once more alone, as `plan` would: the batch never does worse
            r = _plan_many([maneuvers[k]], config, None, True)[0]
            fallbacks += 1
        results[k] = r
    done = len(seeds)
    queue = deque(p for p, k in zip(seeds, seed_index, strict=True) if _solved(results[k]))
    visited = set(seeds)
    par = config.parametrization
    while queue:
        pos = queue.popleft()
        for nb in _neighbours(pos, shape):
            if nb in visited:
                continue
            visited.add(nb)
            k = int(np.ravel_multi_index(nb, shape))
            starts = [
                results[int(np.ravel_multi_index(q, shape))].x
                for q in _neighbours(nb, shape)
                if _solved(results[int(np.ravel_multi_index(q, shape))])
            ][: options.guard_starts]
            refiner = Refiner(par.zero_end, maneuvers[k], config.refine)
            result, n = _continue(maneuvers[k], config, refiner, starts)
            solves += n
            if result is None:
                result = _plan_many([maneuvers[k]], config, None, True)[0]
                fallbacks += 1
            else:
                continued += 1
            results[k] = result
            if _solved(result):
                queue.append(nb)
            done += 1
            if progress:
                progress(done / count, "continuation")
    for k in range(count):  # points no solved neighbour reached: each planned alone
        if results[k] is None:
            results[k] = _plan_many([maneuvers[k]], config, None, True)[0]
            fallbacks += 1
            done += 1
            if progress:
                progress(done / count, "continuation")
    final = [
        r if _solved(r) else PlanningError(f"maneuver {k}: {_reason(r)}")
        for k, r in enumerate(results)
    ]
    gaps = sum(1 for r in final if isinstance(r, PlanningError))
    return final, BatchStats(len(seeds), continued, fallbacks, gaps, solves)


def _solved(r) -> bool:
    return isinstance(r, PlanResult)


def _reason(r) -> str:
    text = str(r)
    return text.split(": ", 1)[1] if text.startswith("maneuver ") else text


def _continue(
    maneuver: Maneuver, config: PlannerConfig, refiner: Refiner, starts: list
) -> tuple[PlanResult | None, int]:
    """The best accepted local optimum from the warm ``starts`` as a finished plan (None
    when none is accepted or finishing refuses it), and the local solves spent."""
    best = None
    nit = nfev = 0
    for z0 in starts:
        z, it, fe, _ = refiner.solve_from(z0, exact=True)
        nit, nfev = nit + it, nfev + fe
        if refiner.accepts(z) and (best is None or refiner.energy(z) < refiner.energy(best)):
            best = z
    if best is None:
        return None, len(starts)
    energy = refiner.energy(best)
    refinement = SolverResult(best, energy, True, "goal reached exactly", nit, nfev)
    swarm = SolverResult(
        best, energy, True, "continuation from grid neighbours", 0, 0, np.array([energy])
    )
    try:
        return _finish(maneuver, config, best, swarm, refiner, refinement, (energy,)), len(starts)
    except PlanningError:
        return None, len(starts)
