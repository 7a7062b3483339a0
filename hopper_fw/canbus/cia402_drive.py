"""A simulated CiA 402 velocity drive (``sim-driver --protocol cia402``) on canopen's
LocalNode with hopper-fw's object dictionary; its state machine is the shared table
:data:`~hopper_fw.canbus.cia402.TRANSITIONS`."""

from __future__ import annotations

import struct

import can

from hopper_fw.canbus.cia402 import (
    NMT,
    RPDO1,
    SDO_RX,
    STATUS_VOLTAGE_ENABLED,
    STOPPED,
    SW_MASK,
    SYNC,
    TRANSITIONS,
    command_of,
    eds_path,
    require_canopen,
)
from hopper_fw.canbus.simulator import SimulatedDriver

ENDED = ("switched on", "switch on disabled", "quick stop active")
"""States in which a drive that has run has ended its stream."""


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

    @classmethod
    def receive_filters(cls, node: int) -> list[dict]:
        """NMT, SYNC, its RPDO1 and its SDO requests."""
        return [
            {"can_id": cid, "can_mask": 0x7FF, "extended": False}
            for cid in (NMT, SYNC, RPDO1 + node, SDO_RX + node)
        ]

    # --- the object dictionary ------------------------------------------------------
    def _statusword(self) -> int:
        voltage = STATUS_VOLTAGE_ENABLED if self.state != "switch on disabled" else 0
        return SW_MASK[self.state][1] | voltage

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
        """Position actual (increments) of the velocities applied so far (with an encoder
        of ``loop.encoder_counts`` per turn: in its steps of increments)."""
        ticks_per_s = 1.0 / self.period
        if self.unit == "inc/s":
            inc = self.position_units / ticks_per_s
        else:
            inc = self.position_units / 60.0 * self.increments_per_rev / ticks_per_s
        counts = None if self.loop is None else self.loop.settings.encoder_counts
        if counts is not None:  # whole encoder counts, each increments_per_rev / counts
            step = self.increments_per_rev / counts
            inc = round(inc / step) * step
        return int(round(inc))

    def _controlword(self, cw: int) -> None:
        """A controlword written: the transition its command makes (a fault resets only on
        a rising edge of bit 7); outside Operation enabled the motor stands."""
        command = command_of(cw, self.controlword)
        self.controlword = cw
        was, self.state = self.state, TRANSITIONS.get((self.state, command), self.state)
        if was == "fault" and self.state != "fault":
            self.emcy_code = 0
            self.local.emcy.reset()
        if self.state != "operation enabled":
            self.velocity = 0
        if self.was_running and self.state in ENDED:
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
            self.state = TRANSITIONS[self.state, STOPPED]  # velocity 0 at once
            self.velocity = 0
        if self.state == "operation enabled":
            self.last_setpoint_at = now
            if self.loop is None:
                self.velocity = self.target
                self.position_units += self.target  # held for one SYNC period
            else:  # what the velocity loop did with it (velocity actual: whole units)
                self.loop.step(self.target, self.period)
                self.velocity = round(self.loop.v)
                self.position_units = self.loop.x / self.period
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
