"""Session recordings: every message back, and a recorder killed by SIGKILL loses only its last chunk."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time

from app.bus.messages import BallObservation
from app.record.session import SessionReader, SessionWriter


def obs(i: int) -> BallObservation:
    return BallObservation(seq=i + 1, t=i * 0.005, p=(0.1, 0.2, 0.3), cameras=("ca", "cb"), residual_px=0.1)


def test_a_closed_recording_reads_back_every_message(tmp_path):
    w = SessionWriter(tmp_path / "s.mcap", 4096)
    for i in range(500):
        w.write(obs(i), i * 0.005)
    w.close()
    reader = SessionReader(tmp_path / "s.mcap")
    got = [r.msg for r in reader]
    assert got == [obs(i) for i in range(500)] and not reader.truncated


def test_a_recorder_killed_mid_session_leaves_every_complete_chunk_readable(tmp_path):
    path = tmp_path / "killed.mcap"
    code = textwrap.dedent(
        f"""
        import sys, time
        from app.bus.messages import BallObservation
        from app.record.session import SessionWriter
        w = SessionWriter(__import__("pathlib").Path({str(path)!r}), 4096)
        i = 0
        while True:
            m = BallObservation(seq=i + 1, t=i * 0.005, p=(0.1, 0.2, 0.3), cameras=("ca", "cb"), residual_px=0.1)
            w.write(m, i * 0.005)
            i += 1
            if i == 3000:
                print("written", flush=True)
            time.sleep(0.0001 if i > 3000 else 0)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"written"
    time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    reader = SessionReader(path)
    got = [r.msg for r in reader]
    assert reader.truncated
    assert len(got) >= 2500  # all but the chunk in the making (~100 messages of 4 KiB)
    assert [m.seq for m in got] == list(range(1, len(got) + 1))  # in order, none missing
