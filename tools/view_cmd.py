"""`ttbot view`: the session live in Foxglove, from the bus, read-only.

Starts the Foxglove SDK's WebSocket server on viewer.host:viewer.port (loopback only: the
server has no authentication; see app/viz/config.py) with the channels of the
scene builder (app/viz/scene.py), the same as `ttbot export` writes. While no viewer is
subscribed to any channel the process holds no bus subscription at all, so the robot's
publishers send it nothing and it only wakes a few times a second to look; the first
subscription connects it to every publisher, the last unsubscription disconnects it. The
server advertises no capability: a viewer can read channels and nothing else (no publishing,
parameters or services), so nothing it sends reaches the bus.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time

import foxglove
import zmq

from ttbot.errors import TtbotError
from ttbot.services.runtime import setup_logging
from ttbot.services.transport import Subscriber, endpoint, operator_security
from ttbot.settings import Config
from ttbot.tools.export_cmd import scene_builder
from ttbot.viz.channels import ViewChannels
from ttbot.viz.scene import INPUTS, view_topics

IDLE_POLL_S = 0.2  # how often an idle view looks for a new subscriber
LATEST_ONLY = frozenset({b"arm.state", b"sim.truth", b"ball.observation", b"ball.prediction"})
BUS_POLL_MS = 100

log = logging.getLogger("ttbot.view")


def register(sub, common: argparse.ArgumentParser) -> dict:
    sub.add_parser(
        "view", parents=[common], help="serve the session live to Foxglove (WebSocket, read-only, viewer.host:port)"
    )
    return {"view": run}


def view_argv(config_args: list[str]) -> list[str]:
    """The command line of a view process beside the services (`ttbot up --view`)."""
    return [sys.executable, "-m", "ttbot.tools.cli", "view", *config_args]


class Subscriptions:
    """The server's listener: how many channel subscriptions its viewers hold (called from its threads)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = 0

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._count += 1

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self._count = max(self._count - 1, 0)

    @property
    def count(self) -> int:
        with self._lock:
            return self._count


def run(args: argparse.Namespace, cfg: Config) -> int:
    setup_logging("view")
    stopping: list[int] = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stopping.append(1))
    security = operator_security(cfg.bus)  # the bus is read as the operator tools read it (CURVE, operator key)
    context = foxglove.Context()
    channels = ViewChannels(context, view_topics(list(cfg.bus.endpoints)))
    listener = Subscriptions()
    try:
        server = foxglove.start_server(
            name="ttbot", host=cfg.viewer.host, port=cfg.viewer.port, context=context, server_listener=listener
        )
    except Exception as err:  # the SDK's own (Rust) error type: the port is taken, the address not ours
        raise TtbotError(f"view: cannot serve on {cfg.viewer.host}:{cfg.viewer.port}: {err}") from None
    url = f"ws://{cfg.viewer.host}:{server.port}"
    print(f"ttbot view: {url} (Foxglove: Open connection, Foxglove WebSocket; layout config/foxglove/ttbot.json)")
    print("ttbot view: read-only; Ctrl-C stops", flush=True)
    log.info("serving", extra={"fields": {"url": url}})
    ctx = zmq.Context()
    try:
        _serve(cfg, channels, listener, ctx, stopping, security)
    finally:
        server.stop()
        channels.close()
        ctx.term()
    return 0


def _serve(
    cfg: Config, channels: ViewChannels, listener: Subscriptions, ctx: zmq.Context, stopping: list, security
) -> None:
    builder = scene_builder(cfg)
    clock = cfg.clock
    addresses = [endpoint(e, cfg.bus) for e in cfg.bus.endpoints.values()]
    batch_s = 0.5 / cfg.viewer.scene_rate_hz  # the bus is drained at twice the scene rate
    sub: Subscriber | None = None
    try:
        while not stopping:
            watched = listener.count > 0
            if watched and sub is None:
                sub = Subscriber(ctx, addresses, sorted(INPUTS), cfg.bus.rcvhwm, security=security)
                log.info("bus subscribed", extra={"fields": {"subscriptions": listener.count}})
            elif not watched and sub is not None:
                sub.close()
                sub = None
                log.info("bus unsubscribed: no viewer")
            if sub is None:
                time.sleep(IDLE_POLL_S)
                continue
            if not sub.socket.poll(BUS_POLL_MS):
                continue
            now = clock.at(time.time())
            for frames in _newest(sub.socket):
                msg = sub.decoder.decode(frames)
                for topic, payload in builder.feed(msg, now) if msg is not None else ():
                    channels.log(topic, payload, int(now * 1e9))
            time.sleep(batch_s)
    finally:
        if sub is not None:
            sub.close()


def _newest(sock: zmq.Socket) -> list[list[bytes]]:
    """Every message waiting, undecoded, but of the high-rate topics only the newest: a viewer's scene
    changes at scene_rate_hz, and decoding each arm state and ball position the bus carries (~850 a
    second) would cost the view more than the rest of its work (the live latency plot then shows
    the setpoint changes of the arm states it takes; `ttbot export` has them all)."""
    waiting: list[list[bytes]] = []
    while True:
        try:
            waiting.append(sock.recv_multipart(flags=zmq.NOBLOCK))
        except zmq.Again:
            break
    last = {f[0]: i for i, f in enumerate(waiting) if f and f[0] in LATEST_ONLY}
    return [f for i, f in enumerate(waiting) if not f or f[0] not in LATEST_ONLY or last[f[0]] == i]
