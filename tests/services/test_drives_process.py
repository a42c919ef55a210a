"""The simulated drives in a process of their own, behind the bus between processes: the servo
brings them up; when their process dies the arm stops on the lost heartbeats (quick stop, a
fault in arm.state); when it comes back (in PRE-OPERATIONAL, as drives that lost power) the
automatic rule configures and enables them again and the arm stands where it stood."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from ttbot.bus.messages import ArmLease
from ttbot.services.arm import ArmNode
from ttbot.services.auth import create_keys
from ttbot.services.registry import key_names
from ttbot.settings import load_config


def start_drives(sets: list[str]) -> subprocess.Popen:
    argv = [sys.executable, "-m", "ttbot.tools.cli", "service", "drives"]
    for s in sets:
        argv += ["--set", s]
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def run(node: ArmNode, seconds: float, until=None) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        now = time.time()
        node.on_message(ArmLease(t=now, state="waiting"), now)
        node.on_tick(now)
        if until is not None and until():
            return True
        time.sleep(max(0.0, now + node.tick_period_s - time.time()))
    return until is None


@pytest.fixture
def sets(tmp_path):
    runtime = tmp_path / "run"
    runtime.mkdir(mode=0o700)
    create_keys(runtime / "keys", key_names())  # the CURVE keys every service needs
    return [f'bus.runtime_dir="{runtime}"', 'can.interface="ttbot_uds"', 'can.channel="{runtime_dir}/can"']


@pytest.mark.parametrize("restart", ["after the fault", "at once"])
def test_the_arm_stops_when_the_drives_process_dies_and_plays_again_when_it_is_back(sets, restart):
    """At once: the supervisor restarts a dead process at once, so the new drives boot before
    their old heartbeat is even missed (the arm stayed stopped for good: the boot-up came before
    the fault, and a drive that booted sends no heartbeat until it is configured)."""
    cfg = load_config([], sets)
    # this test's own loop stalls now and then on a busy host: the cycle deadline is not what it tests
    cfg = replace(cfg, safety=replace(cfg.safety, auto_reset_after_s=0.3), can=replace(cfg.can, cycle_deadline_s=1.0))
    if restart == "at once":  # a fork is faster than the timeout; a new interpreter here is not: the timeout waits
        cfg = replace(cfg, can=replace(cfg.can, heartbeat_timeout_s=4.0))
    drives = start_drives(sets)
    node = ArmNode(cfg)
    try:
        node.start(time.time())  # waits for the drives' process to answer
        assert node.link.bank is None  # no drives in this process
        assert run(node, 0.5) and node.link.mode == "enabled"
        q_before = node.link.positions()
        drives.send_signal(signal.SIGKILL)
        if restart == "at once":
            drives.wait(5)
            drives = start_drives(sets)
        # the fault comes heartbeat_timeout_s after the last heartbeat, or after the boot-up (one too)
        assert run(node, 15.0, until=lambda: bool(node.link.fault))
        assert "no heartbeat" in node._state(time.time()).fault and node.health() == "fault"
        if restart == "after the fault":
            drives.wait(5)
            drives = start_drives(sets)
        assert run(node, 30.0, until=lambda: node.link.mode == "enabled"), node.link.fault
        assert node.counters()["resets"] == 1 and not node.link.fault
        assert np.max(np.abs(node.link.positions() - q_before)) < 1e-3  # the arm is where it stood
        assert run(node, 0.3) and node.link.mode == "enabled"
    finally:
        node.close()
        drives.terminate()
        drives.wait(5)
