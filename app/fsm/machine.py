"""The robot's state machine: waiting, tracking, striking, recovery, and fault.

Pure: every input is a call with the current time, every output a list of messages (plan
requests, strike intents, fsm.state transitions) for the service shell to send. The states and
transitions are a table for `transitions` (trigger, source, dest), like canopen's CiA 402 table;
guards are the methods that decide which trigger to fire, each with the reason it publishes.

The fsm decides; the arm side owns the motion. An arm.command is a strike intent: what the
strategy decided (the hit point and time, the racket's attitude and velocity at the hit) and
which plan it is; the arm plans the joint stroke, corrects it from the tracker's predictions
within the reach it publishes in arm.state (reach_m, reach_s), and answers each intent in
arm.state (intent_id, intent_refused), with the stroke in force (its hit time and end).

- waiting: the arm rests in the waiting posture; a hitting-plane prediction starts tracking.
- tracking: the ball is followed; at plan_lead_s before the hit the strategy engine is asked
  for a return (P_rein = the prediction); a refusal, a late or lost ball lets it go.
- striking: the plan's intent is sent. A newer prediction that moves the hit beyond the arm's
  reach (until freeze_s before the hit) sends the intent again with the new hit (cause
  "correction"); one refined plan at replan_lead_s sends its intent (a new racket command, which
  no correction follows). An intent the arm refuses: for the ball's first stroke, ask again
  after retry_s while there is time, else let the ball go; for a later one, the stroke in force stays.
- recovery: after the hit the arm follows through and returns to the waiting posture; a new
  incoming ball may already be tracked.
- fault: the arm reported a fault, or its states stopped coming (arm_timeout_s: the arm's
  process died or stalled, at start-up too); left when it reports healthy again.

Provenance is explicit: every output carries the capture time (and plan id) of the input whose
call made it, passed down as an argument: a tick's outputs carry 0 (they derive from no capture).

While its logic runs, the fsm renews the arm's lease (arm.lease, every lease_period_s) at the end
of each tick: a stroke in motion stops when the fsm dies or stalls (app/arm/fault.py). When its
own logic fails (`on_failure`), it lets the ball go and sends the arm back to the waiting posture.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from transitions import Machine

from ttbot.bus.messages import ArmCommand, ArmLease, ArmState, BallPrediction, FsmState, Message, PlanReply, PlanRequest
from ttbot.schema import param

STATES = ["waiting", "tracking", "striking", "recovery", "fault"]

TRANSITIONS = [
    # trigger, source, dest
    ("ball_seen", ["waiting", "recovery"], "tracking"),
    ("let_go", ["tracking", "striking"], "waiting"),
    ("stroke_refused", "striking", "tracking"),
    ("strike", "tracking", "striking"),
    ("hit_done", "striking", "recovery"),
    ("rested", "recovery", "waiting"),
    ("arm_fault", ["waiting", "tracking", "striking", "recovery"], "fault"),
    ("arm_ok", "fault", "recovery"),
    ("logic_error", ["waiting", "tracking", "striking", "recovery"], "recovery"),
]

logging.getLogger("transitions").setLevel(logging.WARNING)  # our own log line says each transition


@dataclass(frozen=True)
class FsmConfig:
    """Timing of the state machine [s]."""

    plan_lead_s: float = param(0.45, gt=0.0, le=2.0)  # ask for the return this long before the hit
    replan_lead_s: float = param(0.15, ge=0.0, le=1.0)  # one refined plan this long before the hit (0: none)
    min_stroke_s: float = param(0.25, gt=0.05, le=1.0)  # a stroke from rest needs at least this long
    freeze_s: float = param(0.1, ge=0.0, le=0.5)  # no new intent closer to the hit than this
    lost_timeout_s: float = param(0.1, gt=0.0, le=5.0)  # no prediction this long while tracking: lost
    plan_timeout_s: float = param(0.2, gt=0.0, le=5.0)  # no reply this long: let the ball go
    tick_period_s: float = param(
        0.02, gt=0.0, le=0.1
    )  # timeouts (ball lost, plan, hit over, lease) looked at this often
    lease_period_s: float = param(0.02, gt=0.0, le=0.5)  # the arm's lease is renewed this often
    arm_timeout_s: float = param(0.1, gt=0.0, le=5.0)  # no arm.state this long: the arm is lost (fault)
    retry_s: float = param(0.03, gt=0.0, le=0.5)  # a stroke the arm refused: ask again this much later
    rest_tolerance_rad: float = param(1e-3, gt=0.0, le=0.1)  # the arm rests in the waiting posture within this


@dataclass
class Ball:
    """The ball being played."""

    ball_id: int
    prediction: BallPrediction
    seen_t: float  # when its last prediction came [s]
    request_id: int = 0  # the plan request in flight (0: none)
    requested_t: float = 0.0
    plans: int = 0  # plans requested so far
    refined: bool = False  # the one refined plan of the stroke was asked for
    retry_t: float = 0.0  # a stroke the arm refused: ask again from this time on [s]
    stroke: ArmCommand | None = None  # its newest strike intent sent (the base of a correction)
    in_force: ArmCommand | None = None  # the last of its strike intents the arm took (its stroke in force)


class RobotFsm:
    """The state machine's rules. Call the on_* methods; each returns the messages to send."""

    state: str  # set by transitions

    def __init__(self, cfg: FsmConfig, mode: str, q_wait: np.ndarray) -> None:
        self.cfg = cfg
        self.mode = mode
        self.q_wait = np.asarray(q_wait, float)  # the waiting posture [rad]
        self.machine = Machine(
            model=self,
            states=STATES,
            transitions=[{"trigger": t, "source": s, "dest": d} for t, s, d in TRANSITIONS],
            initial="waiting",
            auto_transitions=False,
        )
        self.ball: Ball | None = None
        self.pending: ArmCommand | None = None  # the newest intent the arm has not answered yet
        self.sent: dict[int, ArmCommand] = {}  # intents sent and not yet answered, by intent_id
        self.arm_state: ArmState | None = None
        self.arm_seen = 0.0  # when the last arm.state came [s]
        self.answered = 0  # the intent_id of the last answer handled
        self.reason = ""  # why the last transition was taken (in fault: why the arm is lost)
        self.started: float | None = None  # the first tick [s]
        self.leased = 0.0  # when the lease was last renewed [s]
        self.next_request = 1
        self.next_intent = 1
        names = (
            "strikes", "let_go", "corrections", "refused", "other_ball", "retries", "too_late", "late_refinements",
            "refinements_not_feasible", "corrections_not_feasible", "recoveries_refused", "intents", "arm_lost",
            "logic_errors",
        )  # fmt: skip
        self.counters: dict[str, int] = dict.fromkeys(names, 0)
        self._out: list[Message] = []

    # -- transitions ---------------------------------------------------------------------

    def _fire(self, trigger: str, now: float, reason: str, t_capture: float, plan_id: int = 0) -> None:
        """A transition; its fsm.state carries the capture time and plan of the input that caused it."""
        previous = self.state
        getattr(self, trigger)()
        self.reason = reason
        self._say(now, previous, reason, t_capture, plan_id)

    def _say(
        self, now: float, previous: str, reason: str, t_capture: float, plan_id: int = 0, refused_plan_id: int = 0
    ) -> None:
        self._out.append(
            FsmState(
                t=now,
                state=self.state,
                previous=previous,
                reason=reason,
                t_capture=t_capture,
                plan_id=plan_id,
                refused_plan_id=refused_plan_id,
            )
        )

    def _flush(self) -> list[Message]:
        out, self._out = self._out, []
        return out

    # -- inputs --------------------------------------------------------------------------

    def on_prediction(self, pred: BallPrediction, now: float) -> list[Message]:
        """A hitting-plane prediction (P_rein) of an incoming ball."""
        t_cap = pred.t_capture
        if self.state in ("waiting", "recovery"):
            if pred.t_hit - now < self.cfg.min_stroke_s:
                self.counters["too_late"] += 1  # too late to play this one: counted, not worth a transition
                return self._flush()
            self.ball = Ball(pred.ball_id, pred, now)
            lead = pred.t_hit - now
            self._fire("ball_seen", now, f"ball {pred.ball_id} crosses the hitting plane in {lead:.3f} s", t_cap)
        elif self.ball is None or pred.ball_id != self.ball.ball_id:
            self.counters["other_ball"] += 1
            return self._flush()
        ball = self.ball
        ball.prediction, ball.seen_t = pred, now
        lead = pred.t_hit - now
        if self.state == "tracking" and not ball.request_id and lead <= self.cfg.plan_lead_s and now >= ball.retry_t:
            if lead < self.cfg.min_stroke_s:
                self._let_go(now, f"too late: {lead * 1000:.0f} ms to the hit", t_cap)
            else:
                self._request(pred)
        elif self.state == "striking":
            if not ball.refined and not ball.request_id and 0 < lead <= self.cfg.replan_lead_s:
                ball.refined = True
                self._request(pred)
            elif lead > self.cfg.freeze_s:
                self._correct(pred, now)
        return self._flush()

    def on_plan(self, reply: PlanReply, now: float) -> list[Message]:
        """The strategy engine's answer to our request: its intent goes to the arm."""
        t_cap, plan_id = reply.t_capture, reply.request_id
        ball = self.ball
        if ball is None or reply.request_id != ball.request_id:
            return self._flush()  # a late answer to a request we gave up on
        ball.request_id = 0
        if not reply.ok:
            self.counters["refused"] += 1
            if self.state == "tracking":
                self._let_go(now, f"no return: {reply.reason}", t_cap, plan_id)
            return self._flush()
        if self.state == "striking" and reply.t_hit - now < self.cfg.freeze_s:
            self.counters["late_refinements"] += 1  # the refined plan came too late: the stroke stays
            return self._flush()
        ball.stroke = self._send(
            ArmCommand(
                kind="strike", cause="plan", intent_id=self.next_intent, t_hit=reply.t_hit, ball_id=ball.ball_id,
                plan_id=plan_id, plan_t_capture=t_cap, p_hit=reply.p_hit, racket_normal=reply.racket_normal,
                racket_velocity=reply.racket_velocity, t_capture=t_cap,
            )
        )  # fmt: skip
        if self.state == "tracking":
            self.counters["strikes"] += 1
            self._fire("strike", now, f"cid {reply.cid:.3f}, hit in {reply.t_hit - now:.3f} s", t_cap, plan_id)
        return self._flush()

    def on_arm_state(self, st: ArmState, now: float) -> list[Message]:
        """The arm as the drives report it, with its answer to our newest intent."""
        self.arm_state, self.arm_seen = st, now
        t_cap = st.t_capture
        if st.fault and self.state != "fault":
            self._lose_arm()
            self._fire("arm_fault", now, f"arm fault: {st.fault}", t_cap)
            return self._flush()
        if not st.fault and self.state == "fault":
            self._lose_arm()  # what was sent before the fault is not played
            self._recover(t_cap)
            self._fire("arm_ok", now, "the arm is healthy again", t_cap)
            return self._flush()
        if st.intent_id != self.answered and st.intent_id in self.sent:
            self._answer(st, now, t_cap)
        away = np.max(np.abs(np.asarray(st.q) - self.q_wait)) > self.cfg.rest_tolerance_rad
        if self.state == "waiting" and self.pending is None and not st.stroke and away:
            self._recover(t_cap)  # at start-up, or after a recovery the arm refused: to the waiting posture
        return self._flush()

    def tick(self, now: float) -> list[Message]:
        """Timeouts: the arm silent, the ball lost, a plan not answered, the stroke and the recovery
        over; then the arm's lease, renewed only by a tick that ran to its end. A tick derives
        from no capture: its outputs carry t_capture 0."""
        ball, c = self.ball, self.cfg
        if self.started is None:
            self.started = now
        silent = now - (self.arm_seen or self.started)
        if silent > c.arm_timeout_s and self.state != "fault":
            self.counters["arm_lost"] += 1
            self._lose_arm()
            self._fire("arm_fault", now, f"arm silent: no arm.state for {silent * 1000:.0f} ms", 0.0)
        elif self.state == "tracking" and ball is not None:
            if ball.request_id and now - ball.requested_t > c.plan_timeout_s:
                self._let_go(now, f"no plan within {c.plan_timeout_s * 1000:.0f} ms", 0.0)
            elif now - ball.seen_t > c.lost_timeout_s:
                self._let_go(now, f"ball lost: no prediction for {(now - ball.seen_t) * 1000:.0f} ms", 0.0)
        elif self.state == "striking" and ball is not None and ball.stroke is not None and now >= self._t_hit(ball):
            self.ball = None
            self._fire("hit_done", now, "hit time passed: follow-through and recovery", 0.0)
        elif self.state == "recovery" and self._resting():
            self._fire("rested", now, "back in the waiting posture", 0.0)
        # ticks come late by a part of their period on a loaded host: a lease due within half a tick
        # is renewed at this tick (without the margin a 20 ms lease went out every 30-40 ms)
        if now - self.leased >= c.lease_period_s - 0.5 * c.tick_period_s:
            self.leased = now
            self._out.append(ArmLease(t=now, state=self.state, t_capture=0.0))
        return self._flush()

    def on_failure(self, what: str, err: Exception, now: float) -> list[Message]:
        """Our own logic raised in `what`: let the ball go and bring the arm back to rest."""
        self.counters["logic_errors"] += 1
        self._out = []  # what the failed call had queued is not sent
        self.ball = None
        if self.state != "fault":
            self._recover(0.0)
            self._fire("logic_error", now, f"internal error in {what}: {type(err).__name__}: {err}", 0.0)
        return self._flush()

    # -- the arm's answers ---------------------------------------------------------------

    def _answer(self, st: ArmState, now: float, t_cap: float) -> None:
        """The arm took or refused intent st.intent_id (older intents it skipped are not answered);
        what it causes carries the arm state's capture time and the intent's plan."""
        self.answered = st.intent_id
        intent = self.sent.pop(st.intent_id)
        self.sent = {k: v for k, v in self.sent.items() if k > st.intent_id}
        if self.pending is not None and self.pending.intent_id <= st.intent_id:
            self.pending = None
        ball = self.ball
        mine = ball is not None and intent.kind == "strike" and intent.ball_id == ball.ball_id
        if not st.intent_refused:
            if mine:
                ball.in_force = intent
            return
        plan_id = intent.plan_id
        if intent.kind == "recover":
            self.counters["recoveries_refused"] += 1  # the next arm state asks again once the arm holds still
            self._say(now, self.state, f"recovery refused by the arm: {st.intent_refused}", t_cap)
            return
        if not mine or self.state != "striking":
            return  # a ball already let go
        if ball.in_force is None:
            self._first_stroke_refused(now, st.intent_refused, intent, t_cap)
            return
        key = "corrections_not_feasible" if intent.cause == "correction" else "refinements_not_feasible"
        self.counters[key] += 1
        if self.pending is None:
            ball.stroke = ball.in_force  # the next correction starts from the stroke in force
        why = f"new stroke refused by the arm: {st.intent_refused}: the stroke in force stays"
        refused = plan_id if plan_id != ball.in_force.plan_id else 0  # a correction carries the plan in force
        self._say(now, self.state, why, t_cap, plan_id, refused)

    def _first_stroke_refused(self, now: float, why_refused: str, intent: ArmCommand, t_cap: float) -> None:
        """The ball's first stroke is not feasible from this prediction: while there is time for a
        stroke after retry_s, ask again then (an early prediction is the least accurate one)."""
        ball, plan_id = self.ball, intent.plan_id
        why = f"stroke refused by the arm: {why_refused}"
        ball.stroke = None
        if intent.t_hit - (now + self.cfg.retry_s) < self.cfg.min_stroke_s:
            self._let_go(now, why, t_cap, plan_id)
            return
        self.counters["retries"] += 1
        ball.retry_t = now + self.cfg.retry_s
        ball.refined = False
        self._fire("stroke_refused", now, why + ": retrying", t_cap, plan_id)

    # -- actions -------------------------------------------------------------------------

    def _t_hit(self, ball: Ball) -> float:
        """The hit time of the ball's stroke: the arm's (its corrections included) once in force."""
        st = self.arm_state
        if ball.in_force is not None and st is not None and st.stroke == "strike" and st.stroke_t_hit > 0.0:
            return st.stroke_t_hit
        return ball.stroke.t_hit

    def _resting(self) -> bool:
        """The arm holds still, answered every intent, and no stroke of ours is in force."""
        st = self.arm_state
        return st is not None and self.pending is None and not st.stroke

    def _lose_arm(self) -> None:
        """The arm faulted or fell silent: the ball is let go, and no intent sent before is waited for
        (a quick stop ended the stroke wherever it was: what follows starts from the arm's joints)."""
        self.ball = None
        self.pending = None
        self.sent = {}

    def _let_go(self, now: float, reason: str, t_capture: float, plan_id: int = 0) -> None:
        self.counters["let_go"] += 1
        self.ball = None
        self._fire("let_go", now, reason, t_capture, plan_id)

    def _request(self, pred: BallPrediction) -> None:
        ball = self.ball
        ball.request_id, ball.requested_t = self.next_request, ball.seen_t
        ball.plans += 1
        self.next_request += 1
        self._out.append(
            PlanRequest(request_id=ball.request_id, prediction=pred, mode=self.mode, t_capture=pred.t_capture)
        )

    def _correct(self, pred: BallPrediction, now: float) -> None:
        """A newer prediction beyond the reach the arm follows itself: the intent again, with the
        prediction's hit point and time and the same racket command."""
        ball, st = self.ball, self.arm_state
        base = ball.stroke
        if base is None or st is None:
            return
        moved = float(np.linalg.norm(np.asarray(pred.p_hit) - np.asarray(base.p_hit)))
        if moved <= st.reach_m and abs(pred.t_hit - base.t_hit) <= st.reach_s:
            return
        self.counters["corrections"] += 1
        ball.stroke = self._send(
            replace(
                base,
                intent_id=self.next_intent,
                cause="correction",
                t_hit=pred.t_hit,
                p_hit=pred.p_hit,
                t_capture=pred.t_capture,
            )
        )

    def _recover(self, t_capture: float) -> None:
        """Back to the waiting posture (the arm plans it from where its setpoints are)."""
        self._send(ArmCommand(kind="recover", cause="recovery", intent_id=self.next_intent, t_capture=t_capture))

    def _send(self, intent: ArmCommand) -> ArmCommand:
        """Send an intent (numbered self.next_intent by its maker); the arm answers it in arm.state."""
        self.next_intent += 1
        self.counters["intents"] += 1
        self.pending = intent
        self.sent[intent.intent_id] = intent
        self._out.append(intent)
        return intent
