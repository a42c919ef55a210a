"""A world that changes during play: the changes, the figures of how soon the landing is back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ttbot.sim.changes import changed_world, first_held, judge, trailing
from ttbot.sim.world import ChangesConfig, WorldConfig


def test_each_change_is_the_one_it_names():
    base, ch = WorldConfig(k_d_scale=0.85, racket_bias_deg=(-1.0, 0.5)), ChangesConfig()
    assert changed_world(base, "new balls", 0, ch).k_d_scale == pytest.approx(0.85 * 1.10)
    assert changed_world(base, "racket swap", 0, ch).racket_bias_deg == pytest.approx((1.0, 0.5))
    start = changed_world(base, "rubber wear", 0, ch).racket_restitution_table
    half = changed_world(base, "rubber wear", 249, ch).racket_restitution_table
    worn = changed_world(base, "rubber wear", 10_000, ch).racket_restitution_table
    table = base.racket_restitution_table
    for (v, e), (v0, e0), (_, e_half), (_, e_worn) in zip(table, start, half, worn, strict=True):
        assert v0 == v and e0 == pytest.approx(e * (1 - 0.05 / 500))
        assert e_half == pytest.approx(e * 0.975) and e_worn == pytest.approx(e * 0.95)  # worn out at 500 returns
    assert changed_world(base, "", 3, ch) == base


def test_a_trailing_figure_skips_the_misses_and_waits_for_enough_returns():
    errors = np.array([1.0, math.nan, 3.0, 5.0])
    means = trailing(errors, window=2, least=1, figure=np.mean)
    assert means[0] == 1.0 and means[1] == 1.0 and means[2] == 3.0 and means[3] == 4.0
    assert np.isnan(trailing(errors, window=4, least=4, figure=np.mean)).all()


def test_a_figure_is_back_only_once_it_stays_back():
    ok = np.array([False, True, False, True, True, True, False])
    assert first_held(ok, hold=3) == 4  # the dip at 2 does not count
    assert first_held(ok, hold=1) == 2
    assert first_held(np.array([False, False]), hold=1) is None


def test_the_judge_counts_a_step_back_when_learning_takes_it_up():
    ch = ChangesConfig(mean_window=20, spread_window=40, hold=20)
    rng = np.random.default_rng(1)
    steady = rng.normal(0.0, 0.05, 300)
    step = 0.08 * np.exp(-np.arange(300) / 15.0)  # taken up in about 15 returns
    result = judge("racket swap", rng.normal(0.0, 0.05, 300) + step, steady, ch)
    f = result.figures
    assert f["first_mean_error_m"] > 0.02
    assert 10 <= f["returns_to_mean_error"] <= 80
    assert f["returns_to_spread"] is not None and f["end_spread_ratio"] < 1.3
    never = judge("racket swap", rng.normal(0.0, 0.05, 300) + 0.08, steady, ch).figures
    assert never["returns_to_mean_error"] is None and never["worst_mean_error_after_settle_m"] > 0.05


@pytest.mark.usefixtures("shared_data")
def test_after_a_racket_swap_the_level_brings_the_landing_back_and_a_memory_that_never_forgets_does_not(shared_data):
    from ttbot.config import config_dir
    from ttbot.settings import load_config
    from ttbot.sim.ball_states import load_ball_states
    from ttbot.sim.changes import play_change

    short = [
        "sim.experiment.offline_returns=100",
        "sim.experiment.changes.before_returns=150",
        "sim.experiment.changes.after_returns=150",
    ]
    never = ["strategy.learning.follow=none", "strategy.learning.half_life_returns=0"]
    errors = {}
    for name, sets in (("level", short), ("never", short + never)):
        cfg = load_config([config_dir() / "scenarios" / "paper.toml"], sets)
        balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
        after = play_change(cfg, balls, "racket swap")[1]
        late = after[50:]
        errors[name] = abs(float(np.nanmean(late)))
    assert errors["level"] < 0.02 < 0.035 < errors["never"]  # a memory that never forgets stays off
