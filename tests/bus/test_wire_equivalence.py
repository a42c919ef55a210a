"""The fast decoder (msgspec into Structs generated from the dataclasses, app/schema.py
`wire_struct`) against the checked decoder (app/bus/wire.py `checked_decode`: msgpack, then
app/schema.py `build`; then the meaning check): the same accept or drop, with the same reason and
error, and the same message (values and types) when accepted; and the encoder's bytes are
msgpack's packing of the message's plain fields with the envelope."""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, get_args, get_origin

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fuzz_messages import Mutator, body_of, frames_of, samples
from ttbot.bus.messages import TOPICS, BallObservation, BallPrediction, Heartbeat, Message
from ttbot.bus.wire import Decoder, checked_decode, encode, encode_stamped, stamp
from ttbot.errors import SchemaError
from ttbot.schema import build, param, to_plain, wire_struct
from ttbot.settings import edge_check, load_config

T0 = 1.0e6  # the receiver's clock [s]
VERSIONS = sorted({cls.version for cls in TOPICS.values()})  # the topics' versions on the wire (1, 2)
CHECK = edge_check(load_config(), list(TOPICS))  # with the arm's joint ranges, as the services check
SAMPLES = samples(T0)


def reference(frames: list[bytes], now: float | None) -> Message | str:
    """The checked decoder: `checked_decode`, then the meaning check; a drop as its error line."""
    topic, body = frames
    got = checked_decode(TOPICS[topic.decode()], body)
    if isinstance(got, tuple):
        return f"{got[0]}: {got[1]}"
    meaningless = CHECK(got, now)
    return got if meaningless is None else f"{meaningless[0]}: {meaningless[1]}"


def assert_same(frames: list[bytes], now: float | None = T0) -> Message | str:
    """Both decoders give the same answer for frames; that answer."""
    dec = Decoder(CHECK)
    msg = dec.decode(frames, now)
    ref = reference(frames, now)
    if isinstance(ref, str):
        assert msg is None, f"the checked decoder dropped it ({ref}), the fast one let in {msg}"
        assert dec.last_error == ref and sum(dec.dropped.values()) == 1
    else:
        assert msg is not None, f"the checked decoder let it in, the fast one dropped it: {dec.last_error}"
        assert repr(msg) == repr(ref) and msg == ref  # repr too: 1 == 1.0, but a float field holds 1.0
        assert encode(msg) == encode(ref)  # the same fields in the same order: re-sent the same
        assert dec.decoded == 1
    return ref


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_the_fuzz_generators_bodies_get_the_checked_decoders_decisions(topic):
    """The bodies the 10^5-message fuzz of the services feeds them (extreme, wrong-typed,
    missing and unknown keys, huge lists, cut and flipped bytes), 2000 per topic."""
    mutator = Mutator(np.random.default_rng(sum(map(ord, topic))), T0)
    kept = dropped = 0
    for k in range(2000):
        now = T0 + k * 0.0005
        body = mutator.body(topic, now, changes=0) if k % 10 == 0 else None
        frames = frames_of(topic, body) if body is not None else mutator.frames(topic, now)
        if isinstance(assert_same(frames, now), str):
            dropped += 1
        else:
            kept += 1
    assert kept >= 200 and dropped >= 1000  # both sides of the decision were exercised


def _key_paths(body: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for key, value in body.items():
        out.append((*prefix, key))
        if isinstance(value, dict):
            out.extend(_key_paths(value, (*prefix, key)))
    return out


def _set(body: dict, path: tuple, value: Any) -> None:
    for key in path[:-1]:
        body = body[key]
    body[path[-1]] = value


plain_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e300, 1e300),
    st.text(max_size=300),
    st.binary(max_size=8),
    st.lists(st.one_of(st.floats(), st.integers(-(2**63), 2**64 - 1), st.booleans()), max_size=40),
    st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=7),
    st.dictionaries(st.text(max_size=5), st.integers(-(2**63), 2**64 - 1), max_size=3),
    st.sampled_from([*VERSIONS, *map(float, VERSIONS), True, *sorted(TOPICS)]),
)


@settings(max_examples=1500, deadline=None)
@given(st.sampled_from(sorted(SAMPLES)), st.data())
def test_mutated_bodies_get_the_checked_decoders_decisions(topic, data):
    """Any key (the envelope's and a nested message's too) replaced, deleted or added, or one
    element of a list replaced, by values of every msgpack type."""
    body = body_of(SAMPLES[topic])
    for _ in range(data.draw(st.integers(1, 3), label="changes")):
        path = data.draw(st.sampled_from(_key_paths(body)), label="key")
        action = data.draw(st.sampled_from(["replace", "delete", "add", "element"]), label="action")
        parent = body
        for key in path[:-1]:
            parent = parent[key]
        if action == "delete":
            parent.pop(path[-1], None)
        elif action == "add":
            parent[data.draw(st.text(min_size=1, max_size=6), label="new key")] = data.draw(plain_values)
        elif action == "element" and isinstance(parent.get(path[-1]), list) and parent[path[-1]]:
            i = data.draw(st.integers(0, len(parent[path[-1]]) - 1), label="index")
            parent[path[-1]][i] = data.draw(plain_values, label="element")
        elif path[-1] in parent:
            parent[path[-1]] = data.draw(plain_values, label="value")
    assert_same(frames_of(topic, body))


def _float_positions(value: Any, path: tuple = ()) -> list[tuple]:
    """The path of every float in a body, list elements and nested tables included."""
    if isinstance(value, dict):
        return [p for k, v in value.items() if not k.startswith("_") for p in _float_positions(v, (*path, k))]
    if isinstance(value, list):
        return [p for i, v in enumerate(value) for p in _float_positions(v, (*path, i))]
    return [path] if type(value) is float else []


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_nan_and_inf_in_any_float_are_dropped_as_invalid(topic):
    positions = _float_positions(body_of(SAMPLES[topic]))
    assert positions
    for path in positions:
        for bad in (math.nan, math.inf, -math.inf):
            body = body_of(SAMPLES[topic])
            _set(body, path, bad)
            assert assert_same(frames_of(topic, body)).startswith("invalid: "), (path, bad)


def _leaf_fields(cls: type, prefix: tuple = ()) -> list[tuple[tuple, Any, Any]]:
    """(path, type, param metadata) of every field of cls, a nested message's fields included."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in fields(cls):
        tp = hints[f.name]
        if is_dataclass(tp):
            out.extend(_leaf_fields(tp, (*prefix, f.name)))
        else:
            out.append(((*prefix, f.name), tp, f.metadata))
    return out


WRONG_TYPES = {
    float: [True, False, "1.0", None, b"1", [1.0], {"x": 1.0}],
    int: [True, False, 1.0, "1", None, [1], 2**63, 2**64 - 1],  # msgpack carries up to uint64
    str: [1, 1.0, True, None, b"text", ["a"]],
    bool: [1, 0, 1.0, "true", None],
}


def _bad_values(tp: Any, meta: Any) -> list[Any]:
    """Values the schema refuses for a field of type tp with bounds meta (a few may be taken)."""
    origin = get_origin(tp)
    if tp in WRONG_TYPES:
        out = list(WRONG_TYPES[tp])
        for key, step in (("ge", -1), ("gt", 0), ("le", 1), ("lt", 0)):
            if meta.get(key) is not None:
                edge = meta[key]
                out.append(edge + step if tp is int else (math.nextafter(edge, step * math.inf) if step else edge))
        if tp is str and meta.get("max_length") is not None:
            out.append("x" * (meta["max_length"] + 1))
        return out
    if origin is tuple or origin is list:
        args = get_args(tp)
        n = len(args) if args and args[-1] is not Ellipsis else meta.get("length") or meta.get("max_length")
        out = ["not a list", 1.0, None, [True] * (n or 1), [None] * (n or 1)]
        if n is not None:
            out += [[0.0] * (n + 1)]
        if meta.get("length") or (args and args[-1] is not Ellipsis):
            out.append([0.0] * (n - 1))
        if meta.get("min_length"):
            out.append([0.0] * (meta["min_length"] - 1))
        return out
    if origin is dict:
        longest = meta.get("max_length")
        return [[], "x", {"a": -1}, {"a": 1.5}, {"a": True}, {1: 1}, {f"k{i}": 0 for i in range(longest + 1)}]
    return ["not one of the choices", 1, None]  # a Literal


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_wrong_types_out_of_bound_numbers_and_too_long_lists_are_dropped_as_the_checked_decoder_drops_them(topic):
    """Every field: bool for an int or a float, str for a number, floats for ints, ints past
    int64 or below a bound, numbers just past each bound, lists one too long or too short,
    strings and tables one over their bounds."""
    for path, tp, meta in _leaf_fields(TOPICS[topic]):
        for bad in _bad_values(tp, meta):
            body = body_of(SAMPLES[topic])
            _set(body, path, bad)
            assert assert_same(frames_of(topic, body)).startswith(("invalid: ", "malformed: ")), (path, bad)


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_ints_for_floats_are_let_in_as_floats_and_each_bound_itself_is_let_in(topic):
    for path, tp, meta in _leaf_fields(TOPICS[topic]):
        if tp is not float:
            continue
        for value in (0, 1, 2**63 - 1, 2**64 - 1, *(meta[k] for k in ("ge", "le") if meta.get(k) is not None)):
            body = body_of(SAMPLES[topic])
            _set(body, path, value)
            got = assert_same(frames_of(topic, body))
            if not isinstance(got, str):
                v: Any = got
                for key in path:
                    v = getattr(v, key)
                assert type(v) is float and v == value


def test_the_envelope_is_read_as_the_checked_decoder_reads_it():
    body = body_of(SAMPLES["ball.prediction"])
    version = BallPrediction.version  # 1: its topic's version, not the recording set's
    cases = [
        ({"_v": version + 1}, "schema_version"),
        ({"_v": version - 1}, "schema_version"),
        ({"_v": None}, "schema_version"),
        ({"_v": "1"}, "schema_version"),
        ({"_topic": "ball.track"}, "topic_mismatch"),
        ({"_topic": b"ball.prediction"}, "topic_mismatch"),
        ({"_v": float(version)}, None),  # == 1: the checked decoder lets these in, so does the fast one
        ({"_v": True}, None),
    ]
    for change, reason in cases:
        got = assert_same(frames_of("ball.prediction", {**body, **change}))
        assert (got.split(":")[0] if isinstance(got, str) else None) == reason, change
    command = body_of(SAMPLES["arm.command"])  # version 2: True (== 1) and 1 are another version
    for change, reason in (({"_v": 1}, "schema_version"), ({"_v": True}, "schema_version"), ({"_v": 2.0}, None)):
        got = assert_same(frames_of("arm.command", {**command, **change}))
        assert (got.split(":")[0] if isinstance(got, str) else None) == reason, change
    for missing, reason in (("_v", "schema_version"), ("_topic", "topic_mismatch"), ("t", "invalid")):
        short = {k: v for k, v in body.items() if k != missing}
        assert assert_same(frames_of("ball.prediction", short)).startswith(reason)
    request = body_of(SAMPLES["plan.request"])
    request["prediction"]["_v"] = BallPrediction.version  # a nested message carries no envelope
    assert assert_same(frames_of("plan.request", request)).startswith("invalid: prediction._v")
    request = body_of(SAMPLES["plan.request"])
    request["prediction"]["spare"] = 0.0
    assert assert_same(frames_of("plan.request", request)).startswith("invalid: prediction.spare")


def test_bad_bytes_get_the_checked_decoders_reasons():
    sample = body_of(SAMPLES["ball.observation"])
    topic, body = encode(SAMPLES["ball.observation"])
    cases = {
        "malformed": [body[:-1], body + b"\x00", b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb({1: 2})],
        # a camera's name as bytes that are not UTF-8: cut, a surrogate, overlong, past U+10FFFF
        "not_utf8": [body.replace(b"\xa2ca", b"\xa2" + bad) for bad in (b"\xff\xfe", b"\xed\xa0", b"\xc0\xaf")]
        + [body.replace(b"\xa2ca", b"\xa4\xf4\x90\x80\x80")],
        "invalid": [
            msgpack.packb({**sample, "cameras": [b"ca"]}, use_bin_type=True),
            msgpack.packb({**sample, b"t": 1.0}, use_bin_type=True),  # a key as bytes
            msgpack.packb({**sample, "t": msgpack.ExtType(1, b"x")}),
            msgpack.packb({**sample, "t": msgpack.Timestamp(1, 0)}, datetime=False),
        ],
    }
    for reason, bodies in cases.items():
        for bad in bodies:
            assert assert_same([topic, bad]).startswith(reason + ":"), bad


def test_single_precision_floats_are_read_as_the_checked_decoder_reads_them():
    for topic in sorted(TOPICS):
        body = body_of(SAMPLES[topic])
        assert not isinstance(assert_same(frames_of(topic, body)), str)
        short = msgpack.packb(body, use_single_float=True)  # float32 on the wire: 0.1 is 0.10000000149...
        assert assert_same([topic.encode(), short])
        for path in _float_positions(body)[:3]:
            _set(body, path, math.nan)
            assert assert_same([topic.encode(), msgpack.packb(body, use_single_float=True)]).startswith("invalid")


@pytest.mark.parametrize("topic", sorted(TOPICS))
def test_the_encoders_bytes_are_msgpacks_packing_of_the_plain_fields(topic):
    """Byte for byte what msgpack makes of to_plain and the envelope: the wire format is fixed, so
    a recording reads back in every checkout."""
    msg = SAMPLES[topic]
    body = {**to_plain(msg), "_v": TOPICS[topic].version, "_topic": topic}  # each topic's own version
    want = [topic.encode(), msgpack.packb(body, use_bin_type=True)]
    assert encode(msg) == want
    stamped = stamp(msg, seq=2**40, src="tracker", t_sent=T0 + 0.25)
    assert encode_stamped(msg, 2**40, "tracker", T0 + 0.25) == encode(stamped)
    assert Decoder(CHECK).decode(encode_stamped(msg, 2**40, "tracker", T0 + 0.25), T0) == stamped


def test_numpy_values_are_encoded_as_python_numbers():
    p = np.array([0.1, 0.2, 0.3])
    msg = BallObservation(
        t=np.float64(T0), p=tuple(p.astype(np.float32)), cameras=("ca",), residual_px=np.float32(0.5), seq=np.int64(3)
    )
    plain = Heartbeat(service="x", t=T0, state="running", counters={"n": np.int64(4), "a": np.uint8(1)})
    for m in (msg, plain):
        want = msgpack.packb({**to_plain(m), "_v": m.version, "_topic": m.topic}, use_bin_type=True)
        assert encode(m)[1] == want
        assert Decoder().decode(encode(m)) is not None


@dataclass(frozen=True)
class Inner:
    x: float = 0.0


@dataclass(frozen=True)
class InTuple:
    inner: tuple[Inner, ...] = ()


@dataclass(frozen=True)
class Either:
    x: int | str = 0


@dataclass(frozen=True)
class NotInInit:
    x: float = param(1.0, ge=0.0)
    y: float = field(default=0.0, init=False)


@dataclass(frozen=True)
class Bounded:
    a: float = param(0.5, gt=0.0, lt=1.0)
    b: int = param(3, gt=2.5, lt=10)  # an int above 2.5 is 3 or more; below 10, 9 or less
    c: tuple[float, ...] = param((1.0,), ge=1.0, le=2.0, min_length=1, max_length=3)
    d: float = param(1.0, ge=0.5, gt=0.75)  # both: the stricter holds
    e: dict[str, float] = param({}, le=0.0, max_length=2)


def test_shapes_the_wire_cannot_carry_are_refused_when_the_struct_is_made():
    for cls in (InTuple, Either, NotInInit):
        with pytest.raises(TypeError):
            wire_struct(cls)


def test_the_generated_struct_holds_every_bound_of_the_declaration():
    decode = msgspec.msgpack.Decoder(wire_struct(Bounded)).decode
    assert decode(msgpack.packb({"a": 0.5, "b": 3, "c": [1.0, 2.0], "d": 0.76, "e": {"x": -1.0}}))
    assert decode(msgpack.packb({})) == wire_struct(Bounded)()
    bad = [{"a": 0.0}, {"a": 1.0}, {"b": 2}, {"b": 10}, {"c": []}, {"c": [1.0] * 4}, {"c": [0.5]}, {"d": 0.75}]
    bad += [{"e": {"x": 0.5}}, {"e": {"x": -1.0, "y": -1.0, "z": -1.0}}, {"e": {"x": math.nan}}, {"f": 1}]
    for body in bad:
        with pytest.raises(msgspec.ValidationError):
            decode(msgpack.packb(body))
        with pytest.raises(SchemaError):
            build(Bounded, body)  # what the struct refuses, the checked way refuses
