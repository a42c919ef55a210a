"""The service runtime on real sockets: a Node served, bad messages counted, heartbeats, SIGTERM,
any exception survived, health in the heartbeat and the status, SIGHUP, floods."""

from __future__ import annotations

import contextlib
import gc
import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
import zmq

from tests.services.conftest import run_with, secured
from ttbot.bus.messages import BallObservation, BallPrediction, FsmState, Heartbeat, PlanRequest, SimTruth
from ttbot.bus.wire import encode
from ttbot.clock import Clock
from ttbot.services.runtime import GcWatch, Harness, Node, Service
from ttbot.services.tracker import TrackerNode
from ttbot.services.transport import Publisher, Subscriber, endpoint

OBS = BallObservation(t=1.0, p=(0.0, 1.0, 0.3), cameras=("ca", "cb"), residual_px=0.2, t_capture=1.0)
PREDICTION = BallPrediction(
    t=1.0, ball_id=1, t_hit=1.4, p_hit=(0.3, -1.2, 0.3), v_in=(0.0, -5.0, 0.5), w_in=(0.0,) * 3, covariance=(0.0,) * 36
)
POISON = 666  # the ball id a test node's handler fails on
SAFE = FsmState(t=0.0, state="fault", previous="tracking", reason="handler failed")


def truth(t: float, ball_id: int = 1) -> SimTruth:
    return SimTruth(t=t, ball_id=ball_id, p=(0.0, 0.0, 0.3), v=(0.0,) * 3, w=(0.0,) * 3)


def prediction(now: float) -> BallPrediction:
    """A prediction made now (message times must be near the receiver's clock: app/bus/meaning.py)."""
    return replace(PREDICTION, t=now, t_hit=now + 0.4)


class Recording(Node):
    """A node that takes sim.truth and ball observations, and remembers what happened to it."""

    name = "capture"

    def __init__(self) -> None:
        self.seen: list[float] = []
        self.failures: list[tuple[str, str]] = []
        self.state, self.reason = "running", ""

    def inputs(self):
        return ("sim.truth",)

    def on_message(self, msg, now):
        if getattr(msg, "ball_id", 0) == POISON:
            raise ZeroDivisionError("a bug in the handler")
        self.seen.append(msg.ball_id if isinstance(msg, SimTruth) else msg.t)
        return []

    def on_failure(self, what, err, now):
        self.failures.append((what, type(err).__name__))
        return [SAFE]

    def health(self):
        return self.state

    def health_reason(self):
        return self.reason


def test_the_harness_runs_a_node_without_sockets(cfg):
    harness = Harness(TrackerNode(cfg))
    for k in range(12):
        t = 1.0 + 0.005 * k
        tau = t - 1.0  # a ball thrown towards the robot, drag left out: the filter's noise covers it
        p = (0.1, 1.0 - 5.0 * tau, 0.3 + 1.5 * tau - 4.905 * tau**2)
        harness.send(BallObservation(t=t, p=p, cameras=("ca", "cb"), residual_px=0.2), t)
    assert any(isinstance(m, BallPrediction) for m in harness.outputs)
    assert harness.control("nonsense", {}, 2.0) == {"ok": False, "error": "unknown command 'nonsense'"}
    assert harness.fail("tick", RuntimeError("x"), 2.0) == []


def test_a_service_drops_and_counts_malformed_messages_and_stops_on_sigterm(bus_cfg, tmp_path):
    runtime = f'bus.runtime_dir="{tmp_path}"'
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ttbot.tools.cli",
            "service",
            "tracker",
            "--set",
            runtime,
            "--set",
            "bus.heartbeat_period_s=0.2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    c = bus_cfg
    ctx = zmq.Context()
    capture = secured(ctx, c.bus, "capture")  # the tracker takes only the capture key's publisher
    operator = secured(ctx, c.bus, "operator")
    pub = Publisher(ctx, endpoint(c.bus.endpoints["capture"], c.bus), "capture", 100, security=capture)
    sub = Subscriber(ctx, [endpoint(c.bus.endpoints["tracker"], c.bus)], ["sys.heartbeat"], 100, security=operator)
    try:
        deadline, beats = time.monotonic() + 30, []
        while time.monotonic() < deadline and not beats:
            if sub.socket.poll(100):
                beats = [m for m in sub.receive() if isinstance(m, Heartbeat)]
        assert beats, "no heartbeat from the tracker"
        bad = [
            [b"ball.observation", b"\xc1\xc1 not msgpack"],
            [b"ball.observation"],
            [b"ball.observation", encode(OBS)[1].replace(b"residual_px", b"residual_qq")],
        ]
        for frames in bad * 3:
            pub.socket.send_multipart(frames)
        now = time.time()  # a message's times must be near the receiver's clock (app/bus/meaning.py)
        pub.publish(replace(OBS, t=now, t_capture=now))
        counters = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if sub.socket.poll(100):
                for hb in sub.receive():
                    counters = hb.counters
            if counters.get("dropped_malformed", 0) >= 3 and counters.get("received", 0) >= 1:
                break
        assert counters["dropped_malformed"] == 3
        assert counters["dropped_framing"] == 3
        assert counters["dropped_invalid"] == 3
        assert counters["observations"] == 1
        assert proc.poll() is None  # still running
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
        log = proc.stdout.read().decode()
        assert '"msg": "stopped"' in log
    finally:
        if proc.poll() is None:
            proc.kill()
        pub.close()
        sub.close()
        capture.close()
        operator.close()
        ctx.term()


@contextlib.contextmanager
def fed_by_sim(c, node: Recording, take: Callable[[Service], None]):
    """node in a Service on the bus, and the sim's publisher once its subscription has joined
    (take: how the service takes what waits); yields (service, publisher, t0 [s])."""
    service = Service(node, c)
    ctx = zmq.Context()
    sim = secured(ctx, c.bus, "sim")
    pub = Publisher(ctx, endpoint(c.bus.endpoints["sim"], c.bus), "sim", 100, security=sim)
    try:
        t0 = time.time()  # a message's times must be near the receiver's clock (app/bus/meaning.py)
        deadline = time.monotonic() + 5.0
        while not node.seen and time.monotonic() < deadline:  # the subscription takes a moment to join
            pub.publish(truth(t0))
            if service.subs[0].socket.poll(50):
                take(service)
        node.seen.clear()
        yield service, pub, t0
    finally:
        pub.close()
        sim.close()
        ctx.term()
        service._close_sockets()


def test_a_burst_of_latest_only_messages_is_handled_newest_only_and_the_rest_counted(bus_cfg):
    """A capture process that fell behind renders the newest camera trigger, not a backlog."""

    class Newest(Recording):
        latest_only = frozenset({"sim.truth"})

    node = Newest()
    with fed_by_sim(bus_cfg, node, lambda s: s._on_sub(s.subs[0])) as (service, pub, t0):
        frames = [truth(t0 + 0.005 * k, k + 1) for k in range(1, 6)]
        before = service.superseded
        for msg in frames:
            pub.publish(msg)
        time.sleep(0.2)  # all five wait in the queue, as behind a stalled process
        service._on_sub(service.subs[0])
        assert node.seen == [frames[-1].ball_id] and service.superseded - before == 4


def test_of_a_latest_only_burst_only_the_newest_valid_message_is_decoded(bus_cfg):
    """A malformed newest message is dropped and counted, the one before it is handled, and the
    older ones are passed over undecoded (counted as superseded)."""

    class Newest(Recording):
        latest_only = frozenset({"sim.truth"})

    node = Newest()
    with fed_by_sim(bus_cfg, node, lambda s: s._on_sub(s.subs[0])) as (service, pub, t0):
        frames = [truth(t0 + 0.005 * k, k + 1) for k in range(1, 6)]
        decoder = service.subs[0].decoder
        decoded, dropped = decoder.decoded, sum(decoder.dropped.values())
        for msg in frames:
            pub.publish(msg)
        pub.socket.send_multipart([b"sim.truth", b"\xc1 not msgpack"])
        time.sleep(0.2)
        service._on_sub(service.subs[0])
        assert node.seen == [frames[-1].ball_id]
        assert decoder.decoded - decoded == 1 and sum(decoder.dropped.values()) - dropped == 1
        assert service.superseded == 4


def test_inputs_read_at_tick_are_all_handled_in_order_just_before_the_tick_not_at_arrival(bus_cfg):
    """The physics stub's racket track takes every arm state, in a batch before each frame: a
    burst that arrived between two ticks is handled whole, in order, then the tick; none is
    superseded."""

    class AtTick(Recording):
        tick_period_s = 0.005
        read_at_tick = frozenset({"sim.truth"})

        def on_tick(self, now):
            self.seen.append("tick")
            return []

    node = AtTick()
    with fed_by_sim(bus_cfg, node, lambda s: s._tick(s.subs)) as (service, pub, t0):
        for k in range(5):
            pub.publish(truth(t0 + 0.001 * k, k + 1))
        time.sleep(0.2)  # all five wait in the queue between two ticks
        service._tick(service.subs)
        assert node.seen == [1, 2, 3, 4, 5, "tick"] and service.superseded == 0


def test_the_gc_watch_times_full_collections_and_forgets_the_start_up_one():
    watch = GcWatch()
    try:
        junk = [[i] for i in range(200_000)]  # something for the collector to walk
        gc.collect()
        assert watch.max_us > 0
        watch.reset()
        assert (watch.max_us, watch.long) == (0, 0)
        gc.collect()
        assert watch.max_us > 0 and len(junk) == 200_000
    finally:
        watch.close()


def test_a_slowed_service_ticks_at_its_period_in_simulated_time_and_stamps_that_time(bus_cfg):
    """At time scale 0.25 a 20 ms tick comes every 80 ms of wall time; `now` and the send stamps
    are simulated time, which runs a quarter as fast as the wall clock from the shared epoch."""

    class Ticker(Node):
        name = "sim"
        tick_period_s = 0.02

        def __init__(self) -> None:
            self.ticks: list[tuple[float, float]] = []  # (simulated now, wall time)

        def inputs(self):
            return ()

        def on_message(self, msg, now):
            return []

        def on_tick(self, now):
            self.ticks.append((now, time.time()))
            if len(self.ticks) == 6:
                service.loop.stop()
            return [SimTruth(t=now, ball_id=0, p=(0.0,) * 3, v=(0.0,) * 3, w=(0.0,) * 3)]

    epoch = time.time()
    c = replace(bus_cfg, clock=Clock(0.25, epoch))
    node = Ticker()
    service = Service(node, c)
    ctx = zmq.Context()
    operator = secured(ctx, c.bus, "operator")
    sub = Subscriber(ctx, [endpoint(c.bus.endpoints["sim"], c.bus)], ["sim.truth"], 100, security=operator)
    try:
        service.run()
        sim_t, wall_t = np.array(node.ticks).T
        assert np.diff(wall_t).mean() == pytest.approx(0.08, rel=0.25)
        assert np.diff(sim_t).mean() == pytest.approx(0.02, rel=0.25)
        assert sim_t[-1] == pytest.approx(epoch + 0.25 * (wall_t[-1] - epoch), abs=0.002)
        time.sleep(0.1)
        sent = [m for m in sub.receive() if isinstance(m, SimTruth)]
        assert sent and all(abs(m.t_sent - m.t) < 0.002 for m in sent)  # stamped in simulated time too
    finally:
        sub.close()
        operator.close()
        ctx.term()
        gc.unfreeze()


def test_any_exception_in_a_handler_is_counted_logged_with_its_topic_and_the_loop_goes_on(bus_cfg, caplog):
    """A ZeroDivisionError is no TtbotError: today's runtime let it end the process."""
    node = Recording()
    service = Service(node, bus_cfg)
    bus = bus_cfg.bus

    def feed():
        ctx = zmq.Context()
        sim, operator = secured(ctx, bus, "sim"), secured(ctx, bus, "operator")
        pub = Publisher(ctx, endpoint(bus.endpoints["sim"], bus), "sim", 100, security=sim)
        sub = Subscriber(ctx, [endpoint(bus.endpoints["capture"], bus)], ["fsm.state"], 100, security=operator)
        try:
            deadline = time.monotonic() + 10.0
            while not node.seen and time.monotonic() < deadline:  # both subscriptions join
                pub.publish(truth(time.time(), 0))
                time.sleep(0.05)
            time.sleep(0.3)
            for ball in (1, POISON, 2, POISON, 3):
                pub.publish(truth(time.time(), ball))
            safe: list = []
            deadline = time.monotonic() + 5.0
            while len(safe) < 2 and time.monotonic() < deadline:  # what on_failure returned was sent
                if sub.socket.poll(50):
                    safe += [m for m in sub.receive() if isinstance(m, FsmState)]
            return safe
        finally:
            pub.close()
            sub.close()
            sim.close()
            operator.close()
            ctx.term()

    safe = run_with(service, feed)
    assert [b for b in node.seen if b != 0] == [1, 2, 3]  # the bad two dropped, the others handled
    assert node.failures == [("sim.truth", "ZeroDivisionError")] * 2  # the node was told, each time
    assert service.counters()["error_ZeroDivisionError"] == 2
    logged = [r for r in caplog.records if "ZeroDivisionError" in r.getMessage()]
    assert logged and logged[0].getMessage() == "sim.truth: ZeroDivisionError: a bug in the handler"
    assert "test_runtime.py" in logged[0].fields["where"]
    assert [m.state for m in safe] == ["fault", "fault"]


def test_a_failing_safe_state_hook_and_a_failing_tick_do_not_stop_the_loop(bus_cfg):
    class Broken(Recording):
        tick_period_s = 0.01

        def on_tick(self, now):
            raise KeyError("tick bug")

        def on_failure(self, what, err, now):
            self.failures.append((what, type(err).__name__))
            raise RuntimeError("the hook fails too")

    node = Broken()
    service = Service(node, bus_cfg)

    def ten_failures() -> None:  # the loop goes on after each: ten of them come, however slow the host
        deadline = time.monotonic() + 20.0
        while len(node.failures) < 10 and time.monotonic() < deadline:
            time.sleep(0.05)

    run_with(service, ten_failures, stop_after_s=0.0)
    assert len(node.failures) >= 10 and node.failures[0] == ("tick", "KeyError")
    counters = service.counters()
    assert counters["error_KeyError"] == len(node.failures) and counters["error_on_failure_RuntimeError"] >= 10


def test_health_goes_into_the_heartbeat_and_the_status_reply_with_its_reason(bus_cfg):
    from ttbot.services.control import ask_all

    node = Recording()
    node.state, node.reason = "fault", "drive 3: EMCY 0x8611 following error"
    c = replace(bus_cfg, bus=replace(bus_cfg.bus, heartbeat_period_s=0.1))
    service = Service(node, c)

    def look():
        ctx = zmq.Context()
        operator = secured(ctx, c.bus, "operator")
        sub = Subscriber(ctx, [endpoint(c.bus.endpoints["capture"], c.bus)], ["sys.heartbeat"], 100, security=operator)
        try:
            deadline, beats = time.monotonic() + 10, []
            while not beats and time.monotonic() < deadline:
                if sub.socket.poll(50):
                    beats = [m for m in sub.receive() if isinstance(m, Heartbeat)]
            return beats, ask_all(c.bus, ["capture"], "status", 5.0)["capture"]
        finally:
            sub.close()
            operator.close()
            ctx.term()

    beats, status = run_with(service, look)
    assert beats and beats[-1].state == "fault"
    assert status["ok"] and status["state"] == "fault" and status["reason"] == node.reason
    assert status["service"] == "capture" and "sent" in status["counters"]


def test_ttbot_status_exits_1_and_shows_the_reason_when_a_service_is_not_running(bus_cfg, tmp_path):
    node = Recording()
    service = Service(node, bus_cfg)
    cmd = [
        sys.executable,
        "-m",
        "ttbot.tools.cli",
        "status",
        "--set",
        f'bus.runtime_dir="{tmp_path}"',
        "--timeout",
        "5",
    ]

    def ask_twice():
        healthy = subprocess.run([*cmd, "capture"], capture_output=True, text=True, timeout=60)
        node.state, node.reason = "fault", "no heartbeat of drive 3 for 0.250 s"
        faulty = subprocess.run([*cmd, "capture"], capture_output=True, text=True, timeout=60)
        silent = subprocess.run([*cmd, "capture", "recorder"], capture_output=True, text=True, timeout=60)
        return healthy, faulty, silent

    healthy, faulty, silent = run_with(service, ask_twice)
    assert healthy.returncode == 0 and healthy.stdout.startswith("capture    running"), healthy.stdout + healthy.stderr
    assert (
        faulty.returncode == 1 and "fault" in faulty.stdout and "(no heartbeat of drive 3 for 0.250 s)" in faulty.stdout
    )
    assert silent.returncode == 1 and "recorder   silent    (no reply within 5 s)" in silent.stdout


def test_sighup_in_a_service_that_cannot_apply_a_config_says_so_and_a_bad_config_keeps_the_old(bus_cfg, caplog):
    caplog.set_level("INFO")

    def unreadable():
        raise UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte")

    fixed = Service(Recording(), bus_cfg, reload_config=lambda: bus_cfg)
    fixed.reload()
    fixed._close_sockets()

    class Live(Recording):
        def reload(self, cfg):
            self.reloaded = cfg

    node = Live()
    live = Service(node, bus_cfg, reload_config=unreadable)
    live.reload()  # the overlay is not UTF-8: refused, the node untouched
    assert not hasattr(node, "reloaded")
    live.reload_config = lambda: bus_cfg
    live.reload()
    live._close_sockets()
    assert node.reloaded is bus_cfg
    lines = [r.getMessage() for r in caplog.records]
    assert "SIGHUP: the capture service applies a new config only at restart; unchanged" in lines
    assert any(line.startswith("reload refused, the running config stays: UnicodeDecodeError") for line in lines)
    assert lines.count("config reloaded") == 1


class SlowPlanner(Node):
    """A strategy engine whose plans take 5 ms each."""

    name = "strategy"
    plan_server = True

    def __init__(self) -> None:
        self.planned: list[int] = []

    def inputs(self):
        return ()

    def on_message(self, msg, now):
        time.sleep(0.005)
        self.planned.append(msg.request_id)
        return []


def heartbeat_gaps(sub: Subscriber, seconds: float) -> list[float]:
    """Wall-clock gaps between the heartbeats heard within seconds [s]."""
    times: list[float] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if sub.socket.poll(20):
            times += [time.monotonic() for m in sub.receive() if isinstance(m, Heartbeat)]
    return list(np.diff(times))


def test_3000_plan_requests_do_not_silence_the_strategy_engine(bus_cfg):
    """Today each waiting request was planned in one go: 3000 x 5 ms without a heartbeat."""
    c = replace(bus_cfg, bus=replace(bus_cfg.bus, heartbeat_period_s=0.1))
    node = SlowPlanner()
    service = Service(node, c)
    service.serve_requests()

    def flood():
        ctx = zmq.Context()
        fsm = secured(ctx, c.bus, "fsm")
        operator = secured(ctx, c.bus, "operator")
        sub = Subscriber(
            ctx, [endpoint(c.bus.endpoints["strategy"], c.bus)], ["sys.heartbeat"], 1000, security=operator
        )
        dealer = ctx.socket(zmq.DEALER)
        dealer.setsockopt(zmq.SNDHWM, 10_000)
        fsm.connect(dealer, endpoint(c.bus.plan_endpoint, c.bus))
        try:
            heartbeat_gaps(sub, 0.5)
            for k in range(3000):
                msg = PlanRequest(request_id=k + 1, prediction=prediction(time.time()), mode="cooperative")
                dealer.send_multipart([b"", *encode(msg)])
            return heartbeat_gaps(sub, 3.0)
        finally:
            dealer.close(0)
            sub.close()
            fsm.close()
            operator.close()
            ctx.term()

    gaps = run_with(service, flood)
    counters = service.counters()
    assert gaps and max(gaps) < 1.0, f"the heartbeat stopped for {max(gaps, default=99):.2f} s"
    assert len(node.planned) < 300 and node.planned[-1] == 3000  # the newest is always answered
    assert counters["dropped_plan_superseded"] == 3000 - len(node.planned)


FLOOD = """
import sys, time, zmq
from ttbot.settings import load_config
from ttbot.services.transport import Publisher, Security, endpoint
cfg = load_config(sets=[sys.argv[1]])
ctx = zmq.Context()
sec = Security.of(cfg.bus, "sim")
pub = Publisher(ctx, endpoint(cfg.bus.endpoints["sim"], cfg.bus), "sim", 100_000, security=sec)
time.sleep(1.0)  # the subscriber joins
for k in range(100_000):
    pub.socket.send_multipart([b"sim.truth", b"\\xc1 not msgpack %d" % k])
time.sleep(0.5)
pub.close(); sec.close(); ctx.term()
"""


def test_100k_malformed_messages_do_not_stop_the_other_inputs_nor_the_heartbeat(bus_cfg, tmp_path):
    """A publisher gone mad floods one input; the capture-like node still takes every valid
    ball observation of its other input, and beats, while the flood lasts."""

    class TwoInputs(Recording):
        def inputs(self):
            return ("sim.truth", "ball.observation")

    flow = {**bus_cfg.bus.dataflow, "ball.observation": ("tracker",)}  # here the "tracker" feeds the observations
    c = replace(bus_cfg, bus=replace(bus_cfg.bus, heartbeat_period_s=0.1, rcvhwm=100_000, dataflow=flow))
    node = TwoInputs()
    service = Service(node, c)
    flooder = subprocess.Popen([sys.executable, "-c", FLOOD, f'bus.runtime_dir="{tmp_path}"'])

    def feed():
        ctx = zmq.Context()
        tracker = secured(ctx, c.bus, "tracker")
        operator = secured(ctx, c.bus, "operator")
        pub = Publisher(ctx, endpoint(c.bus.endpoints["tracker"], c.bus), "tracker", 1000, security=tracker)
        sub = Subscriber(ctx, [endpoint(c.bus.endpoints["capture"], c.bus)], ["sys.heartbeat"], 1000, security=operator)
        try:
            sent: list[float] = []
            beats: list[float] = []
            start = time.monotonic()
            while flooder.poll() is None and time.monotonic() - start < 60:
                sent.append(time.time())
                pub.publish(replace(OBS, t=sent[-1], t_capture=sent[-1]))
                if sub.socket.poll(10):
                    beats += [time.monotonic() for m in sub.receive() if isinstance(m, Heartbeat)]
            return sent, beats
        finally:
            pub.close()
            sub.close()
            tracker.close()
            operator.close()
            ctx.term()

    try:
        sent, beats = run_with(service, feed)
    finally:
        flooder.kill()
    dropped = service.counters().get("dropped_malformed", 0)
    assert dropped > 10_000, f"the flood did not arrive ({dropped})"
    handled = [t for t in node.seen if t > 1e9]  # the observations (no sim.truth decodes)
    assert len(handled) > 0.9 * len(sent[20:])
    assert max(np.diff(handled)) < 0.5 and max(np.diff(beats)) < 0.5


def test_the_control_socket_answers_status_and_node_commands_and_drops_malformed_requests(bus_cfg):
    from ttbot.services.control import ask, encode_request

    class Commanded(Recording):
        def on_control(self, command, args, now):
            if command == "reset":
                self.state = "running"
                return {"ok": True, "was": args.get("why", "")}, [replace(SAFE, state="waiting")]
            if command == "explode":
                raise ValueError("no such thing")
            return super().on_control(command, args, now)

    node = Commanded()
    service = Service(node, bus_cfg)

    def talk():
        ctx = zmq.Context()
        operator = secured(ctx, bus_cfg.bus, "operator")
        raw = ctx.socket(zmq.DEALER)
        operator.connect(raw, endpoint(bus_cfg.bus.control_endpoints["capture"], bus_cfg.bus))
        try:
            for body in (b"\xc1 not msgpack", json.dumps({"command": "status"}).encode()):
                raw.send_multipart([b"", body])
            raw.send_multipart([b"one frame only"])
            raw.send_multipart([b"", encode_request("x" * 65, {}, 1)])  # a command name too long
            raw.send_multipart([b"", encode_request("status", {"a": 1}, -5)])  # a negative id
            replies = {
                cmd: ask(bus_cfg.bus, {"capture": (cmd, args)}, 5.0, operator)["capture"]
                for cmd, args in [("status", {}), ("reset", {"why": "test"}), ("explode", {}), ("fly", {})]
            }
            return replies, raw.poll(200)
        finally:
            raw.close(0)
            operator.close()
            ctx.term()

    replies, answered_raw = run_with(service, talk)
    assert replies["status"]["ok"] and replies["status"]["service"] == "capture"
    assert replies["reset"] == {"ok": True, "was": "test", "v": 1, "id": replies["reset"]["id"]}
    assert replies["explode"]["ok"] is False and replies["explode"]["error"] == "ValueError: no such thing"
    assert replies["fly"]["error"] == "unknown command 'fly'"
    assert not answered_raw  # malformed requests get no reply
    counters = service.counters()
    assert counters["dropped_control_malformed"] == 5
    assert counters["error_ValueError"] == 1 and node.failures == [("control explode", "ValueError")]


def test_a_sigterm_while_a_service_builds_its_node_is_a_clean_stop(tmp_path):
    """Building a node can take a second (the strategy loads its compiled rollouts): a stop asked
    for meanwhile ends the service with status 0, not by the signal's default."""
    script = (
        "import os, signal, threading, time\n"
        "from ttbot.services.runtime import run_service\n"
        "from ttbot.services.tracker import TrackerNode\n"
        "def slow(cfg):\n"
        "    threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()\n"
        "    time.sleep(1.0)\n"
        "    return TrackerNode(cfg)\n"
        "raise SystemExit(run_service(slow, [], ['paths.data_dir=" + str(tmp_path) + "']))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "stopped while starting" in done.stdout + done.stderr
