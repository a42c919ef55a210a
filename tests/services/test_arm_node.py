"""The arm service's node on simulated drives: a strike intent is planned by the arm's motion
thread and taken over at the next cycle; each newer prediction of its ball moves the setpoint
from the next cycle on (counted, its latency in arm.state), a prediction of another ball or a
disabled correction leaves it alone; a new intent mid-flight takes over from the setpoints in
force without a jump; an intent the arm cannot answer is refused with its reason, named in
arm.state and counted, and never becomes a setpoint; a plan asked for before a stop is not
played after it."""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from tests.services.intents import BALL, NORMAL, RADIUS, collect, recover_intent, strike_intent
from ttbot.arm.servo_link import INTERNAL
from ttbot.arm.strike import face_centre
from ttbot.bus.meaning import MeaningCheck
from ttbot.bus.messages import ArmCommand, ArmLease, ArmState, BallPrediction, Message
from ttbot.services.arm import ArmNode
from ttbot.settings import Config

CHANNELS = itertools.count()


def node_for(cfg: Config, enabled: bool = True) -> ArmNode:
    # these tests run the cycles on their own clock, faster than the wall's: the drives' heartbeats
    # (wall-clock) would look late to it, and they are not what these tests are about
    can = replace(
        cfg.can, channel=f"ttbot-node-{next(CHANNELS)}", simulated=True, interface="virtual", heartbeat_timeout_s=5.0
    )
    node = ArmNode(replace(cfg, can=can, servo_correction=replace(cfg.servo_correction, enabled=enabled)))
    node.start(time.time())
    return node


def record_setpoints(node: ArmNode) -> list[np.ndarray]:
    """Every setpoint the cycles hand the link, in order."""
    sent: list[np.ndarray] = []
    cycle = node.link.cycle
    node.link.cycle = lambda q, t: (sent.append(np.array(q)), cycle(q, t))[1]
    return sent


def leased_tick(node: ArmNode, t: float) -> list[Message]:
    """A servo cycle at t with the fsm's lease renewed, as the fsm does while it commands."""
    node.on_message(ArmLease(t=t, state="striking"), t)
    return node.on_tick(t)


def blocked_planner(node: ArmNode) -> threading.Event:
    """The motion thread plans only once the returned event is set."""
    go = threading.Event()
    plan = node.motion._plan
    node.motion._plan = lambda intent, start: (go.wait(5.0), plan(intent, start))[1]
    return go


def prediction(cmd: ArmCommand, dz: float, ball_id: int, t_capture: float) -> BallPrediction:
    p = BALL + np.array([0.0, 0.0, dz])
    return BallPrediction(
        t=t_capture, ball_id=ball_id, t_hit=cmd.t_hit, p_hit=tuple(p), v_in=(0.0, -5.0, 0.0), w_in=(0.0,) * 3,
        covariance=(0.0,) * 36, t_capture=t_capture,
    )  # fmt: skip


def run(node: ArmNode, cmd: ArmCommand, pred: BallPrediction, now: float) -> tuple[ArmState, np.ndarray, np.ndarray]:
    """The intent, two cycles (the first picks its plan up), the prediction, one more cycle:
    arm.state and the setpoint before/after."""
    node.on_message(cmd, now)
    period = node.tick_period_s
    collect(node, now)
    node.on_tick(now + period)
    t = now + 2 * period
    before = node.current.at(t + period)
    node.on_message(pred, t)
    (state,) = node.on_tick(t)
    return state, before, node.current.at(t + period)


@pytest.fixture
def now() -> float:
    return time.time()


def test_a_newer_prediction_moves_the_setpoint_at_the_next_cycle_and_reports_its_latency(cfg, now):
    node = node_for(cfg)
    try:
        cmd = strike_intent(now)
        state, before, after = run(node, cmd, prediction(cmd, 0.02, 5, t_capture=now + 0.001), now)
        assert node.counters()["corrections"] == 1
        assert np.max(np.abs(after - before)) > 1e-8  # the next setpoint moved (a smooth start)
        centre, _ = node.arm.racket(node.current.at(cmd.t_hit))
        moved = face_centre(BALL + np.array([0.0, 0.0, 0.02]), NORMAL, RADIUS)
        assert np.linalg.norm(centre - moved) < 0.003  # at the hit: onto the new ball
        assert state.correction_t_capture == now + 0.001 and state.correction_applied_t == now + 2 * node.tick_period_s
        assert state.command_seq == cmd.seq and not state.fault
        assert (state.intent_id, state.intent_refused, state.stroke) == (cmd.intent_id, "", "strike")
        assert state.stroke_t_hit == pytest.approx(cmd.t_hit)  # the correction kept the hit time
    finally:
        node.close()


@pytest.mark.parametrize(
    ("enabled", "ball_id", "counter"), [(True, 6, "corrections_not_this_stroke"), (False, 5, None)]
)
def test_another_balls_prediction_or_a_disabled_correction_leaves_the_stroke(cfg, now, enabled, ball_id, counter):
    node = node_for(cfg, enabled)
    try:
        assert ("ball.prediction" in node.inputs()) is enabled
        cmd = strike_intent(now)
        state, before, after = run(node, cmd, prediction(cmd, 0.02, ball_id, t_capture=now + 0.001), now)
        assert node.current.traj.cmd == cmd  # the stroke in force is the intent's
        assert np.array_equal(after, before)
        assert node.counters().get("corrections") == 0 and state.correction_t_capture == 0.0
        if counter:
            assert node.counters()[counter] == 1
    finally:
        node.close()


def test_a_new_stroke_takes_over_from_the_corrected_setpoints_without_a_jump(cfg, now):
    node = node_for(cfg)
    sent = record_setpoints(node)
    try:
        period = node.tick_period_s
        first = strike_intent(now)
        node.on_message(first, now)
        ticks = iter(now + k * period for k in range(200))
        collect(node, next(ticks))
        for _ in range(9):
            leased_tick(node, next(ticks))
        t = now + 10 * period
        node.on_message(prediction(first, 0.03, 5, t_capture=t), t)  # the servo moves the stroke up 3 cm
        for _ in range(45):
            leased_tick(node, next(ticks))
        # a new intent for the moved ball mid-correction: planned from the corrected setpoints in force
        second = strike_intent(now, ball=BALL + np.array([0.0, 0.0, 0.03]), intent_id=2, seq=2)
        node.on_message(second, now + 55 * period)
        assert node.motion.wait_idle()
        for _ in range(30):
            leased_tick(node, next(ticks))
        assert node.current.traj.cmd.intent_id == 2 and node.counters()["strokes"] == 2
        ddq = np.diff(np.array(sent), n=2, axis=0) / period**2
        assert np.all(np.abs(ddq) <= node.arm.ddq_max)  # no jump at the take-over
        centre, _ = node.arm.racket(node.current.at(second.t_hit))
        assert np.linalg.norm(centre - face_centre(BALL + np.array([0.0, 0.0, 0.03]), NORMAL, RADIUS)) < 0.003
    finally:
        node.close()


def test_a_stroke_taken_over_mid_flight_goes_on_from_the_setpoints_in_force_and_meets_the_new_hit(cfg, now):
    """A second intent for the same ball whose hit point moved 8 cm (beyond the servo correction's
    reach: a new stroke): the arm plans it from the setpoints in force, takes it over with the
    setpoint and its rate continuous, and the new stroke meets the new hit point at its t_hit."""
    node = node_for(cfg)
    sent = record_setpoints(node)
    owner: list[int] = []  # the intent whose stroke gave each setpoint
    try:
        period = node.tick_period_s
        moved = BALL + np.array([0.08, 0.0, 0.0])
        assert np.linalg.norm(moved - BALL) > node.reach[0]  # not the servo's to follow
        first = strike_intent(now, ahead_s=0.5)
        node.on_message(first, now)
        collect(node, now)
        owner.append(node.current.traj.cmd.intent_id)
        for k in range(1, 40):
            leased_tick(node, now + k * period)
            owner.append(node.current.traj.cmd.intent_id)
        second = replace(strike_intent(now, ahead_s=0.5, ball=moved, intent_id=2), seq=2)
        in_force = node.current
        node.on_message(second, now + 40 * period)
        assert node.motion.wait_idle()
        states = []
        for k in range(40, 100):
            states += leased_tick(node, now + k * period)
            owner.append(node.current.traj.cmd.intent_id)
        assert node.counters()["strokes"] == 2 and node.counters()["late_strokes"] == 0
        assert (states[-1].intent_id, states[-1].intent_refused) == (2, "")
        assert states[-1].stroke == "strike" and states[-1].stroke_t_hit == pytest.approx(second.t_hit)
        k = owner.index(2)  # the first setpoint of the new stroke
        assert k <= 43  # taken over at its start, lead_s after the intent came
        start = node.current.traj.t_start  # planned from the setpoints in force there
        assert start == pytest.approx(now + 40 * period + node.motion_cfg.lead_s)
        assert node.current.traj.at(start) == pytest.approx(in_force.at(start), abs=1e-9)
        step = np.diff(np.array(sent), axis=0)  # step[i] = sent[i + 1] - sent[i]
        rate_before, rate_after = step[k - 2], step[k - 1]  # into the last old setpoint, into the first new one
        assert np.all(np.abs(rate_after) <= node.arm.dq_max * period)  # no jump of the setpoint
        assert np.all(np.abs(rate_after - rate_before) <= node.arm.ddq_max * period**2)  # nor of its rate
        change = np.abs(np.diff(step, axis=0)).max(axis=1)  # how much the rate changes at each setpoint
        assert change[k - 6 : k + 6].max() <= 2.0 * change[k - 12 : k - 6].max()  # across it as smoothly as before
        centre, _ = node.arm.racket(node.current.at(second.t_hit))
        assert np.linalg.norm(centre - face_centre(moved, NORMAL, RADIUS)) < 0.003  # meets the new hit point
    finally:
        node.close()


@pytest.mark.parametrize("kind", ["recover", "strike_taken_over_late_near_its_hit"])
def test_a_stroke_whose_fade_ends_at_its_hit_or_its_end_takes_over_without_crashing(cfg, now, kind):
    """A recovery (one segment: the fade from the running stroke's setpoints ends at its end), or a
    strike whose plan came back so late that its take-over is 20 ms before its hit (the fade would
    end at the hit): the fade must not be a quintic of zero length (numpy's LinAlgError)."""
    node = node_for(cfg)
    go = threading.Event()
    try:
        period = node.tick_period_s
        first = strike_intent(now)
        node.on_message(first, now)
        collect(node, now)
        k = 5 if kind == "recover" else 75
        for j in range(1, k):
            leased_tick(node, now + j * period)
        t = now + k * period
        if kind == "recover":
            second = recover_intent(intent_id=2)
            node.on_message(second, t)
        else:  # the same hit again, planned 0.1 s before it, collected 0.02 s before it
            second = replace(first, intent_id=2, seq=2)
            go = blocked_planner(node)
            node.on_message(second, t)
            while t < first.t_hit - 0.02 - period:
                leased_tick(node, t)
                t += period
            go.set()
        collect(node, t)
        for j in range(1, 10):
            leased_tick(node, t + j * period)
        assert not node.link.fault
        assert node.current.traj.cmd.intent_id == 2 and node.current.traj.cmd.kind == second.kind
        assert node.counters()["late_strokes"] == (kind != "recover")
    finally:
        go.set()
        node.close()


def test_a_late_cycle_samples_the_stroke_one_period_after_its_slot_not_after_the_moment_it_ran(cfg, now):
    """The loop says the cycle runs 1.5 ms after its slot (tick_late_s): the setpoint is the
    stroke's one period after the slot, so setpoints stay whole periods apart (app/arm/cycle.py)."""
    node = node_for(cfg)
    sent = record_setpoints(node)
    try:
        cmd = strike_intent(now)
        node.on_message(cmd, now)
        period = node.tick_period_s
        collect(node, now)
        for k in range(1, 20):
            leased_tick(node, now + k * period)
        node.tick_late_s = 0.0015
        leased_tick(node, now + 20 * period + 0.0015)
        plain = node.current.traj  # the planned stroke (no correction, nothing carried over)
        assert plain.cmd == cmd
        assert sent[-1] == pytest.approx(plain.at(now + 21 * period), abs=1e-5)
        assert np.max(np.abs(sent[-1] - plain.at(now + 21 * period + 0.0015))) > 1e-3  # not where it ran
    finally:
        node.close()


def test_arm_state_is_stamped_with_its_drive_sample_not_an_old_commands_capture(cfg, now):
    """Provenance: what arm.state reports is the drives' sample. A stroke's capture 6 s old (a pause
    in play) must not make every arm.state stale at its receivers (the fsm fell into 'arm silent')."""
    node = node_for(cfg)
    try:
        old = strike_intent(now, t_capture=now - 6.0)
        node.on_message(old, now)
        assert node.motion.wait_idle()
        states = [s for k in range(5) for s in leased_tick(node, now + k * node.tick_period_s)]
        edge = MeaningCheck(cfg.limits)
        assert all(s.t_capture == s.t and edge(s, now) is None for s in states)
        assert states[-1].command_t_capture == now - 6.0  # the command's own stays beside it
    finally:
        node.close()


@pytest.mark.parametrize("while_", ["at_rest", "mid_stroke"])
def test_an_intent_beyond_reach_is_refused_with_its_reason_and_never_becomes_a_setpoint(cfg, now, while_):
    """A hit 3 m from the shoulder (inside the room: the wire lets it in): the planner finds no
    racket pose; the refusal is named in arm.state and counted, and the setpoint stays the one in
    force (the waiting posture, or the stroke already playing)."""
    node = node_for(cfg)
    sent = record_setpoints(node)
    try:
        period = node.tick_period_s
        far = np.array(cfg.frames.shoulder.translation_m) + np.array([3.0, 0.0, 0.0])
        assert MeaningCheck(cfg.limits)(strike_intent(now, ball=far), now) is None  # a message the wire takes
        k = 0
        if while_ == "mid_stroke":
            node.on_message(strike_intent(now), now)
            collect(node, now)
            k = 10
            for j in range(1, k):
                leased_tick(node, now + j * period)
        in_force = node.current
        node.on_message(strike_intent(now + k * period, ball=far, intent_id=2), now + k * period)
        states = collect(node, now + k * period)
        for j in range(k + 1, k + 10):
            states += leased_tick(node, now + j * period)
        state = states[-1]
        assert state.intent_id == 2
        reason, _, detail = state.intent_refused.partition(": ")
        assert reason in ("out_of_reach", "joint_limits") and detail.startswith("racket pose missed by"), reason
        assert node.counters()[f"refused_{reason}"] == 1 and node.counters()["strokes"] == int(k > 0)
        assert node.next is None and node.current is in_force  # the stroke in force (or none) stays
        if in_force is None:
            assert state.stroke == "" and all(np.array_equal(q, node.hold) for q in sent)
        else:
            assert state.stroke == "strike" and node.current.traj.cmd.intent_id == 1
            ts = np.array([now + j * period - 0.0 + period for j in range(k + 10)])  # as each cycle's t_set
            assert np.array(sent) == pytest.approx(in_force.sample(ts), abs=1e-12)
    finally:
        node.close()


def test_an_intent_whose_hit_is_too_close_is_refused_at_once_as_too_late(cfg, now):
    node = node_for(cfg)
    try:
        node.on_message(strike_intent(now, ahead_s=0.03), now)
        assert node.counters()["refused_too_late"] == 1 and node.counters()["commands"] == 0  # never planned
        assert node.answered[0] == 1  # at once: before any cycle
        (state,) = node.on_tick(now)
        assert state.intent_id == 1 and state.intent_refused.startswith("too late"), state.intent_refused
        assert node.current is None and node.next is None and state.stroke == ""
    finally:
        node.close()


def test_a_plan_asked_for_before_a_stop_is_not_played_after_it(cfg, now):
    """The arm stops (a cycle sees it) while the motion thread plans an intent; the operator
    resets it; the plan comes back: it is dropped and counted (plans_after_stop), nothing moves."""
    node = node_for(cfg)
    sent = record_setpoints(node)
    go = blocked_planner(node)
    try:
        period = node.tick_period_s
        node.on_message(strike_intent(now), now)
        node.link.stop("a test stops the arm", INTERNAL, now)
        leased_tick(node, now)  # the cycle that sees the stop, the plan still under way
        reply, _ = node.on_control("reset", {}, now)
        assert reply["ok"] and not node.link.fault
        go.set()
        states = collect(node, now + period)
        enabled = 0  # cycles since the drives are enabled again
        for k in range(2, 400):
            if enabled >= 20:
                break
            states += leased_tick(node, now + k * period)
            enabled += node.link.mode == "enabled"
            time.sleep(period)  # the drives re-enable in their own (the wall's) time
        assert enabled >= 20  # the setpoints below did reach the drives
        counts = node.counters()
        assert counts["plans_after_stop"] == 1 and counts["strokes"] == 0
        assert node.current is None and node.next is None and states[-1].stroke == ""
        assert states[-1].intent_id == 0  # never answered as taken
        assert sent and all(np.array_equal(q, node.hold) for q in sent)  # nothing moves
    finally:
        go.set()
        node.close()


@pytest.mark.parametrize("reset", [False, True], ids=["collected_while_stopped", "reset_before_the_next_cycle"])
def test_a_plan_done_before_a_stop_is_dropped_by_the_first_cycle_after_it(cfg, now, reset):
    node = node_for(cfg)
    sent = record_setpoints(node)
    try:
        period = node.tick_period_s
        node.on_message(strike_intent(now), now)
        assert node.motion.wait_idle()  # the plan is done, not yet collected
        node.link.stop("a test stops the arm", INTERNAL, now)
        if reset:
            node.on_control("reset", {}, now)
        for k in range(60):
            leased_tick(node, now + k * period)
        counts = node.counters()
        assert node.current is None and node.next is None
        assert all(np.array_equal(q, node.hold) for q in sent)  # nothing moves
        assert counts.get("plans_after_stop") == 1 and counts["strokes"] == 0
    finally:
        node.close()
