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
from hopper_fw.planner.evidence import what_would_reach
from hopper_fw.planner.result import (
    ALONE,
    LIMIT_NAMES,
    UNREACHABLE,
    Failure,
    GapRegion,
    Origin,
    PlanResult,
)
from hopper_fw.planner.solve import (
    Progress,
    continue_from,
    one_blas_thread,
    plan_many,
    reaches,
    settle,
)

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
    regions: tuple[GapRegion, ...] = ()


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
        r if isinstance(r, PlanResult) else _placed(getattr(r, "failure", r), k, point)
        for k, r in enumerate(results)
    ]
    return final, replace(stats, gaps=sum(1 for r in final if isinstance(r, PlanningError)))


def _plan_grid(maneuvers, shape, config, options, progress):
    """(results, stats without the gaps) of the refined method."""
    grid = _Grid(maneuvers, shape, config, options, progress)
    grid.seed()
    grid.continuation()
    grid.settle_gaps()
    grid.plan_rest_alone()
    regions = gap_regions(grid.results, shape, maneuvers, config) if grid.limited else ()
    return grid.results, grid.stats(regions)


class _Grid:
    """The state of one grid's planning: ``results[k]`` grid point k's plan, failure
    (:class:`~.result.Failure`, placed later) or None while undecided."""

    def __init__(self, maneuvers, shape, config, options, progress) -> None:
        self.maneuvers, self.shape, self.config = maneuvers, shape, config
        self.options, self.progress = options, progress
        self.count = len(maneuvers)
        self.results: list = [None] * self.count
        self.limited = any(m.limits.any for m in maneuvers)
        self.candidates: list[int] = []  # out of their neighbours' reach: settled in a batch
        self.solves = self.fallbacks = self.continued = self.done = 0
        self.seeds = seed_positions(shape, options.seed_stride)

    def _index(self, pos) -> int:
        return int(np.ravel_multi_index(pos, self.shape))

    def _around(self, k: int) -> list[int]:
        pos = tuple(int(i) for i in np.unravel_index(k, self.shape))
        return [self._index(q) for q in _neighbours(pos, self.shape)]

    def _tick(self, stage: str) -> None:
        self.done += 1
        if self.progress:
            self.progress(self.done / self.count, stage)

    def seed(self) -> None:
        """The seeds: one vectorised swarm, multi-start; an unreachable seed is a gap as a
        single plan would say, any other failure is planned once more alone."""
        index = [self._index(p) for p in self.seeds]
        share = len(index) / self.count

        def seed_progress(fraction: float, stage: str) -> None:
            if self.progress:
                self.progress(fraction * share, f"seeds: {stage}")

        planned = plan_many(
            [self.maneuvers[k] for k in index], self.config, seed_progress, True, explain=False
        )
        for k, r in zip(index, planned, strict=True):
            if not _solved(r) and r.failure.kind != UNREACHABLE:
                r = _alone(self.maneuvers[k], self.config)
                self.fallbacks += 1
            self.results[k] = r if _solved(r) else r.failure
        self.done = len(index)

    def continuation(self) -> None:
        """Breadth-first from the solved seeds: each point warm-started from its solved
        neighbours; with limits, a point next to a gap is first tested for reach from
        them (:func:`~.solve.reaches`), and one out of their reach becomes a candidate."""
        queue = deque(k for k in map(self._index, self.seeds) if _solved(self.results[k]))
        visited = set(map(self._index, self.seeds))
        while queue:
            for k in self._around(queue.popleft()):
                if k in visited:
                    continue
                visited.add(k)
                around = self._around(k)
                solved = [j for j in around if _solved(self.results[j])]
                solved = solved[: self.options.guard_starts]
                starts = [self.results[j].x for j in solved]
                near_gap = any(j in self.candidates or _failed(self.results[j]) for j in around)
                if (
                    self.limited
                    and near_gap
                    and not reaches(self.maneuvers[k], self.config, starts[0])
                ):
                    self.candidates.append(k)
                    continue
                result = continue_from(self.maneuvers[k], self.config, starts, solved)
                self.solves += len(solved)
                if (
                    result is None
                    and self.limited
                    and not reaches(self.maneuvers[k], self.config, starts[0])
                ):
                    self.candidates.append(k)
                    continue
                if result is None:
                    result = _alone(self.maneuvers[k], self.config)
                    self.fallbacks += 1
                else:
                    self.continued += 1
                self.results[k] = result if _solved(result) else result.failure
                if _solved(result):
                    queue.append(k)
                self._tick("continuation")

    def settle_gaps(self) -> None:
        """The candidates and the points no solved neighbour reached (limited grids),
        decided in one pass, nearest the solved points first: each from its solved
        neighbours' optima and its decided neighbours' closest points
        (:func:`~.solve.settle`); a reachable one whose warm solves fail is planned alone."""
        if not self.limited:
            return
        undecided = set(self.candidates) | {k for k in range(self.count) if self.results[k] is None}
        queue = deque(self.candidates)
        seen = set(queue)
        while undecided:
            if not queue:  # a region no decided point touches
                queue.append(min(undecided - seen))
                seen.add(queue[0])
            k = queue.popleft()
            around = self._around(k)
            starts, neighbours = [], []
            for j in around:
                r = self.results[j]
                if _solved(r):
                    starts.insert(len(neighbours), r.x)
                    neighbours.append(j)
                elif _failed(r) and r.evidence.x is not None:
                    starts.append(r.evidence.x)
            result = settle(self.maneuvers[k], self.config, starts, neighbours)
            self.solves += 1
            if result is None:
                result = _alone(self.maneuvers[k], self.config)
                self.fallbacks += 1
            elif _solved(result):
                self.continued += 1
            self.results[k] = result if _solved(result) else getattr(result, "failure", result)
            undecided.discard(k)
            for j in around:
                if j in undecided and j not in seen:
                    queue.append(j)
                    seen.add(j)
            self._tick("gaps")

    def plan_rest_alone(self) -> None:
        """Points no solved neighbour reached (grids without limits): each planned alone."""
        for k in range(self.count):
            if self.results[k] is None:
                r = _alone(self.maneuvers[k], self.config)
                self.results[k] = r if _solved(r) else r.failure
                self.fallbacks += 1
                self._tick("continuation")

    def stats(self, regions) -> BatchStats:
        return BatchStats(
            len(self.seeds), self.continued, self.fallbacks, 0, self.solves, tuple(regions)
        )


def gap_regions(results, shape, maneuvers, config) -> list[GapRegion]:
    """The connected regions of unreachable points (``results[k]``: a PlanResult or a
    Failure), each with one search of what would reach its nearest point
    (:func:`~.evidence.what_would_reach`, from its certified closest point)."""
    gaps = {k for k, r in enumerate(results) if _failed(r) and r.kind == UNREACHABLE}
    regions = []
    while gaps:
        first = min(gaps)
        members, stack = {first}, [first]
        while stack:
            pos = tuple(int(i) for i in np.unravel_index(stack.pop(), shape))
            for q in _neighbours(pos, shape):
                j = int(np.ravel_multi_index(q, shape))
                if j in gaps and j not in members:
                    members.add(j)
                    stack.append(j)
        gaps -= members
        ev = {k: results[k].evidence for k in members}
        nearest = min(members, key=lambda k: (ev[k].distance, k))
        near = ev[nearest].closest()
        reach = None if near is None else what_would_reach(maneuvers[nearest], config, near)
        binding = sorted({b for e in ev.values() for b in e.binding}, key=LIMIT_NAMES.index)
        distances = [e.distance for e in ev.values()]
        regions.append(
            GapRegion(
                tuple(sorted(members)),
                (min(distances), max(distances)),
                tuple(binding),
                nearest,
                reach,
            )
        )
    return regions


def _solved(r) -> bool:
    return isinstance(r, PlanResult)


def _failed(r) -> bool:
    return isinstance(r, Failure)


def _alone(maneuver: Maneuver, config: PlannerConfig) -> PlanResult | PlanningError:
    """The maneuver planned on its own (a swarm of one, multi-start), as ``plan`` would."""
    r = plan_many([maneuver], config, None, True)[0]
    return replace(r, origin=Origin(ALONE)) if isinstance(r, PlanResult) else r


def _placed(failure: Failure, k: int, point) -> PlanningError:
    """The error of grid point k's failure, with its index and values."""
    return replace(failure, index=k, point=None if point is None else point(k)).error()
