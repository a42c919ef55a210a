"""Who is on the CAN bus: every node that answers, what it says it is and how it stands.

The first thing to run when wiring real drives: canopen's node scanner asks every node id for
its device type (SDO), then each node that answered is read by index with raw SDO uploads (no
EDS needed: its own EDS may not be at hand yet): device type 0x1000, identity 0x1018, the
statusword 0x6041 and its CiA 402 state, the supported drive modes 0x6502, the mode display
0x6061, and the error history 0x1003; the NMT state comes from its heartbeat, when it sends one.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass, field

import canopen

from ttbot.arm import cia402

NMT_STATES = {
    0: "PRE-OP (boot-up)",  # a boot-up message: the node entered PRE-OPERATIONAL
    4: "STOPPED",
    5: "OPERATIONAL",
    127: "PRE-OPERATIONAL",
}
MODE_NAMES = {1: "pp", 2: "vl", 3: "pv", 4: "tq", 6: "hm", 7: "ip", 8: "csp", 9: "csv", 10: "cst"}


@dataclass
class NodeReport:
    """What one node said."""

    node_id: int
    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None
    nmt: str = "no heartbeat"
    state: str = ""  # CiA 402 state from the statusword ("" when it has none)
    modes: list[str] = field(default_factory=list)  # supported drive modes
    mode_display: int | None = None
    errors: list[int] = field(default_factory=list)  # the error history, newest first

    @property
    def is_drive(self) -> bool:
        return self.device_type is not None and self.device_type & 0xFFFF == cia402.DRIVE_PROFILE


def _upload(node: canopen.RemoteNode, obj: cia402.Obj, fmt: str, subindex: int | None = None) -> int | None:
    """obj (or another sub-index of its index) by raw SDO, unpacked by fmt; None if refused."""
    try:
        data = node.sdo.upload(obj.index, obj.subindex if subindex is None else subindex)
    except (canopen.SdoAbortedError, canopen.SdoCommunicationError):
        return None
    size = struct.calcsize(fmt)
    return struct.unpack(fmt, data[:size].ljust(size, b"\0"))[0]


def read_node(network: canopen.Network, node_id: int) -> NodeReport:
    """One node by raw SDO, by index."""
    node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 0.3
    node.sdo.MAX_RETRIES = 0
    r = NodeReport(node_id)
    r.device_type = _upload(node, cia402.DEVICE_TYPE, "<I")
    r.vendor_id, r.product_code = _upload(node, cia402.VENDOR_ID, "<I"), _upload(node, cia402.PRODUCT_CODE, "<I")
    r.revision, r.serial = _upload(node, cia402.REVISION, "<I"), _upload(node, cia402.SERIAL, "<I")
    statusword = _upload(node, cia402.STATUSWORD, "<H")
    r.state = cia402.state_of(statusword) if statusword is not None else ""
    supported = _upload(node, cia402.SUPPORTED_DRIVE_MODES, "<I")
    if supported is not None:
        r.modes = [name for bit, name in MODE_NAMES.items() if supported & (1 << (bit - 1))]
    r.mode_display = _upload(node, cia402.MODES_DISPLAY, "<b")
    count = _upload(node, cia402.ERROR_HISTORY, "<B") or 0
    history = (_upload(node, cia402.ERROR_HISTORY, "<I", k) for k in range(1, min(count, 16) + 1))
    r.errors = [e for e in history if e is not None]
    del network[node_id]
    return r


def probe(network: canopen.Network, listen_s: float = 0.5) -> list[NodeReport]:
    """Every node that answers on `network`, in node id order."""
    beats: dict[int, int] = {}

    def on_heartbeat(can_id: int, data: bytes, timestamp: float) -> None:
        if data:
            beats[can_id - 0x700] = data[0] & 0x7F

    for node_id in range(1, 128):
        network.subscribe(0x700 + node_id, on_heartbeat)
    network.scanner.reset()
    network.scanner.search(limit=127)
    time.sleep(listen_s)
    found = sorted(set(network.scanner.nodes) | set(beats))
    reports = [read_node(network, node_id) for node_id in found]
    time.sleep(max(0.0, listen_s - 0.1))
    for r in reports:
        if r.node_id in beats:
            r.nmt = NMT_STATES.get(beats[r.node_id], f"0x{beats[r.node_id]:02X}")
    for node_id in range(1, 128):
        network.unsubscribe(0x700 + node_id, on_heartbeat)
    return reports
