"""Fuzzing every service's inputs: 10^5 generated messages per service, through the real wire
decoder and meaning check into the node (services.runtime.Harness), with its timer ticking.

No exception may escape a handler, and every message a node sends must re-encode and pass the
same checks its receivers make (no non-finite or out-of-limit value reaches the bus). The bulk
comes from numpy random streams of extreme finite values (tests/fuzz_messages.py); hypothesis
adds structured cases that shrink to the smallest failing message. TTBOT_FUZZ_MESSAGES sets
the count per service (default 10^5).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzz_messages import Edge, Mutator, frames_of, hypothesis_bodies
from ttbot.bus.messages import PlanRequest
from ttbot.services.capture import CaptureNode
from ttbot.services.fsm import FsmNode
from ttbot.services.recorder import RecorderNode
from ttbot.services.runtime import Node
from ttbot.services.sim import SimNode
from ttbot.services.strategy import StrategyNode
from ttbot.services.tracker import TrackerNode
from ttbot.settings import Config, load_config

MESSAGES = int(os.environ.get("TTBOT_FUZZ_MESSAGES", "100000"))
T0 = 1.0e6  # the receiver's clock at the start [s]
STEP_S = 0.0005  # the clock's advance per message
# how often a message is sent unchanged (a meaningful one, handled in full): the planning and
# rendering services cost milliseconds per handled message, the others microseconds
PLAIN = {"tracker": 0.05, "strategy": 0.01, "fsm": 0.05, "capture": 0.002, "sim": 0.1, "recorder": 0.2}
EXTRA_TOPICS = {"fsm": ("plan.reply",), "strategy": ("plan.request",)}


@pytest.fixture(scope="module")
def fuzz_cfg(tmp_path_factory) -> Config:
    data = tmp_path_factory.mktemp("fuzz-data")
    return load_config(sets=[f'paths.data_dir="{data}"', f'recorder.file="{data}/fuzz.mcap"'])


NODES: dict[str, Callable[[Config], Node]] = {
    "tracker": TrackerNode,
    "strategy": StrategyNode,
    "fsm": FsmNode,
    "capture": CaptureNode,
    "sim": SimNode,
    "recorder": RecorderNode,
}


def topics_of(name: str, edge: Edge) -> list[str]:
    return list(edge.node.inputs()) + list(EXTRA_TOPICS.get(name, ()))


def make_edge(name: str, cfg: Config, request) -> Edge:
    if name == "sim":
        request.getfixturevalue("shared_data")  # the opponent's balls are real ball states
    node = NODES[name](cfg)
    edge = Edge.of(node, cfg, EXTRA_TOPICS.get(name, ()))
    edge.harness.start(T0)
    return edge


@pytest.mark.parametrize("name", list(NODES))
def test_no_generated_message_kills_a_service_or_makes_it_send_one_its_receivers_drop(name, fuzz_cfg, request):
    edge = make_edge(name, fuzz_cfg, request)
    node = edge.node
    rng = np.random.default_rng(sum(map(ord, name)))
    mutator = Mutator(rng, T0)
    topics = ["sim.truth", "arm.state"] if name == "recorder" else topics_of(name, edge)
    plain = PLAIN[name]
    tick_every = max(1, round((node.tick_period_s or 0.0) / STEP_S)) if node.tick_period_s else 0
    last_request = 0
    started = time.perf_counter()
    for k in range(MESSAGES):
        now = T0 + k * STEP_S
        topic = topics[int(rng.integers(len(topics)))]
        if rng.random() < plain:
            body = mutator.body(topic, now, changes=0)
            if topic == "plan.reply" and last_request:
                body["request_id"] = last_request
            frames = frames_of(topic, body)
        else:
            frames = mutator.frames(topic, now)
        if node.raw:
            node.on_raw(topic, frames[1], now)
            continue
        for msg in edge.deliver(frames, now):
            if isinstance(msg, PlanRequest):
                last_request = msg.request_id
        if tick_every and k % tick_every == 0:
            edge.tick(now)
    seconds = time.perf_counter() - started
    node.close()
    print(
        f"fuzz {name}: {MESSAGES} messages in {seconds:.1f} s, {edge.handled} handled, {edge.outputs} sent, "
        f"crashes 0, dropped {dict(edge.decoder.dropped.most_common())}"
    )
    assert edge.handled > 0 or node.raw  # some got through: the handlers were exercised


@pytest.mark.parametrize("name", ["tracker", "strategy", "fsm", "sim"])
def test_structured_extreme_messages_shrink_to_the_smallest_that_kills(name, fuzz_cfg, request):
    edge = make_edge(name, fuzz_cfg, request)
    topics = topics_of(name, edge)

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(st.tuples(*(hypothesis_bodies(t, T0) for t in topics)))
    def feed(bodies):
        for topic, body in zip(topics, bodies, strict=True):
            edge.deliver(frames_of(topic, body), T0)
        if edge.node.tick_period_s:
            edge.tick(T0)

    feed()
    edge.node.close()
