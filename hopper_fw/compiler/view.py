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
    from hopper_fw.compiler.quantize import Quantized
    from hopper_fw.planner.planfile import PlanSet


@dataclass(frozen=True)
class Build:
    """A compiled set of maneuvers: everything its files are generated from.

    ``ticks``, ``durations``, ``s_mul``, ``w_mul``: per duration step (one for a single
    build); ``duration_stride``: index step per duration step; ``axes``: the quantised
    axes (rows: the planned maneuvers, ascending index); ``planned``: (count,) bool;
    ``blend``: the blend's measured theta error (libraries with coefficient storage).
    """

    name: str
    description: str
    plan: PlanSet
    rate_hz: int
    durations: tuple[float, ...]
    ticks: tuple[int, ...]
    s_mul: tuple[int, ...]
    w_mul: tuple[int, ...]
    duration_stride: int
    storage: str
    header_only: bool
    axes: dict[str, Quantized]
    planned_mask: np.ndarray
    grid: tuple[GridConstant, ...]
    crc32: int
    blend: dict
    profile_sha256: str

    @property
    def is_library(self) -> bool:
        return self.plan.is_library

    @property
    def count(self) -> int:
        return len(self.planned_mask)

    @property
    def smooth(self) -> bool:
        return self.plan.smooth_ends

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def can_blend(self) -> bool:
        """Blending is generated for coefficient storage, one duration, int32 coefficients."""
        return (
            self.storage == "coefficients"
            and len(self.ticks) == 1
            and all(a.coef_type == "int32" for a in self.axes.values())
        )
