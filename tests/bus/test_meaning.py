"""Meaning checks at the edge: a well-typed message that means nothing is dropped, by reason,
before any node sees it; the forged messages that killed services now end as counted drops."""

from __future__ import annotations

import typing
from dataclasses import fields, replace

import msgpack
import pytest

from tests.fuzz_messages import Edge, forged, frames_of, knots_body, knots_sample, samples
from ttbot.bus.legacy import OLDER
from ttbot.bus.meaning import EdgeLimits, JointRanges, MeaningCheck
from ttbot.bus.messages import TOPICS, BallObservation, PlanRequest
from ttbot.bus.wire import Decoder, encode
from ttbot.services.fsm import FsmNode
from ttbot.services.tracker import TrackerNode
from ttbot.settings import edge_check

NOW = 100_000.0
SAMPLES = samples(NOW)
JOINTS = JointRanges(q_min=(-3.0,) * 7, q_max=(3.0,) * 7, dq_max=(5.0,) * 7)


def decoder(older: bool = False) -> Decoder:
    return Decoder(MeaningCheck(EdgeLimits(), JOINTS), older=older)


def test_every_sample_means_something_and_round_trips_at_now():
    assert set(SAMPLES) == set(TOPICS)  # the fuzzing covers every topic
    dec = decoder()
    for msg in SAMPLES.values():
        assert dec.decode(encode(msg), NOW) == msg, dec.last_error
    assert not dec.dropped


@pytest.mark.parametrize(
    ("topic", "changes", "reason"),
    [
        ("ball.observation", {"p": [1e150, 1.0, 0.3]}, "outside_room"),
        ("ball.observation", {"p": [0.0, 0.0, -5.0]}, "outside_room"),  # under the floor
        ("ball.observation", {"t": 1e150}, "future"),
        ("ball.observation", {"t": NOW - 3600.0}, "stale"),
        ("ball.observation", {"t_capture": NOW + 60.0}, "future"),
        ("ball.observation", {"cameras": ["c" * 2000, "cb"]}, "text_too_long"),
        ("ball.prediction", {"t_hit": 1e300}, "future"),
        ("ball.prediction", {"v_in": [0.0, -41.0, 0.0]}, "too_fast"),
        ("ball.prediction", {"v_in": [1e200, 1e200, 0.0]}, "too_fast"),  # its square overflows: still a drop
        ("ball.prediction", {"w_in": [0.0, 3001.0, 0.0]}, "too_much_spin"),
        ("ball.track", {"state": [0.0, 1.0, 0.3, 0.0, -50.0, 0.0]}, "too_fast"),
        ("ball.track", {"state": [0.0, 1e9, 0.3, 0.0, -5.0, 0.0]}, "outside_room"),
        ("ball.landing", {"p": [1e300, 1e300, 0.0]}, "outside_room"),
        ("plan.reply", {"racket_normal": [0.0, 0.0, 0.0]}, "not_unit"),
        ("plan.reply", {"racket_normal": [0.0, 0.0, 1.01]}, "not_unit"),
        ("plan.reply", {"t_hit": 1e300}, "future"),
        ("fsm.state", {"reason": "x" * 5000}, "text_too_long"),
        ("plan.reply", {"reason": "x" * 300}, "invalid"),  # a refusal says why in a few words
        ("plan.reply", {"racket_velocity": [0.0, 100.0, 0.0]}, "too_fast"),
        ("arm.command", {"t_hit": NOW + 1e9}, "future"),
        ("arm.command", {"plan_t_capture": NOW - 3600.0}, "stale"),
        ("arm.command", {"p_hit": [0.36, -1e6, 0.34]}, "outside_room"),
        ("arm.command", {"racket_normal": [0.0, 0.0, 0.0]}, "not_unit"),
        ("arm.command", {"racket_velocity": [0.0, 100.0, 0.0]}, "too_fast"),
        ("arm.state", {"stroke_t_hit": 1e300}, "future"),
        ("arm.state", {"stroke": "x" * 5000}, "invalid"),  # a stroke's kind is a word
        ("arm.state", {"q": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.2]}, "joint_limits"),
        ("arm.state", {"dq": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -8.0]}, "joint_speed"),
        ("arm.state", {"command_t_capture": 1e300}, "future"),
        ("sys.heartbeat", {"counters": {"k" * 2000: 1}}, "text_too_long"),
        ("sim.truth", {"w": [0.0, 0.0, 1e5]}, "too_much_spin"),
        ("sim.event", {"p": [0.0, -1e6, 0.0]}, "outside_room"),
        ("arm.lease", {"t": 1e300}, "future"),
    ],
)
def test_a_meaningless_value_is_dropped_with_its_reason(topic, changes, reason):
    dec = decoder()
    assert dec.decode(forged(SAMPLES[topic], **changes), NOW) is None
    assert dict(dec.dropped) == {reason: 1}
    assert dec.last_error.startswith(f"{reason}: {next(iter(changes))}")


def test_a_nested_prediction_is_checked_and_named_by_its_path():
    dec = decoder()
    body = forged(SAMPLES["ball.prediction"], p_hit=[0.0, 1e300, 0.0])
    request = forged(SAMPLES["plan.request"])
    inner = msgpack.unpackb(body[1], raw=False)
    del inner["_v"], inner["_topic"]
    outer = msgpack.unpackb(request[1], raw=False)
    outer["prediction"] = inner
    assert dec.decode([b"plan.request", msgpack.packb(outer)], NOW) is None
    assert dec.last_error.startswith("outside_room: prediction.p_hit")


def test_an_arm_command_beyond_a_joint_limit_is_dropped_and_one_at_the_limit_kept():
    """An old recording's arm.command (version 1, knots), read with the arm's joint ranges."""
    cmd = knots_sample(NOW)
    dec = decoder(older=True)
    at_limit = replace(cmd, q=(3.0,) * len(cmd.q))
    assert dec.decode(encode(at_limit), NOW) == at_limit
    q = list(cmd.q)
    q[7 * 30 + 4] = 3.0001  # joint 5 of knot 30: no margin for a command
    assert dec.decode(forged(cmd, q=q), NOW) is None
    assert dec.last_error.startswith("joint_limits: q: joint 5")
    state = SAMPLES["arm.state"]  # a measured position has the margin
    assert dec.decode(forged(state, q=[0.0] * 6 + [3.0 + 0.049]), NOW) is not None
    assert dec.decode(forged(state, q=[0.0] * 6 + [3.0 + 0.051]), NOW) is None


def test_unset_times_and_unknown_kinds():
    dec = decoder()
    recover = replace(SAMPLES["arm.command"], kind="recover", cause="recovery", t_hit=0.0, ball_id=0, plan_id=0,
                      plan_t_capture=0.0)  # fmt: skip
    assert dec.decode(encode(recover), NOW) == recover  # t_hit 0: not a strike
    assert dec.decode(forged(SAMPLES["ball.observation"], t=0.0), NOW) is None  # an observation's time is no option
    assert dec.decode(forged(SAMPLES["arm.command"], kind="dance"), NOW) is None
    assert dec.decode(forged(SAMPLES["arm.command"], kind="hold"), NOW) is None  # a kind of version 1 only
    assert dec.decode(forged(SAMPLES["arm.command"], intent_id=0), NOW) is None  # every intent has its number
    assert dict(dec.dropped) == {"stale": 1, "invalid": 3}


def test_invalid_utf8_negative_counters_and_long_lists_are_drops():
    dec = decoder()
    body = msgpack.unpackb(encode(SAMPLES["fsm.state"])[1], raw=False)
    raw = msgpack.packb({**body, "reason": "\udcff"}, use_bin_type=True, unicode_errors="surrogatepass")
    assert dec.decode([b"fsm.state", raw], NOW) is None
    assert dec.decode(forged(SAMPLES["sys.heartbeat"], counters={"received": -1}), NOW) is None
    assert dec.decode(forged(SAMPLES["ball.observation"], cameras=["c"] * 17), NOW) is None
    assert dec.decode(forged(SAMPLES["ball.track"], covariance=[0.0] * 82)) is None
    assert dec.decode(forged(SAMPLES["sys.heartbeat"], counters={f"k{i}": 0 for i in range(257)}), NOW) is None
    assert dict(dec.dropped) == {"not_utf8": 1, "invalid": 4}
    n = 5001  # an old recording's arm.command of more knots than version 1 carried
    old = dict(knots_body(NOW), times=[NOW + k * 1e-4 for k in range(n)], q=[0.0] * 7 * n)
    reader = decoder(older=True)
    assert reader.decode(frames_of("arm.command", knots_body(NOW)), NOW) is not None
    assert reader.decode(frames_of("arm.command", old), NOW) is None and sum(reader.dropped.values()) == 1


def test_without_the_receivers_clock_times_are_not_judged():
    """A recording's reader has no `now`: its messages keep their times."""
    dec = Decoder()
    old = replace(SAMPLES["ball.observation"], t=1.0, t_capture=1.0)
    assert dec.decode(encode(old)) == old
    assert dec.decode(encode(old), NOW) is None and dec.dropped["stale"] == 1


def test_the_limits_are_the_configs_and_the_arm_takes_the_urdf_joint_ranges(cfg):
    assert cfg.limits == EdgeLimits()
    assert edge_check(cfg, ["ball.observation"]).joints is None
    joints = edge_check(cfg, ["arm.command"]).joints
    assert joints is not None and len(joints.q_min) == 7
    assert all(lo < hi for lo, hi in zip(joints.q_min, joints.q_max, strict=True))


def test_every_topic_bounds_every_list_it_carries():
    """A list's length is bounded where it is declared (the body's 1 MiB bounds the rest), in the
    older versions a recording's reader takes too."""
    for cls in [*TOPICS.values(), *OLDER.values()]:
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            args = typing.get_args(hints[f.name])
            if typing.get_origin(hints[f.name]) is dict or (args and args[-1] is Ellipsis):
                assert f.metadata.get("length") or f.metadata.get("max_length"), f"{cls.topic}.{f.name}"


# -- the forged messages of the reliability trials, each of which killed a service ------------


@pytest.fixture(scope="module")
def fsm_edge(cfg):
    return Edge.of(FsmNode(cfg), cfg, ["plan.reply"])


def _request(edge: Edge, now: float) -> PlanRequest:
    pred = replace(SAMPLES["ball.prediction"], t=now, t_capture=now, t_hit=now + 0.44, ball_id=int(now))
    out = edge.send(pred, now)
    requests = [m for m in out if isinstance(m, PlanRequest)]
    assert requests, f"no plan request: {out}"
    return requests[0]


@pytest.mark.parametrize(
    ("changes", "reason"),
    [({"racket_normal": [0.0, 0.0, 0.0]}, "not_unit"), ({"t_hit": 1e300}, "future")],
    ids=["normal_0_0_0_svd_did_not_converge", "t_hit_1e300_overflow"],
)
def test_a_forged_plan_reply_never_reaches_the_fsm(fsm_edge, changes, reason):
    now = NOW + 10.0 * len(fsm_edge.decoder.dropped) + 5.0 * fsm_edge.handled
    req = _request(fsm_edge, now)
    reply = replace(SAMPLES["plan.reply"], request_id=req.request_id, t_hit=now + 0.44, t_capture=now)
    before = fsm_edge.decoder.dropped[reason]
    assert fsm_edge.deliver(forged(reply, **changes), now + 0.01) == []
    assert fsm_edge.decoder.dropped[reason] == before + 1
    fsm_edge.tick(now + 0.3)  # the fsm lives on: the plan times out and the ball is let go


def test_an_observation_at_1e150_never_reaches_the_tracker(cfg):
    edge = Edge.of(TrackerNode(cfg), cfg)
    obs = SAMPLES["ball.observation"]
    for k in range(8):
        t = NOW + 0.005 * k
        assert edge.deliver(forged(obs, t=1e150 + k, t_capture=t), t) == []
        assert edge.deliver(forged(obs, p=[1e150, 1.0, 0.3], t=t, t_capture=t), t) == []
    assert edge.decoder.dropped == {"future": 8, "outside_room": 8}
    for k in range(8):  # and it tracks a real ball afterwards
        t = NOW + 1.0 + 0.005 * k
        edge.send(BallObservation(t=t, p=(0.0, 1.0 - 5.0 * 0.005 * k, 0.3), cameras=("ca", "cb"), residual_px=0.2), t)
    assert edge.node.counters()["tracks"] == 1
