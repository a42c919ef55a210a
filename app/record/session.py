"""Session recordings: every bus message of a session in an MCAP file, and reading them back.

Messages are stored as they travel (msgpack bodies, message_encoding "msgpack"), one MCAP
channel per topic with a JSON-schema naming the dataclass fields; log time is the message's
receipt time. The header's profile is "ttbot" and a metadata record "ttbot" gives the wire
schema version, so a reader can tell a recording of another version from a broken one.

A closed recording is a complete MCAP file (summary, footer, end magic) that the standard
`mcap` reader reads. Every record batch goes to the OS as mcap's Writer hands it over (a
finished chunk is one write), so a recorder killed by SIGKILL leaves a file whose complete
chunks all read back: `SessionReader` stops quietly at a cut-off chunk and says so, and
`app/record/recover.py` turns such a file into a complete one. What a full disk refuses waits
in memory and goes first once it takes writes again (`Backlogged`): the file goes on as if the
disk had never been full, and closes complete.

A recorder never overwrites: a file name in use gets the next free "-2", "-3"... suffix
(`session_files` lists a session's files in order), so a restarted recorder adds a file.
"""

from __future__ import annotations

import errno
import json
import re
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from io import FileIO
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Header, Metadata
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from ttbot.bus.messages import TOPICS, Message
from ttbot.bus.wire import READABLE_VERSIONS, SCHEMA_VERSION, Decoder, encode
from ttbot.errors import TtbotError

PROFILE = "ttbot"
METADATA = "ttbot"  # the metadata record's name: {"schema_version": "1"}
MAGIC = b"\x89MCAP0\r\n"
MAX_SUFFIX = 1000  # restarts of one session's recorder


class RecordingError(TtbotError):
    """A file that is not a readable ttbot recording: missing, empty, not MCAP, another version, cut off."""


def _schema_of(topic: str) -> bytes:
    cls = TOPICS[topic]
    return json.dumps(
        {
            "title": cls.__name__,
            "type": "object",
            "properties": {f.name: {"description": str(f.type)} for f in fields(cls)},
        }
    ).encode()


class WriteThrough:
    """The file as mcap's Writer sees it: each write goes straight to the OS.

    Handing mcap a raw FileIO makes it wrap one in a BufferedWriter that nobody flushes, so the
    summary, footer and end magic of a closed file were lost; a BufferedWriter of our own would
    hold the tail of each finished chunk back from a reader (and from a SIGKILL)."""

    def __init__(self, raw: FileIO) -> None:
        self.raw = raw

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:  # a regular file takes it all at once; a short write (a signal) goes on
            view = view[self.raw.write(view) :]
        return len(data)

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self) -> None:
        """Nothing is held back."""

    def close(self) -> None:
        self.raw.close()


class Backlogged(WriteThrough):
    """A WriteThrough that keeps what the OS does not take (a full disk: ENOSPC, or any write
    error, after a short write or none) and writes it first at the next write or `retry`.

    mcap's Writer never sees the error, so its offsets and CRCs stay those of the file it means:
    the file on disk is always a prefix of the complete recording, and goes on where it stopped
    once the disk takes it again. `error` says why bytes wait (None when the file has them all);
    whoever feeds the Writer keeps the backlog small by handing over nothing while they do."""

    def __init__(self, raw: FileIO) -> None:
        super().__init__(raw)
        self.waiting = bytearray()  # bytes handed over that are not in the file yet, in order
        self.error: OSError | None = None  # why they wait
        self._end = 0  # bytes handed over: the offset mcap's Writer sees

    def write(self, data: bytes) -> int:
        self._end += len(data)
        if self.waiting:
            self.waiting += data
            self.retry()
        else:
            self._put(memoryview(data))
        return len(data)

    def retry(self) -> bool:
        """Write what waits; True once nothing does."""
        waiting, self.waiting = self.waiting, bytearray()
        self._put(memoryview(waiting))
        if not self.waiting:
            self.error = None
        return self.error is None

    def _put(self, view: memoryview) -> None:
        try:
            while view:
                view = view[self.raw.write(view) :]
        except OSError as err:
            self.waiting += view
            self.error = err

    def tell(self) -> int:
        return self._end


def open_new(path: Path) -> tuple[Path, FileIO]:
    """path, or the first free "<stem>-N<suffix>" beside it, created (never an existing file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for n in range(1, MAX_SUFFIX + 1):
        candidate = path if n == 1 else path.with_name(f"{path.stem}-{n}{path.suffix}")
        try:
            return candidate, FileIO(candidate, "xb")
        except FileExistsError:
            continue
    raise OSError(errno.EEXIST, f"{MAX_SUFFIX} files of this session exist already", str(path))


def session_files(path: Path) -> list[Path]:
    """The files one session's recorder wrote to `path` (first) and after restarts, in order."""
    pattern = re.compile(rf"{re.escape(path.stem)}-(\d+){re.escape(path.suffix)}")
    later = sorted(
        (int(m.group(1)), p)
        for p in path.parent.glob(f"{path.stem}-*{path.suffix}")
        if (m := pattern.fullmatch(p.name))
    )
    return ([path] if path.is_file() else []) + [p for _, p in later]


class SessionWriter:
    """Append bus messages to a new MCAP file (path, or the next free name beside it: `self.path`).

    Only making the file raises OSError. A write the disk does not take (full) waits in memory
    (`stalled` says why) and goes first at the next write or `retry`; the caller decides whether
    to hand over more meanwhile (the recorder does not: the backlog stays about one chunk)."""

    def __init__(self, path: Path, chunk_size_bytes: int, time_scale: float = 1.0) -> None:
        self.path, raw = open_new(path)
        self._file = Backlogged(raw)
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes)
        self._channels: dict[str, int] = {}
        self.written = 0
        self._writer.start(profile=PROFILE, library="ttbot")
        # time_scale: the session's simulated seconds per wall second (log times are simulated ones)
        self._writer.add_metadata(METADATA, {"schema_version": str(SCHEMA_VERSION), "time_scale": repr(time_scale)})

    @property
    def stalled(self) -> OSError | None:
        """Why bytes wait to be written (a full disk); None when the file has everything."""
        return self._file.error

    def retry(self) -> bool:
        """Write what waits; True once the file has everything."""
        return self._file.retry()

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
        """Finish the file (summary, footer, magic) and close it; OSError if the disk did not take it
        all (the file is then a cut-off recording: `ttbot record recover` reads it)."""
        try:
            self._writer.finish()
            if self.stalled is not None:
                raise self.stalled
        finally:
            self._file.close()


@dataclass(frozen=True)
class Recorded:
    """One message read back, with its log time [s]."""

    log_time_s: float
    msg: Message


def check_start(path: Path) -> None:
    """One RecordingError line if path cannot be a recording: missing, a folder, empty, not MCAP."""
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if not path.is_file():
        raise RecordingError(f"{path}: not a file")
    with open(path, "rb") as f:
        start = f.read(len(MAGIC))
    if not start:
        raise RecordingError(f"{path}: empty file, not a recording")
    if start != MAGIC[: len(start)] or len(start) < len(MAGIC):
        raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")


def check_version(path: Path, header: Header | None, metadata: dict[str, str] | None) -> None:
    """A recording of another program or another wire schema version: one RecordingError line."""
    if header is not None and header.profile != PROFILE:
        raise RecordingError(f"{path}: an MCAP file of profile {header.profile!r}, not a ttbot recording")
    version = (metadata or {}).get("schema_version", "1")  # none: recorded before it was written
    if version not in {str(v) for v in READABLE_VERSIONS}:
        raise RecordingError(
            f"{path}: recorded with message schema version {version}; this ttbot reads versions "
            + ", ".join(map(str, READABLE_VERSIONS))
        )


@dataclass
class SessionReader:
    """The messages of a recording, in file order; `truncated` says if the file was cut off.

    Raises RecordingError for a file that is no recording of this version (check_start,
    check_version); messages that do not decode are counted by reason in `decoder.dropped`."""

    path: Path
    topics: frozenset[str] | None = None  # decode only these (None: every topic); the rest is skipped unread
    wanted: Callable[[str, float], bool] | None = None  # (topic, log time [s]) -> decode it? (None: all)
    truncated: bool = False
    detail: str = ""

    def __post_init__(self) -> None:
        self.decoder = Decoder(older=True)  # a recording made before a topic changed is read as it was
        self.metadata: dict[str, str] = {}  # the "ttbot" metadata record (schema_version, time_scale)

    def __iter__(self) -> Iterator[Recorded]:
        check_start(self.path)
        channels: dict[int, str] = {}
        header: Header | None = None
        with open(self.path, "rb") as f:
            try:
                for record in StreamReader(f, validate_crcs=True).records:
                    if isinstance(record, Header):
                        header = record
                        check_version(self.path, header, None)
                    elif isinstance(record, Metadata) and record.name == METADATA:
                        check_version(self.path, header, record.metadata)
                        self.metadata = dict(record.metadata)
                    elif isinstance(record, Channel) and (self.topics is None or record.topic in self.topics):
                        channels[record.id] = record.topic
                    elif isinstance(record, McapMessage) and record.channel_id in channels:
                        topic = channels[record.channel_id]
                        if self.wanted is not None and not self.wanted(topic, record.log_time / 1e9):
                            continue
                        msg = self.decoder.decode([topic.encode(), record.data])
                        if msg is not None:
                            yield Recorded(record.log_time / 1e9, msg)
                    elif isinstance(record, DataEnd):
                        return  # the end of the data section: the file was closed properly
                self.truncated, self.detail = True, "no end of the data section"
            except (McapError, EOFError, ValueError, struct.error) as err:  # a file cut off mid-record
                self.truncated, self.detail = True, f"{type(err).__name__}: {err}".rstrip(": ")
        if header is None:
            raise RecordingError(f"{self.path}: cut off inside its MCAP header: nothing recorded")
        if self.decoder.dropped["schema_version"] and not self.decoder.decoded:
            raise RecordingError(
                f"{self.path}: its messages are of another schema version; this ttbot reads version {SCHEMA_VERSION}"
                " and the older ones it keeps"
            )


def read_complete(
    path: Path,
    command: str,
    topics: frozenset[str] | None = None,
    wanted: Callable[[str, float], bool] | None = None,
) -> tuple[list[Recorded], dict[str, str]]:
    """Every message (of these topics, that the reader wants) of a recording that was closed properly,
    and its metadata; a cut-off recording is an error naming the cure."""
    reader = SessionReader(path, topics, wanted)
    out = list(reader)
    if reader.truncated:
        raise RecordingError(
            f"{path}: cut off after {len(out)} messages (a recording that was killed or ran out of disk): "
            f"'ttbot record recover {path}' writes a complete copy for {command}"
        )
    return out, reader.metadata
