"""Simulated CiA 402 drives: the physics stub of the arm, one canopen LocalNode per joint.

Each drive holds the object dictionary of its EDS (any vendor's: every object is addressed by
its index, app/arm/cia402.py), answers SDO through canopen's server, takes NMT commands, and
runs the CiA 402 state machine on its controlword (by RPDO at each SYNC, or by SDO). On every
SYNC while OPERATIONAL it applies the synchronous RPDO's target in cyclic synchronous position
mode (a first-order lag, the speed limited by 0x6080), decelerates at 0x6085 in QUICK STOP
ACTIVE, and sends its synchronous TPDOs as mapped in its dictionary.

The cyclic path is the bank's, not canopen's: one callback for the SYNC of all drives, one for
the RPDOs, every PDO packed and unpacked with one precompiled struct (app/arm/pdo.py), and one
timer for the heartbeats of all drives (canopen's NMT slave starts a thread per node). Each
drive consumes the master's heartbeat (CiA 301 0x1016): when it stops for longer than the
configured time, the drive sends EMCY 0x8130 and quick-stops itself, as a real drive whose
master went silent does. Faults can be injected: an EMCY (the drive goes to FAULT), a silent
heartbeat, a drive that refuses to enable.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen

from ttbot.arm import cia402
from ttbot.arm.cycle import cycle_time
from ttbot.arm.pdo import PdoLayout, split
from ttbot.arm.uds_can import batched
from ttbot.arm.units import rpm_to_counts_per_s

log = logging.getLogger("ttbot.drives")

NMT_CODES = {"INITIALISING": 0, "PRE-OPERATIONAL": 127, "OPERATIONAL": 5, "STOPPED": 4}
DEFAULT_QUICK_STOP_DECELERATION = 2.0e7  # [counts/s^2] when the EDS has no 0x6085
BEAT_CHECK_S = 0.002  # the heartbeat timer looks this often


@dataclass(frozen=True)
class DriveSimConfig:
    """Motor dynamics of a simulated drive."""

    lag_s: float  # first-order lag of the position loop [s]
    counts_per_rev: tuple[float, ...]  # per drive: motor encoder increments per motor turn (0x6080 is in rpm)
    velocity_unit: str = "counts/s"  # of the velocity actual value 0x606C: "counts/s" or "rpm" (motor)
    time_scale: float = 1.0  # simulated seconds per wall second of the bus's timestamps (app/clock.py)


@dataclass
class SimulatedDrive:
    """One joint's drive: its dictionary, CiA 402 state and motor."""

    node: canopen.LocalNode
    position: int  # [counts]
    counts_per_rev: float
    rpm_velocity: bool = False  # 0x606C in motor rpm rather than counts/s
    state: str = "SWITCH ON DISABLED"
    velocity: float = 0.0  # [counts/s]
    refuse_enable: bool = False
    silent: bool = False  # no heartbeats (a drive that lost power or its bus)
    controlword: int = 0
    target: int | None = None  # the target position in force [counts]
    rx_controlword: int | None = None  # the synchronous RPDO received since the last SYNC
    rx_target: int | None = None
    master_seen: float = 0.0  # wall time of the master's last heartbeat [s]
    rx: list[PdoLayout] = field(default_factory=list)
    tx: list[PdoLayout] = field(default_factory=list)
    history: list[tuple[int, str]] = field(default_factory=list)  # (SYNCs seen, state entered)
    syncs: int = 0  # SYNCs seen
    beat_due: float = 0.0  # wall time of its next heartbeat [s]

    @property
    def node_id(self) -> int:
        return self.node.id

    def get(self, index: int, subindex: int = 0) -> int:
        """An object's value, from the store or the EDS default."""
        var = self.node.object_dictionary.get_variable(index, subindex)
        return var.decode_raw(self.node.get_data(index, subindex))

    def has(self, index: int, subindex: int = 0) -> bool:
        return self.node.object_dictionary.get_variable(index, subindex) is not None

    def put(self, index: int, subindex: int, value: int) -> None:
        """Set an object the drive itself produces (statusword, actual values)."""
        if not self.has(index, subindex):
            return
        var = self.node.object_dictionary.get_variable(index, subindex)
        self.node.data_store.setdefault(index, {})[subindex] = var.encode_raw(value)

    def command(self, controlword: int) -> None:
        """The CiA 402 state machine on a controlword; fault reset acts on bit 7's rising edge."""
        cmd = cia402.command_of(controlword)
        edge = controlword & 0x80 and not self.controlword & 0x80
        self.controlword = controlword
        if cmd == "fault_reset" and not edge:
            return
        if cmd == "enable" and self.refuse_enable:
            return
        self.enter(cia402.TRANSITIONS.get((self.state, cmd), self.state))

    def enter(self, state: str) -> None:
        if state != self.state:
            self.history.append((self.syncs, state))
        self.state = state
        self.put(cia402.STATUSWORD.index, cia402.STATUSWORD.subindex, cia402.STATUSWORD_OF[state])

    def fault_now(self, code: int, emcy: bool = True) -> None:
        self.enter("FAULT")
        self.put(cia402.ERROR_CODE.index, cia402.ERROR_CODE.subindex, code)
        history = cia402.ERROR_HISTORY.index
        if self.has(history, 1):  # the newest error at sub 1, how many at sub 0
            self.put(history, 1, code)
            self.put(history, cia402.ERROR_HISTORY.subindex, 1)
        if emcy:
            self.node.emcy.send(code, register=0x01)

    def step(self, dt_s: float, lag_s: float) -> None:
        """The motor over dt_s [s]: CSP tracking, quick-stop ramp, or standstill."""
        mode, speed, decel = cia402.MODES_OF_OPERATION, cia402.MAX_MOTOR_SPEED, cia402.QUICK_STOP_DECELERATION
        if self.state == "OPERATION ENABLED" and self.get(mode.index, mode.subindex) == cia402.CSP_MODE:
            target = self.position if self.target is None else self.target
            rpm = self.get(speed.index, speed.subindex) if self.has(speed.index, speed.subindex) else 0
            v_max = rpm_to_counts_per_s(rpm, self.counts_per_rev) if rpm else float("inf")
            # first-order lag towards the target, speed limited: the drive's position loop
            wanted = (target - self.position) / max(lag_s, dt_s)
            self.velocity = max(-v_max, min(v_max, wanted))
        elif self.state == "QUICK STOP ACTIVE" and self.velocity:
            ramp = self.get(decel.index, decel.subindex) if self.has(decel.index, decel.subindex) else 0
            dv = (ramp or DEFAULT_QUICK_STOP_DECELERATION) * dt_s
            self.velocity = 0.0 if abs(self.velocity) <= dv else self.velocity - dv * (1 if self.velocity > 0 else -1)
        else:
            self.velocity = 0.0
        self.position = round(self.position + self.velocity * dt_s)
        self.put(cia402.POSITION_ACTUAL.index, cia402.POSITION_ACTUAL.subindex, self.position)
        self.put(cia402.VELOCITY_ACTUAL.index, cia402.VELOCITY_ACTUAL.subindex, self.velocity_value())

    def velocity_value(self) -> int:
        """0x606C in the drive's velocity unit."""
        return round(self.velocity * 60.0 / self.counts_per_rev) if self.rpm_velocity else int(self.velocity)

    def value(self, index: int, subindex: int) -> int:
        """What a TPDO carries for an object."""
        if index == cia402.STATUSWORD.index:
            return cia402.STATUSWORD_OF[self.state]
        if index == cia402.POSITION_ACTUAL.index:
            return self.position
        if index == cia402.VELOCITY_ACTUAL.index:
            return self.velocity_value()
        return self.get(index, subindex)


class DriveBank:
    """The simulated drives of one bus, on a canopen Network (its notifier thread, or a loop
    that feeds `network.notify`), with one heartbeat timer."""

    def __init__(
        self,
        network: canopen.Network,
        node_ids: list[int],
        eds: Path,
        sync_period_s: float,
        cfg: DriveSimConfig,
        positions: list[int],
    ) -> None:
        self.network = network
        self.period = sync_period_s
        self.cfg = cfg
        self.drives: list[SimulatedDrive] = []
        self._by_cob: dict[int, tuple[SimulatedDrive, PdoLayout]] = {}
        self._lock = threading.Lock()
        self._last_sync = 0.0  # bus time of the last SYNC [s]
        self._beat_due = 0.0
        self.syncs = 0
        for node_id, position, counts_per_rev in zip(node_ids, positions, cfg.counts_per_rev, strict=True):
            node = canopen.LocalNode(node_id, str(eds))
            node._write_callbacks.remove(node.nmt.on_write)  # heartbeats are the bank's timer's, not a thread each
            network.add_node(node)
            drive = SimulatedDrive(node, position, counts_per_rev, cfg.velocity_unit == "rpm")
            node.add_write_callback(lambda index, subindex, od, data, d=drive: self._on_write(d, index, subindex, data))
            drive.put(cia402.STATUSWORD.index, cia402.STATUSWORD.subindex, cia402.STATUSWORD_OF[drive.state])
            drive.put(cia402.POSITION_ACTUAL.index, cia402.POSITION_ACTUAL.subindex, position)
            node.nmt.state = "PRE-OPERATIONAL"
            self.drives.append(drive)
        for d in self.drives:  # CiA 301: a node that has initialised says so, then waits in PRE-OPERATIONAL
            self._send(0x700 + d.node_id, b"\x00")
        network.subscribe(0x80, self._on_sync)
        network.subscribe(0, self._on_nmt)  # after the nodes' own NMT handlers: the new state is set
        self._master_ids: set[int] = set()
        self._stop = threading.Event()
        self._timer: threading.Thread | None = None

    # -- the dictionary written by SDO -----------------------------------------------------

    def _on_write(self, drive: SimulatedDrive, index: int, subindex: int, data: bytes) -> None:
        with self._lock:
            if index == cia402.CONTROLWORD.index:
                drive.command(int.from_bytes(data[:2], "little"))
            elif index == cia402.MODES_OF_OPERATION.index:
                mode = int.from_bytes(data[:1], "little", signed=True)
                modes = cia402.SUPPORTED_DRIVE_MODES
                if drive.has(modes.index, modes.subindex):
                    supported = drive.get(modes.index, modes.subindex)
                else:
                    supported = 1 << (cia402.CSP_MODE - 1)
                if 0 < mode <= 32 and supported & (1 << (mode - 1)):
                    drive.put(cia402.MODES_DISPLAY.index, cia402.MODES_DISPLAY.subindex, mode)
            elif index == cia402.CONSUMER_HEARTBEAT.index and subindex >= 1:  # any entry (sub 0: how many)
                self._master_ids.add((int.from_bytes(data[:4], "little") >> 16) & 0x7F)
                for master in self._master_ids:
                    self.network.subscribe(0x700 + master, self._on_master_heartbeat)

    # -- the cyclic path -------------------------------------------------------------------

    def _pdo_layouts(self, drive: SimulatedDrive, comm: int, mapping: int) -> list[PdoLayout]:
        """The enabled PDOs of a drive, as its dictionary maps them now."""
        out = []
        for n in range(512):
            if not drive.has(comm + n, 1):
                break
            cob = drive.get(comm + n, 1)
            if cob & 0x80000000 or not drive.has(mapping + n, 0):
                continue  # not valid
            count = drive.get(mapping + n, 0)
            objects = [split(drive.get(mapping + n, k))[:2] for k in range(1, count + 1)]
            out.append(PdoLayout.of(cob & 0x7FF, drive.node.object_dictionary, objects))
        return out

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        self.remap()

    def remap(self) -> None:
        """Read the PDO mappings (as the master configured them) and subscribe the RPDOs."""
        with self._lock:
            for cob in list(self._by_cob):
                self.network.unsubscribe(cob, self._on_rpdo)
            self._by_cob = {}
            for d in self.drives:
                d.rx = self._pdo_layouts(d, 0x1400, 0x1600)
                d.tx = self._pdo_layouts(d, 0x1800, 0x1A00)
                for layout in d.rx:
                    self._by_cob[layout.cob_id] = (d, layout)
            for cob in self._by_cob:
                self.network.subscribe(cob, self._on_rpdo)

    def _on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        drive, layout = self._by_cob[can_id]
        values = layout.unpack(bytes(data))
        if not values:
            return
        with self._lock:
            for (index, _), v in zip(layout.objects, values, strict=True):
                if index == cia402.CONTROLWORD.index:
                    drive.rx_controlword = v
                elif index == cia402.TARGET_POSITION.index:
                    drive.rx_target = v

    def _on_sync(self, can_id: int, data: bytes, timestamp: float) -> None:
        self.syncs += 1
        # the motors run one interpolation period per SYNC, whole periods after a missed one
        # (app/arm/cycle.py): a SYNC a little late does not change how fast a CSP drive moves
        dt = (
            self.period
            if self._last_sync == 0.0
            else cycle_time((timestamp - self._last_sync) * self.cfg.time_scale, self.period)
        )
        self._last_sync = timestamp
        frames = []
        with self._lock:
            for d in self.drives:
                d.syncs += 1
                if d.node.nmt.state != "OPERATIONAL":
                    continue
                # a synchronous RPDO takes effect at the SYNC
                if d.rx_controlword is not None:
                    d.command(d.rx_controlword)
                    d.rx_controlword = None
                if d.rx_target is not None:
                    d.target, d.rx_target = d.rx_target, None
                d.step(dt, self.cfg.lag_s)
                for layout in d.tx:
                    frames.append((layout.cob_id, layout.pack(*(d.value(i, s) for i, s in layout.objects))))
        with batched(self.network.bus):  # the answers to one SYNC travel together where the bus can
            for cob, payload in frames:
                self._send(cob, payload)

    def _send(self, cob: int, payload: bytes) -> None:
        try:
            self.network.bus.send(can.Message(arbitration_id=cob, data=payload, is_extended_id=False, check=False))
        except can.CanError as err:
            log.warning(f"drives: send 0x{cob:X} failed: {err}")

    # -- heartbeats: produced for every drive by one timer, the master's consumed ----------

    def _on_master_heartbeat(self, can_id: int, data: bytes, timestamp: float) -> None:
        now = time.time()
        for d in self.drives:
            d.master_seen = now

    def beat(self, now_s: float) -> None:
        """Produce each drive's heartbeat when due and watch the master's (wall time now_s [s])."""
        if now_s < self._beat_due:
            return
        self._beat_due = now_s + BEAT_CHECK_S
        emcy = []
        with self._lock, batched(self.network.bus):
            for d in self.drives:
                period_ms = d.get(cia402.PRODUCER_HEARTBEAT.index, cia402.PRODUCER_HEARTBEAT.subindex)
                if period_ms and not d.silent and now_s >= d.beat_due:
                    d.beat_due = max(d.beat_due + period_ms / 1000.0, now_s - period_ms / 1000.0)
                    self._send(0x700 + d.node_id, bytes([NMT_CODES.get(d.node.nmt.state, 127)]))
                consumer = cia402.CONSUMER_HEARTBEAT
                watched = d.has(consumer.index, consumer.subindex)
                consumer_ms = (d.get(consumer.index, consumer.subindex) & 0xFFFF) if watched else 0
                if not consumer_ms or not d.master_seen or d.node.nmt.state != "OPERATIONAL":
                    continue
                late = (now_s - d.master_seen) * 1000.0 * self.cfg.time_scale > consumer_ms
                if late and d.state == "OPERATION ENABLED":
                    d.command(cia402.QUICK_STOP)  # heartbeat consumer event: the abort connection reaction
                    emcy.append(d)
        for d in emcy:
            log.warning(f"drive {d.node_id}: master heartbeat lost, quick stop")
            d.node.emcy.send(cia402.EMCY_HEARTBEAT, register=0x10)

    def run_timer(self) -> None:
        """Beat from a thread of its own (the drives share a process with other work)."""

        def loop() -> None:
            while not self._stop.wait(0.005):
                self.beat(time.time())

        self._timer = threading.Thread(target=loop, name="drive-heartbeats", daemon=True)
        self._timer.start()

    def stop(self) -> None:
        self._stop.set()
        if self._timer is not None:
            self._timer.join(1.0)

    # -- fault injection -------------------------------------------------------------------

    def fault(self, joint: int, code: int = 0x7300, emcy: bool = True) -> None:
        """Inject a fault into a drive: FAULT with `code` (default: sensor error), and its EMCY
        unless emcy is False (a drive whose EMCY is lost: only its statusword tells)."""
        with self._lock:
            self.drives[joint].fault_now(code, emcy)

    def silence(self, joint: int) -> None:
        """Stop a drive's heartbeats, as a drive that lost power or its bus would."""
        self.drives[joint].silent = True
