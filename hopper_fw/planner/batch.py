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
   multi-start, exactly as ``plan`` plans it; one that still fails is a gap: its
   :class:`~hopper_fw.errors.PlanningError` carries the typed
   :class:`~hopper_fw.planner.result.Failure` (index, grid point, kind, evidence).

Every plan is finished and checked on its own, as a single plan is (goal within
:data:`~hopper_fw.planner.solve.GOAL_TOLERANCE`, ends exactly zero, limits exact), and
records how it was made (:class:`~hopper_fw.planner.result.Origin`).  The steps of one
plan are the orchestrator's (:mod:`.solve`: :func:`~.solve.plan_many`,
:func:`~.solve.continue_from`); this module only chooses which runs where.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from hopper_fw.errors import PlanningError
from hopper_fw.model import Maneuver
from hopper_fw.planner.config import PlannerConfig
from hopper_fw.planner.result import ALONE, Failure, Origin, PlanResult
from hopper_fw.planner.solve import Progress, continue_from, one_blas_thread, plan_many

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
    point: Callable[[int], dict[str, float]] | None = None,
) -> tuple[list[PlanResult | PlanningError], BatchStats]:
    """Plans the maneuvers of a grid (row-major, ``len(maneuvers) == prod(shape)``).

    Returns one entry per maneuver in index order, a :class:`PlanResult` or the
    :class:`PlanningError` whose ``failure`` says why that point could not be planned
    (``index`` k and, given ``point``, ``point(k)``: its values, key -> SI), and the stats.
    """
    maneuvers = list(maneuvers)
    if len(maneuvers) != math.prod(shape):
        raise ValueError(f"{len(maneuvers)} maneuvers for a grid of {shape}")
    options = options or BatchOptions()
    with one_blas_thread():
        if config.method == "refined":
            results, stats = _plan_grid(maneuvers, shape, config, options, progress)
        else:  # the paper's method has no refinement to continue: one swarm for all
            results = plan_many(maneuvers, config, progress, True)
            stats = BatchStats(len(maneuvers), 0, 0, 0, 0)
    final = [
        r if isinstance(r, PlanResult) else _placed(r.failure, k, point)
        for k, r in enumerate(results)
    ]
    return final, replace(stats, gaps=sum(1 for r in final if isinstance(r, PlanningError)))


def _plan_grid(maneuvers, shape, config, options, progress):
    """(results, stats without the gaps) of the refined method."""
    count = len(maneuvers)
    results: list[PlanResult | PlanningError | None] = [None] * count
    seeds = seed_positions(shape, options.seed_stride)
    seed_index = [int(np.ravel_multi_index(p, shape)) for p in seeds]

    def seed_progress(fraction: float, stage: str) -> None:
        if progress:
            progress(fraction * len(seeds) / count, f"seeds: {stage}")

    seeded = plan_many([maneuvers[k] for k in seed_index], config, seed_progress, True)
    solves = fallbacks = continued = 0
    for k, r in zip(seed_index, seeded, strict=True):
        if not _solved(r):  # once more alone, as `plan` would: the batch never does worse
            r = _alone(maneuvers[k], config)
            fallbacks += 1
        results[k] = r
    done = len(seeds)
    queue = deque(p for p, k in zip(seeds, seed_index, strict=True) if _solved(results[k]))
    visited = set(seeds)
    while queue:
        pos = queue.popleft()
        for nb in _neighbours(pos, shape):
            if nb in visited:
                continue
            visited.add(nb)
            k = int(np.ravel_multi_index(nb, shape))
            around = [int(np.ravel_multi_index(q, shape)) for q in _neighbours(nb, shape)]
            solved = [j for j in around if _solved(results[j])][: options.guard_starts]
            result = continue_from(maneuvers[k], config, [results[j].x for j in solved], solved)
            solves += len(solved)
            if result is None:
                result = _alone(maneuvers[k], config)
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
            results[k] = _alone(maneuvers[k], config)
            fallbacks += 1
            done += 1
            if progress:
                progress(done / count, "continuation")
    return results, BatchStats(len(seeds), continued, fallbacks, 0, solves)


def _solved(r) -> bool:
    return isinstance(r, PlanResult)


def _alone(maneuver: Maneuver, config: PlannerConfig) -> PlanResult | PlanningError:
    """The maneuver planned on its own (a swarm of one, multi-start), as ``plan`` would."""
    r = plan_many([maneuver], config, None, True)[0]
    return replace(r, origin=Origin(ALONE)) if isinstance(r, PlanResult) else r


def _placed(failure: Failure, k: int, point) -> PlanningError:
    """The error of grid point k's failure, with its index and values."""
    return replace(failure, index=k, point=None if point is None else point(k)).error()
