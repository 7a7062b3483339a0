"""The CiA 301 / 402 tables that the streamer's link (:mod:`~hopper_fw.canbus.cia402_link`)
and the simulated drive (:mod:`~hopper_fw.canbus.cia402_drive`) share: COB-IDs,
controlword commands, statusword states, the state machine's transitions, the shipped
object dictionary and the unit conversion.  It imports no canopen: :func:`require_canopen`
does, for the two modules that need it (the ``cia402`` extra).

The wire, per CiA 301 / 402 (n = node id)::

    NMT 0x000   SYNC 0x080   EMCY 0x080 + n   TPDO1 0x180 + n   TPDO2 0x280 + n
    RPDO1 0x200 + n   SDO 0x600 + n (request), 0x580 + n (response)   heartbeat 0x700 + n

Target velocity is an integer in the axis' ``velocity_unit``: the table entry
converted, rounded to the nearest unit with the rounding error carried to the next
tick (so the drive's integrated position stays within one unit-tick of the table's),
both ends exactly zero.
"""

from __future__ import annotations

import logging
import math
from importlib import resources

import numpy as np

from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import AxisBus
from hopper_fw.errors import InputError

NMT, SYNC, EMCY, TPDO1, TPDO2, RPDO1 = 0x000, 0x080, 0x080, 0x180, 0x280, 0x200
SDO_RX, SDO_TX, HEARTBEAT = 0x600, 0x580, 0x700
TIME = 0x100
RPDOS = (0x200, 0x300, 0x400, 0x500)  # RPDO1..4 + n: what a master sends a drive

# controlword 0x6040 values the streamer writes
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, QUICK_STOP, FAULT_RESET = 0x06, 0x07, 0x0F, 0x02, 0x80
DISABLE_OPERATION = SWITCH_ON  # from Operation enabled back to Switched on

CW_MASK = {
    "disable voltage": (0x82, 0x00),
    "quick stop": (0x86, 0x02),
    "shutdown": (0x87, 0x06),
    "switch on": (0x8F, 0x07),  # also Disable operation, from Operation enabled
    "enable operation": (0x8F, 0x0F),
}
"""Controlword commands: {command: (mask, bits)}; no two match one controlword.  Fault
reset is not a level but the rising edge of bit 7 (:func:`command_of`)."""

SW_MASK = {
    "not ready to switch on": (0x4F, 0x00),
    "switch on disabled": (0x4F, 0x40),
    "ready to switch on": (0x6F, 0x21),
    "switched on": (0x6F, 0x23),
    "operation enabled": (0x6F, 0x27),
    "quick stop active": (0x6F, 0x07),
    "fault reaction active": (0x6F, 0x0F),
    "fault": (0x4F, 0x08),
}
"""Statusword 0x6041 states: {state: (mask, bits)}, as canopen's ``State402.SW_MASK``;
:func:`state_of` takes the first that matches."""
STATUS_FAULT = 0x0008
STATUS_VOLTAGE_ENABLED = 0x0010

STOPPED = "stopped"
"""The drive's own event: a quick stop has brought the motor to rest (at the next SYNC)."""

TRANSITIONS = {
    # disable voltage: CiA 402 transitions 7, 10, 9, 12
    ("ready to switch on", "disable voltage"): "switch on disabled",
    ("switched on", "disable voltage"): "switch on disabled",
    ("operation enabled", "disable voltage"): "switch on disabled",
    ("quick stop active", "disable voltage"): "switch on disabled",
    # quick stop: 11 from Operation enabled; from the others, 7, 10 and 12 at once
    ("operation enabled", "quick stop"): "quick stop active",
    ("ready to switch on", "quick stop"): "switch on disabled",
    ("switched on", "quick stop"): "switch on disabled",
    ("quick stop active", "quick stop"): "switch on disabled",
    # shutdown: 2, 6, 8
    ("switch on disabled", "shutdown"): "ready to switch on",
    ("switched on", "shutdown"): "ready to switch on",
    ("operation enabled", "shutdown"): "ready to switch on",
    # switch on: 3; disable operation: 5
    ("ready to switch on", "switch on"): "switched on",
    ("operation enabled", "switch on"): "switched on",
    # enable operation: 4, 16
    ("switched on", "enable operation"): "operation enabled",
    ("quick stop active", "enable operation"): "operation enabled",
    # fault reset: 15
    ("fault", "fault reset"): "switch on disabled",
    # the quick stop done: 12
    ("quick stop active", STOPPED): "switch on disabled",
}
"""The state machine: {(state, command or event): next state}; a pair not listed leaves
the state as it is."""

INT32 = (-(2**31), 2**31 - 1)


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports."""
    for name, (mask, bits) in SW_MASK.items():
        if statusword & mask == bits:
            return name
    return f"unknown (0x{statusword:04x})"


def command_of(controlword: int, previous: int) -> str | None:
    """The command of ``controlword`` written after ``previous``: "fault reset" on a rising
    edge of bit 7, else the :data:`CW_MASK` command it matches (None: no command)."""
    if controlword & FAULT_RESET:
        return None if previous & FAULT_RESET else "fault reset"
    for name, (mask, bits) in CW_MASK.items():
        if controlword & mask == bits:
            return name
    return None


def eds_path() -> str:
    """The object dictionary shipped with hopper-fw (``hopper-cia402.eds``)."""
    return str(resources.files("hopper_fw.canbus") / "data" / "hopper-cia402.eds")


def require_canopen():
    """The canopen module, or a one-line InputError naming the extra."""
    try:
        import canopen
    except ImportError:
        raise InputError(
            "protocol cia402 needs the canopen library: pip install 'hopper-fw[cia402]'"
        ) from None
    # the library never prints: canopen's warnings go to the application's logging, if
    # it has any, not to stderr through logging's last-resort handler
    logging.getLogger("canopen").addHandler(logging.NullHandler())
    return canopen


def units_per_si(axis: str, ax: AxisBus) -> float:
    """Target-velocity units per joint unit (rad/s for psi, m/s for l)."""
    rev_per_s = p.motor_rev_per_s(axis, 1.0, ax.gear_ratio, ax.lead)
    return rev_per_s * (ax.increments_per_rev if ax.velocity_unit == "inc/s" else 60.0)


def drive_velocities(table: np.ndarray, lsb: float, factor: float, unit: str = "") -> np.ndarray:
    """Integer target velocities (int64, shape (N + 1,)) for table entries (LSB): each
    rounded to the nearest unit with the error carried to the next tick; the ends stay
    exactly zero.  Raises OverflowError (naming the tick, the value in ``unit`` and the
    range) beyond INTEGER32, and where a table that moves would play as all zeros (every
    value rounded away)."""
    out = np.zeros(len(table), dtype=np.int64)
    carry = 0.0
    for k, entry in enumerate(table.tolist()):
        if k == len(table) - 1:
            break  # the last entry is the stop: exactly zero, the carry (< 1 unit) dropped
        want = entry * lsb * factor + carry
        if not math.isfinite(want) or not INT32[0] <= round(want) <= INT32[1]:
            raise OverflowError(
                f"tick {k}: target velocity {want:.6g} {unit} does not fit INTEGER32"
                f" [{INT32[0]}, {INT32[1]}]"
            )
        out[k] = round(want)
        carry = want - out[k]
    if not out.any() and np.any(table):
        peak = float(np.abs(table).max()) * lsb * factor
        raise OverflowError(
            f"every target velocity rounds to 0 {unit} (the largest is {peak:.3g} {unit}):"
            f" the drive would not move"
        )
    return out
