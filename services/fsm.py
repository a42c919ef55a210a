"""`ttbot service fsm`: the state machine between the tracker, the strategy engine and the arm."""

from __future__ import annotations

import logging

import numpy as np

from ttbot.bus.messages import ArmState, BallPrediction, FsmState, Message, PlanReply
from ttbot.fsm.machine import RobotFsm
from ttbot.services.runtime import Node
from ttbot.settings import Config

log = logging.getLogger("ttbot.fsm")


class FsmNode(Node):
    name = "fsm"
    plan_client = True

    def __init__(self, cfg: Config) -> None:
        self.fsm = RobotFsm(cfg.fsm, cfg.mode.name, np.radians(cfg.arm.waiting_deg))  # no arm model: the arm plans
        self.tick_period_s = cfg.fsm.tick_period_s

    latest_only = frozenset({"ball.prediction", "arm.state"})
    read_at_tick = frozenset({"arm.state"})  # 250 Hz; the machine needs the newest at its tick

    def inputs(self) -> tuple[str, ...]:
        return ("ball.prediction", "arm.state")

    def on_message(self, msg: Message, now: float) -> list[Message]:
        if isinstance(msg, BallPrediction):
            out = self.fsm.on_prediction(msg, now)
        elif isinstance(msg, PlanReply):
            out = self.fsm.on_plan(msg, now)
        elif isinstance(msg, ArmState):
            out = self.fsm.on_arm_state(msg, now)
        else:
            return []
        return self._logged(out)

    def on_tick(self, now: float) -> list[Message]:
        return self._logged(self.fsm.tick(now))

    def _logged(self, out: list[Message]) -> list[Message]:
        for msg in out:
            if isinstance(msg, FsmState):
                log.info(
                    f"{msg.previous} -> {msg.state}: {msg.reason}",
                    extra={"fields": {"state": msg.state, "previous": msg.previous, "reason": msg.reason}},
                )
        return out

    def health(self) -> str:
        """Fault while the state machine is in its fault state (the arm faulted or fell silent)."""
        return "fault" if self.fsm.state == "fault" else "running"

    def health_reason(self) -> str:
        return self.fsm.reason if self.fsm.state == "fault" else ""

    def on_failure(self, what: str, err: Exception, now: float) -> list[Message]:
        log.error(f"fsm logic failed in {what}: {type(err).__name__}: {err}")
        return self._logged(self.fsm.on_failure(what, err, now))

    def reload(self, cfg: Config) -> None:
        self.fsm.mode = cfg.mode.name
        self.fsm.cfg = cfg.fsm

    def counters(self) -> dict[str, int]:
        return dict(self.fsm.counters)
