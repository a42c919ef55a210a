"""`ttbot service sim`: the built-in physics stub (app/sim/stub.py) at the camera trigger rate.

Publishes sim.truth (what the capture process renders) and sim.event (the referee's view of
each rally); takes arm.state for the racket's contact. The opponent's balls come from the real
ball states of ../shared/data/deepmind-ball-states/.
"""

from __future__ import annotations

import logging

import numpy as np

from app.arm.kinematics import ArmModel
from app.bus.messages import ArmState, Message, SimEvent
from app.config import Config
from app.config.loader import config_dir
from app.physics.model import BallState
from app.sim.ball_states import load_ball_states, shared_data_dir
from app.sim.stub import PhysicsStub, reachable_serves
from app.sim.world import true_physics
from app.strategy.planner import Planner, Refusal
from app.strategy.region import LandingRegion
from services.runtime import Node

log = logging.getLogger("ttbot.sim")


def opponent_balls(cfg: Config, arm: ArmModel, rng: np.random.Generator) -> list[BallState]:
    """The ball states the opponent plays: the data set's, or a drill partner's reachable ones."""
    balls = load_ball_states(shared_data_dir(cfg.paths) / cfg.sim.ball_states)
    if cfg.sim.incoming_only:
        balls = balls.towards_robot()
    states = [balls.state(int(i)) for i in rng.permutation(len(balls))]
    if not cfg.sim.opponent.reachable_only:
        return states
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)

    def plan_return(p_rein: BallState):
        plan = planner.plan(BallState(p_rein.t, p_rein.p, p_rein.v, np.zeros(3)), cfg.mode)
        return None if isinstance(plan, Refusal) else plan.racket

    pool = reachable_serves(
        states,
        true_physics(cfg.physics, cfg.world),
        cfg.hitting.plane_y_m,
        cfg.hitting.bounces_allowed,
        plan_return,
        arm,
        cfg.fsm.min_stroke_s,  # stricter than the fsm's plan lead: a margin for the tracker's error
        cfg.sim.opponent.reachable_pool,
    )
    return pool


class SimNode(Node):
    name = "sim"

    def __init__(self, cfg: Config) -> None:
        rng = np.random.default_rng(cfg.sim.seed)
        arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
        serves = opponent_balls(cfg, arm, rng)
        log.info(
            "opponent ready",
            extra={"fields": {"balls": len(serves), "reachable_only": cfg.sim.opponent.reachable_only}},
        )
        self.stub = PhysicsStub(
            cfg.sim.rally,
            cfg.sim.opponent,
            true_physics(cfg.physics, cfg.world),
            arm,
            LandingRegion.of(cfg.strategy.region),
            cfg.frames.landing,
            serves,
            rng,
        )
        self.tick_period_s = 1.0 / cfg.sim.rally.frame_rate_hz

    latest_only = frozenset({"arm.state"})

    def inputs(self) -> dict[str, tuple[str, ...]]:
        return {"arm": ("arm.state",)}

    def on_message(self, msg: Message, now: float) -> list[Message]:
        if isinstance(msg, ArmState):
            self.stub.on_arm_state(msg)
        return []

    def on_tick(self, now: float) -> list[Message]:
        out = self.stub.step(now)
        for msg in out:
            if isinstance(msg, SimEvent) and msg.kind != "incoming":
                log.info(f"{msg.kind}: {msg.detail}", extra={"fields": {"rally": msg.rally, "returns": msg.returns}})
        return out

    def counters(self) -> dict[str, int]:
        return dict(self.stub.counters)
