"""`ttbot service tracker`: ball.observation -> ball.track, ball.prediction (P_rein), ball.landing."""

from __future__ import annotations

from ttbot.bus.messages import BallObservation, Message
from ttbot.services.runtime import Node
from ttbot.settings import Config
from ttbot.tracking.watch import BallWatch


class TrackerNode(Node):
    name = "tracker"

    def __init__(self, cfg: Config) -> None:
        self.watch = BallWatch(cfg.physics, cfg.tracker, cfg.hitting)

    def inputs(self) -> tuple[str, ...]:
        return ("ball.observation",)

    def on_message(self, msg: Message, now: float) -> list[Message]:
        return self.watch.observe(msg) if isinstance(msg, BallObservation) else []

    def counters(self) -> dict[str, int]:
        return dict(self.watch.counters)
