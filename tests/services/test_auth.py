"""Authenticated transport: CURVE with the ZAP handler, key and runtime folders that only this
user can use, endpoints that a second process cannot take."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from dataclasses import replace

import pytest
import zmq

from tests.services.conftest import run_with, secured
from ttbot.bus.messages import ArmCommand, BallObservation
from ttbot.bus.wire import encode
from ttbot.errors import TtbotError
from ttbot.services.auth import KeyRing, check_private, create_keys
from ttbot.services.runtime import Node, Service
from ttbot.services.transport import Publisher, Security, Subscriber, bind, endpoint, keys_dir, runtime_dir

OBS = BallObservation(t=1.0, p=(0.0, 1.0, 0.3), cameras=("ca", "cb"), residual_px=0.2, t_capture=1.0)


def command(x: float) -> ArmCommand:
    """A strike intent sending the racket to meet a ball at x [m] across the hitting plane, 0.4 s from now."""
    now = time.time()
    return ArmCommand(kind="strike", cause="plan", intent_id=1, t_hit=now + 0.4, ball_id=5, plan_id=1,
                      p_hit=(x, -1.2, 0.35), racket_normal=(0.0, 0.6, 0.8), racket_velocity=(0.0, 1.2, 0.9),
                      t_capture=now)  # fmt: skip


ROOT = os.geteuid() == 0


@pytest.fixture
def ctx():
    context = zmq.Context()
    yield context
    context.destroy(linger=0)


def stranger(folder) -> Security:
    """A peer with a key pair of its own, unknown to the robot's key folder."""
    create_keys(folder, ["fsm", "arm", "operator"])
    return Security(KeyRing(folder), "fsm", True, {}, ())


def received(sub: Subscriber, pub: Publisher, msg, seconds: float) -> list:
    """Publish msg every 20 ms for `seconds` and collect what the subscriber gets."""
    got: list = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        pub.publish(msg)
        if sub.socket.poll(20):
            got += sub.receive()
    return got


def test_a_subscriber_with_an_unknown_key_or_none_gets_nothing_from_a_pub(bus_cfg, ctx, tmp_path):
    bus = bus_cfg.bus
    address = endpoint(bus.endpoints["tracker"], bus)
    tracker, operator = secured(ctx, bus, "tracker"), secured(ctx, bus, "operator")
    pub = Publisher(ctx, address, "tracker", 100, security=tracker)
    known = Subscriber(ctx, [address], ["ball.observation"], 100, security=operator)
    spy = stranger(tmp_path / "stranger")
    spy.owners[address] = "fsm"  # it even knows the right server key: its own key is what is refused
    spy.ring.public["fsm"] = tracker.public
    unknown = Subscriber(ctx, [address], ["ball.observation"], 100, security=spy)
    plain = Subscriber(ctx, [address], ["ball.observation"], 100)  # no CURVE at all
    try:
        assert received(known, pub, OBS, 2.0)
        assert received(unknown, pub, OBS, 1.0) == [] and received(plain, pub, OBS, 0.5) == []
        assert tracker.denied["bus"] >= 1  # the ZAP handler refused the unknown key
    finally:
        for s in (pub, known, unknown, plain):
            s.close()
        for sec in (tracker, operator, spy):
            sec.close()


class ArmInput(Node):
    """The arm's command input as the runtime wires it (the servo itself left out)."""

    name = "arm"

    def __init__(self) -> None:
        self.commands: list[float] = []

    def inputs(self):
        return ("arm.command",)

    def on_message(self, msg, now):
        self.commands.append(msg.p_hit[0])
        return []


def test_an_impostor_at_the_fsm_endpoint_moves_nothing_and_the_real_fsm_is_heard_after_it(bus_cfg, tmp_path):
    """The fsm is dead and another process binds its endpoint to send arm commands: with a key
    pair of its own, or with none, the arm's input never completes a handshake with it; and once
    the real fsm is back, the arm hears it (libzmq alone would have given up on the endpoint)."""
    bus = bus_cfg.bus
    address = endpoint(bus.endpoints["fsm"], bus)
    node = ArmInput()
    service = Service(node, bus_cfg)

    def impostors_then_fsm():
        elsewhere = zmq.Context()  # the impostor's process
        impostor = stranger(tmp_path / "stranger")
        for security in (impostor, None):
            pub = Publisher(elsewhere, address, "fsm", 100, security=security)
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:
                pub.publish(command(-0.7))  # the forged move, now a forged strike far to the side
                time.sleep(0.02)
            pub.close()
        impostor.close()
        elsewhere.term()
        ctx = zmq.Context()
        fsm = secured(ctx, bus, "fsm")
        pub = Publisher(ctx, address, "fsm", 100, security=fsm)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not node.commands:
            pub.publish(command(0.45))
            time.sleep(0.02)
        pub.close()
        fsm.close()
        ctx.term()

    run_with(service, impostors_then_fsm)
    assert node.commands and set(node.commands) == {0.45}  # nothing of the impostors', the fsm's again
    counters = service.counters()
    assert counters["handshake_failed_protocol"] >= 1  # the plain impostor


def test_requests_from_an_unknown_or_unauthorised_key_are_not_delivered(bus_cfg, ctx, tmp_path):
    """The plan ROUTER takes the fsm's key only; the control ROUTER operator keys only."""
    bus = bus_cfg.bus
    strategy = secured(ctx, bus, "strategy")
    routers = {}
    for name, address, domain in [
        ("plan", endpoint(bus.plan_endpoint, bus), "plan"),
        ("control", endpoint(bus.control_endpoints["strategy"], bus), "control"),
    ]:
        routers[name] = (ctx.socket(zmq.ROUTER), address)
        strategy.serve(routers[name][0], address, domain)
    spy = stranger(tmp_path / "stranger")
    spy.ring.public["strategy"] = strategy.public
    clients = {
        ("plan", "stranger"): spy,
        ("plan", "capture"): secured(ctx, bus, "capture"),
        ("plan", "operator"): secured(ctx, bus, "operator"),
        ("control", "stranger"): spy,
        ("control", "arm"): secured(ctx, bus, "arm"),
        ("plan", "fsm"): secured(ctx, bus, "fsm"),
        ("control", "operator"): secured(ctx, bus, "operator"),
    }
    got: dict[tuple[str, str], int] = {}
    dealers = []
    try:
        for (router, who), security in clients.items():
            sock, address = routers[router]
            dealer = ctx.socket(zmq.DEALER)
            dealers.append(dealer)
            security.owners[address] = "strategy"
            security.connect(dealer, address)
            for _ in range(5):  # never blocking: a peer refused by its handshake may leave no pipe to queue on
                with contextlib.suppress(zmq.Again):
                    dealer.send_multipart([b"", b"hello"], flags=zmq.NOBLOCK)
            got[(router, who)] = 0
            deadline = time.monotonic() + (5.0 if (router, who) in (("plan", "fsm"), ("control", "operator")) else 1.0)
            while time.monotonic() < deadline and got[(router, who)] < 5:
                if sock.poll(20):
                    sock.recv_multipart()
                    got[(router, who)] += 1
        assert got == {
            ("plan", "stranger"): 0, ("plan", "capture"): 0, ("plan", "operator"): 0,
            ("control", "stranger"): 0, ("control", "arm"): 0,
            ("plan", "fsm"): 5, ("control", "operator"): 5,
        }  # fmt: skip
        assert strategy.denied["plan"] >= 3 and strategy.denied["control"] >= 2
    finally:
        for d in dealers:
            d.close(0)
        for sock, _ in routers.values():
            sock.close(0)
        for sec in {id(s): s for s in clients.values()}.values():
            sec.close()
        strategy.close()


def test_a_curve_server_with_no_zap_handler_refuses_everyone(ctx):
    """ZAP_ENFORCE_DOMAIN: libzmq would otherwise let every client in when no handler is bound."""
    server_public, server_secret = zmq.curve_keypair()
    client_public, client_secret = zmq.curve_keypair()
    pub = ctx.socket(zmq.PUB)
    pub.curve_server, pub.curve_secretkey, pub.zap_domain = True, server_secret, b"bus"
    pub.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub = ctx.socket(zmq.SUB)
    sub.curve_serverkey, sub.curve_publickey, sub.curve_secretkey = server_public, client_public, client_secret
    sub.subscribe(b"")
    sub.connect(f"tcp://127.0.0.1:{port}")
    got = 0
    for _ in range(40):
        pub.send(b"x")
        got += sub.poll(20) and bool(sub.recv())
    assert got == 0


def test_tcp_the_arms_inputs_and_control_sockets_use_curve_even_with_curve_ipc_off(bus_cfg):
    bus = replace(bus_cfg.bus, curve_ipc=False, endpoints={**bus_cfg.bus.endpoints, "sim": "tcp://127.0.0.1:5999"})
    sec = Security.of(bus, "capture")
    assert sec.applies(endpoint(bus.endpoints["fsm"], bus)) and sec.applies(endpoint(bus.endpoints["tracker"], bus))
    assert sec.applies("tcp://127.0.0.1:5999")
    assert all(sec.applies(endpoint(a, bus)) for a in bus.control_endpoints.values())
    assert not sec.applies(endpoint(bus.endpoints["capture"], bus))  # ipc, not feeding the arm: plain
    assert Security.of(bus_cfg.bus, "capture").applies(endpoint(bus.endpoints["capture"], bus))  # the default


def test_a_runtime_folder_of_the_wrong_mode_is_refused_and_an_absent_one_made_0700(bus_cfg, tmp_path):
    loose = tmp_path / "loose"
    loose.mkdir(mode=0o755)
    loose.chmod(0o755)
    with pytest.raises(TtbotError, match=r"runtime folder .*loose has mode 0755, others may use it: refused"):
        runtime_dir(replace(bus_cfg.bus, runtime_dir=str(loose)))
    fresh = tmp_path / "a" / "fresh"
    assert runtime_dir(replace(bus_cfg.bus, runtime_dir=str(fresh))) == fresh
    assert fresh.stat().st_mode & 0o777 == 0o700


@pytest.mark.skipif(not ROOT, reason="giving a folder to another user needs root")
def test_a_runtime_folder_or_key_of_another_user_is_refused(bus_cfg, tmp_path):
    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o700)
    os.chown(theirs, 65534, 65534)  # nobody: the issue's $TMPDIR/ttbot-0 of another user
    with pytest.raises(TtbotError, match=r"belongs to uid 65534, not to this user"):
        runtime_dir(replace(bus_cfg.bus, runtime_dir=str(theirs)))
    secret = keys_dir(bus_cfg.bus) / "fsm.key_secret"
    os.chown(secret, 65534, 65534)
    with pytest.raises(TtbotError, match=r"secret key file .*fsm.key_secret belongs to uid 65534"):
        Security.of(bus_cfg.bus, "fsm")


def test_a_key_folder_or_secret_file_others_may_read_is_refused(bus_cfg):
    folder = keys_dir(bus_cfg.bus)
    (folder / "arm.key_secret").chmod(0o644)
    with pytest.raises(TtbotError, match=r"arm.key_secret has mode 0644, others may use it: refused \(chmod 0600"):
        Security.of(bus_cfg.bus, "arm")
    Security.of(bus_cfg.bus, "fsm")  # the other pairs are fine
    folder.chmod(0o750)
    with pytest.raises(TtbotError, match=r"key folder .* has mode 0750"):
        Security.of(bus_cfg.bus, "fsm")
    with pytest.raises(TtbotError, match=r"no key folder .*nowhere: make the keys with `ttbot keys init"):
        Security.of(replace(bus_cfg.bus, keys_dir=str(folder.parent / "nowhere")), "fsm")


def test_keys_are_made_in_a_private_folder_with_private_secret_files(tmp_path):
    folder = tmp_path / "keys"
    assert create_keys(folder, ["fsm", "operator"]) == ["fsm", "operator"]
    assert create_keys(folder, ["fsm", "operator", "arm"]) == ["arm"]  # the others kept
    check_private(folder, "key folder", folder=True)
    assert {p.name: p.stat().st_mode & 0o777 for p in folder.iterdir()} == {
        "fsm.key": 0o644, "fsm.key_secret": 0o600, "operator.key": 0o644, "operator.key_secret": 0o600,
        "arm.key": 0o644, "arm.key_secret": 0o600,
    }  # fmt: skip
    ring = KeyRing(folder)
    assert set(ring.allowed("control").values()) == {"operator"} and set(ring.allowed("plan").values()) == {"fsm"}


HOLDER = """
import sys, time, zmq
from ttbot.services.transport import Publisher
ctx = zmq.Context()
pub = Publisher(ctx, sys.argv[1], "fsm", 10)
print("bound", flush=True)
time.sleep(60)
"""


def test_an_ipc_endpoint_a_live_process_holds_is_refused_and_a_dead_ones_taken(ctx, tmp_path):
    address = f"ipc://{tmp_path}/fsm.pub"
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, address], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "bound"
        with pytest.raises(TtbotError, match=rf"endpoint {address} is taken: process {holder.pid} holds it"):
            Publisher(ctx, address, "fsm", 10)
        holder.kill()  # a kill -9 leaves the socket file behind; its lock goes with the process
        holder.wait()
        assert (tmp_path / "fsm.pub").exists()
        Publisher(ctx, address, "fsm", 10).close()
    finally:
        if holder.poll() is None:
            holder.kill()


def test_an_ipc_path_with_a_foreign_listener_and_a_taken_tcp_port_are_refused(ctx, tmp_path):
    path = tmp_path / "capture.pub"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen()
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    try:
        with pytest.raises(TtbotError, match=r"is taken: a live process listens at"):
            bind(ctx.socket(zmq.PUB), f"ipc://{path}")
        with pytest.raises(TtbotError, match=r"is taken: another process listens there"):
            bind(ctx.socket(zmq.PUB), f"tcp://127.0.0.1:{taken.getsockname()[1]}")
        assert path.exists()  # not unlinked from under its owner
        with pytest.raises(
            TtbotError, match=r"cannot bind ipc://.*/no/such/folder/x.pub: .*: No such file or directory"
        ):
            bind(ctx.socket(zmq.PUB), f"ipc://{tmp_path}/no/such/folder/x.pub")
    finally:
        listener.close()
        taken.close()


def test_a_service_refuses_to_start_on_a_taken_endpoint_with_one_line(bus_cfg, tmp_path):
    runtime = f'bus.runtime_dir="{tmp_path}"'
    address = endpoint(bus_cfg.bus.endpoints["tracker"], bus_cfg.bus)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, address], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "bound"
        result = subprocess.run(
            [sys.executable, "-m", "ttbot.tools.cli", "service", "tracker", "--set", runtime],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        holder.kill()
    assert result.returncode == 2
    lock = f"{address.removeprefix('ipc://')}.lock"
    assert (
        result.stderr.strip()
        == f"ttbot: error: endpoint {address} is taken: process {holder.pid} holds it (lock {lock}); stop it first"
    )


def test_plain_frames_from_an_unknown_peer_never_reach_the_decoder(bus_cfg, ctx, tmp_path):
    """A peer that knows the wire format but not a key: its bytes are not even counted as malformed."""
    bus = bus_cfg.bus
    address = endpoint(bus.endpoints["capture"], bus)
    tracker = secured(ctx, bus, "tracker")
    raw = ctx.socket(zmq.PUB)
    raw.bind(address)
    sub = Subscriber(ctx, [address], ["ball.observation"], 100, security=tracker)
    try:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            raw.send_multipart(encode(OBS))
            time.sleep(0.01)
        assert sub.receive() == [] and sub.decoder.decoded == 0 and not sub.decoder.dropped
    finally:
        raw.close(0)
        sub.close()
        tracker.close()
