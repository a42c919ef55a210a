"""How much of the landing residual the learning's query can predict at all.

Learning can take out of the landing spread only what the query q predicts of the residual; the
rest (the execution's and the landing observation's noise, perception's error, what the query
does not hold, such as an unseen spin's part the incoming flight does not show) stays in every
compensated return. So the held-out error of the best predictor of the residual from q bounds
from below the spread full compensation can reach.

On a memory of an experiment (records in the order they were learned), the first `fit_share`
fit and the rest are predicted, along y (the table's length, the landing frame's Y):
- the mean of the fitted residuals (what a constant correction leaves);
- a global linear model of the standardised q, ridge-regularised (Hoerl & Kennard 1970): the
  residual's smooth dependence on the incoming ball and the stroke, fitted on every record;
- the configured estimator (app/strategy/dwa.py) built on the fitted records.

The learnable floor (`learnable_floor`) asks the same of a sample far larger than the
experiment's memory, made the way compensated returns are: after the offline phase,
sim.experiment.learnable.returns returns under full compensation by the configured learning (so
their strokes are the corrected ones: a shorter landing is a slower stroke, which spreads less);
the residual of each along Y (the nominal model's, for the command sent, as the memory records
it) predicted by ridge polynomials of the query up to `degree`, fitted on fit_share of them and
scored on the rest against the true landing point (the landing cameras' noise is in the residual
learned from, not in a return's spread). A correction by a predictor f lands a return at
target - f(q) + residual: the held-out spread of residual - f(q) for the best of them is what no
learning from this query goes below (to first order: a correction by f instead of the memory's
estimate changes the stroke a little, and the residual with it). It is the floor of the
predictors tried, so an upper bound of the true one: on config/scenarios/paper.toml (spin
unseen) 6,000 returns give 0.0713 m (the cubic), 20,000 give 0.0670 m (degree 4; degrees 1-5
0.0715, 0.0685, 0.0675, 0.0670, 0.0675 m: the fifth overfits).
The polynomial terms are ten lines of numpy; scikit-learn's PolynomialFeatures and Ridge would
be a dependency of some 40 MB for them.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from itertools import combinations_with_replacement

import numpy as np

from ttbot.sim.ball_states import BallStates
from ttbot.sim.config import SimulatedRobot
from ttbot.sim.experiment import Condition, Session, spin_seen, target_yz
from ttbot.sim.world import Outcome
from ttbot.strategy.dwa import DwaEstimator
from ttbot.strategy.learning import ALL_FEATURES, LearningConfig, features_of, query
from ttbot.strategy.memory import Memory, ReturnRecord

RIDGE = 10.0  # of the global models, in standardised units (0.1-100 move the linear one's error by under 3 %)
MIN_HELD_OUT = 30  # fewer held-out returns measure no spread
CONSTANT_SD = 1e-12  # a feature constant over the fitted records (a spin the planner does not use) is left out


def polynomial_terms(z: np.ndarray, degree: int) -> np.ndarray:
    """The monomials of the columns of z (n, d) up to `degree`, the constant first: (n, C(d + degree, d))."""
    columns = [np.ones(len(z))]
    for k in range(1, degree + 1):
        columns += [np.prod(z[:, list(idx)], axis=1) for idx in combinations_with_replacement(range(z.shape[1]), k)]
    return np.column_stack(columns)


def ridge_fit(a: np.ndarray, y: np.ndarray) -> np.ndarray:
    """beta of (A'A + lambda I) beta = A'y, the first column (the intercept) not shrunk (Hoerl & Kennard 1970)."""
    penalty = RIDGE * np.eye(a.shape[1])
    penalty[0, 0] = 0.0
    return np.linalg.solve(a.T @ a + penalty, a.T @ y)


def held_out_errors(memory: Memory, learn: LearningConfig, fit_share: float = 0.6) -> dict[str, float]:
    """RMS error [m] along y of each predictor on the held-out records, and the counts."""
    names = features_of(learn)
    q, r = memory.column(*names), memory.column("residual_x", "residual_y")
    if learn.follow == "level":  # the memory learns what the level did not take up
        r = r - memory.column("level_x", "level_y")
    cut = int(fit_share * len(q))
    if cut < len(names) + 2 or len(q) - cut < 2:
        raise ValueError(f"{len(q)} records are too few to fit and hold out")
    mu, sd = q[:cut].mean(axis=0), np.maximum(q[:cut].std(axis=0), 1e-9)
    a, b = polynomial_terms((q[:cut] - mu) / sd, 1), polynomial_terms((q[cut:] - mu) / sd, 1)
    beta = ridge_fit(a, r[:cut, 1])
    pick = [ALL_FEATURES.index(name) for name in names]
    with np.errstate(divide="ignore"):  # weight 0: scale inf, the feature ignored (as the learner does)
        scale = (
            np.maximum(q[:cut].std(axis=0), np.array(learn.feature_floor)[pick]) / np.array(learn.feature_weights)[pick]
        )
    estimator = DwaEstimator(q[:cut], r[:cut], scale, learn.settings())
    local = np.array([estimator.estimate(x).dp[1] for x in q[cut:]])
    truth = r[cut:, 1]

    def rms(pred) -> float:
        return float(np.sqrt(np.mean(np.square(pred - truth))))

    return {
        "fitted": cut,
        "held_out": len(q) - cut,
        "mean": rms(r[:cut, 1].mean()),
        "global_linear": rms(b @ beta),
        "estimator": rms(local),
    }


@dataclass(frozen=True)
class LearnableFloor:
    """What a correction by a predictor of the query leaves of the landing spread along Y [m]."""

    returns: int  # returns under full compensation observed, fitted and held out
    mean_y: float  # their mean landing Y [m] (landing frame)
    std_y: float  # their spread, the configured learning's correction
    held_out_std_y: dict[int, float]  # polynomial degree -> the held-out spread after its correction

    @property
    def floor_std_y(self) -> float:
        """The best predictor's: the learnable floor."""
        return min(self.held_out_std_y.values())

    def summary(self) -> dict:
        return {
            "returns": self.returns,
            "mean_y": self.mean_y,
            "std_y": self.std_y,
            "held_out_std_y": {str(k): v for k, v in self.held_out_std_y.items()},
            "floor_std_y": self.floor_std_y,
        }


class _Sampling(Session):
    """A session that also keeps each observed return's record (learned from or not) and true landing point."""

    def __init__(self, cfg: SimulatedRobot, balls: BallStates, seed: int) -> None:
        super().__init__(cfg, balls, cfg.physics, seed)
        self.samples: list[tuple[ReturnRecord, np.ndarray]] = []

    def learn(self, record: ReturnRecord, outcome: Outcome) -> None:
        super().learn(record, outcome)
        self.samples.append((record, outcome.landed_xy))


def learnable_floor(cfg: SimulatedRobot, balls: BallStates, seed: int) -> LearnableFloor:
    """The learnable floor of cfg's world and regime (the module's docstring), its returns drawn from seed."""
    exp = cfg.sim.experiment
    session = _Sampling(cfg, balls, seed)
    offline = Condition(target_yz(cfg))
    for _ in range(exp.offline_returns):
        session.play("none", offline)
    session.samples, full = [], Condition(target_yz(cfg))
    for _ in range(exp.learnable.returns):
        session.play("full", full)
    return LearnableFloor(
        returns=len(session.samples),
        mean_y=full.summary()["mean_y"],
        std_y=full.summary()["std_y"],
        held_out_std_y=_held_out_spreads(session.samples, cfg, exp.learnable.degree, exp.learnable.fit_share),
    )


def _held_out_spreads(
    samples: list[tuple[ReturnRecord, np.ndarray]], cfg: SimulatedRobot, degree: int, fit_share: float
) -> dict[int, float]:
    """Degree -> the held-out spread along Y [m] of the true landing less that polynomial's
    prediction of the residual (fitted on the observed residuals of the first fit_share)."""
    learn, along = cfg.strategy.learning, cfg.frames.landing.rotation[:2, 1]  # world (x, y) -> landing Y
    q = np.array([query(r.p_rein, r.v_rein, r.w_rein, r.target_xy, r.dv_out, learn) for r, _ in samples])
    observed = np.array([r.residual_xy @ along for r, _ in samples])
    true = np.array([(r.residual_xy - r.landed_xy + landed) @ along for r, landed in samples])
    cut = int(fit_share * len(q))
    sd = q[:cut].std(axis=0)
    keep = sd > CONSTANT_SD
    terms = math.comb(int(keep.sum()) + degree, degree)
    if cut < terms or len(q) - cut < MIN_HELD_OUT:
        raise ValueError(
            f"{len(q)} observed returns are too few to fit {terms} terms and hold out {MIN_HELD_OUT}"
            f" (fit_share {fit_share})"
        )
    z = (q[:, keep] - q[:cut, keep].mean(axis=0)) / sd[keep]
    spreads = {}
    for k in range(1, degree + 1):
        a = polynomial_terms(z, k)
        beta = ridge_fit(a[:cut], observed[:cut])
        spreads[k] = float(np.std(true[cut:] - a[cut:] @ beta))
    return spreads


def learnable_floors(cfg: SimulatedRobot, balls: BallStates) -> dict[str, LearnableFloor]:
    """The learnable floor of the configured regime ("conditions") and, when the experiment has it,
    of the spin-seen one ("spin_seen"), as ExperimentResult.summary() names them; in
    sim.experiment.workers processes (the results are the same)."""
    exp = cfg.sim.experiment
    regimes = {"conditions": cfg} | ({"spin_seen": spin_seen(cfg)} if exp.spin_seen_conditions else {})
    seed = exp.seed + 3  # the floors of the experiment draw from seed + 1 and + 2
    if exp.workers < 2:
        return {name: learnable_floor(c, balls, seed) for name, c in regimes.items()}
    with ProcessPoolExecutor(max_workers=len(regimes)) as pool:
        futures = {name: pool.submit(learnable_floor, c, balls, seed) for name, c in regimes.items()}
        return {name: f.result() for name, f in futures.items()}
