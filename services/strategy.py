"""`ttbot service strategy`: plans on request (plan.request -> plan.reply), learns from landings.

The planner is app/strategy/planner.py with the learning memory in SQLite under the data
folder. A landing event is matched to the last return planned for a hit before it (within
max_return_flight_s), and stored as the nominal model's residual of that command.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from app.bus.messages import BallLanding, Message, PlanReply, PlanRequest
from app.config import Config
from app.strategy.learning import Learner
from app.strategy.memory import Memory
from app.strategy.planner import Planner
from app.strategy.requests import ReturnLog, answer
from services.runtime import Node

log = logging.getLogger("ttbot.strategy")
MAX_RETURN_FLIGHT_S = 2.0  # a landing later than this after the hit is not that return's


class StrategyNode(Node):
    name = "strategy"
    plan_server = True

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        path = Path(cfg.paths.data_dir) / cfg.strategy.learning.memory_file
        self.learner = Learner(Memory(path), cfg.strategy.learning)
        self.planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, self.learner)
        self.returns = ReturnLog(MAX_RETURN_FLIGHT_S)
        self.count = {"requests": 0, "plans": 0, "refusals": 0, "landings": 0, "learned": 0, "unmatched": 0}

    def inputs(self) -> dict[str, tuple[str, ...]]:
        return {"tracker": ("ball.landing",)}

    def on_message(self, msg: Message, now: float) -> list[Message]:
        if isinstance(msg, PlanRequest):
            return [self._plan(msg)]
        if isinstance(msg, BallLanding):
            self._learn(msg)
        return []

    def _plan(self, req: PlanRequest) -> PlanReply:
        self.count["requests"] += 1
        reply, p_rein, plan = answer(self.planner, req, self.cfg.mode, self.cfg.strategy.use_spin_estimate)
        if plan is None:
            self.count["refusals"] += 1
        else:
            self.count["plans"] += 1
            self.returns.add(p_rein, plan)
        return reply

    def _learn(self, landing: BallLanding) -> None:
        self.count["landings"] += 1
        match = self.returns.match(landing.t)
        if match is None:
            self.count["unmatched"] += 1
            return
        p_rein, plan = match
        record = self.planner.record(p_rein, plan, np.array(landing.p[:2]))
        if record is not None:
            self.learner.add(record)
            self.count["learned"] += 1
            log.info(
                "learned a return",
                extra={
                    "fields": {
                        "residual_m": [round(float(r), 4) for r in record.residual_xy],
                        "memory": len(self.learner.memory),
                    }
                },
            )

    def reload(self, cfg: Config) -> None:
        self.cfg = cfg
        self.planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, self.learner)

    def counters(self) -> dict[str, int]:
        return dict(self.count)

    def close(self) -> None:
        self.learner.memory.close()
