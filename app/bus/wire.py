"""msgpack wire format: frames [topic, body]; body is a map with its topic's schema version (_v) and topic (_topic).

Each topic has its version (`Message.version`); a recording names the set's (SCHEMA_VERSION).
A reader of recordings (`Decoder(older=True)`) also takes the older versions app/bus/legacy.py
keeps; the live bus takes only the current one.

Decoding never raises: a malformed, truncated, wrong-typed or non-finite message is dropped
and counted by reason, and so is a well-typed one that means nothing (app/bus/meaning.py: a
ball outside the room, a time far from the receiver's clock, a racket normal that is not a
unit vector...), so a service loop only ever sees valid, typed, physical messages.

Why msgspec: every message of every service passes here, and on two cores the per-message
cost is a large part of the budget. The body is decoded by msgspec (C) into a Struct generated
from the message's dataclass (app/schema.py `wire_struct`): the types and `param(...)` bounds
become msgspec constraints, checked while decoding, so one pass over the bytes does what
msgpack.unpackb plus `build` do. Only a message that pass refuses is decoded again the checked
way (`checked_decode`: msgpack, then `build`), which names the reason and the first bad key.
Encoding is msgspec's encoder on the message's fields, stamped without building a new message.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from typing import Any

import msgpack
import msgspec
import numpy as np

from ttbot.bus.legacy import OLDER
from ttbot.bus.meaning import MeaningCheck
from ttbot.bus.messages import TOPICS, Message
from ttbot.errors import SchemaError
from ttbot.schema import build, from_wire, wire_struct

SCHEMA_VERSION = 2  # the set of topic versions a recording holds (2: arm.command is a strike intent)
READABLE_VERSIONS = (1, 2)  # recordings of these sets are read (1: arm.command's knots, app/bus/legacy.py)
MAX_BODY_BYTES = 1 << 20  # larger bodies are dropped unread
ENVELOPE = (("_v", Any, None), ("_topic", Any, None))  # compared as checked_decode does: == its version, == the topic


def _plain(value: Any) -> Any:
    """msgspec's hook for what it does not encode itself: numpy values, as Python's."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise NotImplementedError(f"{type(value).__name__} has no msgpack form")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_plain)


def encode(msg: Message) -> list[bytes]:
    """Frames [topic, body] of a message."""
    return _frames(msg, msg.__dict__.copy())


def encode_stamped(msg: Message, seq: int, src: str, t_sent: float) -> list[bytes]:
    """The frames of `stamp(msg, seq, src, t_sent)`, without making that message."""
    body = msg.__dict__.copy()
    body["seq"], body["src"], body["t_sent"] = seq, src, t_sent
    return _frames(msg, body)


def _frames(msg: Message, body: dict[str, Any]) -> list[bytes]:
    # body: the message's fields in their order (a dataclass's __dict__), as to_plain gave them;
    # a copy of the dict costs a third of building one
    body["_v"] = msg.version
    body["_topic"] = msg.topic
    return [msg.topic.encode(), _ENCODER.encode(body)]


def stamp(msg: Message, seq: int, src: str, t_sent: float) -> Message:
    """The message with the publisher's sequence number, source and send time [s]."""
    return replace(msg, seq=seq, src=src, t_sent=t_sent)


class _Topic:
    """One topic's fast decoding: msgspec into its generated Struct, then the dataclass."""

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls
        self.topic = cls.topic
        self.decode_struct = msgspec.msgpack.Decoder(wire_struct(cls, ENVELOPE)).decode
        self.make = from_wire(cls)

    def decode(self, body: bytes) -> Message | None:
        """The message of body; None or an exception if the checks of `build` would refuse it."""
        values = msgspec.structs.asdict(self.decode_struct(body))
        if values.pop("_v") != self.cls.version or values.pop("_topic") != self.topic:
            return None
        return self.make(values)


_BY_FRAME = {topic.encode(): _Topic(cls) for topic, cls in TOPICS.items()}
_OLDER_BY_FRAME: dict[bytes, list[_Topic]] = {}
for (_topic, _), _cls in OLDER.items():
    _OLDER_BY_FRAME.setdefault(_topic.encode(), []).append(_Topic(_cls))


def checked_decode(cls: type[Message], body: bytes) -> Message | tuple[str, str]:
    """The `cls` the checked way (msgpack, then `build`) makes of body, or why it refuses:
    (reason, detail), naming the first bad key. What the fast way must agree with."""
    try:
        data: Any = msgpack.unpackb(body, raw=False, strict_map_key=True)
    except UnicodeDecodeError as err:
        return "not_utf8", str(err)
    except Exception as err:  # msgpack raises a dozen types for bad bytes; all mean "drop"
        return "malformed", f"{type(err).__name__}: {err}"
    if not isinstance(data, dict):
        return "malformed", f"body is a {type(data).__name__}, expected a map"
    if data.pop("_v", None) != cls.version:
        return "schema_version", f"expected version {cls.version}"
    if data.pop("_topic", None) != cls.topic:
        return "topic_mismatch", f"body does not say {cls.topic}"
    try:
        return build(cls, data)
    except SchemaError as err:
        return "invalid", str(err)
    except (TypeError, ValueError, OverflowError, RecursionError) as err:  # a value no rule foresaw
        return "invalid", f"{type(err).__name__}: {err}"


def _older(topic_frame: bytes, body: bytes) -> tuple[Message | None, type[Message] | None]:
    """The message of body in an older version of its topic, or None and the older class whose
    version the body says it is (None: no older version of it), which names why it is refused."""
    for plan in _OLDER_BY_FRAME.get(bytes(topic_frame), ()):
        try:
            msg = plan.decode(body)
        except Exception:  # this version, but refused: the checked way of this version names why
            msg = None
        if msg is not None:
            return msg, None
        said = checked_decode(plan.cls, body)
        if not (isinstance(said, tuple) and said[0] == "schema_version"):
            return None, plan.cls
    return None, None


class Decoder:
    """Frames -> typed messages; counts what it drops, by reason, and keeps the last error.

    `check` says what a message must mean (the default limits, no joint ranges, if not given);
    `older`: also the older versions of a topic that app/bus/legacy.py keeps (a recording's reader)."""

    def __init__(self, check: MeaningCheck | None = None, older: bool = False) -> None:
        self.check = check or MeaningCheck()
        self.older = older
        self.dropped: Counter[str] = Counter()
        self.decoded = 0
        self.last_error = ""

    def _drop(self, reason: str, detail: str) -> None:
        self.dropped[reason] += 1
        self.last_error = f"{reason}: {detail}"

    def decode(self, frames: list[bytes], now: float | None = None) -> Message | None:
        """The message of frames, or None (counted); its times are checked against the
        receiver's clock `now` [s] when given."""
        if len(frames) != 2:
            self._drop("framing", f"{len(frames)} frames, expected 2")
            return None
        topic_frame, body = frames
        plan = _BY_FRAME.get(topic_frame if type(topic_frame) is bytes else bytes(topic_frame))
        if plan is None:
            self._drop("unknown_topic", repr(topic_frame[:40]))
            return None
        if len(body) > MAX_BODY_BYTES:
            self._drop("too_large", f"{len(body)} bytes")
            return None
        try:
            msg = plan.decode(body)
        except Exception as err:  # msgspec's errors, or __post_init__'s: the checked way says which
            msg, refused = None, err
        else:
            refused = None
        cls = plan.cls
        if msg is None and self.older:
            msg, older_cls = _older(topic_frame, body)
            cls = older_cls or cls
        if msg is None:
            # rare (a bad message): the checked way names the reason; should it accept what
            # msgspec refused, the message is still dropped, with msgspec's reason
            why = checked_decode(cls, body)
            self._drop(*(why if isinstance(why, tuple) else ("invalid", f"{type(refused).__name__}: {refused}")))
            return None
        meaningless = self.check(msg, now)
        if meaningless is not None:
            self._drop(*meaningless)
            return None
        self.decoded += 1
        return msg
