"""What a Foxglove viewer shows of a session: bus messages in, Foxglove messages out.

`SceneBuilder.feed(msg, now_s)` turns each bus message into the viewer's messages, as
(topic, payload) pairs: Foxglove's well-known `SceneUpdate` (3D panel) and `Log` (log panel),
or a dict for a JSON channel whose JSON schema is in VIEW_TOPICS (plot and state panels). It
reads no clock and opens nothing, so the export of a recording (tools/export_cmd.py) and the
live view of the bus (tools/view_cmd.py) show the same thing. Frame "world" is the project's
world frame (x across the table, y towards the opponent, z up, origin on the table's centre).

The 3D scene:
- /scene/static: the table, the net, the landing region (paper section 3) and P_OO, the
  hitting plane; sent again every `static_period_s` so a viewer that joins late has it.
- /scene/ball: the true ball (sim.truth, white) and the observed one (ball.observation,
  orange), each with a trail of its last `trail_s`.
- /scene/prediction: the predicted hitting-plane crossing P_rein (ball.prediction) with its
  2-sigma position ellipsoid from the tracker's covariance.
- /scene/racket: the racket face (a disc of the blade's radius, normal along the face normal)
  at the pose forward kinematics gives for the drives' joints (arm.state), and the arm as a
  line through its joint origins.
- /scene/landings: every return's true landing point (sim.event "landed", green on the
  opponent's half, red off it) or the tracker's (ball.landing) where no truth exists, the
  targets (plan.reply, blue) and the current target.
The scene updates of ball, prediction and racket are sent at most `scene_rate_hz`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from scipy.spatial.transform import Rotation

from ttbot.arm.kinematics import ArmModel
from ttbot.bus.legacy import ArmTrajectoryV1
from ttbot.bus.messages import (
    ArmCommand,
    ArmState,
    BallLanding,
    BallObservation,
    BallPrediction,
    FsmState,
    Heartbeat,
    Message,
    PlanReply,
    SimEvent,
    SimTruth,
)
from ttbot.frames import Transform
from ttbot.physics.model import TableParams
from ttbot.record.summary import ReturnTargets
from ttbot.strategy.designation import to_world
from ttbot.strategy.region import LandingRegion
from ttbot.viz.config import ViewerConfig

Payload = SceneUpdate | Log | dict
Out = list[tuple[str, Payload]]

WORLD = "world"
WHITE = Color(r=1.0, g=1.0, b=1.0, a=1.0)
ORANGE = Color(r=1.0, g=0.55, b=0.0, a=1.0)
MAGENTA = Color(r=0.9, g=0.1, b=0.9, a=0.45)
RED = Color(r=0.85, g=0.1, b=0.1, a=1.0)
GREEN = Color(r=0.1, g=0.8, b=0.2, a=1.0)
BLUE = Color(r=0.15, g=0.35, b=1.0, a=1.0)
GREY = Color(r=0.6, g=0.6, b=0.65, a=1.0)
YELLOW = Color(r=1.0, g=0.85, b=0.1, a=1.0)
TABLE = Color(r=0.05, g=0.2, b=0.45, a=1.0)
PLANE = Color(r=0.9, g=0.1, b=0.9, a=0.08)
NET = Color(r=1.0, g=1.0, b=1.0, a=0.6)
IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
BALL_D_M = 0.04  # the ball's diameter as drawn (ITTF 40 mm) [m]
TABLE_THICKNESS_M = 0.03
SIGMAS = 2.0  # the prediction's ellipsoid: 2 standard deviations
CONFIDENT_SHARE = 1e-12  # eigenvalues below this are taken as 0 (a degenerate covariance)

JSON_NUMBER = {"type": "number"}
FSM_SCHEMA = {
    "title": "ttbot.FsmState",
    "type": "object",
    "properties": {
        "state": {"type": "string", "description": "waiting, tracking, striking, recovery, fault"},
        "previous": {"type": "string"},
        "reason": {"type": "string"},
        "t": {"type": "number", "description": "time of the transition [s]"},
    },
}
LATENCY_SCHEMA = {
    "title": "ttbot.SetpointLatency",
    "type": "object",
    "properties": {
        "cause": {"type": "string", "description": "plan, correction, recovery, servo_correction, unrecorded"},
        "ms": {"type": "number", "description": "frame capture to the arm's new setpoint [ms]"},
    },
}
LANDING_SCHEMA = {
    "title": "ttbot.Landing",
    "type": "object",
    "properties": {
        "error_m": {"type": "number", "description": "landing point to the planned target [m]"},
        "x": JSON_NUMBER,
        "y": JSON_NUMBER,
        "target_x": JSON_NUMBER,
        "target_y": JSON_NUMBER,
        "rally": {"type": "integer"},
        "returns": {"type": "integer"},
    },
}
RALLY_SCHEMA = {
    "title": "ttbot.SimEvent",
    "type": "object",
    "properties": {
        "kind": {"type": "string"},
        "rally": {"type": "integer"},
        "returns": {"type": "integer"},
        "detail": {"type": "string"},
        "incoming": {"type": "integer", "description": "balls incoming so far"},
        "returned": {"type": "integer", "description": "returns on the opponent's half so far"},
    },
}
PLAN_SCHEMA = {
    "title": "ttbot.PlanReply",
    "type": "object",
    "properties": {
        "ok": {"type": "boolean"},
        "reason": {"type": "string"},
        "cid": JSON_NUMBER,
        "target_x": JSON_NUMBER,
        "target_y": JSON_NUMBER,
        "t_hit": JSON_NUMBER,
        "dv_out": {"type": "number", "description": "the learned compensation's size [m/s]"},
    },
}
HEARTBEAT_SCHEMA = {
    "title": "ttbot.Heartbeat",
    "type": "object",
    "properties": {
        "state": {"type": "string"},
        "counters": {"type": "object", "additionalProperties": {"type": "integer"}},
    },
}
# every topic the builder writes, with its Foxglove schema (a well-known one by name, or a JSON schema)
SCENE_TOPICS = ("/scene/static", "/scene/ball", "/scene/prediction", "/scene/racket", "/scene/landings")
JSON_TOPICS = {
    "/fsm/state": FSM_SCHEMA,
    "/latency": LATENCY_SCHEMA,
    "/landing": LANDING_SCHEMA,
    "/rally": RALLY_SCHEMA,
    "/plan": PLAN_SCHEMA,
}
LOG_TOPIC = "/log"


# the bus topics the scene is made of (not ball.track, plan.request: nothing of them is drawn)
INPUTS = frozenset(
    {"sim.truth", "ball.observation", "ball.prediction", "ball.landing", "arm.state", "arm.command",
     "plan.reply", "fsm.state", "sim.event", "sys.heartbeat"}
)  # fmt: skip


# bus topics a caller may thin before decoding (SceneBuilder.wants): the rate it keeps, in scene rates
THINNED = {"sim.truth": 2.0, "ball.observation": 2.0, "ball.prediction": 1.0}


def heartbeat_topic(service: str) -> str:
    return f"/sys/{service}"


def view_topics(services: list[str]) -> dict[str, str | dict]:
    """Topic -> "SceneUpdate", "Log" or a JSON schema: every channel a viewer of these services gets."""
    out: dict[str, str | dict] = {t: "SceneUpdate" for t in SCENE_TOPICS}
    out |= JSON_TOPICS
    out[LOG_TOPIC] = "Log"
    out |= {heartbeat_topic(s): HEARTBEAT_SCHEMA for s in services}
    return out


def _v(p) -> Vector3:
    return Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pt(p) -> Point3:
    return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _pose(p, q: Quaternion = IDENTITY) -> Pose:
    return Pose(position=_v(p), orientation=q)


def _quat(R: np.ndarray) -> Quaternion:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _stamp(t_s: float) -> Timestamp:
    return Timestamp.from_epoch_secs(max(t_s, 0.0))


def _ball(p, color: Color) -> SpherePrimitive:
    return SpherePrimitive(pose=_pose(p), size=Vector3(x=BALL_D_M, y=BALL_D_M, z=BALL_D_M), color=color)


def _strip(points, color: Color, thickness: float = 0.006) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)), thickness=thickness,
        points=[_pt(p) for p in points], color=color,
    )  # fmt: skip


def ellipsoid(p_hit, covariance: tuple[float, ...]) -> SpherePrimitive:
    """The SIGMAS-sigma ellipsoid of the crossing point's 3x3 position block of the 6x6 (p, v) covariance."""
    P = np.reshape(np.asarray(covariance, float), (6, 6))[:3, :3]
    vals, vecs = np.linalg.eigh(0.5 * (P + P.T))
    if np.linalg.det(vecs) < 0:  # a rotation, not a reflection
        vecs[:, 0] = -vecs[:, 0]
    size = 2.0 * SIGMAS * np.sqrt(np.clip(vals, CONFIDENT_SHARE, None))
    return SpherePrimitive(pose=_pose(p_hit, _quat(vecs)), size=_v(np.maximum(size, 0.005)), color=MAGENTA)


@dataclass
class Trail:
    """The last trail_s of a ball's positions [s, m]."""

    trail_s: float
    points: deque = field(default_factory=deque)

    def add(self, t: float, p) -> None:
        if self.points and t < self.points[-1][0]:
            self.points.clear()  # time went back: another recording, or the clock restarted
        self.points.append((t, p))
        while self.points and self.points[0][0] < t - self.trail_s:
            self.points.popleft()


class SceneBuilder:
    """The viewer's messages of a session's bus messages; `now_s` is the session's time [s] at each."""

    def __init__(
        self,
        cfg: ViewerConfig,
        arm: ArmModel,
        table: TableParams,
        region: LandingRegion,
        landing_frame: Transform,
        plane_y_m: float,
        racket_radius_m: float,
    ) -> None:
        self.cfg, self.arm = cfg, arm
        self.static = self._static(table, region, landing_frame, plane_y_m)
        self.racket_radius_m = racket_radius_m
        self.true, self.seen = Trail(cfg.trail_s), Trail(cfg.trail_s)
        self.last_sent: dict[str, float] = {}
        self.last_wanted: dict[str, float] = {}
        self.targets_of = ReturnTargets()
        self.causes: dict[int, str] = {}
        self.command_seq, self.correction_t = 0, 0.0
        self.robot_hit = -1.0
        self.incoming = self.returned = 0
        self.landings: list[tuple[tuple[float, float], bool]] = []  # (x, y), on the opponent's half
        self.targets: list[tuple[float, float]] = []
        self.truth_seen = False
        self.handlers: dict[type, Callable[[Message, float], Out]] = {
            SimTruth: self._truth,
            BallObservation: self._observation,
            BallPrediction: self._prediction,
            ArmState: self._arm_state,
            ArmCommand: self._command,
            ArmTrajectoryV1: self._command,  # a recording's older arm.command
            PlanReply: self._plan,
            FsmState: self._fsm,
            SimEvent: self._event,
            BallLanding: self._tracked_landing,
            Heartbeat: self._heartbeat,
        }

    def wants(self, topic: str, now_s: float) -> bool:
        """Would a message of this topic now change what is shown? Only the positions and predictions
        that come faster than the scene is sent can be skipped (a trail point at most twice the scene
        rate): a caller that has them undecoded saves decoding them (`ttbot export`)."""
        rate = THINNED.get(topic)
        if rate is None:
            return True
        last = self.last_wanted.get(topic)
        if last is not None and 0.0 <= now_s - last < 1.0 / (rate * self.cfg.scene_rate_hz):
            return False
        self.last_wanted[topic] = now_s
        return True

    def feed(self, msg: Message, now_s: float) -> Out:
        out: Out = []
        if self._due("/scene/static", now_s, 1.0 / self.cfg.static_period_s):
            out.append(("/scene/static", self._stamped(self.static, now_s)))
        handler = self.handlers.get(type(msg))
        if handler is not None:
            out += handler(msg, now_s)
        return out

    def _due(self, topic: str, now_s: float, rate_hz: float | None = None) -> bool:
        last = self.last_sent.get(topic)
        if last is not None and now_s - last < 1.0 / (rate_hz or self.cfg.scene_rate_hz) and now_s >= last:
            return False
        self.last_sent[topic] = now_s
        return True

    @staticmethod
    def _stamped(entities: list[dict], t_s: float) -> SceneUpdate:
        return SceneUpdate(entities=[SceneEntity(timestamp=_stamp(t_s), frame_id=WORLD, **e) for e in entities])

    @staticmethod
    def _static(table: TableParams, region: LandingRegion, landing: Transform, plane_y_m: float) -> list[dict]:
        w, length, lift = table.width_m, table.length_m, (0.0, 0.0, 0.002)
        poly = [np.add(to_world(landing, v), lift) for v in region.vertices]
        p_oo = to_world(landing, region.p_oo)
        edge = [(-w / 2, -length / 2), (w / 2, -length / 2), (w / 2, length / 2), (-w / 2, length / 2)]
        edge = [(x, y, lift[2]) for x, y in [*edge, edge[0]]]
        centre_line = [(0.0, -length / 2, lift[2]), (0.0, length / 2, lift[2])]
        top = Vector3(x=w, y=length, z=TABLE_THICKNESS_M)
        net = Vector3(x=w + 2 * table.net_overhang_m, y=0.004, z=table.net_height_m)
        table_entity = {
            "id": "table",
            "cubes": [
                CubePrimitive(pose=_pose((0.0, 0.0, -TABLE_THICKNESS_M / 2)), size=top, color=TABLE),
                CubePrimitive(pose=_pose((0.0, 0.0, table.net_height_m / 2)), size=net, color=NET),
            ],
            "lines": [_strip(edge, WHITE, 0.02), _strip(centre_line, WHITE)],
        }
        label = TextPrimitive(
            pose=_pose(np.add(p_oo, (0.0, 0.0, 0.05))), billboard=True, font_size=14.0, scale_invariant=True,
            color=YELLOW, text="P_OO",
        )  # fmt: skip
        region_entity = {
            "id": "landing_region",
            "lines": [_strip([*poly, poly[0]], YELLOW, 0.01)],
            "spheres": [SpherePrimitive(pose=_pose(p_oo), size=Vector3(x=0.03, y=0.03, z=0.005), color=YELLOW)],
            "texts": [label],
        }
        plane = CubePrimitive(pose=_pose((0.0, plane_y_m, 0.4)), size=Vector3(x=w, y=0.002, z=0.8), color=PLANE)
        return [table_entity, region_entity, {"id": "hitting_plane", "cubes": [plane]}]

    def _balls(self, now_s: float) -> Out:
        if not self._due("/scene/ball", now_s):
            return []
        entities = []
        for name, trail, color in (("ball_true", self.true, WHITE), ("ball_observed", self.seen, ORANGE)):
            if trail.points:
                pts = [p for _, p in trail.points]
                entities.append({"id": name, "spheres": [_ball(pts[-1], color)], "lines": [_strip(pts, color)]})
        return [("/scene/ball", self._stamped(entities, now_s))]

    def _truth(self, msg: SimTruth, now_s: float) -> Out:
        self.true.add(msg.t, msg.p)
        return self._balls(now_s)

    def _observation(self, msg: BallObservation, now_s: float) -> Out:
        self.seen.add(msg.t, msg.p)
        return self._balls(now_s)

    def _prediction(self, msg: BallPrediction, now_s: float) -> Out:
        if not self._due("/scene/prediction", now_s):
            return []
        entity = {
            "id": "crossing",
            "lifetime": Duration.from_secs(self.cfg.prediction_lifetime_s),
            "spheres": [ellipsoid(msg.p_hit, msg.covariance), _ball(msg.p_hit, MAGENTA)],
            "texts": [TextPrimitive(
                pose=_pose(np.add(msg.p_hit, (0.0, 0.0, 0.08))), billboard=True, font_size=12.0, scale_invariant=True,
                color=MAGENTA, text=f"hit in {1000.0 * max(msg.t_hit - msg.t, 0.0):.0f} ms",
            )],
        }  # fmt: skip
        return [("/scene/prediction", self._stamped([entity], now_s))]

    def _arm_state(self, msg: ArmState, now_s: float) -> Out:
        out: Out = []
        if msg.command_seq and msg.command_seq != self.command_seq and msg.command_t_capture > 0:
            self.command_seq = msg.command_seq
            cause = self.causes.get(msg.command_seq, "") or "unrecorded"
            out.append(("/latency", {"cause": cause, "ms": 1000.0 * (msg.command_applied_t - msg.command_t_capture)}))
        if msg.correction_t_capture > 0 and msg.correction_t_capture != self.correction_t:
            self.correction_t = msg.correction_t_capture
            ms = 1000.0 * (msg.correction_applied_t - msg.correction_t_capture)
            out.append(("/latency", {"cause": "servo_correction", "ms": ms}))
        if self._due("/scene/racket", now_s) and all(math.isfinite(v) for v in msg.q):
            out.append(("/scene/racket", self._stamped([self._racket(np.asarray(msg.q, float))], now_s)))
        return out

    def _racket(self, q: np.ndarray) -> dict:
        """The racket's pose by forward kinematics: its frame's z axis is the face normal (app/arm/kinematics.py)."""
        centre, _ = self.arm.racket(q)  # also places every joint and frame in the model's data
        R = self.arm.R_ws @ self.arm.data.oMf[self.arm.frame].rotation
        joints = [self.arm.R_ws @ m.translation + self.arm.t_ws for m in self.arm.data.oMi[1:]]
        joints = [p for i, p in enumerate(joints) if i == 0 or np.any(p != joints[i - 1])]  # coincident origins once
        d = 2.0 * self.racket_radius_m
        return {
            "id": "racket",
            "cylinders": [CylinderPrimitive(
                pose=_pose(centre, _quat(R)), size=Vector3(x=d, y=d, z=0.01), bottom_scale=1.0, top_scale=1.0,
                color=RED,
            )],
            "lines": [_strip([*joints, centre], GREY, 0.03)],
        }  # fmt: skip

    def _command(self, msg: ArmCommand | ArmTrajectoryV1, now_s: float) -> Out:
        self.causes[msg.seq] = msg.cause
        self.targets_of.command(msg)
        return []

    def _plan(self, msg: PlanReply, now_s: float) -> Out:
        self.targets_of.plan(msg)
        row = {
            "ok": msg.ok, "reason": msg.reason, "cid": msg.cid, "target_x": msg.p_target[0],
            "target_y": msg.p_target[1], "t_hit": msg.t_hit, "dv_out": float(np.linalg.norm(msg.dv_out)),
        }  # fmt: skip
        return [("/plan", row)]

    def _fsm(self, msg: FsmState, now_s: float) -> Out:
        level = LogLevel.Error if msg.state == "fault" else LogLevel.Info
        text = f"{msg.previous} -> {msg.state}: {msg.reason}"
        return [
            ("/fsm/state", {"state": msg.state, "previous": msg.previous, "reason": msg.reason, "t": msg.t}),
            (LOG_TOPIC, Log(timestamp=_stamp(msg.t), level=level, message=text, name="fsm")),
        ]

    def _event(self, msg: SimEvent, now_s: float) -> Out:
        self.truth_seen = True
        out: Out = []
        if msg.kind == "incoming":
            self.incoming += 1
        elif msg.kind == "robot_hit":
            self.robot_hit = msg.t
        elif msg.kind == "landed":
            self.returned += msg.on_opponent_half
            out += self._landed((msg.p[0], msg.p[1]), msg.on_opponent_half, msg.rally, msg.returns, now_s)
        elif msg.kind == "robot_miss":
            miss = Log(timestamp=_stamp(msg.t), level=LogLevel.Warning, message=msg.detail, name="sim")
            out.append((LOG_TOPIC, miss))
        row = {
            "kind": msg.kind, "rally": msg.rally, "returns": msg.returns, "detail": msg.detail,
            "incoming": self.incoming, "returned": self.returned,
        }  # fmt: skip
        return [("/rally", row), *out]

    def _tracked_landing(self, msg: BallLanding, now_s: float) -> Out:
        if self.truth_seen:  # the referee's true landing points are drawn instead
            return []
        return self._landed((msg.p[0], msg.p[1]), msg.on_table and msg.p[1] > 0.0, 0, 0, now_s)

    def _landed(self, p: tuple[float, float], on_half: bool, rally: int, returns: int, now_s: float) -> Out:
        self.landings.append((p, on_half))
        target = self.targets_of.target(self.robot_hit) if on_half else None
        out: Out = []
        if target is not None:
            self.targets.append((target[0], target[1]))
            row = {
                "error_m": float(math.hypot(p[0] - target[0], p[1] - target[1])), "x": p[0], "y": p[1],
                "target_x": target[0], "target_y": target[1], "rally": rally, "returns": returns,
            }  # fmt: skip
            out.append(("/landing", row))
        entities = [{
            "id": "landings",
            "spheres": [_ball((x, y, 0.01), GREEN if ok else RED) for (x, y), ok in self.landings],
        }]  # fmt: skip
        if self.targets:
            tx, ty = self.targets[-1]
            entities.append({
                "id": "targets",
                "cubes": [
                    CubePrimitive(pose=_pose((x, y, 0.005)), size=Vector3(x=0.02, y=0.02, z=0.01), color=BLUE)
                    for x, y in self.targets
                ],
                "cylinders": [CylinderPrimitive(
                    pose=_pose((tx, ty, 0.006)), size=Vector3(x=0.1, y=0.1, z=0.004), bottom_scale=1.0,
                    top_scale=1.0, color=Color(r=0.15, g=0.35, b=1.0, a=0.5),
                )],
            })  # fmt: skip
        return [*out, ("/scene/landings", self._stamped(entities, now_s))]

    def _heartbeat(self, msg: Heartbeat, now_s: float) -> Out:
        return [(heartbeat_topic(msg.service), {"state": msg.state, "counters": dict(msg.counters)})]
