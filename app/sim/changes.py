"""A world that changes during play: does the learning memory follow it?

The experiment's session (app/sim/experiment.py) plays the offline phase and `before_returns` under
full compensation; then the world changes and it plays `after_returns` more:
- new balls: a step, the true drag k_d times `new_balls_k_d`;
- racket swap: a step, the racket's attitude bias about x (the face's tilt back) plus
  `racket_swap_deg`;
- rubber wear: a drift, the racket's restitution curve falling by `rubber_wear` (a share) evenly
  over `wear_returns` returns.
Each changed session is paired with one whose world does not change: every return k of both
draws its ball and noise from the seed [seed, k], so the unchanged session's spread at the same
returns is the steady state the changed one is held to.

The figures of a change, from the landing errors e_k along the landing frame's Y (landed minus
target) of the returns after it (a return that does not cross the net has none):
- mean error at k: |mean e| of the last `mean_window` returns up to k (all since the change while
  fewer; at least 10);
- spread at k: the std of e over the last `spread_window` returns (at least 30), against the
  unchanged session's over the same returns;
- returns until back: the first k from which the figure stays within its bound (2 cm; 1.1 x)
  for `hold` returns (a dip by chance does not count); None: not back in after_returns;
- the drift's worst mean error after `drift_settle` returns.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from ttbot.sim.ball_states import BallStates
from ttbot.sim.config import SimulatedRobot
from ttbot.sim.experiment import Condition, Session, target_yz
from ttbot.sim.world import MIN_MEAN_RETURNS, MIN_SPREAD_RETURNS, ChangesConfig, World, WorldConfig

CHANGES = ("new balls", "racket swap", "rubber wear")


def changed_world(base: WorldConfig, change: str, k: int, cfg: ChangesConfig) -> WorldConfig:
    """The world of return k (0: the first) after `change` ("" or None: the unchanged one)."""
    if change == "new balls":
        return replace(base, k_d_scale=base.k_d_scale * cfg.new_balls_k_d)
    if change == "racket swap":
        about_x, about_z = base.racket_bias_deg
        return replace(base, racket_bias_deg=(about_x + cfg.racket_swap_deg, about_z))
    if change == "rubber wear":
        worn = 1.0 - cfg.rubber_wear * min((k + 1) / cfg.wear_returns, 1.0)
        return replace(base, racket_restitution_table=tuple((v, e * worn) for v, e in base.racket_restitution_table))
    return base


def play_change(cfg: SimulatedRobot, balls: BallStates, change: str) -> tuple[np.ndarray, np.ndarray]:
    """The landing errors along Y [m] (nan: no landing past the net) of the returns before and after
    `change` ("" for the unchanged world), each return's draws from the seed [seed, k]."""
    exp, ch = cfg.sim.experiment, cfg.sim.experiment.changes
    session = Session(cfg, balls, cfg.physics, exp.seed)
    target = target_yz(cfg)
    k = 0

    def play(law: str, world_cfg: WorldConfig | None = None) -> float:
        nonlocal k
        session.rng = np.random.default_rng([exp.seed, k])
        k += 1
        if world_cfg is not None:
            session.world = World(cfg.physics, world_cfg)
        return session.play(law, Condition(target))

    for _ in range(exp.offline_returns):
        play("none")
    before = np.array([play("full") for _ in range(ch.before_returns)])
    after = np.array([play("full", changed_world(cfg.sim.world, change, j, ch)) for j in range(ch.after_returns)])
    return before, after


def trailing(errors: np.ndarray, window: int, least: int, figure) -> np.ndarray:
    """figure(errors of the last `window` returns up to k) for each k (nan with fewer than `least`)."""
    out = np.full(len(errors), math.nan)
    for k in range(len(errors)):
        seen = errors[max(0, k + 1 - window) : k + 1]
        seen = seen[np.isfinite(seen)]
        if len(seen) >= least:
            out[k] = figure(seen)
    return out


def first_held(ok: np.ndarray, hold: int) -> int | None:
    """The first k (1-based: returns after the change) from which ok holds for `hold` returns, or up
    to the end when fewer are left (None: never)."""
    for k in range(len(ok)):
        if ok[k] and np.all(ok[k : k + hold]):
            return k + 1
    return None


@dataclass(frozen=True)
class ChangeResult:
    """One change against the unchanged session, with the figures of the module docstring."""

    change: str
    errors_m: np.ndarray  # landing errors along Y after the change [m]
    mean_error_m: np.ndarray  # trailing mean error [m]
    spread_ratio: np.ndarray  # trailing spread / the unchanged session's at the same returns
    figures: dict


def judge(change: str, errors_m: np.ndarray, steady_errors_m: np.ndarray, ch: ChangesConfig) -> ChangeResult:
    """The figures of one change's landing errors against the unchanged session's."""
    mean_error = np.abs(trailing(errors_m, ch.mean_window, MIN_MEAN_RETURNS, np.mean))
    steady_mean = np.abs(trailing(steady_errors_m, ch.mean_window, MIN_MEAN_RETURNS, np.mean))
    spread = trailing(errors_m, ch.spread_window, MIN_SPREAD_RETURNS, np.std)
    ratio = spread / trailing(steady_errors_m, ch.spread_window, MIN_SPREAD_RETURNS, np.std)
    settled = slice(ch.drift_settle, None)
    figures = {
        "returns_to_mean_error": first_held(mean_error < ch.back_error_m, ch.hold),
        "returns_to_spread": first_held(ratio <= ch.back_spread, ch.hold),
        "first_mean_error_m": float(np.nanmax(mean_error[: ch.mean_window])),
        "worst_mean_error_after_settle_m": float(np.nanmax(mean_error[settled])),
        "steady_worst_mean_error_after_settle_m": float(np.nanmax(steady_mean[settled])),
        "end_mean_error_m": float(mean_error[-1]),
        "end_spread_ratio": float(ratio[-1]),
        "missed": int(np.sum(~np.isfinite(errors_m))),
    }
    return ChangeResult(change, errors_m, mean_error, ratio, figures)


def run_changes(cfg: SimulatedRobot, balls: BallStates) -> list[ChangeResult]:
    """Each change of CHANGES against the unchanged session (in sim.experiment.workers processes)."""
    names = ("", *CHANGES)
    if cfg.sim.experiment.workers < 2:
        runs = [play_change(cfg, balls, name) for name in names]
    else:
        with ProcessPoolExecutor(max_workers=cfg.sim.experiment.workers) as pool:
            runs = list(pool.map(play_change, [cfg] * len(names), [balls] * len(names), names))
    steady, ch = runs[0][1], cfg.sim.experiment.changes
    return [judge(name, after, steady, ch) for name, (_, after) in zip(CHANGES, runs[1:], strict=True)]
