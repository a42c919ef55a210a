"""The simulated opponent's balls: the real ball states, or those a drill partner would play."""

from __future__ import annotations

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.physics.model import BallState
from ttbot.sim.ball_states import load_ball_states, shared_data_dir
from ttbot.sim.config import SimulatedRobot
from ttbot.sim.stub import reachable_serves
from ttbot.sim.world import true_physics
from ttbot.strategy.planner import Planner, Refusal, as_planned


def opponent_balls(cfg: SimulatedRobot, arm: ArmModel, rng: np.random.Generator) -> list[BallState]:
    """The ball states the opponent plays: the data set's, or a drill partner's reachable ones."""
    balls = load_ball_states(shared_data_dir(cfg.paths) / cfg.sim.ball_states)
    if cfg.sim.incoming_only:
        balls = balls.towards_robot()
    states = [balls.state(int(i)) for i in rng.permutation(len(balls))]
    if not cfg.sim.opponent.reachable_only:
        return states
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)

    def plan_return(p_rein: BallState):  # as the strategy service will: with the spin if it plans with the tracker's
        plan = planner.plan(as_planned(p_rein, cfg.strategy.use_spin_estimate), cfg.mode)
        return None if isinstance(plan, Refusal) else plan.racket

    return reachable_serves(
        states,
        true_physics(cfg.physics, cfg.sim.world),
        cfg.hitting.plane_y_m,
        cfg.hitting.bounces_allowed,
        plan_return,
        arm,
        cfg.fsm.min_stroke_s,  # stricter than the fsm's plan lead: a margin for the tracker's error
        cfg.sim.opponent,
        cfg.motion.stroke_limit_share,
    )
