"""The supervisor: restarts (at once, then with back-off), nice levels and real-time scheduling
of its children, and the fork server that starts them from preloaded modules."""

from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from ttbot.services.auth import create_keys
from ttbot.services.registry import key_names
from ttbot.services.transport import keys_dir
from ttbot.tools import supervisor as supervisor_module
from ttbot.tools.supervisor import Proc, Supervisor


def supervisor(code: str, **kw) -> Supervisor:
    sup = Supervisor(["child"], [], log_dir=None, **kw)
    sup.children["child"].argv = [sys.executable, "-c", code]  # a stand-in for `ttbot service child`
    return sup


def test_a_child_that_dies_is_restarted_at_once_then_after_a_doubling_back_off():
    sup = supervisor("import sys; sys.exit(3)", restart_s=0.2)
    sup.start()
    events: list[str] = []
    deadline = time.monotonic() + 10.0
    while sup.children["child"].restarts < 3 and time.monotonic() < deadline:
        events += sup.poll()
        time.sleep(0.02)
    sup.stop()
    exits = [e for e in events if "exited" in e]
    assert exits[:3] == [
        "child: exited with status 3, restarting now",  # a crash is restarted at once ...
        "child: exited with status 3, restart in 0.2 s",  # ... and again with back-off while it keeps crashing
        "child: exited with status 3, restart in 0.4 s",  # doubled
    ]
    assert any("restarted" in e for e in events)


def test_children_get_their_nice_level_and_real_time_priority_where_permitted():
    sup = supervisor("import time; time.sleep(5)", nice={"child": 5}, realtime={"child": 10})
    sup.start()
    try:
        pid = sup.children["child"].proc.pid
        notes = sup.poll()
        assert os.sched_getscheduler(pid) == os.SCHED_FIFO or notes == [
            "child: real-time scheduling not permitted here, normal priority"
        ]
        if os.sched_getscheduler(pid) == os.SCHED_FIFO:
            assert os.sched_getparam(pid).sched_priority == 10
        assert os.getpriority(os.PRIO_PROCESS, pid) - os.getpriority(os.PRIO_PROCESS, 0) == 5
    finally:
        assert sup.stop()["child"] is not None


def test_a_nice_level_below_zero_that_is_not_permitted_leaves_the_normal_level_and_says_so(monkeypatch, capsys):
    def refuse(increment: int) -> int:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(supervisor_module.os, "nice", refuse)
    supervisor_module.schedule(-5, 0)  # in the child, before the service runs: no exception
    assert capsys.readouterr().err == "nice -5 not permitted here: the normal level\n"


def test_the_servo_is_real_time_unless_simulated_drives_share_its_process():
    """Simulated drives inside the arm's process ("virtual" bus): at its SCHED_FIFO priority their
    heartbeat thread was held past the heartbeat timeout, so such a session asks for none. Real
    drives, or the simulated ones in their own process, leave the servo its real-time priority."""
    from ttbot.services.registry import REALTIME, realtime

    assert realtime(drives_in_arm_process=False) == REALTIME == {"arm": 50, "drives": 50}
    assert realtime(drives_in_arm_process=True) == {}


@pytest.fixture
def runtime(cfg, tmp_path) -> list[str]:
    """Config arguments for a private runtime folder with keys."""
    c = replace(cfg, bus=replace(cfg.bus, runtime_dir=str(tmp_path)))
    create_keys(keys_dir(c.bus), key_names())
    return ["--set", f'bus.runtime_dir="{tmp_path}"']


def status_pid(tmp_path, name: str, timeout_s: float) -> int | None:
    """The pid a running service reports on its control socket."""
    from ttbot.bus.config import load_bus
    from ttbot.services.control import ask_all

    bus = load_bus(sets=[f'bus.runtime_dir="{tmp_path}"'])
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        reply = ask_all(bus, [name], "status", 0.5)[name]
        if reply and reply["state"] == "running":
            return reply["pid"]
    return None


def test_the_fork_server_starts_services_as_our_own_children_and_restarts_a_killed_one_at_once(runtime, tmp_path):
    sup = Supervisor(
        ["tracker", "strategy"], runtime, log_dir=tmp_path / "logs", nice={"strategy": 3}, fork_server=True
    )
    try:
        assert sup.server is not None, sup.notes
        sup.start()
        child = sup.children["tracker"]
        assert isinstance(child.proc, Proc) and child.proc.poll() is None
        pid = status_pid(tmp_path, "tracker", 60.0)
        assert pid == child.proc.pid  # the service itself, not a middle process
        proc = Path(f"/proc/{pid}")
        assert (proc / "stat").read_text().split()[3] == str(os.getpid())  # our child: waited for by us
        assert (proc / "comm").read_text().strip() == "ttbot-tracker"
        strategy = sup.children["strategy"].proc.pid
        assert os.getpriority(os.PRIO_PROCESS, strategy) - os.getpriority(os.PRIO_PROCESS, 0) == 3
        os.kill(pid, signal.SIGKILL)
        events: list[str] = []
        deadline = time.monotonic() + 5.0
        while not events and time.monotonic() < deadline:
            events = sup.poll()
            time.sleep(0.02)
        assert events == ["tracker: exited with status -9, restarting now"]
        assert status_pid(tmp_path, "tracker", 60.0) == sup.children["tracker"].proc.pid != pid
    finally:
        codes = sup.stop()
    assert codes == {"tracker": 0, "strategy": 0}  # SIGTERM: a clean stop
    log = (tmp_path / "logs" / "tracker.log").read_text()
    assert log.count('"msg": "running"') == 2 and '"msg": "stopped"' in log


def test_without_a_fork_server_the_children_are_execed(runtime, tmp_path, monkeypatch):
    def broken(*_args, **_kw):
        raise OSError("the fork server did not start: ImportError: no module")

    monkeypatch.setattr(supervisor_module, "ForkServer", broken)
    sup = Supervisor(["tracker"], runtime, log_dir=tmp_path / "logs", fork_server=True)
    try:
        assert sup.server is None
        assert sup.poll() == ["the fork server did not start: ImportError: no module; children are exec'd"]
        sup.start()
        assert not isinstance(sup.children["tracker"].proc, Proc)
        assert status_pid(tmp_path, "tracker", 60.0) == sup.children["tracker"].proc.pid
    finally:
        assert sup.stop() == {"tracker": 0}
