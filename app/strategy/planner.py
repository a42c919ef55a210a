"""Return planning: from P_rein to a designated landing point, V_out, compensation and R_h.

For the predicted ball at the hitting plane (the paper's P_rein) the planner designates the
landing point (cooperative: P_OO; competitive: a point of the scheduled index), solves the
nominal outgoing velocity V_out by inverse ballistics (the free degree of freedom from the
mode), adds the learned correction dV_out, and finds the racket command R_h by the inverse
racket model. V_out depends on the spin the ball leaves the racket with, which depends on
R_h: the two are iterated to a fixed point. Anything infeasible is a Refusal with a reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ttbot.errors import PlanningRefusal
from ttbot.frames import Transform
from ttbot.physics.ballistics import ReturnSolution, solve_return
from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.prediction import landing
from ttbot.physics.racket import RacketCommand, RacketFit, hit, solve_racket
from ttbot.schema import param
from ttbot.strategy.designation import (
    CompetitiveConfig,
    DesignationConfig,
    IndexSchedule,
    designate,
    to_world,
)
from ttbot.strategy.dwa import Estimate
from ttbot.strategy.learning import Corrector, Learner, LearningConfig, query
from ttbot.strategy.memory import ReturnRecord
from ttbot.strategy.region import CID_MIN, LandingRegion, RegionConfig

if TYPE_CHECKING:
    from ttbot.strategy.mode import ModeConfig

# V_out depends on the outgoing spin (through R_h), which depends on V_out: a fixed point;
# the correction is computed on the settled solution, then the spin settled again around it (a second
# correction round changed no figure of the experiment: it converged at once on half of the plans)
SPIN_ITERATIONS = 30
SPIN_TOL_RADPS = 0.05  # k_m dw v T^2 / 2: moves a landing point by about 0.2 mm
CORRECTION_ROUNDS = 1
DV_TOL_MPS = 1e-3
CORRECTION_ITERATIONS = 12  # damped fixed point of dV_out and the estimate at q(dV_out)
CORRECTION_DAMPING = 0.5
EARLIER_BALLS = 4  # the balls whose last plan is kept for a refinement to start from
# a refinement's hit time is within tens of ms of the first plan's; an id met again further off is
# another ball (a restarted tracker numbers its balls from 1 again) [s]
REFINED_HIT_SHIFT_S = 0.1


@dataclass(frozen=True)
class StrategyConfig:
    """The strategy engine."""

    seed: int = param(11, ge=0)  # of the tie-breaking and index draws
    region: RegionConfig = field(default_factory=RegionConfig)
    designation: DesignationConfig = field(default_factory=DesignationConfig)
    competitive: CompetitiveConfig = field(default_factory=CompetitiveConfig)
    learning: LearningConfig = field(default_factory=LearningConfig)
    use_spin_estimate: bool = True  # plan with the tracker's spin estimate of P_rein (else zero spin)


@dataclass(frozen=True)
class Plan:
    """A planned return (world frame, SI)."""

    cid: float
    target_yz: np.ndarray  # landing frame (Y, Z) [m]
    target_xy: np.ndarray  # world (x, y) [m]
    v_nominal: np.ndarray  # V_out of the nominal model [m/s]
    dv_out: np.ndarray  # the learned correction [m/s]
    racket: RacketCommand  # R_h for V_out = v_nominal + dv_out
    solution: ReturnSolution  # the nominal solution (flight time, clearance, Jacobian)
    estimate: Estimate  # the learned landing residual it corrects for
    q: np.ndarray  # the learning query
    fit: RacketFit  # the racket solver's answer, for a refinement to start from

    @property
    def v_out(self) -> np.ndarray:
        return self.v_nominal + self.dv_out


@dataclass(frozen=True)
class Refusal:
    """No return: why, in a word the state machine can act on, and in a sentence."""

    reason: str
    detail: str


def as_planned(p_rein: BallState, use_spin_estimate: bool) -> BallState:
    """P_rein as the planner takes it: with the tracker's spin estimate, or with zero spin."""
    return p_rein if use_spin_estimate else BallState(p_rein.t, p_rein.p, p_rein.v, np.zeros(3))


def nominal_landing(p_rein: BallState, racket: RacketCommand, physics: PhysicsParams) -> np.ndarray | None:
    """Where the nominal model takes the perceived ball struck with `racket` to the table's
    plane (world x, y) [m], through the net if it is in the way: a compensated stroke often
    passes under the tape in the nominal model and over it in the world, and its residual
    must be learned like any other (None: it never comes down to the table's height)."""
    v_out, w_out = hit(p_rein.v, p_rein.w, racket, physics.racket, physics.ball)
    flight = landing(BallState(p_rein.t, p_rein.p, v_out, w_out), physics, through_net=True)
    return flight.state.p[:2] if flight.end in ("landed", "off_table") else None


class Planner:
    """The strategy engine's planning core; pure apart from the learner's memory and the last
    plan of each of the last few balls (a refinement of a ball's plan starts from it)."""

    def __init__(
        self,
        strategy: StrategyConfig,
        physics: PhysicsParams,
        landing_frame: Transform,
        learner: Learner | None = None,
    ) -> None:
        self.cfg = strategy
        self.physics = physics
        self.landing_frame = landing_frame
        self.region = LandingRegion.of(strategy.region)
        self.learner = learner
        self.rng = np.random.default_rng(strategy.seed)
        self.schedule = IndexSchedule(strategy.competitive)
        self.earlier: dict[int, tuple[float, Plan]] = {}  # ball id -> hit time [s] and last plan, EARLIER_BALLS balls
        # numba imported by a planner's making, not by this module's import (the CLI's other commands, the zygote)
        from ttbot.physics.flight_jit import rk4_run_compiled

        self.rollout = rk4_run_compiled  # the shots' rollouts: flight.rk4_run compiled, the same bits in 1/10 the time

    def target(self, mode: ModeConfig, cid: float | None, opponent_xy: np.ndarray | None) -> tuple[float, np.ndarray]:
        """The index and landing point (Y, Z) of the next return."""
        if cid is None:
            if mode.name == "cooperative":
                return CID_MIN, self.region.p_oo.copy()
            cid = self.schedule.next(self.rng)
        return cid, designate(self.region, cid, self.cfg.designation, self.landing_frame, self.rng, opponent_xy)

    def plan(
        self,
        p_rein: BallState,
        mode: ModeConfig,
        *,
        cid: float | None = None,
        law: str | None = None,
        opponent_xy: np.ndarray | None = None,
        ball_id: int = 0,
    ) -> Plan | Refusal:
        """A return of the perceived ball p_rein (spin = the tracker's estimate, or zeros). A ball
        planned before (ball_id > 0) is a refinement: its landing point stays, and the nominal
        solution, R_h and the learned correction dV_out are found again for the newer p_rein,
        starting from the earlier plan's answers. The correction is the estimate at the newer
        query: keeping the earlier one cost the returns whose prediction moved most (over the
        arm's 5 cm reach between the plan and its refinement: a third of a 20-rally session)
        4.9 cm of landing error against 2.6 cm for the others (docs/design/strategy.md)."""
        t_hit, earlier = self.earlier.get(ball_id, (0.0, None))
        if earlier is not None and abs(p_rein.t - t_hit) > REFINED_HIT_SHIFT_S:
            earlier = None
        plan = self._plan(p_rein, mode, cid, law, opponent_xy, earlier)
        if ball_id and isinstance(plan, Plan):
            self.earlier.pop(ball_id, None)
            self.earlier[ball_id] = (p_rein.t, plan)
            for old in list(self.earlier)[:-EARLIER_BALLS]:
                del self.earlier[old]
        return plan

    def _plan(self, p_rein, mode, cid, law, opponent_xy, earlier: Plan | None) -> Plan | Refusal:
        try:
            if earlier is not None:  # the ball's landing point was designated when it was first planned
                cid, target_yz = earlier.cid, earlier.target_yz
            else:
                cid, target_yz = self.target(mode, cid, opponent_xy)
            target_xy = to_world(self.landing_frame, target_yz)[:2]
            law = law or self.cfg.learning.law
            free = (
                {"flight_time_s": mode.flight_time_s}
                if mode.return_free_dof == "flight_time"
                else {"net_clearance_m": mode.net_clearance_m}
            )
            w_out, dv = np.zeros(3), np.zeros(3)
            sol, fit = None, None  # each round starts from the last one's answers
            if earlier is not None:  # a refinement starts from the earlier plan's answers
                w_out, dv, sol, fit = earlier.fit.w_out, earlier.dv_out, earlier.solution, earlier.fit
            estimate, q = (
                Estimate(np.zeros(2), 0.0, 0),
                query(p_rein.p, p_rein.v, p_rein.w, target_xy, dv, self.cfg.learning),
            )
            for rounds in range(CORRECTION_ROUNDS + 1):
                settled = self._settle_spin(p_rein, target_xy, free, w_out, dv, sol, fit)
                if settled is None:
                    return Refusal("no_solution", "the outgoing spin and the racket did not settle")
                sol, fit = settled
                w_out = fit.w_out
                if rounds == CORRECTION_ROUNDS or law == "none":
                    break
                estimate, dv, q = self._compensate(law, p_rein, sol, w_out, target_xy, dv)
            return Plan(cid, target_yz, target_xy, sol.v_out, dv, fit.command, sol, estimate, q, fit)
        except PlanningRefusal as refusal:
            return Refusal(refusal.reason, refusal.detail)

    def record(self, p_rein: BallState, plan: Plan, observed_xy: np.ndarray) -> ReturnRecord | None:
        """The memory record of an executed plan whose landing was observed at observed_xy [m]:
        the residual of the nominal model for the command actually sent (None if that
        command never comes down to the table's height in the nominal model)."""
        expected = nominal_landing(p_rein, plan.racket, self.physics)
        if expected is None:
            return None
        return ReturnRecord(
            t=p_rein.t,
            p_rein=p_rein.p,
            v_rein=p_rein.v,
            w_rein=p_rein.w,
            target_xy=plan.target_xy,
            v_out=plan.v_out,
            dv_out=plan.dv_out,
            landed_xy=np.asarray(observed_xy, float),
            residual_xy=np.asarray(observed_xy, float) - expected,
        )

    def _settle_spin(self, p_rein: BallState, target_xy, free: dict, w_out: np.ndarray, dv: np.ndarray, sol, fit):
        """The nominal solution and R_h for V_out + dv (with the outgoing spin it gives), at
        their fixed point (from sol and fit: a previous round's, or None)."""
        last = None  # the previous spin and its change: a secant step (Anderson, one deep)
        for _ in range(SPIN_ITERATIONS):
            sol = solve_return(p_rein.p, target_xy, self.physics, w_out=w_out, warm=sol, rollout=self.rollout, **free)
            fit = solve_racket(p_rein.v, p_rein.w, sol.v_out + dv, self.physics.racket, self.physics.ball, guess=fit)
            change = fit.w_out - w_out
            if np.max(np.abs(change)) < SPIN_TOL_RADPS:
                return sol, fit
            step = change
            if last is not None and np.any(change != last[1]):
                d_w, d_change = w_out - last[0], change - last[1]
                gamma = float(change @ d_change) / float(d_change @ d_change)
                step = change - gamma * (d_w + d_change)
            last = (w_out, change)
            w_out = w_out + step
        return None

    def _compensate(self, law, p_rein: BallState, sol: ReturnSolution, w_out, target_xy, dv):
        """The estimate at q and the correction it calls for; with use_correction, their fixed point."""
        learn = self.cfg.learning

        def landing_of(step: np.ndarray) -> np.ndarray | None:
            flight = landing(BallState(p_rein.t, p_rein.p, sol.v_out + step, w_out), self.physics, through_net=True)
            return flight.state.p[:2] if flight.end in ("landed", "off_table") else None

        corrector = Corrector(law, sol.flight_time_s, sol.jacobian, learn, landing_of)
        for _ in range(CORRECTION_ITERATIONS if learn.use_correction else 1):
            q = query(p_rein.p, p_rein.v, p_rein.w, target_xy, dv, learn)
            estimate = self.learner.estimate(q) if self.learner is not None else Estimate(np.zeros(2), 0.0, 0)
            if law == "none" or estimate.confidence < learn.min_confidence:
                return (
                    estimate,
                    np.zeros(3),
                    query(p_rein.p, p_rein.v, p_rein.w, target_xy, np.zeros(3), learn),
                )
            new = corrector(estimate.dp, target_xy - estimate.dp)
            if not learn.use_correction or np.max(np.abs(new - dv)) < DV_TOL_MPS:
                return estimate, new, q
            dv = dv + CORRECTION_DAMPING * (new - dv)
        return estimate, dv, q
