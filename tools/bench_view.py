"""Benchmark cases of the Foxglove views: the scene builder's cost per bus message, and the live
view's CPU with nobody connected and with one viewer subscribed to every channel.

`view.live_cpu` runs `ttbot view` on a private runtime folder against a bus this process
publishes at a session's full rates with the ball always in flight (the worst case: arm.state
250 Hz, sim.truth, ball.observation, ball.prediction 200 Hz, a heartbeat of each of the seven
services at 2 Hz), and reads the view process's CPU time from /proc: first with nobody
connected, then with one WebSocket client subscribed to every channel (it counts the scene
updates it gets per second). With nobody connected the view holds no bus subscription, so the
robot's publishers send it nothing (a ZeroMQ PUB with no subscriber drops at once).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import zmq

from ttbot.bus.messages import ArmState, BallObservation, BallPrediction, Heartbeat, SimTruth
from ttbot.services.transport import Publisher, Security, endpoint
from ttbot.settings import Config
from ttbot.tools.bench_case import Case
from ttbot.tools.export_cmd import scene_builder
from ttbot.tools.proc_cpu import cpu_s

WINDOW_S = 10.0  # CPU is measured over this long, each phase


def _bus_messages(t: float, k: int, q: tuple) -> list:
    """One 5 ms step of a session's bus: what each publisher sends (the ball always in flight)."""
    p = (0.1, 1.0 - 0.025 * (k % 100), 0.3)
    out = [
        SimTruth(t=t, ball_id=1, p=p, v=(0.0, -5.0, 0.0), w=(0.0,) * 3),
        BallObservation(t=t, p=p, cameras=("ca", "cb"), residual_px=0.2, t_capture=t),
        BallPrediction(
            t=t,
            ball_id=1,
            t_hit=t + 0.3,
            p_hit=(0.1, -1.2, 0.3),
            v_in=(0.0, -5.0, 0.0),
            w_in=(0.0,) * 3,
            covariance=tuple(np.eye(6).ravel() * 1e-4),
        ),
        ArmState(t=t, q=q, dq=(0.0,) * 7, drive_states=("OPERATION ENABLED",) * 7),
    ]
    if k % 4 == 0:  # the arm's 250 Hz against the camera's 200 Hz
        out.append(out[-1])
    return out


def _scene(cfg: Config) -> Callable[[], object]:
    """The builder on one 5 ms step of the bus (five messages, as they come)."""
    builder = scene_builder(cfg)
    q = tuple(np.radians(cfg.arm.waiting_deg))
    k = iter(range(10**9))

    def one() -> object:
        i = next(k)
        t = 1000.0 + 0.005 * i
        return [builder.feed(m, t) for m in _bus_messages(t, i, q)]

    return one


def _publish(cfg: Config, stop: threading.Event) -> None:
    ctx = zmq.Context()
    keys = {name: Security.of(cfg.bus, name) for name in cfg.bus.endpoints}  # the services' own CURVE keys
    pubs = {
        name: Publisher(ctx, endpoint(e, cfg.bus), name, 1000, security=keys[name])
        for name, e in cfg.bus.endpoints.items()
    }
    topic_of = {"sim.truth": "sim", "ball.observation": "capture", "ball.prediction": "tracker", "arm.state": "arm"}
    q = tuple(np.radians(cfg.arm.waiting_deg))
    k, start = 0, time.time()
    while not stop.is_set():
        t = time.time()
        for msg in _bus_messages(t, k, q):
            pubs[topic_of[msg.topic]].publish(msg)
        if k % 100 == 0:
            for name, pub in pubs.items():
                pub.publish(Heartbeat(service=name, t=t, state="running", counters={"sent": k}))
        k += 1
        time.sleep(max(0.0, start + 0.005 * k - time.time()))
    for pub in pubs.values():
        pub.close()
    for security in keys.values():
        security.close()
    ctx.term()


def _viewer(url: str, seconds: float) -> int:
    """A Foxglove WebSocket client subscribed to every advertised channel; the messages it got."""
    from websockets.sync.client import connect

    got = 0
    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=30) as ws:
        channels: list[dict] = []
        while not channels:
            msg = ws.recv(timeout=30)
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels = json.loads(msg)["channels"]
        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(channels)]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                got += isinstance(ws.recv(timeout=1.0), bytes)
            except TimeoutError:
                continue
    return got


def _live_figures(cfg: Config) -> dict:
    with tempfile.TemporaryDirectory(prefix="ttbot-bench-view-") as run:
        cfg = replace(cfg, bus=replace(cfg.bus, runtime_dir=run))
        log = Path(run) / "view.log"
        sets = ["--set", f'bus.runtime_dir="{run}"', "--set", "viewer.port=0"]
        subprocess.run(
            [sys.executable, "-m", "ttbot.tools.cli", "keys", "init", *sets], check=True, capture_output=True
        )
        argv = [sys.executable, "-m", "ttbot.tools.cli", "view", *sets]
        with log.open("w") as sink:
            view = subprocess.Popen(argv, stdout=sink, stderr=subprocess.STDOUT)
        stop = threading.Event()
        bus = threading.Thread(target=_publish, args=(cfg, stop))
        try:
            url = ""
            while not url and view.poll() is None:
                time.sleep(0.2)
                lines = log.read_text().splitlines()
                url = next((ln.split()[2] for ln in lines if ln.startswith("ttbot view: ws:")), "")
            bus.start()
            time.sleep(2.0)
            c0, t0 = cpu_s(view.pid), time.monotonic()
            time.sleep(WINDOW_S)
            idle = (cpu_s(view.pid) - c0) / (time.monotonic() - t0)
            got: list[int] = []
            client = threading.Thread(target=lambda: got.append(_viewer(url, WINDOW_S + 3.0)))
            client.start()
            time.sleep(3.0)  # subscribed, the bus connected
            c1, t1 = cpu_s(view.pid), time.monotonic()
            time.sleep(WINDOW_S)
            watched = (cpu_s(view.pid) - c1) / (time.monotonic() - t1)
            client.join()
        finally:
            stop.set()
            view.terminate()
            view.wait(30)
            if bus.is_alive():
                bus.join(10)
    return {
        "idle_core_percent": round(100.0 * idle, 2),
        "one_viewer_core_percent": round(100.0 * watched, 2),
        "viewer_messages_per_s": round(got[0] / (WINDOW_S + 3.0), 1) if got else 0.0,
        "scene_rate_hz": cfg.viewer.scene_rate_hz,
    }


CASES = [
    Case("view.scene_step", _scene),  # one 5 ms step of the bus through the scene builder
    Case("view.live_cpu", None, figures=_live_figures),  # the issue: < 2 % of a core idle, < 10 % with a viewer
]
