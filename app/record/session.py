"""Session recordings: every bus message of a session in an MCAP file, and reading them back.

Messages are stored as they travel (msgpack bodies, message_encoding "msgpack"), one MCAP
channel per topic with a JSON-schema naming the dataclass fields; log time is the message's
capture time when it has one. Chunks are written straight to the file (unbuffered), so a
recorder killed by SIGKILL leaves a file whose complete chunks all read back: `read_session`
stops quietly at a cut-off chunk or summary and says so.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from app.bus.messages import TOPICS, Message
from app.bus.wire import Decoder, encode

PROFILE = "ttbot"


def _schema_of(topic: str) -> bytes:
    cls = TOPICS[topic]
    return json.dumps(
        {
            "title": cls.__name__,
            "type": "object",
            "properties": {f.name: {"description": str(f.type)} for f in fields(cls)},
        }
    ).encode()


class SessionWriter:
    """Append bus messages to an MCAP file."""

    def __init__(self, path: Path, chunk_size_bytes: int) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = open(path, "wb", buffering=0)  # noqa: SIM115 - lives as long as the writer
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes)
        self._writer.start(profile=PROFILE, library="ttbot")
        self._channels: dict[str, int] = {}
        self.written = 0

    def write(self, msg: Message, log_time_s: float) -> None:
        self.write_body(msg.topic, encode(msg)[1], log_time_s, msg.seq)

    def write_body(self, topic: str, body: bytes, log_time_s: float, seq: int = 0) -> None:
        """A message as it came off the bus (its msgpack body); topic must be a known one."""
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._writer.register_schema(TOPICS[topic].__name__, "jsonschema", _schema_of(topic))
            channel = self._writer.register_channel(topic, "msgpack", schema)
            self._channels[topic] = channel
        t_ns = int(log_time_s * 1e9)
        self._writer.add_message(channel, log_time=t_ns, data=body, publish_time=t_ns, sequence=seq)
        self.written += 1

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


@dataclass(frozen=True)
class Recorded:
    """One message read back, with its log time [s]."""

    log_time_s: float
    msg: Message


@dataclass
class SessionReader:
    """The messages of a recording, in file order; `truncated` says if the file was cut off."""

    path: Path
    truncated: bool = False
    detail: str = ""

    def __post_init__(self) -> None:
        self.decoder = Decoder()

    def __iter__(self) -> Iterator[Recorded]:
        channels: dict[int, str] = {}
        with open(self.path, "rb") as f:
            try:
                for record in StreamReader(f, validate_crcs=True).records:
                    if isinstance(record, Channel):
                        channels[record.id] = record.topic
                    elif isinstance(record, McapMessage) and record.channel_id in channels:
                        msg = self.decoder.decode([channels[record.channel_id].encode(), record.data])
                        if msg is not None:
                            yield Recorded(record.log_time / 1e9, msg)
                    elif isinstance(record, DataEnd):
                        return  # the end of the data section: the file was closed properly
            except (McapError, EOFError, ValueError, struct.error) as err:  # a file cut off mid-record
                self.truncated, self.detail = True, f"{type(err).__name__}: {err}"


def read_session(path: Path) -> list[Recorded]:
    return list(SessionReader(path))
