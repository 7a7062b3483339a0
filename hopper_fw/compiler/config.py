"""The profile's ``firmware`` section: setpoint rate and the fixed-point format of each axis."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hopper_fw.axes import AXES, VELOCITY_UNIT
from hopper_fw.checks import whole
from hopper_fw.errors import InputError

INT_TYPES = {"int16": (-(2**15), 2**15 - 1, 2), "int32": (-(2**31), 2**31 - 1, 4)}
"""C type of a setpoint -> (min, max, bytes)."""
COEF_RANGE = {"int32": (-(2**31), 2**31 - 1), "int64": (-(2**63), 2**63 - 1)}
"""C type of the coefficient form's coefficients -> (min, max)."""

MAX_TICKS = 1_000_000
"""Most ticks a build may have: 2 MB of int16 table per axis, more than a flight
controller's flash, and a .c of about 14 MB; refused before anything is allocated."""

MAX_TABLE_BYTES = 1 << 20
"""Largest library stored as tables (bytes of tables); larger ones use coefficients."""

LSB_RANGE = (1e-15, 1e6)
"""Range of a given LSB (SI units per count): its C macro is a float32."""

THETA_TOLERANCE = 1e-5
"""Largest |theta_zoh(T) - theta_goal| (rad) verify accepts."""

THETA_ZOH_C = 1.0
"""The zero-order hold's theta(T) error is about C / N^2 rad at N ticks, C set by the
path in normalised time (not by T): 0.8 rad for paper_example, 1.2 for touchdown_prep and
body_flip_smooth, 0.2 to 6.2 over library_example's grid.  The profile is refused where
C = 1 rad would miss THETA_TOLERANCE; a plan whose C is larger is refused at compile."""

LOAD_ZOH_SHARE = 0.4
"""A given LSB is refused at load where the zero-order hold of u = 6 (mean rate) tau
(1 - tau), the least-energy profile, would miss its sum by more than this many LSB per
tick (the form's correction fits ~0.42)."""

LOAD_FORM_BITS = 24
"""A given LSB is refused at load where the mean rate alone is 2^24 LSB or more and the
coefficient form is stored: its Horner sums (several times the peak) would pass the
precision of its Q31/Q30 arithmetic."""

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
    """Setpoint ticks per second, the per-axis formats (``psi``, ``l``) and whether the
    build generates the re-plan at liftoff (``replan``)."""

    rate_hz: int = 1000
    psi: AxisFormat = field(default_factory=lambda: AxisFormat("int16", None))
    l: AxisFormat = field(default_factory=lambda: AxisFormat("int16", None))
    replan: bool = False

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


def check_table_bytes(count: int, ticks: int) -> None:
    """Refuses a library of ``count`` maneuvers stored as tables of ``ticks`` ticks that
    would pass :data:`MAX_TABLE_BYTES` (key ``storage``): 2 axes x (N + 1) int32 each."""
    size = count * 2 * (ticks + 1) * 4
    if size > MAX_TABLE_BYTES:
        raise InputError(
            f"tables would take {size} B ({count} maneuvers x 2 axes x {ticks + 1} entries"
            f" x 4 B, more than {MAX_TABLE_BYTES}); use coefficients",
            "storage",
        )


def check_ticks(duration: float, rate_hz: int) -> None:
    """Refuses T * rate_hz above :data:`MAX_TICKS` (key ``rate_hz``), before planning."""
    if duration * rate_hz > MAX_TICKS + 0.5:
        raise InputError(
            f"T * rate_hz = {duration!r} * {rate_hz} = {duration * rate_hz:.6g} ticks, more"
            f" than the {MAX_TICKS} a build may have: lower rate_hz or shorten the maneuver",
            "rate_hz",
        )


def valid_rate(least: float, durations) -> int:
    """The smallest rate (Hz) >= ``least`` that gives every duration a whole number of
    ticks (``least`` rounded up where none up to 10^6 Hz does)."""
    first = max(1, math.ceil(least))
    for rate in range(first, 10**6 + 1):
        if all(_whole_ticks(t, rate) for t in durations):
            return rate
    return first


def _whole_ticks(duration: float, rate_hz: int) -> bool:
    try:
        tick_count(duration, rate_hz)
    except InputError:
        return False
    return True


def check_formats(maneuvers, firmware: FirmwareConfig, form_stored: bool = True) -> None:
    """Refuses, before planning, a firmware section that no plan of ``maneuvers`` (one, or
    a library's corners) is expected to build and verify with (InputError, key
    ``rate_hz`` or ``axes.AXIS.lsb``, naming the fix): too few ticks for theta(T) through
    the zero-order hold (:data:`THETA_ZOH_C`), or a given LSB too fine for the mean rate
    |goal - start| / T: past the type, past the form's precision (``form_stored``,
    :data:`LOAD_FORM_BITS`), or a sum the held samples cannot match
    (:data:`LOAD_ZOH_SHARE`).  A plan's peak and end slopes are larger than the mean
    rate's: these are the least a plan needs."""
    rate = firmware.rate_hz
    durations = sorted({m.duration for m in maneuvers})
    ticks = durations[0] * rate
    miss = THETA_ZOH_C / ticks**2
    if miss > THETA_TOLERANCE:
        need = valid_rate(math.sqrt(THETA_ZOH_C / THETA_TOLERANCE) / durations[0], durations)
        raise InputError(
            f"{rate} Hz gives the {durations[0]:g} s flight {ticks:.0f} ticks, and the zero-order"
            f" hold of a typical path would miss theta(T) by ~{miss:.1e} rad (verify's limit"
            f" {THETA_TOLERANCE:g}); use rate_hz: {need} or more",
            "rate_hz",
        )
    for axis in AXES:
        fmt = firmware.axis(axis)
        if fmt.lsb is None:
            continue
        worst, need, type_bound = "", 0.0, False
        for m in maneuvers:
            mean = abs(getattr(m.goal, axis) - getattr(m.start, axis)) / m.duration
            n = m.duration * rate
            limits = [  # (why, the least LSB it allows, whether the type is what bounds it)
                (f"the mean rate {mean:.3g} {VELOCITY_UNIT[axis]} would pass {fmt.type}",
                 mean / fmt.range[1], True),
                ("the held samples would miss the planned displacement by over"
                 f" {LOAD_ZOH_SHARE} LSB per tick ({n:.0f} ticks)",
                 mean / (LOAD_ZOH_SHARE * n * n), False),
            ]  # fmt: skip
            if form_stored:
                limits.append((
                    f"the mean rate would be 2^{LOAD_FORM_BITS} LSB or more, past the"
                    " coefficient form's precision", mean * 2.0**-LOAD_FORM_BITS, False,
                ))  # fmt: skip
            why, least, by_type = max(limits, key=lambda row: row[1])
            if least > need:
                worst, need, type_bound = why, least, by_type
        if fmt.lsb < need:
            fix = "lsb: auto, int32" if type_bound and fmt.type == "int16" else "lsb: auto"
            raise InputError(
                f"{fmt.lsb:g} {VELOCITY_UNIT[axis]} per LSB is too fine: {worst}; use {fix}, or"
                f" an lsb above {need:.3g} (more where the plan's peak is higher)",
                f"axes.{axis}.lsb",
            )
