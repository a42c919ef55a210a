"""`ttbot service strategy`: plans on request (plan.request -> plan.reply), learns from landings.

The planner is app/strategy/planner.py with the learning memory in SQLite under the data
folder. A landing event is matched to the last return planned for a hit before it (within
max_return_flight_s), and stored as the nominal model's residual of that command.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.bus.messages import BallLanding, Message, PlanReply, PlanRequest
from app.config import Config
from app.physics.model import BallState
from app.strategy.learning import Learner
from app.strategy.memory import Memory
from app.strategy.planner import Plan, Planner, Refusal
from services.runtime import Node

log = logging.getLogger("ttbot.strategy")
MAX_RETURN_FLIGHT_S = 2.0  # a landing later than this after the hit is not that return's


def _vec(a) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


class StrategyNode(Node):
    name = "strategy"
    plan_server = True

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        path = Path(cfg.paths.data_dir) / cfg.strategy.learning.memory_file
        self.learner = Learner(Memory(path), cfg.strategy.learning)
        self.planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, self.learner)
        self.executed: list[tuple[BallState, Plan]] = []  # recent plans, newest last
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
        pred = req.prediction
        w = np.array(pred.w_in) if self.cfg.strategy.use_spin_estimate else np.zeros(3)
        p_rein = BallState(pred.t_hit, np.array(pred.p_hit), np.array(pred.v_in), w)
        mode = replace(self.cfg.mode, name=req.mode) if req.mode in ("cooperative", "competitive") else self.cfg.mode
        plan = self.planner.plan(p_rein, mode)
        env = {"request_id": req.request_id, "t_capture": req.t_capture}
        if isinstance(plan, Refusal):
            self.count["refusals"] += 1
            return PlanReply(ok=False, reason=f"{plan.reason}: {plan.detail}", **env)
        self.count["plans"] += 1
        self.executed = [*self.executed[-7:], (p_rein, plan)]
        v_out = plan.v_out
        return PlanReply(
            ok=True,
            cid=float(min(max(plan.cid, 0.0), 1.0)),
            p_target=(float(plan.target_xy[0]), float(plan.target_xy[1]), 0.0),
            v_out=_vec(v_out),
            dv_out=_vec(plan.dv_out),
            racket_normal=_vec(plan.racket.normal),
            racket_velocity=_vec(plan.racket.velocity),
            t_hit=p_rein.t,
            p_hit=_vec(p_rein.p),
            **env,
        )

    def _learn(self, landing: BallLanding) -> None:
        self.count["landings"] += 1
        match = [(p, plan) for p, plan in self.executed if 0.0 < landing.t - p.t < MAX_RETURN_FLIGHT_S]
        if not match:
            self.count["unmatched"] += 1
            return
        p_rein, plan = match[-1]
        self.executed = [e for e in self.executed if e[0].t > p_rein.t]  # one landing per return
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
