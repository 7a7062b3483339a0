"""The profile's ``firmware`` section: setpoint rate and the fixed-point format of each axis."""

from __future__ import annotations

from dataclasses import dataclass, field

from hopper_fw.checks import whole
from hopper_fw.errors import InputError

INT_TYPES = {"int16": (-(2**15), 2**15 - 1, 2), "int32": (-(2**31), 2**31 - 1, 4)}
"""C type -> (min, max, bytes)."""

AUTO_HEADROOM = 1.10
"""lsb: auto leaves 10 % headroom above the peak setpoint."""


@dataclass(frozen=True)
class AxisFormat:
    """One axis' table format: C integer type and LSB (SI units per count), or lsb=None (auto)."""

    type: str = "int16"
    lsb: float | None = None

    def __post_init__(self) -> None:
        if self.type not in INT_TYPES:
            raise InputError(f"expected int16 or int32, got {self.type!r}", "type")
        if self.lsb is not None and not (self.lsb > 0.0 and self.lsb < float("inf")):
            raise InputError(f"must be a finite number > 0 or auto, got {self.lsb!r}", "lsb")

    @property
    def range(self) -> tuple[int, int]:
        lo, hi, _ = INT_TYPES[self.type]
        return lo, hi

    @property
    def size(self) -> int:
        return INT_TYPES[self.type][2]


@dataclass(frozen=True)
class FirmwareConfig:
    """Setpoint ticks per second and the per-axis formats (``psi``, ``l``)."""

    rate_hz: int = 1000
    psi: AxisFormat = field(default_factory=lambda: AxisFormat("int16", None))
    l: AxisFormat = field(default_factory=lambda: AxisFormat("int16", None))

    def __post_init__(self) -> None:
        whole("rate_hz", self.rate_hz, 1, 10**6)

    def axis(self, name: str) -> AxisFormat:
        return {"psi": self.psi, "l": self.l}[name]
