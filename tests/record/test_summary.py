"""The session summary from a recording's messages: returns, landing errors, latency by cause."""

from __future__ import annotations

from dataclasses import replace

import pytest

from ttbot.bus.messages import ArmCommand, ArmState, BallObservation, BallPrediction, Heartbeat, PlanReply, SimEvent
from ttbot.record.summary import summarise


def event(t: float, kind: str, **kw) -> SimEvent:
    return SimEvent(t=t, kind=kind, rally=1, returns=kw.pop("returns", 0), ball_id=1, **kw)


def command(seq: int, cause: str) -> ArmCommand:
    """The fsm's strike intent number seq (the arm plans its stroke)."""
    return ArmCommand(seq=seq, kind="strike", cause=cause, intent_id=seq, t_hit=1.0)


def arm(seq: int, t_capture: float, applied: float, corrected: tuple[float, float] = (0.0, 0.0)) -> ArmState:
    return ArmState(
        t=applied, q=(0.0,) * 7, dq=(0.0,) * 7, drive_states=("x",) * 7,
        command_seq=seq, command_t_capture=t_capture, command_applied_t=applied,
        correction_t_capture=corrected[0], correction_applied_t=corrected[1],
    )  # fmt: skip


def test_a_session_gives_its_return_rate_landing_error_and_latency_by_cause():
    messages = [
        event(0.1, "incoming"),
        PlanReply(request_id=1, ok=True, p_target=(0.0, 0.8, 0.02), t_hit=1.0),
        command(1, "plan"),
        arm(1, t_capture=0.40, applied=0.43),
        arm(1, t_capture=0.40, applied=0.43),  # the same command in force: counted once
        arm(2, t_capture=0.60, applied=0.605),  # the recorder may get the arm's state before the command
        command(2, "correction"),
        BallObservation(t=0.70, p=(0.0, 0.0, 0.3), cameras=("ca", "cb"), residual_px=0.1, t_capture=0.70, t_sent=0.703),
        BallPrediction(
            t=0.70,
            ball_id=1,
            t_hit=1.0,
            p_hit=(0.3, -1.2, 0.3),
            v_in=(0.0, -5.0, 0.0),
            w_in=(0.0,) * 3,
            covariance=(0.0,) * 36,
            t_capture=0.70,
            t_sent=0.704,
        ),
        arm(2, t_capture=0.60, applied=0.605, corrected=(0.70, 0.708)),  # the servo moved the stroke itself
        arm(2, t_capture=0.60, applied=0.605, corrected=(0.70, 0.708)),  # counted once
        arm(2, t_capture=0.60, applied=0.605, corrected=(0.71, 0.716)),
        event(1.0, "robot_hit"),
        event(1.6, "landed", p=(0.3, 0.8, 0.02), on_opponent_half=True),
        event(2.0, "incoming"),
        event(2.9, "robot_miss", detail="the ball passed the robot"),
        event(3.2, "rally_end", returns=1),
    ]
    s = summarise(messages).as_dict()
    assert s["incoming"] == 2 and s["returned"] == 1 and s["return_rate"] == 0.5
    assert s["landing_error_mean"] == pytest.approx(0.3)
    assert s["points_lost"] == 1 and s["misses"] == {"the ball passed the robot": 1} and s["longest_rally"] == 1
    assert s["latency_ms"]["n"] == 4
    by = s["latency_ms_by_cause"]
    assert by["plan"]["p50"] == pytest.approx(30.0) and by["correction"]["p50"] == pytest.approx(5.0)
    assert by["servo_correction"]["n"] == 2 and by["servo_correction"]["p50"] == pytest.approx(7.0)
    stages = s["servo_correction_stages_ms"]  # only the correction whose observation and prediction are recorded
    assert stages["capture"]["n"] == 1 and stages["capture"]["p50"] == pytest.approx(3.0)
    assert stages["tracker"]["p50"] == pytest.approx(1.0) and stages["arm"]["p50"] == pytest.approx(4.0)


def test_a_host_behind_the_clock_shows_in_skipped_frames_and_stale_arm_states():
    beat = Heartbeat(service="capture", t=1.0, state="running", counters={"received": 200, "superseded": 50})
    later = Heartbeat(service="capture", t=1.5, state="running", counters={"received": 400, "superseded": 120})
    states = [ArmState(t=t, q=(0.0,) * 7, dq=(0.0,) * 7, drive_states=("x",) * 7) for t in (0.004, 0.008, 0.008, 0.016)]
    other = Heartbeat(service="tracker", t=1.6, state="running", counters={"received": 9})
    s = summarise([beat, *states, later, other]).as_dict()
    assert s["behind_clock"]["camera_frames_skipped"] == pytest.approx(0.3)  # the capture's last heartbeat
    assert s["behind_clock"]["stale_arm_states"] == pytest.approx(0.25)  # one state repeats the last sample
    assert summarise([]).as_dict()["behind_clock"] == {"camera_frames_skipped": 0.0, "stale_arm_states": 0.0}


def test_the_servo_silent_for_more_than_five_periods_is_counted_with_the_hits_it_spans():
    def state(t_sent: float) -> ArmState:
        return ArmState(t=t_sent, q=(0.0,) * 7, dq=(0.0,) * 7, drive_states=("x",) * 7, t_sent=t_sent)

    sent = [0.004 * k for k in range(1, 50)] + [0.25, 0.254, 0.258, 0.4, 0.404]  # 54 ms and 142 ms gaps
    messages = [state(t) for t in sent[:51]] + [event(0.23, "robot_hit")] + [state(t) for t in sent[51:]]
    messages.append(event(0.47, "robot_hit"))  # 66 ms after the second silence ended: not played through it
    silent = summarise(messages).as_dict()["servo_silent"]
    assert silent["count"] == 2 and silent["longest_ms"] == pytest.approx(142.0) and silent["at_hits"] == 1
    quiet = summarise([state(t) for t in sent[:49]]).as_dict()["servo_silent"]
    assert quiet == {"count": 0, "longest_ms": 0.0, "at_hits": 0}


def test_the_landing_error_is_to_the_target_of_the_plan_the_stroke_carried():
    """The refined plan (2) was not played: its stroke was not feasible, the first plan's stroke
    hit the ball; its landing is measured against plan 1's target."""
    played = ArmCommand(seq=1, kind="strike", cause="plan", intent_id=1, t_hit=1.0, plan_id=1)
    messages = [
        event(0.1, "incoming"),
        PlanReply(request_id=1, ok=True, p_target=(0.0, 0.8, 0.0), t_hit=1.0),
        played,
        PlanReply(request_id=2, ok=True, p_target=(0.4, 1.0, 0.0), t_hit=1.0),
        event(1.0, "robot_hit"),
        event(1.6, "landed", p=(0.0, 0.9, 0.02), on_opponent_half=True),
    ]
    assert summarise(messages).as_dict()["landing_error_mean"] == pytest.approx(0.1)
    older = [m for m in messages if m is not played]  # a recording without plan ids: the last plan
    assert summarise(older).as_dict()["landing_error_mean"] == pytest.approx(0.412, abs=1e-3)


def test_a_plan_id_planned_anew_is_not_the_one_a_stroke_carried_before():
    """A restarted fsm numbers its plans from 1 again: its refined plan 2, never played, is not the
    plan 2 a stroke carried before the restart; the return is measured against plan 1."""
    messages = [
        PlanReply(request_id=2, ok=True, p_target=(0.0, 0.5, 0.0), t_hit=1.0),
        replace(command(1, "plan"), plan_id=2),
        event(1.0, "robot_hit"),
        event(1.5, "landed", p=(0.0, 0.5, 0.0), on_opponent_half=True),
        PlanReply(request_id=1, ok=True, p_target=(0.1, 0.8, 0.0), t_hit=5.0),
        replace(command(2, "plan"), plan_id=1, t_hit=5.0),
        PlanReply(request_id=2, ok=True, p_target=(-0.3, 0.8, 0.0), t_hit=5.0),  # refused by the fsm
        event(5.0, "robot_hit"),
        event(5.5, "landed", p=(0.1, 0.9, 0.0), on_opponent_half=True),
    ]
    assert summarise(messages).landing_errors_m == pytest.approx([0.0, 0.1])


def test_a_stroke_recorded_before_the_plan_it_carries_is_that_plans():
    """Two publishers, read in turn: the recorder may write the fsm's command before the reply it
    answers (a fifth of the returns of a 1000-return rally had no landing error so)."""
    messages = [
        PlanReply(request_id=1, ok=True, p_target=(0.0, 0.8, 0.0), t_hit=1.0),
        replace(command(1, "plan"), plan_id=1),
        event(1.0, "robot_hit"),
        event(1.5, "landed", p=(0.0, 0.9, 0.0), on_opponent_half=True),
        replace(command(2, "plan"), plan_id=2, t_hit=2.5),
        PlanReply(request_id=2, ok=True, p_target=(0.2, 0.8, 0.0), t_hit=2.5),
        event(2.5, "robot_hit"),
        event(3.0, "landed", p=(0.2, 1.0, 0.0), on_opponent_half=True),
    ]
    assert summarise(messages).landing_errors_m == pytest.approx([0.1, 0.2])


def test_a_long_session_compares_its_first_and_last_hundred_returns():
    messages = [PlanReply(request_id=1, ok=True, p_target=(0.0, 0.8, 0.0), t_hit=0.5)]
    for k in range(250):
        error = 0.03 if k < 100 else 0.01
        messages += [event(k + 1.0, "robot_hit"), event(k + 1.5, "landed", p=(error, 0.8, 0.0), on_opponent_half=True)]
    assert summarise(messages).as_dict()["landing_error_first_last"] == pytest.approx([0.03, 0.01])
    assert summarise(messages[:300]).as_dict()["landing_error_first_last"] is None  # 149 returns: not long


def test_the_strike_intents_sent_for_each_ball_are_counted_and_a_recovery_is_not():
    """Ball 5 took a plan and two corrections, ball 6 a plan, ball 7 a plan and a correction; the
    recovery after ball 6 (a ball id on it or not) and the strike sent for no ball are not strokes."""

    def intent(seq: int, kind: str, cause: str, ball_id: int) -> ArmCommand:
        return replace(command(seq, cause), kind=kind, ball_id=ball_id, t_hit=0.0 if kind == "recover" else 1.0)

    messages = [
        intent(1, "strike", "plan", 5),
        intent(2, "strike", "correction", 5),
        intent(3, "strike", "correction", 5),
        intent(4, "strike", "plan", 6),
        intent(5, "recover", "recovery", 6),
        intent(6, "recover", "recovery", 0),
        intent(7, "strike", "plan", 7),
        intent(8, "strike", "correction", 7),
        intent(9, "strike", "plan", 0),
    ]
    s = summarise(messages)
    assert s.strokes == {5: 3, 6: 1, 7: 2}
    assert s.as_dict()["strokes_per_ball"] == {"median": 2.0, "max": 3, "balls": 3}
    assert summarise([]).as_dict()["strokes_per_ball"] == {"median": None, "max": None, "balls": 0}
