"""ZeroMQ plumbing on real sockets: ipc and tcp, slow subscribers, signals, heartbeats."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import replace

import msgpack
import numpy as np
import pytest
import zmq

from ttbot.bus.messages import BallObservation, Heartbeat
from ttbot.services import transport
from ttbot.services.transport import Loop, Publisher, Subscriber, endpoint

OBS = BallObservation(t=1.0, p=(0.0, 1.0, 0.3), cameras=("ca", "cb"), residual_px=0.2, t_capture=1.0)


@pytest.fixture
def ctx():
    context = zmq.Context()
    yield context
    context.term()


def receive_until(sub: Subscriber, count: int, timeout_s: float = 5.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < deadline:
        if sub.socket.poll(50):
            got += sub.receive()
    return got


def publish_until_received(pub: Publisher, sub: Subscriber, msg, timeout_s: float = 5.0) -> list:
    """Beat the slow joiner: publish until the subscriber has seen something."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.publish(msg)
        got = receive_until(sub, 1, 0.05)
        if got:
            return got
    return []


@pytest.mark.parametrize("scheme", ["ipc", "tcp"])
def test_messages_arrive_stamped_in_order_over_ipc_and_tcp(ctx, tmp_path, scheme):
    address = f"ipc://{tmp_path}/t.pub" if scheme == "ipc" else "tcp://127.0.0.1:*"
    pub = Publisher(ctx, address, "capture", sndhwm=1000)
    sub = Subscriber(ctx, [pub.address], ["ball.observation"], rcvhwm=1000)
    try:
        assert publish_until_received(pub, sub, OBS)
        before = time.time()
        for i in range(50):
            pub.publish(replace(OBS, t=2.0 + i))
        got = receive_until(sub, 50)
        assert [m.t for m in got] == [2.0 + i for i in range(50)]
        assert all(m.src == "capture" for m in got)
        sent = [m.t_sent for m in got]
        assert before <= sent[0] and sent == sorted(sent) and sent[-1] <= time.time()  # the send time, stamped
        seqs = [m.seq for m in got]
        assert seqs == list(range(seqs[0], seqs[0] + 50))
    finally:
        pub.close()
        sub.close()


def test_subscriber_gets_only_its_topics_and_counts_malformed_frames(ctx, tmp_path):
    raw = ctx.socket(zmq.PUB)
    raw.bind(f"ipc://{tmp_path}/raw.pub")
    sub = Subscriber(ctx, [f"ipc://{tmp_path}/raw.pub"], ["ball.observation"], rcvhwm=100)
    pub = Publisher(ctx, f"ipc://{tmp_path}/ok.pub", "x", sndhwm=100)
    sub.socket.connect(pub.address)
    try:
        assert publish_until_received(pub, sub, OBS)
        deadline = time.monotonic() + 5
        received = []
        while len(sub.decoder.dropped) < 2 and time.monotonic() < deadline:
            raw.send_multipart([b"ball.observation", b"\xc1not msgpack"])
            raw.send_multipart([b"ball.observation", msgpack.packb({"_v": 1, "_topic": "ball.observation"})])
            pub.publish(Heartbeat(service="x", t=1.0, state="running", counters={}))  # not subscribed
            pub.publish(OBS)
            time.sleep(0.01)
            received += sub.receive()
        assert sub.decoder.dropped["malformed"] >= 1
        assert sub.decoder.dropped["invalid"] >= 1
        assert received and all(replace(m, seq=0, src="", t_sent=0.0) == OBS for m in received)  # only good ones
    finally:
        raw.close(0)
        pub.close()
        sub.close()


def test_a_subscriber_that_never_reads_does_not_block_the_publisher(ctx, tmp_path):
    pub = Publisher(ctx, f"ipc://{tmp_path}/fast.pub", "capture", sndhwm=10)
    sub = Subscriber(ctx, [pub.address], ["ball.observation"], rcvhwm=10)
    try:
        publish_until_received(pub, sub, OBS)
        start = time.monotonic()
        for _ in range(20_000):
            pub.publish(OBS)
        assert time.monotonic() - start < 30  # it returns at all: a blocked PUB never would
        assert pub.sent + pub.dropped >= 20_000
        assert len(sub.receive()) < 20_000  # the slow subscriber lost messages instead
    finally:
        pub.close()
        sub.close()


def test_latest_keeps_only_the_newest_message_per_topic(ctx, tmp_path):
    pub = Publisher(ctx, f"ipc://{tmp_path}/p.pub", "tracker", sndhwm=100)
    sub = Subscriber(ctx, [pub.address], ["ball.observation"], rcvhwm=100)
    try:
        publish_until_received(pub, sub, OBS)
        for i in range(10):
            pub.publish(replace(OBS, t=100.0 + i))
        time.sleep(0.2)
        assert sub.latest()["ball.observation"].t == 109.0
    finally:
        pub.close()
        sub.close()


def test_loop_runs_handlers_and_timers_and_stops_from_another_thread(ctx, tmp_path):
    pub = Publisher(ctx, f"ipc://{tmp_path}/h.pub", "svc", sndhwm=100)
    sub = Subscriber(ctx, [pub.address], ["ball.observation"], rcvhwm=100)
    loop = Loop(handle_signals=False)
    got: list = []
    ticks: list[float] = []
    loop.on_readable(sub.socket, lambda: got.extend(sub.receive()))
    loop.every(0.02, lambda: (ticks.append(time.monotonic()), pub.publish(OBS)))
    threading.Timer(1.0, loop.stop).start()
    start = time.monotonic()
    loop.run()
    loop.close()
    pub.close()
    sub.close()
    assert 0.9 < time.monotonic() - start < 3.0
    assert len(ticks) >= 20
    assert got


def test_what_a_handler_left_waiting_is_handled_without_a_new_arrival(ctx, tmp_path):
    """The loop polls the sockets' descriptors, which announce news, not messages: a handler that
    took one message of ten (its batch limit) is called again for the rest, though nothing new
    arrives."""
    pub = Publisher(ctx, f"ipc://{tmp_path}/left.pub", "svc", sndhwm=100)
    sub = Subscriber(ctx, [pub.address], ["ball.observation"], rcvhwm=100)
    got = receive_until_joined(pub, sub)
    for k in range(10):
        pub.publish(replace(OBS, t=2.0 + k))
    time.sleep(0.2)  # all ten wait before the loop runs
    loop = Loop(handle_signals=False)

    def one() -> None:
        got.extend(sub.receive(limit=1))
        if len(got) == 10:
            loop.stop()

    loop.on_readable(sub.socket, one)
    run_at_most(loop, 5.0)
    pub.close()
    sub.close()
    assert [m.t for m in got] == [2.0 + k for k in range(10)]


def run_at_most(loop: Loop, seconds: float) -> None:
    """Run the loop until it stops itself or for `seconds`, then close it."""
    guard = threading.Timer(seconds, loop.stop)
    guard.start()
    loop.run()
    guard.cancel()
    loop.close()


def receive_until_joined(pub: Publisher, sub: Subscriber) -> list:
    """Publish until the subscription has joined; drain what came (an empty list to fill)."""
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        pub.publish(OBS)
        if sub.socket.poll(50):
            break
    time.sleep(0.05)
    sub.receive()
    return []


def test_replies_on_a_socket_other_callbacks_send_on_are_all_handled(ctx, tmp_path):
    """A DEALER's requests go out from a timer. A send can take the socket's news of a reply that
    came while the callback ran without delivering it (its descriptor then says nothing, and no
    later reply says anything either), so such a socket's events are looked at before every
    wait: of 20 requests sent in pairs 20 ms apart, every reply is handled at once."""
    router = ctx.socket(zmq.ROUTER)
    router.bind(f"ipc://{tmp_path}/plan.rep")
    dealer = ctx.socket(zmq.DEALER)
    dealer.connect(f"ipc://{tmp_path}/plan.rep")
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            if router.poll(20):
                router.send_multipart(router.recv_multipart())

    server = threading.Thread(target=echo)
    server.start()
    loop = Loop(handle_signals=False)
    sent, waited = [0], []

    def on_reply() -> None:
        for frames in transport.waiting(dealer):
            waited.append(time.monotonic() - float(frames[0]))
        if len(waited) == 20:
            loop.stop()

    def request_pair() -> None:
        if sent[0] < 20:
            dealer.send(repr(time.monotonic()).encode())
            time.sleep(0.02)  # its reply comes meanwhile
            dealer.send(repr(time.monotonic()).encode())
            sent[0] += 2

    loop.on_readable(dealer, on_reply, sent_elsewhere=True)
    loop.every(0.05, request_pair)
    run_at_most(loop, 5.0)
    stop.set()
    server.join()
    dealer.close(linger=0)
    router.close(linger=0)
    assert len(waited) == 20
    assert max(waited) < 0.2


def test_a_stop_from_another_thread_after_the_loop_closed_is_harmless():
    """The loop may see `stopping` and close before the other thread's wake-up byte is sent."""
    loop = Loop(handle_signals=False)
    loop.close()
    loop.stop()
    assert loop.stopping


def test_a_timer_keeps_its_grid_skips_what_a_stall_missed_and_says_how_late_each_call_is():
    """The servo's setpoints stand for the slots of this grid (app/arm/cycle.py)."""
    loop = Loop(handle_signals=False)
    period, calls = 0.01, []
    start = time.monotonic()

    def tick() -> None:
        now = time.monotonic()
        calls.append((now, now - loop.late_s))  # (when, the slot it stands for; late_s was taken just before)
        if len(calls) == 5:
            time.sleep(0.035)  # a stall: slots 6 and 7 are missed, the next call stands for slot 8
        if len(calls) == 12:
            loop.stop()

    loop.every(period, tick)
    loop.run()
    loop.close()
    slots = np.array([slot for _, slot in calls]) - start
    steps = np.diff(slots) / period
    assert np.all(np.abs(steps - np.round(steps)) < 0.01) and np.all(steps > 0.99)  # whole periods, on the grid
    assert np.round(steps).sum() == 13 and np.round(steps).max() == 3  # the stall's slots skipped, no burst
    assert all(0.0 <= when - slot < period for when, slot in calls[6:])


class CountingPoller:
    """The loop's poll object, counting its polls."""

    def __init__(self, poller) -> None:
        self.poller, self.polls = poller, 0

    def register(self, *args) -> None:
        self.poller.register(*args)

    def poll(self, timeout: int) -> list:
        self.polls += 1
        return self.poller.poll(timeout)


@pytest.mark.parametrize("timer_fd", [True, False], ids=["timerfd", "poll-and-sleep"])
def test_a_timer_tick_is_one_wake_up_of_the_loop_and_never_early(monkeypatch, timer_fd):
    """With the timerfd a tick is one poll and no sleep (a wake-up costs more than the tick's work:
    services/timerfd.py); without it the loop polls whole milliseconds and sleeps the rest."""
    if not timer_fd:
        monkeypatch.setattr(transport, "open_timer", lambda: None)
    loop = Loop(handle_signals=False)
    assert (loop._timer_fd is not None) == timer_fd
    loop._poll = CountingPoller(loop._poll)
    sleeps = []
    real_sleep = time.sleep
    monkeypatch.setattr(transport.time, "sleep", lambda s: (sleeps.append(s), real_sleep(s)))
    period, lates = 0.0037, []  # not whole milliseconds: the fraction is what the poll cannot wait

    def tick() -> None:
        lates.append(loop.late_s)
        if len(lates) == 100:
            loop.stop()

    loop.every(period, tick)
    loop.run()
    loop.close()
    assert min(lates) >= 0.0  # never before its slot
    if timer_fd:
        assert not sleeps and loop._poll.polls <= 110  # one poll a tick (and a few spare)
    else:
        assert len(sleeps) >= 50 and loop._poll.polls >= 150


SERVICE = textwrap.dedent(
    """
    import sys, time, zmq
    from ttbot.bus.messages import Heartbeat
    from ttbot.services.transport import Loop, Publisher
    ctx = zmq.Context()
    pub = Publisher(ctx, sys.argv[1], "demo", sndhwm=10)
    loop = Loop()
    reloads = []
    loop.every(0.05, lambda: pub.publish(Heartbeat(service="demo", t=time.time(), state="running",
                                                  counters={"reloads": len(reloads)})))
    try:
        loop.run(on_reload=lambda: reloads.append(1))
    finally:
        loop.close(); pub.close(); ctx.term()
    print("stopped cleanly after", len(reloads), "reload(s)")
    """
)


def test_a_service_process_beats_reloads_on_sighup_and_stops_cleanly_on_sigterm(ctx, tmp_path):
    address = f"ipc://{tmp_path}/svc.pub"
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVICE, address],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": os.getcwd()},
    )
    sub = Subscriber(ctx, [address], ["sys.heartbeat"], rcvhwm=100)
    try:
        beats = receive_until(sub, 3, timeout_s=20)
        assert len(beats) == 3 and all(b.service == "demo" for b in beats)
        proc.send_signal(signal.SIGHUP)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            beats = receive_until(sub, 1, 0.2)
            if beats and beats[-1].counters["reloads"] == 1:
                break
        assert beats[-1].counters["reloads"] == 1
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
    finally:
        sub.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert "stopped cleanly after 1 reload(s)" in out


def test_runtime_dir_placeholder_is_filled_from_the_environment(cfg, tmp_path, monkeypatch):
    monkeypatch.setenv("RUNTIME_DIRECTORY", str(tmp_path / "run"))
    assert endpoint(cfg.bus.endpoints["tracker"], cfg.bus) == f"ipc://{tmp_path}/run/tracker.pub"
    assert (tmp_path / "run").is_dir()
    assert endpoint("tcp://127.0.0.1:5555", cfg.bus) == "tcp://127.0.0.1:5555"
