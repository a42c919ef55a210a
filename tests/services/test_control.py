"""Control requests: the wire format, the client's errors, `ttbot ctl`, and what `ttbot status` expects."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import msgpack
import pytest

from tests.services.conftest import run_with
from ttbot.errors import TtbotError
from ttbot.services.control import decode_request, encode_reply, encode_request, request
from ttbot.services.runtime import Node, Service
from ttbot.tools.service_cmd import UP_FILE, expected_services


@pytest.mark.parametrize(
    "body",
    [
        b"\xc1",
        msgpack.packb([1, 2]),
        msgpack.packb({"v": 2, "id": 1, "command": "status", "args": {}}),
        msgpack.packb({"v": 1, "id": True, "command": "status", "args": {}}),
        msgpack.packb({"v": 1, "id": 1, "command": "", "args": {}}),
        msgpack.packb({"v": 1, "id": 1, "command": "st\natus", "args": {}}),
        msgpack.packb({"v": 1, "id": 1, "command": "status", "args": [1]}),
        msgpack.packb({"v": 1, "id": 1, "command": "status", "args": {1: 2}}, strict_types=False),
        msgpack.packb({"v": 1, "id": 1, "command": "status", "args": {"x": "y" * 70_000}}),
    ],
)
def test_a_malformed_control_request_is_not_a_request(body):
    assert decode_request(body) is None


def test_a_request_and_its_reply_go_through_the_wire_format():
    req = decode_request(encode_request("reset", {"joint": 3}, 7))
    assert (req.id, req.command, req.args) == (7, "reset", {"joint": 3})
    assert msgpack.unpackb(encode_reply(7, {"ok": True, "n": 1})) == {"ok": True, "n": 1, "v": 1, "id": 7}
    odd = msgpack.unpackb(encode_reply(7, {"ok": True, "when": object()}))
    assert odd["ok"] is False and odd["error"].startswith("reply not serialisable")


def test_a_request_to_a_service_not_running_or_unknown_fails_with_one_line(bus_cfg):
    start = time.monotonic()
    with pytest.raises(TtbotError, match=r"^fsm: no reply to 'status' within 0.3 s \(is it running\?\)$"):
        request(bus_cfg, "fsm", "status", timeout_s=0.3)
    assert time.monotonic() - start < 5.0
    with pytest.raises(TtbotError, match="no control endpoint for bogus"):
        request(bus_cfg, "bogus", "status")


class Echo(Node):
    name = "tracker"

    def inputs(self):
        return ()

    def on_message(self, msg, now):
        return []

    def on_control(self, command, args, now):
        if command == "echo":
            return {"ok": True, "args": args}, []
        if command == "status":  # the node's own part of the status; the runtime's state wins
            return {"ok": True, "echoes": 3, "state": "bogus"}, []
        return super().on_control(command, args, now)


def test_ttbot_ctl_sends_one_command_and_exits_on_its_outcome(bus_cfg, tmp_path):
    service = Service(Echo(), bus_cfg)
    base = [sys.executable, "-m", "ttbot.tools.cli", "ctl", "--set", f'bus.runtime_dir="{tmp_path}"', "tracker"]

    def commands():
        run = [
            subprocess.run([*base, "status"], capture_output=True, text=True, timeout=60),
            subprocess.run([*base, "echo", "--args", '{"a": [1, 2]}'], capture_output=True, text=True, timeout=60),
            subprocess.run([*base, "fly"], capture_output=True, text=True, timeout=60),
            subprocess.run([*base, "echo", "--args", "[1"], capture_output=True, text=True, timeout=60),
        ]
        return run

    status, echo, fly, bad = run_with(service, commands)
    reply = json.loads(status.stdout)
    assert status.returncode == 0 and reply["echoes"] == 3 and reply["state"] == "running" and reply["pid"] > 0
    assert echo.returncode == 0 and json.loads(echo.stdout)["args"] == {"a": [1, 2]}
    assert fly.returncode == 1 and json.loads(fly.stdout)["error"] == "unknown command 'fly'"
    assert bad.returncode == 2 and bad.stderr.startswith("ttbot: error: --args: not JSON")


def test_status_expects_what_ttbot_up_runs_while_it_runs(bus_cfg, tmp_path):
    assert expected_services(bus_cfg) == ["arm", "capture", "tracker", "strategy", "fsm", "recorder"]
    (tmp_path / UP_FILE).write_text(json.dumps({"pid": os.getpid(), "services": ["sim", "arm"]}))
    assert expected_services(bus_cfg) == ["sim", "arm"]
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / UP_FILE).write_text(json.dumps({"pid": dead.pid, "services": ["sim"]}))
    assert expected_services(bus_cfg) == ["arm", "capture", "tracker", "strategy", "fsm", "recorder"]
