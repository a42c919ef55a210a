"""Fuzzing the arm's inputs: 10^5 generated arm.command (strike intents), arm.lease and
ball.prediction messages, well typed (they passed decoding) but with extreme finite values, fed to
the arm service between real servo cycles on the virtual bus (numpy streams for the bulk,
hypothesis for structured cases it shrinks). The service never raises, every setpoint that
reaches the bus is finite, within the joint range, and within the joint speed and acceleration
limits, and an intent the wire would let in is planned or refused with a reason, never a failure
of the planner."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.services.intents import BALL, NORMAL, SPEED
from ttbot.arm import cia402
from ttbot.arm.cycle import cycle_time
from ttbot.bus.meaning import MeaningCheck
from ttbot.bus.messages import ArmCommand, ArmLease, BallPrediction
from ttbot.services.arm import ArmNode

CHANNELS = itertools.count()
EXTREME = st.sampled_from([0.0, -0.0, 1e300, -1e300, 5e-324, 1e-9, 3.0, -3.0, 1e150, 7.0, 0.5, -0.5])
FLOATS = st.one_of(EXTREME, st.floats(allow_nan=False, allow_infinity=False, width=64))
AHEAD_S = [-1.0, 0.0, 0.03, 0.06, 0.2, 0.4, 1.9, 3.0, 1e9]  # hit times from now: too late .. too far ahead [s]


def vec3(draw: st.DrawFn, sensible: np.ndarray) -> tuple[float, ...]:
    """The sensible vector, one a little off it, or three extreme values."""
    near = st.builds(lambda d: tuple(sensible + d), st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3))
    extreme = st.lists(FLOATS, min_size=3, max_size=3).map(tuple)
    return tuple(float(v) for v in draw(st.one_of(st.just(tuple(sensible)), near, extreme)))


@st.composite
def command(draw: st.DrawFn, t0: float) -> ArmCommand:
    return ArmCommand(
        kind=draw(st.sampled_from(["strike", "recover"])),
        cause=draw(st.sampled_from(["plan", "correction", "recovery"])),
        intent_id=draw(st.integers(1, 2**31)),
        t_hit=draw(st.one_of(st.sampled_from(AHEAD_S).map(lambda a: max(0.0, t0 + a)), st.floats(0.0, 1e300))),
        ball_id=draw(st.integers(0, 2**31)),
        plan_id=draw(st.integers(0, 2**31)),
        p_hit=vec3(draw, BALL),
        racket_normal=vec3(draw, NORMAL),
        racket_velocity=vec3(draw, SPEED * NORMAL),
    )


@st.composite
def prediction(draw, t0: float):
    return BallPrediction(
        t=t0,
        ball_id=draw(st.integers(0, 10)),
        t_hit=t0 + draw(st.sampled_from([0.0, 0.05, 0.2, 1e300])),
        p_hit=tuple(draw(st.lists(FLOATS, min_size=3, max_size=3))),
        v_in=tuple(draw(st.lists(FLOATS, min_size=3, max_size=3))),
        w_in=(0.0, 0.0, 0.0),
        covariance=(0.0,) * 36,
    )


class SetpointWatch:
    """Every target position the link puts on the bus, checked against the arm's limits."""

    def __init__(self, node: ArmNode) -> None:
        self.node, self.sent = node, []
        send = node.link._send

        def watched(controlwords, targets):
            if np.all(np.asarray(controlwords) == cia402.ENABLE_OPERATION):
                q = node.link.units.from_counts(np.asarray(targets))
                self.sent.append((node.link._last_cycle, node.count["resets"], q))  # the cycle's own time
            send(controlwords, targets)

        node.link._send = watched

    def check(self) -> None:
        """Finite, in range, and (between two resets: a reset starts from the measured position,
        where the quick-stop ramp left the drive) within the joint speed limits."""
        arm = self.node.arm
        q = np.array([s for _, _, s in self.sent])
        assert np.all(np.isfinite(q))
        assert np.all(q >= arm.q_min - 1e-4) and np.all(q <= arm.q_max + 1e-4)
        t = np.array([t for t, _, _ in self.sent])
        same = np.diff([r for _, r, _ in self.sent]) == 0
        dt = np.array([cycle_time(e, self.node.tick_period_s) for e in np.diff(t)])
        v = np.diff(q, axis=0) / dt[:, None]
        assert np.all(np.abs(v[same]) <= arm.dq_max * 1.01 + 1e-4)
        both = same[1:] & same[:-1]
        dv = np.abs(np.diff(v, axis=0))[both]
        quantum = 2.0 / (self.node.link.units.counts_per_rad * dt[1:][both, None])  # positions go in whole counts
        assert np.all(dv <= arm.ddq_max * dt[1:][both, None] * 1.01 + quantum)


def make_node(cfg) -> ArmNode:
    # generating messages takes the test's loop longer than a servo period now and then: timing
    # faults are not what it tests
    can = replace(
        cfg.can,
        channel=f"ttbot-fuzz-{next(CHANNELS)}",
        simulated=True,
        interface="virtual",
        master_timeout_ms=2000,
        cycle_deadline_s=1.0,
    )
    node = ArmNode(replace(cfg, can=can))
    node.start(time.time())
    return node


POOL = np.array([0.0, -0.0, 1e300, -1e300, 5e-324, 1e-9, 3.0, -3.0, 1e150, 7.0, 0.5, -0.5, 0.01, -0.01])


def random_message(rng: np.random.Generator, now: float):
    """One well-typed message of extreme values: numpy streams, fast enough for 10^5 in CI."""
    pick = rng.integers(3)
    if pick == 0:
        return ArmLease(t=now, state=str(rng.integers(1000)))
    if pick == 1:
        return BallPrediction(
            t=now,
            ball_id=int(rng.integers(6)),
            t_hit=now + float(rng.choice([0.0, 0.05, 0.2, 1e300])),
            p_hit=tuple(rng.choice(POOL, 3)),
            v_in=tuple(rng.choice(POOL, 3)),
            w_in=(0.0,) * 3,
            covariance=(0.0,) * 36,
        )

    def vec(sensible: np.ndarray) -> tuple[float, ...]:
        pick = rng.integers(3)
        if pick == 0:
            return tuple(float(v) for v in sensible)
        if pick == 1:
            return tuple(float(v) for v in sensible + rng.uniform(-0.1, 0.1, 3))
        return tuple(float(v) for v in rng.choice(POOL, 3))

    return ArmCommand(
        kind=str(rng.choice(["strike", "recover"])),
        cause=str(rng.choice(["plan", "correction", "recovery"])),
        intent_id=int(rng.integers(1, 2**31)),
        t_hit=max(0.0, now + float(rng.choice(AHEAD_S))) if rng.random() < 0.9 else float(rng.choice(POOL[POOL >= 0])),
        ball_id=int(rng.integers(0, 2**31)) if rng.random() < 0.9 else 0,
        plan_id=int(rng.integers(0, 2**31)),
        p_hit=vec(BALL),
        racket_normal=vec(NORMAL),
        racket_velocity=vec(SPEED * NORMAL),
    )


def test_10_5_extreme_messages_never_crash_the_arm_nor_put_a_setpoint_outside_the_limits_on_the_bus(cfg):
    node = make_node(cfg)
    watch = SetpointWatch(node)
    rng = np.random.default_rng(14)
    try:
        for k in range(100_000):
            now = time.time()
            node.on_message(random_message(rng, now), now)
            if k % 40 == 0:
                node.on_tick(now)
        assert watch.sent and node.counters()["cycles"] >= 2500
        watch.check()
        refused = {k: v for k, v in node.counters().items() if k.startswith("refused_")}
        assert sum(refused.values()) > 10_000, refused
        assert {"refused_too_late", "refused_too_far_ahead", "refused_no_ball"} <= refused.keys(), refused
        assert node.counters()["commands"] > 0  # some were acceptable, were planned ...
        assert node.counters()["strokes"] > 0  # ... and played, within the limits
    finally:
        node.close()


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.data())
def test_structured_commands_found_by_hypothesis_stay_within_the_limits(cfg, arm_node, data):
    node, watch = arm_node
    edge = MeaningCheck(cfg.limits)
    now = time.time()
    failed, meaningless = node.motion.failed, False
    for k in range(10):
        pick = data.draw(st.sampled_from(["command", "lease", "prediction"]))
        if pick == "command":
            msg = data.draw(command(now))
            meaningless = meaningless or edge(msg, now) is not None
        elif pick == "lease":
            msg = ArmLease(t=now, state=data.draw(st.text(max_size=8)))
        else:
            msg = data.draw(prediction(now))
        node.on_message(msg, now)
        if k % 3 == 0:
            node.on_tick(time.time())
    assert node.motion.wait_idle()
    node.on_tick(time.time())  # the plans are picked up
    watch.check()
    if not meaningless:  # what the wire lets in is planned or refused with a reason
        assert node.motion.failed == failed


@pytest.fixture(scope="module")
def arm_node(cfg):
    node = make_node(cfg)
    yield node, SetpointWatch(node)
    node.close()
