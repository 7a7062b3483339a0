"""Profiles: the YAML files in ``profiles/`` that describe robot, maneuver and planner.

:func:`load_profile` reads and validates one.  Every problem is a
:class:`~hopper_fw.errors.ProfileError` with one line of the form
``FILE:LINE: key.path: what is wrong``.  Numbers are SI; angles and angular
rates also accept strings such as ``-45 deg``, ``pi/12``, ``30 deg/s``.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from hopper_fw.axes import AXES
from hopper_fw.canbus.config import VELOCITY_UNITS, AxisBus, BusConfig
from hopper_fw.canbus.registry import PROTOCOLS
from hopper_fw.checks import c_name, comment_text, escaped, shown
from hopper_fw.checks import text as one_line
from hopper_fw.compiler.config import (
    INT_TYPES,
    AxisFormat,
    FirmwareConfig,
    check_formats,
    check_table_bytes,
    check_ticks,
    tick_count,
)
from hopper_fw.errors import InputError, ProfileError
from hopper_fw.fileio import read_input
from hopper_fw.library import ANGLE_KEYS, GAPS, GRID_KEYS, STORAGES, GridAxis, LibrarySpec
from hopper_fw.model import STATE_NAMES, Limits, Maneuver, Robot, State
from hopper_fw.planner.config import (
    BASES,
    METHODS,
    Parametrization,
    PlannerConfig,
    PSOOptions,
    RefineOptions,
    RobustOptions,
)

_NUMBER = r"(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"  # unsigned: one sign, in front
_QUANTITY = re.compile(
    rf"\s*(?P<sign>[-+]?)\s*(?:(?P<num>{_NUMBER})\s*\*?\s*)?(?P<pi>pi)?"
    rf"(?:\s*/\s*(?P<den>{_NUMBER}))?\s*(?P<unit>[a-z°/]+)?\s*\Z"
)
MAX_PROFILE = 1 << 20
"""Largest profile file (bytes)."""
_LEADING_ZERO = re.compile(r"[-+]?0[0-9]")  # 0123: octal in YAML 1.1, decimal in 1.2
ANGLE_UNITS = {None: 1.0, "rad": 1.0, "deg": math.pi / 180.0, "°": math.pi / 180.0}
RATE_UNITS = {None: 1.0, "rad/s": 1.0, "deg/s": math.pi / 180.0, "°/s": math.pi / 180.0}


@dataclass(frozen=True)
class Profile:
    """A validated profile; ``sha256`` is the hash of the file's bytes."""

    name: str
    maneuver: Maneuver
    planner: PlannerConfig
    source: str
    sha256: str
    description: str = ""
    firmware: FirmwareConfig = FirmwareConfig()
    bus: BusConfig = BusConfig()
    library: LibrarySpec | None = None
    """The maneuver library's grid, for a library profile."""

    def with_overrides(self, seed: int | None = None, method: str | None = None) -> Profile:
        cfg = self.planner
        if seed is not None:
            cfg = replace(cfg, pso=replace(cfg.pso, seed=seed))
        if method is not None:
            cfg = replace(cfg, method=method)
        return replace(self, planner=cfg)


class _Reader:
    """Walks a composed YAML node tree, reporting errors with file and line."""

    def __init__(self, source: str) -> None:
        self.source = source
        self._constructor = yaml.constructor.SafeConstructor()

    def fail(self, node, path: str, message: str):
        line = node.start_mark.line + 1 if node is not None else 1
        where = f"{path}: " if path else ""  # a key may be any text: printed as one line
        raise ProfileError(escaped(f"{self.source}:{line}: {where}{message}"))

    def mapping(self, node, path: str, required: tuple[str, ...], optional: tuple[str, ...] = ()):
        if not isinstance(node, yaml.MappingNode):
            self.fail(node, path, f"expected a mapping of keys, got {self._describe(node)}")
        known = required + optional
        found: dict[str, object] = {}
        for key_node, value_node in node.value:
            key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
            sub = f"{path}.{key}" if path else str(key)
            if key not in known:
                close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                self.fail(key_node, sub, f"unknown key{hint}; expected one of {', '.join(known)}")
            if key in found:
                self.fail(key_node, sub, "key given twice")
            found[key] = value_node
        for key in required:
            if key not in found:
                sub = f"{path}.{key}" if path else key
                self.fail(node, sub, "missing (required)")
        return found

    def _describe(self, node) -> str:
        if isinstance(node, yaml.MappingNode):
            return "a mapping"
        if isinstance(node, yaml.SequenceNode):
            return "a list"
        return f"{node.value!r}" if node.value != "" else "nothing"

    def _untaggable(self, node, path: str, exc: Exception):
        tag = node.tag.removeprefix("tag:yaml.org,2002:")
        problem = getattr(exc, "problem", None) or f"{type(exc).__name__}: {exc}"
        self.fail(node, path, f"cannot read {shown(node.value)} as !!{tag} ({problem})")

    def scalar(self, node, path: str):
        """The node's value; plain numbers and booleans that YAML 1.1 (PyYAML) and 1.2
        read differently are refused: 01000 (octal in 1.1, 1000 in 1.2), 1:30
        (sexagesimal in 1.1), 1_000, yes/no/on/off (booleans in 1.1 only)."""
        if not isinstance(node, yaml.ScalarNode):
            self.fail(node, path, f"expected a single value, got {self._describe(node)}")
        text = node.value
        try:
            value = self._constructor.construct_object(node)
        except ValueError as exc:
            if not text.lstrip("+-").replace("_", "").isdigit():
                self._untaggable(node, path, exc)
            self.fail(node, path, f"{shown(text)}: a number beyond float range")  # > 4300 digits
        except Exception as exc:  # an explicit tag it cannot take: !!python/..., !!float abc
            self._untaggable(node, path, exc)
        if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 1024:
            self.fail(node, path, f"{shown(text)}: a number beyond float range")  # 0x...
        if node.style is None and not isinstance(value, str) and value is not None:
            if isinstance(value, bool) and text.lower() not in ("true", "false"):
                self.fail(
                    node,
                    path,
                    f"{text!r} is a boolean only in YAML 1.1: write true "
                    f"or false (or quote it for text)",
                )
            if (
                isinstance(value, (int, float))
                and not isinstance(value, bool)
                and (":" in text or "_" in text or _LEADING_ZERO.match(text))
            ):
                self.fail(
                    node,
                    path,
                    f"{text!r} reads differently in YAML 1.1 and 1.2 (octal, sexagesimal"
                    f" or digit groups): write the number in plain decimal",
                )
        return value

    def is_null(self, node) -> bool:
        return isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null"

    def number(self, node, path: str, *, units=None) -> float:
        """A number (or a quantity with one of ``units``); its range is checked where the
        value is used (the dataclasses), see :meth:`make`."""
        value = self.scalar(node, path)
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            # None, and what YAML reads as a date or timestamp (2024-01-01)
            self.fail(node, path, f"expected a number, got {node.value or 'nothing'!r}")
        if isinstance(value, str):
            value = self._quantity(node, path, value, units or {None: 1.0})
        try:
            value = float(value)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            self.fail(node, path, f"must be finite, got {shown(node.value)}")
        return value

    def _quantity(self, node, path: str, text: str, units: dict) -> float:
        m = _QUANTITY.match(text.lower())
        if m is None or (m["num"] is None and m["pi"] is None):
            self.fail(node, path, f"expected a number, got {text!r}")
        if m["unit"] not in units:
            allowed = ", ".join(u for u in units if u)
            what = f"unknown unit {m['unit']!r}" if m["unit"] else "a unit is required"
            self.fail(
                node,
                path,
                f"{what} in {text!r}"
                + (f"; use {allowed}" if allowed else "; give a plain number (SI)"),
            )
        value = float(m["num"]) if m["num"] is not None else 1.0
        if m["pi"]:
            value *= math.pi
        if m["den"] is not None:
            den = float(m["den"])
            if den == 0.0:
                self.fail(node, path, f"division by zero in {text!r}")
            value /= den
        if m["sign"] == "-":
            value = -value
        return value * units[m["unit"]]

    def integer(self, node, path: str) -> int:
        value = self.scalar(node, path)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(node, path, f"expected a whole number, got {node.value!r}")
        return value

    def checked(self, check, node, path: str, value):
        """``check(path, value)`` (a :mod:`hopper_fw.checks` function), reported at ``node``."""
        try:
            return check(path, value)
        except InputError as exc:
            self.fail(node, path, exc.detail)

    def make(self, cls, kw: dict, nodes: dict, node, path: str):
        """``cls(**kw)``; an :class:`InputError` it raises is reported at the YAML node
        of its ``key`` (``nodes[key]``, else the section's ``node``), as ``path.key``."""
        try:
            return cls(**kw)
        except InputError as exc:
            where = f"{path}.{exc.key}" if exc.key else path
            self.fail(nodes.get(exc.key, node), where, exc.detail)

    def boolean(self, node, path: str) -> bool:
        value = self.scalar(node, path)
        if not isinstance(value, bool):
            self.fail(node, path, f"expected true or false, got {node.value!r}")
        return value

    def choice(self, node, path: str, options: tuple[str, ...]) -> str:
        value = self.scalar(node, path)
        if value not in options:
            close = difflib.get_close_matches(str(value), options, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            self.fail(node, path, f"expected one of {', '.join(options)}, got {value!r}{hint}")
        return value

    def pair(self, node, path: str, **kw) -> tuple[float, float]:
        if not isinstance(node, yaml.SequenceNode) or len(node.value) != 2:
            self.fail(
                node,
                path,
                f"expected a list of two numbers [low, high], got {self._describe(node)}",
            )
        lo, hi = (self.number(v, f"{path}[{i}]", **kw) for i, v in enumerate(node.value))
        return lo, hi


def parse_profile(text: str, source: str = "<profile>") -> Profile:
    """Validates profile text; raises :class:`ProfileError` naming file, line and key."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:
        raise ProfileError(f"{source}: nested too deeply to be a profile") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ProfileError(f"{where}: YAML syntax error: {problem}") from None
    r = _Reader(source)
    if root is None:
        raise ProfileError(f"{source}:1: the profile is empty")
    top = r.mapping(
        root,
        "",
        ("name", "robot", "maneuver"),
        ("description", "limits", "planner", "firmware", "bus", "library"),
    )
    name = r.checked(c_name, top["name"], "name", r.scalar(top["name"], "name"))
    description = ""
    if "description" in top:
        given = str(r.scalar(top["description"], "description"))
        description = r.checked(comment_text, top["description"], "description", given)

    rb = r.mapping(top["robot"], "robot", ("body_inertia", "leg_mass", "upper_leg_length"))
    robot = r.make(
        Robot, {k: r.number(v, f"robot.{k}") for k, v in rb.items()}, rb, top["robot"], "robot"
    )

    mv = r.mapping(top["maneuver"], "maneuver", ("duration", "start", "goal"))
    where = {"duration": (mv["duration"], "maneuver.duration")}
    states = {}
    for which in ("start", "goal"):
        st = r.mapping(mv[which], f"maneuver.{which}", STATE_NAMES)
        values = {
            "psi": r.number(st["psi"], f"maneuver.{which}.psi", units=ANGLE_UNITS),
            "l": r.number(st["l"], f"maneuver.{which}.l"),
            "theta": r.number(st["theta"], f"maneuver.{which}.theta", units=ANGLE_UNITS),
        }
        states[which] = r.make(State, values, st, mv[which], f"maneuver.{which}")
        where[f"{which}.l"] = (st["l"], f"maneuver.{which}.l")
    limits, limit_nodes = _limits(r, top.get("limits"))
    where["l_range"] = (limit_nodes.get("l_range", top.get("limits")), "limits.l_range")
    planner = _planner(r, top.get("planner"), robot)
    duration = r.number(mv["duration"], "maneuver.duration")
    try:
        maneuver = Maneuver(
            robot,
            duration,
            states["start"],
            states["goal"],
            limits,
        )
    except InputError as exc:
        node, path = where.get(exc.key, (top["maneuver"], "maneuver"))
        r.fail(node, path, exc.detail)
    firmware = _firmware(r, top.get("firmware"))
    try:  # a build this long could not be compiled: say so now, not after planning
        check_ticks(maneuver.duration, firmware.rate_hz)
    except InputError as exc:
        node = _node_at(top.get("firmware"), ["rate_hz"])
        r.fail(node or mv["duration"], "firmware.rate_hz", exc.detail)
    bus = _bus(r, top.get("bus"))
    library = _library(r, top.get("library"), maneuver, firmware)
    try:  # a format no plan of these maneuvers builds with: said now, not after planning
        corners = [maneuver] if library is None else library.corners(maneuver)
        check_formats(corners, firmware, library is None or library.storage != "tables")
    except InputError as exc:
        node = _node_at(top.get("firmware"), exc.key.split("."))
        r.fail(node or mv["duration"], f"firmware.{exc.key}", exc.detail)
    digest = hashlib.sha256(text.encode()).hexdigest()
    return Profile(name, maneuver, planner, source, digest, description, firmware, bus, library)


def _node_at(node, keys: list[str]):
    """The YAML node at ``keys`` below the mapping ``node`` (the deepest one there is), or
    None where the first is missing."""
    found = None
    for key in keys:
        if not isinstance(node, yaml.MappingNode):
            break
        node = next((v for k, v in node.value if getattr(k, "value", None) == key), None)
        if node is None:
            break
        found = node
    return found


def _library(r: _Reader, node, maneuver: Maneuver, firmware: FirmwareConfig):
    """The ``library`` section (None without one): the grid, checked at its corners."""
    if node is None or r.is_null(node):
        return None
    lib = r.mapping(node, "library", ("grid",), ("gaps", "storage"))
    grid = r.mapping(lib["grid"], "library.grid", (), GRID_KEYS)
    if not grid:
        r.fail(lib["grid"], "library.grid", "expected one or more of " + ", ".join(GRID_KEYS))
    axes = []
    for key, sub in grid.items():
        path = f"library.grid.{key}"
        spec = r.mapping(sub, path, ("from", "to", "steps"))
        units = ANGLE_UNITS if key in ANGLE_KEYS else None
        args = {
            "key": key,
            "start": r.number(spec["from"], f"{path}.from", units=units),
            "stop": r.number(spec["to"], f"{path}.to", units=units),
            "steps": r.integer(spec["steps"], f"{path}.steps"),
        }
        nodes = {"from": spec["from"], "to": spec["to"], "steps": spec["steps"]}
        if not math.isfinite(args["stop"] - args["start"]):  # before any value is computed
            span = f"the span to it from {args['start']!r} is beyond float range"
            r.fail(spec["to"], f"{path}.to", span)
        axes.append(r.make(GridAxis, args, nodes, sub, path))
    kw = {"axes": tuple(axes)}
    if "gaps" in lib:
        kw["gaps"] = r.choice(lib["gaps"], "library.gaps", GAPS)
    if "storage" in lib:
        kw["storage"] = r.choice(lib["storage"], "library.storage", STORAGES)
    spec = r.make(LibrarySpec, kw, lib, node, "library")
    try:  # every grid point is a maneuver that can be compiled: said now, not after planning
        spec.check(maneuver)
        for axis in spec.axes:
            if axis.key == "duration":
                for value in axis.values():  # each must compile: a whole number of ticks
                    tick_count(float(value), firmware.rate_hz)
    except InputError as exc:
        r.fail(lib["grid"], "library.grid", exc.detail)
    if spec.storage == "tables":  # the grid varies no duration (LibrarySpec)
        try:
            check_table_bytes(spec.count, tick_count(maneuver.duration, firmware.rate_hz))
        except InputError as exc:
            r.fail(lib["storage"], "library.storage", exc.detail)
    return spec


def _protocol_settings(r: _Reader, node, path: str, cls):
    """A protocol's own section, ``cls`` (a ProtocolSettings dataclass) read field by field."""
    keys = dataclasses.fields(cls)
    section = r.mapping(node, path, (), tuple(f.name for f in keys))
    args = {}
    for f in keys:
        if f.name not in section:
            continue
        sub, where = section[f.name], f"{path}.{f.name}"
        if f.default is None and r.is_null(sub):
            continue  # an optional setting left out (null)
        if "choices" in f.metadata:
            args[f.name] = r.choice(sub, where, f.metadata["choices"])
        elif f.type in ("int", int):  # the annotation, a string under postponed evaluation
            args[f.name] = r.integer(sub, where)
        else:
            args[f.name] = r.number(sub, where)
    return r.make(cls, args, section, node, path)


def _bus(r: _Reader, node) -> BusConfig:
    if node is None or r.is_null(node):
        return BusConfig()
    sections = {e.name: e.load("settings") for e in PROTOCOLS.values() if e.settings}
    b = r.mapping(
        node,
        "bus",
        (),
        (
            "protocol",
            "bitrate",
            "heartbeat_timeout",
            "axes",
            "estop_on_abort",
            "interface",
            "channel",
            "data_bitrate",
            *sections,
        ),
    )
    kw: dict[str, object] = {}
    for name, cls in sections.items():
        if name in b and not r.is_null(b[name]):
            kw[name] = _protocol_settings(r, b[name], f"bus.{name}", cls)
    if "protocol" in b:
        kw["protocol"] = r.choice(b["protocol"], "bus.protocol", tuple(PROTOCOLS))
    if "bitrate" in b:
        kw["bitrate"] = r.integer(b["bitrate"], "bus.bitrate")
    if "data_bitrate" in b and not r.is_null(b["data_bitrate"]):
        kw["data_bitrate"] = r.integer(b["data_bitrate"], "bus.data_bitrate")
    if "heartbeat_timeout" in b:
        kw["heartbeat_timeout"] = r.number(b["heartbeat_timeout"], "bus.heartbeat_timeout")
    if "estop_on_abort" in b:
        kw["estop_on_abort"] = r.boolean(b["estop_on_abort"], "bus.estop_on_abort")
    for key in ("interface", "channel"):
        if key in b and not r.is_null(b[key]):
            given = str(r.scalar(b[key], f"bus.{key}"))
            kw[key] = r.checked(one_line, b[key], f"bus.{key}", given)
    if "axes" in b:
        ax = r.mapping(b["axes"], "bus.axes", (), AXES)
        extra = {"psi": "gear_ratio", "l": "lead"}
        for name, sub in ax.items():
            path = f"bus.axes.{name}"
            spec = r.mapping(
                sub, path, ("node",), (extra[name], "increments_per_rev", "velocity_unit")
            )
            args = {"node": r.integer(spec["node"], f"{path}.node")}
            if extra[name] in spec:
                args[extra[name]] = r.number(spec[extra[name]], f"{path}.{extra[name]}")
            if "increments_per_rev" in spec:
                args["increments_per_rev"] = r.integer(
                    spec["increments_per_rev"], f"{path}.increments_per_rev"
                )
            if "velocity_unit" in spec:
                args["velocity_unit"] = r.choice(
                    spec["velocity_unit"], f"{path}.velocity_unit", VELOCITY_UNITS
                )
            kw[name] = r.make(AxisBus, args, spec, sub, path)
    try:
        return BusConfig(**kw)
    except InputError as exc:  # at its key's line, e.g. axes.psi.node
        at = _node_at(node, exc.key.split(".")) if exc.key else None
        r.fail(at or node, f"bus.{exc.key}" if exc.key else "bus", exc.detail)


def _firmware(r: _Reader, node) -> FirmwareConfig:
    if node is None or r.is_null(node):
        return FirmwareConfig()
    fw = r.mapping(node, "firmware", (), ("rate_hz", "axes", "replan"))
    kw: dict[str, object] = {}
    if "rate_hz" in fw:
        kw["rate_hz"] = r.integer(fw["rate_hz"], "firmware.rate_hz")
    if "replan" in fw:
        kw["replan"] = r.boolean(fw["replan"], "firmware.replan")
    if "axes" in fw:
        ax = r.mapping(fw["axes"], "firmware.axes", (), AXES)
        for name, sub in ax.items():
            path = f"firmware.axes.{name}"
            spec = r.mapping(sub, path, (), ("type", "lsb"))
            args = {}
            if "type" in spec:
                args["type"] = r.choice(spec["type"], f"{path}.type", tuple(INT_TYPES))
            if "lsb" in spec and not (
                isinstance(spec["lsb"], yaml.ScalarNode) and spec["lsb"].value == "auto"
            ):
                args["lsb"] = r.number(spec["lsb"], f"{path}.lsb")
            kw[name] = r.make(AxisFormat, args, spec, sub, path)
    return r.make(FirmwareConfig, kw, fw, node, "firmware")


def _limits(r: _Reader, node) -> tuple[Limits, dict]:
    """The limits and the YAML nodes of their keys."""
    if node is None or r.is_null(node):
        return Limits(), {}
    lm = r.mapping(node, "limits", (), ("psi_rate", "l_rate", "l_range"))
    kw: dict[str, object] = {}
    if "psi_rate" in lm and not r.is_null(lm["psi_rate"]):
        kw["psi_rate"] = r.number(lm["psi_rate"], "limits.psi_rate", units=RATE_UNITS)
    if "l_rate" in lm and not r.is_null(lm["l_rate"]):
        kw["l_rate"] = r.number(lm["l_rate"], "limits.l_rate")
    if "l_range" in lm and not r.is_null(lm["l_range"]):
        kw["l_range"] = r.pair(lm["l_range"], "limits.l_range")
    return r.make(Limits, kw, lm, node, "limits"), lm


def _planner(r: _Reader, node, robot: Robot) -> PlannerConfig:
    if node is None or r.is_null(node):
        return PlannerConfig()
    keys = ("method", "parametrization", "pso", "penalty", "refine", "robust")
    pl = r.mapping(node, "planner", (), keys)
    kw: dict[str, object] = {}
    if "method" in pl:
        kw["method"] = r.choice(pl["method"], "planner.method", METHODS)
    if "penalty" in pl:
        kw["penalty"] = r.number(pl["penalty"], "planner.penalty")
    if "parametrization" in pl:
        kw["parametrization"] = _parametrization(r, pl["parametrization"])
    if "pso" in pl:
        kw["pso"] = _pso(r, pl["pso"])
    if "refine" in pl:
        rf = r.mapping(pl["refine"], "planner.refine", (), ("starts",))
        args = (
            {"starts": r.integer(rf["starts"], "planner.refine.starts")} if "starts" in rf else {}
        )
        kw["refine"] = r.make(RefineOptions, args, rf, pl["refine"], "planner.refine")
    if "robust" in pl and not r.is_null(pl["robust"]):
        kw["robust"] = _robust(r, pl["robust"], robot)
    return r.make(PlannerConfig, kw, pl, node, "planner")


def _robust(r: _Reader, node, robot: Robot) -> RobustOptions:
    """``planner.robust``: the box (each half-width absolute, SI, or ``x %`` of the
    robot's value) and a tolerance (an angle) or a weight; checked against the robot."""
    path = "planner.robust"
    rb = r.mapping(node, path, (), ("inertia_ratio", "upper_leg_length", "tolerance", "weight"))
    kw: dict[str, object] = {}
    relative = []
    for key in ("inertia_ratio", "upper_leg_length"):
        if key in rb:
            kw[key], share = _spread(r, rb[key], f"{path}.{key}")
            if share:
                relative.append(key)
    kw["relative"] = tuple(relative)
    if "tolerance" in rb:
        kw["tolerance"] = r.number(rb["tolerance"], f"{path}.tolerance", units=ANGLE_UNITS)
    if "weight" in rb:
        kw["weight"] = r.number(rb["weight"], f"{path}.weight")
    options = r.make(RobustOptions, kw, rb, node, path)
    try:
        options.box(robot.body_inertia / robot.leg_mass, robot.upper_leg_length)
    except InputError as exc:
        r.fail(rb.get(exc.key, node), f"{path}.{exc.key}", exc.detail)
    return options


def _spread(r: _Reader, node, path: str) -> tuple[float, bool]:
    """A half-width: a number (SI) or ``x %`` (a fraction of the value, relative)."""
    value = r.scalar(node, path)
    if isinstance(value, str) and value.strip().endswith("%"):
        text = value.strip()[:-1].strip()
        if not re.fullmatch(_NUMBER, text):
            r.fail(node, path, f"expected a number before '%', got {value!r}")
        return float(text) / 100.0, True
    return r.number(node, path), False


def _parametrization(r: _Reader, node) -> Parametrization:
    path = "planner.parametrization"
    pm = r.mapping(node, path, (), ("basis", "segments", "degree", "smooth_ends"))
    kw: dict[str, object] = {}
    if "basis" in pm:
        kw["basis"] = r.choice(pm["basis"], f"{path}.basis", BASES)
    if "smooth_ends" in pm:
        kw["smooth_ends"] = r.boolean(pm["smooth_ends"], f"{path}.smooth_ends")
    if "segments" in pm:
        kw["segments"] = (
            None if r.is_null(pm["segments"]) else r.integer(pm["segments"], f"{path}.segments")
        )
    if "degree" in pm:
        kw["degree"] = r.integer(pm["degree"], f"{path}.degree")
    return r.make(Parametrization, kw, pm, node, path)


def _pso(r: _Reader, node) -> PSOOptions:
    path = "planner.pso"
    fields = ("particles", "iterations", "c1", "c2", "inertia", "bounds", "velocity_clamp", "seed")
    ps = r.mapping(node, path, (), fields)
    kw: dict[str, object] = {}
    for key in ("particles", "iterations", "seed"):
        if key in ps:
            kw[key] = r.integer(ps[key], f"{path}.{key}")
    for key in ("c1", "c2"):
        if key in ps:
            kw[key] = r.number(ps[key], f"{path}.{key}")
    for key in ("inertia", "bounds"):
        if key in ps:
            kw[key] = r.pair(ps[key], f"{path}.{key}")
    if "velocity_clamp" in ps and not r.is_null(ps["velocity_clamp"]):
        kw["velocity_clamp"] = r.number(ps["velocity_clamp"], f"{path}.velocity_clamp")
    return r.make(PSOOptions, kw, ps, node, path)


def load_profile(path: str | Path) -> Profile:
    """Reads and validates a profile file."""
    try:
        data = read_input(path, "profile", MAX_PROFILE)
    except InputError as exc:
        raise ProfileError(str(exc)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: not a UTF-8 text file") from None
    return parse_profile(text, str(path))
