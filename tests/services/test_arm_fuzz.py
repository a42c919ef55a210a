"""Fuzzing the arm's inputs: 10^5 generated arm.command, arm.lease and ball.prediction messages,
well typed (they passed decoding) but with extreme finite values, fed to the arm service between
real servo cycles on the virtual bus (numpy streams for the bulk, hypothesis for structured
cases it shrinks). The service never raises, and every setpoint that reaches the bus is finite,
within the joint range, and within the joint speed and acceleration limits."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ttbot.arm import cia402
from ttbot.arm.cycle import cycle_time
from ttbot.bus.messages import ArmCommand, ArmLease, BallPrediction
from ttbot.services.arm import ArmNode

CHANNELS = itertools.count()
EXTREME = st.sampled_from([0.0, -0.0, 1e300, -1e300, 5e-324, 1e-9, 3.0, -3.0, 1e150, 7.0, 0.5, -0.5])
FLOATS = st.one_of(EXTREME, st.floats(allow_nan=False, allow_infinity=False, width=64))


@st.composite
def command(draw, t0: float, q_wait: np.ndarray):
    n = draw(st.integers(1, 40))
    start = t0 + draw(st.sampled_from([-1.0, 0.0, 0.01, 0.5, 3.0, 1e9]))
    gaps = draw(st.lists(st.sampled_from([0.004, 1e-4, 0.05, 0.2, 1e6]), min_size=n - 1, max_size=n - 1))
    times = tuple(np.cumsum([start, *gaps]).tolist())
    base = np.tile(q_wait, (n, 1))
    noise = np.array(draw(st.lists(FLOATS, min_size=7 * n, max_size=7 * n))).reshape(n, 7)
    scale = draw(st.sampled_from([0.0, 1e-3, 0.1, 1.0]))
    with np.errstate(over="ignore", invalid="ignore"):
        q = base + scale * np.clip(noise, -1e6, 1e6)
    kind = draw(st.sampled_from(["strike", "recover", "hold", "dance"]))
    return ArmCommand(
        kind=kind,
        t_hit=draw(st.one_of(st.just(times[-1]), st.floats(0.0, 1e300))),
        ball_id=draw(st.integers(0, 2**31)),
        p_hit=tuple(draw(st.lists(FLOATS, min_size=3, max_size=3))),
        times=times,
        q=tuple(float(v) for v in q.ravel()),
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


def random_message(rng: np.random.Generator, now: float, q_wait: np.ndarray):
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
    n = int(rng.integers(1, 60))
    gaps = rng.choice([0.004, 1e-4, 0.05, 0.2, 1e6], n - 1)
    times = np.cumsum([now + float(rng.choice([-1.0, 0.0, 0.01, 0.5, 3.0, 1e9])), *gaps])
    scale = float(rng.choice([0.0, 1e-3, 0.1, 1.0, 1e6]))
    q = q_wait + scale * np.clip(rng.choice(POOL, (n, 7)) * rng.random((n, 7)), -1e6, 1e6)
    return ArmCommand(
        kind=str(rng.choice(["strike", "recover", "hold", "dance"])),
        t_hit=float(rng.choice([times[-1], times[0], 1e300, 0.0])),
        ball_id=int(rng.integers(0, 2**31)),
        p_hit=tuple(rng.choice(POOL, 3)),
        times=tuple(float(t) for t in times),
        q=tuple(float(v) for v in q.ravel()),
    )


def test_10_5_extreme_messages_never_crash_the_arm_nor_put_a_setpoint_outside_the_limits_on_the_bus(cfg):
    node = make_node(cfg)
    watch = SetpointWatch(node)
    rng = np.random.default_rng(14)
    try:
        for k in range(100_000):
            now = time.time()
            node.on_message(random_message(rng, now, node.arm.q_wait), now)
            if k % 40 == 0:
                node.on_tick(now)
        assert watch.sent and node.counters()["cycles"] >= 2500
        watch.check()
        refused = {k: v for k, v in node.counters().items() if k.startswith("refused_")}
        assert sum(refused.values()) > 10_000, refused
        assert node.counters()["commands"] > 0  # some were acceptable, and were followed within the limits
    finally:
        node.close()


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.data())
def test_structured_commands_found_by_hypothesis_stay_within_the_limits(cfg, arm_node, data):
    node, watch = arm_node
    now = time.time()
    for k in range(10):
        pick = data.draw(st.sampled_from(["command", "lease", "prediction"]))
        if pick == "command":
            msg = data.draw(command(now, node.arm.q_wait))
        elif pick == "lease":
            msg = ArmLease(t=now, state=data.draw(st.text(max_size=8)))
        else:
            msg = data.draw(prediction(now))
        node.on_message(msg, now)
        if k % 3 == 0:
            node.on_tick(time.time())
    watch.check()


@pytest.fixture(scope="module")
def arm_node(cfg):
    node = make_node(cfg)
    yield node, SetpointWatch(node)
    node.close()
