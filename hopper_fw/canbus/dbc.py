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
from hopper_fw.canbus.registry import lookup
from hopper_fw.errors import InputError

HEADER = """\
VERSION "hopper-fw {version}"

NS_ :

BS_:

BU_: {nodes}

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


def hopper_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> tuple[str, str, str]:
    """The hopper protocol's nodes, messages and tail (comments, value tables)."""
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
    return "HOST PSI L", "\n".join(msgs), comments + "".join(values)


ODRIVE_MESSAGES = (
    # (command, name, sender, [(signal, start, length, signed, float, unit)]): a subset of
    # ODrive's odrive-cansimple-0.6.10.dbc, the frames this project sends and reads
    (p.ODRIVE_HEARTBEAT, "Heartbeat", "drive", [
        ("Axis_Error", 0, 32, False, False, ""),
        ("Axis_State", 32, 8, False, False, ""),
        ("Procedure_Result", 40, 8, False, False, ""),
        ("Trajectory_Done_Flag", 48, 1, False, False, ""),
    ]),
    (p.ODRIVE_ESTOP, "Estop", "host", []),
    (p.ODRIVE_SET_AXIS_STATE, "Set_Axis_State", "host", [
        ("Axis_Requested_State", 0, 32, False, False, ""),
    ]),
    (p.ODRIVE_ENCODER_ESTIMATES, "Get_Encoder_Estimates", "drive", [
        ("Pos_Estimate", 0, 32, False, True, "rev"),
        ("Vel_Estimate", 32, 32, False, True, "rev/s"),
    ]),
    (p.ODRIVE_SET_CONTROLLER_MODE, "Set_Controller_Mode", "host", [
        ("Control_Mode", 0, 32, False, False, ""),
        ("Input_Mode", 32, 32, False, False, ""),
    ]),
    (p.ODRIVE_SET_INPUT_VEL, "Set_Input_Vel", "host", [
        ("Input_Vel", 0, 32, False, True, "rev/s"),
        ("Input_Torque_FF", 32, 32, False, True, "Nm"),
    ]),
    (p.ODRIVE_CLEAR_ERRORS, "Clear_Errors", "host", [
        ("Identify", 0, 8, False, False, ""),
    ]),
)  # fmt: skip

ODRIVE_FLOAT = ' SG_ {name} : {start}|32@1+ (1,0) [0|0] "{unit}" {receiver}\n'


def odrive_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> tuple[str, str, str]:
    """ODrive's names and layouts for the two nodes (in motor units: ``lsb`` and
    ``rate_hz`` unused), the joint conversion in a comment."""
    msgs, floats, comments = [], [], []
    for axis in AXES:
        ax = config.axis(axis)
        ecu = f"ODrive_Axis{ax.node}"
        for cmd, name, sender, signals in ODRIVE_MESSAGES:
            cid = p.odrive_id(ax.node, cmd)
            src, dst = (ecu, "Master") if sender == "drive" else ("Master", ecu)
            text = f"BO_ {cid} Axis{ax.node}_{name}: {p.ODRIVE_LENGTH[cmd]} {src}\n"
            for sig, start, length, signed, is_float, unit in signals:
                if is_float:
                    text += ODRIVE_FLOAT.format(name=sig, start=start, unit=unit, receiver=dst)
                    floats.append(f"SIG_VALTYPE_ {cid} {sig} : 1;\n")
                else:
                    text += _sig(sig, start, length, signed, 1, unit, dst)
            msgs.append(text)
        joint = (
            f"psi (rad/s) = Input_Vel * 2 pi / {ax.gear_ratio!r} (gear ratio)"
            if axis == "psi"
            else f"l (m/s) = Input_Vel * {ax.lead!r} (lead, m per motor turn)"
        )
        comments.append(
            f'CM_ BO_ {p.odrive_id(ax.node, p.ODRIVE_SET_INPUT_VEL)} "{axis} axis, node'
            f' {ax.node}: {joint}";\n'
        )
    head = (
        "CM_ \"ODrive CANSimple, firmware 0.6.x: the frames hopper-fw uses, as in ODrive's"
        ' odrive-cansimple-0.6.10.dbc";\n'
    )
    nodes = "Master " + " ".join(f"ODrive_Axis{config.axis(a).node}" for a in AXES)
    return nodes, "\n".join(msgs), head + "".join(comments) + "".join(floats)


def cia402_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> tuple[str, str, str]:
    """The CiA 402 frames the streamer uses, with joint units (``lsb`` and ``rate_hz``
    unused: the target velocity has the drive's unit; the reference for the objects
    themselves is the shipped EDS, ``hopper_fw/canbus/data/hopper-cia402.eds``)."""
    from hopper_fw.canbus import cia402 as c  # the 402 tables: loaded for this protocol only

    msgs = [
        f"BO_ {c.NMT} NMT: 2 HOST\n"
        + _sig("Command", 0, 8, False, 1, "", "Vector__XXX")
        + _sig("Node", 8, 8, False, 1, "", "Vector__XXX"),
        f"BO_ {c.SYNC} SYNC: 0 HOST\n",
    ]
    values = []
    for axis in AXES:
        ax = config.axis(axis)
        n, ecu = ax.node, axis.upper()
        per_unit = 1.0 / c.units_per_si(axis, ax)  # joint velocity per target-velocity unit
        per_inc = p.joint_from_motor(axis, 1.0 / ax.increments_per_rev, ax.gear_ratio, ax.lead)
        vel, pos = VELOCITY_UNIT[axis], POSITION_UNIT[axis]
        msgs += [
            f"BO_ {c.RPDO1 + n} RPDO1_{axis}: 6 HOST\n"
            + _sig("Controlword", 0, 16, False, 1, "", ecu)
            + _sig("Target_velocity", 16, 32, True, per_unit, vel, ecu),
            f"BO_ {c.TPDO1 + n} TPDO1_{axis}: 6 {ecu}\n"
            + _sig("Statusword", 0, 16, False, 1, "", "HOST")
            + _sig("Position_actual_value", 16, 32, True, per_inc, pos, "HOST"),
            f"BO_ {c.TPDO2 + n} TPDO2_{axis}: 4 {ecu}\n"
            + _sig("Velocity_actual_value", 0, 32, True, per_unit, vel, "HOST"),
            f"BO_ {c.HEARTBEAT + n} Heartbeat_{axis}: 1 {ecu}\n"
            + _sig("NMT_state", 0, 8, False, 1, "", "HOST"),
            f"BO_ {c.EMCY + n} EMCY_{axis}: 8 {ecu}\n"
            + _sig("Error_code", 0, 16, False, 1, "", "HOST")
            + _sig("Error_register", 16, 8, False, 1, "", "HOST"),
        ]
        states = '0 "boot_up" 4 "stopped" 5 "operational" 127 "pre_operational"'
        values.append(f"VAL_ {c.HEARTBEAT + n} NMT_state {states} ;\n")
    comment = (
        'CM_ "CiA 402 (CiA 301 COB-IDs): the PDOs hopper-fw maps, SYNC, NMT, heartbeat and'
        " EMCY, in joint units; the objects are those of hopper_fw/canbus/data/hopper-cia402"
        '.eds";\n'
    )
    return "HOST PSI L", "\n".join(msgs), comment + "".join(values)


MIT_SIGNAL = (
    ' SG_ {name} : {start}|{length}@0+ ({factor},{offset}) [{lo}|{hi}] "{unit}" {receiver}\n'
)
MIT_COMMAND = (("p_des", 7, 16, "p", "rad"), ("v_des", 23, 12, "v", "rad/s"),
               ("kp", 27, 12, "kp", "Nm/rad"), ("kd", 47, 12, "kd", "Nm s/rad"),
               ("t_ff", 51, 12, "t", "Nm"))  # fmt: skip
"""(signal, DBC start bit of its most significant bit (big-endian), bits, range, unit)."""
MIT_REPLY = (("position", 15, 16, "p", "rad"), ("velocity", 31, 12, "v", "rad/s"),
             ("torque", 35, 12, "t", "Nm"))  # fmt: skip


def _mit_sig(name, start, length, lo, hi, unit, receiver) -> str:
    return MIT_SIGNAL.format(name=name, start=start, length=length,
                             factor=_num((hi - lo) / ((1 << length) - 1)), offset=_num(lo),
                             lo=_num(lo), hi=_num(hi), unit=unit, receiver=receiver)  # fmt: skip


def mit_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> tuple[str, str, str]:
    """MIT mode's command (to each motor's id) and reply (on the master id) with the
    motor's ranges as each signal's linear map, in motor units (``lsb`` and ``rate_hz``
    unused), the joint conversion and the special frames in comments."""
    r = config.mit.ranges()
    motors = [f"MOTOR_{axis.upper()}" for axis in AXES]
    msgs, comments = [], []
    for axis, ecu in zip(AXES, motors, strict=True):
        ax = config.axis(axis)
        text = f"BO_ {ax.node} Command_{axis}: 8 HOST\n"
        for name, start, length, field, unit in MIT_COMMAND:
            lo, hi, _bits = r.field(field)
            text += _mit_sig(name, start, length, lo, hi, unit, ecu)
        msgs.append(text)
        joint = (
            f"psi (rad/s) = v_des / {ax.gear_ratio!r} (gear ratio)"
            if axis == "psi"
            else f"l (m/s) = v_des * {ax.lead!r} / (2 pi) (lead, m per motor turn)"
        )
        comments.append(
            f'CM_ BO_ {ax.node} "{axis} axis, motor {ax.node}: {joint}; FF FF FF FF FF FF FF'
            f' FC enters motor mode, ... FD leaves it, ... FE zeroes the position";\n'
        )
    reply = f"BO_ {config.mit.master_id} Reply: 6 {motors[0]}\n" + _mit_sig(
        "motor_id", 7, 8, 0.0, 255.0, "", "HOST"
    )
    for name, start, length, field, unit in MIT_REPLY:
        lo, hi, _bits = r.field(field)
        reply += _mit_sig(name, start, length, lo, hi, unit, "HOST")
    msgs.append(reply)
    head = (
        f"CM_ \"MIT mode (Ben Katz's mini-cheetah protocol), motor {config.mit.motor}: each"
        " field a linear map of its bits onto the range, no code for 0; every motor replies"
        f' on {config.mit.master_id}, its id in motor_id";\n'
    )
    return "HOST " + " ".join(motors), "\n".join(msgs), head + "".join(comments)


def moteus_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> tuple[str, str, str]:
    """None: a DBC cannot lay out moteus' frames (runs of register subframes of any length
    and order); InputError naming the reference instead."""
    raise InputError(
        "moteus frames are runs of register subframes, which a DBC cannot lay out: the"
        " reference is moteus' register map (docs/reference.md in github.com/mjbots/moteus,"
        " section A.2b), and the moteus package decodes a log (moteus.parse_registers)"
    )


def generate_dbc(config: BusConfig, lsb: dict[str, float], rate_hz: int) -> str:
    """DBC text of the configured protocol (its writer named by the registry); ``lsb``:
    table LSB per axis (SI units), ``rate_hz``: the tick rate (Hz)."""
    writer = lookup(config.protocol).load("dbc_writer")
    nodes, body, tail = writer(config, lsb, rate_hz)
    return HEADER.format(version=__version__, nodes=nodes) + body + "\n\n" + tail
