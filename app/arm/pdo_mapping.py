"""PDO mapping that fits the drive: the cyclic objects placed in the PDOs its EDS offers.

The servo needs controlword and target position from the master at each SYNC (RPDO), and
statusword, position and velocity from each drive (TPDO; statusword and position in one frame,
so they belong to the same sample). The numbers of PDOs, which of them can be remapped, and how
many entries each holds come from the drive's EDS: a fixed mapping (read-only) is used when it
carries needed objects; the rest go into remappable PDOs (CiA 301 7.4.8 procedure: disable the
PDO, clear the map, write the entries, set their count, synchronous transmission, enable); a
remappable TPDO left over is disabled so it does not load the bus at every SYNC. An object no
PDO can carry stops bring-up with a line that names it.
"""

from __future__ import annotations

import canopen

from ttbot.arm import cia402
from ttbot.arm.pdo import PdoLayout, entry, split
from ttbot.errors import DeviceError

CYCLIC_RX = ((cia402.CONTROLWORD, cia402.TARGET_POSITION),)  # groups kept in one frame
CYCLIC_TX = ((cia402.STATUSWORD, cia402.POSITION_ACTUAL), (cia402.VELOCITY_ACTUAL,))
SYNCHRONOUS = 1  # transmission type: at every SYNC
INVALID = 0x80000000  # COB-ID bit 31: the PDO does not exist (disabled)
MAX_PDOS = 512


class _Pdo:
    """One PDO of a drive as its EDS describes it."""

    def __init__(self, node: canopen.RemoteNode, comm: int, mapping: int, number: int, tx: bool) -> None:
        od = node.object_dictionary
        self.node, self.comm, self.mapping, self.number = node, comm, mapping, number
        count = od.get_variable(mapping, 0)
        self.remappable = count is not None and count.writable
        record = od[mapping]
        self.capacity = max((k for k in record.subindices if k > 0), default=0) if hasattr(record, "subindices") else 0
        self.comm_writable = od.get_variable(comm, 1).writable and od.get_variable(comm, 2) is not None
        predefined = (0x180 if tx else 0x200) + 0x100 * number + node.id if number < 4 else 0
        cob = node.sdo[comm][1].raw
        self.cob = cob & 0x7FF or predefined
        self.valid = not cob & INVALID
        self.objects: list[tuple[int, int]] = []

    def current(self) -> list[tuple[int, int]]:
        """What the drive maps now (read by SDO: a DCF may differ from the EDS defaults)."""
        count = self.node.sdo[self.mapping][0].raw
        return [split(self.node.sdo[self.mapping][k].raw)[:2] for k in range(1, count + 1)]

    def write(self, objects: list[tuple[int, int]]) -> None:
        sdo, od = self.node.sdo, self.node.object_dictionary
        sdo[self.comm][1].raw = self.cob | INVALID
        sdo[self.mapping][0].raw = 0
        for k, (index, sub) in enumerate(objects, start=1):
            sdo[self.mapping][k].raw = entry(index, sub, len(od.get_variable(index, sub)))
        sdo[self.mapping][0].raw = len(objects)
        sdo[self.comm][2].raw = SYNCHRONOUS
        sdo[self.comm][1].raw = self.cob
        self.objects = list(objects)

    def disable(self) -> None:
        if self.valid and self.comm_writable:
            self.node.sdo[self.comm][1].raw = self.cob | INVALID


def _pdos(node: canopen.RemoteNode, comm: int, mapping: int, tx: bool) -> list[_Pdo]:
    od = node.object_dictionary
    return [
        _Pdo(node, comm + n, mapping + n, n, tx)
        for n in range(MAX_PDOS)
        if od.get_variable(comm + n, 1) is not None and od.get(mapping + n) is not None
    ]


def _bits(node: canopen.RemoteNode, objects) -> int:
    return sum(len(node.object_dictionary.get_variable(i, s)) for i, s in objects)


def _place(node: canopen.RemoteNode, pdos: list[_Pdo], groups, what: str, where: str) -> list[_Pdo]:
    """Put each group of objects in one PDO (fixed maps that carry them first); the PDOs used."""
    needed = [[(o.index, o.subindex) for o in group] for group in groups]
    flat = {obj for group in needed for obj in group}
    used: list[_Pdo] = []
    covered: set[tuple[int, int]] = set()
    for pdo in pdos:
        if pdo.remappable:
            continue
        carried = pdo.current()
        if flat & set(carried):
            if not pdo.comm_writable:
                raise DeviceError(f"{where}: {what} {pdo.number + 1} is fixed and its transmission type cannot be set")
            node.sdo[pdo.comm][2].raw = SYNCHRONOUS
            node.sdo[pdo.comm][1].raw = pdo.cob
            pdo.objects = carried
            used.append(pdo)
            covered |= flat & set(carried)
    free = [p for p in pdos if p.remappable]
    for group in needed:
        rest = [obj for obj in group if obj not in covered]
        while rest:
            if not free:
                names = ", ".join(str(o) for g in groups for o in g if (o.index, o.subindex) in rest)
                raise DeviceError(f"{where}: no {what} left to carry {names} (EDS PDOs: {len(pdos)})")
            pdo = free.pop(0)
            chunk: list[tuple[int, int]] = []
            for obj in rest:  # as many of the group as fit the PDO's entries and 64 bits
                if len(chunk) < pdo.capacity and _bits(node, [*chunk, obj]) <= 64:
                    chunk.append(obj)
            if not chunk:
                continue
            for obj in chunk:
                if not node.object_dictionary.get_variable(*obj).pdo_mappable:
                    raise DeviceError(f"{where}: 0x{obj[0]:04X} is not PDO-mappable in the EDS")
            pdo.write(chunk)
            used.append(pdo)
            rest = [obj for obj in rest if obj not in chunk]
    if what == "TPDO":
        for pdo in free:
            pdo.disable()
    return used


def configure_pdos(node: canopen.RemoteNode, notes: list[str]) -> tuple[PdoLayout, list[PdoLayout]]:
    """Map the cyclic objects into the drive's PDOs; the RPDO layout and the TPDO layouts."""
    where = f"node {node.id}"
    od = node.object_dictionary
    rpdos = _pdos(node, 0x1400, 0x1600, tx=False)
    tpdos = _pdos(node, 0x1800, 0x1A00, tx=True)
    if not rpdos or not tpdos:
        raise DeviceError(f"{where}: the EDS has {len(rpdos)} RPDOs and {len(tpdos)} TPDOs; the servo needs both")
    rx = _place(node, rpdos, CYCLIC_RX, "RPDO", where)
    tx = _place(node, tpdos, CYCLIC_TX, "TPDO", where)
    if len(rx) != 1:
        raise DeviceError(f"{where}: controlword and target position must travel in one RPDO")
    for pdo in rx + tx:
        extra = [o for o in pdo.objects if o not in {(x.index, x.subindex) for g in CYCLIC_RX + CYCLIC_TX for x in g}]
        if extra:
            notes.append(f"{where}: PDO 0x{pdo.cob:03X} also carries " + ", ".join(f"0x{i:04X}" for i, _ in extra))
    return (
        PdoLayout.of(rx[0].cob, od, rx[0].objects),
        [PdoLayout.of(p.cob, od, p.objects) for p in tx],
    )
