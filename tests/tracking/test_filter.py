"""The ball tracker on simulated flights: state, spin, bounce, gating, track management."""

from __future__ import annotations

import numpy as np
import pytest

from app.physics.model import BallState
from app.physics.prediction import plane_crossing
from app.physics.trajectory import Stop, fly
from app.tracking.filter import BallTracker
from app.tracking.hitting import predict_hit

RATE_HZ = 200.0


def observed_flight(physics, start: BallState, duration_s: float, sigma_m: float, seed: int = 0):
    """True states and noisy positions at RATE_HZ along a flight with table bounces."""
    rng = np.random.default_rng(seed)
    truth, state = [], start
    for k in range(int(duration_s * RATE_HZ)):
        state = fly(state, physics, Stop(bounces_allowed=1, until_t=start.t + (k + 1) / RATE_HZ)).state
        truth.append(state)
    return truth, [s.p + rng.normal(0, sigma_m, 3) for s in truth]


START = BallState.of(0.0, [0.2, 1.3, 0.30], [-0.3, -6.0, 1.0], [60.0, -20.0, 30.0])


def test_the_filter_recovers_velocity_and_the_crossing_from_noisy_positions(cfg):
    truth, obs = observed_flight(cfg.physics, START, 0.25, 0.003)
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t, z)
    assert np.linalg.norm(tracker.state.p - truth[-1].p) < 0.005
    assert np.linalg.norm(tracker.state.v - truth[-1].v) < 0.1
    pred = predict_hit(tracker, -1.2, bounces_allowed=1)
    real = plane_crossing(truth[-1], cfg.physics, -1.2, 1)
    assert np.hypot(*(pred.p_hit - real.p)[[0, 2]]) < 0.02
    assert abs(pred.t_hit - real.t) < 0.002
    assert np.all(np.linalg.eigvalsh(pred.covariance) > -1e-12)


def test_spin_is_estimated_from_how_the_flight_curves(cfg):
    heavy = BallState.of(0.0, [0.0, 1.3, 0.25], [0.0, -5.0, 1.5], [180.0, 0.0, 0.0])  # heavy topspin
    truth, obs = observed_flight(cfg.physics, heavy, 0.25, 0.001, seed=1)  # before the bounce
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t, z)
    assert tracker.state.w[0] == pytest.approx(truth[-1].w[0], rel=0.35)


def test_a_table_bounce_is_followed(cfg):
    truth, obs = observed_flight(cfg.physics, START, 0.42, 0.003, seed=2)
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t, z)
    assert tracker.bounces == 1
    assert tracker.state.v[2] > 0 and truth[-1].v[2] > 0
    assert np.linalg.norm(tracker.state.v - truth[-1].v) < 0.2


def test_an_outlier_is_gated_and_the_track_goes_on(cfg):
    truth, obs = observed_flight(cfg.physics, START, 0.2, 0.003, seed=3)
    obs[20] = obs[20] + np.array([0.3, 0.0, 0.2])
    tracker = BallTracker(cfg.physics, cfg.tracker)
    accepted = [tracker.update(s.t, z) for s, z in zip(truth, obs, strict=True)]
    assert accepted[20] is False and sum(accepted) == len(obs) - 1
    assert tracker.gated == 1 and tracker.active
    assert np.linalg.norm(tracker.state.p - truth[-1].p) < 0.01


def test_a_long_gap_ends_the_track_and_a_new_ball_starts_a_new_one(cfg):
    truth, obs = observed_flight(cfg.physics, START, 0.1, 0.003, seed=4)
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t, z)
    assert tracker.active
    tracker.update(truth[-1].t + 1.0, np.array([0.0, 1.2, 0.3]))
    assert not tracker.active  # the old track ended; the new ball waits for its start points
