"""Messages for fuzzing a service's inputs, and the edge a service's inputs pass through.

`Edge` is what the runtime does to each input: the real wire decoder with the service's own
meaning check (app/config/edge.py) and the receiver's clock, then the node's handler (via
services.runtime.Harness); every output must re-encode and pass the same checks.

`Mutator` makes message bodies from a valid one per topic with numpy random streams: fields
and elements replaced by extreme finite values (1e300, -1e300, 5e-324, 1e150...), wrong types,
huge lists, empty or long strings, invalid UTF-8, missing and unknown keys, times far from now,
other schema versions (an arm.command of version 1, an old fsm's knots, among them).
Cheap enough for 10^5 messages per service; `hypothesis_bodies` gives the same kinds of values
as hypothesis strategies, for structured cases that shrink.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from ttbot.bus.legacy import ArmTrajectoryV1
from ttbot.bus.meaning import MeaningCheck
from ttbot.bus.messages import (
    TOPICS,
    ArmCommand,
    ArmLease,
    ArmState,
    BallLanding,
    BallObservation,
    BallPrediction,
    BallTrack,
    FsmState,
    Heartbeat,
    Message,
    PlanReply,
    PlanRequest,
    SimEvent,
    SimTruth,
)
from ttbot.bus.wire import Decoder, encode
from ttbot.services.runtime import Harness, Node
from ttbot.settings import Config, edge_check

EXTREME_FLOATS = (1e300, -1e300, 5e-324, -5e-324, 1e150, -1e150, 1.7976931348623157e308, -0.0, 0.0, 1e-9, 1e9)
EXTREME_INTS = (0, -1, 2**63 - 1, -(2**63), 2**31, 10**12)
WAITING_Q = (1.047, -0.524, 1.396, 1.222, 1.396, 0.175, 0.436)  # about the waiting posture [rad]


def samples(now: float) -> dict[str, Message]:
    """One meaningful message per topic, at time `now` [s]."""
    prediction = BallPrediction(
        t=now,
        ball_id=3,
        t_hit=now + 0.4,
        p_hit=(0.36, -1.2, 0.34),
        v_in=(0.3, -4.5, 1.2),
        w_in=(0.0, 30.0, 0.0),
        covariance=tuple(float(i == j) * 1e-4 for i in range(6) for j in range(6)),
        t_capture=now,
    )
    return {
        m.topic: m
        for m in (
            BallObservation(t=now, p=(0.1, 0.2, 0.3), cameras=("ca", "cb"), residual_px=0.4, t_capture=now),
            BallTrack(t=now, ball_id=1, state=(0.0, 1.0, 0.3, 0.0, -5.0, 1.0), covariance=(0.0,) * 36),
            prediction,
            BallLanding(t=now, ball_id=3, p=(0.0, 0.75, 0.0), on_table=True),
            PlanRequest(request_id=1, prediction=prediction, mode="cooperative", t_capture=now),
            PlanReply(
                request_id=1,
                ok=True,
                cid=0.3679,
                p_target=(0.0, 0.75, 0.0),
                v_out=(0.0, 5.0, 1.5),
                racket_normal=(0.0, 0.6, 0.8),
                racket_velocity=(0.0, 3.0, 1.0),
                t_hit=now + 0.4,
                p_hit=(0.36, -1.2, 0.34),
                t_capture=now,
            ),
            ArmCommand(  # the strike intent of the plan reply above
                kind="strike",
                cause="plan",
                intent_id=1,
                t_hit=now + 0.4,
                ball_id=3,
                plan_id=1,
                plan_t_capture=now,
                p_hit=(0.36, -1.2, 0.34),
                racket_normal=(0.0, 0.6, 0.8),
                racket_velocity=(0.0, 3.0, 1.0),
                t_capture=now,
            ),
            ArmState(  # the arm's answer: it took that intent and strikes
                t=now,
                q=WAITING_Q,
                dq=(0.0,) * 7,
                drive_states=("operation_enabled",) * 7,
                intent_id=1,
                stroke="strike",
                stroke_t_hit=now + 0.4,
                stroke_t_end=now + 0.8,
                reach_m=0.05,
                reach_s=0.02,
            ),
            ArmLease(t=now, state="tracking"),
            FsmState(t=now, state="tracking", previous="waiting", reason="ball seen"),
            Heartbeat(service="tracker", t=now, state="running", counters={"received": 3}),
            SimTruth(t=now, ball_id=1, p=(0.0, 1.0, 0.3), v=(0.0, -5.0, 0.0), w=(0.0, 0.0, 0.0)),
            SimEvent(t=now, kind="landed", rally=1, returns=2, ball_id=4, p=(0.1, 0.8, 0.02), on_opponent_half=True),
        )
    }


def knots_sample(now: float, knots: int = 60) -> ArmTrajectoryV1:
    """A version-1 arm.command (an old fsm's sampled stroke, app/bus/legacy.py), meaningful at `now` [s]."""
    return ArmTrajectoryV1(
        kind="strike",
        cause="plan",
        t_hit=now + 0.2,
        ball_id=3,
        plan_id=1,
        p_hit=(0.36, -1.2, 0.34),
        times=tuple(now + 0.004 * k for k in range(knots)),
        q=WAITING_Q * knots,
        t_capture=now,
    )


def knots_body(now: float) -> dict:
    """The body of `knots_sample(now)`: what the live bus must drop and a recording's reader reads."""
    return body_of(knots_sample(now))


def body_of(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg)[1], raw=False)


def frames_of(topic: str, body: Any) -> list[bytes]:
    return [topic.encode(), msgpack.packb(body, use_bin_type=True)]


@dataclass
class Edge:
    """A node behind the real decoder and its meaning check, on the receiver's clock."""

    node: Node
    check: MeaningCheck
    decoder: Decoder = field(init=False)
    harness: Harness = field(init=False)
    handled: int = 0
    outputs: int = 0

    @staticmethod
    def of(node: Node, cfg: Config, extra_topics: Iterable[str] = ()) -> Edge:
        topics = list(node.inputs()) + list(extra_topics)
        return Edge(node, edge_check(cfg, topics))

    def __post_init__(self) -> None:
        self.decoder = Decoder(self.check)
        self.harness = Harness(self.node)
        self.out_check = Decoder(self.check)  # the same checks on what the node sends

    def deliver(self, frames: list[bytes], now: float) -> list[Message]:
        """The node's outputs for frames (none if they were dropped); each output re-encoded
        and decoded as its receivers will, which must keep it."""
        msg = self.decoder.decode(frames, now)
        if msg is None:
            return []
        self.handled += 1
        return self._checked(self.harness.send(msg, now), now)

    def send(self, msg: Message, now: float) -> list[Message]:
        return self.deliver(encode(msg), now)

    def tick(self, now: float) -> list[Message]:
        return self._checked(self.harness.tick(now), now)

    def _checked(self, out: list[Message], now: float) -> list[Message]:
        for msg in out:
            back = self.out_check.decode(encode(msg), now)
            dropped = self.out_check.last_error
            assert back is not None, f"{self.node.name} sent {str(msg)[:400]}, which its receivers drop: {dropped}"
        self.outputs += len(out)
        self.harness.outputs.clear()
        return out


class Mutator:
    """Bodies of one topic, from its meaningful sample, mutated by a numpy random stream."""

    def __init__(self, rng: np.random.Generator, now: float) -> None:
        self.rng = rng
        self.t0 = now
        self.base = {topic: body_of(msg) for topic, msg in samples(now).items()}

    def value(self, like: Any, now: float) -> Any:
        """A replacement for a value like `like`: extreme, wrong-typed or far from now."""
        rng = self.rng
        pick = rng.integers(12)
        if pick == 0:
            return EXTREME_FLOATS[rng.integers(len(EXTREME_FLOATS))]
        if pick == 1:
            return float(rng.choice([-1, 1]) * 10.0 ** rng.uniform(-320, 308))
        if pick == 2:
            return EXTREME_INTS[rng.integers(len(EXTREME_INTS))]
        if pick == 3:
            return now + float(rng.choice([-1, 1]) * 10.0 ** rng.uniform(-3, 12))  # a time near or far from now
        if pick == 4:
            return ["", "x" * int(rng.integers(0, 3000)), "ca", "\u00e9\u4e2d", "strike", "recover"][rng.integers(6)]
        if pick == 5:
            return [float(x) for x in rng.normal(0.0, 10.0 ** rng.uniform(-2, 300), int(rng.integers(0, 12)))]
        if pick == 6:
            return [0.0] * int(rng.choice([0, 1, 7, 36, 81, 5001, 40_000]))  # lengths at and past the limits
        if pick == 7:
            return [None, True, False, b"\xff\xfe", {}, {"a": 1}, [[1.0]], -1][rng.integers(8)]
        if pick == 8 and isinstance(like, list) and like:
            out = list(like)
            out[int(rng.integers(len(out)))] = self.value(out[0], now)
            return out
        if pick == 9 and isinstance(like, int | float) and not isinstance(like, bool):
            return like * float(10.0 ** rng.uniform(-10, 300)) * float(rng.choice([-1, 1]))
        if pick == 10 and isinstance(like, list) and like and all(type(x) in (int, float) for x in like):
            scale = 10.0 ** rng.uniform(0, 300)
            return [float(x) * scale for x in like]
        return like

    def body(self, topic: str, now: float, changes: int | None = None) -> dict | Any:
        """One body of `topic`: its sample at `now` with `changes` keys mutated (1 to 3 if None)."""
        rng = self.rng
        body = _at(self.base[topic], now - self.t0)
        if changes == 0:
            return body
        if topic == "plan.request" and rng.random() < 0.5:
            body["prediction"] = self.body("ball.prediction", now)
        keys = sorted(k for k in body if not k.startswith("_"))
        for _ in range(int(rng.integers(1, 4)) if changes is None else changes):
            key = keys[int(rng.integers(len(keys)))]
            roll = rng.random()
            if roll < 0.05:
                body.pop(key, None)
            elif roll < 0.08:
                body["x" * int(rng.integers(1, 5))] = 0.0
            else:
                body[key] = self.value(body.get(key), now)
        if rng.random() < 0.01:  # a version its receivers do not take: older (an old arm.command's knots) or newer
            version = TOPICS[topic].version
            if topic == "arm.command" and rng.random() < 0.5:
                return knots_body(now)
            body["_v"] = version - 1 if rng.random() < 0.5 else version + 1
        if rng.random() < 0.005:
            return [body]  # not a map
        return body

    def frames(self, topic: str, now: float) -> list[bytes]:
        body = self.body(topic, now)
        frames = frames_of(topic, body)
        if self.rng.random() < 0.01:  # a cut or a flipped byte
            raw = bytearray(frames[1])
            if raw:
                raw[int(self.rng.integers(len(raw)))] ^= 0xFF
            frames[1] = bytes(raw[: int(self.rng.integers(len(raw) + 1))])
        return frames


def _at(body: Any, shift: float) -> Any:
    """A copy of body with every time key moved by shift [s] (the samples are made at one time)."""
    out = {}
    for key, value in body.items():
        if isinstance(value, dict):
            out[key] = _at(value, shift)
        elif key in _TIME_KEYS and isinstance(value, float) and value:
            out[key] = value + shift
        elif isinstance(value, list):
            out[key] = list(value)
        else:
            out[key] = value
    return out


_TIME_KEYS = frozenset({"t", "t_hit", "t_capture", "t_sent", "plan_t_capture", "stroke_t_hit", "stroke_t_end"})

finite = st.one_of(
    st.sampled_from(EXTREME_FLOATS),
    st.floats(allow_nan=False, allow_infinity=False),
)
vec3 = st.tuples(finite, finite, finite)


def hypothesis_bodies(topic: str, now: float) -> st.SearchStrategy[dict]:
    """A hypothesis strategy of bodies of `topic`: its sample with fields replaced by extreme
    finite numbers, vectors, times near and far from `now`, strings and lists of any length."""
    base = body_of(samples(now)[topic])
    fields_ = sorted(k for k in base if not k.startswith("_"))
    values = st.one_of(
        finite,
        vec3.map(list),
        st.floats(now - 1e6, now + 1e6),
        st.integers(-(2**63), 2**63 - 1),
        st.text(max_size=40),
        st.lists(finite, max_size=100),
    )
    return st.dictionaries(st.sampled_from(fields_), values, max_size=4).map(lambda changes: {**base, **changes})


def forged(msg: Message, **changes: Any) -> list[bytes]:
    """Frames of msg with fields replaced (bypassing the dataclass: what a forger sends)."""
    body = body_of(msg)
    body.update(changes)
    return frames_of(msg.topic, body)
