"""A CAN bus between processes of one host, as a python-can interface (`interface = "ttbot_uds"`).

Simulated drives run in their own process, as real drives are devices of their own, so the
arm's process carries the master side only. python-can's `virtual` bus does not leave its
process, and `udp_multicast` costs 17-27 us of CPU to send and 28-39 us to receive a frame here
(msgpack per frame, every bus gets its own frames back over the multicast loopback): at 250 Hz
with seven drives that alone was a quarter of a core for the master. `vcan` needs a kernel with
CAN, which a container may lack.

This bus is a folder (the channel): every participant binds a Unix datagram socket in it and
sends each frame to the sockets of all the others (CAN is a broadcast medium; a participant
does not get its own frames). A frame is a fixed 22-byte record. The frames sent inside
`batch()` (a servo cycle's setpoints and SYNC, the drives' answers to one SYNC) travel in one
datagram: one system call per peer instead of one per frame, and the kernel queues only 10
datagrams per receiver (net.unix.max_dgram_qlen), which single frames overran. The peer list is
read from the folder again when the folder changes (a participant joined: its socket was made;
looked at every 20 ms at most), when a send finds a socket gone, and every second; a dead
participant's socket is removed; each peer is sent to over a socket connected to it (no path
lookup per datagram). The folder lives in the runtime folder (0700), so only the service user
reaches the drives.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import can
from can import BusABC, CanProtocol, Message

FRAME = struct.Struct("<dIBB8s")  # timestamp [s], arbitration id, flags, dlc, data
EXTENDED, REMOTE, ERROR = 1, 2, 4
RESCAN_S = 1.0
MTIME_CHECK_S = 0.02  # the folder is looked at (a stat) at most this often: not at every one of 500 writes a second
MAX_DATAGRAM = 64 * 1024
MAX_BATCH = MAX_DATAGRAM // FRAME.size


@contextlib.contextmanager
def batched(bus: BusABC | None) -> Iterator[None]:
    """Frames sent on `bus` inside travel together when the bus can batch them (this one can)."""
    if isinstance(bus, UnixDatagramBus):
        with bus.batch():
            yield
    else:
        yield


class UnixDatagramBus(BusABC):
    """python-can bus over Unix datagram sockets in the folder `channel`."""

    def __init__(self, channel: str, *args, **kwargs) -> None:
        self.folder = Path(channel)
        self.folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.path = self.folder / f"{os.getpid()}-{id(self):x}.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(self.path))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setblocking(False)
        self.channel_info = f"ttbot_uds {channel}"
        self._can_protocol = CanProtocol.CAN_20
        self._peers: dict[str, socket.socket] = {}
        self._scanned = 0.0
        self._checked = 0.0  # when the folder's mtime was last looked at [monotonic s]
        self._mtime = 0
        self._batch: list[bytes] | None = None
        self._pending: deque[Message] = deque()
        self.lost = 0  # frames a full peer queue did not take
        self._scan()
        super().__init__(channel, *args, **kwargs)

    def _folder_mtime(self) -> int:
        try:
            return os.stat(self.folder).st_mtime_ns
        except OSError:
            return 0

    def _scan(self) -> None:
        self._mtime = self._folder_mtime()
        mine = self.path.name
        found = {str(p) for p in self.folder.glob("*.sock") if p.name != mine}
        for gone in set(self._peers) - found:
            self._peers.pop(gone).close()
        for path in found - set(self._peers):
            peer = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            peer.setblocking(False)
            try:
                peer.connect(path)
            except (ConnectionRefusedError, FileNotFoundError):
                peer.close()
                with contextlib.suppress(OSError):
                    os.unlink(path)  # its process died: its socket was left behind
                continue
            self._peers[path] = peer
        self._scanned = time.monotonic()

    def fileno(self) -> int:
        return self.sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if not self._pending:
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except BlockingIOError:
                ready, _, _ = select.select([self.sock], [], [], timeout)
                if not ready:
                    return None, False
                try:
                    data = self.sock.recv(MAX_DATAGRAM)
                except BlockingIOError:
                    return None, False
            except OSError as err:
                raise can.CanOperationError(f"receive on {self.folder}: {err}") from err
            for stamp, can_id, flags, dlc, payload in FRAME.iter_unpack(data[: len(data) - len(data) % FRAME.size]):
                self._pending.append(
                    Message(
                        timestamp=stamp,
                        arbitration_id=can_id,
                        is_extended_id=bool(flags & EXTENDED),
                        is_remote_frame=bool(flags & REMOTE),
                        is_error_frame=bool(flags & ERROR),
                        dlc=dlc,
                        data=payload[:dlc],
                        channel=self.channel_info,
                        check=False,
                    )
                )
            if not self._pending:
                return None, False
        return self._pending.popleft(), False

    def send(self, msg: Message, timeout: float | None = None) -> None:
        flags = (EXTENDED if msg.is_extended_id else 0) | (REMOTE if msg.is_remote_frame else 0)
        frame = FRAME.pack(time.time(), msg.arbitration_id, flags, msg.dlc, bytes(msg.data))
        if self._batch is not None and len(self._batch) < MAX_BATCH:
            self._batch.append(frame)
            return
        self._write(frame)

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """The frames sent inside go out in one datagram when it ends (nested batches join the outer)."""
        if self._batch is not None:
            yield
            return
        self._batch = []
        try:
            yield
        finally:
            frames, self._batch = self._batch, None
            if frames:
                self._write(b"".join(frames))

    def _write(self, data: bytes) -> None:
        now = time.monotonic()
        if now - self._checked >= MTIME_CHECK_S:
            self._checked = now
            if self._folder_mtime() != self._mtime or now - self._scanned > RESCAN_S:
                self._scan()  # a participant joined or left (its socket was made or removed)
        gone = []
        for path, peer in self._peers.items():
            try:
                peer.send(data)
            except (ConnectionRefusedError, FileNotFoundError):
                gone.append(path)  # its process died
            except BlockingIOError:
                self.lost += len(data) // FRAME.size  # that peer's queue is full: lost, as on an overloaded bus
            except OSError as err:
                raise can.CanOperationError(f"send to {path}: {err}") from err
        for path in gone:
            self._peers.pop(path).close()
            with contextlib.suppress(OSError):
                os.unlink(path)

    def shutdown(self) -> None:
        super().shutdown()
        for peer in self._peers.values():
            peer.close()
        self.sock.close()
        with contextlib.suppress(OSError):
            self.path.unlink()
