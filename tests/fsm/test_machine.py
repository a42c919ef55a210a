"""The state machine's rules, driven by hand-made predictions, plan replies and arm states; the
arm's side of the intents is the arm's own planner (app/arm/motion.py), answering at each tick."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.motion import StartState, plan_intent, reach
from ttbot.arm.strike import Strike, face_centre
from ttbot.bus.meaning import MeaningCheck
from ttbot.bus.messages import ArmCommand, ArmLease, ArmState, BallPrediction, FsmState, PlanReply, PlanRequest
from ttbot.config import config_dir
from ttbot.errors import PlanningRefusal
from ttbot.fsm.machine import RobotFsm
from ttbot.physics.model import BallState
from ttbot.strategy.planner import Plan, Planner

T0 = 1000.0
V_IN = (0.3, -4.5, 1.2)
P_HIT = (0.36, -1.2, 0.34)
FAR = (1.5, -1.2, 0.34)  # out of the arm's reach
ENABLED = ("OPERATION ENABLED",) * 7


@pytest.fixture(scope="module")
def arm(cfg):
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


class ArmDouble:
    """The arm's answers to intents, from the arm's own motion planner (no servo, no drives):
    each intent is planned from the stroke in force at once; arm.state reports the answer."""

    def __init__(self, cfg, arm: ArmModel, servo_on: bool = True) -> None:
        self.cfg, self.arm = cfg, arm
        self.reach = reach(cfg.motion, replace(cfg.servo_correction, enabled=servo_on))
        self.stroke: tuple[ArmCommand, Strike] | None = None
        self.answered = (0, "")
        self.q = arm.q_wait.copy()

    def take(self, intent: ArmCommand, now: float) -> None:
        t0 = now + self.cfg.motion.lead_s
        if self.stroke is not None and t0 < self.stroke[1].t_end:
            cmd, strike = self.stroke
            moving = cmd.kind == "strike" and t0 < strike.t_hit
            start = StartState(t0, strike.at(t0), strike.at(t0, 1), strike.at(t0, 2), moving, strike.q_hit)
        else:
            start = StartState(t0, self.q, np.zeros(7), np.zeros(7), False)
        try:
            self.stroke = (
                intent,
                plan_intent(self.arm, self.cfg.motion, intent, start, self.cfg.physics.ball.radius_m),
            )
            self.answered = (intent.intent_id, "")
        except PlanningRefusal as refusal:
            self.answered = (intent.intent_id, f"{refusal.reason}: {refusal.detail}")

    def state(self, now: float) -> ArmState:
        kind, t_hit, t_end = "", 0.0, 0.0
        if self.stroke is not None:
            cmd, strike = self.stroke
            self.q = strike.at(min(now, strike.t_end))
            if now < strike.t_end:
                kind, t_end, t_hit = cmd.kind, strike.t_end, strike.t_hit if cmd.kind == "strike" else 0.0
        return ArmState(
            t=now, q=tuple(self.q), dq=(0.0,) * 7, drive_states=ENABLED, intent_id=self.answered[0],
            intent_refused=self.answered[1], stroke=kind, stroke_t_hit=t_hit, stroke_t_end=t_end,
            reach_m=self.reach[0], reach_s=self.reach[1], t_capture=now,
        )  # fmt: skip


class FedFsm(RobotFsm):
    """The state machine with the arm double taking its intents and reporting at each tick (the
    arm reports at 250 Hz; the fsm reads its newest state at its tick)."""

    def __init__(self, cfg, arm: ArmModel, servo_on: bool = True) -> None:
        super().__init__(cfg.fsm, "cooperative", arm.q_wait)
        self.double = ArmDouble(cfg, arm, servo_on)

    def _fed(self, out: list, now: float) -> list:
        for m in out:
            if isinstance(m, ArmCommand):
                self.double.take(m, now)
        return out

    def on_prediction(self, pred, now):
        return self._fed(super().on_prediction(pred, now), now)

    def on_plan(self, reply, now):
        return self._fed(super().on_plan(reply, now), now)

    def on_arm_state(self, st, now):
        return self._fed(super().on_arm_state(st, now), now)

    def tick(self, now: float) -> list:
        return self.on_arm_state(self.double.state(now), now) + self._fed(super().tick(now), now)


@pytest.fixture
def fsm(cfg, arm):
    out = FedFsm(cfg, arm)
    out.tick(T0 - 0.5)  # the arm has reported: at rest in the waiting posture
    return out


@pytest.fixture
def bare(cfg, arm):
    """The state machine with nothing from the arm unless a test sends it."""
    return RobotFsm(cfg.fsm, "cooperative", arm.q_wait)


def prediction(t: float, t_hit: float, ball_id: int = 1, p_hit=P_HIT) -> BallPrediction:
    return BallPrediction(
        t=t,
        ball_id=ball_id,
        t_hit=t_hit,
        p_hit=p_hit,
        v_in=V_IN,
        w_in=(0.0, 0.0, 0.0),
        covariance=(0.0,) * 36,
        t_capture=t,
    )


def reply_for(cfg, request: PlanRequest) -> PlanReply:
    pred = request.prediction
    plan = Planner(cfg.strategy, cfg.physics, cfg.frames.landing).plan(
        BallState(pred.t_hit, np.array(pred.p_hit), np.array(pred.v_in), np.zeros(3)), cfg.mode
    )
    assert isinstance(plan, Plan)
    return PlanReply(
        request_id=request.request_id,
        ok=True,
        cid=plan.cid,
        racket_normal=tuple(plan.racket.normal),
        racket_velocity=tuple(plan.racket.velocity),
        t_hit=pred.t_hit,
        p_hit=pred.p_hit,
        t_capture=request.t_capture,
    )


def transitions(out) -> list[FsmState]:
    return [m for m in out if isinstance(m, FsmState)]


def states(out) -> list[str]:
    return [m.state for m in transitions(out)]


def intents(out) -> list[ArmCommand]:
    return [m for m in out if isinstance(m, ArmCommand)]


def striking(cfg, fsm, t_hit: float, p_hit=P_HIT):
    """The fsm striking at a ball crossing at p_hit at t_hit: the request and the stroke's intent."""
    fsm.on_prediction(prediction(T0, t_hit, p_hit=p_hit), T0)
    now = t_hit - cfg.fsm.plan_lead_s + 0.001
    (request,) = [m for m in fsm.on_prediction(prediction(now, t_hit, p_hit=p_hit), now) if isinstance(m, PlanRequest)]
    (cmd,) = intents(fsm.on_plan(reply_for(cfg, request), now + 0.01))
    return request, cmd


def test_a_ball_is_tracked_planned_struck_and_the_arm_recovers(cfg, fsm, arm):
    t_hit = T0 + 0.6
    assert states(fsm.on_prediction(prediction(T0, t_hit), T0)) == ["tracking"]
    now = t_hit - cfg.fsm.plan_lead_s + 0.001
    out = fsm.on_prediction(prediction(now, t_hit), now)
    (request,) = [m for m in out if isinstance(m, PlanRequest)]
    reply = reply_for(cfg, request)
    out = fsm.on_plan(reply, now + 0.02)
    assert states(out) == ["striking"]
    (cmd,) = intents(out)  # what the strategy decided, not a trajectory
    assert (cmd.kind, cmd.cause, cmd.plan_id, cmd.t_hit, cmd.p_hit) == (
        "strike",
        "plan",
        request.request_id,
        t_hit,
        P_HIT,
    )
    assert (cmd.racket_normal, cmd.racket_velocity) == (reply.racket_normal, reply.racket_velocity)
    _, strike = fsm.double.stroke  # the arm's own planner meets the ball with it
    centre, _ = arm.racket(strike.q_hit)
    assert np.linalg.norm(centre - face_centre(np.array(P_HIT), np.array(cmd.racket_normal), 0.02)) < 1e-3
    assert fsm.tick(now + 0.04) and fsm.pending is None and fsm.ball.in_force == cmd  # the arm took it
    assert states(fsm.tick(t_hit + 0.001)) == ["recovery"]
    assert states(fsm.tick(strike.t_end - 0.01)) == []  # the arm still reports its follow-through and recovery
    assert states(fsm.tick(strike.t_end + 0.001)) == ["waiting"]
    assert np.allclose(fsm.double.q, arm.q_wait, atol=1e-6)


def test_a_refusal_lets_the_ball_go_with_its_reason(cfg, fsm):
    t_hit = T0 + 0.5
    fsm.on_prediction(prediction(T0, t_hit), T0)
    out = fsm.on_prediction(prediction(T0 + 0.1, t_hit), T0 + 0.1)
    (request,) = [m for m in out if isinstance(m, PlanRequest)]
    out = fsm.on_plan(PlanReply(request_id=request.request_id, ok=False, reason="net: cannot clear the net"), T0 + 0.12)
    (transition,) = [m for m in out if isinstance(m, FsmState)]
    assert transition.state == "waiting" and "net" in transition.reason


def test_a_stroke_not_feasible_from_an_early_prediction_is_planned_again_from_a_newer_one(cfg, fsm):
    t_hit = T0 + 0.5  # the early prediction puts the ball out of the arm's reach
    fsm.on_prediction(prediction(T0, t_hit, p_hit=FAR), T0)
    now = t_hit - cfg.fsm.plan_lead_s + 0.001
    (request,) = [m for m in fsm.on_prediction(prediction(now, t_hit, p_hit=FAR), now) if isinstance(m, PlanRequest)]
    reply = replace(reply_for(cfg, replace(request, prediction=prediction(now, t_hit))), p_hit=FAR)
    assert states(fsm.on_plan(reply, now + 0.01)) == ["striking"]  # the intent went to the arm
    (retrying,) = transitions(fsm.tick(now + 0.02))  # the arm's answer, read at the tick
    assert (
        fsm.state == "tracking"
        and "refused by the arm: " in retrying.reason
        and "racket pose missed" in retrying.reason
    )
    assert "retrying" in retrying.reason and retrying.plan_id == request.request_id
    soon = now + 0.02 + cfg.fsm.retry_s / 2
    assert not [m for m in fsm.on_prediction(prediction(soon, t_hit), soon) if isinstance(m, PlanRequest)]
    later = now + 0.02 + cfg.fsm.retry_s + 0.001
    (request,) = [m for m in fsm.on_prediction(prediction(later, t_hit), later) if isinstance(m, PlanRequest)]
    assert states(fsm.on_plan(reply_for(cfg, request), later + 0.01)) == ["striking"]
    assert states(fsm.tick(later + 0.02)) == [] and fsm.ball.in_force is not None
    assert fsm.counters["retries"] == 1


def test_a_stroke_not_feasible_with_no_time_left_for_another_lets_the_ball_go(cfg, fsm):
    t_hit = T0 + 0.5
    now = t_hit - cfg.fsm.min_stroke_s - cfg.fsm.retry_s / 2
    (request,) = [m for m in fsm.on_prediction(prediction(now, t_hit, p_hit=FAR), now) if isinstance(m, PlanRequest)]
    fsm.on_plan(replace(reply_for(cfg, replace(request, prediction=prediction(now, t_hit))), p_hit=FAR), now)
    (gone,) = transitions(fsm.tick(now + 0.005))
    assert gone.state == "waiting" and "refused by the arm" in gone.reason and fsm.ball is None


def test_a_refined_plan_that_comes_inside_the_freeze_does_not_change_the_stroke(cfg, fsm):
    t_hit = T0 + 0.6
    _, cmd = striking(cfg, fsm, t_hit)
    now = t_hit - cfg.fsm.replan_lead_s + 0.001
    (refine,) = [m for m in fsm.on_prediction(prediction(now, t_hit), now) if isinstance(m, PlanRequest)]
    late = t_hit - cfg.fsm.freeze_s + 0.001  # the answer comes after the freeze began
    assert intents(fsm.on_plan(reply_for(cfg, refine), late)) == []
    assert fsm.ball.stroke == cmd and fsm.counters["late_refinements"] == 1


def test_a_refined_plan_is_sent_as_a_new_intent_with_its_own_plan(cfg, fsm):
    t_hit = T0 + 0.6
    _, first = striking(cfg, fsm, t_hit)
    now = t_hit - cfg.fsm.replan_lead_s + 0.001
    (refine,) = [m for m in fsm.on_prediction(prediction(now, t_hit), now) if isinstance(m, PlanRequest)]
    (cmd,) = intents(fsm.on_plan(reply_for(cfg, refine), now + 0.01))
    assert cmd.cause == "plan" and cmd.plan_id == refine.request_id != first.plan_id
    assert cmd.intent_id > first.intent_id


def test_a_stroke_names_the_plan_it_carries_and_keeps_it_when_a_refined_stroke_is_refused(cfg, fsm):
    t_hit = T0 + 0.6
    request, cmd = striking(cfg, fsm, t_hit)
    assert cmd.plan_id == request.request_id > 0
    fsm.tick(t_hit - 0.3)  # the arm took the stroke
    now = t_hit - cfg.fsm.replan_lead_s + 0.001
    (refine,) = [m for m in fsm.on_prediction(prediction(now, t_hit), now) if isinstance(m, PlanRequest)]
    unreachable = replace(reply_for(cfg, refine), p_hit=FAR)
    (_refined,) = intents(fsm.on_plan(unreachable, now + 0.01))
    (said,) = transitions(fsm.tick(now + 0.015))  # the arm refused it: the reason, recorded
    assert said.state == said.previous == "striking" and said.plan_id == refine.request_id
    assert said.refused_plan_id == refine.request_id  # no stroke carries it: the strategy must not learn it
    assert said.reason.startswith("new stroke refused by the arm: ") and said.reason.endswith(
        "the stroke in force stays"
    )
    assert fsm.counters["refinements_not_feasible"] == 1 and fsm.ball.in_force == cmd
    moved = (P_HIT[0], P_HIT[1], P_HIT[2] + 0.08)  # beyond the arm's reach: a new intent
    (corrected,) = intents(fsm.on_prediction(prediction(now + 0.02, t_hit, p_hit=moved), now + 0.02))
    assert corrected.cause == "correction" and corrected.plan_id == request.request_id  # still the first plan's
    assert corrected.racket_velocity == cmd.racket_velocity and corrected.p_hit == moved


def test_a_refused_correction_leaves_its_plan_carried(cfg, fsm):
    """A correction carries the plan in force: its refusal leaves that plan the stroke's, so
    fsm.state names no refused plan."""
    t_hit = T0 + 0.6
    request, cmd = striking(cfg, fsm, t_hit)
    fsm.tick(t_hit - 0.3)  # the arm took the stroke
    now = t_hit - 0.25
    (corrected,) = intents(fsm.on_prediction(prediction(now, t_hit, p_hit=FAR), now))
    assert corrected.cause == "correction" and corrected.plan_id == request.request_id
    (said,) = transitions(fsm.tick(now + 0.005))
    assert said.reason.startswith("new stroke refused by the arm: ") and said.plan_id == request.request_id
    assert said.refused_plan_id == 0 and fsm.counters["corrections_not_feasible"] == 1 and fsm.ball.in_force == cmd


@pytest.mark.parametrize(
    ("dz", "servo_on", "new_stroke"), [(0.02, True, False), (0.02, False, True), (0.07, True, True)]
)
def test_the_fsm_leaves_changes_within_the_reach_the_arm_publishes_to_it(cfg, arm, dz, servo_on, new_stroke):
    """With the servo correcting the stroke in force itself, a new stroke for a hit point moved
    within its reach would only take over from the corrected setpoints late in the flight. The
    reach is the arm's (arm.state reach_m): the fsm has no copy of it."""
    assert cfg.servo_correction.max_move_m < 0.07  # the 7 cm change is beyond the servo's reach
    fsm = FedFsm(cfg, arm, servo_on)
    fsm.tick(T0 - 0.5)
    t_hit = T0 + 0.6
    striking(cfg, fsm, t_hit)
    now = t_hit - 0.3
    fsm.tick(now - 0.01)
    out = fsm.on_prediction(prediction(now, t_hit, p_hit=(P_HIT[0], P_HIT[1], P_HIT[2] + dz)), now)
    assert bool(intents(out)) == new_stroke
    assert fsm.arm_state.reach_m == (cfg.servo_correction.max_move_m if servo_on else cfg.motion.restroke_min_m)


def test_a_lost_ball_and_an_unanswered_plan_time_out(cfg, fsm):
    fsm.on_prediction(prediction(T0, T0 + 0.9), T0)
    (lost,) = transitions(fsm.tick(T0 + cfg.fsm.lost_timeout_s + 0.01))
    assert lost.state == "waiting" and "lost" in lost.reason
    t_hit = T0 + 2.0 + 0.4
    fsm.on_prediction(prediction(T0 + 2.0, t_hit), T0 + 2.0)
    assert fsm.ball.request_id
    (late,) = transitions(fsm.tick(T0 + 2.0 + cfg.fsm.plan_timeout_s + 0.001))
    assert late.state == "waiting" and "no plan" in late.reason


def test_a_ball_too_close_to_the_hit_is_not_played(cfg, fsm):
    assert fsm.on_prediction(prediction(T0, T0 + cfg.fsm.min_stroke_s / 2), T0) == []
    assert fsm.state == "waiting" and fsm.counters["too_late"] == 1


def test_an_arm_fault_stops_play_until_the_arm_is_healthy(cfg, bare, arm):
    st = ArmState(t=T0, q=tuple(arm.q_wait), dq=(0.0,) * 7, drive_states=("FAULT",) * 7, fault="node 3: EMCY 0x7300")
    bare.on_prediction(prediction(T0, T0 + 0.8), T0)
    (fault,) = [m for m in bare.on_arm_state(st, T0 + 0.01) if isinstance(m, FsmState)]
    assert fault.state == "fault" and "EMCY" in fault.reason
    assert bare.on_prediction(prediction(T0 + 0.02, T0 + 0.8, ball_id=2), T0 + 0.02) == []  # no play while faulted
    healthy = ArmState(t=T0 + 1, q=tuple(arm.q_wait), dq=(0.0,) * 7, drive_states=ENABLED)
    assert "recovery" in states(bare.on_arm_state(healthy, T0 + 1.0))


def test_after_an_arm_fault_mid_stroke_the_arm_is_asked_to_recover_and_no_old_intent_is_awaited(cfg, fsm, arm):
    t_hit = T0 + 0.6
    _, cmd = striking(cfg, fsm, t_hit)
    t_fault = t_hit - 0.01
    q_stop = fsm.double.stroke[1].at(t_fault)  # the quick stop held the arm here, at the stroke's fastest
    faulted = ArmState(t=t_fault, q=tuple(q_stop), dq=(0.0,) * 7, drive_states=("FAULT",) * 7, fault="node 2: EMCY")
    assert states(fsm.on_arm_state(faulted, t_fault)) == ["fault"]
    assert fsm.pending is None and fsm.sent == {} and fsm.ball is None
    t_ok = t_fault + 2.0
    healthy = ArmState(t=t_ok, q=tuple(q_stop), dq=(0.0,) * 7, drive_states=ENABLED, intent_id=cmd.intent_id)
    out = RobotFsm.on_arm_state(fsm, healthy, t_ok)
    (recover,) = intents(out)
    assert states(out) == ["recovery"] and recover.kind == "recover" and recover.intent_id > cmd.intent_id
    # the arm plans the recovery from where it stands: the arm's planner brings it to the waiting posture
    back = plan_intent(arm, cfg.motion, recover, StartState(t_ok, q_stop, np.zeros(7), np.zeros(7), False), 0.02)
    assert back.at(t_ok) == pytest.approx(q_stop, abs=1e-9) and back.at(back.t_end) == pytest.approx(arm.q_wait)


def test_a_second_ball_does_not_disturb_the_one_being_played(cfg, fsm):
    fsm.on_prediction(prediction(T0, T0 + 0.9, ball_id=1), T0)
    assert fsm.on_prediction(prediction(T0 + 0.01, T0 + 0.7, ball_id=2), T0 + 0.01) == []
    assert fsm.counters["other_ball"] == 1 and fsm.ball.ball_id == 1


@pytest.mark.parametrize("tick_s", [0.02, 0.01, 0.005])
def test_the_fsm_renews_the_arms_lease_at_its_period_though_its_ticks_come_late(cfg, arm, tick_s):
    fsm = RobotFsm(replace(cfg.fsm, tick_period_s=tick_s), "cooperative", arm.q_wait)
    late = np.random.default_rng(0).uniform(0.0, 0.3 * tick_s, 200)  # each tick up to 30 % of a period late
    times = [T0 + k * tick_s + d for k, d in enumerate(late)]
    # no arm states come: the fsm goes to fault, and leases all the same
    leases = [m.t for t in times for m in fsm.tick(t) if isinstance(m, ArmLease)]
    period = max(cfg.fsm.lease_period_s, tick_s)
    assert len(leases) == pytest.approx((times[-1] - times[0]) / period, abs=2)
    assert max(np.diff(leases)) < period + tick_s  # a lease is never a tick late


def test_without_arm_states_the_fsm_goes_to_fault_and_does_not_play(cfg, bare, arm):
    bare.tick(T0)
    (fault,) = transitions(bare.tick(T0 + cfg.fsm.arm_timeout_s + 0.01))
    assert fault.state == "fault" and "arm silent" in fault.reason
    assert bare.on_prediction(prediction(T0 + 0.2, T0 + 0.9), T0 + 0.2) == []  # no strike with the arm gone
    healthy = ArmState(t=T0 + 1, q=tuple(arm.q_wait), dq=(0.0,) * 7, drive_states=ENABLED)
    assert states(bare.on_arm_state(healthy, T0 + 1.0)) == ["recovery"]


def test_at_start_up_an_arm_away_from_the_waiting_posture_is_asked_to_recover_once(cfg, bare, arm):
    away = ArmState(t=T0, q=tuple(arm.q_wait + 0.2), dq=(0.0,) * 7, drive_states=ENABLED)
    (recover,) = intents(bare.on_arm_state(away, T0))
    assert recover.kind == "recover"
    assert intents(bare.on_arm_state(replace(away, t=T0 + 0.004), T0 + 0.004)) == []  # answered first
    refused = replace(away, t=T0 + 0.008, intent_id=recover.intent_id, intent_refused="recovery_limits: ...")
    out = bare.on_arm_state(refused, T0 + 0.008)  # refused (counted): asked again
    assert bare.counters["recoveries_refused"] == 1 and [m.kind for m in intents(out)] == ["recover"]


def test_arm_states_that_stop_mid_stroke_let_the_ball_go_into_fault(cfg, fsm, arm):
    t_hit = T0 + 0.6
    fsm.tick(T0)  # the arm reports, then falls silent
    fsm.on_prediction(prediction(T0, t_hit), T0)
    now = t_hit - cfg.fsm.plan_lead_s + 0.001
    (request,) = [m for m in fsm.on_prediction(prediction(now, t_hit), now) if isinstance(m, PlanRequest)]
    fsm.on_plan(reply_for(cfg, request), now + 0.02)
    assert fsm.state == "striking"
    (fault,) = transitions(RobotFsm.tick(fsm, now + 0.02 + cfg.fsm.arm_timeout_s + 0.1))
    assert fault.state == "fault" and fsm.ball is None and fsm.counters["arm_lost"] == 1


def test_a_failure_of_the_fsms_own_logic_lets_the_ball_go_and_recovers_the_arm(cfg, fsm):
    fsm.on_prediction(prediction(T0, T0 + 0.9), T0)
    out = fsm.on_failure("plan reply", np.linalg.LinAlgError("SVD did not converge"), T0 + 0.01)
    (moved,) = transitions(out)
    assert moved.state == "recovery" and "LinAlgError" in moved.reason
    assert [m.kind for m in intents(out)] == ["recover"]
    assert fsm.ball is None and fsm.counters["logic_errors"] == 1


def test_each_output_carries_its_own_inputs_capture_time_and_plan_and_passes_the_edge_after_a_pause(cfg, fsm):
    """Every output of a call carries the capture time (and plan id) of that call's input, never
    another input's; a tick's derive from no capture (0): after a pause in play longer than the
    receivers' max_age_s, a stamp kept from the last ball would make every lease stale."""
    edge = MeaningCheck(cfg.limits)
    t_hit = T0 + 0.6
    fsm.on_prediction(prediction(T0, t_hit), T0)
    now = t_hit - cfg.fsm.plan_lead_s + 0.001
    (request,) = [m for m in fsm.on_prediction(prediction(now, t_hit), now) if isinstance(m, PlanRequest)]
    assert request.t_capture == now  # the prediction it answers
    reply = replace(reply_for(cfg, request), t_capture=now - 0.003)  # the plan's own stamp, not the fsm's newest
    fsm.on_prediction(prediction(now + 0.001, t_hit), now + 0.001)  # a newer input came in between
    out = fsm.on_plan(reply, now + 0.02)
    assert {m.t_capture for m in out} == {now - 0.003}
    (cmd,) = intents(out)
    (strike,) = transitions(out)
    assert cmd.plan_id == strike.plan_id == request.request_id and cmd.plan_t_capture == now - 0.003
    # a correction: the prediction's capture, the plan's id and plan capture kept
    moved = prediction(now + 0.05, t_hit, p_hit=(P_HIT[0], P_HIT[1], P_HIT[2] + 0.08))
    (corrected,) = intents(fsm.on_prediction(replace(moved, t_capture=now + 0.049), now + 0.05))
    assert (corrected.t_capture, corrected.plan_id, corrected.plan_t_capture) == (now + 0.049, cmd.plan_id, now - 0.003)
    # an arm state's outputs carry its own capture (the drives' sample)
    fault = replace(fsm.double.state(now + 0.06), fault="node 1: EMCY", t_capture=now + 0.058)
    assert {m.t_capture for m in RobotFsm.on_arm_state(fsm, fault, now + 0.06)} == {now + 0.058}
    later = T0 + 2 * cfg.limits.max_age_s
    out = [m for k in range(200) for m in RobotFsm.tick(fsm, later + k * cfg.fsm.tick_period_s)]
    assert any(isinstance(m, ArmLease) for m in out)
    assert {m.t_capture for m in out} == {0.0}
    assert all(edge(m, later + 4.0) is None for m in out)
