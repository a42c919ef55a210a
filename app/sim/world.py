"""The simulated world the strategy is evaluated in: a real robot's errors, each from a cause.

Systematic (scenario TOML): the true drag and Magnus coefficients differ from the nominal
ones; the incoming balls carry the real spins of the data set; the true rubber's restitution
falls with the normal impact speed as measured on real rackets while the nominal model may
take it constant; the table's restitution; a bias of the racket attitude.
Random: perception noise on P_rein (by default the real tracker run on noisy positions of
the flight, as the robot gets it; or noise added to P_rein), motion noise on the executed
racket velocity and attitude, noise on the observed landing point.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.prediction import landing, plane_crossing
from ttbot.physics.racket import RacketCommand, hit
from ttbot.physics.trajectory import Stop, fly
from ttbot.schema import param
from ttbot.strategy.learning import Law
from ttbot.tracking.filter import BallTracker
from ttbot.tracking.hitting import predict_hit


@dataclass(frozen=True)
class WorldConfig:
    """How the true world differs from the planner's nominal model."""

    k_d_scale: float = param(1.0, gt=0.0, le=3.0)  # true drag = nominal * scale
    k_m_scale: float = param(1.0, ge=0.0, le=3.0)  # true Magnus = nominal * scale
    table_restitution_scale: float = param(1.0, gt=0.0, le=1.2)  # true table restitution = nominal * scale
    racket_friction_scale: float = param(1.0, ge=0.0, le=3.0)  # true racket friction = nominal * scale
    # the true rubber: [normal impact speed m/s, restitution] points (measured on real rackets)
    racket_restitution_table: tuple[tuple[float, float], ...] = param(
        ((4.0, 0.84), (7.5, 0.78), (10.0, 0.67)), min_length=1, ge=0.0
    )
    racket_bias_deg: tuple[float, float] = param((0.0, 0.0), ge=-20.0, le=20.0)  # attitude bias about x, about z
    perception: Literal["tracker", "noise"] = (
        "tracker"  # P_rein from the real tracker on noisy observations, or noise on it
    )
    observation_sigma_m: float = param(0.003, ge=0.0, le=0.1)  # triangulation noise per axis (tracker) [m]
    observation_rate_hz: float = param(200.0, gt=0.0, le=2000.0)  # camera rate (tracker)
    plan_lead_s: float = param(0.15, gt=0.0, le=1.0)  # the plan is made this long before the hit (tracker) [s]
    perception_sigma_p_m: float = param(0.003, ge=0.0, le=0.1)  # noise on the perceived P_rein position
    perception_sigma_v_mps: float = param(0.05, ge=0.0, le=1.0)  # noise on the perceived velocity
    perception_sigma_w_radps: float = param(20.0, ge=0.0, le=200.0)  # noise on the spin estimate
    motion_sigma_speed: float = param(0.02, ge=0.0, le=0.5)  # relative noise on the racket speed
    motion_sigma_attitude_deg: float = param(0.3, ge=0.0, le=10.0)  # noise on the racket attitude
    landing_sigma_m: float = param(0.005, ge=0.0, le=0.1)  # noise on the observed landing point


MIN_MEAN_RETURNS = 10  # a trailing mean error of fewer returns is not one
MIN_SPREAD_RETURNS = 30  # ... nor a trailing spread


@dataclass(frozen=True)
class ChangesConfig:
    """`ttbot experiment --changes`: the world changes during the session (app/sim/changes.py)."""

    before_returns: int = param(300, ge=1, le=100_000)  # full compensation before the change
    after_returns: int = param(500, ge=1, le=100_000)  # ... and after it
    new_balls_k_d: float = param(1.10, gt=0.0, le=3.0)  # the step of new balls: true drag times this
    racket_swap_deg: float = param(2.0, ge=-20.0, le=20.0)  # the step of a racket swap: attitude bias about x + this
    rubber_wear: float = param(0.05, ge=0.0, lt=1.0)  # the drift: the rubber's restitution falls by this share ...
    wear_returns: int = param(500, ge=1, le=100_000)  # ... over this many returns
    mean_window: int = param(50, ge=MIN_MEAN_RETURNS, le=10_000)  # returns in the mean error's window
    spread_window: int = param(100, ge=MIN_SPREAD_RETURNS, le=10_000)  # returns in the spread's window
    hold: int = param(50, ge=1, le=10_000)  # a figure is back once it stays back this many returns
    back_error_m: float = param(0.02, gt=0.0, le=1.0)  # the mean error's bound [m]
    back_spread: float = param(1.1, ge=1.0, le=10.0)  # the spread's bound, times the unchanged session's
    drift_settle: int = param(100, ge=0, le=100_000)  # the drift's worst mean error counts from this return on


@dataclass(frozen=True)
class LearnableFloorConfig:
    """`ttbot experiment --learnable`: what any predictor of the query leaves (app/sim/predictability.py)."""

    returns: int = param(6000, ge=100, le=1_000_000)  # returns under full compensation, fitted and held out
    degree: int = param(3, ge=1, le=5)  # the predictors: polynomials of the query up to this degree
    fit_share: float = param(0.75, gt=0.0, lt=1.0)  # the share of the returns fitted; the rest is held out


@dataclass(frozen=True)
class ExperimentConfig:
    """The paper's protocol (section 5) in simulation."""

    seed: int = param(3, ge=0)  # the experiment's random seed
    offline_returns: int = param(150, ge=0, le=100_000)  # no compensation, filling the memory
    returns_per_condition: int = param(300, ge=1, le=100_000)  # returns played per condition
    # the control laws compared ("none", "y", "xy", "full")
    conditions: tuple[Law, ...] = param(("none", "y", "xy", "full"), min_length=1)
    cid: float = param(0.6065, ge=0.3678794, le=1.0)  # the target's index (paper: 0.6065, Y = 1.6 m)
    # the laws of the spin-seen regime, the same experiment planned with the tracker's spin estimate (() : none);
    # the same laws in the same order as conditions hand each law a memory of the same size
    spin_seen_conditions: tuple[Law, ...] = ("none", "y", "xy", "full")
    workers: int = param(2, ge=1, le=2)  # processes of its independent sessions (floors, spin-seen regime, changes)
    changes: ChangesConfig = field(default_factory=ChangesConfig)
    learnable: LearnableFloorConfig = field(default_factory=LearnableFloorConfig)


def true_physics(nominal: PhysicsParams, cfg: WorldConfig) -> PhysicsParams:
    """The world's own physics: the nominal model with the scenario's deviations."""
    ball = replace(nominal.ball, k_d=nominal.ball.k_d * cfg.k_d_scale, k_m=nominal.ball.k_m * cfg.k_m_scale)
    table = replace(nominal.table, restitution=min(1.0, nominal.table.restitution * cfg.table_restitution_scale))
    racket = replace(
        nominal.racket,
        restitution_table=cfg.racket_restitution_table,
        friction=nominal.racket.friction * cfg.racket_friction_scale,
    )
    return replace(nominal, ball=ball, table=table, racket=racket)


@dataclass(frozen=True)
class Outcome:
    """What the world did with a stroke: the ball's end, the true and observed landing point."""

    end: str  # "landed" (on the table), "off_table", "net", "timeout"
    landed_xy: np.ndarray  # where the ball met the table's plane (true) [m]
    observed_xy: np.ndarray  # what the landing cameras report [m]

    @property
    def on_opponent_half(self) -> bool:
        return self.end == "landed" and self.landed_xy[1] > 0.0


class World:
    """The true world: flies incoming balls, perceives them, executes strokes."""

    def __init__(self, nominal: PhysicsParams, cfg: WorldConfig) -> None:
        self.cfg = cfg
        self.physics = true_physics(nominal, cfg)
        bias = np.radians(cfg.racket_bias_deg)
        self._bias = Rotation.from_euler("xz", bias)

    def incoming(self, state: BallState, plane_y: float, bounces_allowed: int) -> BallState | None:
        """The true ball at the hitting plane, or None if it never gets there."""
        return plane_crossing(state, self.physics, plane_y, bounces_allowed)

    def perceive(self, true_state: BallState, rng: np.random.Generator) -> BallState:
        """The tracker's P_rein: the true state with perception noise, spin included (whether the
        planner uses it is strategy.use_spin_estimate, as on the robot)."""
        c = self.cfg
        p = true_state.p + rng.normal(0.0, c.perception_sigma_p_m, 3) * np.array([1.0, 0.0, 1.0])
        v = true_state.v + rng.normal(0.0, c.perception_sigma_v_mps, 3)
        w = true_state.w + rng.normal(0.0, c.perception_sigma_w_radps, 3)
        return BallState(true_state.t, p, v, w)

    def track(
        self,
        start: BallState,
        crossing: BallState,
        tracker: BallTracker,
        plane_y: float,
        bounces_allowed: int,
        rng: np.random.Generator,
    ) -> BallState | None:
        """P_rein as the robot gets it: the tracker fed with noisy positions of the true flight
        at the camera rate, asked plan_lead_s before the crossing. None if it has no prediction."""
        c = self.cfg
        state, period = start, 1.0 / c.observation_rate_hz
        t = start.t + period
        while t <= crossing.t - c.plan_lead_s:
            state = fly(state, self.physics, Stop(bounces_allowed=bounces_allowed, until_t=t)).state
            tracker.update(t, state.p + rng.normal(0.0, c.observation_sigma_m, 3))
            t += period
        pred = predict_hit(tracker, plane_y, bounces_allowed)
        if pred is None:
            return None
        return BallState(pred.t_hit, pred.p_hit, pred.v_in, pred.w_in)

    def execute(self, true_state: BallState, racket: RacketCommand, rng: np.random.Generator) -> Outcome:
        """Strike the true ball with the racket as the arm really moves it, fly the return."""
        return self.strike(true_state, racket, rng)[0]

    def strike(
        self, true_state: BallState, racket: RacketCommand, rng: np.random.Generator
    ) -> tuple[Outcome, BallState]:
        """execute's stroke, and the return's ball at its first table contact (for a player to answer)."""
        c = self.cfg
        noise = Rotation.from_rotvec(rng.normal(0.0, np.radians(c.motion_sigma_attitude_deg), 3))
        turn = (noise * self._bias).as_matrix()
        executed = RacketCommand(
            normal=turn @ racket.normal,
            velocity=(1.0 + rng.normal(0.0, c.motion_sigma_speed)) * (turn @ racket.velocity),
        )
        v_out, w_out = hit(true_state.v, true_state.w, executed, self.physics.racket, self.physics.ball)
        flight = landing(BallState(true_state.t, true_state.p, v_out, w_out), self.physics)
        landed = flight.state.p[:2].copy()
        observed = landed + rng.normal(0.0, c.landing_sigma_m, 2)
        return Outcome(flight.end, landed, observed), flight.state
