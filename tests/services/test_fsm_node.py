"""The fsm service's node: its health follows the state machine's fault state."""

from __future__ import annotations

from ttbot.bus.messages import ArmState
from ttbot.services.fsm import FsmNode
from ttbot.services.runtime import Harness
from ttbot.settings import Config


def test_the_fsm_node_reports_fault_with_the_fsms_reason_while_the_arm_is_silent_and_running_once_it_reports(
    cfg: Config,
) -> None:
    node = FsmNode(cfg)
    harness = Harness(node)
    harness.tick(1.0)
    assert (node.health(), node.health_reason()) == ("running", "")
    harness.tick(1.0 + cfg.fsm.arm_timeout_s + 0.1)
    assert node.fsm.state == "fault"
    assert node.health() == "fault"
    assert node.health_reason() == f"arm silent: no arm.state for {(cfg.fsm.arm_timeout_s + 0.1) * 1000:.0f} ms"
    q_wait = tuple(float(v) for v in node.fsm.q_wait)
    healthy = ArmState(t=1.5, q=q_wait, dq=(0.0,) * 7, drive_states=("OPERATION ENABLED",) * 7)
    harness.send(healthy, 1.5)
    assert (node.health(), node.health_reason()) == ("running", "")


def test_the_fsm_node_reports_the_arms_own_fault_as_its_reason(cfg: Config) -> None:
    node = FsmNode(cfg)
    harness = Harness(node)
    q_wait = tuple(float(v) for v in node.fsm.q_wait)
    faulted = ArmState(t=1.0, q=q_wait, dq=(0.0,) * 7, drive_states=("FAULT",) * 7, fault="node 3: EMCY 0x7300")
    harness.send(faulted, 1.0)
    assert (node.health(), node.health_reason()) == ("fault", "arm fault: node 3: EMCY 0x7300")
