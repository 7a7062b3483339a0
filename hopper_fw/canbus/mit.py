"""MIT mode (issue 23): the mini-cheetah motor protocol of Ben Katz's controller, as the
CubeMars/T-motor AK series and Damiao motors speak it, as pure encode/decode functions.

The wire (11-bit IDs, classic CAN, big-endian bit fields)::

    command  ID = motor id   8 bytes  p_des 16 | v_des 12 | kp 12 | kd 12 | t_ff 12
    reply    ID = master id  6 bytes  motor id 8 | p 16 | v 12 | i 12
    FF FF FF FF FF FF FF FC  enter motor mode;  ... FD leave it;  ... FE zero the position

Each field is a code of ``bits`` bits mapped linearly onto its [min, max] range:
``x = code (max - min) / (2^bits - 1) + min``.  The firmware turns x into a code by
truncation, ``int((x - min) (2^bits - 1) / (max - min))``, after clamping x into the
range; this module never clamps (a value outside the range is refused) and chooses the
code itself, so every frame carries a code the caller knows.

**Zero is not a code.**  With a symmetric range the codes nearest 0 are 2047 and 2048 of
4095, which decode to -V/4095 and +V/4095: v_des = 0 cannot be sent, nor t_ff = 0.  The
motor runs t = kp (p_des - p) + kd (v_des - v) + t_ff, so with kp > 0 it comes to rest
(v = 0, no load) at exactly one position, p_des + (kd v_des + t_ff) / kp: the ends of a
stream are frames that command that rest (:func:`rest_command`), their p_des chosen so
that the rest is the nearest the 16-bit codes allow to the position wanted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hopper_fw.errors import InputError

ENTER_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFC")
EXIT_MOTOR_MODE = bytes.fromhex("FFFFFFFFFFFFFFFD")
ZERO_POSITION = bytes.fromhex("FFFFFFFFFFFFFFFE")
SPECIAL = {ENTER_MOTOR_MODE: "enter motor mode", EXIT_MOTOR_MODE: "exit motor mode",
           ZERO_POSITION: "zero position"}  # fmt: skip

P_BITS, V_BITS, KP_BITS, KD_BITS, T_BITS, I_BITS = 16, 12, 12, 12, 12, 12


@dataclass(frozen=True)
class MitRanges:
    """The linear maps of one motor's firmware: position (rad), velocity (rad/s), kp
    (Nm/rad), kd (Nm s/rad) and torque (Nm; the reply's current in the same range), each
    [min, max]."""

    p_min: float
    p_max: float
    v_min: float
    v_max: float
    kp_min: float
    kp_max: float
    kd_min: float
    kd_max: float
    t_min: float
    t_max: float

    def __post_init__(self) -> None:
        for name in ("p", "v", "kp", "kd", "t"):
            lo, hi = getattr(self, f"{name}_min"), getattr(self, f"{name}_max")
            ok = all(isinstance(x, (int, float)) and math.isfinite(x) for x in (lo, hi))
            if not ok or not lo < hi:
                raise InputError(f"expected {name}_min < {name}_max, finite, got {lo!r}, {hi!r}",
                                 f"{name}_min")  # fmt: skip

    def field(self, name: str) -> tuple[float, float, int]:
        """(min, max, bits) of a command field: p, v, kp, kd or t."""
        bits = {"p": P_BITS, "v": V_BITS, "kp": KP_BITS, "kd": KD_BITS, "t": T_BITS}[name]
        return getattr(self, f"{name}_min"), getattr(self, f"{name}_max"), bits


def _ranges(p, v, kp, kd, t) -> MitRanges:
    return MitRanges(-p, p, -v, v, 0.0, kp, 0.0, kd, -t, t)


PRESETS = {
    "AK80-6 V1": _ranges(95.5, 45.0, 500.0, 5.0, 18.0),
    "AK80-6 V1.1": _ranges(12.5, 22.5, 500.0, 5.0, 12.0),
    "AK80-6 V2": _ranges(12.5, 76.0, 500.0, 5.0, 12.0),
    "AK80-9 V1.1": _ranges(12.5, 22.5, 500.0, 5.0, 18.0),
    "AK80-9 V2": _ranges(12.5, 25.64, 500.0, 5.0, 18.0),
    "AK70-10 V1.1": _ranges(12.5, 50.0, 500.0, 5.0, 24.0),
    "AK10-9 V1.1": _ranges(12.5, 50.0, 500.0, 5.0, 65.0),
}
"""Named motors and firmware, with the ranges of the PyPI package
``mini-cheetah-motor-driver-socketcan`` 0.4.3 (``motor_driver/canmotorlib.py``;
``tests/test_mit.py`` checks each against it)."""
PRESET_NAMES = tuple(PRESETS)


def decode_value(code: int, lo: float, hi: float, bits: int) -> float:
    """The value a ``bits``-bit code stands for in [lo, hi]."""
    return code * (hi - lo) / ((1 << bits) - 1) + lo


def firmware_code(x: float, lo: float, hi: float, bits: int) -> int:
    """The code the firmware (and the peer package) makes of ``x``: truncated."""
    return int((x - lo) * ((1 << bits) - 1) / (hi - lo))


def nearest_code(x: float, lo: float, hi: float, bits: int, what: str = "value") -> int:
    """The code whose value is nearest ``x`` (ties to the lower); InputError for an ``x``
    outside [lo, hi] (nothing is clipped) or not finite."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x):
        raise InputError(f"{what} {x!r} is not a number")
    if not lo <= x <= hi:
        raise InputError(f"{what} {x:.9g} is outside the motor's range [{lo:g}, {hi:g}]")
    top = (1 << bits) - 1
    c = round((x - lo) * top / (hi - lo))
    c = min(max(c, 0), top)
    best = min((k for k in (c - 1, c, c + 1) if 0 <= k <= top),
               key=lambda k: (abs(decode_value(k, lo, hi, bits) - x), k))  # fmt: skip
    return best


@dataclass(frozen=True)
class Command:
    """One command frame's codes: p, v (p_des, v_des), kp, kd, t (t_ff)."""

    p: int
    v: int
    kp: int
    kd: int
    t: int

    def values(self, r: MitRanges) -> dict[str, float]:
        """What the codes stand for (rad, rad/s, Nm/rad, Nm s/rad, Nm)."""
        return {name: decode_value(getattr(self, name), *r.field(name)) for name in
                ("p", "v", "kp", "kd", "t")}  # fmt: skip

    def pack(self) -> bytes:
        """The 8 data bytes (big-endian bit fields)."""
        for name, bits in (("p", 16), ("v", 12), ("kp", 12), ("kd", 12), ("t", 12)):
            code = getattr(self, name)
            if not 0 <= code < 1 << bits:
                raise ValueError(f"{name} code {code} does not fit {bits} bits")
        word = (self.p << 48) | (self.v << 36) | (self.kp << 24) | (self.kd << 12) | self.t
        return word.to_bytes(8, "big")


def command(r: MitRanges, p: float, v: float, kp: float, kd: float, t: float) -> Command:
    """The codes nearest the values given (InputError naming a value outside its range)."""
    codes = {}
    for name, x in (("p", p), ("v", v), ("kp", kp), ("kd", kd), ("t", t)):
        codes[name] = nearest_code(x, *r.field(name), what=name)
    return Command(**codes)


def unpack_command(data: bytes) -> Command:
    """The codes of 8 command bytes (ValueError for another length or a special frame)."""
    if len(data) != 8:
        raise ValueError(f"a command is 8 bytes, got {len(data)}")
    if bytes(data) in SPECIAL:
        raise ValueError(f"not a command but {SPECIAL[bytes(data)]}")
    word = int.from_bytes(data, "big")
    return Command(word >> 48, (word >> 36) & 0xFFF, (word >> 24) & 0xFFF, (word >> 12) & 0xFFF,
                   word & 0xFFF)  # fmt: skip


@dataclass(frozen=True)
class Reply:
    """A motor's reply: its id and the codes of position, velocity and current."""

    motor: int
    p: int
    v: int
    i: int

    def values(self, r: MitRanges) -> tuple[float, float, float]:
        """(position rad, velocity rad/s, current in the torque range's units)."""
        return (decode_value(self.p, r.p_min, r.p_max, P_BITS),
                decode_value(self.v, r.v_min, r.v_max, V_BITS),
                decode_value(self.i, r.t_min, r.t_max, I_BITS))  # fmt: skip

    def pack(self) -> bytes:
        word = (self.p << 24) | (self.v << 12) | self.i
        return bytes([self.motor]) + word.to_bytes(5, "big")


def unpack_reply(data: bytes) -> Reply:
    if len(data) < 6:
        raise ValueError(f"a reply is 6 bytes, got {len(data)}")
    word = int.from_bytes(data[1:6], "big")
    return Reply(data[0], word >> 24, (word >> 12) & 0xFFF, word & 0xFFF)


def rest_command(r: MitRanges, position: float, kp: float, kd: float) -> Command:
    """The frame that commands the motor to rest at ``position`` (rad): v_des and t_ff
    at the codes nearest 0, kp > 0 and kd as given, and the p_des code whose rest,
    p_des + (kd v_des + t_ff) / kp, is nearest ``position``."""
    if not kp > 0:
        raise InputError(f"a rest needs kp > 0, got {kp!r}", "kp")
    base = command(r, position, 0.0, kp, kd, 0.0)
    vals = base.values(r)
    if vals["kp"] <= 0:
        raise InputError(f"kp {kp:g} is sent as code 0: no rest without kp > 0", "kp")
    offset = (vals["kd"] * vals["v"] + vals["t"]) / vals["kp"]  # rad: the rest's offset
    p = nearest_code(position - offset, r.p_min, r.p_max, P_BITS, "p_des")
    return Command(p, base.v, base.kp, base.kd, base.t)


def rest_position(r: MitRanges, c: Command) -> float:
    """Where a motor under command ``c`` comes to rest with no load (rad): the one
    position at which the PD law's torque is 0 at v = 0 (needs kp > 0)."""
    v = c.values(r)
    if v["kp"] <= 0:
        raise ValueError("no rest without kp > 0")
    return v["p"] + (v["kd"] * v["v"] + v["t"]) / v["kp"]


@dataclass(frozen=True)
class Quantisation:
    """What the 12-bit v_des does to a stream of velocities (motor rad/s, one per tick of
    ``dt`` s): the codes sent (each the nearest to the velocity plus the error carried
    from the ticks before, so that the integrated error stays within half a code times
    dt), the worst error of one tick (rad/s), and the position drift it integrates to
    (rad) with the carry and without it (each tick's nearest code alone)."""

    codes: tuple[int, ...]
    worst_velocity_error: float
    drift: float
    drift_without_carry: float


def velocity_codes(velocities, r: MitRanges, dt: float, offset: float = 0.0) -> Quantisation:
    """The v_des codes of ``velocities`` (motor rad/s, shape (N + 1,)); InputError for a
    velocity outside the motor's range.  ``offset`` (rad/s): what the motor adds to each
    code's velocity (a t_ff code's t / kd under kp = 0), carried like the codes' error."""
    lo, hi = r.v_min, r.v_max
    codes, carry, worst, drift, alone = [], 0.0, 0.0, 0.0, 0.0
    for k, v in enumerate(velocities):
        v = float(v)
        want = min(max(v + carry - offset, lo), hi) if lo <= v <= hi else v  # never leaves
        code = nearest_code(want, lo, hi, V_BITS, f"tick {k}: v_des")
        sent = decode_value(code, lo, hi, V_BITS) + offset
        carry = v + carry - sent
        worst = max(worst, abs(sent - v))
        drift = max(drift, abs(carry) * dt)
        near = nearest_code(min(max(v - offset, lo), hi), lo, hi, V_BITS)
        alone += (decode_value(near, lo, hi, V_BITS) + offset - v) * dt
        codes.append(code)
    return Quantisation(tuple(codes), worst, drift, abs(alone))


@dataclass(frozen=True)
class MitStream:
    """One axis' command frames for ticks 0..N (``commands``), and what the codes do:

    ``positions``: the plan's motor position at the start of each tick (rad, (N + 1,)),
    the last the end position; ``rests``: where the rest frames of ticks 0 and N put the
    motor (rad); ``quantisation``: the v_des codes' (:class:`Quantisation`);
    ``feed_forward_error``: with kp > 0, the largest distance (rad) between the plan's
    mid-tick position and the one the PD law pins the motor to at the plan's velocity
    (the p_des code's rounding and the v_des, t_ff codes' offsets over kp), else None.
    """

    commands: tuple[Command, ...]
    positions: tuple[float, ...]
    rests: tuple[float, float]
    quantisation: Quantisation
    feed_forward_error: float | None


def stream_commands(
    velocities, r: MitRanges, dt: float, kd: float, kp: float = 0.0, hold_kp: float = 20.0
) -> MitStream:
    """The frames that play ``velocities`` (motor rad/s per tick, shape (N + 1,), exactly 0
    at both ends) from position 0: ticks 0 and N are rest frames (:func:`rest_command`,
    ``hold_kp``) at the start and the end position; each tick between carries its
    velocity's code (the error carried, :func:`velocity_codes`), damping ``kd``, position
    gain ``kp`` (0: velocity only) with p_des the plan's position at the tick's middle,
    and t_ff at the code nearest 0.  InputError naming the tick and field of any value
    outside the motor's ranges (nothing is clipped)."""
    v = [float(x) for x in velocities]
    if len(v) < 2 or v[0] != 0.0 or v[-1] != 0.0:
        raise InputError("a stream starts and ends at exactly 0 rad/s")
    if not kd > 0:
        raise InputError(f"velocity streaming needs kd > 0, got {kd!r}", "kd")
    pos = [0.0]
    for x in v[:-1]:
        pos.append(pos[-1] + x * dt)
    for k, x in enumerate(pos):
        if not r.p_min <= x <= r.p_max:
            raise InputError(
                f"tick {k}: the plan's position {x:.6g} rad is outside the motor's range"
                f" [{r.p_min:g}, {r.p_max:g}] (counted from the start, where it is zeroed)"
            )
    rests = []
    for k, where in ((0, 0.0), (len(v) - 1, pos[-1])):
        try:
            rests.append(rest_command(r, where, hold_kp, kd))
        except InputError as exc:
            raise InputError(f"tick {k}: the rest frame's {exc.detail}") from None
    start, end = rests
    middle = command(r, 0.0, 0.0, kp, kd, 0.0)  # the kp, kd and t_ff codes of every tick
    vals = middle.values(r)
    offset = vals["t"] / vals["kd"] if vals["kp"] == 0 else 0.0
    q = velocity_codes(v[1:-1], r, dt, offset)
    commands, ff = [start], None
    for k, code in enumerate(q.codes, start=1):
        mid = pos[k] + 0.5 * v[k] * dt
        p = nearest_code(mid, r.p_min, r.p_max, P_BITS, f"tick {k}: p_des")
        c = Command(p, code, middle.kp, middle.kd, middle.t)
        commands.append(c)
        if vals["kp"] > 0:
            got = c.values(r)
            pinned = got["p"] + (got["kd"] * (got["v"] - v[k]) + got["t"]) / got["kp"]
            ff = max(ff or 0.0, abs(pinned - mid))
    commands.append(end)
    rests = (rest_position(r, start), rest_position(r, end))
    return MitStream(tuple(commands), tuple(pos), rests, q, ff)
