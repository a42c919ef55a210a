"""The arm's fault reaction with the real servo loop on the virtual bus: for each kind of fault
the cycle goes on, SYNC included, every drive that can reaches QUICK STOP ACTIVE within three
SYNCs of the fault, the fault is in arm.state and the node's health, and it ends only by a reset
(the operator's, or the automatic rule for the kinds it covers)."""

from __future__ import annotations

import itertools
import time
from dataclasses import replace

import numpy as np
import pytest

from tests.arm import eds_variants
from tests.services.intents import strike_intent
from ttbot.bus.messages import ArmCommand, ArmLease
from ttbot.services.arm import ArmNode

CHANNELS = itertools.count()


def make_node(cfg, eds: str | None = None, deadline_s: float = 1.0, **safety) -> ArmNode:
    """The arm on simulated drives; its cycle deadline long unless a test is about it (this test's
    own loop stalls now and then on a busy host, and the deadline would stop the arm first)."""
    can = replace(cfg.can, channel=f"ttbot-faults-{next(CHANNELS)}", simulated=True, interface="virtual")
    can = replace(can, cycle_deadline_s=deadline_s)
    if eds is not None:
        can = replace(can, eds=eds)
    safe = replace(cfg.safety, **safety)
    node = ArmNode(replace(cfg, can=can, safety=safe))
    node.start(time.time())
    return node


@pytest.fixture(params=["ours", "renamed", "minimal", "fixed"])
def variant(request, tmp_path) -> str:
    """The drives' EDS: the project's, or another vendor's way of writing it (tests/arm/eds_variants.py)."""
    return request.param if request.param == "ours" else str(eds_variants.variant(request.param, tmp_path))


@pytest.fixture
def node(cfg, variant):
    n = make_node(cfg, None if variant == "ours" else variant, auto_reset=False)
    yield n
    n.close()


def run(node: ArmNode, cycles: int, lease: bool = True, until=None) -> int:
    """The servo loop in real time (as the runtime's timer runs it), the fsm's lease renewed each
    cycle when `lease`; stops early when until() holds. Returns the cycles run."""
    period = node.tick_period_s
    for k in range(cycles):
        now = time.time()
        if lease:
            node.on_message(ArmLease(t=now, state="striking"), now)
        node.on_tick(now)
        if until is not None and until():
            return k + 1
        time.sleep(max(0.0, now + period - time.time()))
    return cycles


def send(node: ArmNode, intent: ArmCommand, now: float) -> None:
    """The fsm's intent, and the wait for the arm's motion thread: the next cycle picks the plan up."""
    node.on_message(intent, now)
    assert node.motion.wait_idle()


def strike(node: ArmNode, now: float, lead_s: float = 0.4) -> None:
    """A strike at the reachable ball lead_s from now, planned by the arm."""
    send(node, strike_intent(now, ahead_s=lead_s), now)


def quick_stop_syncs(node: ArmNode) -> list[int]:
    """For each drive not in FAULT: SYNCs from the fault to its QUICK STOP ACTIVE (-1: never)."""
    out = []
    for d in node.link.bank.drives:
        if d.state == "FAULT":
            continue
        entered = [n for n, s in d.history if s == "QUICK STOP ACTIVE" and n > node.link.fault_cycle]
        out.append(entered[0] - node.link.fault_cycle if entered else -1)
    return out


def settle(node: ArmNode) -> None:
    """A few cycles after the fault for the last TPDOs to arrive."""
    run(node, 5)


def assert_stopped(node: ArmNode, what: str) -> None:
    state = node._state(time.time())
    assert what in state.fault and what in node.health_reason()
    assert node.health() == "fault"
    syncs = quick_stop_syncs(node)
    assert syncs and all(1 <= s <= 3 for s in syncs), syncs
    assert node.current is None and node.next is None  # no stroke resumes after a reset


def test_an_emcy_quick_stops_every_other_drive_within_three_syncs(node):
    run(node, 10)
    node.link.bank.fault(2)
    run(node, 50, until=lambda: bool(node.link.fault))
    settle(node)
    assert_stopped(node, "node 3: EMCY 0x7300")
    assert node.link.bank.drives[2].state == "FAULT"
    assert [s for s in node._state(time.time()).drive_states].count("QUICK STOP ACTIVE") == 6


def test_a_drive_fault_seen_only_in_its_statusword_stops_the_arm(node):
    run(node, 10)
    node.link.bank.fault(4, emcy=False)
    run(node, 50, until=lambda: bool(node.link.fault))
    settle(node)
    assert_stopped(node, "node 5: drive fault")


def test_a_lost_heartbeat_quick_stops_every_drive_within_three_syncs(node):
    run(node, 10)
    node.link.bank.silence(5)
    cycles = run(node, 200, until=lambda: bool(node.link.fault))
    settle(node)
    assert_stopped(node, "node 6: no heartbeat")
    assert cycles * node.tick_period_s >= 0.2  # it waited for the timeout
    assert all(d.state == "QUICK STOP ACTIVE" for d in node.link.bank.drives)  # the silent one is still reachable


def test_a_stroke_without_the_fsms_lease_is_stopped(node):
    run(node, 5)
    now = time.time()
    strike(node, now)
    run(node, 5)  # the stroke runs, leased
    t_stale = time.time()
    run(node, 100, lease=False, until=lambda: bool(node.link.fault))
    settle(node)
    assert_stopped(node, "command stream stale")
    assert time.time() - t_stale < 0.4  # well before the stroke's end (0.4 s hit, then follow-through)


def test_a_late_lease_within_the_timeout_does_not_stop_the_stroke(node):
    run(node, 5)
    now = time.time()
    strike(node, now)
    run(node, 5)
    gap = time.time()  # 60 ms without a lease, timeout 100 ms: by the clock (15 cycles of a loaded
    run(node, 100, lease=False, until=lambda: time.time() - gap >= 0.06)  # host took 130 ms)
    run(node, 20)
    assert not node.link.fault and node.current is not None


def test_the_arm_at_rest_without_a_lease_holds_and_stays_healthy(node):
    run(node, 60, lease=False)
    assert not node.link.fault and node.health() == "running"


def test_a_late_servo_cycle_stops_the_arm(cfg, variant):
    eds = None if variant == "ours" else variant
    node = make_node(replace(cfg, can=replace(cfg.can, master_timeout_ms=1000)), eds, 0.05, auto_reset=False)
    try:
        late_cycle(node)
    finally:
        node.close()


def late_cycle(node: ArmNode) -> None:
    """(the drives' own watch of the master, 100 ms by default, would stop them first on a busy host)"""
    run(node, 10)
    time.sleep(0.08)  # the loop held past the 50 ms deadline
    run(node, 5, until=lambda: bool(node.link.fault))
    settle(node)
    assert_stopped(node, "servo cycle")


def assert_stops_and_syncs_go_on(node: ArmNode, what: str) -> None:
    """The cycles after a fault of the arm's own: stopped with `what`, the SYNC going on."""
    run(node, 5, until=lambda: bool(node.link.fault))
    syncs = node.link.bank.drives[0].syncs
    settle(node)
    assert_stopped(node, what)
    assert node.link.bank.drives[0].syncs > syncs  # SYNC goes on


def test_the_arms_own_logic_failing_stops_the_arm_and_the_cycles_go_on(node):
    run(node, 5)
    now = time.time()
    strike(node, now)
    run(node, 3)

    def broken(t):
        raise np.linalg.LinAlgError("Singular matrix")

    node.current.at = broken
    assert_stops_and_syncs_go_on(node, "internal error: LinAlgError")


def test_a_bus_read_that_fails_unexpectedly_stops_the_arm_and_the_cycles_go_on(node):
    run(node, 5)

    def broken(now):
        raise RuntimeError("the stack's dispatch broke")

    node.link.receive = broken
    assert_stops_and_syncs_go_on(node, "internal error: RuntimeError")


def test_the_drives_quick_stop_themselves_when_the_master_goes_silent(node, variant):
    if variant.endswith("minimal.eds"):
        pytest.skip("a drive without the consumer heartbeat object 0x1016 cannot watch the master")
    run(node, 10)
    emcy = []
    for n in node.link.nodes:
        n.emcy.add_callback(lambda err, nid=n.id: emcy.append((nid, err.code)))
    time.sleep(0.3)  # no cycle, no SYNC, no master heartbeat: the master timeout is 100 ms
    assert all(d.state == "QUICK STOP ACTIVE" for d in node.link.bank.drives)
    assert not emcy  # the cycle reads the bus, and none ran
    node.link.receive(time.time())  # what the next cycle reads first
    assert sorted(emcy) == [(i, 0x8130) for i in range(1, 8)]


def test_an_operator_reset_re_enables_the_drives_from_fault_and_quick_stop(node):
    run(node, 10)
    node.link.bank.fault(2)
    run(node, 50, until=lambda: bool(node.link.fault))
    settle(node)
    run(node, 100)
    assert node.link.fault  # a drive fault never clears by itself
    reply, _ = node.on_control("reset", {}, time.time())
    assert reply["ok"] and "EMCY" in reply["detail"]
    run(node, 100, until=lambda: node.link.mode == "enabled")
    assert all(d.state == "OPERATION ENABLED" for d in node.link.bank.drives)
    assert not node.link.fault and node.health() == "running"
    now = time.time()
    strike(node, now)
    run(node, 30)
    assert node.current is not None and not node.link.fault  # it plays again


def test_a_lost_heartbeat_that_comes_back_clears_by_the_automatic_rule(cfg):
    node = make_node(cfg, auto_reset=True, auto_reset_after_s=0.2, auto_reset_max=1)
    try:
        run(node, 10)
        node.link.bank.silence(1)
        run(node, 200, until=lambda: bool(node.link.fault))
        run(node, 60)
        assert node.link.fault  # the cause is not gone: no reset
        assert "clears by itself when the cause is gone: waiting for node 2 not heard" in node.health_reason()
        node.link.bank.drives[1].silent = False
        run(node, 200, until=lambda: node.link.mode == "enabled")
        assert node.link.mode == "enabled" and node.counters()["resets"] == 1
        node.link.bank.silence(1)  # again: the budget of one automatic reset is spent
        run(node, 200, until=lambda: bool(node.link.fault))
        node.link.bank.drives[1].silent = False
        run(node, 150)
        assert node.link.fault and node.link.mode == "stopped"
        assert "latched: the automatic reset's budget (1 in 60 s" in node.health_reason()
        assert "`ttbot arm reset` clears it" in node.health_reason()
    finally:
        node.close()


def test_a_refused_command_never_becomes_a_setpoint(node):
    """Intents the arm cannot answer (a hit out of its reach, a racket speed its joints cannot
    give): each is refused with its reason, named in arm.state and counted, and the drives are
    never sent anything but the posture they hold."""
    run(node, 5)
    sent: list[np.ndarray] = []
    cycle = node.link.cycle
    node.link.cycle = lambda q, t: (sent.append(np.array(q)), cycle(q, t))[1]
    far = np.array(node.arm.racket(node.arm.q_wait)[0]) + np.array([3.0, 0.0, 0.0])  # 3 m on, in the room
    now = time.time()
    send(node, strike_intent(now, ball=far, intent_id=1), now)
    run(node, 2)
    state = node._state(time.time())
    reason, _, detail = state.intent_refused.partition(": ")
    assert state.intent_id == 1 and reason in ("out_of_reach", "joint_limits") and "racket pose missed by" in detail
    fast = strike_intent(time.time(), intent_id=2)
    send(node, replace(fast, racket_velocity=tuple(6.0 * np.array(fast.racket_normal))), time.time())
    run(node, 2)
    state = node._state(time.time())
    assert state.intent_id == 2 and state.intent_refused.startswith("velocity_limit: "), state.intent_refused
    assert node.current is None and node.next is None and state.stroke == ""
    counts = node.counters()
    assert counts[f"refused_{reason}"] == 1 and counts["refused_velocity_limit"] == 1 and counts["strokes"] == 0
    assert sent and all(np.array_equal(q, node.hold) for q in sent)
    assert not node.link.fault


def test_a_lapsed_lease_clears_soon_after_the_fsm_is_back_and_the_arm_stands(cfg):
    """A kill -9 or a stall of the fsm mid-stroke stops the arm; with the fsm back, the rule clears
    the stop once the arm stands and auto_reset_after_s (0.3 s) more have passed: the robot is in
    play again within half a second, not the 1 s and more it took (the next return came 2.5 s
    after the kill), and a ball more than the one in flight was lost."""
    node = make_node(cfg)  # the default safety table
    try:
        run(node, 10)
        now = time.time()
        strike(node, now)
        run(node, 30)
        run(node, 100, lease=False, until=lambda: bool(node.link.fault))  # the fsm stops renewing
        assert "no lease from the fsm" in node.link.fault
        back = time.monotonic()
        run(node, 400, until=lambda: node.link.mode == "enabled")
        assert node.link.mode == "enabled" and node.counters()["resets"] == 1
        assert time.monotonic() - back < 0.6
    finally:
        node.close()
