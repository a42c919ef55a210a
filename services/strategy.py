"""`ttbot service strategy`: plans on request (plan.request -> plan.reply), learns from landings.

The planner is app/strategy/planner.py with the learning memory in SQLite under the data
folder. A landing event is matched to the last return planned for a hit before it (within
max_return_flight_s) whose stroke the fsm sent (arm.command names the plan it carries) and the
arm did not refuse (fsm.state's refused_plan_id: the stroke in force stays the earlier plan's), and
stored as the nominal model's residual of that command, if it is one to learn from (on the
table's far half, a residual the model can have: app/strategy/memory.py).
Nothing about the memory stops the service: an unreadable file is set aside, unusable records
are skipped, a full disk keeps new records in memory (learned from) and queued, written in
order at the next landing or the next MEMORY_RETRY_S tick once the disk takes them (the oldest
dropped beyond the queue's bound: counted, logged); the counters memory_unsaved (waiting),
memory_written, memory_write_errors and memory_lost say how it goes. A plan that
fails in a way no rule foresaw is answered with a refusal (logged, counted), never silence.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ttbot.bus.messages import ArmCommand, BallLanding, FsmState, Message, PlanReply, PlanRequest
from ttbot.services.runtime import Node
from ttbot.settings import Config
from ttbot.strategy.learning import Learner
from ttbot.strategy.memory import Memory, RecordBounds
from ttbot.strategy.planner import Planner
from ttbot.strategy.requests import ReturnLog, answer

log = logging.getLogger("ttbot.strategy")
MAX_RETURN_FLIGHT_S = 2.0  # a landing later than this after the hit is not that return's
MEMORY_RETRY_S = 1.0  # records the disk had no room for are tried again this often
LANDING_MARGIN_M = (
    0.05  # a landing estimate this far past a line of the table is still on it (a ball's radius and more)
)


class StrategyNode(Node):
    name = "strategy"
    plan_server = True
    tick_period_s = MEMORY_RETRY_S

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        path = Path(cfg.paths.data_dir) / cfg.strategy.learning.memory_file
        self.learner = Learner(Memory(path, record_bounds(cfg)), cfg.strategy.learning)
        self.planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, self.learner)
        self.returns = ReturnLog(MAX_RETURN_FLIGHT_S)
        names = (
            "requests", "plans", "refusals", "plan_errors", "landings", "learned", "unmatched", "not_learned",
            "refused_strokes",
        )  # fmt: skip
        self.count = dict.fromkeys(names, 0)

    def inputs(self) -> tuple[str, ...]:
        return ("ball.landing", "arm.command", "fsm.state")

    def on_message(self, msg: Message, now: float) -> list[Message]:
        if isinstance(msg, PlanRequest):
            return [self._plan(msg)]
        if isinstance(msg, BallLanding):
            self._learn(msg)
        elif isinstance(msg, ArmCommand):
            self.returns.carried(msg.plan_id)
        elif isinstance(msg, FsmState) and msg.refused_plan_id:
            self.count["refused_strokes"] += 1
            self.returns.refused(msg.refused_plan_id)
        return []

    def on_tick(self, now: float) -> list[Message]:
        self.learner.memory.write_pending()
        return []

    def _plan(self, req: PlanRequest) -> PlanReply:
        self.count["requests"] += 1
        try:
            reply, p_rein, plan = answer(self.planner, req, self.cfg.mode, self.cfg.strategy.use_spin_estimate)
        except Exception as err:  # numpy, scipy: a failure no refusal rule foresaw must not leave the fsm waiting
            self.count["plan_errors"] += 1
            log.exception(f"plan request {req.request_id}: {type(err).__name__}: {err}")
            return PlanReply(
                ok=False, reason=f"error: {type(err).__name__}", request_id=req.request_id, t_capture=req.t_capture
            )
        if plan is None:
            self.count["refusals"] += 1
        else:
            self.count["plans"] += 1
            self.returns.add(req.request_id, p_rein, plan)
        return reply

    def _learn(self, landing: BallLanding) -> None:
        self.count["landings"] += 1
        match = self.returns.match(landing.t)
        if match is None:
            self.count["unmatched"] += 1
            return
        p_rein, plan = match
        record = self.planner.record(p_rein, plan, np.array(landing.p[:2])) if landing.on_table else None
        if record is None or not self.learner.add(record):
            self.count["not_learned"] += 1
            return
        self.count["learned"] += 1
        log.info(
            "learned a return",
            extra={
                "fields": {
                    "residual_m": [round(float(r), 4) for r in record.residual_xy],
                    "level_m": [round(float(b), 4) for b in self.learner.level],
                    "memory": len(self.learner.memory),
                }
            },
        )

    def reload(self, cfg: Config) -> None:
        self.cfg = cfg
        self.planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, self.learner)

    def counters(self) -> dict[str, int]:
        memory = self.learner.memory
        return {
            **self.count,
            "memory": len(memory),
            "memory_skipped": memory.skipped,
            "memory_unsaved": memory.unsaved,
            "memory_written": memory.written,
            "memory_write_errors": memory.write_errors,
            "memory_lost": memory.lost,
            "outliers": self.learner.outliers,
        }

    def close(self) -> None:
        self.learner.memory.close()


def record_bounds(cfg: Config) -> RecordBounds:
    """What the memory learns from: landings on the table's far half, residuals of the model,
    balls within the edge's limits."""
    table = cfg.physics.table
    return RecordBounds(
        half_length_m=0.5 * table.length_m,
        half_width_m=0.5 * table.width_m,
        margin_m=LANDING_MARGIN_M,
        max_residual_m=cfg.strategy.learning.max_residual_m,
        max_speed_mps=cfg.limits.max_ball_speed_mps,
        max_spin_radps=cfg.limits.max_spin_radps,
    )
