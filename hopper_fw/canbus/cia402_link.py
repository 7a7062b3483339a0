"""The streamer's side of CiA 402 drives (``protocol: cia402``), through canopen's
RemoteNode: SDO, NMT, PDO mapping, heartbeat and EMCY consumers.

Setup, per drive, over SDO before anything moves: NMT pre-operational; producer
heartbeat 0x1017; modes of operation 0x6060 (9, Cyclic Synchronous Velocity, or 3,
Profile Velocity), checked in 0x6061; target velocity 0x60FF = 0; RPDO1 = controlword
0x6040 + target velocity 0x60FF (synchronous); TPDO1 = statusword 0x6041 + position
actual 0x6064, TPDO2 = velocity actual 0x606C (every ``tpdo_every`` SYNCs), remapped
per CiA 301 by canopen; NMT operational; then the state machine through the
controlword (Shutdown 0x06, Switch on 0x07, Enable operation 0x0F), each state
confirmed in the statusword (:func:`~hopper_fw.canbus.cia402.state_of`).  Each tick:
every drive's RPDO1, then the SYNC that applies it.  End: target velocity 0 and Disable
operation (0x07); abort: target velocity 0, then Quick stop (0x02).  An EMCY (at any
time, before arming too), a statusword fault, an NMT state other than operational or
a lost heartbeat once enabled is a fault.
"""

from __future__ import annotations

import struct
import time

import can
import numpy as np

from hopper_fw.axes import AXES
from hopper_fw.canbus.cia402 import (
    DISABLE_OPERATION,
    EMCY,
    ENABLE_OPERATION,
    FAULT_RESET,
    HEARTBEAT,
    NMT,
    QUICK_STOP,
    RPDO1,
    RPDOS,
    SDO_RX,
    SDO_TX,
    SHUTDOWN,
    STATUS_FAULT,
    SWITCH_ON,
    TIME,
    TPDO1,
    TPDO2,
    drive_velocities,
    eds_path,
    require_canopen,
    state_of,
    units_per_si,
)
from hopper_fw.canbus.config import CIA402_MODES, BusConfig
from hopper_fw.canbus.links import DriverLink, LinkError
from hopper_fw.compiler.manifest import Playback


class _Listener(can.Listener):
    """A python-can listener that hands every frame to a callable."""

    def __init__(self, call) -> None:
        self.call = call

    def on_message_received(self, msg: can.Message) -> None:
        self.call(msg)


class _Sending:
    """The bus canopen sends on: ``bus``, handing ``sent`` each frame once it is sent."""

    def __init__(self, bus: can.BusABC, sent) -> None:
        self._bus, self._sent = bus, sent

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)
        msg.is_rx = False
        self._sent(msg)

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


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


class Cia402Link(DriverLink):
    """The streamer's side of CiA 402 drives, through canopen's RemoteNode (SDO, NMT,
    PDO mapping, heartbeat and EMCY consumers)."""

    def __init__(self, config: BusConfig, manifest: Playback) -> None:
        super().__init__(config, manifest)
        canopen = require_canopen()
        self._canopen = canopen
        self.co = config.cia402
        self.network = canopen.Network()
        self.remote = {}
        self.factor = {}
        self.velocity = {}
        self._unsendable: str | None = None  # why a target velocity cannot be sent
        for a in AXES:
            ax = config.axis(a)
            node = self.network.add_node(canopen.RemoteNode(ax.node, eds_path()))
            self.remote[a] = node
            self.factor[a] = units_per_si(a, ax)
            m = manifest.axes[a]
            try:
                self.velocity[a] = drive_velocities(
                    m.table, m.lsb, self.factor[a], ax.velocity_unit
                )
            except OverflowError as exc:
                self._unsendable = self._unsendable or (
                    f"{a} (node {ax.node}): {exc} (velocity_unit {ax.velocity_unit},"
                    f" increments_per_rev {ax.increments_per_rev}, "
                    + (f"gear_ratio {ax.gear_ratio!r})" if a == "psi" else f"lead {ax.lead!r})")
                )
            self._map_pdos(node)
        self._vmax = {a: self._increments_per_s(a) for a in AXES}

    def reset(self) -> None:
        super().reset()
        self.enabled: set[str] = set()
        self._finishing = False
        self._answers: dict[str, int] = {}  # axis: SDO answers to the probe, before arming
        self._probing = False  # from the probe until the setup's own SDO begins

    def _increments_per_s(self, axis: str) -> float:
        """The fastest the drive's position actual moves in this stream (increments/s)."""
        v = float(np.abs(np.asarray(self.velocity.get(axis, [0]), dtype=np.float64)).max())
        ax = self.config.axis(axis)
        return v / 60.0 * ax.increments_per_rev if ax.velocity_unit == "rpm" else v

    @property
    def listen_period(self) -> float:
        return 2.0 * self.co.heartbeat_ms / 1e3 + 0.02

    def master_ids(self) -> dict[int, str]:
        """NMT, SYNC, TIME and, per drive, its four RPDOs and SDO requests (CiA 301's
        pre-defined connection set): what a master sends."""
        ids = {NMT: "NMT", self.network.sync.cob_id: "SYNC", TIME: "TIME"}
        for a, node in self.remote.items():
            for k, base in enumerate(RPDOS, start=1):
                ids[base + node.id] = f"{a}'s RPDO{k}"
            ids[SDO_RX + node.id] = f"{a}'s SDO request"
        return ids

    def probe_pending(self) -> list[str]:
        """The axes whose drive has not answered the probe yet."""
        return [a for a, n in self._answers.items() if n == 0]

    probe_name = "an SDO read"

    def probe(self) -> list[can.Message]:
        """An SDO upload of the device type 0x1000 to every drive (a read: nothing
        changes): two drives on one node id both answer it."""
        self._answers = {a: 0 for a in AXES}
        self._probing = True
        return [
            can.Message(
                arbitration_id=SDO_RX + node.id,
                is_extended_id=False,
                data=bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]),
            )
            for node in self.remote.values()
        ]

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
        if self._unsendable is not None:  # the pre-flight refuses it first
            raise OverflowError(self._unsendable)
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

    @classmethod
    def frames_per_second(cls, config: BusConfig, rate_hz: int) -> float:
        """The bus-load model: frames/s at ``rate_hz``, worst case: per tick every
        drive's RPDO and the SYNC; each drive's two TPDOs every ``tpdo_every`` SYNCs and
        its heartbeat every ``heartbeat_ms``."""
        co = config.cia402
        tpdos = 2 * len(AXES) * rate_hz / co.tpdo_every
        return (len(AXES) + 1) * rate_hz + (tpdos + len(AXES) * 1000.0 / co.heartbeat_ms)

    def preflight_problem(self) -> str | None:
        if self._unsendable is not None:
            return self._unsendable
        try:
            interpolation_period(self.manifest.rate_hz)
        except LinkError as exc:
            return str(exc)
        return None

    def _watched_ids(self, node: int) -> list[int]:
        return [HEARTBEAT + node, EMCY + node, TPDO1 + node, TPDO2 + node, SDO_TX + node]

    # --- setup --------------------------------------------------------------------
    def configure(self, bus: can.BusABC, listener=None, sent=None) -> None:
        """NMT, SDO configuration, PDO mapping and the state machine, drive by drive,
        with canopen's notifier reading the bus (stopped again before the stream), and
        handing ``listener`` every frame too (another master's among them) and ``sent``
        every frame canopen sends."""
        canopen = self._canopen
        self._probing = False  # the SDO answers from here are canopen's
        self.network.bus = bus if sent is None else _Sending(bus, sent)
        listeners = list(self.network.listeners)
        if listener is not None:
            listeners.append(_Listener(listener))
        self.network.notifier = can.Notifier(bus, listeners, 0.05)
        try:
            for step in (self._not_running, self._configure_one):
                for a in AXES:
                    node = self.remote[a]
                    where = f"{a} (node {node.id})"
                    try:
                        step(node)
                    except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
                        raise LinkError(f"cia402 setup of {where}: SDO: {exc}") from None
                    except LinkError as exc:
                        raise LinkError(f"cia402 setup of {where}: {exc}") from None
                    if step == self._configure_one:
                        self.enabled.add(a)
        finally:
            self.network.notifier.stop()
            self.network.notifier = None

    @staticmethod
    def _not_running(node) -> None:
        """LinkError when the drive is already in Operation enabled (read before this run
        changes anything on any drive): another master is running it."""
        node.sdo.RESPONSE_TIMEOUT = 0.5
        state = state_of(node.sdo[0x6041].raw)
        if state == "operation enabled":
            raise LinkError(
                f"the drive is already in {state}: another master is running it (or a run"
                f" that was killed left it so: disable it)"
            )

    def _configure_one(self, node) -> None:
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
        self.commanded = True  # the state machine: from here a drive may be enabled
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
            if cid == SDO_TX + node.id and self._probing and a in self._answers:
                self._answers[a] += 1
                if self._answers[a] > 1:
                    return (
                        a,
                        "conflict",
                        (f"two drives answer SDO requests to node {node.id}: a duplicate node id"),
                    )
                return None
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
                pos = int(node.tpdo[1]["Position actual value"].raw)
                at = msg.timestamp or time.time()
                # the drive follows the stream within 20 ms, a held motor within 0.05 turn
                turn = self.config.axis(a).increments_per_rev
                slack = 2.0 * self._vmax[a] * 0.02 + max(2.0, 0.05 * turn)
                return a, pos, self._jump(a, at, pos, self._vmax[a], slack, "increments in s")
        return None
