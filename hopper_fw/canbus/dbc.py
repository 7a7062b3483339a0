"""A DBC description of the bus, with the build's scales and units (``hopper-fw dbc``).

With it, ``cantools decode`` (or any CAN tool) shows physical values:
setpoints in rad/s and m/s, positions in rad and m.  The emitter returns
a string; the CLI writes the file.
"""

from __future__ import annotations

from hopper_fw import __version__
from hopper_fw.axes import AXES, POSITION_UNIT, VELOCITY_UNIT
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import BusConfig

HEADER = """\
VERSION "hopper-fw {version}"

NS_ :

BS_:

BU_: HOST {nodes}

"""

MESSAGE = "BO_ {id} {name}: 8 {sender}\n"
SIGNAL = ' SG_ {name} : {start}|{length}@1{sign} ({factor},0) [{lo}|{hi}] "{unit}" {receiver}\n'


def _num(x: float) -> str:
    return repr(float(x)) if x != int(x) or abs(x) >= 1e15 else str(int(x))


def _sig(name, start, length, signed, factor, unit, receiver):
    if signed:
        lo, hi = -(2 ** (length - 1)), 2 ** (length - 1) - 1
    else:
        lo, hi = 0, 2**length - 1
    return SIGNAL.format(
        name=name,
        start=start,
        length=length,
        sign="-" if signed else "+",
        factor=_num(factor),
        lo=_num(lo * factor),
        hi=_num(hi * factor),
        unit=unit,
        receiver=receiver,
    )


def _generate_hopper(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> tuple[str, str]:
    msgs, values = [], []
    for axis in AXES:
        node = config.axis(axis).node
        ecu = axis.upper()
        vel_unit, pos_unit = VELOCITY_UNIT[axis], POSITION_UNIT[axis]
        sp = p.SETPOINT_BASE + node
        msgs.append(
            MESSAGE.format(id=sp, name=f"setpoint_{axis}", sender="HOST")
            + _sig("velocity", 0, 32, True, lsb[axis], vel_unit, ecu)
            + _sig("tick", 32, 16, False, 1, "", ecu)
            + _sig("alive", 48, 4, False, 1, "", ecu)
            + _sig("first", 52, 1, False, 1, "", ecu)
            + _sig("last", 53, 1, False, 1, "", ecu)
            + _sig("abort", 54, 1, False, 1, "", ecu)
            + _sig("crc", 56, 8, False, 1, "", ecu)
        )
        cmd = p.COMMAND_BASE + node
        msgs.append(
            MESSAGE.format(id=cmd, name=f"command_{axis}", sender="HOST")
            + _sig("command", 0, 8, False, 1, "", ecu)
            + _sig("alive", 48, 4, False, 1, "", ecu)
            + _sig("crc", 56, 8, False, 1, "", ecu)
        )
        hb = p.HEARTBEAT_BASE + node
        msgs.append(
            MESSAGE.format(id=hb, name=f"heartbeat_{axis}", sender=ecu)
            + _sig("state", 0, 8, False, 1, "", "HOST")
            + _sig("fault", 8, 8, False, 1, "", "HOST")
            + _sig("rejected", 16, 16, False, 1, "", "HOST")
            + _sig("accepted", 32, 16, False, 1, "", "HOST")
            + _sig("alive", 48, 4, False, 1, "", "HOST")
            + _sig("crc", 56, 8, False, 1, "", "HOST")
        )
        pos = p.POSITION_BASE + node
        msgs.append(
            MESSAGE.format(id=pos, name=f"position_{axis}", sender=ecu)
            + _sig("position", 0, 32, True, lsb[axis] / rate_hz, pos_unit, "HOST")
            + _sig("tick", 32, 16, False, 1, "", "HOST")
            + _sig("alive", 48, 4, False, 1, "", "HOST")
            + _sig("crc", 56, 8, False, 1, "", "HOST")
        )
        states = " ".join(f'{k} "{v}"' for k, v in p.STATES.items())
        faults = " ".join(f'{k} "{v}"' for k, v in p.FAULTS.items())
        commands = f'{p.CMD_ARM} "arm" {p.CMD_DISARM} "disarm" {p.CMD_CLEAR} "clear_fault"'
        values += [
            f"VAL_ {hb} state {states} ;\n",
            f"VAL_ {hb} fault {faults} ;\n",
            f"VAL_ {cmd} command {commands} ;\n",
        ]
    comments = (
        'CM_ "hopper protocol: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF) '
        'over the 11-bit ID as two little-endian bytes and data bytes 0..6";\n'
    )
    return "\n".join(msgs), comments + "".join(values)


def _generate_odrive(config: BusConfig) -> tuple[str, str]:
    msgs = []
    for axis in AXES:
        node = config.axis(axis).node
        ecu = axis.upper()
        msgs.append(
            MESSAGE.format(
                id=p.odrive_id(node, p.ODRIVE_SET_INPUT_VEL),
                name=f"set_input_vel_{axis}",
                sender="HOST",
            )
            + ' SG_ input_vel : 0|32@1- (1,0) [-1e+38|1e+38] "rev/s" '
            + ecu
            + "\n"
            + ' SG_ input_torque_ff : 32|32@1- (1,0) [-1e+38|1e+38] "Nm" '
            + ecu
            + "\n"
        )
        msgs.append(
            MESSAGE.format(
                id=p.odrive_id(node, p.ODRIVE_HEARTBEAT), name=f"heartbeat_{axis}", sender=ecu
            )
            + _sig("axis_error", 0, 32, False, 1, "", "HOST")
            + _sig("axis_state", 32, 8, False, 1, "", "HOST")
        )
        msgs.append(
            MESSAGE.format(
                id=p.odrive_id(node, p.ODRIVE_SET_AXIS_STATE),
                name=f"set_axis_state_{axis}",
                sender="HOST",
            ).replace(": 8 ", ": 4 ")
            + _sig("axis_requested_state", 0, 32, False, 1, "", ecu)
        )
    floats = "".join(
        f"SIG_VALTYPE_ {p.odrive_id(config.axis(a).node, p.ODRIVE_SET_INPUT_VEL)} {s} : 1;\n"
        for a in AXES
        for s in ("input_vel", "input_torque_ff")
    )
    return "\n".join(msgs), floats


def generate_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> str:
    """DBC text of the configured protocol; ``lsb``: table LSB per axis (SI units)."""
    if config.protocol == "hopper":
        body, tail = _generate_hopper(config, lsb, rate_hz)
    else:
        body, tail = _generate_odrive(config)
    return HEADER.format(version=__version__, nodes="PSI L") + body + "\n\n" + tail
