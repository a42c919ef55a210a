"""Session recordings: valid MCAP for the standard reader, every message back, never overwritten;
a recorder killed by SIGKILL loses only its last chunk and `recover` makes the file complete."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import msgpack
import pytest
from mcap.reader import make_reader

from ttbot.bus.messages import BallObservation
from ttbot.bus.wire import READABLE_VERSIONS
from ttbot.record.recover import recover
from ttbot.record.session import RecordingError, SessionReader, SessionWriter, read_complete, session_files


def obs(i: int) -> BallObservation:
    return BallObservation(seq=i + 1, t=i * 0.005, p=(0.1, 0.2, 0.3), cameras=("ca", "cb"), residual_px=0.1)


def standard_read(path: Path) -> list:
    """Every message through the standard mcap reader (seeking: summary, chunk indexes, footer)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        return [(channel.topic, message.data) for _, channel, message in reader.iter_messages()]


def write(path: Path, n: int, chunk: int = 4096) -> SessionWriter:
    w = SessionWriter(path, chunk)
    for i in range(n):
        w.write(obs(i), i * 0.005)
    w.close()
    return w


def test_a_closed_recording_reads_back_every_message_with_the_standard_reader_too(tmp_path):
    write(tmp_path / "s.mcap", 500)
    reader = SessionReader(tmp_path / "s.mcap")
    assert [r.msg for r in reader] == [obs(i) for i in range(500)] and not reader.truncated
    standard = standard_read(tmp_path / "s.mcap")
    assert len(standard) == 500 and {topic for topic, _ in standard} == {"ball.observation"}
    assert msgpack.unpackb(standard[7][1])["seq"] == 8  # the exact bytes of the bus


def test_a_second_writer_on_the_same_name_opens_a_new_file_and_the_session_lists_both(tmp_path):
    first = write(tmp_path / "sim.mcap", 10)
    second = write(tmp_path / "sim.mcap", 20)
    assert first.path == tmp_path / "sim.mcap" and second.path == tmp_path / "sim-2.mcap"
    (tmp_path / "sim-landings.png").write_bytes(b"")  # other files of the session are not recordings
    assert session_files(tmp_path / "sim.mcap") == [tmp_path / "sim.mcap", tmp_path / "sim-2.mcap"]
    assert len(read_complete(first.path, "x")[0]) == 10 and len(read_complete(second.path, "x")[0]) == 20


KILLED = """
import sys, time
from pathlib import Path
from ttbot.bus.messages import BallObservation
from ttbot.bus.wire import READABLE_VERSIONS
from ttbot.record.session import SessionWriter
w = SessionWriter(Path({path!r}), 4096)
i = 0
while True:
    m = BallObservation(seq=i + 1, t=i * 0.005, p=(0.1, 0.2, 0.3), cameras=("ca", "cb"), residual_px=0.1)
    w.write(m, i * 0.005)
    i += 1
    if i == 3000:
        print("written", flush=True)
    time.sleep(0.0001 if i > 3000 else 0)
"""


def killed_recording(path: Path) -> None:
    code = textwrap.dedent(KILLED.format(path=str(path)))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"written"
    time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_a_recorder_killed_mid_session_loses_only_its_last_chunk_and_recovers_to_a_valid_file(tmp_path):
    path = tmp_path / "killed.mcap"
    killed_recording(path)
    reader = SessionReader(path)
    got = [r.msg for r in reader]
    assert reader.truncated
    assert len(got) >= 2500  # all but the chunk in the making (~100 messages of 4 KiB)
    assert [m.seq for m in got] == list(range(1, len(got) + 1))  # in order, none missing
    with pytest.raises(RecordingError, match=r"cut off after .*ttbot record recover"):
        read_complete(path, "the report")
    result = recover(path, tmp_path / "fixed.mcap", 4096)
    assert not result.complete_source and result.messages == len(got) and result.chunks >= 25
    assert result.source_bytes - result.kept_bytes < 4096 + 512  # at most the last chunk (compressed) lost
    assert len(standard_read(tmp_path / "fixed.mcap")) == len(got)
    assert [r.msg for r in read_complete(tmp_path / "fixed.mcap", "x")[0]] == got
    with pytest.raises(RecordingError, match="exists already"):
        recover(path, tmp_path / "fixed.mcap", 4096)


def test_recover_of_a_complete_file_copies_it_whole(tmp_path):
    write(tmp_path / "s.mcap", 300)
    result = recover(tmp_path / "s.mcap", tmp_path / "copy.mcap", 4096)
    assert result.complete_source and result.messages == 300 and not result.stop
    assert standard_read(tmp_path / "copy.mcap") == standard_read(tmp_path / "s.mcap")


UNREADABLE = max(READABLE_VERSIONS) + 1  # a recording set's version this ttbot does not read


def other_version(path: Path) -> None:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ttbot", library="ttbot")
        w.add_metadata("ttbot", {"schema_version": str(UNREADABLE)})
        w.finish()


def foreign(path: Path) -> None:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="rosbag2")
        w.finish()


BAD = {
    "missing": (lambda p: None, "no such file"),
    "folder": (lambda p: p.mkdir(), "not a file"),
    "empty": (lambda p: p.write_bytes(b""), "empty file"),
    "text": (lambda p: p.write_text("t,x,y,z\n0,1,2,3\n"), "not an MCAP file"),
    "short": (lambda p: p.write_bytes(b"\x89MC"), "not an MCAP file"),
    "header_cut": (lambda p: p.write_bytes(b"\x89MCAP0\r\n\x01\x20\x00"), "cut off inside its MCAP header"),
    "other_version": (
        other_version,
        f"schema version {UNREADABLE}; this ttbot reads versions {', '.join(map(str, READABLE_VERSIONS))}",
    ),
    "foreign": (foreign, "profile 'ros2', not a ttbot recording"),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_a_file_that_is_no_recording_of_this_version_is_one_clear_error(tmp_path, kind):
    make, says = BAD[kind]
    path = tmp_path / "bad.mcap"
    make(path)
    with pytest.raises(RecordingError, match=says):
        list(SessionReader(path))
    with pytest.raises(RecordingError, match=says):
        recover(path, tmp_path / "out.mcap", 4096)
    assert not (tmp_path / "out.mcap").exists()
