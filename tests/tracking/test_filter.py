"""The ball tracker on simulated flights: state, spin, bounce, gating, track management."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.physics.flight import Coefficients, _acc
from ttbot.physics.model import BallState
from ttbot.physics.prediction import plane_crossing
from ttbot.physics.trajectory import Stop, fly
from ttbot.tracking.filter import BallTracker
from ttbot.tracking.hitting import predict_hit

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
    assert np.hypot(*(pred.p_hit - real.p)[[0, 2]]) < 0.03  # its sidespin is half seen (the lift saturates)
    assert abs(pred.t_hit - real.t) < 0.002
    assert np.all(np.linalg.eigvalsh(pred.covariance) > -1e-12)


def test_spin_is_estimated_from_how_the_flight_curves(cfg):
    light = BallState.of(0.0, [0.0, 1.3, 0.25], [0.0, -5.0, 1.5], [30.0, 0.0, 0.0])  # S 0.1: the lift still grows
    truth, obs = observed_flight(cfg.physics, light, 0.25, 0.001, seed=1)  # before the bounce
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t, z)
    # 0.25 s of flight show the spin about as well as the prior (sigma_spin0_radps) says it: shrunk towards 0
    assert tracker.state.w[0] == pytest.approx(truth[-1].w[0], rel=0.35)


def test_a_heavy_spin_shows_its_axis_but_not_its_size(cfg):
    """At a spin parameter far above lift_saturation_s the lift hardly grows with the spin."""
    heavy = BallState.of(0.0, [0.0, 1.3, 0.25], [0.0, -5.0, 1.5], [180.0, 0.0, 0.0])  # S 0.7
    truth, obs = observed_flight(cfg.physics, heavy, 0.25, 0.001, seed=1)
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t, z)
    w = tracker.state.w
    assert w[0] > 30.0 and np.degrees(np.arctan2(np.hypot(w[1], w[2]), w[0])) < 20.0
    assert w[0] < 0.7 * truth[-1].w[0]


def test_the_transition_is_the_derivative_of_the_flight_model(cfg):
    tracker = BallTracker(cfg.physics, cfg.tracker)
    c = Coefficients.of(cfg.physics.ball)
    decay = cfg.physics.ball.spin_decay_per_s

    def f(x):
        return np.concatenate([x[3:6], _acc(*x[3:9], c), -decay * x[6:9]])

    for x in (np.r_[0.0, 0.0, 0.3, 0.5, -6.0, 1.2, 150.0, -40.0, 60.0], np.r_[0.0, 0.0, 0.3, 0.5, -6.0, 1.2, 0, 0, 0]):
        A = np.empty((9, 9))
        for k in range(9):
            d = np.zeros(9)
            d[k] = 1e-6 * max(1.0, abs(x[k]))
            A[:, k] = (f(x + d) - f(x - d)) / (2.0 * d[k])
        dt = 0.005
        assert tracker.transition(x, dt) == pytest.approx(np.eye(9) + A * dt + 0.5 * (A @ A) * dt * dt, abs=1e-9)


def test_an_estimate_no_ball_can_have_ends_the_track(cfg):
    tracker = BallTracker(cfg.physics, cfg.tracker)
    for k in range(6):  # a "ball" that jumps 30 cm a frame, then stops dead: no flight the model knows
        tracker.update(k / 200.0, np.array([0.0, 0.3 * k, 0.3]))
    for k in range(6, 40):
        tracker.update(k / 200.0, np.array([0.0, 1.5, 0.3]))
    assert tracker.active is False or np.linalg.norm(tracker.state.v) < 40.0
    assert np.all(np.isfinite(tracker.state.p)) if tracker.active else True


def test_points_before_a_gap_do_not_start_the_next_track(cfg):
    tracker = BallTracker(cfg.physics, cfg.tracker)
    tracker.update(0.0, np.array([5.0, 5.0, 5.0]))  # a stray point
    truth, obs = observed_flight(cfg.physics, START, 0.05, 0.0)
    for s, z in zip(truth, obs, strict=True):
        tracker.update(s.t + 1.0, z)
    assert tracker.active and np.linalg.norm(tracker.state.p - truth[-1].p) < 0.005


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
