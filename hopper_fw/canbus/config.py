"""The profile's ``bus`` section and the streamer's options."""

from __future__ import annotations

from dataclasses import dataclass, field

from hopper_fw.canbus import mit
from hopper_fw.canbus.registry import lookup
from hopper_fw.checks import real, whole
from hopper_fw.errors import InputError

LOG_FORMATS = ("candump", "asc", "blf", "csv", "trc")
"""Log formats of ``stream --log``: candump (can-utils' -L form) unless asked otherwise."""
VELOCITY_UNITS = ("inc/s", "rpm")
"""Units of a CiA 402 drive's target velocity 0x60FF: encoder increments per second (the
profile's own unit without a factor group), or motor revolutions per minute (e.g. Maxon
EPOS4's default)."""
CIA402_MODES = {"csv": 9, "pv": 3}
"""Modes of operation 0x6060: Cyclic Synchronous Velocity (9), Profile Velocity (3)."""
ODRIVE_INPUT_MODES = ("passthrough", "vel_ramp")
"""Input modes of ODrive velocity control this project drives (CANSimple values 1, 2)."""


@dataclass(frozen=True)
class AxisBus:
    """One motor driver: node id (its range is the protocol's, checked by
    :class:`BusConfig`); odrive and cia402: gear_ratio (motor turns per joint
    turn, psi) or lead (metres of extension per motor turn, l); cia402: encoder
    increments per motor revolution and the unit of target velocity."""

    node: int
    gear_ratio: float = 1.0
    lead: float = 1.0
    increments_per_rev: int = 4096
    velocity_unit: str = "inc/s"

    def __post_init__(self) -> None:
        whole("node", self.node, 0)
        whole("increments_per_rev", self.increments_per_rev, 1, 2**31 - 1)
        if self.velocity_unit not in VELOCITY_UNITS:
            raise InputError(
                f"expected one of {', '.join(VELOCITY_UNITS)}, got {self.velocity_unit!r}",
                "velocity_unit",
            )
        # ranges in which every ODrive conversion (float32 rev/s) stays finite and exact
        real("gear_ratio", self.gear_ratio, 1e-6, 1e6)  # motor turns per joint turn
        real("lead", self.lead, 1e-9, 1e3)  # metres per motor turn


class ProtocolSettings:
    """A protocol's own settings (the profile's ``bus.<protocol>`` section).  The profile
    reader reads each field by its type: a whole number (``int``), a number, or one of
    the field's ``metadata["choices"]``."""

    def check_bus(self, bus: BusConfig) -> None:
        """Raises InputError when ``bus``, of this protocol, does not fit these settings."""
        return None


@dataclass(frozen=True)
class OdriveConfig(ProtocolSettings):
    """ODrive specifics (the profile's ``bus.odrive``): the input mode selected with
    velocity control ("passthrough", or "vel_ramp"), and for vel_ramp the ramp rate
    configured on the drive (``controller.config.vel_ramp_rate``, motor rev/s^2), which
    the pre-flight checks every step of the table against (CANSimple cannot set it); the
    drive's heartbeat period (``axis.config.can.heartbeat_msg_rate_ms``, ms; ODrive's
    default 100), against which the streamer tells two drives on one node apart."""

    input_mode: str = field(default="passthrough", metadata={"choices": ODRIVE_INPUT_MODES})
    vel_ramp_rate: float | None = None
    heartbeat_ms: int = 100

    def __post_init__(self) -> None:
        if self.input_mode not in ODRIVE_INPUT_MODES:
            raise InputError(
                f"expected one of {', '.join(ODRIVE_INPUT_MODES)}, got {self.input_mode!r}",
                "input_mode",
            )
        if self.input_mode == "vel_ramp":
            if self.vel_ramp_rate is None:
                raise InputError(
                    "vel_ramp needs the drive's vel_ramp_rate (rev/s^2)", "vel_ramp_rate"
                )
            real("vel_ramp_rate", self.vel_ramp_rate, 0.0, 1e9, open_low=True)
        elif self.vel_ramp_rate is not None:
            raise InputError("only with input_mode: vel_ramp", "vel_ramp_rate")
        whole("heartbeat_ms", self.heartbeat_ms, 1, 65535)

    def check_bus(self, bus: BusConfig) -> None:
        """The drives' heartbeat (``heartbeat_ms``) must come within the streamer's
        ``heartbeat_timeout`` (s)."""
        _heartbeat_within(self.heartbeat_ms, bus)


@dataclass(frozen=True)
class Cia402Config(ProtocolSettings):
    """CiA 402 specifics (the profile's ``bus.cia402``): the mode of operation ("csv":
    Cyclic Synchronous Velocity, "pv": Profile Velocity), every how many SYNCs the
    drives send their TPDOs (statusword and position, velocity), and the producer
    heartbeat time written to 0x1017 (ms)."""

    mode: str = field(default="csv", metadata={"choices": tuple(CIA402_MODES)})
    tpdo_every: int = 10
    heartbeat_ms: int = 100

    def __post_init__(self) -> None:
        if self.mode not in CIA402_MODES:
            raise InputError(f"expected csv or pv, got {self.mode!r}", "mode")
        whole("tpdo_every", self.tpdo_every, 1, 240)  # synchronous transmission types
        whole("heartbeat_ms", self.heartbeat_ms, 1, 65535)

    def check_bus(self, bus: BusConfig) -> None:
        """The drives' heartbeat (``heartbeat_ms``) must come within the streamer's
        ``heartbeat_timeout`` (s)."""
        _heartbeat_within(self.heartbeat_ms, bus)


MIT_MOTORS = (*mit.PRESETS, "custom")
"""``bus.mit.motor``: a named preset of the motors' ranges, or custom (the five maxima given)."""
MIT_MAXIMA = ("p_max", "v_max", "kp_max", "kd_max", "t_max")


@dataclass(frozen=True)
class MitConfig(ProtocolSettings):
    """MIT-mode specifics (the profile's ``bus.mit``), for both motors:

    ``motor``: the preset whose ranges the firmware maps its fields onto (``custom``: give
    ``p_max`` rad, ``v_max`` rad/s, ``kp_max`` Nm/rad, ``kd_max`` Nm s/rad and ``t_max``
    Nm, each range [-max, max], kp and kd [0, max], as Katz's firmware has them);
    ``kd``: the damping gain of every streamed tick (Nm s/rad, > 0); ``kp``: the position
    gain of every streamed tick (Nm/rad; 0, the default: velocity only; > 0: position
    feed-forward, p_des the integrated plan); ``hold_kp``: the position gain of the rest
    frames at both ends (Nm/rad, > 0); ``master_id``: the ID the motors reply on
    (Katz's CAN_MASTER, 0 by default).
    """

    motor: str = field(default="AK80-6 V1.1", metadata={"choices": MIT_MOTORS})
    kd: float = 1.0
    kp: float = 0.0
    hold_kp: float = 20.0
    master_id: int = 0
    p_max: float | None = None
    v_max: float | None = None
    kp_max: float | None = None
    kd_max: float | None = None
    t_max: float | None = None

    def __post_init__(self) -> None:
        if self.motor not in MIT_MOTORS:
            raise InputError(f"expected one of {', '.join(MIT_MOTORS)}, got {self.motor!r}",
                             "motor")  # fmt: skip
        given = [k for k in MIT_MAXIMA if getattr(self, k) is not None]
        if self.motor == "custom":
            missing = [k for k in MIT_MAXIMA if k not in given]
            if missing:
                raise InputError(f"motor: custom needs {', '.join(missing)}", missing[0])
            for k in MIT_MAXIMA:
                real(k, getattr(self, k), 0.0, 1e6, open_low=True)
        elif given:
            raise InputError(f"only with motor: custom (the preset {self.motor!r} has its own)",
                             given[0])  # fmt: skip
        whole("master_id", self.master_id, 0, 0x7FF)
        r = self.ranges()
        real("kd", self.kd, 0.0, r.kd_max, open_low=True)
        real("kp", self.kp, 0.0, r.kp_max)
        real("hold_kp", self.hold_kp, 0.0, r.kp_max, open_low=True)
        for key, name in (("kd", "kd"), ("kp", "kp"), ("hold_kp", "kp")):
            value = getattr(self, key)
            lo, hi, bits = r.field(name)
            step = (hi - lo) / ((1 << bits) - 1)
            if value > 0 and mit.nearest_code(value, lo, hi, bits) == 0:
                raise InputError(
                    f"{value:g} is below half the motor's {bits}-bit {name} step ({step:.4g}):"
                    f" it would be sent as 0",
                    key,
                )

    def gains_sent(self) -> dict[str, float]:
        """kd, kp and hold_kp as the motor's 12-bit codes carry them."""
        r = self.ranges()
        return {
            key: mit.decode_value(mit.nearest_code(getattr(self, key), *r.field(name)),
                                  *r.field(name))
            for key, name in (("kd", "kd"), ("kp", "kp"), ("hold_kp", "kp"))
        }  # fmt: skip

    def ranges(self) -> mit.MitRanges:
        if self.motor != "custom":
            return mit.PRESETS[self.motor]
        return mit.MitRanges(-self.p_max, self.p_max, -self.v_max, self.v_max, 0.0,
                             self.kp_max, 0.0, self.kd_max, -self.t_max, self.t_max)  # fmt: skip

    def check_bus(self, bus: BusConfig) -> None:
        """The motors reply on ``master_id``: no motor may have that id."""
        for name in ("psi", "l"):
            if bus.axis(name).node == self.master_id:
                raise InputError(
                    f"node {self.master_id} is bus.mit.master_id, the ID the motors reply on",
                    f"axes.{name}.node",
                )


@dataclass(frozen=True)
class MoteusConfig(ProtocolSettings):
    """moteus specifics (the profile's ``bus.moteus``): ``accel_limit``, the acceleration
    limit sent with every command (motor rev/s^2; None: not sent, the controller's own
    ``servo.default_accel_limit`` applies, unlimited as shipped), against which the
    pre-flight checks every step of the table."""

    accel_limit: float | None = None

    def __post_init__(self) -> None:
        if self.accel_limit is not None:
            real("accel_limit", self.accel_limit, 0.0, 1e9, open_low=True)


def _heartbeat_within(heartbeat_ms: int, bus: BusConfig) -> None:
    """InputError when drives that send a heartbeat every ``heartbeat_ms`` would miss
    ``bus.heartbeat_timeout``."""
    if heartbeat_ms / 1e3 >= bus.heartbeat_timeout:
        raise InputError(
            f"the drives' heartbeat every {heartbeat_ms} ms must come"
            f" within heartbeat_timeout {bus.heartbeat_timeout} s",
            "heartbeat_timeout",
        )


HEARTBEAT_TIMEOUT_MAX = 10.0
"""Longest heartbeat timeout (s) a profile may set: beyond it a dead driver would go
unnoticed for most of a maneuver."""
BITRATES = (1000, 1_000_000)
"""Nominal bitrates (bit/s) of CAN (classic, and CAN-FD's arbitration phase)."""
DATA_BITRATES = (1_000_000, 8_000_000)
"""CAN-FD data-phase bitrates (bit/s) this project takes (moteus runs 5 Mbit/s)."""
DEFAULT_DATA_BITRATE = 5_000_000


@dataclass(frozen=True)
class BusConfig:
    """Protocol, nominal bitrate (for the bus-load check), heartbeat timeout (s), axes;
    ``data_bitrate``: a CAN-FD protocol's data-phase bitrate (bit/s; None: 5 Mbit/s);
    ``estop_on_abort``: after an abort's zero setpoints, also send Estop (odrive; the
    profile's ``bus.estop_on_abort``, or ``stream --estop``)."""

    protocol: str = "hopper"
    bitrate: int = 1_000_000
    heartbeat_timeout: float = 0.3
    psi: AxisBus = field(default_factory=lambda: AxisBus(1, gear_ratio=10.0))
    l: AxisBus = field(default_factory=lambda: AxisBus(2, lead=0.01))
    estop_on_abort: bool = False
    interface: str | None = None
    channel: str | None = None
    odrive: OdriveConfig = field(default_factory=OdriveConfig)
    cia402: Cia402Config = field(default_factory=Cia402Config)
    mit: MitConfig = field(default_factory=MitConfig)
    moteus: MoteusConfig = field(default_factory=MoteusConfig)
    data_bitrate: int | None = None

    def __post_init__(self) -> None:
        entry = lookup(self.protocol)  # InputError naming the protocols
        whole("bitrate", self.bitrate, *BITRATES)
        if self.data_bitrate is not None:
            if not entry.fd:
                raise InputError(
                    f"only for a CAN-FD protocol (moteus); {self.protocol} sends classic frames",
                    "data_bitrate",
                )
            whole("data_bitrate", self.data_bitrate, *DATA_BITRATES)  # >= any nominal
        # a dead driver must be noticed: at most HEARTBEAT_TIMEOUT_MAX seconds
        real("heartbeat_timeout", self.heartbeat_timeout, 0.0, HEARTBEAT_TIMEOUT_MAX, open_low=True)
        period = entry.heartbeat_period
        if period is not None and not self.heartbeat_timeout > period:
            raise InputError(
                f"the {self.protocol} drivers' heartbeat comes every {period:g} s: the timeout"
                f" must be longer, got {self.heartbeat_timeout!r}",
                "heartbeat_timeout",
            )
        if self.estop_on_abort and not entry.estop:
            raise InputError(
                f"protocol {self.protocol} has no Estop (only odrive's drives take one)",
                "estop_on_abort",
            )
        settings = self.settings()
        if settings is not None:
            settings.check_bus(self)
        for name in ("psi", "l"):  # each frame ID the protocol's, and no two the same
            problem = entry.check_node(self.axis(name).node)
            if problem is not None:
                raise InputError(problem, f"axes.{name}.node")
        if self.psi.node == self.l.node:
            raise InputError(
                f"psi and l need different nodes, both are {self.psi.node}", "axes.l.node"
            )

    def axis(self, name: str) -> AxisBus:
        return {"psi": self.psi, "l": self.l}[name]

    @property
    def fd_data_bitrate(self) -> int:
        """The CAN-FD data-phase bitrate (bit/s): ``data_bitrate``, or 5 Mbit/s."""
        return self.data_bitrate or DEFAULT_DATA_BITRATE

    def settings(self) -> ProtocolSettings | None:
        """The protocol's own settings (the field named after it), None without any."""
        return getattr(self, self.protocol) if lookup(self.protocol).settings else None


@dataclass(frozen=True)
class StreamOptions:
    """How the streamer runs.

    ``late_abort``: a tick that starts later than this (s) aborts the run;
    ``late_threshold``: lateness (s) from which a tick counts as late;
    ``max_bus_load``: the pre-flight refuses a heavier worst-case load (fraction);
    ``arm_timeout``: how long to wait for heartbeats and for the drivers to arm (s);
    ``start_delay``: time from arming to tick 0 (s);
    ``spin``: the streamer sleeps until this long (s) before each deadline and
    polls the clock for the rest (capped at a quarter of the period; 0: sleep only);
    ``cpu_latency_us``: CPU wake-up latency requested from the kernel's PM QoS
    (/dev/cpu_dma_latency, needs root) for the run, None to leave it alone;
    ``stop_deadline``: how long (s) the safe stop keeps trying to put its frames on a
    bus that does not take them (down, full) before it says it could not;
    ``listen``: how long (s) the streamer listens to the bus before it arms, at least
    two of the drives' heartbeat periods (None: that), refusing it at once when it hears
    another master (longer: a master that sends rarely is heard too).
    """

    late_abort: float = 0.02
    late_threshold: float = 0.0002
    max_bus_load: float = 0.70
    arm_timeout: float = 2.0
    start_delay: float = 0.02
    spin: float = 100e-6
    cpu_latency_us: int | None = 0
    stop_deadline: float = 2.0
    listen: float | None = None

    def __post_init__(self) -> None:
        if self.listen is not None and not self.listen > 0:
            raise InputError(f"must be > 0 or None, got {self.listen}", "listen")
        names = ("late_abort", "late_threshold", "max_bus_load", "arm_timeout", "start_delay")
        for name in (*names, "stop_deadline"):
            if not getattr(self, name) > 0:
                raise InputError(f"must be > 0, got {getattr(self, name)}", name)
        if not self.max_bus_load <= 1.0:
            raise InputError(f"at most 1 (the whole bus), got {self.max_bus_load}", "max_bus_load")
        if not self.spin >= 0:
            raise InputError(f"must be >= 0, got {self.spin}", "spin")
        if self.cpu_latency_us is not None and self.cpu_latency_us < 0:
            raise InputError(f"must be >= 0 or None, got {self.cpu_latency_us}", "cpu_latency_us")
