"""The service runtime every process shares: a Node's logic wired to sockets, a loop and systemd.

A service is a `Node` (dora-style): it names its inputs by service and topic, and turns each
message (and each timer tick) into the messages it outputs; it never sees a socket. `run`
gives it one: the PUB socket its config names, a SUB per input service, the plan
request/reply pair (DEALER in the fsm, ROUTER in the strategy engine), its control socket
(ROUTER, operator keys only: services/control.py), CURVE where services/transport.py says,
with the ZAP handler on the same loop, one poller loop, heartbeats with its counters, JSON log
lines on stdout (journald), sd_notify READY/WATCHDOG/STOPPING under systemd, SIGTERM/SIGINT to
stop and SIGHUP to reload the config. `Harness` runs a Node without sockets, for tests.

What a service survives:
- A malformed message is dropped and counted by the decoder (`dropped_<reason>`).
- Any exception out of a handler (on_message, on_tick, on_raw, start, on_control) is logged
  with what was handled (the topic, "tick", ...) and the exception's type and place, counted
  (`error_<Type>`), the message dropped, and the node's `on_failure(what, err, now)` called,
  so it can go to its safe state (its messages are sent); the loop goes on.
- A flood: each socket gives at most MAX_BATCH messages per loop iteration, so timers and
  heartbeats run between batches; of the plan requests waiting, only the newest of each
  requester is answered (`dropped_plan_superseded`), and of at most MAX_PLAN_CLIENTS
  requesters per batch (`dropped_plan_excess`).
- SIGHUP with a config it cannot read keeps the running one; a node that has no `reload`
  says that it applies a new config only at restart, instead of claiming a reload.

Health: `Node.health()` is the state the heartbeat carries while running ("running", or e.g.
"fault"), and `Node.health_reason()` one line saying why ("" when running). The control
socket's "status" reply carries both with the counters, pid and uptime, and what the node's
own `on_control("status")` adds (what `ttbot status` prints; it exits 1 when any state is not
"running").
"""

from __future__ import annotations

import gc
import json
import logging
import os
import signal
import socket
import sys
import time
import traceback
from abc import ABC, abstractmethod
from collections import Counter, OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import zmq

from ttbot.bus.messages import TOPICS, Heartbeat, Message, PlanReply, PlanRequest
from ttbot.bus.wire import Decoder, encode
from ttbot.errors import TtbotError
from ttbot.services.control import decode_request, encode_reply
from ttbot.services.transport import (
    HANDSHAKE_RETRY_S,
    MAX_BATCH,
    RECONNECT_IVL_MS,
    Claim,
    HandshakeWatch,
    Loop,
    Publisher,
    Security,
    Subscriber,
    endpoint,
    waiting,
)

if TYPE_CHECKING:
    from ttbot.settings import Config

MAX_PLAN_CLIENTS = 4  # distinct plan requesters answered per batch (the robot has one: the fsm)
LOGGED_PER_ERROR = 10  # an error type is logged this often, then at every power of ten of its count


class Node(ABC):
    """A service's logic: inputs in, outputs out; time is an argument."""

    name: str = ""
    tick_period_s: float | None = None  # on_tick is called this often (None: never)
    plan_client: bool = False  # sends plan requests (a DEALER to the strategy engine)
    plan_server: bool = False  # answers plan requests (the ROUTER)
    latest_only: frozenset[str] = frozenset()  # topics where only the newest waiting message matters
    raw: bool = False  # inputs go undecoded to on_raw (topic, body): the recorder stores bytes as they came
    drain_period_s: float = 0.0  # raw inputs taken in batches this often (wall s), not at each arrival (0)
    read_at_tick: frozenset[str] = frozenset()  # state only on_tick uses: a publisher's input of only these
    # topics is read just before each tick, not at each arrival (no wake-up per message)
    tick_late_s: float = 0.0  # how long after its slot of the tick timer's grid this on_tick runs
    # (simulated s; set by the service loop before each tick, 0 where a harness calls on_tick)

    @abstractmethod
    def inputs(self) -> tuple[str, ...]:
        """The topics the node takes, by name; which service publishes each is config (bus.dataflow)."""

    def subscriptions(self, dataflow: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
        """Publisher service -> the topics taken from it: each input topic from every service the
        dataflow table names for it; a topic it names no publisher for is a TtbotError."""
        out: dict[str, list[str]] = {}
        for topic in self.inputs():
            if not dataflow.get(topic):
                raise TtbotError(f"{self.name}: input topic {topic!r} has no publisher in bus.dataflow")
            for service in dataflow[topic]:
                out.setdefault(service, []).append(topic)
        return {service: tuple(topics) for service, topics in out.items()}

    def start(self, now: float) -> list[Message]:
        """Called once the sockets are up."""
        return []

    @abstractmethod
    def on_message(self, msg: Message, now: float) -> list[Message]:
        """One input message."""

    def on_tick(self, now: float) -> list[Message]:
        return []

    def on_raw(self, topic: str, body: bytes, now: float) -> None:  # noqa: B027 - only raw nodes have one
        """A raw input (only for raw nodes); topic is one of the known topics."""

    def counters(self) -> dict[str, int]:
        return {}

    def health(self) -> str:
        """The state the heartbeat and the status carry while the loop runs: "running", or e.g. "fault"."""
        return "running"

    def health_reason(self) -> str:
        """One line saying why health() is not "running" ("" when it is)."""
        return ""

    def on_failure(self, what: str, err: Exception, now: float) -> list[Message]:
        """Called after a handler raised err (what: the topic, "tick", "start", ...): go to the safe state."""
        return []

    def on_control(self, command: str, args: dict[str, Any], now: float) -> tuple[dict[str, Any], list[Message]]:
        """An operator's control request (services/control.py): the reply ({"ok": ...}) and messages to send."""
        return {"ok": False, "error": f"unknown command {command!r}"}, []

    def reload(self, cfg: Config) -> None:  # noqa: B027 - a node that does not override it cannot apply a reload
        """A new config (SIGHUP). Nodes that do not override this apply a new config only at restart."""

    def close(self) -> None:  # noqa: B027 - a node with nothing to release keeps this default
        """Release devices and files."""


def applies_reload(node: Node) -> bool:
    return type(node).reload is not Node.reload


@dataclass
class Harness:
    """A Node without sockets (dora's MockNode): feed messages and ticks, collect the outputs."""

    node: Node
    outputs: list[Message] = field(default_factory=list)

    def start(self, now: float) -> list[Message]:
        return self._keep(self.node.start(now))

    def send(self, msg: Message, now: float) -> list[Message]:
        return self._keep(self.node.on_message(msg, now))

    def tick(self, now: float) -> list[Message]:
        return self._keep(self.node.on_tick(now))

    def control(self, command: str, args: dict[str, Any], now: float) -> dict[str, Any]:
        reply, out = self.node.on_control(command, args, now)
        self._keep(out)
        return reply

    def fail(self, what: str, err: Exception, now: float) -> list[Message]:
        """What the runtime does after a handler raised err."""
        return self._keep(self.node.on_failure(what, err, now))

    def _keep(self, out: list[Message]) -> list[Message]:
        self.outputs.extend(out)
        return out


class JsonFormatter(logging.Formatter):
    """One JSON object per line: what journald keeps and jq reads."""

    def __init__(self, service: str) -> None:
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "t": round(record.created, 6),
            "service": self.service,
            "level": record.levelname,
            "msg": record.getMessage(),
        }
        entry.update(getattr(record, "fields", {}))
        return json.dumps(entry)


def setup_logging(service: str) -> logging.Logger:
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(JsonFormatter(service))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.INFO)
    logging.getLogger("can").setLevel(logging.WARNING)
    logging.getLogger("canopen").setLevel(logging.WARNING)
    return logging.getLogger(f"ttbot.{service}")


def sd_notify(state: str) -> bool:
    """Tell systemd (Type=notify) how we are: the $NOTIFY_SOCKET datagram protocol.

    Written here (a few lines) rather than taken from python-systemd, which needs libsystemd
    headers to build; without $NOTIFY_SOCKET (not under systemd) it does nothing."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]  # abstract namespace
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        try:
            sock.sendto(state.encode(), address)
        except OSError:
            return False
    return True


class GcWatch:
    """The garbage collector's pauses (gc.callbacks), for the heartbeat's counters: a full
    collection over a big heap can stop a loop for tens of milliseconds."""

    LONG_MS = 5.0

    def __init__(self) -> None:
        self.t0 = 0.0
        self.max_us = 0
        self.long = 0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self.t0 = time.perf_counter()
            return
        us = int((time.perf_counter() - self.t0) * 1e6)
        self.max_us = max(self.max_us, us)
        self.long += us > self.LONG_MS * 1000

    def reset(self) -> None:
        """Forget what was seen so far (the start-up's own full collection is not a loop's pause)."""
        self.max_us, self.long = 0, 0

    def close(self) -> None:
        gc.callbacks.remove(self._on_gc)


class Service:
    """One Node on real sockets in one loop."""

    def __init__(
        self,
        node: Node,
        cfg: Config,
        reload_config: Callable[[], Config] | None = None,
        security: Security | None = None,
    ) -> None:
        self.node, self.cfg = node, cfg
        self.reload_config = reload_config
        self.log = logging.getLogger(f"ttbot.{node.name}")
        self.ctx = zmq.Context()
        self.loop = Loop()
        self.errors: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()  # the runtime's own drops (plan floods, bad control requests)
        self.superseded = 0  # latest_only messages skipped for a newer one
        self.started = time.monotonic()
        self.state = "starting"
        self.requests: zmq.Socket | None = None  # DEALER: our plan requests
        self.request_watch: HandshakeWatch | None = None
        self.replies: zmq.Socket | None = None  # ROUTER: plan requests to us
        self.claims: list[Claim] = []
        self.subs: list[Subscriber] = []
        bus = cfg.bus
        self.clock = cfg.clock  # simulated time (app/clock.py): the wall clock unless a simulation runs slowed
        from ttbot.settings import edge_check  # the arm's model: here, so that ttbot status need not import it

        check = edge_check(cfg, node.inputs())  # what inputs must mean
        try:
            self.security = security or Security.of(bus, node.name)
            self.security.authenticate(self.ctx, self.loop.on_readable)  # before any server socket binds
            self.pub = Publisher(
                self.ctx, endpoint(bus.endpoints[node.name], bus), node.name, bus.sndhwm, self.clock, self.security
            )
            self.control = self.ctx.socket(zmq.ROUTER)
            self.control.setsockopt(zmq.LINGER, 0)
            self.claims.append(
                self.security.serve(self.control, endpoint(bus.control_endpoints[node.name], bus), "control")
            )
            self.loop.on_readable(self.control, self._on_control)
            for source, topics in node.subscriptions(bus.dataflow).items():
                if source not in bus.endpoints:
                    raise TtbotError(f"{node.name}: input service {source!r} has no endpoint in bus.endpoints")
                address = endpoint(bus.endpoints[source], bus)
                self.subs.append(Subscriber(self.ctx, [address], topics, bus.rcvhwm, check, self.security))
        except BaseException:
            self._close_sockets()
            raise
        self.request_decoder = Decoder(check)
        self.identities: dict[int, bytes] = {}
        self.gc = GcWatch()

    def now(self) -> float:
        """The time handed to the node [s]: the clock's, from the wall clock."""
        return self.clock.at(time.time())

    def open_requests(self) -> None:
        """The fsm's side of the plan request/reply: a DEALER, so a request never blocks the loop."""
        self.requests = self.ctx.socket(zmq.DEALER)
        self.requests.setsockopt(zmq.LINGER, 0)
        self.requests.setsockopt(zmq.RECONNECT_IVL, RECONNECT_IVL_MS)
        self.request_watch = HandshakeWatch(self.requests, lambda a: self.security.connect(self.requests, a))
        self.security.connect(self.requests, endpoint(self.cfg.bus.plan_endpoint, self.cfg.bus))
        self.loop.on_readable(self.requests, self._on_reply, sent_elsewhere=True)  # requests go out from any handler

    def serve_requests(self) -> None:
        """The strategy engine's side: a ROUTER answering each request to its sender."""
        self.replies = self.ctx.socket(zmq.ROUTER)
        self.replies.setsockopt(zmq.LINGER, 0)
        self.claims.append(
            self.security.serve(self.replies, endpoint(self.cfg.bus.plan_endpoint, self.cfg.bus), "plan")
        )
        self.loop.on_readable(self.replies, self._on_request, sent_elsewhere=True)

    def _handle(self, what: str, call: Callable[[], list[Message]]) -> None:
        try:
            out = call()
        except Exception as err:  # any: a handler's bug must not end the process (the message is dropped)
            out = self._failed(what, err)
        for msg in out:
            self._send(msg)

    def _failed(self, what: str, err: Exception) -> list[Message]:
        """Log and count a handler's exception, then let the node go to its safe state."""
        kind = type(err).__name__
        self.errors[kind] += 1
        n = self.errors[kind]
        if n <= LOGGED_PER_ERROR or str(n).strip("0") == "1":  # the first ones, then at 100, 1000, ...
            frame = traceback.extract_tb(err.__traceback__)[-1] if err.__traceback__ else None
            where = f"{frame.filename}:{frame.lineno} in {frame.name}" if frame else ""
            self.log.error(
                f"{what}: {kind}: {err}",
                extra={"fields": {"handling": what, "error": kind, "where": where, "count": n}},
            )
        try:
            return list(self.node.on_failure(what, err, self.now()))
        except Exception as again:  # the safe-state hook failed too: counted, and the loop still goes on
            self.errors[f"on_failure_{type(again).__name__}"] += 1
            self.log.error(f"on_failure after {kind}: {type(again).__name__}: {again}")
            return []

    def _send(self, msg: Message) -> None:
        if isinstance(msg, PlanRequest) and self.requests is not None:
            try:
                self.requests.send_multipart([b"", *encode(msg)], flags=zmq.NOBLOCK)
            except zmq.Again:
                self.errors["request_dropped"] += 1
        elif isinstance(msg, PlanReply) and self.replies is not None:
            identity = self.identities.pop(msg.request_id, None)
            if identity is not None:
                try:
                    self.replies.send_multipart([identity, b"", *encode(msg)], flags=zmq.NOBLOCK)
                except zmq.Again:
                    self.errors["reply_dropped"] += 1
        self.pub.publish(msg)  # requests and replies too: the recorder keeps them

    def _on_request(self) -> None:
        """A batch of plan requests: the newest of each requester is answered, the older ones dropped
        (the fsm waits for its latest request only), and at most MAX_PLAN_CLIENTS requesters per batch."""
        newest: OrderedDict[bytes, PlanRequest] = OrderedDict()
        for frames in waiting(self.replies, MAX_BATCH):
            if len(frames) < 3:
                self.request_decoder.dropped["framing"] += 1
                continue
            msg = self.request_decoder.decode(frames[2:], self.now())
            if not isinstance(msg, PlanRequest):
                continue
            if frames[0] in newest:
                self.dropped["plan_superseded"] += 1
                del newest[frames[0]]
            newest[frames[0]] = msg
        while len(newest) > MAX_PLAN_CLIENTS:
            newest.popitem(last=False)
            self.dropped["plan_excess"] += 1
        for identity, msg in newest.items():
            self.identities[msg.request_id] = identity
            while len(self.identities) > 4 * MAX_PLAN_CLIENTS:  # requests the node never answered
                self.identities.pop(next(iter(self.identities)))
            self._handle("plan.request", lambda m=msg: self.node.on_message(m, self.now()))

    def _on_reply(self) -> None:
        for frames in waiting(self.requests, MAX_BATCH):
            msg = self.request_decoder.decode(frames[1:] if frames and frames[0] == b"" else frames, self.now())
            if isinstance(msg, PlanReply):
                self._handle("plan.reply", lambda m=msg: self.node.on_message(m, self.now()))

    def _on_raw(self, sub: Subscriber, limit: int = MAX_BATCH) -> None:
        now = self.now()  # one receipt time per batch
        for frames in waiting(sub.socket, limit):
            topic = frames[0].decode("utf-8", "replace") if len(frames) == 2 else ""
            if topic not in TOPICS:
                sub.decoder.dropped["unknown_topic" if len(frames) == 2 else "framing"] += 1
                continue
            sub.decoder.decoded += 1
            self._handle(topic, lambda t=topic, b=frames[1]: self.node.on_raw(t, b, now) or [])

    def _drain_raw(self) -> None:
        """Every raw input's waiting messages: one wake-up for a batch of them, not one per message
        (each wake-up of the loop costs more than storing a message)."""
        for sub in self.subs:
            self._on_raw(sub, self.cfg.bus.rcvhwm)

    def _on_sub(self, sub: Subscriber) -> None:
        fresh = self.node.latest_only
        if sub.topics <= fresh:  # only the newest of each topic matters: the older are not even decoded
            msgs, passed_over = sub.newest(self.now(), MAX_BATCH)
            self.superseded += passed_over
        else:
            msgs = sub.receive(self.now(), MAX_BATCH)
        if fresh:  # freshness: of these topics only the newest of a batch is handled; the rest are counted
            newest = {m.topic: i for i, m in enumerate(msgs) if m.topic in fresh}
            self.superseded += sum(1 for i, m in enumerate(msgs) if m.topic in fresh and newest[m.topic] != i)
            msgs = [m for i, m in enumerate(msgs) if m.topic not in fresh or newest[m.topic] == i]
        for msg in msgs:
            self._handle(msg.topic, lambda m=msg: self.node.on_message(m, self.now()))

    def _tick(self, at_tick: list[Subscriber]) -> None:
        slot = time.monotonic() - self.loop.late_s  # the timer's slot this tick stands for [monotonic s]
        for sub in at_tick:
            self._on_sub(sub)

        def tick() -> list[Message]:
            now = self.now()
            self.node.tick_late_s = (time.monotonic() - slot) * self.clock.scale
            return self.node.on_tick(now)

        self._handle("tick", tick)

    def _on_control(self) -> None:
        for frames in waiting(self.control, MAX_BATCH):
            body = frames[2] if len(frames) == 3 and frames[1] == b"" else None
            req = decode_request(body) if body is not None else None
            if req is None:
                self.dropped["control_malformed"] += 1
                continue
            reply = self._control(req.command, req.args)
            try:
                self.control.send_multipart([frames[0], b"", encode_reply(req.id, reply)], flags=zmq.NOBLOCK)
            except zmq.Again:
                self.dropped["control_reply"] += 1

    def _control(self, command: str, args: dict[str, Any]) -> dict[str, Any]:
        if command == "status":  # asked often (ttbot status, monitoring): not logged
            state, reason = self.health()
            reply = {
                "ok": True, "service": self.node.name, "state": state, "reason": reason, "pid": os.getpid(),
                "uptime_s": round(time.monotonic() - self.started, 3), "counters": self.counters(),
            }  # fmt: skip
            return self._node_status(args) | reply
        self.log.info(f"control: {command}", extra={"fields": {"command": command, "args": args}})
        try:
            reply, out = self.node.on_control(command, args, self.now())
        except Exception as err:  # a failing command is answered, counted, and the node told
            out = self._failed(f"control {command}", err)
            reply = {"ok": False, "error": f"{type(err).__name__}: {err}"}
        for msg in out:
            self._send(msg)
        return reply if isinstance(reply, dict) else {"ok": False, "error": "the node's reply is not a map"}

    def _node_status(self, args: dict[str, Any]) -> dict[str, Any]:
        """What the node itself says to "status" (e.g. the arm's fault kind), if it answers it."""
        try:
            extra, out = self.node.on_control("status", args, self.now())
        except Exception as err:  # the runtime's own status is answered all the same
            self._send_all(self._failed("control status", err))
            return {}
        self._send_all(out)
        return extra if isinstance(extra, dict) and extra.get("ok") else {}

    def health(self) -> tuple[str, str]:
        """(state, reason): the runtime's own state, and once running the node's health."""
        if self.state != "running":
            return self.state, ""
        try:
            return str(self.node.health()), str(self.node.health_reason())
        except Exception as err:  # a health check that fails is a fault, not the end of the process
            self.errors[type(err).__name__] += 1
            return "fault", f"health check failed: {type(err).__name__}: {err}"

    def counters(self) -> dict[str, int]:
        out = dict(self.node.counters())
        out["sent"], out["send_dropped"] = self.pub.sent, self.pub.dropped
        decoders = [s.decoder for s in self.subs] + [self.request_decoder]
        out["received"] = sum(d.decoded for d in decoders)
        out["superseded"] = self.superseded
        out["gc_max_us"], out["gc_pauses_over_5ms"] = self.gc.max_us, self.gc.long
        out["cpu_ms"] = int(time.process_time() * 1000.0)  # the process's CPU so far, all threads (the report's CPU)
        for d in decoders:
            for reason, n in d.dropped.items():
                out[f"dropped_{reason}"] = out.get(f"dropped_{reason}", 0) + n
        for reason, n in self.dropped.items():
            out[f"dropped_{reason}"] = out.get(f"dropped_{reason}", 0) + n
        for domain, n in self.security.denied.items():
            out[f"denied_{domain}"] = n
        for watch in self.watches():
            for kind, n in watch.failed.items():
                out[f"handshake_failed_{kind}"] = out.get(f"handshake_failed_{kind}", 0) + n
        for name, n in self.errors.items():
            out[f"error_{name}"] = n
        return out

    def heartbeat(self) -> None:
        state, _ = self.health()
        self.pub.publish(Heartbeat(service=self.node.name, t=self.now(), state=state, counters=self.counters()))
        if os.environ.get("WATCHDOG_USEC"):
            sd_notify("WATCHDOG=1")

    def reload(self) -> None:
        if self.reload_config is None:
            return
        if not applies_reload(self.node):
            self.log.warning(f"SIGHUP: the {self.node.name} service applies a new config only at restart; unchanged")
            return
        try:
            cfg = self.reload_config()
        except Exception as err:  # unreadable or invalid: the running config stays
            self.log.error(f"reload refused, the running config stays: {type(err).__name__}: {err}")
            return
        try:
            self.node.reload(cfg)
        except Exception as err:
            self._send_all(self._failed("reload", err))
            return
        self.cfg = cfg
        self.log.info("config reloaded", extra={"fields": {"mode": cfg.mode.name}})

    def _send_all(self, out: list[Message]) -> None:
        for msg in out:
            self._send(msg)

    def _watch_handshakes(self) -> None:
        """The monitors' handshake failures, and the endpoints due to be connected again. Read on
        this timer, not by the poller: each socket in the poll costs every wake-up of the loop two
        more system calls, for events that come seldom and are acted on HANDSHAKE_RETRY_S later."""
        for watch in self.watches():
            watch.on_event()
            watch.retry()
        self.loop.recheck()  # a connect may have taken a socket's news of a message (services/transport.py Loop)

    def watches(self) -> list[HandshakeWatch]:
        return [w for w in [s.watch for s in self.subs] + [self.request_watch] if w is not None]

    def run(self) -> None:
        drained = self.node.raw and self.node.drain_period_s > 0
        if drained:
            self.loop.every(self.node.drain_period_s, self._drain_raw)
        at_tick = [s for s in self.subs if self.node.tick_period_s and s.topics <= self.node.read_at_tick]
        for sub in self.subs:
            handler = self._on_raw if self.node.raw else self._on_sub
            if not drained and sub not in at_tick:
                self.loop.on_readable(sub.socket, lambda s=sub, h=handler: h(s))
        self.loop.every(HANDSHAKE_RETRY_S / 2, self._watch_handshakes)
        if self.node.tick_period_s:
            self.loop.every(
                self.clock.wall_period(self.node.tick_period_s),
                lambda: self._tick(at_tick),
            )
        self.loop.every(self.cfg.bus.heartbeat_period_s, self.heartbeat)
        try:
            self._handle("start", lambda: self.node.start(self.now()))
            # what start-up built (models, the CAN stack, tables) lives as long as the process: out of
            # the collector's way, so its full collections stay short (and the loop's pauses with them)
            gc.collect()
            gc.freeze()
            self.gc.reset()
            self.state = "running"
            self.heartbeat()
            sd_notify("READY=1")
            self.log.info("running", extra={"fields": {"endpoint": self.pub.address}})
            self.loop.run(on_reload=self.reload)
        finally:
            self.state = "stopping"
            sd_notify("STOPPING=1")
            self.heartbeat()
            try:
                self.node.close()
            finally:
                self.log.info("stopped", extra={"fields": {"counters": self.counters()}})
                self._close_sockets()
                self.gc.close()

    def _close_sockets(self) -> None:
        for sub in self.subs:
            sub.close()
        if self.request_watch is not None:
            self.request_watch.close()
        for sock in (self.requests, self.replies, getattr(self, "control", None)):
            if sock is not None:
                sock.close(linger=0)
        for claim in self.claims:
            claim.release()
        if hasattr(self, "pub"):
            self.pub.close()
        if hasattr(self, "security"):
            self.security.close()
        self.loop.close()
        self.ctx.destroy(linger=0)  # and any socket a failed start-up left open, so this never waits


def run_service(node_factory: Callable[[Config], Node], files: Sequence[str], sets: Sequence[str]) -> int:
    """`ttbot service NAME`: build the node from the config and run it until SIGTERM."""
    from ttbot.settings import load_config  # the whole schema: not for ttbot status, which imports this module

    cfg = load_config(files, sets)
    # building a node can take a second (the strategy's planner loads its compiled rollouts): a
    # SIGTERM meanwhile is a clean stop, not the default's death by the signal
    stop: list[int] = []
    default = signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = node_factory(cfg)
    signal.signal(signal.SIGTERM, default)
    setup_logging(node.name)
    if stop:
        logging.getLogger(f"ttbot.{node.name}").info("stopped while starting")
        return 0
    service = Service(node, cfg, reload_config=lambda: load_config(files, sets))
    if node.plan_client:
        service.open_requests()
    if node.plan_server:
        service.serve_requests()
    service.run()
    return 0
