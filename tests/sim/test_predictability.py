"""The held-out predictability of the residual: a floor for the spread learning can reach."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.strategy.test_memory import record
from ttbot.sim.predictability import held_out_errors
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
