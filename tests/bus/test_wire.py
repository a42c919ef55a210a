"""Wire format: every topic round-trips; bad bytes and mutated messages are dropped and counted."""

from __future__ import annotations

import math

import msgpack
from hypothesis import given, settings
from hypothesis import strategies as st

from ttbot.bus.legacy import ArmTrajectoryV1
from ttbot.bus.messages import (
    TOPICS,
    ArmCommand,
    ArmLease,
    ArmState,
    BallLanding,
    BallObservation,
    BallPrediction,
    BallTrack,
    FsmState,
    Heartbeat,
    Message,
    PlanReply,
    PlanRequest,
    SimEvent,
    SimTruth,
)
from ttbot.bus.wire import Decoder, checked_decode, encode, stamp

PREDICTION = BallPrediction(
    t=10.0,
    ball_id=3,
    t_hit=10.4,
    p_hit=(0.1, -1.2, 0.3),
    v_in=(0.2, -5.0, 1.0),
    w_in=(0.0, 30.0, 0.0),
    covariance=tuple(float(i == j) * 1e-4 for i in range(6) for j in range(6)),
    t_capture=9.99,
)
SAMPLES: list[Message] = [
    BallObservation(t=1.0, p=(0.1, 0.2, 0.3), cameras=("ca", "cb"), residual_px=0.4, t_capture=1.0),
    BallTrack(t=1.0, ball_id=1, state=(0.0,) * 6, covariance=(0.0,) * 36),
    PREDICTION,
    BallLanding(t=2.0, ball_id=3, p=(0.0, 0.75, 0.0), on_table=True),
    PlanRequest(request_id=7, prediction=PREDICTION, mode="competitive"),
    PlanReply(request_id=7, ok=False, reason="net"),
    PlanReply(request_id=8, ok=True, cid=0.6065, p_target=(0.0, 0.45, 0.0), v_out=(0.0, 5.0, 1.5)),
    ArmCommand(
        kind="strike",
        cause="plan",
        intent_id=1,
        t_hit=10.4,
        ball_id=3,
        plan_id=8,
        plan_t_capture=9.99,
        p_hit=(0.1, -1.2, 0.3),
        racket_normal=(0.0, 0.6, 0.8),
        racket_velocity=(0.0, 3.0, 1.0),
    ),
    ArmState(t=1.0, q=(0.1,) * 7, dq=(0.0,) * 7, drive_states=("operation_enabled",) * 7),
    ArmLease(t=1.0, state="striking"),
    FsmState(t=1.0, state="tracking", previous="waiting", reason="ball seen"),
    Heartbeat(service="tracker", t=1.0, state="running", counters={"decoded": 3, "dropped": 0}),
    SimTruth(t=1.0, ball_id=1, p=(0.0, 1.0, 0.3), v=(0.0, -5.0, 0.0), w=(0.0, 0.0, 0.0)),
    SimEvent(t=1.0, kind="landed", rally=1, returns=2, ball_id=4, p=(0.1, 0.8, 0.02), on_opponent_half=True),
]
# arm.command version 1: an old fsm's stroke, sampled into knots (read from old recordings only)
KNOTS = ArmTrajectoryV1(kind="strike", cause="plan", t_hit=10.4, ball_id=3, plan_id=8, p_hit=(0.1, -1.2, 0.3),
                        times=(10.0, 10.2, 10.4), q=(0.1,) * 21)  # fmt: skip


def test_every_topic_has_a_sample_and_round_trips_with_its_envelope():
    assert {m.topic for m in SAMPLES} == set(TOPICS)
    dec = Decoder()
    for i, msg in enumerate(SAMPLES):
        sent = stamp(msg, seq=i + 1, src="test", t_sent=100.0 + i)
        assert dec.decode(encode(sent)) == sent
    assert dec.decoded == len(SAMPLES) and not dec.dropped


def body_of(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg)[1], raw=False)


def frames_of(topic: str, body: object) -> list[bytes]:
    return [topic.encode(), msgpack.packb(body, use_bin_type=True)]


def test_non_finite_values_are_dropped_as_invalid():
    dec = Decoder()
    for bad in (math.nan, math.inf, -math.inf):
        body = body_of(PREDICTION)
        body["p_hit"][1] = bad
        assert dec.decode(frames_of("ball.prediction", body)) is None
    assert dec.dropped["invalid"] == 3


def test_truncated_message_is_dropped_as_malformed():
    dec = Decoder()
    topic, body = encode(PREDICTION)
    for cut in (1, len(body) // 2, len(body) - 1):
        assert dec.decode([topic, body[:cut]]) is None
    assert dec.dropped["malformed"] == 3


def test_each_kind_of_bad_envelope_has_its_own_reason():
    dec = Decoder()
    body = body_of(PREDICTION)
    assert dec.decode([b"ball.prediction"]) is None
    assert dec.decode([b"no.such.topic", encode(PREDICTION)[1]]) is None
    assert dec.decode(frames_of("ball.prediction", {**body, "_v": BallPrediction.version + 1})) is None
    assert dec.decode(frames_of("ball.landing", body)) is None
    assert dec.decode(frames_of("ball.prediction", [1, 2, 3])) is None
    assert dec.decode(frames_of("ball.prediction", {**body, "extra": 1})) is None
    assert dict(dec.dropped) == {
        "framing": 1,
        "unknown_topic": 1,
        "schema_version": 1,
        "topic_mismatch": 1,
        "malformed": 1,
        "invalid": 1,
    }
    assert dec.last_error.startswith("invalid: extra: expected one of the keys")


def test_cross_field_rules_are_checked_on_decode():
    dec = Decoder()
    track = next(m for m in SAMPLES if isinstance(m, BallTrack))
    body = body_of(track)
    body["covariance"] = body["covariance"][:-1]
    assert dec.decode(frames_of("ball.track", body)) is None
    assert "covariance: expected 36 values" in dec.last_error
    old = body_of(KNOTS)  # a recording's version-1 arm.command: 7 joint values per knot
    assert Decoder(older=True).decode(frames_of("arm.command", old)) == KNOTS
    old["q"] = old["q"][:-1]
    dec = Decoder(older=True)
    assert dec.decode(frames_of("arm.command", old)) is None and dict(dec.dropped) == {"invalid": 1}
    assert dec.last_error == "invalid: q: expected 21 values (7 per knot), found 20"  # its own version's reason
    why = checked_decode(ArmTrajectoryV1, msgpack.packb(old))
    assert why == ("invalid", "q: expected 21 values (7 per knot), found 20")


def test_on_the_live_bus_an_old_fsms_knots_are_dropped_as_another_version_and_a_recordings_reader_reads_them():
    """An arm must never take a stroke an old fsm sampled: a version-1 arm.command (knots) is
    dropped as schema_version by the live decoder; the recordings' reader decodes it as it was."""
    live = Decoder()
    assert live.decode(encode(KNOTS)) is None
    assert dict(live.dropped) == {"schema_version": 1} and live.last_error == "schema_version: expected version 2"
    reader = Decoder(older=True)
    got = reader.decode(encode(KNOTS))
    assert type(got) is ArmTrajectoryV1 and got == KNOTS and reader.decoded == 1 and not reader.dropped
    intent = next(m for m in SAMPLES if isinstance(m, ArmCommand))
    for dec in (live, reader):  # the current version is read by both
        assert type(dec.decode(encode(intent))) is ArmCommand
    assert body_of(KNOTS)["_v"] == 1 and body_of(intent)["_v"] == 2  # each topic's version on the wire
    assert all(body_of(m)["_v"] == 1 for m in SAMPLES if not isinstance(m, ArmCommand))


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=600), st.sampled_from(sorted(TOPICS)))
def test_random_bytes_never_raise(data, topic):
    dec = Decoder()
    msg = dec.decode([topic.encode(), data])
    assert msg is None or isinstance(msg, TOPICS[topic])
    assert dec.decoded + sum(dec.dropped.values()) == 1


plain_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.binary(max_size=8),
    st.lists(st.floats(), max_size=40),
    st.dictionaries(st.text(max_size=5), st.integers(-(2**63), 2**64 - 1), max_size=3),
)


@settings(max_examples=600, deadline=None)
@given(st.sampled_from([*SAMPLES, KNOTS]), st.data())
def test_mutated_messages_are_decoded_or_dropped_never_raised(sample, data):
    body = body_of(sample)
    key = data.draw(st.sampled_from(sorted(body)), label="key")
    action = data.draw(st.sampled_from(["replace", "delete", "add"]), label="action")
    if action == "delete":
        del body[key]
    elif action == "add":
        body[data.draw(st.text(min_size=1, max_size=6), label="new key")] = data.draw(plain_values)
    else:
        body[key] = data.draw(plain_values, label="value")
    dec = Decoder(older=isinstance(sample, ArmTrajectoryV1))  # an old version: a recording's reader
    msg = dec.decode(frames_of(sample.topic, body))
    if msg is None:
        assert sum(dec.dropped.values()) == 1 and dec.last_error
    else:
        assert isinstance(msg, type(sample))
        assert dec.decode(encode(msg)) == msg


def test_a_long_trajectory_with_one_bad_knot_is_dropped_naming_that_knot():
    """Long number lists (an old recording's knots) are checked at once; a bad element is dropped and
    the checked way still gives it its own precise error."""
    n = 200
    good = ArmTrajectoryV1(kind="strike", t_hit=1.0, times=tuple(0.004 * k for k in range(n)), q=(0.1,) * (7 * n))
    dec = Decoder(older=True)
    assert dec.decode(encode(good)) == good
    for bad in (math.nan, True, "x"):
        body = body_of(good)
        body["q"][1234] = bad
        assert dec.decode(frames_of("arm.command", body)) is None
        why = checked_decode(ArmTrajectoryV1, msgpack.packb(body))
        assert isinstance(why, tuple) and why[0] == "invalid" and why[1].startswith("q[1234]")
    assert dec.decoded == 1 and sum(dec.dropped.values()) == 3
