"""`ttbot arm reset` and `ttbot status` against the arm service on its real sockets: a drive fault
latches, the arm's heartbeat says `fault` with its reason (status exits 1), the operator's reset
over the authenticated control socket re-enables the drives and play can go on."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

from tests.services.conftest import run_with
from ttbot.services.arm import ArmNode
from ttbot.services.runtime import Service
from ttbot.tools.cli import main

CHANNELS = itertools.count()


def wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_a_latched_drive_fault_is_shown_by_status_and_cleared_by_the_operators_reset(bus_cfg, capsys):
    can = replace(bus_cfg.can, channel=f"ttbot-reset-{next(CHANNELS)}", interface="virtual", cycle_deadline_s=1.0)
    cfg = replace(bus_cfg, can=can)
    node = ArmNode(cfg)
    service = Service(node, cfg)
    runtime = ["--set", f'bus.runtime_dir="{cfg.bus.runtime_dir}"']

    def operator() -> dict:
        assert wait_for(lambda: node.link.mode == "enabled", 20.0)
        node.link.bank.fault(2)
        assert wait_for(lambda: bool(node.link.fault), 2.0)
        time.sleep(1.5)  # a drive fault does not clear by itself
        still = node.link.fault
        status = main(["status", "arm", *runtime])
        shown = capsys.readouterr().out
        reset = main(["arm", "reset", *runtime])
        said = capsys.readouterr().out
        enabled = wait_for(lambda: node.link.mode == "enabled", 3.0) and not node.link.fault
        drives = [d.state for d in node.link.bank.drives]
        return {
            "still": still,
            "status": status,
            "shown": shown,
            "reset": reset,
            "said": said,
            "enabled": enabled,
            "drives": drives,
        }

    out = run_with(service, operator)
    assert "node 3: EMCY 0x7300" in out["still"]
    assert out["status"] == 1 and "fault" in out["shown"] and "EMCY 0x7300" in out["shown"]
    assert out["reset"] == 0 and "reset; was stopped: node 3: EMCY 0x7300" in out["said"]
    assert out["enabled"] and out["drives"] == ["OPERATION ENABLED"] * 7


def test_a_reset_of_an_arm_that_runs_says_so(bus_cfg, capsys):
    can = replace(bus_cfg.can, channel=f"ttbot-reset-{next(CHANNELS)}", interface="virtual", cycle_deadline_s=1.0)
    cfg = replace(bus_cfg, can=can)
    node = ArmNode(cfg)

    def operator() -> int:
        assert wait_for(lambda: node.link.mode == "enabled", 20.0)
        return main(["arm", "reset", "--set", f'bus.runtime_dir="{cfg.bus.runtime_dir}"'])

    assert run_with(Service(node, cfg), operator) == 0
    assert "the arm was not stopped" in capsys.readouterr().out
