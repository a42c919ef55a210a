"""The recorder service: a full disk stops the recording, not the process, and says so in its
heartbeats; a restart writes a new file."""

from __future__ import annotations

import contextlib
import resource
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import zmq

from ttbot.bus.messages import Heartbeat, SimTruth
from ttbot.bus.wire import encode
from ttbot.record.recover import recover
from ttbot.record.session import read_complete, session_files
from ttbot.services.recorder import RecorderNode
from ttbot.services.transport import Publisher, Subscriber, endpoint
from ttbot.tools.cli import main

TRUTH = SimTruth(t=1.0, ball_id=1, p=(0.1, 0.2, 0.3), v=(1.0, -5.0, 0.5), w=(0.0, 100.0, 0.0))
BODY = encode(TRUTH)[1]


def recorder(cfg, file: Path) -> RecorderNode:
    return RecorderNode(replace(cfg, recorder=replace(cfg.recorder, file=str(file), chunk_size_bytes=4096)))


@pytest.fixture
def small_disk(tmp_path):
    """A 256 KiB tmpfs: a real ENOSPC (root may mount; CI runs as root)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True)
    if done.returncode:
        why = done.stderr.decode().strip()
        pytest.skip(f"cannot mount a small tmpfs here ({why}); the file-size-limit test covers the write error")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_stops_the_recording_with_a_fault_and_the_node_goes_on(cfg, small_disk):
    node = recorder(cfg, small_disk / "s.mcap")
    node.start(0.0)
    for i in range(20000):  # ~2 MB of messages for a 256 KiB disk
        node.on_raw("sim.truth", BODY, i * 0.005)
    counters = node.counters()
    assert node.health() == "fault" and node.health_reason().startswith(f"disk full: {small_disk / 's.mcap'}")
    assert counters["fault_disk_full"] == 1 and counters["written"] > 500
    assert counters["written"] + counters["unwritten"] == 20000
    node.close()  # no exception on a full disk either
    out = recover(small_disk / "s.mcap", small_disk.parent / "fixed.mcap", 4096)
    assert 0 < counters["written"] - out.messages < 300  # the chunk in the making is lost, the rest is kept
    restarted = recorder(cfg, small_disk / "s.mcap")
    restarted.start(1.0)  # the disk is still full: the new run's file cannot start either
    assert restarted.health_reason().startswith("disk full") and restarted.counters()["fault_disk_full"] == 1
    assert session_files(small_disk / "s.mcap")[0] == small_disk / "s.mcap"  # the first file is never overwritten


def test_a_recorder_restart_writes_a_new_file_and_keeps_the_old_one(cfg, tmp_path):
    for run, n in enumerate((30, 50)):
        node = recorder(cfg, tmp_path / "sim.mcap")
        node.start(float(run))
        for i in range(n):
            node.on_raw("sim.truth", BODY, i * 0.005)
        node.close()
    files = session_files(tmp_path / "sim.mcap")
    assert files == [tmp_path / "sim.mcap", tmp_path / "sim-2.mcap"]
    assert [len(read_complete(f, "x")[0]) for f in files] == [30, 50]


def _limit_file_size() -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))  # Python ignores SIGXFSZ: writes get EFBIG


def test_the_recorder_service_on_a_file_it_cannot_grow_publishes_a_fault_and_stays_up(cfg, tmp_path, capsys):
    runtime = tmp_path / "run"
    sets = [f'bus.runtime_dir="{runtime}"', 'recorder.services=["sim"]', f'recorder.file="{tmp_path / "s.mcap"}"']
    sets.append("bus.curve_ipc=false")  # this test's own publisher and subscriber hold no keys
    assert main(["keys", "init", *[a for s in sets for a in ("--set", s)]]) == 0  # the control socket's (status)
    argv = [sys.executable, "-m", "ttbot.tools.cli", "service", "recorder"] + [a for s in sets for a in ("--set", s)]
    bus = replace(cfg.bus, runtime_dir=str(runtime))
    ctx = zmq.Context()
    pub = Publisher(ctx, endpoint(bus.endpoints["sim"], bus), "sim", 10000)
    beats = Subscriber(ctx, [endpoint(bus.endpoints["recorder"], bus)], ["sys.heartbeat"], 100)
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, preexec_fn=_limit_file_size)
    seen: list[Heartbeat] = []
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (seen and seen[-1].state == "fault"):
            for _ in range(200):
                pub.publish(TRUTH)
            if beats.socket.poll(20):
                seen += beats.receive()
        assert seen and seen[-1].state == "fault", [(b.state, b.counters) for b in seen[-3:]]
        assert seen[-1].counters["fault_write_error"] == 1 and seen[-1].counters["written"] > 100
        assert proc.poll() is None  # still up, still beating
        later = time.monotonic() + 3.0
        while time.monotonic() < later:  # it goes on beating
            if beats.socket.poll(100):
                seen += beats.receive()
        assert proc.poll() is None and seen[-1].state == "fault" and seen[-1].counters["unwritten"] > 0
        capsys.readouterr()
        main(["status", "recorder", "--timeout", "2", *[a for s in sets for a in ("--set", s)]])
        status = capsys.readouterr().out
        assert "fault" in status and "cannot write" in status, status
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(10)
        if proc.poll() is None:
            proc.kill()
        log = proc.stdout.read().decode()
        pub.close()
        beats.close()
        ctx.term()
    errors = [line for line in log.splitlines() if '"level": "ERROR"' in line]
    assert len(errors) == 1 and "recording stopped, cannot write" in errors[0] and "Traceback" not in log
    assert proc.returncode == 0
