"""The profile's ``firmware`` section: setpoint rate and the fixed-point format of each axis."""

from __future__ import annotations

from dataclasses import dataclass, field

from hopper_fw.checks import whole
from hopper_fw.errors import InputError

INT_TYPES = {"int16": (-(2**15), 2**15 - 1, 2), "int32": (-(2**31), 2**31 - 1, 4)}
"""C type of a setpoint -> (min, max, bytes)."""
COEF_RANGE = {"int32": (-(2**31), 2**31 - 1), "int64": (-(2**63), 2**63 - 1)}
"""C type of the coefficient form's coefficients -> (min, max)."""

MAX_TICKS = 1_000_000
"""Most ticks a build may have: 2 MB of int16 table per axis, more than a flight
controller's flash, and a .c of about 14 MB; refused before anything is allocated."""

LSB_RANGE = (1e-15, 1e6)
"""Range of a given LSB (SI units per count): its C macro is a float32."""

AUTO_HEADROOM = 1.10
"""lsb: auto leaves 10 % headroom above the peak setpoint."""

AUTO_ZOH_SHARE = 0.25
"""lsb: auto keeps the zero-order hold's sum mismatch (integral of u minus dt times the
sum of the held samples) within this many LSB per tick on average: the sum's correction
then moves a tick by at most ~0.3 LSB (the form's, at its peak 1.2 times its mean), and
a table needs fewer one-LSB moves than it has entries that may move."""

AUTO_FORM_BITS = 22
"""lsb: auto keeps the coefficient form's Horner sums below 2^22 LSB where the form is
stored: its Q31 s and Q30 w then err by ~K 2^-10 LSB at most, K coefficients."""

AUTO_STEP = 1.5
"""lsb: auto escalates by this factor (3 significant digits, rounded up) while the
quantiser refuses its LSB as too fine (:class:`~hopper_fw.errors.ResolutionError`)."""

AUTO_ESCALATIONS = 24
"""The most steps lsb: auto escalates (1.5^24: 17000 times coarser)."""


@dataclass(frozen=True)
class AxisFormat:
    """One axis' table format: C integer type and LSB (SI units per count), or lsb=None (auto)."""

    type: str = "int16"
    lsb: float | None = None

    def __post_init__(self) -> None:
        if self.type not in INT_TYPES:
            raise InputError(f"expected int16 or int32, got {self.type!r}", "type")
        if self.lsb is not None and not (LSB_RANGE[0] <= self.lsb <= LSB_RANGE[1]):
            raise InputError(
                f"must be auto or a number in [{LSB_RANGE[0]:g}, {LSB_RANGE[1]:g}]"
                f" (a float32 in the C sources), got {self.lsb!r}",
                "lsb",
            )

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


def tick_count(duration: float, rate_hz: int) -> int:
    """N = T * rate_hz, which must be a whole number >= 2 (to 1e-9, exactly in rationals),
    at most :data:`MAX_TICKS`; InputError (key ``rate_hz``) otherwise."""
    from fractions import Fraction

    n = Fraction(duration) * rate_hz
    nearest = round(n)
    if abs(n - nearest) > Fraction(1, 10**9) * max(1, nearest) or nearest < 2:
        raise InputError(
            f"T * rate_hz = {duration!r} * {rate_hz} = {float(n):.9g} is not a whole number"
            f" of ticks >= 2",
            "rate_hz",
        )
    check_ticks(duration, rate_hz)
    return int(nearest)


def check_ticks(duration: float, rate_hz: int) -> None:
    """Refuses T * rate_hz above :data:`MAX_TICKS` (key ``rate_hz``), before planning."""
    if duration * rate_hz > MAX_TICKS + 0.5:
        raise InputError(
            f"T * rate_hz = {duration!r} * {rate_hz} = {duration * rate_hz:.6g} ticks, more"
            f" than the {MAX_TICKS} a build may have: lower rate_hz or shorten the maneuver",
            "rate_hz",
        )
