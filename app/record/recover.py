"""`ttbot record recover`: a complete MCAP file from a recording that was cut off (SIGKILL, full disk).

The cut-off file is read record by record up to the first one that is incomplete or fails its
CRC; every complete chunk's messages, with their schemas, channels and metadata, are written
to a new file that the standard `mcap` reader reads. (The `mcap` command line has its own
`recover`; it is a Go binary no Python package ships, and the read loop here is a few lines
over the mcap library's own stream reader.)
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from io import FileIO
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Chunk, DataEnd, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from ttbot.record.session import METADATA, RecordingError, WriteThrough, check_start, check_version


@dataclass(frozen=True)
class Recovery:
    """What a recovery kept: messages and chunks, and where the source stopped being readable."""

    out: Path
    messages: int
    chunks: int
    complete_source: bool  # the source was closed properly (nothing was missing)
    kept_bytes: int  # the source's bytes up to the end of its last complete record
    source_bytes: int
    stop: str  # why reading stopped ("" when the source was complete)


class _Copy:
    """The records read so far, re-registered in a new file (ids kept as the source had them)."""

    def __init__(self, writer: Writer) -> None:
        self.writer = writer
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, int] = {}  # source channel id -> output channel id
        self.pending: dict[int, Channel] = {}
        self.messages = 0

    def take(self, record: object) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.pending[record.id] = record
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, record.metadata)
        elif isinstance(record, McapMessage):
            channel = self._channel(record.channel_id)
            if channel is not None:
                self.writer.add_message(
                    channel, log_time=record.log_time, data=record.data,
                    publish_time=record.publish_time, sequence=record.sequence,
                )  # fmt: skip
                self.messages += 1

    def _channel(self, source_id: int) -> int | None:
        if source_id in self.channels:
            return self.channels[source_id]
        channel = self.pending.pop(source_id, None)
        if channel is None:
            return None  # a message whose channel record was lost: nothing says what it is
        schema_id = 0
        schema = self.schemas.get(channel.schema_id)
        if schema is not None:
            schema_id = self.writer.register_schema(schema.name, schema.encoding, schema.data)
        self.channels[source_id] = self.writer.register_channel(
            channel.topic, channel.message_encoding, schema_id, channel.metadata
        )
        return self.channels[source_id]


def recover(src: Path, out: Path, chunk_size_bytes: int) -> Recovery:
    """Write every complete chunk of src to out (a new file; never one that exists)."""
    check_start(src)
    if out.resolve() == src.resolve():
        raise RecordingError(f"{out}: the recovered copy must be a new file, not the recording itself")
    try:
        raw = FileIO(out, "xb")
    except FileExistsError:
        raise RecordingError(f"{out}: exists already; give another --out (a recovery never overwrites)") from None
    except OSError as err:
        raise RecordingError(f"{out}: cannot create it: {err.strerror}") from None
    ok = False
    try:
        result = _copy(src, out, Writer(WriteThrough(raw), chunk_size=chunk_size_bytes))
        ok = True
        return result
    finally:
        raw.close()
        if not ok:
            out.unlink(missing_ok=True)


def _copy(src: Path, out: Path, writer: Writer) -> Recovery:
    copy = _Copy(writer)
    chunks, header, stop, complete = 0, None, "", False
    with open(src, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        kept = f.tell()
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    header = record
                    check_version(src, header, None)
                    writer.start(profile=header.profile, library=header.library)
                elif isinstance(record, Metadata) and record.name == METADATA:
                    check_version(src, header, record.metadata)
                    copy.take(record)
                elif isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                    for r in inner:
                        copy.take(r)
                    chunks += 1
                elif isinstance(record, DataEnd):
                    complete = True
                    break
                else:
                    copy.take(record)
                kept = f.tell()
            else:
                stop = "it ends with no summary or footer"
        except EndOfFile:
            stop = "it ends inside a record" if kept < src.stat().st_size else "it ends with no summary or footer"
        except (McapError, EOFError, ValueError, struct.error) as err:
            stop = f"{type(err).__name__}: {err}".rstrip(": ")
    if header is None:
        raise RecordingError(f"{src}: cut off inside its MCAP header: nothing to recover")
    writer.finish()
    return Recovery(out, copy.messages, chunks, complete, kept, src.stat().st_size, stop)
