"""The driver protocols by name, as python-can's ``BACKENDS`` names its interfaces.

Each :class:`Protocol` names its parts as ``"module:attr"`` strings (``attr`` may be
dotted, e.g. a classmethod), imported on first use by :meth:`Protocol.load`: the
registry imports none of them, so it sits at the bottom of ``hopper_fw.canbus`` and
reading it (the CLI's choices, the profile reader) loads no protocol's code, and
canopen only when a cia402 link or drive is made.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import MappingProxyType

from hopper_fw.errors import InputError


@dataclass(frozen=True)
class SimOption:
    """A ``sim-driver`` option that only this protocol's simulated driver takes.

    ``keyword``: the driver's keyword argument (and the option's argparse dest);
    ``kind``: "positive" (a number > 0), "whole" (a whole number >= 1), "can_id" (an
    11-bit CAN ID) or "choice"
    (one of the names in ``choices``, a ``"module:attr"`` string).
    """

    flag: str
    keyword: str
    kind: str
    default: object
    help: str
    metavar: str | None = None
    choices: str | None = None


@dataclass(frozen=True)
class Protocol:
    """One protocol's parts, each a ``"module:attr"`` string.

    ``link``: the streamer's :class:`~hopper_fw.canbus.links.DriverLink` class;
    ``driver``: the simulated driver class (``sim-driver``);
    ``bus_load``: ``(config, rate_hz) -> the fraction of the bus`` taken while streaming,
    worst case;
    ``dbc_writer``: ``(config, lsb, rate_hz) -> (nodes, messages, tail)`` of the DBC;
    ``driver_filters``: ``(node) -> python-can filters`` of the frames a driver reads;
    ``log_reader``: the :class:`~hopper_fw.canbus.logcheck.ProtocolLog` that reads a bus
    log of its stream (``check-log``);
    ``settings``: the dataclass of the profile's ``bus.<name>`` section (the
    :class:`~hopper_fw.canbus.config.BusConfig` field of that name), None without one;
    ``sim_options``: the simulator's own command-line options;
    ``nodes``: the node ids (lowest, highest) for which no two of the protocol's frame
    IDs collide, within a node or across two, and each fits 11 bits; ``node_rule``: why
    (for the error);
    ``heartbeat_period``: how often (s) its drivers send a heartbeat as the protocol
    states it (None: a setting of the drive, or of ``bus.<name>``); ``estop``: whether
    its drives take an Estop after an abort (``bus.estop_on_abort``, ``stream --estop``);
    ``fd``: whether it sends CAN-FD frames (the bus is opened with ``fd=True``).
    """

    name: str
    link: str
    driver: str
    bus_load: str
    dbc_writer: str
    driver_filters: str
    log_reader: str
    settings: str | None = None
    sim_options: tuple[SimOption, ...] = ()
    nodes: tuple[int, int] = (1, 127)
    node_rule: str = ""
    heartbeat_period: float | None = None
    estop: bool = False
    fd: bool = False

    def check_node(self, node: int) -> str | None:
        """Why ``node`` is no node id of this protocol (None: it is one)."""
        lo, hi = self.nodes
        if isinstance(node, bool) or not isinstance(node, int) or not lo <= node <= hi:
            rule = f" ({self.node_rule})" if self.node_rule else ""
            return f"protocol {self.name} takes node ids {lo} to {hi}{rule}, got {node!r}"
        return None

    def load(self, part: str):
        """The object that field ``part`` names (e.g. ``load("link")``), imported now."""
        return resolve(getattr(self, part))


def resolve(target: str):
    """The object a ``"module:attr.attr"`` string names."""
    module, _, attrs = target.partition(":")
    obj = importlib.import_module(module)
    for attr in attrs.split("."):
        obj = getattr(obj, attr)
    return obj


def _protocol(name, ids, link, driver, dbc_writer, settings=None, *sim_options) -> Protocol:
    """An entry of parts in ``hopper_fw.canbus`` ("module:attr" below it): its bus-load
    model is the link's ``bus_load``, its driver filters the driver's
    ``receive_filters``, its log reader ``logcheck:<Name>Log``; ``ids``: its node ids,
    heartbeat period and Estop."""
    link, driver, here = f"{_CANBUS}.{link}", f"{_CANBUS}.{driver}", f"{_CANBUS}."
    return Protocol(
        name,
        link,
        driver,
        bus_load=f"{link}.bus_load",
        dbc_writer=here + dbc_writer,
        driver_filters=f"{driver}.receive_filters",
        log_reader=f"{here}logcheck:{name.capitalize()}Log",
        settings=None if settings is None else here + settings,
        sim_options=sim_options,
        **ids,
    )


_CANBUS = "hopper_fw.canbus"

# hopper: command 0x0C0 + n, setpoint 0x100 + n, position 0x180 + n, heartbeat 0x700 + n
# are all distinct for n in 1..64 (node 65's command would be node 1's setpoint, node
# 0's setpoint node 64's command); its drivers send heartbeats at 10 Hz.
HOPPER_IDS = {
    "nodes": (1, 64),
    "node_rule": "0x0C0, 0x100, 0x180, 0x700 + node: beyond, two frame IDs would be one",
    "heartbeat_period": 0.1,
}
# odrive: node << 5 | command in 11 bits, and 0x3F is firmware 0.6.x's broadcast
# (unaddressed) node id, not a drive's.
ODRIVE_IDS = {
    "nodes": (0, 62),
    "node_rule": "node << 5 | command; 63 is the broadcast id",
    "estop": True,
}
# cia402: CiA 301's node ids; node 0's EMCY would be the SYNC (0x080).
CIA402_IDS = {"nodes": (1, 127), "node_rule": "CiA 301; node 0's EMCY would be the SYNC"}
# mit: a command goes to the motor's id, its reply comes on bus.mit.master_id; the motors
# send nothing unasked (no heartbeat period).
MIT_IDS = {"nodes": (1, 127), "node_rule": "motor ids; the replies come on bus.mit.master_id"}
# moteus: the host is source 0, and 0x7F is the broadcast destination; CAN-FD.
MOTEUS_IDS = {"nodes": (1, 126), "node_rule": "0 is the host's id, 127 the broadcast",
              "fd": True}  # fmt: skip

PROTOCOLS = MappingProxyType({entry.name: entry for entry in (
    _protocol(
        "hopper", HOPPER_IDS, "links:HopperLink", "simulator:HopperDriver", "dbc:hopper_dbc",
    ),
    _protocol(
        "odrive", ODRIVE_IDS, "links:OdriveLink", "simulator:OdriveDriver", "dbc:odrive_dbc",
        "config:OdriveConfig",
        SimOption(
            "--vel-ramp-rate", "vel_ramp_rate", "positive", 1.0,
            "odrive: controller.config.vel_ramp_rate for the vel_ramp input mode (1)",
            metavar="REV/S^2",
        ),
    ),
    _protocol(
        "cia402", CIA402_IDS, "cia402_link:Cia402Link", "cia402_drive:Cia402Driver",
        "dbc:cia402_dbc", "config:Cia402Config",
        SimOption(
            "--velocity-unit", "velocity_unit", "choice", "inc/s",
            "cia402: the unit of target velocity 0x60FF (inc/s)",
            choices=f"{_CANBUS}.config:VELOCITY_UNITS",
        ),
        SimOption(
            "--increments-per-rev", "increments_per_rev", "whole", 4096,
            "cia402: encoder increments per motor turn, for rpm (4096)",
            metavar="N",
        ),
    ),
    _protocol(
        "mit", MIT_IDS, "mit_link:MitLink", "mit_motor:MitMotor", "dbc:mit_dbc",
        "config:MitConfig",
        SimOption(
            "--motor", "motor", "choice", "AK80-6 V1.1",
            "mit: the motor preset whose ranges the firmware has (AK80-6 V1.1)",
            choices=f"{_CANBUS}.mit:PRESET_NAMES",
        ),
        SimOption(
            "--master-id", "master_id", "can_id", 0,
            "mit: the ID the motor replies on (0)", metavar="ID",
        ),
        SimOption(
            "--inertia", "inertia", "positive", 0.002,
            "mit: the rotor and load inertia at the output shaft (0.002)", metavar="KG_M2",
        ),
        SimOption(
            "--reply-fault", "reply_fault", "choice", "silent",
            "mit: what --fault-after-ticks does: silent (no more replies) or range (a"
            " reply with its position at the end of its range)",
            choices=f"{_CANBUS}.mit_motor:REPLY_FAULTS",
        ),
    ),
    _protocol(
        "moteus", MOTEUS_IDS, "moteus_link:MoteusLink", "moteus_drive:MoteusDriver",
        "dbc:moteus_dbc", "config:MoteusConfig",
    ),
)})  # fmt: skip
"""Protocol name -> :class:`Protocol`, in the order the CLI and the errors list them."""


def lookup(name: str) -> Protocol:
    """The registry's entry for ``name``; an InputError (key "protocol") naming the
    protocols otherwise."""
    entry = PROTOCOLS.get(name) if isinstance(name, str) else None
    if entry is None:
        raise InputError(f"expected one of {', '.join(PROTOCOLS)}, got {name!r}", "protocol")
    return entry
