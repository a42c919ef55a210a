"""Control requests: an operator tool asks one service to do something, and gets its answer.

Each service binds a ROUTER at its `bus.control_endpoints` address, always with CURVE, and
its ZAP handler accepts operator keys only (services/auth.py): `request(cfg, "arm", "reset")`
connects a DEALER with the operator key pair, sends one request and waits for the reply. A
request is one frame of msgpack `{"v": 1, "id": n, "command": str, "args": {str: ...}}` after
the empty delimiter; the reply is `{"v": 1, "id": n, "ok": bool, ...}`. The runtime answers
"status" itself (state, reason, counters, pid, uptime) and hands every other command to the
node's `on_control`; a malformed request is dropped and counted (no reply).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import msgpack
import zmq

from ttbot.bus.config import BusConfig, BusOnly
from ttbot.errors import TtbotError
from ttbot.services.transport import Security, endpoint, operator_security

if TYPE_CHECKING:
    from ttbot.settings import Config

VERSION = 1
MAX_REQUEST_BYTES = 64 << 10
MAX_COMMAND_CHARS = 64
_ids = itertools.count(1)


@dataclass(frozen=True)
class Request:
    id: int
    command: str
    args: dict[str, Any]


def encode_request(command: str, args: dict[str, Any] | None = None, request_id: int = 0) -> bytes:
    return msgpack.packb({"v": VERSION, "id": request_id, "command": command, "args": args or {}}, use_bin_type=True)


def decode_request(body: bytes) -> Request | None:
    """A request, or None if it is not one (too large, not msgpack, wrong fields or types)."""
    if len(body) > MAX_REQUEST_BYTES:
        return None
    try:
        data = msgpack.unpackb(body, raw=False, strict_map_key=True)
    except Exception:  # msgpack raises a dozen types for bad bytes; all mean "drop"
        return None
    if not isinstance(data, dict) or data.get("v") != VERSION:
        return None
    rid, command, args = data.get("id"), data.get("command"), data.get("args", {})
    if not isinstance(rid, int) or isinstance(rid, bool) or not 0 <= rid < 1 << 63:
        return None
    if not isinstance(command, str) or not 0 < len(command) <= MAX_COMMAND_CHARS or not command.isprintable():
        return None
    if not isinstance(args, dict) or not all(isinstance(k, str) for k in args):
        return None
    return Request(rid, command, args)


def encode_reply(request_id: int, reply: dict[str, Any]) -> bytes:
    """The reply's bytes; a reply that msgpack cannot carry becomes an error reply."""
    body = {"ok": False, **reply, "v": VERSION, "id": request_id}
    try:
        return msgpack.packb(body, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as err:
        return msgpack.packb(
            {"v": VERSION, "id": request_id, "ok": False, "error": f"reply not serialisable: {err}"},
            use_bin_type=True,
        )


def ask(
    bus: BusConfig,
    commands: dict[str, tuple[str, dict[str, Any]]],
    timeout_s: float,
    security: Security | None = None,
) -> dict[str, dict[str, Any] | None]:
    """Send each service its (command, args) at once and wait up to timeout_s for all replies;
    a service that did not answer in time maps to None."""
    unknown = sorted(set(commands) - set(bus.control_endpoints))
    if unknown:
        raise TtbotError(f"no control endpoint for {', '.join(unknown)} (bus.control_endpoints)")
    sec = security or operator_security(bus)
    ctx = zmq.Context()
    sockets: dict[zmq.Socket, tuple[str, int]] = {}
    waiting: set[zmq.Socket] = set()  # sent, no reply yet
    replies: dict[str, dict[str, Any] | None] = dict.fromkeys(commands)
    try:
        poller = zmq.Poller()
        for service, (command, args) in commands.items():
            sock = ctx.socket(zmq.DEALER)
            sock.setsockopt(zmq.LINGER, 0)
            sec.connect(sock, endpoint(bus.control_endpoints[service], bus))
            rid = next(_ids)
            sockets[sock] = (service, rid)
            try:  # never blocks: a DEALER whose handshake was refused has no peer to queue for
                sock.send_multipart([b"", encode_request(command, args, rid)], flags=zmq.NOBLOCK)
            except zmq.Again:
                continue
            poller.register(sock, zmq.POLLIN)
            waiting.add(sock)
        deadline = time.monotonic() + timeout_s
        while waiting and (left := deadline - time.monotonic()) > 0:
            for sock, _ in poller.poll(max(1, int(left * 1000))):
                service, rid = sockets[sock]
                reply = _reply(sock.recv_multipart(), rid)
                if reply is not None:
                    replies[service] = reply
                    waiting.discard(sock)
                    poller.unregister(sock)
    finally:
        for sock in sockets:
            sock.close(linger=0)
        if security is None:
            sec.close()
        ctx.term()
    return replies


def _reply(frames: list[bytes], rid: int) -> dict[str, Any] | None:
    if len(frames) != 2 or frames[0] != b"":
        return None
    try:
        data = msgpack.unpackb(frames[1], raw=False)
    except Exception:  # not a reply of ours
        return None
    if not isinstance(data, dict) or data.get("id") != rid:
        return None
    return data


def request(
    cfg: Config | BusOnly, service: str, command: str, args: dict[str, Any] | None = None, timeout_s: float = 2.0
) -> dict[str, Any]:
    """One control request to one service: its reply, or TtbotError if none came within timeout_s."""
    reply = ask(cfg.bus, {service: (command, args or {})}, timeout_s)[service]
    if reply is None:
        raise TtbotError(f"{service}: no reply to {command!r} within {timeout_s:g} s (is it running?)")
    return reply


def ask_all(
    bus: BusConfig, services: Iterable[str], command: str, timeout_s: float
) -> dict[str, dict[str, Any] | None]:
    """The same command to several services at once."""
    return ask(bus, {s: (command, {}) for s in services}, timeout_s)
