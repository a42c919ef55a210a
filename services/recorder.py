"""`ttbot service recorder`: every topic of the configured services into one MCAP file per run.

A run never overwrites a file: a restarted recorder (or a second one the same second) writes
the next free name beside it (app/record/session.py). A file that cannot be written (a full
disk, a file-size limit, a read-only folder) stops the recording, not the robot: one error
line in the log, the process stays up, its health (and so its heartbeats) says "fault", the
reason in health_reason, with the counters `fault_disk_full` (or `fault_write_error`) and
`unwritten` (messages not recorded since); what was written stays readable with `ttbot record
recover`.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import time
from pathlib import Path

from ttbot.bus.messages import TOPICS, Message
from ttbot.record.session import SessionWriter
from ttbot.services.runtime import Node
from ttbot.settings import Config

log = logging.getLogger("ttbot.recorder")

DISK_FULL = {errno.ENOSPC, errno.EDQUOT}


def session_path(cfg: Config, now: float) -> Path:
    """recorder.file if set, else a timestamped file in the sessions folder."""
    if cfg.recorder.file:
        return Path(cfg.recorder.file)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return Path(cfg.paths.data_dir) / cfg.recorder.folder / f"session-{stamp}.mcap"


class RecorderNode(Node):
    """Stores each message's bytes as they came (no decoding: cheap at the bus's full rate); the
    log time is the receipt time. Readers validate every message as a subscriber does."""

    name = "recorder"
    raw = True

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        self.drain_period_s = cfg.recorder.drain_period_s
        self.writer: SessionWriter | None = None
        self.recording = False
        self.unwritten = 0  # messages not recorded since the recording stopped
        self.failure = ""  # the counter that says why: "fault_disk_full" or "fault_write_error"
        self.fault = ""  # why recording stopped ("" while it records)

    def inputs(self) -> tuple[str, ...]:
        return tuple(TOPICS)

    def subscriptions(self, dataflow: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
        """Every topic of each recorded publisher (recorder.services), whatever the dataflow says."""
        return {service: tuple(TOPICS) for service in self.cfg.recorder.services}

    def start(self, now: float) -> list[Message]:
        path = session_path(self.cfg, now)
        try:
            self.writer = SessionWriter(path, self.cfg.recorder.chunk_size_bytes, self.cfg.clock.scale)
        except OSError as err:
            self._stop(path, err)
            return []
        self.recording = True
        log.info("recording", extra={"fields": {"file": str(self.writer.path)}})
        return []

    def on_message(self, msg: Message, now: float) -> list[Message]:
        return []

    def on_raw(self, topic: str, body: bytes, now: float) -> None:
        if not self.recording or self.writer is None:
            self.unwritten += 1
            return
        try:
            self.writer.write_body(topic, body, now)
        except OSError as err:
            self.unwritten += 1
            self._stop(self.writer.path, err)

    def _stop(self, path: Path, err: OSError) -> None:
        """Recording stops for good in this run; the file keeps every chunk completed before."""
        full = err.errno in DISK_FULL
        self.failure = "fault_disk_full" if full else "fault_write_error"
        self.fault = f"{'disk full' if full else 'cannot write'}: {path}: {err.strerror or err}"
        if self.recording and self.writer is not None:
            with contextlib.suppress(OSError):  # no summary on a full disk: the file is closed as it stands
                self.writer.abandon()
        self.recording = False
        log.error(
            f"recording stopped, {self.fault}; the robot plays on unrecorded "
            f"('ttbot record recover {path}' makes what was written readable)",
            extra={"fields": {"file": str(path), "errno": err.errno}},
        )

    def health(self) -> str:
        return "fault" if self.fault else "running"

    def health_reason(self) -> str:
        return self.fault

    def counters(self) -> dict[str, int]:
        out = {"written": self.writer.written if self.writer else 0, "unwritten": self.unwritten}
        if self.failure:
            out[self.failure] = 1
        return out

    def close(self) -> None:
        if self.recording and self.writer is not None:
            try:
                self.writer.close()
            except OSError as err:
                log.error(f"recording not finished: {self.writer.path}: {err.strerror or err}")
