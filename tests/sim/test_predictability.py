"""The held-out predictability of the residual, and the learnable floor: what learning from the query can reach."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.strategy.test_memory import record
from ttbot.config import config_dir
from ttbot.settings import load_config
from ttbot.sim.ball_states import load_ball_states
from ttbot.sim.predictability import held_out_errors, learnable_floor, polynomial_terms, ridge_fit
from ttbot.strategy.memory import Memory


def memory_of(n: int, noise_m: float, seed: int = 1) -> Memory:
    """Records whose residual along y is 0.1 s x (v_y + 5) plus white noise of noise_m."""
    memory, rng = Memory(":memory:"), np.random.default_rng(seed)
    for i in range(n):
        base = record(i)
        v = base.v_rein + rng.normal(0.0, 0.5, 3)
        memory.add(replace(base, v_rein=v, residual_xy=np.array([0.0, 0.1 * (v[1] + 5.0) + rng.normal(0.0, noise_m)])))
    return memory


def test_what_the_query_predicts_is_taken_out_and_the_noise_is_left(cfg):
    held = held_out_errors(memory_of(500, 0.03), cfg.strategy.learning)
    assert held["fitted"] == 300 and held["held_out"] == 200
    assert held["global_linear"] == pytest.approx(0.03, rel=0.15)  # the noise: nothing predicts it
    assert held["estimator"] == pytest.approx(0.03, rel=0.25)
    assert held["mean"] > 1.5 * held["global_linear"]  # a constant leaves the 5 cm of v_y's effect


def test_too_few_records_are_one_clear_error(cfg):
    with pytest.raises(ValueError, match="too few"):
        held_out_errors(memory_of(10, 0.03), cfg.strategy.learning)


def test_the_polynomial_terms_are_every_monomial_up_to_the_degree():
    z = np.array([[2.0, 3.0]])
    assert polynomial_terms(z, 2).tolist() == [[1.0, 2.0, 3.0, 4.0, 6.0, 9.0]]  # 1, a, b, a^2, ab, b^2
    assert polynomial_terms(np.zeros((4, 5)), 3).shape == (4, 56)  # C(5 + 3, 3)


def test_a_cubic_dependence_is_taken_out_by_the_cubic_and_not_by_the_line():
    rng = np.random.default_rng(4)
    z = rng.normal(size=(3000, 3))
    y = 0.05 * z[:, 0] ** 3 - 0.04 * z[:, 1] * z[:, 2] + rng.normal(0.0, 0.01, 3000)

    def held_out(degree: int) -> float:
        a = polynomial_terms(z, degree)
        beta = ridge_fit(a[:2000], y[:2000])
        return float(np.std(y[2000:] - a[2000:] @ beta))

    assert held_out(3) == pytest.approx(0.01, rel=0.1)  # the noise: nothing predicts it
    assert held_out(1) > 3 * held_out(3)


@pytest.fixture(scope="module")
def floor(shared_data):
    cfg = load_config(
        [config_dir() / "scenarios" / "paper.toml"],
        ["sim.experiment.learnable.returns=800"],
    )
    balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
    return cfg, balls, learnable_floor(cfg, balls, seed=5)


def test_the_learnable_floors_returns_are_compensated_ones(floor):
    cfg, _, f = floor
    assert f.mean_y == pytest.approx(1.6, abs=0.02)  # uncorrected, they land 0.2 m long
    assert f.returns > 0.95 * cfg.sim.experiment.learnable.returns  # the ones the landing cameras saw


def test_the_learnable_floor_is_what_the_best_predictor_leaves_of_the_spread(floor):
    _, _, f = floor
    assert set(f.held_out_std_y) == {1, 2, 3}
    assert f.floor_std_y > 0.03  # the execution's and the landing's noise stay (paper.toml's noise floor: 0.031 m)
    assert 0.9 < f.std_y / f.floor_std_y < 1.25  # the memory's own correction lands near the floor, not below it


def test_the_same_seed_gives_the_same_learnable_floor(floor):
    cfg, balls, f = floor
    assert learnable_floor(cfg, balls, seed=5) == f


def test_too_few_returns_for_the_learnable_floor_are_one_clear_error(shared_data):
    cfg = load_config(
        [config_dir() / "scenarios" / "paper.toml"],
        ["sim.experiment.learnable.returns=100", "sim.experiment.learnable.fit_share=0.95"],
    )  # fmt: skip
    balls = load_ball_states(shared_data / cfg.sim.ball_states).towards_robot()
    with pytest.raises(ValueError, match="too few"):
        learnable_floor(cfg, balls, seed=5)
