"""The scene builder (bus messages in, Foxglove messages out) and the layout file: what a viewer
is shown, checked on the bytes Foxglove decodes (the SDK's protobuf encoding)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from foxglove.messages import Log, SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from ttbot.arm.kinematics import ArmModel
from ttbot.bus.legacy import ArmTrajectoryV1
from ttbot.bus.messages import ArmCommand, ArmState, BallPrediction, FsmState, PlanReply, SimEvent, SimTruth
from ttbot.config import config_dir
from ttbot.errors import ConfigError
from ttbot.settings import load_config
from ttbot.tools.export_cmd import scene_builder
from ttbot.viz.layout import layout_json
from ttbot.viz.scene import JSON_TOPICS, SCENE_TOPICS, view_topics

_pool = descriptor_pool.DescriptorPool()
for _f in descriptor_pb2.FileDescriptorSet.FromString(SceneUpdate.get_schema().data).file:
    _pool.Add(_f)
SCENE = message_factory.GetMessageClass(_pool.FindMessageTypeByName("foxglove.SceneUpdate"))


def decoded(payload: SceneUpdate):
    return SCENE.FromString(payload.encode())


def entities(out, topic: str) -> dict:
    (update,) = [p for t, p in out if t == topic]
    return {e.id: e for e in decoded(update).entities}


def test_the_ball_has_a_trail_of_trail_s_and_scene_updates_come_at_most_at_the_scene_rate(cfg):
    b = scene_builder(cfg)
    sent = []
    for k in range(200):  # 1 s of the true ball at 200 Hz
        t = 10.0 + 0.005 * k
        sent += [p for topic, p in b.feed(SimTruth(t=t, ball_id=1, p=(0.0, -k * 0.01, 0.3), v=(0,) * 3, w=(0,) * 3), t)
                 if topic == "/scene/ball"]  # fmt: skip
    assert cfg.viewer.scene_rate_hz - 1 <= len(sent) <= cfg.viewer.scene_rate_hz + 1
    ball = {e.id: e for e in decoded(sent[-1]).entities}["ball_true"]
    trail = ball.lines[0].points
    assert len(trail) == pytest.approx(cfg.viewer.trail_s / 0.005, abs=2)
    assert ball.spheres[0].pose.position.y == pytest.approx(trail[-1].y) and trail[0].y > trail[-1].y


def test_the_predicted_crossing_has_the_2_sigma_ellipsoid_of_its_position_covariance(cfg):
    b = scene_builder(cfg)
    cov = np.zeros((6, 6))
    cov[:3, :3] = np.diag([0.01**2, 0.02**2, 0.005**2])
    pred = BallPrediction(t=5.0, ball_id=1, t_hit=5.3, p_hit=(0.2, -1.2, 0.3), v_in=(0, -5, 0), w_in=(0,) * 3,
                          covariance=tuple(cov.ravel()))  # fmt: skip
    crossing = entities(b.feed(pred, 5.0), "/scene/prediction")["crossing"]
    size = crossing.spheres[0].size
    assert sorted([size.x, size.y, size.z]) == pytest.approx(sorted([0.04, 0.08, 0.02]))  # 2 x 2 sigma per axis
    assert crossing.spheres[0].pose.position.x == pytest.approx(0.2) and crossing.texts[0].text == "hit in 300 ms"
    assert crossing.lifetime.nanos == pytest.approx(1e9 * cfg.viewer.prediction_lifetime_s)


def test_the_racket_is_drawn_at_the_forward_kinematics_of_the_joints_with_its_normal_as_the_disc_axis(cfg):
    b = scene_builder(cfg)
    q = np.radians(cfg.arm.waiting_deg) + 0.1
    state = ArmState(t=1.0, q=tuple(q), dq=(0.0,) * 7, drive_states=("x",) * 7)
    racket = entities(b.feed(state, 1.0), "/scene/racket")["racket"]
    centre, normal = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir()).racket(q)
    disc = racket.cylinders[0].pose
    assert (disc.position.x, disc.position.y, disc.position.z) == pytest.approx(tuple(centre))
    o = disc.orientation  # the disc's z axis, rotated by its quaternion, is the face normal
    z = (2 * (o.x * o.z + o.w * o.y), 2 * (o.y * o.z - o.w * o.x), 1 - 2 * (o.x**2 + o.y**2))
    assert z == pytest.approx(tuple(normal), abs=1e-9)
    assert racket.lines[0].points[-1].z == pytest.approx(centre[2])  # the arm's line ends at the racket


STRIKES = {  # the fsm's stroke for plan 1: a strike intent, or (an old recording) its sampled knots
    "intent": ArmCommand(seq=4, kind="strike", cause="plan", intent_id=4, t_hit=2.0, ball_id=1, plan_id=1,
                         p_hit=(0.3, -1.2, 0.3)),
    "knots": ArmTrajectoryV1(seq=4, kind="strike", cause="plan", t_hit=2.0, ball_id=1, plan_id=1,
                             times=(1.5, 2.0), q=(0.0,) * 14),
}  # fmt: skip


@pytest.mark.parametrize("stroke", sorted(STRIKES))
def test_a_return_gives_its_landing_error_to_the_planned_target_and_the_latency_its_cause(cfg, stroke):
    b = scene_builder(cfg)
    out = b.feed(PlanReply(request_id=1, ok=True, p_target=(0.0, 0.8, 0.0), t_hit=2.0), 1.5)
    out += b.feed(PlanReply(request_id=2, ok=True, p_target=(0.4, 1.0, 0.0), t_hit=2.0), 1.5)  # refined, not played
    out += b.feed(STRIKES[stroke], 1.5)
    out += b.feed(ArmState(t=1.55, q=(0.0,) * 7, dq=(0.0,) * 7, drive_states=("x",) * 7, command_seq=4,
                           command_t_capture=1.5, command_applied_t=1.52), 1.55)  # fmt: skip
    out += b.feed(SimEvent(t=2.0, kind="robot_hit", rally=1, returns=1, ball_id=1), 2.0)
    out += b.feed(SimEvent(t=2.6, kind="landed", rally=1, returns=1, ball_id=1, p=(0.03, 0.84, 0.0),
                           on_opponent_half=True), 2.6)  # fmt: skip
    out += b.feed(FsmState(t=2.7, state="recovery", previous="striking", reason="follow-through"), 2.7)
    rows = {t: p for t, p in out if t in JSON_TOPICS}
    assert rows["/latency"] == {"cause": "plan", "ms": pytest.approx(20.0)}
    assert rows["/landing"]["error_m"] == pytest.approx(0.05) and rows["/rally"]["returned"] == 1
    assert rows["/fsm/state"]["state"] == "recovery"
    assert any(t == "/log" and isinstance(p, Log) for t, p in out)
    landings = entities(out, "/scene/landings")
    assert len(landings["landings"].spheres) == 1 and len(landings["targets"].cubes) == 1
    assert every_topic_is_a_view_topic(out, cfg)


def every_topic_is_a_view_topic(out, cfg) -> bool:
    return {t for t, _ in out} <= set(view_topics(list(cfg.bus.endpoints)))


def strings(node) -> list[str]:
    if isinstance(node, dict):
        return [s for k, v in node.items() for s in strings(k) + strings(v)]
    if isinstance(node, list):
        return [s for v in node for s in strings(v)]
    return [node] if isinstance(node, str) else []


def test_the_layout_file_is_the_layout_of_the_code_and_shows_only_topics_the_views_have(cfg):
    path = config_dir() / "foxglove" / "ttbot.json"
    assert path.read_text() == layout_json(), "regenerate: python -m app.viz.layout > config/foxglove/ttbot.json"
    shown = {re.split(r"[.{]", s)[0] for s in strings(json.loads(path.read_text())) if s.startswith("/")}
    assert shown <= set(view_topics(list(cfg.bus.endpoints)))
    assert set(SCENE_TOPICS) | {"/fsm/state", "/landing", "/latency", "/log"} <= shown


@pytest.mark.parametrize("host", ["127.0.0.1", "::1", "localhost", "127.0.0.2"])
def test_the_view_binds_to_loopback_addresses(host):
    assert load_config(sets=[f'viewer.host="{host}"']).viewer.host == host


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "robot.local", ""])
def test_any_other_address_is_refused_in_one_line_naming_the_way_to_watch_from_elsewhere(host):
    with pytest.raises(ConfigError, match=r"viewer\.host: expected a loopback address .* tunnel the port"):
        load_config(sets=[f'viewer.host="{host}"'])
