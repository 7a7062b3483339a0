"""CiA 402 drives (``protocol: cia402``) through the ``canopen`` library: the streamer's
side (:class:`Cia402Link`) and a simulated drive on canopen's LocalNode
(:class:`Cia402Driver`).  The only module that imports canopen (the ``cia402`` extra).

The wire, per CiA 301 / 402 (n = node id)::

    NMT 0x000   SYNC 0x080   EMCY 0x080 + n   TPDO1 0x180 + n   TPDO2 0x280 + n
    RPDO1 0x200 + n   SDO 0x600 + n (request), 0x580 + n (response)   heartbeat 0x700 + n

Setup, per drive, over SDO before anything moves: NMT pre-operational; producer
heartbeat 0x1017; modes of operation 0x6060 (9, Cyclic Synchronous Velocity, or 3,
Profile Velocity), checked in 0x6061; target velocity 0x60FF = 0; RPDO1 = controlword
0x6040 + target velocity 0x60FF (synchronous); TPDO1 = statusword 0x6041 + position
actual 0x6064, TPDO2 = velocity actual 0x606C (every ``tpdo_every`` SYNCs), remapped
per CiA 301 by canopen; NMT operational; then the state machine through the
controlword (Shutdown 0x06, Switch on 0x07, Enable operation 0x0F), each state
confirmed in the statusword (masked with 0x6F).  Each tick: every drive's RPDO1,
then the SYNC that applies it.  End: target velocity 0 and Disable operation (0x07);
abort: target velocity 0, then Quick stop (0x02).  An EMCY, a statusword fault, an
NMT state other than operational or a lost heartbeat once enabled is a fault.

Target velocity is an integer in the axis' ``velocity_unit``: the table entry
converted, rounded to the nearest unit with the rounding error carried to the next
tick (so the drive's integrated position stays within one unit-tick of the table's),
both ends exactly zero.
"""

from __future__ import annotations

import logging
import math
import struct
from importlib import resources

import can
import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.canbus import protocol as p
from hopper_fw.canbus.config import CIA402_MODES, AxisBus, BusConfig
from hopper_fw.canbus.links import DriverLink, LinkError
from hopper_fw.canbus.simulator import SimulatedDriver
from hopper_fw.compiler.manifest import Manifest
from hopper_fw.errors import InputError

NMT, SYNC, EMCY, TPDO1, TPDO2, RPDO1 = 0x000, 0x080, 0x080, 0x180, 0x280, 0x200
SDO_RX, SDO_TX, HEARTBEAT = 0x600, 0x580, 0x700

SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, QUICK_STOP, FAULT_RESET = 0x06, 0x07, 0x0F, 0x02, 0x80
DISABLE_OPERATION = SWITCH_ON  # from Operation enabled back to Switched on

STATES = {  # statusword & 0x6F (0x4F for the first two and fault)
    "not ready to switch on": 0x00,
    "switch on disabled": 0x40,
    "ready to switch on": 0x21,
    "switched on": 0x23,
    "operation enabled": 0x27,
    "quick stop active": 0x07,
    "fault reaction active": 0x0F,
    "fault": 0x08,
}
STATUS_FAULT = 0x0008
INT32 = (-(2**31), 2**31 - 1)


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


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword reports."""
    for name, bits in STATES.items():
        mask = 0x4F if name in ("not ready to switch on", "switch on disabled", "fault") else 0x6F
        if statusword & mask == bits:
            return name
    return f"unknown (0x{statusword:04x})"


def interpolation_period(rate_hz: int) -> tuple[int, int]:
    """(value, index) of 0x60C2 for one tick, 1 / rate_hz = value * 10^index s exactly,
    with value <= 255; LinkError when no such pair exists (e.g. 3 kHz)."""
    for index in range(0, -10, -1):
        value = 10 ** (-index) / rate_hz  # in units of 10^index s
        if value == int(value) and 1 <= value <= 255:
            return int(value), index
        if value > 255:
            break
    raise LinkError(
        f"a tick of 1/{rate_hz} s cannot be written exactly as 0x60C2 (value <= 255 times"
        f" a power of ten): choose a rate such as 1000, 2000 or 4000 Hz"
    )


def units_per_si(axis: str, ax: AxisBus) -> float:
    """Target-velocity units per joint unit (rad/s for psi, m/s for l)."""
    rev_per_s = p.motor_rev_per_s(axis, 1.0, ax.gear_ratio, ax.lead)
    return rev_per_s * (ax.increments_per_rev if ax.velocity_unit == "inc/s" else 60.0)


def drive_velocities(table: np.ndarray, lsb: float, factor: float) -> np.ndarray:
    """Integer target velocities (int64, shape (N + 1,)) for table entries (LSB): each
    rounded to the nearest unit with the error carried to the next tick; the ends stay
    exactly zero.  Raises OverflowError beyond INTEGER32."""
    out = np.zeros(len(table), dtype=np.int64)
    carry = 0.0
    for k, entry in enumerate(table.tolist()):
        if k == len(table) - 1:
            break  # the last entry is the stop: exactly zero, the carry (< 1 unit) dropped
        want = entry * lsb * factor + carry
        if not math.isfinite(want) or not INT32[0] <= round(want) <= INT32[1]:
            raise OverflowError(f"target velocity {want:.6g} does not fit INTEGER32")
        out[k] = round(want)
        carry = want - out[k]
    return out


class Cia402Link(DriverLink):
    """The streamer's side of CiA 402 drives, through canopen's RemoteNode (SDO, NMT,
    PDO mapping, heartbeat and EMCY consumers)."""

    def __init__(self, config: BusConfig, manifest: Manifest) -> None:
        super().__init__(config, manifest)
        canopen = require_canopen()
        self._canopen = canopen
        self.co = config.cia402
        self.network = canopen.Network()
        self.remote = {}
        self.factor = {}
        self.velocity = {}
        for a in AXES:
            ax = config.axis(a)
            node = self.network.add_node(canopen.RemoteNode(ax.node, eds_path()))
            self.remote[a] = node
            self.factor[a] = units_per_si(a, ax)
            m = manifest.axes[a]
            self.velocity[a] = drive_velocities(m.table, m.lsb, self.factor[a])
            self._map_pdos(node)
        self.enabled: set[str] = set()
        self._finishing = False

    def _map_pdos(self, node) -> None:
        """The PDO mapping the drives get (saved to them by SDO in :meth:`configure`)."""
        rpdo = node.rpdo[1]
        rpdo.clear()
        rpdo.add_variable(0x6040)
        rpdo.add_variable(0x60FF)
        rpdo.cob_id, rpdo.trans_type, rpdo.enabled = RPDO1 + node.id, 1, True
        for number, cob, objects in ((1, TPDO1, (0x6041, 0x6064)), (2, TPDO2, (0x606C,))):
            tpdo = node.tpdo[number]
            tpdo.clear()
            for index in objects:
                tpdo.add_variable(index)
            tpdo.cob_id, tpdo.trans_type, tpdo.enabled = cob + node.id, self.co.tpdo_every, True

    # --- frames -----------------------------------------------------------------
    def _rpdo(self, axis: str, controlword: int, velocity: int) -> can.Message:
        """RPDO1 of ``axis``, encoded by canopen's PDO map."""
        rpdo = self.remote[axis].rpdo[1]
        rpdo["Controlword"].raw = controlword
        rpdo["Target velocity"].raw = int(velocity)
        return can.Message(arbitration_id=rpdo.cob_id, is_extended_id=False, data=bytes(rpdo.data))

    def _sync(self) -> can.Message:
        return can.Message(arbitration_id=self.network.sync.cob_id, is_extended_id=False, data=b"")

    def setpoint(self, axis: str, tick: int, value: int, last: bool) -> can.Message:
        return self._rpdo(axis, ENABLE_OPERATION, self.velocity[axis][tick])

    def tick_tail(self, tick: int) -> list[can.Message]:
        return [self._sync()]  # after every drive's RPDO: applied at this SYNC

    def abort(self, axis: str, tick: int) -> list[can.Message]:
        return [self._rpdo(axis, ENABLE_OPERATION, 0), self._rpdo(axis, QUICK_STOP, 0)]

    def safe_stop_frames(self, tick: int) -> list[can.Message]:
        self._finishing = True
        zero = [self._rpdo(a, ENABLE_OPERATION, 0) for a in AXES]
        stop = [self._rpdo(a, QUICK_STOP, 0) for a in AXES]
        return zero + [self._sync()] + stop + [self._sync()]

    def arm(self) -> list[can.Message]:
        return []  # enabled over SDO in configure(), confirmed in the statusword

    def finish(self) -> list[can.Message]:
        self._finishing = True
        return [self._rpdo(a, DISABLE_OPERATION, 0) for a in AXES] + [self._sync()]

    def frames_per_tick(self) -> int:
        return len(AXES) + 1  # the RPDOs and the SYNC

    def preflight_problem(self) -> str | None:
        try:
            interpolation_period(self.manifest.rate_hz)
        except LinkError as exc:
            return str(exc)
        return None

    def background_frames_per_second(self) -> float:
        tpdos = 2 * len(AXES) * self.manifest.rate_hz / self.co.tpdo_every
        return tpdos + len(AXES) * 1000.0 / self.co.heartbeat_ms

    def _watched_ids(self, node: int) -> list[int]:
        return [HEARTBEAT + node, EMCY + node, TPDO1 + node, TPDO2 + node, SDO_TX + node]

    # --- setup --------------------------------------------------------------------
    def configure(self, bus: can.BusABC) -> None:
        """NMT, SDO configuration, PDO mapping and the state machine, drive by drive,
        with canopen's notifier reading the bus (stopped again before the stream)."""
        canopen = self._canopen
        self.network.bus = bus
        self.network.notifier = can.Notifier(bus, self.network.listeners, 0.05)
        try:
            for a in AXES:
                node = self.remote[a]
                where = f"{a} (node {node.id})"
                try:
                    self._configure_one(node)
                except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
                    raise LinkError(f"cia402 setup of {where}: SDO: {exc}") from None
                except LinkError as exc:
                    raise LinkError(f"cia402 setup of {where}: {exc}") from None
                self.enabled.add(a)
        finally:
            self.network.notifier.stop()
            self.network.notifier = None

    def _configure_one(self, node) -> None:
        node.sdo.RESPONSE_TIMEOUT = 0.5
        node.nmt.state = "PRE-OPERATIONAL"
        node.sdo[0x1017].raw = self.co.heartbeat_ms
        # the SYNC cycle the drive's cyclic modes interpolate over: 0x1006 (us) and the
        # interpolation time period 0x60C2 (value * 10^index s), where the drive has them
        rate = self.manifest.rate_hz
        value, index = interpolation_period(rate)
        self._write_if_present(node, 0x1006, None, 10**6 // rate)  # exact: 0x60C2 is
        self._write_if_present(node, 0x60C2, 1, value)
        self._write_if_present(node, 0x60C2, 2, index)
        mode = CIA402_MODES[self.co.mode]
        node.sdo[0x6060].raw = mode
        shown = node.sdo[0x6061].raw
        if shown != mode:
            raise LinkError(f"modes of operation: wrote {mode}, the drive shows {shown}")
        node.sdo[0x60FF].raw = 0  # before enabling: a drive acts on a stale target at once
        node.rpdo.save()
        node.tpdo.save()
        node.nmt.state = "OPERATIONAL"
        if node.sdo[0x6041].raw & STATUS_FAULT:
            self._step(node, 0x00, None)
            self._step(node, FAULT_RESET, "switch on disabled")  # a rising edge of bit 7
        for command, state in (
            (SHUTDOWN, "ready to switch on"),
            (SWITCH_ON, "switched on"),
            (ENABLE_OPERATION, "operation enabled"),
        ):
            self._step(node, command, state)

    def _write_if_present(self, node, index: int, subindex: int | None, value: int) -> None:
        """Writes an object the drive may lack (it answers 'object does not exist')."""
        try:
            target = node.sdo[index] if subindex is None else node.sdo[index][subindex]
            target.raw = value
        except KeyError:
            return  # not in the object dictionary hopper-fw was given
        except self._canopen.SdoAbortedError as exc:
            if exc.code not in (0x06020000, 0x06090011):  # object / sub-index does not exist
                raise

    @staticmethod
    def _step(node, controlword: int, expect: str | None) -> None:
        node.sdo[0x6040].raw = controlword
        if expect is None:
            return
        got = state_of(node.sdo[0x6041].raw)
        if got != expect:
            raise LinkError(f"controlword 0x{controlword:02x} left it in {got!r}, not {expect!r}")

    # --- what the drives say ---------------------------------------------------------
    def heartbeat(self, msg):
        cid = msg.arbitration_id
        if msg.is_extended_id:
            return None
        for a, node in self.remote.items():
            if cid == HEARTBEAT + node.id and len(msg.data) >= 1:
                node.nmt.on_heartbeat(cid, bytes(msg.data), msg.timestamp)
                return self._nmt_status(a, node.nmt.state)
            if cid == EMCY + node.id and len(msg.data) == 8:
                code, register = struct.unpack_from("<HB", bytes(msg.data))
                if code == 0:
                    return None  # error reset
                return a, "fault", f"EMCY 0x{code:04x} (error register 0x{register:02x})"
            if cid == TPDO1 + node.id and a in self.enabled and not self._finishing:
                node.tpdo[1].on_message(cid, bytes(msg.data), msg.timestamp)
                sw = node.tpdo[1]["Statusword"].raw
                state = state_of(sw)
                if state != "operation enabled":
                    return a, "fault", f"statusword 0x{sw:04x}: {state}"
                return None
        return None

    def _nmt_status(self, axis: str, state: str):
        if axis not in self.enabled:
            return axis, "ready", f"NMT {state.lower()}"
        if self._finishing:
            return axis, "ready", f"NMT {state.lower()}"
        if state == "OPERATIONAL":
            return axis, "armed", "operation enabled"
        return axis, "fault", f"NMT state {state.lower()} (expected operational)"

    def position(self, msg):
        for a, node in self.remote.items():
            if msg.arbitration_id == TPDO1 + node.id and len(msg.data) == 6:
                node.tpdo[1].on_message(msg.arbitration_id, bytes(msg.data), msg.timestamp)
                return a, int(node.tpdo[1]["Position actual value"].raw)
        return None


class Cia402Driver(SimulatedDriver):
    """A CiA 402 velocity drive on canopen's LocalNode with hopper-fw's object dictionary.

    canopen serves SDO, NMT and the heartbeat producer (0x1017); PDOs are decoded and
    encoded here from the mappings in the data store, as a drive does (canopen's
    LocalNode PDO objects do not act on their own).  A synchronous RPDO takes effect at
    the next SYNC, where target velocity is integrated into position; TPDOs go out at
    every SYNC their transmission type names.  Outside Operation enabled a nonzero
    target velocity is refused (counted, nothing moves).  An injected fault or the
    watchdog (no SYNC while enabled) sends an EMCY and enters Fault.
    """

    protocol = "cia402"
    default_watchdog = 0.1

    def __init__(self, *args, velocity_unit: str = "inc/s", increments_per_rev: int = 4096, **kw):
        super().__init__(*args, **kw)
        canopen = require_canopen()
        self.unit = velocity_unit
        self.increments_per_rev = increments_per_rev
        self.network = canopen.Network(self.bus)
        self.local = canopen.LocalNode(self.node, eds_path())
        self.network.add_node(self.local)
        self.local.add_write_callback(self._on_write)
        self.local.add_read_callback(self._on_read)
        self.state = "switch on disabled"
        self.controlword = 0
        self.target = 0
        self.velocity = 0
        self.position_units = 0  # sum of applied target velocities (unit * ticks)
        self.pending_rpdo: bytes | None = None
        self._pdo: dict | None = None
        self.syncs = 0
        self.emcy_code = 0
        self.was_running = False
        self.local.nmt.send_command(0x81)  # reset: the boot-up message
        self.local.nmt.send_command(0x80)  # pre-operational; canopen starts the heartbeat

    # --- the object dictionary ------------------------------------------------------
    def _statusword(self) -> int:
        return STATES[self.state] | (0x0010 if self.state != "switch on disabled" else 0)

    def _cycle(self) -> float:
        """The interpolation time period 0x60C2 (s) the master configured."""
        value = self._store(0x60C2, 1)
        index = self._store(0x60C2, 2)
        return value * 10.0**index

    def _mode(self) -> int:
        return struct.unpack("<b", self.local.data_store.get(0x6060, {}).get(0, b"\0"))[0]

    def _on_read(self, index: int, subindex: int, od):
        """The live objects (None: canopen answers from the data store)."""
        if index == 0x6041:
            return self._statusword()
        if index == 0x6061:
            return self._mode()  # modes of operation display
        if index == 0x6064:
            return self.position_increments()
        if index == 0x606C:
            return self.velocity
        if index == 0x603F:
            return self.emcy_code
        if index == 0x1001:
            return 0x01 if self.state == "fault" else 0
        return None

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        if 0x1400 <= index <= 0x1BFF:
            self._pdo = None  # the PDO configuration changed: read it again
        if index == 0x6040:
            self._controlword(struct.unpack("<H", data)[0])
        elif index == 0x60FF:
            self.target = struct.unpack("<i", data)[0]

    def position_increments(self) -> int:
        """Position actual (increments) of the velocities applied so far."""
        ticks_per_s = 1.0 / self.period
        if self.unit == "inc/s":
            return int(round(self.position_units / ticks_per_s))
        return int(round(self.position_units / 60.0 * self.increments_per_rev / ticks_per_s))

    def _controlword(self, cw: int) -> None:
        rising_reset = cw & FAULT_RESET and not self.controlword & FAULT_RESET
        self.controlword = cw
        s = self.state
        if s == "fault":
            if rising_reset:
                self.state, self.emcy_code = "switch on disabled", 0
                self.local.emcy.reset()
            return
        if cw & 0x82 == 0x00:  # disable voltage
            self.state = "switch on disabled"
        elif cw & 0x86 == 0x02:  # quick stop
            self.state = "quick stop active" if s == "operation enabled" else "switch on disabled"
        elif cw & 0x87 == 0x06:  # shutdown
            if s in ("switch on disabled", "switched on", "operation enabled"):
                self.state = "ready to switch on"
        elif cw & 0x8F == 0x07:  # switch on, or disable operation
            if s in ("ready to switch on", "operation enabled"):
                self.state = "switched on"
        elif cw & 0x8F == 0x0F:  # enable operation
            if s in ("switched on", "quick stop active"):
                self.state = "operation enabled"
        if self.state != "operation enabled":
            self.velocity = 0
        if self.was_running and self.state in (
            "switched on",
            "switch on disabled",
            "quick stop active",
        ):
            self.finished = True

    # --- the bus ------------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        pass  # canopen's NMT slave produces it, every 0x1017 ms

    def handle(self, msg: can.Message, now: float) -> None:
        if msg.is_extended_id:
            return
        data = bytes(msg.data)
        cid = msg.arbitration_id
        self.network.notify(cid, data, now)  # SDO server, NMT slave
        if self.local.nmt.state != "OPERATIONAL":
            return
        pdo = self._pdo_config()
        if cid == pdo["rpdo"][0]:
            self.pending_rpdo = data
            if pdo["rpdo"][1] > 240:  # asynchronous: at once
                self._apply_rpdo()
        elif cid == SYNC:
            self._sync(now)

    def _pdo_config(self) -> dict:
        """The PDO configuration in the object dictionary, read again after any write to
        it: rpdo (COB-ID, transmission type, mapping), tpdos [(COB-ID, type, mapping)]."""
        if self._pdo is None:
            self._pdo = {
                "rpdo": (self._cob(0x1400), self._store(0x1400, 2), self._mapping(0x1600)),
                "tpdos": [
                    (self._cob(comm), self._store(comm, 2), self._mapping(mapping))
                    for comm, mapping in ((0x1800, 0x1A00), (0x1801, 0x1A01))
                ],
            }
        return self._pdo

    def _store(self, index: int, subindex: int) -> int:
        obj = self.local.object_dictionary[index][subindex]
        return obj.decode_raw(self.local.get_data(index, subindex))

    def _cob(self, comm: int) -> int | None:
        cob = self._store(comm, 1)
        return None if cob & 0x80000000 else cob & 0x7FF

    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        n = self._store(map_index, 0)
        entries = [self._store(map_index, i) for i in range(1, n + 1)]
        return [(e >> 16, (e >> 8) & 0xFF, e & 0xFF) for e in entries]

    def _apply_rpdo(self) -> None:
        data, self.pending_rpdo = self.pending_rpdo, None
        offset = 0
        for index, subindex, bits in self._pdo_config()["rpdo"][2]:
            size = bits // 8
            if offset + size > len(data):
                self.reject(f"RPDO of {len(data)} bytes, its mapping needs {offset + size}")
                return
            self.local.set_data(index, subindex, data[offset : offset + size])
            offset += size

    def _sync(self, now: float) -> None:
        self.syncs += 1
        if self.pending_rpdo is not None and self._pdo_config()["rpdo"][1] <= 240:
            self._apply_rpdo()
        if self.state == "quick stop active":
            self.state = "switch on disabled"  # stopped: velocity 0 at once
            self.velocity = 0
        if self.state == "operation enabled":
            self.last_setpoint_at = now
            self.velocity = self.target
            self.position_units += self.target  # held for one SYNC period
            self.accepted += 1
            self.was_running = True
            if self.fault_after_ticks is not None and self.accepted >= self.fault_after_ticks:
                self._fault(0x5000, "injected fault")
        elif self.target != 0:
            self.reject(f"target velocity {self.target} while {self.state}")
        self._send_tpdos()

    def _send_tpdos(self) -> None:
        for cob, every, mapping in self._pdo_config()["tpdos"]:
            if cob is None or not 1 <= every <= 240 or self.syncs % every:
                continue
            data = b"".join(self.local.get_data(index, sub) for index, sub, _ in mapping)
            self._send(can.Message(arbitration_id=cob, is_extended_id=False, data=data))

    def _fault(self, code: int, why: str) -> None:
        self.reject(why)
        self.state, self.velocity, self.emcy_code = "fault", 0, code
        self.local.emcy.send(code, 0x01)
        self.finished = True

    def housekeeping(self, now: float) -> None:
        if (
            self.watchdog is not None
            and self.state == "operation enabled"
            and self.last_setpoint_at is not None
            and now - self.last_setpoint_at > self.watchdog
        ):
            self._fault(
                0x8130, f"watchdog: no SYNC for {(now - self.last_setpoint_at) * 1e3:.1f} ms"
            )

    def run(self, *args, **kw) -> dict:
        try:
            return super().run(*args, **kw)
        finally:
            self.local.nmt.stop_heartbeat()

    def final_state(self) -> dict:
        return {
            "protocol": self.protocol,
            "node": self.node,
            "state": self.state,
            "nmt": self.local.nmt.state,
            "mode": self._mode(),
            "fault": f"0x{self.emcy_code:04x}" if self.emcy_code else "none",
            "accepted": self.accepted,
            "rejected": self.rejected,
            "position_units": self.position_units,
            "position": self.position_increments(),
            "velocity_unit": self.unit,
            "cycle_s": self._cycle(),
            "last_setpoint": self.velocity,
            "rejections": self.rejections,
        }
