"""`ttbot service recorder`: every topic of the configured services into one MCAP file per run."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from app.bus.messages import TOPICS, Message
from app.config import Config
from app.record.session import SessionWriter
from services.runtime import Node

log = logging.getLogger("ttbot.recorder")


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
        self.writer: SessionWriter | None = None

    def inputs(self) -> dict[str, tuple[str, ...]]:
        return {service: tuple(TOPICS) for service in self.cfg.recorder.services}

    def start(self, now: float) -> list[Message]:
        self.writer = SessionWriter(session_path(self.cfg, now), self.cfg.recorder.chunk_size_bytes)
        log.info("recording", extra={"fields": {"file": str(self.writer.path)}})
        return []

    def on_message(self, msg: Message, now: float) -> list[Message]:
        return []

    def on_raw(self, topic: str, body: bytes, now: float) -> None:
        if self.writer is not None:
            self.writer.write_body(topic, body, now)

    def counters(self) -> dict[str, int]:
        return {"written": self.writer.written if self.writer else 0}

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
