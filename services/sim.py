"""`ttbot service sim`: the built-in physics stub (app/sim/stub.py) at the camera trigger rate.

Publishes sim.truth (what the capture process renders) and sim.event (the referee's view of
each rally); takes arm.state for the racket's contact. The opponent's balls come from the real
ball states of ../shared/data/deepmind-ball-states/.
"""

from __future__ import annotations

import logging

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.bus.messages import ArmState, Message, SimEvent
from ttbot.config import config_dir
from ttbot.services.runtime import Node
from ttbot.settings import Config
from ttbot.sim.opponent import opponent_balls
from ttbot.sim.stub import PhysicsStub
from ttbot.sim.world import true_physics
from ttbot.strategy.region import LandingRegion

log = logging.getLogger("ttbot.sim")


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
            true_physics(cfg.physics, cfg.sim.world),
            arm,
            LandingRegion.of(cfg.strategy.region),
            cfg.frames.landing,
            serves,
            rng,
        )
        self.tick_period_s = 1.0 / cfg.sim.rally.frame_rate_hz

    # the racket's track (app/sim/racket_track.py) takes every arm state, read in a batch just
    # before each tick that uses them: one wake-up per frame instead of one more per state (250 Hz)
    read_at_tick = frozenset({"arm.state"})

    def inputs(self) -> tuple[str, ...]:
        return ("arm.state",)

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
