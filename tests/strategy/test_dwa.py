"""Distance weighted averaging: kernel, bandwidth, fallback, confidence, the KD-tree tail."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.strategy import dwa
from ttbot.strategy.dwa import DwaEstimator, DwaSettings

SETTINGS = DwaSettings(
    order=0,
    bandwidth="knn",
    k_neighbours=20,
    bandwidth_factor=1.5,
    fixed_radius=0.5,
    fallback="zero",
    confidence_half=5.0,
    ridge=1e-6,
)


def field(x: np.ndarray) -> np.ndarray:
    return np.column_stack([0.1 + 0.0 * x[:, 0], 0.2 + 0.3 * x[:, 0] - 0.1 * x[:, 1]])


def test_a_constant_error_is_estimated_exactly():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 3))
    est = DwaEstimator(x, np.tile([0.1, -0.2], (300, 1)), np.ones(3), SETTINGS).estimate(np.zeros(3))
    assert est.dp == pytest.approx([0.1, -0.2]) and est.neighbours == 20


def test_the_weights_are_the_tricube_of_the_scaled_distance():
    x = np.array([[0.0], [1.0], [2.0], [3.0]])
    r = np.column_stack([np.zeros(4), [0.0, 1.0, 2.0, 3.0]])
    est = DwaEstimator(x, r, np.ones(1), replace(SETTINGS, k_neighbours=3, bandwidth_factor=1.5)).estimate([0.0])
    u = np.array([0.0, 1.0, 2.0]) / 3.0
    k = (1 - u**3) ** 3
    assert est.dp[1] == pytest.approx(k @ [0.0, 1.0, 2.0] / k.sum())


def test_local_linear_follows_a_trend_that_averaging_smooths_away():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, size=(400, 2))
    q = np.array([0.9, -0.8])  # near a corner: the average is pulled inwards
    avg = DwaEstimator(x, field(x), np.ones(2), SETTINGS).estimate(q).dp
    lin = DwaEstimator(x, field(x), np.ones(2), replace(SETTINGS, order=1)).estimate(q).dp
    truth = field(q[None])[0]
    assert np.abs(lin - truth).max() < 1e-3 < np.abs(avg - truth).max()


def test_the_scaling_n_decides_which_records_are_near():
    x = np.array([[0.0, 0.0], [0.05, 5.0], [2.0, 0.0]])
    r = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])
    s = replace(SETTINGS, k_neighbours=1)
    assert DwaEstimator(x[1:], r[1:], np.array([1.0, 1.0]), s).estimate([0.0, 0.0]).dp[1] == 2.0
    assert DwaEstimator(x[1:], r[1:], np.array([1.0, 100.0]), s).estimate([0.0, 0.0]).dp[1] == 1.0


def test_with_no_neighbour_in_a_fixed_kernel_the_fallback_is_used_with_no_confidence():
    x = np.array([[5.0, 5.0], [6.0, 6.0]])
    r = np.array([[0.1, 0.2], [0.3, 0.4]])
    fixed = replace(SETTINGS, bandwidth="fixed", fixed_radius=1.0)
    zero = DwaEstimator(x, r, np.ones(2), fixed).estimate([0.0, 0.0])
    mean = DwaEstimator(x, r, np.ones(2), replace(fixed, fallback="global_mean")).estimate([0.0, 0.0])
    assert zero.dp == pytest.approx([0.0, 0.0]) and zero.confidence == 0.0
    assert mean.dp == pytest.approx([0.2, 0.3]) and mean.confidence == 0.0
    assert DwaEstimator(np.zeros((0, 2)), np.zeros((0, 2)), np.ones(2), SETTINGS).estimate([0, 0]).confidence == 0.0


def test_confidence_grows_with_the_records_near_the_query():
    rng = np.random.default_rng(2)
    few = DwaEstimator(rng.normal(size=(3, 2)), np.zeros((3, 2)), np.ones(2), SETTINGS).estimate([0, 0])
    many = DwaEstimator(rng.normal(size=(500, 2)), np.zeros((500, 2)), np.ones(2), SETTINGS).estimate([0, 0])
    assert 0.0 < few.confidence < many.confidence < 1.0


def test_records_added_after_the_tree_count_at_once_like_a_fresh_build(monkeypatch):
    monkeypatch.setattr(dwa, "KNN_EPS", 0.0)  # the merge is exact; approximate trees of two sizes differ
    rng = np.random.default_rng(3)
    x, r = rng.normal(size=(200, 3)), rng.normal(size=(200, 2))
    grown = DwaEstimator(x[:120], r[:120], np.ones(3), SETTINGS)
    for i in range(120, 200):
        grown.add(x[i], r[i])
    fresh = DwaEstimator(x, r, np.ones(3), SETTINGS)
    for q in rng.normal(size=(20, 3)):
        assert grown.estimate(q).dp == pytest.approx(fresh.estimate(q).dp)


def test_the_approximate_neighbour_search_estimates_like_the_exact_one(monkeypatch):
    """KNN_EPS lets the KD-tree return approximate neighbours: on a smooth field with noise the
    local linear estimates stay within a small fraction of the noise of the exact search's."""
    rng = np.random.default_rng(5)
    x = rng.uniform(-1, 1, size=(5000, 6))
    r = field(x) + rng.normal(0.0, 0.05, (5000, 2))
    settings = replace(SETTINGS, order=1, k_neighbours=60, ridge=0.05)
    queries = rng.uniform(-0.8, 0.8, size=(50, 6))
    est = DwaEstimator(x, r, np.ones(6), settings)
    approx = np.array([est.estimate(q).dp for q in queries])
    monkeypatch.setattr(dwa, "KNN_EPS", 0.0)
    exact = np.array([est.estimate(q).dp for q in queries])
    assert np.sqrt(np.mean((approx - exact) ** 2)) < 0.003  # measured 0.0006 m, against 0.05 m of noise
    assert np.sqrt(np.mean((approx - field(queries)) ** 2)) < 1.3 * np.sqrt(np.mean((exact - field(queries)) ** 2))


def test_a_constant_component_does_not_trip_the_extrapolation_guard():
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, size=(400, 6))
    q = np.full(6, 0.3)  # field(): x constant at 0.1 (the fit rounds around it), y linear
    est = DwaEstimator(x, field(x), np.ones(6), replace(SETTINGS, order=1, k_neighbours=40)).estimate(q)
    assert est.dp == pytest.approx(field(q[None])[0], abs=1e-6)  # the linear fit, not the average
