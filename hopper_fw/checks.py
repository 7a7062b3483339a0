"""Range checks for configuration fields, stated once where each dataclass is made.

Each raises :class:`~hopper_fw.errors.InputError` with the field as its ``key``.
"""

from __future__ import annotations

import math

from hopper_fw.errors import InputError


def whole(key: str, value, low: int, high: int | None = None) -> int:
    """``value`` if it is an int (not a bool) in [low, high] (no upper bound: None)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"expected a whole number, got {value!r}", key)
    if value < low or (high is not None and value > high):
        rule = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise InputError(f"must be {rule}, got {value}", key)
    return value


def real(
    key: str, value, low: float = -math.inf, high: float = math.inf, *, open_low: bool = False
) -> float:
    """``value`` as a finite float in [low, high] ((low, high] with ``open_low``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number, got {value!r}", key)
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"must be finite, got {value!r}", key)
    if (value <= low if open_low else value < low) or value > high:
        if high == math.inf:
            rule = f"> {low:g}" if open_low else f">= {low:g}"
        else:
            rule = f"in {'(' if open_low else '['}{low:g}, {high:g}]"
        raise InputError(f"must be {rule}, got {value!r}", key)
    return value
