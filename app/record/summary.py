"""The summary of a simulated session, from its recording: returns, landing errors, points, latency."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from ttbot.bus.legacy import ArmTrajectoryV1
from ttbot.bus.messages import (
    ArmCommand,
    ArmState,
    BallObservation,
    BallPrediction,
    Heartbeat,
    Message,
    PlanReply,
    SimEvent,
    Vec3,
)

SILENT_S = 0.02  # a gap between two arm states sent longer than this (five servo periods): the servo silent [s]
HIT_NEAR_S = 0.05  # a robot hit this close to a silence was played through it [s]


@dataclass
class SessionSummary:
    incoming: int = 0
    returned: int = 0  # returns landing on the opponent's half
    points_won: int = 0
    points_lost: int = 0
    rallies: int = 0
    longest_rally: int = 0
    landing_errors_m: list[float] = field(default_factory=list)  # true landing point to the planned target
    landings: list[tuple[float, float, float, float]] = field(default_factory=list)  # x, y, target x, target y
    latencies_s: list[float] = field(default_factory=list)  # frame capture -> arm setpoint, per setpoint change
    latency_causes: list[str] = field(default_factory=list)  # each change's cause: a command's (plan, correction,
    # recovery; unrecorded: the command is not in the recording, e.g. sent before the recorder subscribed) or
    # servo_correction (the arm moved the stroke in force itself)
    misses: dict[str, int] = field(default_factory=dict)  # why the robot lost points
    # the servo corrections' latency by stage [s]: capture (frame to observation sent: the trigger's hop,
    # rendering, detection), tracker (observation to prediction sent), arm (prediction sent to setpoint)
    stages_s: dict[str, list[float]] = field(default_factory=dict)
    # how far the host fell behind the session's clock: camera triggers the capture skipped for a newer
    # one (its heartbeat's superseded over received), and arm states with no drive sample newer than
    # the last state's (the drives had not answered the last SYNC within the servo cycle)
    frames_skipped: float = 0.0
    stale_arm_states: float = 0.0
    # the servo silent: gaps of more than SILENT_S between two arm states sent (the servo sends one
    # every 4 ms: a gap is the host or the arm's process standing still), and the robot hits within
    # HIT_NEAR_S of one (the stroke's end played without SYNC)
    silences_s: list[float] = field(default_factory=list)
    silences_at_hits: int = 0
    strokes: dict[int, int] = field(default_factory=dict)  # ball id -> strike intents (arm.command) sent for it

    def as_dict(self) -> dict:
        err = np.array(self.landing_errors_m)
        lat = np.array(self.latencies_s) * 1000.0
        causes = np.array(self.latency_causes)
        return {
            "incoming": self.incoming,
            "returned": self.returned,
            "return_rate": self.returned / self.incoming if self.incoming else 0.0,
            "landing_error_mean": float(err.mean()) if err.size else None,
            "landing_error_std": float(err.std()) if err.size else None,
            "landing_error_p90": float(np.percentile(err, 90)) if err.size else None,
            "landing_error_max": float(err.max()) if err.size else None,
            # a long session: the first and the last DRIFT_N returns' mean error [m] (does play drift?)
            "landing_error_first_last": (
                [float(err[:DRIFT_N].mean()), float(err[-DRIFT_N:].mean())] if err.size >= 2 * DRIFT_N else None
            ),
            "points_won": self.points_won,
            "points_lost": self.points_lost,
            "rallies": self.rallies,
            "longest_rally": self.longest_rally,
            "latency_ms": _percentiles(lat),
            "latency_ms_by_cause": {c: _percentiles(lat[causes == c]) for c in sorted(set(self.latency_causes))},
            "servo_correction_stages_ms": {k: _percentiles(np.array(v) * 1000.0) for k, v in self.stages_s.items()},
            "misses": dict(self.misses),
            "behind_clock": {"camera_frames_skipped": self.frames_skipped, "stale_arm_states": self.stale_arm_states},
            "strokes_per_ball": _counts(list(self.strokes.values())),
            "servo_silent": {
                "count": len(self.silences_s),
                "longest_ms": 1000.0 * max(self.silences_s, default=0.0),
                "at_hits": self.silences_at_hits,
            },
        }


def _counts(n: list[int]) -> dict:
    return {"median": float(np.median(n)) if n else None, "max": max(n, default=None), "balls": len(n)}


def _percentiles(ms: np.ndarray) -> dict:
    return {
        "p50": float(np.percentile(ms, 50)) if ms.size else None,
        "p99": float(np.percentile(ms, 99)) if ms.size else None,
        "n": int(ms.size),
    }


DRIFT_N = 100  # returns at each end of a long session whose landing errors are compared


class ReturnTargets:
    """The plans made and the ones a stroke carried (arm.command's plan_id and hit time): the
    target of a return is the last plan for a hit before it that was played (a refined plan whose
    stroke was not feasible left the first one in force). A plan is played when a stroke carried
    its id for the same hit (within SAME_HIT_S): the recorder may write the fsm's command before
    the strategy's reply it answers (two publishers, read in turn), and a restarted fsm numbers
    its plans from 1 again. A recording without plan ids: the last plan."""

    KEEP = 8
    SAME_HIT_S = 0.3  # a stroke's hit time within this of a plan's is that plan's ball [s]

    def __init__(self) -> None:
        self.plans: list[PlanReply] = []
        self.strokes: deque[tuple[int, float]] = deque(maxlen=2 * self.KEEP)  # (plan id, hit time [s])
        self.intents: dict[int, tuple[int, float]] = {}  # intent id -> its (plan id, hit time), until answered

    def plan(self, reply: PlanReply) -> None:
        if reply.ok:
            self.plans = [*self.plans[1 - self.KEEP :], reply]

    def command(self, cmd: ArmCommand | ArmTrajectoryV1) -> None:
        if cmd.plan_id:
            self.strokes.append((cmd.plan_id, cmd.t_hit))
            if isinstance(cmd, ArmCommand):
                self.intents[cmd.intent_id] = self.strokes[-1]
                if len(self.intents) > self.KEEP:  # the oldest is answered or lost by now
                    del self.intents[next(iter(self.intents))]

    def answered(self, st: ArmState) -> None:
        """An intent the arm refused carried no stroke: its plan was not played."""
        stroke = self.intents.pop(st.intent_id, None)
        if stroke is not None and st.intent_refused and stroke in self.strokes:
            self.strokes.remove(stroke)

    def _played(self, plan: PlanReply) -> bool:
        return any(i == plan.request_id and abs(t - plan.t_hit) <= self.SAME_HIT_S for i, t in self.strokes)

    def target(self, t_robot_hit: float) -> Vec3 | None:
        """The target of the return hit at t_robot_hit [s] (None: no plan)."""
        before = [p for p in self.plans if p.t_hit <= t_robot_hit + 0.05]
        played = [p for p in before if self._played(p)] if self.strokes else before
        return played[-1].p_target if played else None


def summarise(messages: Iterable[Message]) -> SessionSummary:
    """Walk a session's messages in order; the target of a return is the last plan made for a hit before it."""
    out = SessionSummary()
    targets = ReturnTargets()
    latencies: dict[int, float] = {}  # command seq -> capture to setpoint [s], from its first arm state
    causes: dict[int, str] = {}  # command seq -> its cause (recorded before or after the arm's state)
    corrections: dict[float, float] = {}  # capture time -> capture to setpoint [s], per servo correction
    sent: dict[tuple[str, float], float] = {}  # (topic, capture time) -> when it was sent [s]
    last_robot_hit = -1.0
    capture_beat: Heartbeat | None = None
    arm_states = stale = 0
    last_sample = last_arm_sent = -1.0
    silences: list[tuple[float, float]] = []  # (from, to) [s] of each gap between arm states sent
    hits: list[float] = []
    for msg in messages:
        if isinstance(msg, PlanReply):
            targets.plan(msg)
        elif isinstance(msg, BallObservation | BallPrediction) and msg.t_sent > 0:
            sent[(msg.topic, msg.t_capture)] = msg.t_sent
        elif isinstance(msg, ArmCommand | ArmTrajectoryV1):  # an intent, or a recording's older knots
            causes[msg.seq] = msg.cause
            targets.command(msg)
            if msg.kind == "strike" and msg.ball_id:
                out.strokes[msg.ball_id] = out.strokes.get(msg.ball_id, 0) + 1
        elif isinstance(msg, Heartbeat) and msg.service == "capture":
            capture_beat = msg
        elif isinstance(msg, ArmState):
            arm_states += 1
            if msg.intent_id in targets.intents:
                targets.answered(msg)
            stale += msg.t == last_sample
            last_sample = msg.t
            if last_arm_sent > 0.0 and msg.t_sent - last_arm_sent > SILENT_S:
                silences.append((last_arm_sent, msg.t_sent))
            last_arm_sent = max(last_arm_sent, msg.t_sent)
            if msg.command_seq and msg.command_t_capture > 0:
                latencies.setdefault(msg.command_seq, msg.command_applied_t - msg.command_t_capture)
            if msg.correction_t_capture > 0:
                corrections.setdefault(msg.correction_t_capture, msg.correction_applied_t - msg.correction_t_capture)
        elif isinstance(msg, SimEvent):
            kind = msg.kind
            if kind == "incoming":
                out.incoming += 1
            elif kind == "robot_hit":
                last_robot_hit = msg.t
                hits.append(msg.t)
            elif kind == "landed" and msg.on_opponent_half:
                out.returned += 1
                target = targets.target(last_robot_hit)
                if target is not None:
                    out.landing_errors_m.append(float(np.hypot(msg.p[0] - target[0], msg.p[1] - target[1])))
                    out.landings.append((msg.p[0], msg.p[1], target[0], target[1]))
            elif kind == "opponent_miss":
                out.points_won += 1
            elif kind == "robot_miss":
                out.points_lost += 1
                out.misses[msg.detail] = out.misses.get(msg.detail, 0) + 1
            elif kind == "rally_end":
                out.rallies += 1
                out.longest_rally = max(out.longest_rally, msg.returns)
    if capture_beat is not None and capture_beat.counters.get("received"):
        out.frames_skipped = capture_beat.counters.get("superseded", 0) / capture_beat.counters["received"]
    out.stale_arm_states = stale / arm_states if arm_states else 0.0
    out.silences_s = [b - a for a, b in silences]
    out.silences_at_hits = sum(any(a - HIT_NEAR_S <= h <= b + HIT_NEAR_S for a, b in silences) for h in hits)
    out.latencies_s = [*latencies.values(), *corrections.values()]
    out.stages_s = _stages(corrections, sent)
    out.latency_causes = [causes.get(seq, "") or "unrecorded" for seq in latencies] + ["servo_correction"] * len(
        corrections
    )
    return out


def _stages(corrections: dict[float, float], sent: dict[tuple[str, float], float]) -> dict[str, list[float]]:
    """Each servo correction's path split where its observation and prediction were sent."""
    out: dict[str, list[float]] = {"capture": [], "tracker": [], "arm": []}
    for t_capture, latency in corrections.items():
        obs, pred = sent.get(("ball.observation", t_capture)), sent.get(("ball.prediction", t_capture))
        if obs is None or pred is None:
            continue
        out["capture"].append(obs - t_capture)
        out["tracker"].append(pred - obs)
        out["arm"].append(t_capture + latency - pred)
    return out if out["capture"] else {}
