"""Racket impact: forward and inverse models agree; spin matters for where a return lands."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.errors import PlanningRefusal
from ttbot.physics.model import BallState
from ttbot.physics.prediction import landing
from ttbot.physics.racket import RacketCommand, hit, solve_racket


def incoming(rng):
    v_in = np.array([rng.normal(0, 0.8), rng.uniform(-9, -3), rng.uniform(-1.5, 2.5)])
    return v_in, rng.normal(0, 1, 3) * rng.uniform(0, 200) / np.sqrt(3)


def test_inverse_then_forward_gives_back_the_wanted_velocity(cfg):
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(200):
        v_in, w_in = incoming(rng)
        v_out = np.array([rng.normal(0, 0.6), rng.uniform(3, 9), rng.uniform(0.5, 3.0)])
        racket = solve_racket(v_in, w_in, v_out, cfg.physics.racket, cfg.physics.ball).command
        assert np.linalg.norm(racket.normal) == pytest.approx(1.0)
        got, _ = hit(v_in, w_in, racket, cfg.physics.racket, cfg.physics.ball)
        worst = max(worst, float(np.abs(got - v_out).max()))
    assert worst < 1e-6  # m/s


def test_forward_then_inverse_recovers_the_racket(cfg):
    rng = np.random.default_rng(5)
    for _ in range(50):
        v_in, w_in = incoming(rng)
        n = np.array([rng.normal(0, 0.2), 1.0, rng.normal(0.2, 0.2)])
        n /= np.linalg.norm(n)
        racket = RacketCommand(normal=n, velocity=rng.uniform(0.5, 4.0) * n)
        v_out, _ = hit(v_in, w_in, racket, cfg.physics.racket, cfg.physics.ball)
        again = solve_racket(v_in, w_in, v_out, cfg.physics.racket, cfg.physics.ball).command
        assert again.normal == pytest.approx(n, abs=1e-7)
        assert again.velocity == pytest.approx(racket.velocity, abs=1e-6)


def test_a_warm_start_solves_a_nearby_problem_without_finite_differences(cfg, monkeypatch):
    import ttbot.physics.racket as racket_module

    rng = np.random.default_rng(3)
    v_in, w_in = incoming(rng)
    v_out = np.array([0.2, 5.0, 1.5])
    params, ball = cfg.physics.racket, cfg.physics.ball
    first = solve_racket(v_in, w_in, v_out, params, ball)
    nearby = v_out + np.array([0.01, -0.03, 0.02])
    calls = []
    real_impact = racket_module.impact_floats  # the impacts the solver tries
    monkeypatch.setattr(racket_module, "impact_floats", lambda *a: calls.append(1) or real_impact(*a))
    cold = solve_racket(v_in, w_in, nearby, params, ball)
    n_cold = len(calls)
    warm = solve_racket(v_in, w_in, nearby, params, ball, guess=first)
    assert len(calls) - n_cold <= n_cold - 3  # no finite differences (3 calls), and no more steps
    assert warm.command.normal == pytest.approx(cold.command.normal, abs=1e-7)
    assert warm.command.velocity == pytest.approx(cold.command.velocity, abs=1e-6)
    assert warm.w_out == pytest.approx(hit(v_in, w_in, warm.command, params, ball)[1])


def test_the_rubber_restitution_falls_with_impact_speed(cfg):
    params = cfg.physics.racket
    assert params.restitution(4.0) == pytest.approx(0.84)
    assert params.restitution(7.5) == pytest.approx(0.78)
    assert params.restitution(10.0) == pytest.approx(0.67)
    assert params.restitution(20.0) == pytest.approx(0.67)  # held beyond the table


def test_incoming_spin_moves_the_landing_point_of_the_same_stroke_by_tens_of_cm(cfg):
    p_hit = np.array([0.0, -1.2, 0.25])
    v_in = np.array([0.0, -6.0, 1.0])
    n = np.array([0.0, 0.95, 0.2]) / np.linalg.norm([0.0, 0.95, 0.2])
    racket = RacketCommand(normal=n, velocity=0.3 * n)  # a gentle block
    points = []
    for w_in in ([0.0, 0.0, 0.0], [-150.0, 0.0, 0.0]):  # no spin; 150 rad/s of backspin
        v_out, w_out = hit(v_in, np.array(w_in), racket, cfg.physics.racket, cfg.physics.ball)
        flight = landing(BallState.of(0.0, p_hit, v_out, w_out), cfg.physics)
        assert flight.end == "landed"
        points.append(flight.state.p[:2])
    assert np.linalg.norm(points[1] - points[0]) > 0.1


def test_an_outgoing_velocity_equal_to_the_incoming_one_is_refused(cfg):
    v = np.array([0.0, -5.0, 1.0])
    with pytest.raises(PlanningRefusal) as err:
        solve_racket(v, np.zeros(3), v, cfg.physics.racket, cfg.physics.ball)
    assert err.value.reason == "no_impact"
