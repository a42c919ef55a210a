"""The paper's experiment (section 5) in the simulated world, and competitive play against the
simulated player.

An offline phase (no compensation) fills the memory; then each condition (none, y, xy, full)
returns the same kind of incoming balls to the same target. Two floors, each the spread of `none`
when the planner knows more than the robot does:
- the noise floor: the world's own physics and the ball's true state at the hitting plane, its
  spin included. What is left is the execution's and the landing observation's noise: what no
  learning can remove.
- the model floor: the world's own physics, the ball as the robot perceives it (the tracker, the
  spin seen or not as strategy.use_spin_estimate says). Learning can beat it: the landing error
  of an unseen spin or of the tracker's bias depends on the incoming ball, which the memory sees.
What no learning from the memory's query goes below, the learnable floor, is measured on a larger
sample of the same sessions in app/sim/predictability.py (`Session.learn` is its hook).
The spin-seen regime plays the same experiment with the planner using the tracker's spin estimate
(as the robot does), for the laws of sim.experiment.spin_seen_conditions. The side sessions (the
spin-seen regime and the floors) run in a second process when sim.experiment.workers is 2.

Competitive play (`play_match`): rallies against the player of app/sim/player.py under each
landing-point policy, the player's returns coming back as the robot's next balls; per policy and
level the points won per 100 balls (Wilson 95 % interval), the player's time margin and stroke
error, and the robot's own miss rate.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from statistics import NormalDist

import numpy as np

from ttbot.errors import PlanningRefusal
from ttbot.frames import Transform
from ttbot.physics.ballistics import solve_return
from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.prediction import landing
from ttbot.sim.ball_states import BallStates
from ttbot.sim.config import SimulatedRobot
from ttbot.sim.player import Level, MatchConfig, PlayerConfig, aims, body_at_hit, recover, respond, stroke
from ttbot.sim.world import Outcome, World
from ttbot.strategy.designation import Selection, to_world
from ttbot.strategy.learning import Learner
from ttbot.strategy.memory import Memory, ReturnRecord
from ttbot.strategy.mode import ModeConfig
from ttbot.strategy.planner import Planner, Refusal, as_planned
from ttbot.strategy.region import LandingRegion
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
    noise_floor: Condition  # `none` planned on the world's physics and the true ball
    model_floor: Condition  # `none` planned on the world's physics and the perceived ball
    conditions: dict[str, Condition]
    learner: Learner  # the memory and estimator at the end
    spin_seen: dict[str, Condition] = field(default_factory=dict)  # the conditions with the spin estimate

    def summary(self) -> dict:
        out = {
            "noise_floor_std_y": self.noise_floor.summary()["std_y"],
            "model_floor_std_y": self.model_floor.summary()["std_y"],
            "conditions": {name: c.summary() for name, c in self.conditions.items()},
        }
        if self.spin_seen:
            out["spin_seen"] = {name: c.summary() for name, c in self.spin_seen.items()}
        return out


class Session:
    """The world, a planner on some physics, its memory, and a stream of incoming balls."""

    def __init__(
        self, cfg: SimulatedRobot, balls: BallStates, planning: PhysicsParams, seed: int, oracle: bool = False
    ) -> None:
        self.cfg = cfg
        self.balls = balls
        self.oracle = oracle  # the planner is handed the true ball at the hitting plane, its spin included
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
        """P_rein as the planner takes it on the robot (the spin estimate only with use_spin_estimate);
        the true ball for an oracle session."""
        if self.oracle:
            return true
        if self.cfg.sim.world.perception == "noise":
            seen = self.world.perceive(true, self.rng)
        else:
            tracker = BallTracker(self.planning, self.cfg.tracker)  # the robot's tracker runs its own model
            hit = self.cfg.hitting
            seen = self.world.track(start, true, tracker, hit.plane_y_m, hit.bounces_allowed, self.rng)
        return None if seen is None else as_planned(seen, self.cfg.strategy.use_spin_estimate)

    def play(self, law: str, cond: Condition) -> float:
        """One return under `law`, recorded in `cond` and (if it was observed) in the memory; its
        landing error along the landing frame's Y [m] (nan: it did not cross the net)."""
        start, true = self._incoming()
        seen = self._perceive(start, true)
        if seen is None:
            cond.attempts += 1
            cond.refusals["not_tracked"] = cond.refusals.get("not_tracked", 0) + 1
            return math.nan
        plan = self.planner.plan(seen, self.cfg.mode, cid=self.cfg.sim.experiment.cid, law=law)
        cond.attempts += 1
        if isinstance(plan, Refusal):
            cond.refusals[plan.reason] = cond.refusals.get(plan.reason, 0) + 1
            return math.nan
        out = self.world.execute(true, plan.racket, self.rng)
        cond.hits += out.on_opponent_half
        if out.end not in ("landed", "off_table"):
            return math.nan  # into the net: no landing point to learn from
        error_y = math.nan
        if out.landed_xy[1] > 0.0:  # the statistics are of returns that crossed the net (misses: hit rate)
            landed_yz = self.cfg.frames.landing.from_world([*out.landed_xy, 0.0])[1:]
            cond.landed_yz.append(landed_yz)
            error_y = float(landed_yz[0] - cond.target_yz[0])
        if out.on_opponent_half:  # the landing cameras see the table's far half, as the tracker's landing events do
            record = self.planner.record(seen, plan, out.observed_xy)
            if record is not None:
                self.learn(record, out)
        return error_y

    def learn(self, record: ReturnRecord, outcome: Outcome) -> None:
        """An observed return's record, for the memory (outcome: what the world did, its true landing)."""
        self.learner.add(record)


def target_yz(cfg: SimulatedRobot) -> np.ndarray:
    """The experiment's landing point (Y, Z) [m] in the landing frame."""
    return Planner(cfg.strategy, cfg.physics, cfg.frames.landing).target(cfg.mode, cfg.sim.experiment.cid, None)[1]


def play_conditions(
    cfg: SimulatedRobot, balls: BallStates, laws: tuple[str, ...]
) -> tuple[dict[str, Condition], Learner]:
    """The offline phase, then sim.experiment.returns_per_condition returns under each law in turn."""
    exp = cfg.sim.experiment
    session = Session(cfg, balls, cfg.physics, exp.seed)
    offline = Condition(target_yz(cfg))
    for _ in range(exp.offline_returns):
        session.play("none", offline)
    conditions = {}
    for law in laws:
        conditions[law] = Condition(target_yz(cfg))
        for _ in range(exp.returns_per_condition):
            session.play(law, conditions[law])
    return conditions, session.learner


def play_floor(cfg: SimulatedRobot, balls: BallStates, oracle: bool) -> Condition:
    """`none` planned on the world's own physics: the noise floor (oracle: the true ball) or the model floor."""
    exp = cfg.sim.experiment
    world = World(cfg.physics, cfg.sim.world)
    session = Session(cfg, balls, world.physics, exp.seed + (2 if oracle else 1), oracle=oracle)
    floor = Condition(target_yz(cfg))
    for _ in range(exp.returns_per_condition):
        session.play("none", floor)
    return floor


def spin_seen(cfg: SimulatedRobot) -> SimulatedRobot:
    """cfg with the planner using the tracker's spin estimate."""
    return replace(cfg, strategy=replace(cfg.strategy, use_spin_estimate=True))


def _side_sessions(cfg: SimulatedRobot, balls: BallStates) -> tuple[Condition, Condition, dict[str, Condition]]:
    """The floors and the spin-seen regime: everything but the main conditions."""
    laws = cfg.sim.experiment.spin_seen_conditions
    seen = play_conditions(spin_seen(cfg), balls, laws)[0] if laws else {}
    return play_floor(cfg, balls, oracle=True), play_floor(cfg, balls, oracle=False), seen


def run_experiment(cfg: SimulatedRobot, balls: BallStates) -> ExperimentResult:
    """The protocol of cfg.sim.experiment: offline phase, each condition, the floors and the spin-seen
    regime (those in a second process when sim.experiment.workers is 2: the results are the same)."""
    exp = cfg.sim.experiment
    if exp.workers < 2:
        conditions, learner = play_conditions(cfg, balls, exp.conditions)
        noise_floor, model_floor, seen = _side_sessions(cfg, balls)
        return ExperimentResult(noise_floor, model_floor, conditions, learner, seen)
    with ProcessPoolExecutor(max_workers=1) as pool:
        side = pool.submit(_side_sessions, cfg, balls)
        conditions, learner = play_conditions(cfg, balls, exp.conditions)
        noise_floor, model_floor, seen = side.result()
    return ExperimentResult(noise_floor, model_floor, conditions, learner, seen)


# -- competitive play against the simulated player (app/sim/player.py) -------------------------

OWN_POLICY = "least_time"


@dataclass(frozen=True)
class Policy:
    """How the robot designates its returns: the mode, the index (None: the mode's), the selection."""

    name: str
    mode: ModeConfig
    cid: float | None = None
    selection: Selection = "paper"


def policies(match: MatchConfig, cooperative: ModeConfig, competitive: ModeConfig) -> list[Policy]:
    """Cooperative play (P_OO), the paper's designation at each index, far_from_opponent, and the own
    policy (least_time: the candidate that leaves the player the least time, for the robot's risk);
    only those named in match.policies if it names any."""
    every = [
        Policy("cooperative", cooperative),
        *(Policy(f"Cid {c:g}", competitive, c) for c in match.indices),
        Policy(f"far_from_opponent {match.policy_cid:g}", competitive, match.policy_cid, "far_from_opponent"),
        Policy(OWN_POLICY, competitive),
    ]
    return [p for p in every if not match.policies or p.name in match.policies]


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n (95 % for z = 1.96)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


@dataclass
class Tally:
    """One policy against one player: the robot's balls and how each point ended."""

    balls: int = 0  # incoming balls the robot had to play
    won: int = 0
    lost: int = 0
    strokes: int = 0  # balls the robot planned a return for (refusals count)
    robot_misses: int = 0  # ... that did not land on the far half (a refusal is one)
    not_played: int = 0  # tracker without a prediction, or a player's ball the robot cannot reach
    reached: int = 0  # the player got its racket to the robot's return
    out_of_reach: int = 0
    late: int = 0
    player_errors: int = 0  # the player's returns that did not land on the robot's half
    margins_s: list[float] = field(default_factory=list)  # the player's time margin of each return it could reach
    stroke_errors_m: list[float] = field(default_factory=list)  # its returns' landings from their aims
    robot_errors_xy_m: list[np.ndarray] = field(default_factory=list)  # the robot's landings from its targets

    def row(self) -> dict:
        lo, hi = wilson(self.won, self.balls)
        errors = np.array(self.robot_errors_xy_m).reshape(-1, 2)
        return {
            "balls": self.balls,
            "won_per_100": 100.0 * self.won / self.balls if self.balls else 0.0,
            "won_ci_95": [100.0 * lo, 100.0 * hi],
            "lost_per_100": 100.0 * self.lost / self.balls if self.balls else 0.0,
            "robot_miss_rate": self.robot_misses / self.strokes if self.strokes else 0.0,
            "not_played": self.not_played,
            "player_out_of_reach": self.out_of_reach,
            "player_late": self.late,
            "player_errors": self.player_errors,
            "player_margin_s": float(np.mean(self.margins_s)) if self.margins_s else math.nan,
            "player_stroke_error_m": float(np.mean(self.stroke_errors_m)) if self.stroke_errors_m else math.nan,
            "robot_rms_error_xy_m": np.sqrt(np.mean(errors**2, axis=0)).tolist() if len(errors) else [],
        }


class _Aimed(Planner):
    """A planner whose next landing point the harness sets (the own policy designates it itself)."""

    aim_yz: np.ndarray | None = None

    def target(self, mode: ModeConfig, cid: float | None, opponent_xy: np.ndarray | None) -> tuple[float, np.ndarray]:
        if self.aim_yz is None:
            return super().target(mode, cid, opponent_xy)
        return float(self.region.cid(self.aim_yz[None])[0]), self.aim_yz.copy()


def robot_miss_chance(target_xy: np.ndarray, sigma_m: tuple[float, float], physics: PhysicsParams) -> float:
    """The chance that a return aimed at target_xy [m] with a landing spread sigma_m [m] across and
    along the table misses the far half (independent normal errors)."""
    half_w, end = 0.5 * physics.table.width_m, 0.5 * physics.table.length_m
    x, y = map(float, target_xy)
    across, along = NormalDist(0.0, sigma_m[0]).cdf, NormalDist(0.0, sigma_m[1]).cdf
    return 1.0 - (across(half_w - x) - across(-half_w - x)) * (along(end - y) - along(-y))


class LeastTime:
    """The own policy: of the vertices of the contours of match.least_time_indices, the landing point
    (Y, Z) [m] whose return leaves the assumed player, at its position as the cameras see it, the
    least time margin, plus risk_weight_s times the robot's chance to miss it.

    The return to each candidate is predicted spinless with the nominal model from P_rein; in the
    net-clearance mode with the flight time its first net-clearance solve found (a fixed-time solve
    costs a tenth), solved for the clearance again only where that time would hit the net."""

    def __init__(
        self, mode: ModeConfig, region: LandingRegion, landing: Transform, physics: PhysicsParams, player: PlayerConfig,
        match: MatchConfig,
    ) -> None:  # fmt: skip
        self.mode, self.physics, self.player, self.match = mode, physics, player, match
        self.candidates = np.concatenate([region.contour(c) for c in match.least_time_indices])
        self.xy = [to_world(landing, yz)[:2] for yz in self.candidates]
        self.flight_s: list[float | None] = [None] * len(self.candidates)

    def _solve(self, k: int, p_hit: np.ndarray):
        mode, physics = self.mode, self.physics
        if mode.return_free_dof == "flight_time":
            return solve_return(p_hit, self.xy[k], physics, flight_time_s=mode.flight_time_s)
        if self.flight_s[k] is not None:
            try:
                return solve_return(p_hit, self.xy[k], physics, flight_time_s=self.flight_s[k])
            except PlanningRefusal:
                pass  # that time hits the net from here: solve for the clearance
        sol = solve_return(p_hit, self.xy[k], physics, net_clearance_m=mode.net_clearance_m)
        self.flight_s[k] = sol.flight_time_s
        return sol

    def target(self, p_rein: BallState, seen_xy: np.ndarray) -> np.ndarray | None:
        """The landing point (Y, Z) [m] for the perceived ball (None: no candidate has a return)."""
        best, best_score = None, math.inf
        for k, yz in enumerate(self.candidates):
            try:
                sol = self._solve(k, p_rein.p)
            except PlanningRefusal:
                continue
            contact = landing(BallState(p_rein.t, p_rein.p, sol.v_out, np.zeros(3)), self.physics).state
            margin = respond(contact, p_rein.t, seen_xy, self.player, self.physics).margin_s
            risk = robot_miss_chance(self.xy[k], self.match.robot_sigma_m, self.physics)
            score = max(margin, -1.0) + self.match.risk_weight_s * risk
            if score < best_score:
                best, best_score = yz, score
        return best


def play_match(cfg: SimulatedRobot, balls: BallStates, policy: Policy, level: Level) -> Tally:
    """cfg.sim.match.balls balls of the robot under `policy` against the player at `level`: rally r
    is served and played from the seed [seed, r], so every policy meets the same serves and noise
    for as long as its rallies go the same way. The robot plans without learned correction."""
    match, player = cfg.sim.match, cfg.sim.opponent.levels.of(level)
    strategy = replace(cfg.strategy, designation=replace(cfg.strategy.designation, selection=policy.selection))
    session = Session(replace(cfg, strategy=strategy), balls, cfg.physics, match.seed)
    session.planner = planner = _Aimed(strategy, cfg.physics, cfg.frames.landing)
    physics, hitting = session.world.physics, cfg.hitting
    pool = np.random.default_rng(match.seed).permutation(len(balls))[: match.aims_pool]
    targets = aims([balls.state(int(i)) for i in pool], physics, player)
    assumed = cfg.sim.opponent.levels.of(match.assumed_level)
    own = LeastTime(policy.mode, planner.region, cfg.frames.landing, cfg.physics, assumed, match)
    tally, rally = Tally(), 0
    while tally.balls < match.balls:
        session.rng = rng = np.random.default_rng([match.seed, rally])
        rally += 1
        start, true = session._incoming()
        body, t_body = body_at_hit(start.p, player, physics.table.length_m), start.t
        for _ in range(match.max_rally):
            if tally.balls >= match.balls:
                break
            tally.balls += 1
            seen = session._perceive(start, true)
            if seen is None:
                tally.lost, tally.not_played = tally.lost + 1, tally.not_played + 1
                break
            t_seen = true.t - cfg.sim.world.plan_lead_s  # the cameras see the player when the plan is made
            seen_xy = recover(body, t_seen - t_body, player) + rng.normal(0.0, match.seen_sigma_m, 2)
            planner.aim_yz = own.target(seen, seen_xy) if policy.name == OWN_POLICY else None
            plan = planner.plan(seen, policy.mode, cid=policy.cid, law="none", opponent_xy=seen_xy)
            tally.strokes += 1
            if isinstance(plan, Refusal):
                tally.robot_misses, tally.lost = tally.robot_misses + 1, tally.lost + 1
                break
            outcome, contact = session.world.strike(true, plan.racket, rng)
            if outcome.end in ("landed", "off_table"):
                tally.robot_errors_xy_m.append(outcome.landed_xy - plan.target_xy)
            if not outcome.on_opponent_half:
                tally.robot_misses, tally.lost = tally.robot_misses + 1, tally.lost + 1
                break
            answer = respond(contact, true.t, recover(body, true.t - t_body, player), player, physics)
            if not answer.reached:
                tally.won += 1
                tally.out_of_reach += answer.reason == "out_of_reach"
                tally.late += answer.reason == "late"
                if answer.reason == "late":
                    tally.margins_s.append(answer.margin_s)
                break
            tally.reached += 1
            tally.margins_s.append(answer.margin_s)
            aim = targets[int(rng.integers(len(targets)))]
            start = stroke(answer, aim, player, physics, rng)
            body, t_body = answer.body_xy, answer.t_hit
            first = landing(start, physics)
            if first.end != "landed" or first.state.p[1] >= 0.0:
                tally.won, tally.player_errors = tally.won + 1, tally.player_errors + 1
                break
            tally.stroke_errors_m.append(float(np.linalg.norm(first.state.p[:2] - aim.landing_xy)))
            true = session.world.incoming(start, hitting.plane_y_m, hitting.bounces_allowed)
            if true is None:  # on the robot's half, but it never comes to the hitting plane
                tally.balls += 1
                tally.lost, tally.not_played = tally.lost + 1, tally.not_played + 1
                break
    return tally
