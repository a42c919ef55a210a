"""The paper's experiment (section 5) in the simulated world.

An offline phase (no compensation) fills the memory; then each condition (none, y, xy, full)
returns the same kind of incoming balls to the same target. The noise floor is the spread of
`none` when the planner knows the world's own physics but still sees the ball only through
perception: what no learning can beat.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ttbot.physics.model import BallState, PhysicsParams
from ttbot.sim.ball_states import BallStates
from ttbot.sim.config import SimulatedRobot
from ttbot.sim.world import World
from ttbot.strategy.learning import Learner
from ttbot.strategy.memory import Memory
from ttbot.strategy.planner import Planner, Refusal, as_planned
from ttbot.tracking.filter import BallTracker


@dataclass
class Condition:
    """Landing points (landing frame Y, Z) [m] of the returns that crossed the net, and how many
    of all attempts landed on the opponent's half (refusals, net balls, short balls are misses)."""

    target_yz: np.ndarray
    attempts: int = 0
    hits: int = 0
    landed_yz: list[np.ndarray] = field(default_factory=list)
    refusals: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict:
        y = np.array([p[0] for p in self.landed_yz]) if self.landed_yz else np.array([np.nan])
        return {
            "n": self.attempts,
            "mean_y": float(np.mean(y)),
            "std_y": float(np.std(y)),
            "mean_error": float(abs(np.mean(y) - self.target_yz[0])),
            "hit_rate": self.hits / self.attempts if self.attempts else 0.0,
        }


@dataclass
class ExperimentResult:
    floor: Condition
    conditions: dict[str, Condition]
    learner: Learner  # the memory and estimator at the end

    def summary(self) -> dict:
        return {
            "floor_std_y": self.floor.summary()["std_y"],
            "conditions": {name: c.summary() for name, c in self.conditions.items()},
        }


class Session:
    """The world, a planner on some physics, its memory, and a stream of incoming balls."""

    def __init__(self, cfg: SimulatedRobot, balls: BallStates, planning: PhysicsParams, seed: int) -> None:
        self.cfg = cfg
        self.balls = balls
        self.world = World(cfg.physics, cfg.sim.world)
        self.planning = planning
        self.learner = Learner(Memory(":memory:"), cfg.strategy.learning)
        self.planner = Planner(cfg.strategy, planning, cfg.frames.landing, self.learner)
        self.rng = np.random.default_rng(seed)

    def _incoming(self) -> tuple[BallState, BallState]:
        while True:
            start = self.balls.state(int(self.rng.integers(len(self.balls))))
            true = self.world.incoming(start, self.cfg.hitting.plane_y_m, self.cfg.hitting.bounces_allowed)
            if true is not None:
                return start, true

    def _perceive(self, start: BallState, true: BallState) -> BallState | None:
        """P_rein as the planner takes it on the robot (the spin estimate only with use_spin_estimate)."""
        if self.cfg.sim.world.perception == "noise":
            seen = self.world.perceive(true, self.rng)
        else:
            tracker = BallTracker(self.planning, self.cfg.tracker)  # the robot's tracker runs its own model
            hit = self.cfg.hitting
            seen = self.world.track(start, true, tracker, hit.plane_y_m, hit.bounces_allowed, self.rng)
        return None if seen is None else as_planned(seen, self.cfg.strategy.use_spin_estimate)

    def play(self, law: str, cond: Condition) -> None:
        """One return under `law`, recorded in `cond` and (if it was observed) in the memory."""
        start, true = self._incoming()
        seen = self._perceive(start, true)
        if seen is None:
            cond.attempts += 1
            cond.refusals["not_tracked"] = cond.refusals.get("not_tracked", 0) + 1
            return
        plan = self.planner.plan(seen, self.cfg.mode, cid=self.cfg.sim.experiment.cid, law=law)
        cond.attempts += 1
        if isinstance(plan, Refusal):
            cond.refusals[plan.reason] = cond.refusals.get(plan.reason, 0) + 1
            return
        out = self.world.execute(true, plan.racket, self.rng)
        cond.hits += out.on_opponent_half
        if out.end not in ("landed", "off_table"):
            return  # into the net: no landing point to learn from
        if out.landed_xy[1] > 0.0:  # the statistics are of returns that crossed the net (misses: hit rate)
            cond.landed_yz.append(self.cfg.frames.landing.from_world([*out.landed_xy, 0.0])[1:])
        if not out.on_opponent_half:
            return  # the landing cameras see the table's far half, as the tracker's landing events do
        record = self.planner.record(seen, plan, out.observed_xy)
        if record is not None:
            self.learner.add(record)


def run_experiment(cfg: SimulatedRobot, balls: BallStates) -> ExperimentResult:
    """The protocol of cfg.sim.experiment: offline phase, each condition, and the noise floor."""
    exp = cfg.sim.experiment
    target_yz = Planner(cfg.strategy, cfg.physics, cfg.frames.landing).target(cfg.mode, exp.cid, None)[1]
    session = Session(cfg, balls, cfg.physics, exp.seed)
    offline = Condition(target_yz)
    for _ in range(exp.offline_returns):
        session.play("none", offline)
    conditions = {}
    for law in exp.conditions:
        conditions[law] = Condition(target_yz)
        for _ in range(exp.returns_per_condition):
            session.play(law, conditions[law])
    floor_session = Session(cfg, balls, session.world.physics, exp.seed + 1)
    floor = Condition(target_yz)
    for _ in range(exp.returns_per_condition):
        floor_session.play("none", floor)
    return ExperimentResult(floor, conditions, session.learner)
