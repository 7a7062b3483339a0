"""A compiled build as a typed view: what the C generator, the manifest writer and verify
read (after cantools' ``CodeGenMessage``).

One shape for one maneuver and for a library of many: a single build is the set of one,
with the single build's C layout (a table and ``vel_at(tick)`` per axis); a library has
the library's (``vel_at(index, axis, tick)``, an index, the blend).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hopper_fw.library import GridConstant

if TYPE_CHECKING:
    from hopper_fw.planner.planfile import PlanSet


@dataclass(frozen=True)
class BuildLayout:
    """What a build and its manifest share (:class:`Build` compiled,
    :class:`~hopper_fw.compiler.manifest.BuildManifest` read back).

    ``rate_hz``: setpoint ticks per second; ``ticks``, ``s_mul``, ``w_mul``: per duration
    step (one for a single build), N and the evaluator's constants; ``duration_stride``:
    index step per duration step; ``storage``: what the C stores per maneuver ("tables
    and coefficients" for a single build, a library's "coefficients" or "tables");
    ``axes``: per axis name, its quantised (or recorded) form; ``grid``: the grid's C
    constants (none for a single build); ``crc32``: of what the C stores; ``blend``: the
    blend's measured theta error (libraries with coefficient storage)."""

    name: str
    rate_hz: int
    ticks: tuple[int, ...]
    s_mul: tuple[int, ...]
    w_mul: tuple[int, ...]
    duration_stride: int
    storage: str
    header_only: bool
    axes: dict
    grid: tuple[GridConstant, ...]
    crc32: int
    blend: dict | None
    profile_sha256: str

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Build(BuildLayout):
    """A compiled set of maneuvers: everything its files are generated from, the layout
    and the ``plan`` it came from, its ``description``, the ``durations`` (s) per
    duration step and ``planned_mask`` (count,) bool; ``axes``' rows are the planned
    maneuvers, ascending index."""

    description: str
    plan: PlanSet
    durations: tuple[float, ...]
    planned_mask: np.ndarray
    replan: bool = False
    """Whether ``NAME_replan.h`` and ``.c`` are generated (``firmware.replan``)."""

    @property
    def is_library(self) -> bool:
        return self.plan.is_library

    @property
    def count(self) -> int:
        return len(self.planned_mask)

    @property
    def can_blend(self) -> bool:
        """Blending is generated for coefficient storage and int32 coefficients (with a
        duration axis: within the goal's nearest duration)."""
        return self.storage == "coefficients" and all(
            a.coef_type == "int32" for a in self.axes.values()
        )
