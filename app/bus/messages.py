"""The messages on the bus, one frozen dataclass per topic (../shared/architecture.md).

Every message carries its topic (a class attribute), a sequence number and source stamped by
the publisher with its send time `t_sent`, and `t_capture`: the capture time [s] of the camera frame (or other sensor
sample) it derives from, so latency is measured end to end. Times are seconds on the
publishing host's monotonic-since-epoch clock (time.time()); vectors are world frame, SI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from ttbot.bus.meaning import (
    BALL_STATE,
    JOINT_POSITIONS,
    JOINT_SPEEDS,
    OPTIONAL_TIME,
    POSITION,
    SINCE,
    SPIN,
    TIME,
    UNIT,
    VELOCITY,
)
from ttbot.errors import SchemaError
from ttbot.schema import param

Vec3 = tuple[float, float, float]
Vec7 = tuple[float, float, float, float, float, float, float]
MAX_CAMERAS = 16
MAX_COUNTERS = 256


@dataclass(frozen=True, kw_only=True)
class Message:
    """Envelope fields shared by every message."""

    topic: ClassVar[str] = ""
    version: ClassVar[int] = 1  # its schema's version on the wire (a change that old readers cannot take)
    seq: int = param(0, ge=0)  # per-topic sequence number of the publisher
    src: str = ""  # name of the publishing service
    t_capture: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # capture time of the source data [s]
    t_sent: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # when the publisher sent it [s] (the latency's stages)


@dataclass(frozen=True, kw_only=True)
class BallObservation(Message):
    """A triangulated ball position."""

    topic: ClassVar[str] = "ball.observation"
    t: float = param(ge=0.0, meaning=TIME)  # time of the observation [s]
    p: Vec3 = param(meaning=POSITION)  # position [m]
    cameras: tuple[str, ...] = param(max_length=MAX_CAMERAS)  # cameras that saw the ball
    residual_px: float = param(ge=0.0, le=1e4)  # RMS reprojection error [px]


@dataclass(frozen=True, kw_only=True)
class BallTrack(Message):
    """The tracker's filtered state of one ball."""

    topic: ClassVar[str] = "ball.track"
    t: float = param(ge=0.0, meaning=TIME)
    ball_id: int = param(ge=0)
    state: tuple[float, ...] = param(min_length=6, max_length=9, meaning=BALL_STATE)  # p [m], v [m/s], any spin [rad/s]
    covariance: tuple[float, ...] = param(max_length=81)  # row-major len(state) x len(state)

    def __post_init__(self) -> None:
        if len(self.covariance) != len(self.state) ** 2:
            raise SchemaError("covariance", f"{len(self.state) ** 2} values", len(self.covariance))


@dataclass(frozen=True, kw_only=True)
class BallPrediction(Message):
    """Where and when the ball crosses the hitting plane: the paper's P_rein."""

    topic: ClassVar[str] = "ball.prediction"
    t: float = param(ge=0.0, meaning=TIME)  # time the prediction was made [s]
    ball_id: int = param(ge=0)
    t_hit: float = param(ge=0.0, meaning=TIME)  # predicted crossing time [s]
    p_hit: Vec3 = param(meaning=POSITION)  # crossing point [m]
    v_in: Vec3 = param(meaning=VELOCITY)  # velocity at the crossing [m/s]
    w_in: Vec3 = param(meaning=SPIN)  # spin estimate at the crossing [rad/s] (zeros when not estimated)
    covariance: tuple[float, ...] = param(length=36)  # 6x6 of (p_hit, v_in), row-major


@dataclass(frozen=True, kw_only=True)
class BallLanding(Message):
    """A returned ball's bounce on the opponent's half."""

    topic: ClassVar[str] = "ball.landing"
    t: float = param(ge=0.0, meaning=TIME)
    ball_id: int = param(ge=0)
    p: Vec3 = param(meaning=POSITION)  # landing point [m]
    on_table: bool


@dataclass(frozen=True, kw_only=True)
class PlanRequest(Message):
    """The state machine asks the strategy engine for a return."""

    topic: ClassVar[str] = "plan.request"
    request_id: int = param(ge=0)
    prediction: BallPrediction
    mode: str


@dataclass(frozen=True, kw_only=True)
class PlanReply(Message):
    """A planned return, or a refusal with its reason (ok false, reason set)."""

    topic: ClassVar[str] = "plan.reply"
    request_id: int = param(ge=0)
    ok: bool
    reason: str = param("", max_length=256)  # why the plan was refused ("" when ok)
    cid: float = param(0.0, ge=0.0, le=1.0)  # competitiveness index of the target
    p_target: Vec3 = param((0.0, 0.0, 0.0), meaning=POSITION)  # designated landing point [m]
    v_out: Vec3 = param((0.0, 0.0, 0.0), meaning=VELOCITY)  # outgoing ball velocity [m/s], compensation included
    dv_out: Vec3 = param((0.0, 0.0, 0.0), meaning=VELOCITY)  # the compensation part of v_out [m/s]
    racket_normal: Vec3 = param((0.0, 0.0, 1.0), meaning=UNIT)  # R_h: racket face normal (unit)
    racket_velocity: Vec3 = param((0.0, 0.0, 0.0), meaning=VELOCITY)  # R_h: racket velocity [m/s]
    t_hit: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # hit time [s] (0 when refused)
    p_hit: Vec3 = param((0.0, 0.0, 0.0), meaning=POSITION)  # hit point [m]


@dataclass(frozen=True, kw_only=True)
class ArmCommand(Message):
    """A strike intent for the arm: what the strategy decided and the fsm chose to play, not a
    trajectory. The arm side turns it into the joint stroke (IK, timing, limits: app/arm/motion.py).

    Version 2 (version 1 carried the stroke's sampled knots: app/bus/legacy.py reads those)."""

    topic: ClassVar[str] = "arm.command"
    version: ClassVar[int] = 2
    kind: Literal["strike", "recover"]
    cause: str = ""  # why it was sent: "plan" (a new return), "correction" (a newer prediction), "recovery"
    intent_id: int = param(ge=1)  # the fsm's number of this intent (arm.state says which it last took)
    t_hit: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # hit time [s] (0 when not a strike)
    ball_id: int = param(0, ge=0)  # the ball a strike is for (0 when not a strike)
    plan_id: int = param(0, ge=0)  # the plan (its request_id) whose racket command the strike carries (0: none)
    plan_t_capture: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # capture time the plan was made from [s]
    p_hit: Vec3 = param((0.0, 0.0, 0.0), meaning=POSITION)  # the ball's centre at the hit [m]
    racket_normal: Vec3 = param((0.0, 0.0, 1.0), meaning=UNIT)  # R_h: racket face normal at the hit (unit)
    racket_velocity: Vec3 = param((0.0, 0.0, 0.0), meaning=VELOCITY)  # R_h: racket velocity at the hit [m/s]


@dataclass(frozen=True, kw_only=True)
class ArmState(Message):
    """The arm as the drives report it."""

    topic: ClassVar[str] = "arm.state"
    t: float = param(ge=0.0, meaning=TIME)
    q: Vec7 = param(meaning=JOINT_POSITIONS)  # joint positions [rad]
    dq: Vec7 = param(meaning=JOINT_SPEEDS)  # joint velocities [rad/s]
    drive_states: tuple[str, ...] = param(length=7)  # CiA 402 state of each drive
    fault: str = param("", max_length=256)  # "" when healthy, else why the arm stopped
    command_seq: int = param(0, ge=0)  # sequence number of the arm.command in force (0: none yet)
    command_t_capture: float = param(0.0, ge=0.0, meaning=SINCE)  # that command's capture time [s]
    command_applied_t: float = param(0.0, ge=0.0, meaning=SINCE)  # when it became the servo's setpoint source [s]
    correction_t_capture: float = param(0.0, ge=0.0, meaning=SINCE)  # capture time behind the latest correction [s]
    correction_applied_t: float = param(0.0, ge=0.0, meaning=SINCE)  # when that correction reached the setpoint [s]
    intent_id: int = param(0, ge=0)  # the last arm.command's intent_id the arm answered (0: none)
    intent_refused: str = param("", max_length=256)  # why it refused that intent ("" when it took it)
    stroke: str = param("", max_length=16)  # kind of the motion in force ("": holding still)
    stroke_t_hit: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # its hit time, corrections included [s] (0: none)
    stroke_t_end: float = param(0.0, ge=0.0, meaning=OPTIONAL_TIME)  # when it comes to rest [s] (0: none)
    reach_m: float = param(0.0, ge=0.0, le=1.0)  # hit-point moves the arm follows itself: beyond, a new intent [m]
    reach_s: float = param(0.0, ge=0.0, le=1.0)  # ... and hit-time shifts [s]


@dataclass(frozen=True, kw_only=True)
class ArmLease(Message):
    """The fsm is alive and in command: it renews this lease every fsm.lease_period_s, and the
    arm stops a stroke in motion when the lease is older than safety.command_timeout_s."""

    topic: ClassVar[str] = "arm.lease"
    t: float = param(ge=0.0, meaning=TIME)  # when the fsm sent it [s]
    state: str  # the fsm's state


@dataclass(frozen=True, kw_only=True)
class FsmState(Message):
    """A transition of the robot's state machine, with its reason."""

    topic: ClassVar[str] = "fsm.state"
    t: float = param(ge=0.0, meaning=TIME)
    state: str
    previous: str
    reason: str
    plan_id: int = param(0, ge=0)  # the plan the input behind it answered (0: none)
    # a refined plan whose stroke the arm refused: no stroke carries it, the earlier one stays (0: none)
    refused_plan_id: int = param(0, ge=0)


@dataclass(frozen=True, kw_only=True)
class Heartbeat(Message):
    """Liveness and counters of one service."""

    topic: ClassVar[str] = "sys.heartbeat"
    service: str
    t: float = param(ge=0.0, meaning=TIME)
    state: str  # "starting", "running", "fault", "stopping"
    counters: dict[str, int] = param(ge=0, max_length=MAX_COUNTERS)


@dataclass(frozen=True, kw_only=True)
class SimTruth(Message):
    """Simulation only: the true ball, which the renderer draws."""

    topic: ClassVar[str] = "sim.truth"
    t: float = param(ge=0.0, meaning=TIME)
    ball_id: int = param(ge=0)  # 0: an empty scene (no ball in play; p, v, w zero)
    p: Vec3 = param(meaning=POSITION)
    v: Vec3 = param(meaning=VELOCITY)
    w: Vec3 = param(meaning=SPIN)


@dataclass(frozen=True, kw_only=True)
class SimEvent(Message):
    """Simulation only: what happened to the true ball (the referee's view of a rally)."""

    topic: ClassVar[str] = "sim.event"
    t: float = param(ge=0.0, meaning=TIME)
    kind: (
        str  # "incoming", "robot_hit", "landed", "opponent_return", "opponent_miss", "robot_miss", "rally_end", "done"
    )
    rally: int = param(ge=0)  # rally number, from 1
    returns: int = param(ge=0)  # the robot's returns in this rally so far
    ball_id: int = param(ge=0)
    p: Vec3 = param((0.0, 0.0, 0.0), meaning=POSITION)  # where it happened [m] (the true landing point for "landed")
    on_opponent_half: bool = False  # for "landed": the return landed on the opponent's half
    detail: str = ""  # why (a miss, the end of a rally)


TOPICS: dict[str, type[Message]] = {
    cls.topic: cls
    for cls in (
        BallObservation,
        BallTrack,
        BallPrediction,
        BallLanding,
        PlanRequest,
        PlanReply,
        ArmCommand,
        ArmState,
        ArmLease,
        FsmState,
        Heartbeat,
        SimTruth,
        SimEvent,
    )
}
