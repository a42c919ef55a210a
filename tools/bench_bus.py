"""Benchmark cases of the bus: one hop between two processes, the floor of every path across them,
over plain ipc and with CURVE (what `bus.curve_ipc` costs).

A BallPrediction goes to an echo process over the services' own transport (ipc, msgpack,
validation on decode; CURVE encryption and the ZAP handshake with keys of a temporary folder
for `bus.hop_curve`) at the camera rate and comes back; one hop is half the round trip. A
burst of messages as fast as they go gives the sender's CPU time per message.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import zmq

from ttbot.bus.messages import ArmCommand, ArmState, BallPrediction, Message
from ttbot.bus.wire import Decoder, encode_stamped
from ttbot.services.auth import KeyRing, create_keys
from ttbot.services.transport import Publisher, Security, Subscriber
from ttbot.settings import Config, edge_check
from ttbot.tools.bench_case import Case

HOPS = 400  # messages timed, at RATE_HZ
RATE_HZ = 200.0
BURST = 2000  # messages sent back to back for the CPU figure
TOPIC = "ball.prediction"


def _security(folder: str, own: str, out: str, back: str) -> Security | None:
    """The policy of the bench ("bench" binds out, "echo" binds back); None without a key folder."""
    if not folder:
        return None
    return Security(KeyRing(Path(folder)), own, True, {out: "bench", back: "echo"})


def echo(listen: str, publish: str, keys: str = "") -> None:
    """The echo process: every prediction received is sent back at once; ball_id 0 ends it."""
    ctx = zmq.Context()
    security = _security(keys, "echo", listen, publish)
    sub = Subscriber(ctx, [listen], [TOPIC], rcvhwm=10_000, security=security)
    pub = Publisher(ctx, publish, "echo", sndhwm=1000, security=security)
    poller = zmq.Poller()
    poller.register(sub.socket, zmq.POLLIN)
    deadline = time.monotonic() + 120.0
    try:
        while time.monotonic() < deadline:
            if not poller.poll(100):
                continue
            for msg in sub.receive():
                if msg.ball_id == 0:
                    return
                if msg.ball_id < 1_000_000:  # the burst is not echoed
                    pub.publish(msg)
    finally:
        sub.close()
        pub.close()
        if security is not None:
            security.close()
        ctx.term()


def _prediction(ball_id: int) -> BallPrediction:
    return BallPrediction(
        t=time.time(), ball_id=ball_id, t_hit=1.0, p_hit=(0.3, -1.2, 0.3), v_in=(0.0, -5.0, 0.5),
        w_in=(0.0, 0.0, 0.0), covariance=(0.0,) * 36,
    )  # fmt: skip


def _hop_figures(curve: bool) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        out, back = f"ipc://{folder}/out.pub", f"ipc://{folder}/back.pub"
        keys = ""
        if curve:
            keys = f"{folder}/keys"
            create_keys(Path(keys), ["bench", "echo"])
        ctx = zmq.Context()
        security = _security(keys, "bench", out, back)
        pub = Publisher(ctx, out, "bench", sndhwm=10_000, security=security)
        code = f"from ttbot.tools.bench_bus import echo; echo({out!r}, {back!r}, {keys!r})"
        child = subprocess.Popen([sys.executable, "-c", code])
        sub = Subscriber(ctx, [back], [TOPIC], rcvhwm=1000, security=security)
        poller = zmq.Poller()
        poller.register(sub.socket, zmq.POLLIN)
        try:
            deadline = time.monotonic() + 60.0
            while not sub.receive():  # the slow joiner, both ways (and the handshakes)
                if time.monotonic() > deadline or child.poll() is not None:
                    return {"failed": "the echo process did not answer"}
                pub.publish(_prediction(1))
                time.sleep(0.01)
            time.sleep(0.05)
            sub.receive()
            trips = []
            for k in range(HOPS):
                sent = time.perf_counter()
                pub.publish(_prediction(2 + k))
                if poller.poll(1000) and sub.receive():
                    trips.append(time.perf_counter() - sent)
                time.sleep(max(0.0, 1.0 / RATE_HZ - (time.perf_counter() - sent)))
            cpu0 = time.process_time()  # every thread of this process: ZeroMQ encrypts in its I/O thread
            for k in range(BURST):
                pub.publish(_prediction(1_000_000 + k))
            time.sleep(0.2)  # the I/O thread sends what is queued
            send_cpu_us = (time.process_time() - cpu0) / BURST * 1e6
            pub.publish(_prediction(0))
            child.wait(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
            pub.close()
            sub.close()
            if security is not None:
                security.close()
            ctx.term()
    hop = np.array(trips) / 2.0 * 1000.0
    return {
        "hops": len(trips),
        "lost": HOPS - len(trips),
        "hop_ms": {"p50": float(np.percentile(hop, 50)), "p90": float(np.percentile(hop, 90)),
                   "p99": float(np.percentile(hop, 99))},
        "send_cpu_us_per_msg": round(send_cpu_us, 1),
    }  # fmt: skip


def _plain(cfg: Config) -> dict:
    return _hop_figures(curve=False)


def _curve(cfg: Config) -> dict:
    return _hop_figures(curve=True)


def _message(topic: str, now: float) -> Message:
    if topic == TOPIC:
        return replace(_prediction(1), t_hit=now + 0.4)
    if topic == "arm.state":
        return ArmState(t=now, q=WAITING_Q, dq=(0.01,) * 7, drive_states=("operation_enabled",) * 7, t_capture=now)
    return _intent(now)


def _decode(topic: str):
    """One message decoded as a subscriber does: msgpack, types and bounds, meaning at `now`."""

    def setup(cfg: Config):
        now = time.time()
        frames = encode_stamped(_message(topic, now), 1, "bench", now)
        decoder = Decoder(edge_check(cfg, [topic]))
        if decoder.decode(frames, now) is None:
            raise RuntimeError(f"the bench's {topic} is dropped: {decoder.last_error}")
        return lambda: decoder.decode(frames, now)

    return setup


def _encode(topic: str):
    """One message stamped and encoded as a publisher does."""

    def setup(cfg: Config):
        now = time.time()
        msg = _message(topic, now)
        return lambda: encode_stamped(msg, 1, "bench", now)

    return setup


WAITING_Q = (1.047, -0.524, 1.396, 1.222, 1.396, 0.175, 0.436)  # about the waiting posture [rad]


def _intent(now: float) -> ArmCommand:
    n = (0.0, 0.953, 0.302)  # unit within the wire's tolerance
    return ArmCommand(
        kind="strike", cause="plan", intent_id=1, t_hit=now + 0.4, ball_id=1, plan_id=1, plan_t_capture=now,
        p_hit=(0.3, -1.2, 0.3), racket_normal=n, racket_velocity=(0.0, 1.4, 0.45), t_capture=now,
    )  # fmt: skip


CASES = [
    Case("bus.hop", None, figures=_plain),  # figures only: across two processes
    Case("bus.hop_curve", None, figures=_curve),
    Case("bus.decode_prediction", _decode(TOPIC)),
    Case("bus.decode_intent", _decode("arm.command")),  # a strike intent (it was a 0.6 s stroke's 150 knots)
    Case("bus.decode_arm_state", _decode("arm.state")),  # the busiest topic: 250 Hz
    Case("bus.encode_prediction", _encode(TOPIC)),
    Case("bus.encode_intent", _encode("arm.command")),
    Case("bus.encode_arm_state", _encode("arm.state")),
]
